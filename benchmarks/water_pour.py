"""Wall seconds per simulated second of the pour: WCSPH at 1.5 Pa s (scene ``pour``) against DFSPH at water's
0.001 Pa s (scene ``pour-water``, same nozzle and sheet, XPBD cloth, CFL step).

Each scene runs from the start for FRAMES output frames (the stream falls onto the sheet from frame 7 on) at
PARTICLES particles, REPEATS times on a fresh Run, the scenes in turn; it prints every run's wall time, steps and
the median seconds per simulated second, the median of the rounds' ratios pour-water / pour, and a JSON line with
them. Kernels are compiled before the first timed run. ``--scenes`` picks the scenes; a name ending in ``-no-sheet``
is that scene with its cloth taken out (``pour-water-no-sheet``: the fluid that ``benchmarks/splishsplash_pour.py``
runs in SPlisHSPlasH).

Usage: python benchmarks/water_pour.py [PARTICLES] [FRAMES] [REPEATS] [--scenes pour,pour-water]
       (defaults: 65536 30 3)
"""

import argparse
import json
import statistics
import time

import warp as wp

from sphcloth import Run, load_scene
from sphcloth.scene import parse_scene, parse_toml, shipped_scenes

NO_SHEET = "-no-sheet"


def scene_named(name: str):
    if not name.endswith(NO_SHEET):
        return load_scene(name)
    data = parse_toml(shipped_scenes()[name.removesuffix(NO_SHEET)])
    data.pop("cloth", None)
    data["name"] = name
    return parse_scene(data, source=name)


def run_once(name: str, particles: int, frames: int) -> dict:
    run = Run(scene_named(name), device="cpu", particles=particles)
    start = time.perf_counter()
    for _ in range(frames):
        run.advance_frame()
    wall = time.perf_counter() - start
    stats = run.stats["frames"]
    simulated = frames / run.scene.simulation.frame_rate
    return {
        "wall_s": wall,
        "steps": sum(f.get("steps", run.substeps) for f in stats),
        "per_simulated_s": wall / simulated,
        "leaks": sum(f["leak_count"] for f in stats),
        "max_speed": max(f["max_speed"] for f in stats),
        "particles_end": stats[-1]["fluid_active_count"],
    }


def main(particles: int, frames: int, repeats: int, names: list[str]) -> None:
    wp.init()
    result = {"particles": particles, "frames": frames, "repeats": repeats, "scenes": {}}
    for name in names:
        run_once(name, particles, 1)  # compile and load the kernels
    runs = {name: [] for name in names}
    # in rounds, one run of each scene a round, so a machine whose speed drifts slows them alike
    for _ in range(repeats):
        for name in names:
            r = run_once(name, particles, frames)
            runs[name].append(r)
            print(
                f"{name}: {r['wall_s']:.1f} s wall, {r['steps']} steps, {r['per_simulated_s']:.1f} s per simulated s, "
                f"{r['particles_end']} particles at the end, max speed {r['max_speed']:.2f} m/s, leaks {r['leaks']}",
                flush=True,
            )
    for name in names:
        median = statistics.median(r["per_simulated_s"] for r in runs[name])
        print(f"{name}: median {median:.1f} wall s per simulated s over {repeats} runs", flush=True)
        result["scenes"][name] = {"median_per_simulated_s": median, "runs": runs[name]}
    if "pour" in runs and "pour-water" in runs:
        pairs = zip(runs["pour-water"], runs["pour"], strict=True)
        ratios = [w["per_simulated_s"] / p["per_simulated_s"] for w, p in pairs]
        result["pour_water_over_pour"] = statistics.median(ratios)
        print(f"pour-water / pour, median of the rounds' ratios: {result['pour_water_over_pour']:.2f}")
    print(json.dumps(result))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("particles", type=int, nargs="?", default=65536)
    parser.add_argument("frames", type=int, nargs="?", default=30)
    parser.add_argument("repeats", type=int, nargs="?", default=3)
    parser.add_argument("--scenes", default="pour,pour-water", help="comma-separated; NAME-no-sheet drops the cloth")
    a = parser.parse_args()
    main(a.particles, a.frames, a.repeats, a.scenes.split(","))
