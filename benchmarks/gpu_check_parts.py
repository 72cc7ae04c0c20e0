"""The parts of ``gpu_check.py``, one per process: ``python gpu_check_parts.py PART --device D --work DIR [--small]``.

Each part writes ``DIR/PART.json`` as it goes (a part stopped at its limit keeps what it finished): its results,
``brief`` (one line for the summary), and ``failures`` (checks that did not hold) or ``skipped`` (why it could not run
here). The CPU-against-CUDA tolerances are in ``TOLERANCES``; ``compare`` says why they are what they are.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import importlib.metadata
import importlib.util
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from gpu_check import BENCH_SCENES  # noqa: E402

PACKAGES = (
    "warp-lang numpy pydantic pydantic-core typing-extensions tqdm plyfile meshio usd-core vtk pyvista imageio "
    "imageio-ffmpeg pytest pytest-timeout hypothesis tomli-w"
).split()

TARGETS = [("pour", 65536, 3000.0), ("pour", 1048576, 250.0), ("pour-water", 1048576, 100.0)]
"""(scene, particles, median steps/s the issue asks of an H100)."""

TEST_FILES = (
    "test_sph_kernels test_grid test_fluid_verification test_dfsph test_coupling test_coupling_exact test_wetting "
    "test_dfsph_wet test_cloth test_cloth_models test_cloth_collision test_colliders test_dfsph_colliders "
    "test_dam_break test_bench test_checkpoint"
).split()
"""Test modules that build their models through ``ModelBuilder.finalize`` (which ``--device`` redirects), most
basic first; the rest are about the CPU launcher, the command line in subprocesses, rendering or sweeps."""
SMALL_TESTS = ["tests/test_sph_kernels.py", "tests/test_grid.py::test_neighbours_survive_cell_reordering"]

TOLERANCES = {
    "fluid_count_rel": 0.0,
    "wet_fluid_count_rel": 0.02,
    "mass_rel": 1e-5,
    "momentum_rel": 0.05,
    "centroid_spacings": 0.25,
    "kinetic_energy_rel": 0.10,
    "density_error_abs": 0.01,
}
"""CUDA against CPU, frame by frame. Both run the same float32 kernels, but neighbour sums run in another order (the
grid's cell rows are filled by atomics on CUDA), NVCC fuses multiply-adds that the CPU's compiler may not, and the
cloth's reactions are scattered by atomics: every step differs at round-off (1e-7 relative), and a particle flow is
chaotic, so single particles part ways within frames. Counts and mass do not depend on any of this: emission is timed
on the host, the mass of a particle is a constant (wet cloth moves mass between particles and cloth, so there the
total is compared and the count of particles absorbed may differ by a few). Momentum (against sum m|v|, which does
not cancel), the centroids (in particle spacings), the kinetic energy and the mean density error are means over all
particles, which stay close while single particles do not: their bounds are a few times what round-off grown over a
few frames can give, and far below what a wrong kernel (a lost force, a missed neighbour) makes."""


def save(work: Path, name: str, result: dict):
    path = work / f"{name}.json"
    path.with_suffix(".tmp").write_text(json.dumps(result, indent=1, default=float))
    path.with_suffix(".tmp").replace(path)


def init_warp():
    import warp as wp

    wp.config.quiet = True
    wp.init()
    return wp


def commit() -> str:
    if os.environ.get("SPHCLOTH_COMMIT"):
        return os.environ["SPHCLOTH_COMMIT"]
    try:
        done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
        return done.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def part_info(args, result):
    """(a) The device, driver, toolkit and Warp, and which packages are here (what the other parts can use)."""
    wp = init_warp()
    from warp._src.context import runtime

    d = wp.get_device(args.device)
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    env = {
        "device": str(d),
        "device_name": d.name,
        "arch": getattr(d, "arch", None),
        "sm_count": getattr(d, "sm_count", None),
        "total_memory_bytes": getattr(d, "total_memory", None),
        "warp_version": wp.config.version,
        "cuda_toolkit": ".".join(map(str, runtime.toolkit_version)) if runtime.toolkit_version else None,
        "cuda_driver": ".".join(map(str, runtime.driver_version)) if runtime.driver_version else None,
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "commit": commit(),
        "packages": versions,
    }
    if shutil.which("nvidia-smi"):
        query = "name,driver_version,memory.total,clocks.max.sm,power.limit,pstate"
        done = subprocess.run(
            ["nvidia-smi", f"--query-gpu={query}", "--format=csv,noheader"], capture_output=True, text=True, timeout=20
        )
        env["nvidia_smi"] = done.stdout.strip() or done.stderr.strip()
    result["environment"] = env
    result["brief"] = f"{env['device_name']}, Warp {env['warp_version']}, driver {env['cuda_driver']}"
    if args.device.startswith("cuda") and not d.is_cuda:
        result["failures"] = [f"device {args.device} is {d}"]


def sphcloth_kernel_modules(result) -> list[str]:
    """Import every sphcloth module that imports here; the names of those that could not (missing packages)."""
    import pkgutil

    import sphcloth

    missing = []
    for info in pkgutil.walk_packages(sphcloth.__path__, "sphcloth."):
        if info.name.startswith(("sphcloth.viewer", "sphcloth.sweeps")):
            continue  # the live viewer and Ray sweeps: no kernels of their own
        try:
            importlib.import_module(info.name)
        except Exception as e:  # noqa: BLE001 - a missing optional package is reported, not fatal
            missing.append(f"{info.name}: {type(e).__name__}: {e}")
    result["not_imported"] = missing
    return missing


def part_compile(args, result):
    """Every sphcloth kernel module compiled for the devices the later parts use, many modules at once: a part's
    later subprocesses then load them from Warp's kernel cache instead of compiling them one by one."""
    wp = init_warp()
    from warp._src.context import user_modules

    sphcloth_kernel_modules(result)
    modules = [m for name, m in user_modules.items() if name.startswith("sphcloth")]
    devices = sorted({"cpu", args.device})
    workers = min(16, os.cpu_count() or 1)
    start = time.perf_counter()
    wp.force_load(device=devices, modules=modules, max_workers=workers)
    result.update(modules=len(modules), devices=devices, workers=workers, seconds=time.perf_counter() - start)
    result["brief"] = f"{len(modules)} modules on {', '.join(devices)} in {result['seconds']:.1f} s ({workers} threads)"


def bench_case(scene: str, particles: int, device: str, steps: int, repeats: int) -> dict:
    """One bench row (``sphcloth.bench.BenchCase``), timed with the CUDA graph and then without it on the same case,
    with the mempool's growth over the build as a second measure of memory."""
    import warp as wp

    from sphcloth.bench import BenchCase

    cuda = wp.get_device(device).is_cuda
    gc.collect()  # the last case's arrays go back to the pool before this one is measured
    before = wp.get_mempool_used_mem_current(device) if cuda else None
    start = time.perf_counter()
    case = BenchCase(scene, particles, device=device, steps=steps, threads=None)
    build_s = time.perf_counter() - start
    used = wp.get_mempool_used_mem_current(device) - before if cuda else None
    graph = case.graph
    graph_ms = None
    if graph is not None:
        for _ in range(repeats):
            case.time()
        graph_ms = sorted(1e3 * t for t in case.times)
        case.graph, case.times, case.simulated = None, [], []
    for _ in range(repeats):
        case.time()
    row = case.finish()  # eager times, per-phase breakdown, bench's byte count
    row.update(
        requested_particles=particles,
        build_s=build_s,
        cuda_graph=graph is not None,
        eager_ms_per_step_median=row["ms_per_step_median"],
        eager_steps_per_s=row["steps_per_s"],
        mempool_bytes=used,
        mempool_bytes_per_particle=None if used is None else used / max(row["particles"], 1),
        # the process's high-water mark so far: the largest case of the part
        mempool_high_bytes=wp.get_mempool_used_mem_high(device) if cuda else None,
    )
    if graph_ms is not None:
        row["graph_ms_per_step_median"] = graph_ms[len(graph_ms) // 2]
        row["graph_ms_per_step_min"] = graph_ms[0]
        row["graph_steps_per_s"] = 1e3 / row["graph_ms_per_step_median"]
    best = row.get("graph_steps_per_s", row["eager_steps_per_s"])
    row["best_steps_per_s"] = best
    return row


def bench_settings(particles: int, small: bool) -> tuple[int, int]:
    """(steps per repeat, repeats): enough steps that a graph replay times well above the launch jitter."""
    if small:
        return 2, 1
    return (100, 5) if particles <= 65536 else (50, 3) if particles <= 262144 else (20, 3)


def run_bench(args, result, cases):
    init_warp()
    result["rows"], result["errors"] = [], []
    for scene, n, target in cases:
        size = 1024 if args.small else n
        steps, repeats = bench_settings(size, args.small)
        try:
            row = bench_case(scene, size, args.device, steps, repeats)
        except Exception as e:  # noqa: BLE001 - one row's failure (out of memory, say) is reported, the rest run
            result["errors"].append(f"{scene} at {size}: {type(e).__name__}: {e}")
            print(f"bench {scene} at {size}: {result['errors'][-1]}", flush=True)
        else:
            if target is not None:
                row["target_steps_per_s"] = target
                row["target_met"] = row["best_steps_per_s"] >= target
            result["rows"].append(row)
            print(f"bench {scene} at {size}: {row['best_steps_per_s']:.0f} steps/s", flush=True)
        save(args.work, args.part, result)
    result["brief"] = ", ".join(f"{r['scene']}@{r['particles']} {r['best_steps_per_s']:.0f}/s" for r in result["rows"])
    if result["errors"]:
        result["failures"] = result["errors"]


def part_bench_targets(args, result):
    """(d) The three speeds the issue sets as targets, first: whatever else runs out of time, these are measured."""
    run_bench(args, result, TARGETS)


def part_bench_size(args, result):
    """(d) Every bench scene at one particle count (those of ``bench-targets`` not timed twice)."""
    n = int(args.part.split("-")[1])
    done = {(s, p) for s, p, _ in TARGETS}
    cases = [(s, n, None) for s in BENCH_SCENES if (s, n) not in done]
    if args.small and n != 65536:
        cases = cases[:2]  # the dry run: every scene is timed once at 65,536, two do for the other sizes
    run_bench(args, result, cases)


def frame_summary(frame: dict, stats: dict, spacing: float) -> dict:
    m = frame["fluid_mass"].astype(np.float64)
    v = frame["fluid_v"].astype(np.float64)
    x = frame["fluid_x"].astype(np.float64)
    total = m.sum()
    out = {
        "fluid_count": len(m),
        "fluid_mass": total,
        "momentum": (m[:, None] * v).sum(0).tolist(),
        "momentum_scale": float((m * np.linalg.norm(v, axis=1)).sum()),
        "centroid": ((m[:, None] * x).sum(0) / max(total, 1e-30)).tolist(),
        "kinetic_energy": float(0.5 * (m * (v * v).sum(1)).sum()),
        "cloth_centroid": frame["cloth_x"].astype(np.float64).mean(0).tolist() if len(frame["cloth_x"]) else None,
        "leak_count": stats["leak_count"],
        "density_error_mean": stats["density_error_mean"],
        "max_speed": stats["max_speed"],
        "spacing": spacing,
    }
    if "cloth_water" in frame:
        out["water_total"] = total + float(frame["cloth_water"].astype(np.float64).sum())
    return out


def scene_frames(scene_name: str, device: str, particles: int, frames: int) -> list[dict]:
    from sphcloth.run import Run
    from sphcloth.scene import load_scene

    run = Run(load_scene(scene_name), device=device, particles=particles)
    try:
        summaries = []
        for _ in range(frames):
            frame = run.advance_frame()
            summaries.append(frame_summary(frame, run.stats["frames"][-1], run.model.fluid_spacing))
        return summaries
    finally:
        run.close()


def frame_differences(a: dict, b: dict) -> dict:
    """How far frame ``b`` is from frame ``a``, in the units of ``TOLERANCES``."""
    s = a["spacing"]
    mass = "water_total" if "water_total" in a else "fluid_mass"
    out = {
        "fluid_count_rel": abs(a["fluid_count"] - b["fluid_count"]) / max(a["fluid_count"], 1),
        "mass_rel": abs(a[mass] - b[mass]) / max(a[mass], 1e-30),
        "momentum_rel": float(np.linalg.norm(np.subtract(a["momentum"], b["momentum"])))
        / max(a["momentum_scale"], 1e-30),
        "centroid_spacings": float(np.linalg.norm(np.subtract(a["centroid"], b["centroid"]))) / s,
        "kinetic_energy_rel": abs(a["kinetic_energy"] - b["kinetic_energy"]) / max(a["kinetic_energy"], 1e-30),
        "density_error_abs": abs(a["density_error_mean"] - b["density_error_mean"]),
        "cloth_centroid_spacings": 0.0,
        "leaks": a["leak_count"] + b["leak_count"],
    }
    if a["cloth_centroid"] is not None:
        out["cloth_centroid_spacings"] = (
            float(np.linalg.norm(np.subtract(a["cloth_centroid"], b["cloth_centroid"]))) / s
        )
    return out


def compare_frames(scene: str, cpu: list[dict], gpu: list[dict]) -> tuple[dict, list[str]]:
    """The largest differences over the frames (leaks: their sum), against ``TOLERANCES``; the checks that failed."""
    t = TOLERANCES
    frames = [frame_differences(a, b) for a, b in zip(cpu, gpu, strict=True)]
    worst = {k: max(f[k] for f in frames) for k in frames[0]}
    worst["leaks"] = sum(f["leaks"] for f in frames)
    bounds = {
        "fluid_count_rel": t["wet_fluid_count_rel"] if "water_total" in cpu[0] else t["fluid_count_rel"],
        "mass_rel": t["mass_rel"],
        "momentum_rel": t["momentum_rel"],
        "centroid_spacings": t["centroid_spacings"],
        "cloth_centroid_spacings": t["centroid_spacings"],
        "kinetic_energy_rel": t["kinetic_energy_rel"],
        "density_error_abs": t["density_error_abs"],
        "leaks": 0,
    }
    failures = [f"{scene}: {k} {worst[k]:.3g} > {bound}" for k, bound in bounds.items() if worst[k] > bound]
    return worst, failures


def part_compare(args, result):
    """(c) Each bench scene for a few frames at a small size on CPU and on ``--device``, compared frame by frame."""
    init_warp()
    particles, frames = (1024, 1) if args.small else (4096, 5)
    # the dry run: the DFSPH solver and the wet cloth's water balance, the two paths of their own here
    scenes = ("pour-water", "wet") if args.small else BENCH_SCENES
    result.update(particles=particles, frames=frames, tolerances=TOLERANCES, scenes={}, failures=[])
    for scene in scenes:
        try:
            cpu = scene_frames(scene, "cpu", particles, frames)
            gpu = scene_frames(scene, args.device, particles, frames)
        except Exception as e:  # noqa: BLE001 - a scene that does not run is a finding; the others still run
            result["failures"].append(f"{scene}: {type(e).__name__}: {e}")
            continue
        worst, failures = compare_frames(scene, cpu, gpu)
        result["scenes"][scene] = {"worst": worst, "cpu_last": cpu[-1], "device_last": gpu[-1]}
        result["failures"] += failures
        save(args.work, args.part, result)
        print(f"compare {scene}: " + ", ".join(f"{k} {v:.3g}" for k, v in worst.items()), flush=True)
    result["brief"] = f"{len(result['scenes'])} scenes compared, {len(result['failures'])} checks failed"


def part_tests(args, result):
    """(b) The device-independent tests with ``--device`` (tests/conftest.py); the outcome of every test."""
    selection = SMALL_TESTS if args.small else [f"tests/{name}.py" for name in TEST_FILES]
    command = [sys.executable, "-m", "pytest", "-v", "-p", "no:cacheprovider", "-o", "addopts=", "--device"]
    command += [args.device, f"--junitxml={args.work / 'tests-junit.xml'}", *selection]
    if importlib.util.find_spec("pytest_timeout") is not None:
        command.append("--timeout=60")  # one hung test does not take the part's whole limit
    missing = [p for p in ("hypothesis", "tomli_w") if importlib.util.find_spec(p) is None]
    result.update(command=" ".join(command[1:]), missing_modules=missing, outcomes={})
    save(args.work, args.part, result)
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pattern = re.compile(r"^(tests/\S+::\S+) (PASSED|FAILED|ERROR|SKIPPED|XFAIL|XPASS)")
    for line in process.stdout:
        print(line, end="", flush=True)
        match = pattern.match(line)
        if match:
            result["outcomes"][match.group(1)] = match.group(2)
            save(args.work, args.part, result)
    result["rc"] = process.wait()
    counts = {}
    for outcome in result["outcomes"].values():
        counts[outcome] = counts.get(outcome, 0) + 1
    result["counts"] = counts
    failed = [k for k, v in result["outcomes"].items() if v in ("FAILED", "ERROR")]
    result["brief"] = ", ".join(f"{v} {k.lower()}" for k, v in sorted(counts.items()))
    if failed or result["rc"] not in (0, 5):
        result["failures"] = failed or [f"pytest exited {result['rc']}"]


def folder_bytes(path: Path) -> int:
    """Bytes of a file, or of every file under a folder (0 where there is none)."""
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else 0


def cli_run(args, out: Path, extra: list[str], frames: int, particles: int | None, limit: float) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    command = [sys.executable, "-m", "sphcloth.cli", "run", "pour", "--device", args.device, "--frames", str(frames)]
    command += ["--out", str(out), "--no-progress", *extra]
    if particles:
        command += ["--particles", str(particles)]
    start = time.perf_counter()
    try:
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=limit)
        rc, output = done.returncode, done.stdout + done.stderr
    except subprocess.TimeoutExpired as e:
        rc, output = f"timeout after {limit:.0f} s", str(e.stdout or "") + str(e.stderr or "")
    wall = time.perf_counter() - start
    print(output, flush=True)
    entry = {"command": " ".join(command[3:]), "rc": rc, "process_wall_s": wall}
    render = re.search(r"median ([\d.]+) ms/frame to render", output)
    entry["video_ms_per_frame"] = float(render.group(1)) if render else None
    skipped = re.search(r"preview: skipped: (.*)", output)
    entry["video_skipped"] = skipped.group(1) if skipped else None
    stats_path = out / "stats.json"
    if stats_path.is_file():
        stats = json.loads(stats_path.read_text())
        f = stats["frames"]
        entry.update(
            run_wall_s=stats.get("wall_time_s"),
            simulation_s=sum(x["wall_time_s"] for x in f),
            frames=len(f),
            steps=f[-1]["step"] if f else 0,
            particles=f[-1]["fluid_active_count"] if f else 0,
            leaks=sum(x["leak_count"] for x in f),
            cuda_graph=stats.get("cuda_graph"),
        )
    entry["bytes"] = {
        name: folder_bytes(out / name) for name in ("frames", "ply", "vtk", "sphcloth.usdc", "preview.mp4", "surface")
    }
    return entry


def part_run(args, result):
    """(e) ``sphcloth run pour`` end to end twice: with no writer but the frames, then with every export the packages
    here allow (and the video where VTK can render): the writers' cost is the difference of the two runs."""
    needs = (("ply", "plyfile"), ("vtk", "meshio"), ("usd", "pxr"))
    formats = [f for f, module in needs if importlib.util.find_spec(module)]
    video = all(importlib.util.find_spec(m) for m in ("pyvista", "vtk", "imageio_ffmpeg"))
    frames, particles = (1, 1024) if args.small else (60, None)
    limit = args.limit / 2 - 2  # each run half of the part's limit
    result.update(export_formats=formats, video=video, frames=frames)
    if not video:
        result["video_skipped"] = "pyvista, vtk or imageio-ffmpeg is not installed here"
    base = cli_run(args, args.work / "run-base", ["--no-video"], frames, particles, limit)
    result["base"] = base
    save(args.work, args.part, result)
    extra = (["--export", ",".join(formats)] if formats else []) + ([] if video else ["--no-video"])
    full = cli_run(args, args.work / "run-full", extra, frames, particles, limit)
    result["full"] = full
    failures = [f"{k}: exit {e['rc']}" for k, e in (("base", base), ("full", full)) if e["rc"] != 0]
    if not failures:
        cost = full["run_wall_s"] - base["run_wall_s"]
        result["writers_s"] = cost
        # the writers keep up when the run with them takes at most 10 % (or 1 s) longer than the run without
        result["writers_keep_up"] = cost <= max(0.1 * base["run_wall_s"], 1.0)
        result["brief"] = (
            f"simulation {base['simulation_s']:.1f} s of {base['run_wall_s']:.1f} s; with {'+'.join(formats) or 'no'} "
            f"exports{' and video' if video else ''} {full['run_wall_s']:.1f} s: writers "
            f"{'keep up' if result['writers_keep_up'] else 'fall behind'}"
        )
    result["failures"] = failures


PARTS = {
    "info": part_info,
    "compile": part_compile,
    "bench-targets": part_bench_targets,
    "compare": part_compare,
    "tests": part_tests,
    "run": part_run,
}


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("part")
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--work", required=True)
    parser.add_argument("--small", action="store_true")
    parser.add_argument("--limit", type=float, default=600.0, help="the part's time limit [s]")
    args = parser.parse_args()
    args.work = Path(args.work)
    result = {"part": args.part, "device": args.device, "small": args.small}
    function = part_bench_size if args.part.startswith("bench-") and args.part != "bench-targets" else PARTS[args.part]
    try:
        function(args, result)
    finally:
        save(args.work, args.part, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
