"""The fluid surface methods (``sphcloth.render.SURFACE_METHODS``) on one frame: time per frame and a picture each.

    .venv/bin/python benchmarks/surface.py [--scene drops] [--particles 65536] [--frames 12] [--repeats 3]
                                           [--out docs/images] [--json benchmarks/surface-cpu.json]

Runs the scene on the CPU to the given frame (or reads ``--frame FILE``, a ``frames/frame_NNNNN.npz`` of a run), then
meshes that frame's fluid with each method: one warm-up (compilation and thread pools excluded), then ``--repeats``
timed extractions, median and range. Renders each mesh with the preview's renderer (``--surface`` frames of
``preview.mp4``) to ``OUT/surface-<method>.png``, and prints one table row per method.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np

from sphcloth import Run, load_scene
from sphcloth.render import SURFACE_METHODS
from sphcloth.render.surface import load_surface_kernels, make_surface_mesher
from sphcloth.render.video import SceneRenderer, encode_png
from sphcloth.run import run_info
from sphcloth.runtime import init_warp


def frame_of_run(scene_name: str, particles: int, frames: int) -> tuple[dict, dict]:
    scene = load_scene(scene_name)
    run = Run(scene, device="cpu", particles=particles)
    try:
        for _ in range(frames):
            frame = run.advance_frame()
        return {k: np.array(v) for k, v in frame.items() if isinstance(v, np.ndarray)}, run_info(
            scene, run.model, None, frames
        )
    finally:
        run.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="drops")
    parser.add_argument("--particles", type=int, default=65536)
    parser.add_argument("--frames", type=int, default=12, help="frames to run before meshing the last one")
    parser.add_argument("--frame", type=Path, help="mesh this frame file of a run of --scene instead")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    init_warp(verbose=False)
    for method in SURFACE_METHODS:
        load_surface_kernels(method=method)  # on the main thread, as the recorders do
    if args.frame:
        with np.load(args.frame) as f:
            frame = {k: f[k] for k in f.files}
        scene = load_scene(args.scene)
        run = Run(scene, device="cpu", particles=len(frame["fluid_x"]))
        info = run_info(scene, run.model, None, 1)
        run.close()
    else:
        frame, info = frame_of_run(args.scene, args.particles, args.frames)
    x = frame["fluid_x"][frame["fluid_mass"] > 0] if "fluid_mass" in frame else frame["fluid_x"]
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for method in SURFACE_METHODS:
        mesher = make_surface_mesher(info["spacing"], method)
        mesh = mesher.extract(x)
        seconds = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            mesh = mesher.extract(x)
            seconds.append(time.perf_counter() - start)
        renderer = SceneRenderer(info, surface=True)
        picture = args.out / f"surface-{method}.png"
        picture.write_bytes(encode_png(renderer.render(frame, mesh)))
        renderer.close()
        rows.append(
            {
                "method": method,
                "particles": len(x),
                "seconds_median": statistics.median(seconds),
                "seconds_min": min(seconds),
                "seconds_max": max(seconds),
                "triangles": len(mesh[1]),
                "picture": str(picture),
            }
        )
        r = rows[-1]
        spread = f"{r['seconds_median']:.2f} ({r['seconds_min']:.2f}-{r['seconds_max']:.2f})"
        print(f"| {method} | {r['particles']:,} | {spread} | {r['triangles']:,} | {picture} |", flush=True)
    if args.json:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        meta = {"scene": args.scene, "frame": str(args.frame) if args.frame else args.frames, "repeats": args.repeats}
        meta |= {"commit": commit, "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count()}
        args.json.write_text(json.dumps({**meta, "methods": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
