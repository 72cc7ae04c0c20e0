"""The shipped scenes' cloth is fabric, not rubber: strain limited in every frame, from the frames themselves.

Reference: strain limiting (``max_strain``, Provot 1995) bounds each triangle edge at (1 + max_strain) x rest after
every step; the fluid pushes again within the next step before the limit is applied, and the scenes' 8 sweeps a step
are a bounded iteration, so the frames may exceed the bound by a little: the issue's tolerance is 2 % of strain. The
strain is measured here from each frame's ``cloth_x`` and ``cloth_tri`` against the scene's rest shape (the sheet as
built, before any step), independently of the run's own ``cloth_strain_max``; the leak check of tests/leak_check.py
watches every step, and the coupling's own ``leak_count`` must be 0 too.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import SLOW, in_ci_tier
from leak_check import LeakCheck

from sphcloth import Run, load_scene
from sphcloth.cloth.solver import triangle_edges
from sphcloth.scene import shipped_scenes

TOLERANCE = 0.02
CLOTH_SCENES = [name for name in shipped_scenes() if load_scene(name).cloth]


def sheet_limits(model, scene) -> np.ndarray:
    """Each cloth vertex's ``max_strain`` (its sheet's)."""
    return np.concatenate(
        [np.full(len(built.x), cloth.max_strain) for cloth, built in zip(scene.cloth, model.cloth_sheets, strict=True)]
    )


def frame_strain(x: np.ndarray, x0: np.ndarray, edges: np.ndarray, limit: np.ndarray) -> tuple[float, float]:
    """A frame's largest edge strain (length / rest - 1), and its largest excess over the edge's max_strain."""
    x = x.astype(np.float64)
    rest = np.linalg.norm(x0[edges[:, 1]] - x0[edges[:, 0]], axis=1)
    strain = np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1) / rest - 1.0
    return float(strain.max()), float(np.max(strain - limit[edges[:, 0]]))


def check_scene(name: str, particles: int, frames_after_contact: int):
    """Run ``name`` at ``particles`` until ``frames_after_contact`` frames after the fluid first reaches the cloth (or
    its last frame), with the independent leak check on every step; strain within the limit, no leak either way."""
    scene = load_scene(name)
    run = Run(scene, device="cpu", particles=particles)
    check = LeakCheck(run)
    x0 = run.model.cloth_x0.astype(np.float64)
    edges = triangle_edges(run.model.cloth_tri_np)
    limit = sheet_limits(run.model, scene)
    measured, contact = [], None
    try:
        for k in range(scene.simulation.frames):
            frame = run.advance_frame()
            measured.append(frame_strain(frame["cloth_x"], x0, edges, limit))
            if contact is None and run.stats["frames"][-1]["near_cloth_count"] > 0:
                contact = k
            if contact is not None and k >= contact + frames_after_contact:
                break
    finally:
        run.close()
    stats = run.stats["frames"]
    strain, over = np.array(measured).T
    worst = int(np.argmax(over))
    leaks = [f["leak_count"] for f in stats]
    print(
        f"{name} at {particles}: {len(stats)} frames (contact from frame {contact}), worst strain {strain.max():.4f} "
        f"in frame {int(np.argmax(strain))}, leak count {sum(leaks)} (frames {[k for k, n in enumerate(leaks) if n]}), "
        f"independent check {check.swept} swept, {check.flipped} flipped over {check.steps} steps"
    )
    assert contact is not None, f"{name}: the fluid never reached the cloth"
    assert over.max() <= TOLERANCE, f"{name} at {particles}: frame {worst} stretches {over[worst]:.4f} past max_strain"
    # the run's own statistic agrees (float32 positions: 1e-4 of strain)
    np.testing.assert_allclose(strain, [f["cloth_strain_max"] for f in stats], atol=2e-4)
    # and the fluid did load the sheet: to at least half its limit in some frame (a sheet draped over a sphere,
    # sphere-drape, stays below the limit: 8.1 % at most at 16,384 particles)
    assert strain.max() >= 0.5 * limit.min()
    assert sum(leaks) == 0, f"{name} at {particles}: the coupling counted leaks {leaks}"
    check.assert_no_leak()


def test_the_shipped_cloth_scenes_limit_strain():
    # the three paper scenes and the others set max_strain: none is the paper's rubber any more
    for name in CLOTH_SCENES:
        for cloth in load_scene(name).cloth:
            assert cloth.max_strain <= 0.1 and cloth.bend_stiffness > 0, name


@in_ci_tier
@pytest.mark.parametrize("name", CLOTH_SCENES)
def test_every_shipped_scene_through_its_impact_at_16384_limits_strain_and_leaks_nothing(name):
    # through the impact: 4 frames (0.07-0.13 s) past the first frame with fluid within reach of the cloth; drops'
    # largest strain of its whole run, 11.5 % at 16,384, is in frame 10, three frames after its balls reach the sheet
    check_scene(name, 16384, 4)


@SLOW
@pytest.mark.parametrize("name", CLOTH_SCENES)
def test_every_shipped_scene_at_65536_limits_strain_and_leaks_nothing(name):
    # the whole run at the README's size: 1-1.5 h a scene on a 2-core CPU, outside .ci/run's budget
    check_scene(name, 65536, 10**9)
