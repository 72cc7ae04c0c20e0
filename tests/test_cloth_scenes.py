"""The shipped scenes' cloth is fabric, not rubber: strain limited in every frame, from the frame files themselves.

Reference: strain limiting (``max_strain``, Provot 1995) bounds each triangle edge at (1 + max_strain) x rest after
every step; the fluid pushes again within the next step before the limit is applied, and the scenes' 8 sweeps a step
are a bounded iteration, so the frames may exceed the bound by a little: the issue's tolerance is 2 % of strain. The
strain is measured here from each frame file's ``cloth_x`` and ``cloth_tri`` against the scene's rest shape (the
sheet as built, before any step), independently of the run's own ``cloth_strain_max``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import SLOW

from sphcloth import load_scene
from sphcloth.builder import ModelBuilder
from sphcloth.cloth.solver import triangle_edges
from sphcloth.scene import build_model_builder, shipped_scenes

TOLERANCE = 0.02
CLOTH_SCENES = [name for name in shipped_scenes() if load_scene(name).cloth]


def rest_shape(name: str, particles: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cloth as built (vertices, triangles) and each vertex's ``max_strain``, before any step."""
    scene = load_scene(name)
    builder: ModelBuilder = build_model_builder(scene, particles=particles)
    model = builder.finalize("cpu")
    limit = np.concatenate(
        [np.full(len(built.x), cloth.max_strain) for cloth, built in zip(scene.cloth, model.cloth_sheets, strict=True)]
    )
    return model.cloth_x0.astype(np.float64), model.cloth_tri_np, limit


def frame_strain(frame_file: Path, x0: np.ndarray, limit: np.ndarray) -> tuple[float, float]:
    """A frame's largest edge strain (length / rest - 1), and its largest excess over the edge's max_strain."""
    with np.load(frame_file) as f:
        x, tri = f["cloth_x"].astype(np.float64), f["cloth_tri"]
    edges = triangle_edges(tri)
    rest = np.linalg.norm(x0[edges[:, 1]] - x0[edges[:, 0]], axis=1)
    strain = np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1) / rest - 1.0
    return float(strain.max()), float(np.max(strain - limit[edges[:, 0]]))


def run_scene(name: str, particles: int, frames: int | None, out: Path) -> dict:
    args = ["run", name, "--particles", str(particles), "--out", str(out), "--device", "cpu"]
    args += ["--no-video", "--no-progress"] + (["--frames", str(frames)] if frames else [])
    # a run at 65,536 takes 1-1.5 h on a 2-core CPU (fold: 5,359 s for 90 frames, partly beside other runs)
    command = [sys.executable, "-m", "sphcloth.cli", *args]
    result = subprocess.run(command, capture_output=True, text=True, timeout=4 * 3600)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads((out / "stats.json").read_text())


def check_scene(name: str, particles: int, frames: int | None, out: Path):
    stats = run_scene(name, particles, frames, out)
    x0, _, limit = rest_shape(name, particles)
    files = sorted((out / "frames").glob("frame_*.npz"))
    assert len(files) == len(stats["frames"]) > 0
    strain, over = np.array([frame_strain(f, x0, limit) for f in files]).T
    worst = int(np.argmax(over))
    leaks = [f["leak_count"] for f in stats["frames"]]
    print(
        f"{name} at {particles}: {len(files)} frames, worst strain {strain.max():.4f} "
        f"in frame {int(np.argmax(strain))}, "
        f"leak count {sum(leaks)} (frames {[k for k, n in enumerate(leaks) if n]})"
    )
    assert over.max() <= TOLERANCE, f"{name} at {particles}: frame {worst} stretches {over[worst]:.4f} past max_strain"
    # the run's own statistic agrees with the files (float32 positions: 1e-4 of strain)
    np.testing.assert_allclose(strain, [f["cloth_strain_max"] for f in stats["frames"]], atol=2e-4)
    # and the fluid did load the sheet: to at least half its limit in some frame (a sheet draped over a sphere,
    # sphere-drape, stays below the limit: 8.1 % at most at 16,384 particles)
    assert strain.max() >= 0.5 * limit.min()


def test_the_shipped_cloth_scenes_limit_strain():
    # the three paper scenes and the others set max_strain: none is the paper's rubber any more
    for name in CLOTH_SCENES:
        for cloth in load_scene(name).cloth:
            assert cloth.max_strain <= 0.1 and cloth.bend_stiffness > 0, name


def test_drops_at_16384_particles_stays_within_its_strain_limit(tmp_path):
    # the balls land on the sheet from frame 8 on (the largest strain of the run, 11.9 %, was in frame 10)
    check_scene("drops", 16384, 14, tmp_path / "drops")


@SLOW
@pytest.mark.parametrize("particles", [16384, 65536])
@pytest.mark.parametrize("name", CLOTH_SCENES)
def test_every_shipped_scene_stays_within_its_strain_limit(name, particles, tmp_path):
    check_scene(name, particles, None, tmp_path / name)
