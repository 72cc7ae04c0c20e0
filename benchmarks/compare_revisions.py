"""Wall time a step of the working tree against another revision, in one process, stepped in alternation.

On a shared 2-core machine whose speed drifts by 1.5-2.5 times within minutes, runs one after the other compare the
machine's moods as much as the code. Here both versions simulate the same scene side by side (the other revision's
``src/sphcloth``, from ``git archive``, imported as ``sphcloth_base``), and blocks of steps alternate between them, so
a drift slows both alike: the median over blocks of the ratio new / base is the measure. Both take the same time steps
(each its own CFL step from identical states, when the change keeps them identical); the particle counts are printed
at the end to show they stayed together.

Usage: python benchmarks/compare_revisions.py REV [--scene NAME] [--particles N] [--warmup FRAMES] [--blocks B]
    [--steps S]   (defaults: pour-water-no-sheet, 65536, 20 frames, 80 blocks of 2 steps)
"""

import argparse
import importlib
import io
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import warp as wp
from water_pour import scene_named

import sphcloth

ROOT = Path(__file__).resolve().parents[1]


def import_revision(rev: str, into: Path):
    """``src/sphcloth`` at ``rev`` as the package ``sphcloth_base`` (its kernel modules renamed with it)."""
    archive = subprocess.run(["git", "archive", rev, "src/sphcloth"], cwd=ROOT, capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    package = into / "sphcloth_base"
    (into / "src" / "sphcloth").rename(package)
    for source in package.rglob("*.py"):
        text = source.read_text()
        if '"sphcloth.' in text:  # the module names the simulator loads on its own thread
            source.write_text(text.replace('"sphcloth.', '"sphcloth_base.'))
    sys.path.insert(0, str(into))
    return importlib.import_module("sphcloth_base")


def step(run):
    sim = run.sim
    if sim.fluid_solver.adaptive:
        sim.set_dt(sim.fluid_solver.stable_dt())
    sim.step()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("rev")
    parser.add_argument("--scene", default="pour-water-no-sheet")
    parser.add_argument("--particles", type=int, default=65536)
    parser.add_argument("--warmup", type=int, default=20, help="frames both run before the timing")
    parser.add_argument("--blocks", type=int, default=80)
    parser.add_argument("--steps", type=int, default=2, help="steps a block")
    a = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = import_revision(a.rev, Path(tmp))
        wp.init()
        runs = {
            "base": base.Run(scene_named(a.scene), device="cpu", particles=a.particles),
            "new": sphcloth.Run(scene_named(a.scene), device="cpu", particles=a.particles),
        }
        for run in runs.values():
            for _ in range(a.warmup):
                run.advance_frame()
        times = {name: [] for name in runs}
        order = list(runs)
        for block in range(a.blocks):
            for name in order if block % 2 == 0 else order[::-1]:
                started = time.perf_counter()
                for _ in range(a.steps):
                    step(runs[name])
                times[name].append(1e3 * (time.perf_counter() - started) / a.steps)
    ratios = [n / b for n, b in zip(times["new"], times["base"], strict=True)]
    q1, q2, q3 = statistics.quantiles(ratios, n=4)
    print(f"{a.scene} at {a.particles}, {a.warmup} frames in, {a.blocks} blocks of {a.steps} steps against {a.rev}")
    for name, values in times.items():
        count = int(runs[name].sim.state_0.fluid_active_count.numpy()[0])
        print(f"  {name:4s} median {statistics.median(values):7.2f} ms a step, {count} particles at the end")
    print(f"  new / base by block: median {q2:.3f} (quartiles {q1:.3f}, {q3:.3f})")


if __name__ == "__main__":
    main()
