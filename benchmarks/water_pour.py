"""Wall seconds per simulated second of the pour: WCSPH at 1.5 Pa s (scene ``pour``) against DFSPH at water's
0.001 Pa s (scene ``pour-water``, same nozzle and sheet, XPBD cloth, CFL step).

Each scene runs from the start for FRAMES output frames (the stream falls onto the sheet from frame 7 on) at
PARTICLES particles, REPEATS times on a fresh Run, the scenes in turn; it prints every run's wall time, steps and
the median seconds per simulated second, the median of the rounds' ratios pour-water / pour, and a JSON line with
them. Kernels are compiled before the first timed run. ``--scenes`` picks the scenes; a name ending in ``-no-sheet``
is that scene with its cloth taken out (``pour-water-no-sheet``: the fluid that ``benchmarks/splishsplash_pour.py``
runs in SPlisHSPlasH).

``--splishsplash PYTHON`` adds to each round one run of ``benchmarks/splishsplash_pour.py`` under that interpreter (an
environment with pysplishsplash, ``--splishsplash-out`` its folder; ``LD_PRELOAD`` passes through), for the same
simulated time, and prints the median of the rounds' ratios pour-water-no-sheet / SPlisHSPlasH.

Usage: python benchmarks/water_pour.py [PARTICLES] [FRAMES] [REPEATS] [--scenes pour,pour-water]
       [--splishsplash ENV/bin/python] [--splishsplash-out OUT]    (defaults: 65536 30 3)
"""

import argparse
import json
import os
import statistics
import subprocess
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


def run_splishsplash(python: str, out: str, particles: int, seconds: float) -> dict:
    """One run of ``splishsplash_pour.py`` in its own environment; its JSON line's run."""
    script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "splishsplash_pour.py")
    command = [python, script, out, "--particles", str(particles), "--time", str(seconds)]
    done = subprocess.run(command, capture_output=True, text=True, check=True, cwd=os.path.dirname(script))
    return json.loads(done.stdout.strip().splitlines()[-1])["runs"][0]


def main(particles: int, frames: int, repeats: int, names: list[str], splishsplash=None, out=None) -> None:
    wp.init()
    result = {"particles": particles, "frames": frames, "repeats": repeats, "scenes": {}}
    for name in names:
        run_once(name, particles, 1)  # compile and load the kernels
    runs = {name: [] for name in names}
    if splishsplash:
        runs["splishsplash"] = []
    seconds = frames / load_scene("pour-water").simulation.frame_rate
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
        if splishsplash:
            r = run_splishsplash(splishsplash, out, particles, seconds)
            runs["splishsplash"].append(r)
            print(
                f"SPlisHSPlasH: {r['wall_s']:.1f} s wall, {r['steps']} steps, {r['per_simulated_s']:.1f} s per "
                f"simulated s, {r['particles_end']} particles at the end, max speed {r['max_speed']:.2f} m/s",
                flush=True,
            )
    names = list(runs)
    for name in names:
        median = statistics.median(r["per_simulated_s"] for r in runs[name])
        print(f"{name}: median {median:.1f} wall s per simulated s over {repeats} runs", flush=True)
        result["scenes"][name] = {"median_per_simulated_s": median, "runs": runs[name]}
    if "pour" in runs and "pour-water" in runs:
        pairs = zip(runs["pour-water"], runs["pour"], strict=True)
        ratios = [w["per_simulated_s"] / p["per_simulated_s"] for w, p in pairs]
        result["pour_water_over_pour"] = statistics.median(ratios)
        print(f"pour-water / pour, median of the rounds' ratios: {result['pour_water_over_pour']:.2f}")
    if "splishsplash" in runs and "pour-water-no-sheet" in runs:
        pairs = zip(runs["pour-water-no-sheet"], runs["splishsplash"], strict=True)
        ratios = [w["per_simulated_s"] / s["per_simulated_s"] for w, s in pairs]
        result["no_sheet_over_splishsplash"] = statistics.median(ratios)
        result["no_sheet_over_splishsplash_rounds"] = ratios
        print(f"pour-water-no-sheet / SPlisHSPlasH, median of the rounds' ratios: {statistics.median(ratios):.2f}")
    print(json.dumps(result))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("particles", type=int, nargs="?", default=65536)
    parser.add_argument("frames", type=int, nargs="?", default=30)
    parser.add_argument("repeats", type=int, nargs="?", default=3)
    parser.add_argument("--scenes", default="pour,pour-water", help="comma-separated; NAME-no-sheet drops the cloth")
    parser.add_argument("--splishsplash", help="a Python with pysplishsplash: one SPlisHSPlasH pour a round")
    parser.add_argument("--splishsplash-out", default=os.path.join("out", "splishsplash-pour"))
    a = parser.parse_args()
    if a.splishsplash and not os.path.exists(a.splishsplash):
        parser.error(f"--splishsplash: no interpreter at {a.splishsplash!r}")
    main(a.particles, a.frames, a.repeats, a.scenes.split(","), a.splishsplash, os.path.abspath(a.splishsplash_out))
