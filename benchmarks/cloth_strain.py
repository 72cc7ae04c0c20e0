"""Edge strain of a shipped scene's cloth per frame, with cloth-model keys overridden.

    python benchmarks/cloth_strain.py drops 4096 16 '{"max_strain": 0.1, "strain_iterations": 8}'
    python benchmarks/cloth_strain.py drops 4096 16 paper     # the paper's cloth model (bench.PAPER_CLOTH)

prints, per frame, cloth_strain_max and cloth_strain_mean (stats.json's), ms per step, the lowest cloth vertex and the
coupling's leak count, then the worst strain over the run.
"""

import json
import sys
import time

from sphcloth import Run, load_scene
from sphcloth.bench import PAPER_CLOTH
from sphcloth.runtime import init_warp


def main(name: str, particles: int, frames: int, overrides: dict):
    init_warp(verbose=False)
    scene = load_scene(name)
    scene = scene.model_copy(update={"cloth": [c.model_copy(update=overrides) for c in scene.cloth]})
    run = Run(scene, device="cpu", particles=particles)
    start, worst = time.perf_counter(), 0.0
    try:
        for k in range(frames):
            frame = run.advance_frame()
            st = run.stats["frames"][-1]
            worst = max(worst, st["cloth_strain_max"])
            print(
                f"frame {k}: strain max {st['cloth_strain_max']:.3f} mean {st['cloth_strain_mean']:.4f}, "
                f"{st['ms_per_step']:.1f} ms/step, lowest cloth z {frame['cloth_x'][:, 2].min():.3f} m, "
                f"leaks {st['leak_count']}",
                flush=True,
            )
    finally:
        run.close()
    print(f"worst strain {worst:.3f}; {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    given = sys.argv[4] if len(sys.argv) > 4 else "{}"
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), PAPER_CLOTH if given == "paper" else json.loads(given))
