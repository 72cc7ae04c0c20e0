"""sphcloth's ``pour-water-no-sheet`` against SPlisHSPlasH's DFSPH on the same fluid, frame by frame in turn.

``benchmarks/water_pour.py --splishsplash`` runs each solver for the whole second, one after the other; on a machine
whose speed drifts by 1.5-3 times within minutes (this project's CPU machine, a shared host) the rounds' ratios then
spread wider than the margins in question. Here both run at once in two processes but take turns: sphcloth steps one
output frame (1/30 s simulated) while SPlisHSPlasH waits on a pipe, then SPlisHSPlasH steps the same frame while
sphcloth waits (``splishsplash_pour.py --paced``). Each has the machine to itself while it steps, and a drift slower
than a frame or two slows both alike.

    python3 -m venv --copies ENV && ENV/bin/pip install pysplishsplash==2.19.0 numpy   # not a dependency of sphcloth
    LD_PRELOAD=/usr/lib/x86_64-linux-gnu/libGLdispatch.so.0 python benchmarks/splishsplash_paired.py ENV/bin/python \\
        [--particles 65536] [--frames 30] [--repeats 1] [--out OUT] [--json FILE]

Each round starts both from the beginning (SPlisHSPlasH's box volume map is built once and kept in OUT/Cache, outside
the timed frames; sphcloth's kernels are compiled before the first round). It prints every frame's wall seconds of
each and their particle counts, then the round's totals, the ratio of the totals sphcloth / SPlisHSPlasH (wall seconds
per simulated second alike, both simulate the same time) and the quartiles of the frames' ratios; at the end the
median over the rounds and a JSON line (``--json`` writes it to a file too).
"""

import argparse
import json
import os
import statistics
import subprocess
import time

import warp as wp
from water_pour import scene_named

from sphcloth import Run

SCENE = "pour-water-no-sheet"
HERE = os.path.dirname(os.path.abspath(__file__))


class SPlisHSPlasH:
    """``splishsplash_pour.py --paced`` in its own environment: ``frame()`` lets it step one frame and returns its
    report (wall seconds, simulated time, particles)."""

    def __init__(self, python: str, out: str, particles: int, frames: int, frame_rate: float):
        command = [python, os.path.join(HERE, "splishsplash_pour.py"), out, "--particles", str(particles)]
        command += ["--time", repr(frames / frame_rate), "--paced", repr(frame_rate)]
        self.process = subprocess.Popen(
            command, cwd=HERE, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
        )
        self.lines = []
        self._read_until(lambda line: line == "ready")

    def _read_until(self, done) -> str:
        for line in self.process.stdout:
            line = line.strip()
            self.lines.append(line)
            if done(line):
                return line
        code = self.process.wait()
        tail = "\n".join(self.lines[-20:])
        raise RuntimeError(f"SPlisHSPlasH exited with status {code} before its frame:\n{tail}")

    def _cue(self):
        self.process.stdin.write("\n")
        self.process.stdin.flush()

    def frame(self) -> dict:
        self._cue()
        return json.loads(self._read_until(lambda line: line.startswith('{"frame"')))

    def finish(self) -> dict:
        """Let it end the run; its summary (steps, iterations a step, max speed)."""
        self._cue()
        summary = json.loads(self._read_until(lambda line: line.startswith('{"particles"')))
        self.process.stdin.close()
        self.process.wait()
        return summary["runs"][0]


def quartiles(values: list[float]) -> list[float]:
    return statistics.quantiles(values, n=4) if len(values) > 1 else values * 3


def round_once(python: str, out: str, particles: int, frames: int) -> dict:
    run = Run(scene_named(SCENE), device="cpu", particles=particles)
    rate = run.scene.simulation.frame_rate
    other = SPlisHSPlasH(python, out, particles, frames, rate)
    rows = []
    try:
        for k in range(frames):
            start = time.perf_counter()
            run.advance_frame()
            ours = time.perf_counter() - start
            theirs = other.frame()
            row = {
                "frame": k + 1,
                "sphcloth_wall_s": ours,
                "sphcloth_particles": run.stats["frames"][-1]["fluid_active_count"],
                "splishsplash_wall_s": theirs["wall_s"],
                "splishsplash_particles": theirs["particles"],
                "splishsplash_time": theirs["time"],
            }
            rows.append(row)
            print(
                f"frame {k + 1:3d}: sphcloth {ours:6.2f} s ({row['sphcloth_particles']} particles), SPlisHSPlasH "
                f"{theirs['wall_s']:6.2f} s ({theirs['particles']})",
                flush=True,
            )
        summary = other.finish()
    finally:
        if other.process.poll() is None:
            other.process.kill()
    stats = run.stats["frames"]
    ours = sum(r["sphcloth_wall_s"] for r in rows)
    theirs = sum(r["splishsplash_wall_s"] for r in rows)
    ratios = [r["sphcloth_wall_s"] / r["splishsplash_wall_s"] for r in rows]
    result = {
        "sphcloth_wall_s": ours,
        "splishsplash_wall_s": theirs,
        "ratio": ours / theirs,
        "frame_ratio_quartiles": quartiles(ratios),
        "sphcloth_steps": sum(f.get("steps", run.substeps) for f in stats),
        "sphcloth_leaks": sum(f["leak_count"] for f in stats),
        "sphcloth_max_speed": max(f["max_speed"] for f in stats),
        "splishsplash": {key: summary[key] for key in summary if key != "wall_s"},
        "frames": rows,
    }
    print(
        f"round: sphcloth {ours:.1f} s, SPlisHSPlasH {theirs:.1f} s for {frames / rate:.3f} simulated s; ratio "
        f"{result['ratio']:.3f}, the frames' ratios' quartiles {', '.join(f'{q:.3f}' for q in quartiles(ratios))}; "
        f"{result['sphcloth_steps']} and {summary['steps']} steps, {result['sphcloth_leaks']} leaks",
        flush=True,
    )
    return result


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("splishsplash", help="a Python with pysplishsplash")
    parser.add_argument("--particles", type=int, default=65536)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--out", default=os.path.join("out", "splishsplash-pour"), help="SPlisHSPlasH's folder")
    parser.add_argument("--json", help="also write the JSON line to this file")
    a = parser.parse_args()
    if not os.path.exists(a.splishsplash):
        parser.error(f"splishsplash: no interpreter at {a.splishsplash!r}")
    wp.init()
    warm = Run(scene_named(SCENE), device="cpu", particles=a.particles)
    warm.advance_frame()  # compile and load the kernels outside the timed frames
    rounds = [round_once(a.splishsplash, os.path.abspath(a.out), a.particles, a.frames) for _ in range(a.repeats)]
    median = statistics.median(r["ratio"] for r in rounds)
    print(f"sphcloth / SPlisHSPlasH, frame by frame in turn: median {median:.3f} over {a.repeats} rounds", flush=True)
    result = {"particles": a.particles, "frames": a.frames, "scene": SCENE, "median_ratio": median, "rounds": rounds}
    line = json.dumps(result)
    print(line)
    if a.json:
        with open(a.json, "w") as f:
            f.write(line + "\n")


if __name__ == "__main__":
    main()
