"""One contact solve for cloth, cloth and colliders (issue 38): a thin collider edge does not pass through the cloth.

The reference is independent of the solver: the box's own triangles and analytic distance in numpy, float64, and the
cloth's edges tested against them by Möller-Trumbore (``cloth_intersections.segments_hit_triangles``).
"""

import numpy as np
import pytest
from cloth_intersections import intersecting_pairs, segments_hit_triangles
from helpers import in_ci_tier

from sphcloth.collision.collider_edges import feature_edges
from sphcloth.collision.shapes import box_mesh
from sphcloth.run import Run
from sphcloth.scene import parse_scene

BLADE_LOWER, BLADE_UPPER = np.array([-0.001, -0.3, 0.0]), np.array([0.001, 0.3, 0.3])
THICKNESS = 0.004


def idle_fluid(position: list, **keys) -> dict:
    """A ``[fluid]`` table whose only particles are a stream at ``position`` [m] that never starts: the cloth alone."""
    emitter = {"position": position, "direction": [0, 0, -1], "radius": 0.01, "speed": 1.0, "start": 100.0}
    return {"particle_count": 64, "spacing": 0.01, "viscosity": 1.5, "emitters": [emitter], **keys}


def knife_scene() -> dict:
    """A free 0.5 m sheet of 17 x 17 vertices (3.1 cm apart) falls across a blade 2 mm wide, its top edge between
    two columns of vertices: farther than the cloth's thickness (4 mm) from both, so only the cloth's edges meet it."""
    return {
        "name": "knife-edge",
        "simulation": {"dt": 2.0e-4, "frame_rate": 60.0, "frames": 16, "seed": 0},
        "domain": {"lower": [-0.4, -0.4, 0.0], "upper": [0.4, 0.4, 0.8]},
        "fluid": idle_fluid([0.3, 0.3, 0.7]),
        "cloth": [
            {
                "resolution": [17, 17],
                "size": [0.5, 0.5],
                "center": [0.0156, 0.0, 0.35],
                "areal_density": 0.5,
                "max_strain": 0.1,
                "bend_stiffness": 1.0e-4,
                "thickness": THICKNESS,
                "pin": "none",
                "damping": 0.0,  # a drag on every vertex: off, so that gravity and the blade are the only forces
            }
        ],
        "colliders": [{"shape": "box", "lower": BLADE_LOWER.tolist(), "upper": BLADE_UPPER.tolist()}],
    }


def cloth_edges_through_box(x: np.ndarray, tri: np.ndarray) -> int:
    """How many (cloth edge, box triangle) pairs intersect: the box's own surface, world frame, float64."""
    half, centre = (BLADE_UPPER - BLADE_LOWER) / 2, (BLADE_UPPER + BLADE_LOWER) / 2
    bv, bt = box_mesh(half)
    bv = bv + centre
    edges = np.unique(np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1), axis=0)
    p, q = x[edges[:, 0]], x[edges[:, 1]]
    ones = np.ones((len(edges), 1))
    return sum(int(segments_hit_triangles(p, q, ones * bv[a], ones * bv[b], ones * bv[c]).sum()) for a, b, c in bt)


def inside_box_by(x: np.ndarray) -> float:
    """The deepest any point of ``x`` lies inside the blade [m] (0 if none), from the box's analytic distance."""
    half, centre = (BLADE_UPPER - BLADE_LOWER) / 2, (BLADE_UPPER + BLADE_LOWER) / 2
    q = np.abs(x - centre) - half
    inside = q.max(axis=1)
    return float(max(-inside[inside < 0].min(), 0.0)) if np.any(inside < 0) else 0.0


def test_a_box_has_its_twelve_edges_as_features_and_a_flat_face_none():
    v, t = box_mesh(np.array([0.1, 0.2, 0.3]))
    edges = feature_edges(v, t)
    assert len(edges) == 12
    lengths = sorted(np.round(np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1), 9))
    assert lengths == [0.2] * 4 + [0.4] * 4 + [0.6] * 4  # no face diagonal
    # inward-wound (every edge concave): none
    assert len(feature_edges(v, t[:, ::-1])) == 0


@pytest.mark.parametrize("edges", [True, False], ids=["collider-edges", "control-vertices-only"])
def test_a_sheet_falling_across_a_knife_edge_is_not_cut_by_it(edges):
    run = Run(parse_scene(knife_scene()), device="cpu")
    if not edges:  # the control: only the vertices tested against the collider, as before edge contacts
        run.sim.colliders.cloth_edge = None
    tri = run.model.cloth_tri_np
    masses = 1.0 / run.model.cloth_inv_mass.numpy().astype(np.float64)
    assert np.all(run.sim.state.cloth_v.numpy() == 0.0)
    through, deepest, impulse = [], 0.0, []
    for _ in range(16):
        frame = run.advance_frame()
        x = frame["cloth_x"].astype(np.float64)
        through.append(cloth_edges_through_box(x, tri))
        deepest = max(deepest, inside_box_by(x))
        impulse.append(run.stats["frames"][-1]["collider_impulse_on_cloth"])
    run.close()
    if not edges:
        assert max(through) > 0, "the control must be cut: the scene tests nothing otherwise"
        return
    assert through == [0] * 16
    assert deepest == 0.0  # no vertex inside the blade at all
    # the colliders' impulse is the only external one besides gravity: the cloth's momentum changes by M g T plus
    # the impulse the stats report, to float32 round-off of the velocities (the pairs' corrections cancel)
    assert all(f.get("cloth_restores", 0) == 0 for f in run.stats["frames"])
    z = np.array(impulse)[:, 2]
    assert np.all(z[:3] == 0.0) and z.sum() > 0.0  # nothing before the sheet lands (frame 4, 0.07 s)
    p1 = (masses[:, None] * frame["cloth_v"].astype(np.float64)).sum(axis=0)
    expected = masses.sum() * np.array([0.0, 0.0, -9.81]) * float(frame["time"]) + np.sum(impulse, axis=0)
    assert np.allclose(p1, expected, atol=1e-3 * masses.sum() * 9.81 * float(frame["time"]))


SPHERE_CENTER, SPHERE_RADIUS = np.array([0.0, 0.0, 0.25]), 0.15
BOX_LOWER, BOX_UPPER = np.array([-0.12, -0.12, 0.0]), np.array([0.12, 0.12, 0.3])


def stack_scene(collider: str, model: str, sheets: int = 2, small: bool = True, collision: bool = True) -> dict:
    """``sheets`` free sheets, each smaller and turned 35 degrees more than the one below, fall onto a sphere or a box;
    a block of fluid lands on them at frame 11 (0.18 s) and presses them onto it. ``model``: the paper's springs
    (``springs``), strain-limited springs (``strain``) or XPBD cotton (``xpbd``)."""
    resolutions = (15, 13, 11) if small else (21, 17, 15)
    cloth = []
    for k in range(sheets):
        sheet = {
            "resolution": [resolutions[k]] * 2,
            "size": [0.6 - 0.15 * k] * 2,
            "center": [0.0, 0.0, 0.45 + 0.05 * k],
            "rotation": [0.0, 0.0, 35.0 * k],
            "pin": "none",
        }
        if model == "xpbd":
            sheet.update(solver="xpbd", material="cotton")
        else:
            sheet.update(areal_density=0.3, stretch_stiffness=2000.0, shear_stiffness=1000.0, damping=0.5)
            if model == "strain":
                sheet.update(max_strain=0.1, bend_stiffness=1.0e-4)
        cloth.append(sheet)
    if collider == "sphere":
        shape = {"shape": "sphere", "center": SPHERE_CENTER.tolist(), "radius": SPHERE_RADIUS, "friction": 0.5}
    else:
        shape = {"shape": "box", "lower": BOX_LOWER.tolist(), "upper": BOX_UPPER.tolist(), "friction": 0.5}
    return {
        "name": f"stack-{collider}-{model}",
        "simulation": {"dt": 1.0e-4, "frame_rate": 60.0, "frames": 24, "seed": 0, "cloth_collision": collision},
        "domain": {"lower": [-0.5, -0.5, 0.0], "upper": [0.5, 0.5, 1.0]},
        "fluid": {
            "particle_count": 2048 if small else 4096,
            "spacing": 0.0126 if small else 0.01,
            "viscosity": 1.5,
            "blocks": [{"lower": [-0.08, -0.08, 0.6], "upper": [0.08, 0.08, 0.76]}],
        },
        "cloth": cloth,
        "colliders": [shape],
    }


def collider_distance(collider: str, x: np.ndarray) -> np.ndarray:
    """Signed distance [m] of each point to the sphere or the box (> 0 outside), analytic, float64."""
    if collider == "sphere":
        return np.linalg.norm(x - SPHERE_CENTER, axis=1) - SPHERE_RADIUS
    half, centre = (BOX_UPPER - BOX_LOWER) / 2, (BOX_UPPER + BOX_LOWER) / 2
    q = np.abs(x - centre) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def run_stack(scene: dict, frames: int, collider: str):
    """Per frame: the cloth's intersecting triangle pairs (brute force), the least distance of a cloth vertex to the
    collider [m], and the frame's stats."""
    run = Run(parse_scene(scene), device="cpu")
    tri = run.model.cloth_tri_np
    out = []
    for _ in range(frames):
        frame = run.advance_frame()
        x = frame["cloth_x"].astype(np.float64)
        out.append(
            (len(intersecting_pairs(x, tri)), float(collider_distance(collider, x).min()), run.stats["frames"][-1])
        )
    run.close()
    return out


def assert_stacked_without_piercing(frames):
    pierced = [k for k, (pairs, _, _) in enumerate(frames) if pairs]
    assert not pierced, f"cloth pierces cloth in frames {pierced}: {[frames[k][0] for k in pierced]} pairs"
    # no vertex inside the collider; the solve may leave one within its thickness, never through the surface
    assert min(d for _, d, _ in frames) > 0.0
    # the sheets did land on the collider and on each other, and the fluid on them
    assert min(d for _, d, _ in frames) < 0.05
    assert frames[-1][2]["near_cloth_count"] > 0


def leaks(frames) -> int:
    return sum(f["leak_count"] for _, _, f in frames)


def test_two_sheets_pressed_onto_a_sphere_by_fluid_do_not_pierce_each_other():
    # 3 frames past the fluid's landing (frame 11): the former collider-after-cloth order pierced here, 30-54 pairs
    # a frame from frame 11 (benchmarks/RESULTS.md)
    frames = run_stack(stack_scene("sphere", "springs"), 14, "sphere")
    assert_stacked_without_piercing(frames)
    assert leaks(frames) == 0


def test_the_control_without_cloth_collision_pierces():
    frames = run_stack(stack_scene("sphere", "springs", collision=False), 8, "sphere")
    assert max(pairs for pairs, _, _ in frames) > 0


@in_ci_tier
@pytest.mark.parametrize(
    "collider,model,sheets",
    [
        ("sphere", "springs", 2),
        ("sphere", "strain", 2),
        ("sphere", "xpbd", 2),
        ("box", "springs", 2),
        ("box", "xpbd", 3),
        ("box", "strain", 3),
    ],
)
def test_stacked_sheets_on_a_collider_never_pierce_through_the_fluids_impact(collider, model, sheets):
    frames = run_stack(stack_scene(collider, model, sheets, small=False), 24, collider)
    assert_stacked_without_piercing(frames)
    if (collider, model, sheets) == ("box", "springs", 2) and leaks(frames) > 0:
        # fluid through the upper sheet where it lands on the box's edge (26 particles in frame 14, docs/limitations)
        pytest.xfail("the exact coupling lets fluid through the upper sheet pressed onto the box's edge")
    assert leaks(frames) == 0


def interlocked_run(untangle: bool) -> tuple[Run, np.ndarray]:
    """Two sheets 3 cm apart, pinned at their corners, without gravity; the upper one's middle (a dimple 0.2 m
    across) placed 3 cm through the lower one at the start: 50 intersecting triangle pairs."""
    sheet = {"size": [0.4, 0.4], "areal_density": 0.3, "damping": 0.5, "pin": "corners"}
    scene = {
        "name": "interlocked",
        "simulation": {"dt": 1.0e-4, "frame_rate": 60.0, "frames": 4, "seed": 0},
        "domain": {"lower": [-0.5, -0.5, 0.0], "upper": [0.5, 0.5, 1.0]},
        "fluid": idle_fluid([0.4, 0.4, 0.9], gravity=[0.0, 0.0, 0.0]),
        "cloth": [
            {**sheet, "resolution": [17, 17], "center": [0.0, 0.0, 0.5]},
            {**sheet, "resolution": [15, 15], "center": [0.0, 0.0, 0.53]},
        ],
    }
    run = Run(parse_scene(scene), device="cpu")
    if not untangle:
        run.sim.cloth_collision.untangle = None
    x = run.model.cloth_x0.copy()
    r = np.hypot(x[:, 0], x[:, 1])
    dimple = (run.model.cloth_vertex_sheet.numpy() == 1) & (r < 0.1)
    x[dimple, 2] = 0.53 - 0.06 * (1 + np.cos(np.pi * r[dimple] / 0.1)) / 2
    for state in (run.sim.state_0, run.sim.state_1):
        state.cloth_x.assign(x.astype(np.float32))
    return run, x


@pytest.mark.parametrize("untangle", [True, False], ids=["untangled", "control-kept-crossed"])
def test_two_sheets_interlocked_at_the_start_are_untangled_within_ten_steps(untangle):
    run, x = interlocked_run(untangle)
    tri = run.model.cloth_tri_np
    assert len(intersecting_pairs(x, tri)) == 50
    for _ in range(10):
        run.sim.step()
    crossed = len(intersecting_pairs(run.sim.state.cloth_x.numpy().astype(np.float64), tri))
    frame = run.advance_frame()
    stats = run.stats["frames"][-1]
    run.close()
    if not untangle:  # the contact solve alone holds the crossing where it is
        assert crossed > 0 and stats["cloth_intersections"] > 0
        return
    assert crossed == 0
    # and stays so: the frame's brute force, its stat, and no failsafe restore in it
    assert len(intersecting_pairs(frame["cloth_x"].astype(np.float64), tri)) == 0
    assert stats["cloth_intersections"] == 0 and stats["cloth_restores"] == 0
