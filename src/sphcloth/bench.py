"""``sphcloth bench``: the paper's Table 1 (steps/s of each scene at 16,384 and 65,536 particles) on any device.

Each scene is benchmarked in a state where the fluid is already on the cloth, so coupling is really exercised: an
emitter's particles start as one block under the nozzle, each column resting on the top sheet's plane (tilted or not;
on the floor without cloth), and balls of fluid are lowered until the lowest touches that plane. After a warm-up
(kernel compilation excluded) K steps are timed, several times; the median, minimum and maximum are reported, with a
per-phase breakdown from a separate, synchronised pass. The cases of one particle count are built together and their
repeats timed in rounds, one repeat of each case a round; a ratio to fluid-only is the median of the rounds' ratios.
"""

from __future__ import annotations

import dataclasses
import json
import math
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

from .builder import ModelBuilder
from .cloth.sheet import rotation_matrix
from .cloth.spec import ClothModelSpec
from .core.surface import FAR
from .parallel import default_thread_count
from .scene import build_model_builder, load_scene
from .simulator import PHASES, Simulator


def bench_builder(scene, particles: int) -> ModelBuilder:
    """The scene at ``particles`` with its fluid already on the cloth (see the module notes)."""
    builder = build_model_builder(scene, particles=particles)
    s = builder.spacing
    top = max(builder.sheets, key=lambda sh: sh.center[2], default=None)

    def rest_height(xy: np.ndarray) -> np.ndarray:
        """Height [m] at which fluid rests at the wall distance eps = s: on the top sheet's plane, else the floor."""
        if top is None:
            return np.full(len(xy), builder.domain_lower[2] + s)
        n = rotation_matrix(top.rotation) @ np.array([0.0, 0.0, 1.0])
        c = np.asarray(top.center, float)
        return c[2] - ((xy[:, 0] - c[0]) * n[0] + (xy[:, 1] - c[1]) * n[1]) / n[2] + s / n[2]

    if builder.emitters:
        budget = sum(e.capacity for e in builder.emitters)
        e = builder.emitters[0]
        width = min(0.5, 0.8 * float(np.min(builder.domain_upper[:2] - builder.domain_lower[:2])))
        side = int(math.floor(width / s))
        layers = int(math.ceil(budget / side**2))
        center = e.position[:2]
        x0 = center - 0.5 * side * s
        ii, jj, kk = np.meshgrid(np.arange(side), np.arange(side), np.arange(layers), indexing="ij")
        xy = np.stack([x0[0] + (ii.ravel() + 0.5) * s, x0[1] + (jj.ravel() + 0.5) * s], 1)
        # each column stands on the (possibly tilted) sheet
        pts = np.c_[xy, rest_height(xy) + kk.ravel() * s]
        builder.emitters = []
        builder._add_points(pts[:budget], (0.0, 0.0, 0.0))
    elif top is not None and builder.fluid_points:
        clearance = min((p[:, 2] - rest_height(p[:, :2])).min() for p in builder.fluid_points)
        builder.fluid_points = [p - np.array([0.0, 0.0, clearance]) for p in builder.fluid_points]
    return builder


def array_bytes(obj) -> int:
    total = 0
    for value in vars(obj).values():
        if isinstance(value, wp.array):
            total += value.capacity
        elif isinstance(value, list):
            total += sum(v.capacity for v in value if isinstance(v, wp.array))
    return total


def simulator_bytes(sim: Simulator) -> int:
    coupling_grids = sim.coupling.grids() if sim.coupling is not None else ()
    grids = sum(g.nbytes for g in (sim.fluid_grid, *coupling_grids))
    shared = sim.state_0.fluid_active_count.capacity + sim.state_0.step_index.capacity
    states = array_bytes(sim.state_0) + array_bytes(sim.state_1) - shared
    coupling = array_bytes(sim.coupling) if sim.coupling is not None else 0
    return array_bytes(sim.model) + array_bytes(sim) + states + grids + coupling


def step(sim: Simulator) -> float:
    """One step, at the CFL step for an adaptive pressure solver (DFSPH) as ``run.Run`` takes it; returns its dt [s]."""
    if sim.fluid_solver.adaptive:
        sim.set_dt(sim.fluid_solver.stable_dt())
    sim.step()
    return sim.dt


def time_steps(sim: Simulator, steps: int, graph) -> tuple[float, float]:
    """Seconds per step, and the simulated seconds of the steps timed."""
    wp.synchronize_device(sim.device)
    start = time.perf_counter()
    simulated = 0.0
    if graph is not None:
        wp.capture_launch(graph)
        simulated = steps * sim.dt
    else:
        for _ in range(steps):
            simulated += step(sim)
    wp.synchronize_device(sim.device)
    return (time.perf_counter() - start) / steps, simulated


def capture(sim: Simulator, steps: int):
    """A CUDA graph of ``steps`` steps (an even count, so the two states end where they began), or None (an
    adaptive solver reads its errors back on the host: not capturable)."""
    if not wp.get_device(sim.device).is_cuda or steps % 2 or sim.fluid_solver.adaptive:
        return None
    try:
        with wp.ScopedCapture(device=sim.device) as cap:
            for _ in range(steps):
                sim.step()
        return cap.graph
    except Exception as e:  # noqa: BLE001 - fall back to eager launches and say so
        print(f"sphcloth bench: CUDA graph capture failed ({e}); timing eager launches", file=sys.stderr)
        return None


def phase_breakdown(sim: Simulator, steps: int) -> dict:
    totals = dict.fromkeys(PHASES, 0.0)
    marks = []

    def hook(name):
        wp.synchronize_device(sim.device)
        marks.append((name, time.perf_counter()))

    sim.phase_hook = hook
    for _ in range(steps):
        marks.clear()
        step(sim)
        hook(None)
        for (name, t0), (_, t1) in zip(marks[:-1], marks[1:], strict=True):
            totals[name] += t1 - t0
    sim.phase_hook = None
    return {k: 1e3 * v / steps for k, v in totals.items()}


PAPER_CLOTH = {f.name: f.default for f in dataclasses.fields(ClothModelSpec)}
"""The paper's cloth model (mass-spring, no bending, no strain limit): Table 1's rows use it whatever the scene says."""


def paper_cloth(scene):
    """The scene with every sheet's cloth model reset to the paper's (its springs, masses and pins unchanged)."""
    return scene.model_copy(update={"cloth": [c.model_copy(update=PAPER_CLOTH) for c in scene.cloth]})


class BenchCase:
    """One row of the table: a scene at a particle count, built, compiled and settled, timed in repeats of K steps.

    ``sphcloth bench`` builds every case of a particle count first and then times their repeats in turn (case 1, case
    2, ..., case 1, ...), so that a machine whose speed drifts over seconds (a shared or throttled CPU) slows every case
    alike and the ratios between them hold.
    """

    def __init__(
        self,
        scene_name: str,
        particles: int,
        *,
        device: str,
        steps: int,
        threads,
        coupling: str = "harada2007",
        cloth_collision: bool = False,
        cloth: str = "auto",
    ):
        scene = load_scene(scene_name)
        # collision is on in the scenes by default, off in Table 1 (the paper's cloth passes through itself)
        simulation = {"coupling": coupling, "cloth_collision": bool(cloth_collision)}
        scene = scene.model_copy(update={"simulation": scene.simulation.model_copy(update=simulation)})
        # by default Table 1 (the paper's coupling) with the paper's cloth, the other couplings with the scene's own;
        # a DFSPH scene keeps its own (its CFL step is beyond the paper's explicit springs' limit)
        self.default_cloth = "paper" if coupling == "harada2007" and scene.fluid.pressure == "wcsph" else "scene"
        cloth = self.default_cloth if cloth == "auto" else cloth
        if cloth == "paper":
            scene = paper_cloth(scene)
        self.scene_name, self.coupling, self.cloth, self.steps = scene_name, coupling, cloth, steps
        self.model = bench_builder(scene, particles).finalize(device)
        self.sim = Simulator(self.model, threads=threads)
        for _ in range(max(4, steps // 4)):  # compile and settle the first contacts
            step(self.sim)
        self.graph = capture(self.sim, steps)
        self.times: list[float] = []
        self.simulated: list[float] = []

    def time(self):
        seconds, simulated = time_steps(self.sim, self.steps, self.graph)
        self.times.append(seconds)
        self.simulated.append(simulated)

    def finish(self) -> dict:
        sim, model, cloth, coupling, steps = self.sim, self.model, self.cloth, self.coupling, self.steps
        phases = phase_breakdown(sim, max(2, steps // 2))
        near = int(sim.stat_near_count.numpy()[0])
        force = float(np.linalg.norm(sim.stat_force_on_cloth.numpy()[0]))
        coupled = int((sim.fluid_cloth_distance.numpy()[: model.fluid_particle_capacity] < FAR).sum())
        memory = simulator_bytes(sim)
        ms = sorted(1e3 * t for t in self.times)
        has_cloth = model.cloth_tri_count > 0
        result = {
            "scene": self.scene_name,
            "coupling": coupling if has_cloth else None,
            "cloth_model": cloth if has_cloth else None,
            "label": (self.scene_name if coupling == "harada2007" or not has_cloth else f"{self.scene_name}/{coupling}")
            + ("+collision" if sim.cloth_collision is not None else "")
            + (f" ({cloth} cloth)" if has_cloth and cloth != self.default_cloth else ""),
            "cloth_collision": sim.cloth_collision is not None,
            "particles": int(model.fluid_particle_capacity),
            "cloth_triangles": int(model.cloth_tri_count),
            "steps": steps,
            "repeats": len(ms),
            "ms_per_step_median": ms[len(ms) // 2],
            "ms_per_step_min": ms[0],
            "ms_per_step_max": ms[-1],
            "steps_per_s": 1e3 / ms[len(ms) // 2],
            # a varying step (DFSPH's CFL step) makes steps/s alone no measure: the wall time per simulated second
            "dt_mean_s": sum(self.simulated) / (steps * len(ms)),
            "wall_s_per_simulated_s": float(np.median(np.asarray(self.times) * steps / np.asarray(self.simulated))),
            # in the order timed: repeat k of every case ran in the same round (the ratios to fluid-only pair them)
            "ms_per_step_repeats": [1e3 * t for t in self.times],
            "phases_ms": phases,
            # the cloth's own phases (integration, bending, XPBD and strain limiting) in the synchronised pass
            "cloth_share": (phases["cloth"] + phases["cloth_constraints"]) / max(sum(phases.values()), 1e-12),
            "collision_share": phases["cloth_contacts"] / max(sum(phases.values()), 1e-12),
            "near_cloth_count": near,
            "force_on_cloth_n": force,
            "coupled_particle_count": coupled,
            "cuda_graph": self.graph is not None,
            "device_bytes": memory,
            "device_bytes_per_particle": memory / max(model.fluid_particle_capacity, 1),
        }
        sim.close()
        return result


def bench_cases(cases: list[BenchCase], repeats: int) -> list[dict]:
    """Time ``repeats`` rounds of every case in turn, then each case's phases; the cases' results, in order."""
    for _ in range(repeats):
        for case in cases:
            case.time()
    return [case.finish() for case in cases]


def environment(device: str) -> dict:
    d = wp.get_device(device)
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent
        ).stdout.strip()
    except OSError:
        commit = ""
    env = {
        "device": str(d),
        "device_name": d.name,
        "warp_version": wp.config.version,
        "commit": commit or "unknown",
        "threads": None,
    }
    if d.is_cuda:
        env["driver"] = wp.get_cuda_driver_version() if hasattr(wp, "get_cuda_driver_version") else None
        env["peak_memory_bytes"] = None
    return env


def paired_ratio(case: dict, base: dict) -> float:
    """The median over rounds of case / base time (each round timed both back to back), else the medians' ratio."""
    a, b = case.get("ms_per_step_repeats", []), base.get("ms_per_step_repeats", [])
    if a and len(a) == len(b):
        return float(np.median(np.asarray(a) / np.asarray(b)))
    return case["ms_per_step_median"] / base["ms_per_step_median"]


def format_table(results: list[dict], counts: list[int]) -> str:
    scenes = list(dict.fromkeys(r["label"] for r in results))
    by = {(r["label"], r["requested_particles"]): r for r in results}
    w = max([16, *(len(s) for s in scenes)])
    head = f"{'scene':{w}s}" + "".join(f" | {n:>10,d} particles: steps/s  ms/step (min-max)" for n in counts)
    lines = [head, "-" * len(head)]
    for s in scenes:
        row = f"{s:{w}s}"
        for n in counts:
            r = by.get((s, n))
            row += (
                f" | {r['steps_per_s']:>29.1f}  {r['ms_per_step_median']:7.2f} "
                f"({r['ms_per_step_min']:.2f}-{r['ms_per_step_max']:.2f})"
                if r
                else " | " + " " * 45
            )
        lines.append(row)
    for n in counts:
        base = by.get(("fluid-only", n))
        if base:
            ratios = [f"{s} {paired_ratio(by[(s, n)], base):.2f}" for s in scenes if s != "fluid-only" and (s, n) in by]
            if ratios:
                lines.append(f"coupled / fluid-only time at {n:,d}: " + ", ".join(ratios))
    lines.append("")
    lines.append("per-phase ms/step (synchronised pass): " + ", ".join(PHASES))
    for r in results:
        lines.append(
            f"  {r['label']:{w}s} {r['particles']:>7d}: "
            + "  ".join(f"{k} {v:.2f}" for k, v in r["phases_ms"].items())
            + f"  | cloth {100 * r['cloth_share']:.1f} %, collision {100 * r['collision_share']:.1f} %, "
            f"{r['device_bytes_per_particle']:.0f} B/particle, "
            f"{r['coupled_particle_count']} particles within h of the cloth, {r['force_on_cloth_n']:.1f} N on it, "
            f"dt {1e3 * r['dt_mean_s']:.3f} ms: {r['wall_s_per_simulated_s']:.1f} wall s per simulated s"
        )
    return "\n".join(lines)


def main(args) -> int:
    from . import registry
    from .model import ModelError, resolve_device

    device = resolve_device(args.device)
    try:
        counts = [int(c) for c in str(args.particles).split(",") if c.strip()]
    except ValueError:
        raise ModelError(f"--particles: '{args.particles}' is not a comma-separated list of counts") from None
    if not counts or min(counts) <= 0:
        raise ModelError(f"--particles: '{args.particles}' must list positive counts")
    scenes = [s.strip() for s in str(args.scenes).split(",") if s.strip()]
    for s in scenes:
        load_scene(s)  # validates names before any timing
    couplings = [c.strip() for c in str(args.coupling).split(",") if c.strip()]
    for c in couplings:
        try:
            registry.check("coupling", c, "--coupling")
        except ValueError as e:
            raise ModelError(str(e)) from None
    results = []
    for n in counts:
        cases = [
            BenchCase(
                s,
                n,
                device=device,
                steps=args.steps,
                threads=args.threads,
                coupling=c,
                cloth_collision=args.cloth_collision,
                cloth=getattr(args, "cloth", "auto"),
            )
            for s in scenes
            # Table 1 is the paper's method; the other couplings are reported beside it (fluid-only has no cloth)
            for c in (couplings if load_scene(s).cloth else couplings[:1])
        ]
        for r in bench_cases(cases, args.repeats):
            r["requested_particles"] = n
            results.append(r)
            print(f"  {r['label']} at {n}: {r['ms_per_step_median']:.2f} ms/step", file=sys.stderr, flush=True)
    env = environment(device)
    env["threads"] = 1 if wp.get_device(device).is_cuda else (args.threads or default_thread_count())
    if wp.get_device(device).is_cuda:
        env["peak_memory_bytes"] = (
            int(wp.get_mempool_used_mem_high(device)) if hasattr(wp, "get_mempool_used_mem_high") else None
        )
    else:
        env["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    report = {"environment": env, "command": " ".join(["sphcloth", *sys.argv[1:]]), "results": results}
    print(
        f"sphcloth bench on {env['device_name']} ({env['device']}), Warp {env['warp_version']}, "
        f"commit {env['commit']}, {env['threads']} thread(s)"
    )
    print(format_table(results, counts))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0
