"""Running a scene: substeps per output frame, frame snapshots in creation order, statistics, failure handling."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import warp as wp

from .cloth.solver import edge_strain
from .collision.intersections import ClothIntersections
from .collision.shapes import collider_ranges, collider_surfaces
from .grid import MAX_ROW_POINTS
from .model import Model
from .recorder import NpzFrameWriter, Recorder, atomic_write_bytes, remove_stale_temporaries
from .runtime import RUN_MODULES, load_modules
from .scene import Scene, build_model_builder
from .simulator import Simulator


class SimulationUnstable(RuntimeError):
    """The state went non-finite or ran away; the message names the step and frame."""


def frame_snapshot(sim: Simulator, frame_index: int) -> dict:
    """The current state as numpy arrays (owned copies) with the frame-file keys, fluid rows in creation order."""
    m, s = sim.model, sim.state
    n = int(s.fluid_active_count.numpy()[0])
    ids = s.fluid_id.numpy()[:n]
    order = np.argsort(ids, kind="stable")
    if s.fluid_mass is None:
        mass = np.full(n, m.fluid_particle_mass, np.float32)
    else:  # wet cloth: a particle soaked up in the last step leaves at the next sort
        mass = s.fluid_mass.numpy()[:n][order]
        order, mass = order[mass > 0.0], mass[mass > 0.0]
    cloth_x = s.cloth_x.numpy().copy()  # on CPU .numpy() is a view the next steps overwrite
    frame = {
        "frame_index": frame_index,
        "time": np.float64(sim.time),
        "fluid_x": s.fluid_x.numpy()[:n][order],
        "fluid_v": s.fluid_v.numpy()[:n][order],
        "fluid_rho": sim.fluid_density.numpy()[:n][order],
        "fluid_mass": mass,
        "cloth_x": cloth_x,
        "cloth_v": s.cloth_v.numpy().copy(),
        "cloth_mass": m.cloth_vertex_mass_np.astype(np.float32),
        "cloth_pinned": m.cloth_pinned_np.copy(),
        "cloth_tri": m.cloth_tri_np.copy(),
    }
    if s.cloth_water is not None:  # water held by each vertex [kg] and its saturation (coupling.wetting)
        frame["cloth_water"] = s.cloth_water.numpy().copy()
        capacity = m.wet.capacity_np
        frame["cloth_saturation"] = np.where(capacity > 0, frame["cloth_water"] / np.maximum(capacity, 1e-30), 0.0)
    if m.collider_count:  # the colliders' surfaces at the frame's time (collision.shapes)
        frame["collider_x"], frame["collider_tri"] = collider_surfaces(m.colliders, float(frame["time"]))
    return frame


def run_info(scene: Scene, model: Model, out_dir, frames: int) -> dict:
    sheets, v0, t0 = [], 0, 0
    for b in model.cloth_sheets:
        sheets.append({"vertices": [v0, v0 + len(b.x)], "triangles": [t0, t0 + len(b.tri)], "resolution": b.resolution})
        v0 += len(b.x)
        t0 += len(b.tri)
    return {
        "out_dir": None if out_dir is None else Path(out_dir),
        "scene": scene.name,
        "frame_rate": scene.simulation.frame_rate,
        "frames": frames,
        "spacing": model.fluid_spacing,
        "domain_lower": model.domain_lower.tolist(),
        "domain_upper": model.domain_upper.tolist(),
        "cloth_sheets": sheets,
        "colliders": collider_ranges(model.colliders),
        "device": str(model.device),
    }


class Run:
    """A scene built on a device, stepped frame by frame, feeding recorders and collecting statistics."""

    def __init__(
        self,
        scene: Scene,
        *,
        device: str = "auto",
        particles: int | None = None,
        seed: int | None = None,
        threads: int | None = None,
    ):
        self.scene = scene
        self.model = build_model_builder(scene, particles=particles, seed=seed).finalize(device)
        self.sim = Simulator(self.model, threads=threads)
        self.frame_dt = 1.0 / scene.simulation.frame_rate
        self.substeps = max(1, int(round(self.frame_dt / self.model.dt)))
        self.speed_limit = self.model.fluid_speed_of_sound
        self.frames_done = 0
        self.heartbeat = None
        """Called after every step (every frame under a CUDA graph): ``watchdog.Watchdog.beat``."""
        # an even count of substeps leaves the two double-buffered states where they began, as a replayed graph needs
        self._use_graph = wp.get_device(self.model.device).is_cuda and self.substeps % 2 == 0
        # an adaptive step (DFSPH) is chosen on the host and its solvers read their errors back: no graph
        self.adaptive = self.sim.fluid_solver.adaptive
        if self.adaptive:
            self._use_graph = False
        self._frame_steps = []
        """(dt [s], divergence iterations, density iterations) of each step of the frame in progress."""
        self._frame_graph = None
        self.intersections = None
        """Where the scene has cloth: the per-frame check of cloth through cloth (``collision.intersections``)."""
        if self.model.cloth_tri_count:
            self.intersections = ClothIntersections(
                self.model.cloth_tri_np, self.model.cloth_vertex_count, self.model.device
            )
        self.stats = {
            "scene": scene.name,
            "device": str(self.model.device),
            "device_name": wp.get_device(self.model.device).name,
            "warp_version": wp.config.version,
            "fluid_particle_capacity": self.model.fluid_particle_capacity,
            "cloth_vertex_count": self.model.cloth_vertex_count,
            "cloth_triangle_count": self.model.cloth_tri_count,
            "fluid_spacing": self.model.fluid_spacing,
            "fluid_smoothing_length": self.model.fluid_smoothing_length,
            "dt": self.model.dt,
            "substeps_per_frame": self.substeps,
            "cuda_graph": bool(self._use_graph),
            "frames": [],
        }

    def advance_frame(self) -> dict:
        """Run one output frame of substeps; return its snapshot (raises SimulationUnstable)."""
        sim = self.sim
        sim.stat_leak_count.zero_()
        sim.stat_crossing_count.zero_()
        start = time.perf_counter()
        self._step_frame()
        wp.synchronize_device(self.model.device)
        wall = time.perf_counter() - start
        frame = frame_snapshot(sim, self.frames_done)
        self._check(frame)
        self.stats["frames"].append(self._frame_stats(frame, wall))
        self.frames_done += 1
        return frame

    def _step_frame(self):
        """One frame of substeps; on CUDA recorded once as a graph and replayed (no per-launch CPU overhead)."""
        sim = self.sim
        if self._frame_graph is None and self._use_graph:
            before = (sim.state_0, sim.state_1, sim.step_count)
            try:
                with wp.ScopedCapture(device=self.model.device) as capture:
                    for _ in range(self.substeps):
                        sim.step()
                self._frame_graph = capture.graph
            except Exception as e:  # noqa: BLE001 - eager launches are always correct
                self._use_graph = False
                self.stats["cuda_graph"] = False
                self.stats["cuda_graph_error"] = str(e)
            # the capture recorded the steps without running them
            sim.state_0, sim.state_1, sim.step_count = before
        beat = self.heartbeat
        self._frame_steps = []
        if self.adaptive:
            self._step_frame_adaptive(beat)
            return
        if self._frame_graph is not None:
            if sim.cloth_collision is not None and sim.cloth_collision.untangle is not None:
                sim.cloth_collision.untangle.update(sim.state_0)  # the step's own phase is not in the graph
            wp.capture_launch(self._frame_graph)
            sim.step_count += self.substeps
            if beat is not None:
                wp.synchronize_device(self.model.device)
                beat()
        else:
            for _ in range(self.substeps):
                sim.step()
                if beat is not None:
                    beat()

    def _step_frame_adaptive(self, beat):
        """Steps of dt = min(cfl spacing / max speed, simulation.dt) that land on the frame's end exactly: the frame
        is cut into equal steps, and cut again for the rest of it when the flow speeds up (equal steps keep the
        launches' recorded arguments, parallel notes)."""
        sim = self.sim
        end = (self.frames_done + 1) * self.frame_dt
        dt = self.frame_dt / math.ceil(self.frame_dt / sim.fluid_solver.stable_dt() * (1.0 - 1e-9))
        while True:
            remaining = end - sim.time
            if remaining <= 1e-9 * self.frame_dt:
                break
            limit = sim.fluid_solver.stable_dt()
            if dt > limit * (1.0 + 1e-9) or dt > remaining * (1.0 + 1e-6):
                dt = remaining / math.ceil(remaining / limit * (1.0 - 1e-9))
            sim.set_dt(min(dt, remaining))
            sim.step()
            self._frame_steps.append((sim.dt, *sim.fluid_solver.iterations))
            if beat is not None:
                beat()
        sim.time = end

    def _check(self, frame: dict):
        where = f"step {self.sim.step_count} (frame {self.frames_done}, t = {float(frame['time']):.4f} s)"
        for key in ("fluid_x", "fluid_v", "cloth_x"):
            if not np.all(np.isfinite(frame[key])):
                raise SimulationUnstable(f"simulation unstable: non-finite {key} at {where}")
        grids = [("fluid", self.sim.fluid_grid)]
        if self.sim.coupling is not None:
            grids += [("cloth", g) for g in self.sim.coupling.grids()]
        for name, grid in grids:
            if int(grid.row_overflow.numpy()[0]):
                raise SimulationUnstable(
                    f"simulation unstable: more than {MAX_ROW_POINTS} points in one row of the {name} grid's cells "
                    f"by {where}"
                )
        v = frame["fluid_v"]
        speed = float(np.sqrt((v * v).sum(1).max())) if len(v) else 0.0
        if speed > self.speed_limit:
            raise SimulationUnstable(
                f"simulation unstable: fluid speed {speed:.3g} m/s exceeds the speed of sound "
                f"{self.speed_limit:.3g} m/s at {where}"
            )

    def _frame_stats(self, frame: dict, wall: float) -> dict:
        sim = self.sim
        v = frame["fluid_v"]
        rho = frame["fluid_rho"]
        rho0 = self.model.fluid_rest_density
        force = sim.stat_force_on_cloth.numpy()[0]
        cs = self.model.cloth_solver
        strain = edge_strain(frame["cloth_x"], cs.stat_edges, cs.stat_rest) if len(cs.stat_edges) else np.zeros(1)
        compression = np.maximum(rho.astype(np.float64) - rho0, 0.0) / rho0
        steps = self._frame_steps or [(self.model.dt, 0, 0)] * self.substeps
        substeps = len(steps)
        return {
            "frame": self.frames_done,
            "time": float(frame["time"]),
            "step": sim.step_count,
            "wall_time_s": wall,
            "ms_per_step": 1e3 * wall / substeps,
            "steps": substeps,
            # the fixed step exactly (WCSPH), or the mean of the adaptive ones (DFSPH)
            "dt": float(np.mean([s[0] for s in steps])) if self._frame_steps else float(self.model.dt),
            "dt_min": float(min(s[0] for s in steps)),
            "solver_iterations": float(np.mean([s[1] + s[2] for s in steps])),
            "divergence_iterations": float(np.mean([s[1] for s in steps])),
            "density_iterations": float(np.mean([s[2] for s in steps])),
            "fluid_active_count": int(len(v)),
            "max_speed": float(np.sqrt((v * v).sum(1).max())) if len(v) else 0.0,
            "density_error_mean": float(np.mean(np.abs(rho - rho0)) / rho0) if len(rho) else 0.0,
            "density_error_max": float(np.max(rho - rho0) / rho0) if len(rho) else 0.0,
            # mean and max over the particles of max(rho - rho0, 0) / rho0, the compression SPlisHSPlasH reports
            "compression_mean": float(np.mean(compression)) if len(rho) else 0.0,
            "compression_max": float(np.max(compression)) if len(rho) else 0.0,
            "near_cloth_count": int(sim.stat_near_count.numpy()[0]),
            "force_on_cloth": [float(c) for c in force],
            "force_on_cloth_norm": float(np.linalg.norm(force)),
            "leak_count": int(sim.stat_leak_count.numpy()[0]),
            "crossings_stopped": int(sim.stat_crossing_count.numpy()[0]),
            # edge length / rest - 1 over every triangle edge (cloth.solver.edge_strain)
            "cloth_strain_max": float(strain.max()),
            "cloth_strain_mean": float(strain.mean()),
            **self._contact_stats(),
            **self._intersection_stats(),
            **self._water_stats(frame),
        }

    def _contact_stats(self) -> dict:
        """The cloth's contact solve over the frame: the failsafe's restores, and the colliders' impulse on the cloth
        [N s] (float64 sum), each zeroed for the next frame."""
        sim, out = self.sim, {}
        if sim.cloth_collision is not None:
            cc = sim.cloth_collision
            out["cloth_restores"] = int(cc.restored.numpy().sum())
            cc.restored.zero_()
            # the vertices and edges whose candidate lists overflowed at the frame's end (their extra pairs untested)
            over = [int((c.numpy() > slots).sum()) for c, slots in cc.candidate_slots()]
            out["cloth_candidates_dropped"] = sum(over)
        if sim.colliders is not None and self.model.cloth_vertex_count > 0:
            impulse = sim.colliders.cloth_impulse.numpy().astype(np.float64).sum(axis=0)
            out["collider_impulse_on_cloth"] = [float(c) for c in impulse]
            sim.colliders.cloth_impulse.zero_()
        return out

    def _intersection_stats(self) -> dict:
        """Cloth: the (edge, triangle) pairs of cloth through cloth at the frame (``collision.intersections``)."""
        if self.intersections is None:
            return {}
        return {"cloth_intersections": self.intersections.count(self.sim.state.cloth_x)}

    def _water_stats(self, frame: dict) -> dict:
        """Wet cloth: the water in the particles and in the cloth [kg] (float64 sums), and the counts so far."""
        wet = self.sim.wetting
        if wet is None:
            return {}
        return {
            "water_in_fluid_kg": float(frame["fluid_mass"].astype(np.float64).sum()),
            "water_in_cloth_kg": float(frame["cloth_water"].astype(np.float64).sum()),
            "cloth_saturation_max": float(frame["cloth_saturation"].max()),
            "particles_absorbed": int(wet.absorbed_count.numpy()[0]),
            "particles_dripped": int(wet.drip_count.numpy()[0]),
        }

    def close(self):
        self.sim.close()


def write_stats(out_dir: Path, stats: dict):
    atomic_write_bytes(Path(out_dir) / "stats.json", json.dumps(stats, indent=1).encode())


def run_scene(
    scene: Scene,
    out_dir,
    *,
    frames: int | None = None,
    device: str = "auto",
    particles: int | None = None,
    seed: int | None = None,
    threads: int | None = None,
    recorders: list[Recorder] | None = None,
    progress: bool = False,
    checkpoint_every: int | None = None,
    resume=None,
    options: dict | None = None,
    watchdog=None,
) -> dict:
    """Run ``scene`` for ``frames`` output frames, writing frames and stats.json under ``out_dir``.

    Returns the statistics. On instability raises SimulationUnstable after the recorders have closed and stats.json
    holds the frames completed. ``checkpoint_every`` N saves a checkpoint every N frames (with ``options``, the run
    options a resume needs); ``resume`` (a ``checkpoint.Checkpoint``) continues from it (see ``sphcloth.checkpoint``).
    ``watchdog`` (a ``watchdog.Watchdog``) is started once the model is built and beaten after every step and frame.

    Every module that a recorder's threads, the launcher's workers or the loop itself will use is loaded here, on the
    calling thread, before any of them starts (``sphcloth.runtime``).
    """
    out_dir = Path(out_dir)
    frames = scene.simulation.frames if frames is None else int(frames)
    recorders = [NpzFrameWriter(), *(recorders or [])]
    load_modules(RUN_MODULES)
    for r in recorders:
        r.prepare()
    if progress:
        from tqdm import tqdm
    run = Run(scene, device=device, particles=particles, seed=seed, threads=threads)
    bar = None
    begun: list[Recorder] = []
    started = time.perf_counter()
    try:
        # -- checkpoints: restore (sphcloth.checkpoint) --
        if resume is not None:
            from .checkpoint import restore_checkpoint

            restore_checkpoint(run, resume)
        # -- end checkpoints --
        out_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(out_dir)  # a killed run's half-written names (its whole files stay)
        if watchdog is not None:
            watchdog.start()
            run.heartbeat = watchdog.beat
        info = run_info(scene, run.model, out_dir, frames)
        info["start_frame"] = run.frames_done
        for r in recorders:
            r.begin(info)
            begun.append(r)
        if progress:
            bar = tqdm(
                total=frames * run.substeps,
                initial=run.frames_done * run.substeps,
                unit="step",
                desc=scene.name,
                dynamic_ncols=True,
            )
        for _ in range(run.frames_done, frames):
            frame = run.advance_frame()
            for r in recorders:
                r.log_frame(frame)
            write_stats(out_dir, run.stats)
            # -- checkpoints: save (sphcloth.checkpoint) --
            if checkpoint_every and run.frames_done % checkpoint_every == 0:
                from .checkpoint import save_checkpoint

                save_checkpoint(run, out_dir, options=options, recorders=recorders)
            # -- end checkpoints --
            if watchdog is not None:
                watchdog.beat()
            if bar is not None:
                last = run.stats["frames"][-1]
                bar.update(run.substeps)
                bar.set_postfix(frame=last["frame"], particles=last["fluid_active_count"], leaks=last["leak_count"])
    finally:
        if bar is not None:
            bar.close()
        for r in begun:
            r.end()
        if out_dir.is_dir():
            run.stats["wall_time_s"] = time.perf_counter() - started
            run.stats["frames_written"] = run.frames_done
            write_stats(out_dir, run.stats)
        run.close()
        if watchdog is not None:
            watchdog.stop()
    return run.stats


def summarize(stats: dict) -> str:
    f = stats["frames"]
    if not f:
        return "no frames"
    ms = sorted(x["ms_per_step"] for x in f)
    median = ms[len(ms) // 2]
    leaks = sum(x["leak_count"] for x in f)
    summary = (
        f"{stats['scene']} on {stats['device']}: {len(f)} frames, {f[-1]['step']} steps, "
        f"{f[-1]['fluid_active_count']} fluid particles, {stats['cloth_vertex_count']} cloth vertices; "
        f"median {median:.2f} ms/step ({1e3 / median if median > 0 else math.inf:.0f} steps/s); "
        f"max speed {max(x['max_speed'] for x in f):.3g} m/s; "
        f"max density error {100 * max(x['density_error_max'] for x in f):.2f} %; leaks {leaks}"
    )
    crossed = [x["frame"] for x in f if x.get("cloth_intersections", 0)]
    if crossed:
        summary += (
            f"\nwarning: cloth intersects itself or another cloth in {len(crossed)} frames (first: frame "
            f"{crossed[0]}); see docs/limitations.md"
        )
    return summary
