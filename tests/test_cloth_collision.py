"""Cloth self-collision and cloth-cloth collision (collision/cloth.py): no triangle passes through another.

The reference is brute force (``cloth_intersections``): every pair of triangles that share no vertex, edge against
triangle, in float64. Each scene is also run with the collision off to show that it does intersect there, so the
checks can fail.
"""

import math

import numpy as np
import pytest
from cloth_intersections import intersecting_pairs
from helpers import assert_refused_in_one_line, fluid_scene, merge
from test_scene_validation import write_scene

from sphcloth import ClothSheet, ModelBuilder, Simulator
from sphcloth.model import ModelError
from sphcloth.scene import build_model_builder, parse_scene

SHEET = dict(areal_density=0.5, stretch_stiffness=300.0, shear_stiffness=150.0)


def cloth_only(sheets, dt=2e-4, gravity=(0.0, 0.0, -9.81), lower=(-0.3, -0.3, 0.0), upper=(0.3, 0.3, 0.6)):
    # no fluid: a coarse fluid grid keeps its empty pass cheap
    b = ModelBuilder(
        domain_lower=lower,
        domain_upper=upper,
        spacing=0.05,
        dt=dt,
        gravity=gravity,
        cloth_collision=True,
        coupling="harada2007",
        viscosity=0.5,
    )
    for sheet in sheets:
        b.add_cloth_sheet(sheet)
    return Simulator(b.finalize("cpu"), threads=1)


def run_checked(sim, steps: int, every: int) -> list[int]:
    """Intersecting triangle pairs every ``every`` steps."""
    counts = []
    for k in range(steps):
        sim.step()
        if (k + 1) % every == 0:
            counts.append(len(intersecting_pairs(sim.state.cloth_x.numpy(), sim.model.cloth_tri_np)))
    return counts


def heap(self_collision: bool):
    # a vertical sheet dropped onto the box floor crumples into a heap on itself
    sheet = ClothSheet(
        resolution=(12, 12), size=(0.24, 0.24), center=(0.0, 0.0, 0.13), rotation=(70.0, 20.0, 0.0), pin="none", **SHEET
    )
    return cloth_only([ClothSheet(**{**sheet.__dict__, "self_collision": self_collision})])


def test_sheet_falling_in_a_heap_never_intersects_itself():
    counts = run_checked(heap(True), 1600, 100)
    assert counts == [0] * len(counts)
    # the same fall without self-collision passes through itself: the heap is a real test
    assert max(run_checked(heap(False), 1600, 200)) > 10


def crumpled(self_collision: bool):
    sheet = ClothSheet(resolution=(14, 14), size=(0.26, 0.26), center=(0.0, 0.0, 0.3), pin="none", **SHEET)
    sim = cloth_only([ClothSheet(**{**sheet.__dict__, "self_collision": self_collision})], gravity=(0.0, 0.0, 0.0))
    # crumple it: every vertex thrown towards the centre at up to 2.2 m/s, with random speeds of 2 m/s (gentler, at
    # 1.1 and 1 m/s, the sheet never crossed itself even without collision)
    x = sim.state.cloth_x.numpy()
    rng = np.random.default_rng(3)
    v = -12.0 * (x - x.mean(0)) + rng.normal(0.0, 2.0, x.shape)
    sim.state.cloth_v.assign(v.astype(np.float32))
    return sim


def test_crumpled_sheet_never_intersects_itself():
    counts = run_checked(crumpled(True), 1500, 50)
    assert counts == [0] * len(counts)
    # the same crumple without collision does cross itself (7 intersecting pairs at worst when measured)
    assert max(run_checked(crumpled(False), 1500, 50)) > 0


def folding(self_collision: bool):
    """A free sheet folded 165 degrees about its middle column of vertices (x = 0), its upper half closing at 10 rad/s;
    every spring keeps its rest length in the fold, so nothing is yanked; no gravity, no damping, nothing pinned."""
    sheet = ClothSheet(resolution=(13, 13), size=(0.2, 0.2), center=(0.0, 0.0, 0.3), pin="none", damping=0.0, **SHEET)
    sim = cloth_only([ClothSheet(**{**sheet.__dict__, "self_collision": self_collision})], gravity=(0.0, 0.0, 0.0))
    x = sim.state.cloth_x.numpy().astype(np.float64)
    theta, omega = math.radians(165.0), 10.0
    upper = x[:, 0] > 1e-6
    r = x[upper, 0].copy()
    x[upper, 0] = r * math.cos(theta)
    x[upper, 2] = 0.3 + r * math.sin(theta)
    v = np.zeros_like(x)
    # d/dtheta of (r cos, r sin): closing the fold
    v[upper, 0] = -omega * r * math.sin(theta)
    v[upper, 2] = omega * r * math.cos(theta)
    sim.state.cloth_x.assign(x.astype(np.float32))
    sim.state.cloth_v.assign(v.astype(np.float32))
    return sim


def momentum(sim):
    return (sim.model.cloth_vertex_mass_np[:, None] * sim.state.cloth_v.numpy().astype(np.float64)).sum(0)


def test_free_cloth_folding_onto_itself_conserves_momentum():
    sim = folding(True)
    p0 = momentum(sim)
    drift = 0.0
    for k in range(800):
        sim.step()
        if k % 40 == 39:
            drift = max(drift, float(np.linalg.norm(momentum(sim) - p0)))
            assert len(intersecting_pairs(sim.state.cloth_x.numpy(), sim.model.cloth_tri_np)) == 0, k
    # springs and collision corrections are equal and opposite: only float32 rounding is left. A correction dx
    # becomes dx / dt of velocity from positions near 0.3 m, whose rounding (1.5e-8 m) is 7e-5 m/s at dt = 2e-4 s
    # per vertex and correction: measured 5e-7 kg m/s over the run, 1e-4 of |P0| (the springs alone: 3e-10)
    assert drift < 1e-3 * np.linalg.norm(p0), (drift, p0)
    # the halves met: the upper one stays above the lower, which it pushed down; without collision it passes through
    # (two halves hinged on one line meet only along it, so the brute-force check cannot see that crossing)
    upper, lower = sim.model.cloth_x0[:, 0] > 1e-6, sim.model.cloth_x0[:, 0] < -1e-6
    z = sim.state.cloth_x.numpy()[:, 2]
    assert z[upper].mean() > z[lower].mean() + 0.01 and z[lower].mean() < 0.3 - 0.02
    off = folding(False)
    for _ in range(800):
        off.step()
    z = off.state.cloth_x.numpy()[:, 2]
    assert z[upper].mean() < z[lower].mean() - 0.03


def stacked_scene(**cloth_overrides) -> dict:
    lower = {
        "resolution": [13, 13],
        "size": [0.1, 0.1],
        "center": [0.06, 0.06, 0.12],
        "areal_density": 2.0,
        "stretch_stiffness": 300.0,
        "shear_stiffness": 150.0,
        "damping": 2.0,
        "pin": "corners",
    }
    upper = {**lower, "size": [0.08, 0.08], "center": [0.06, 0.06, 0.14], "pin": "none"}
    return merge(
        fluid_scene(),
        {
            "simulation": {"dt": 2e-4, "frame_rate": 100.0, "coupling": "exact", "cloth_collision": True},
            "fluid": {
                "particle_count": 1000,
                "spacing": 0.004,
                "viscosity": 1.0,
                "blocks": [{"lower": [0.04, 0.04, 0.16], "upper": [0.08, 0.08, 0.2]}],
            },
            "cloth": [{**lower, **cloth_overrides}, {**upper, **cloth_overrides}],
        },
    )


def test_two_stacked_sheets_under_fluid_load_never_intersect():
    scene = parse_scene(stacked_scene())
    model = build_model_builder(scene).finalize("cpu")
    sim = Simulator(model, threads=1)
    pinned = model.cloth_pinned_np
    x_pinned = model.cloth_x0[pinned].copy()
    lower_count = 13 * 13
    for frame in range(15):
        for _ in range(50):
            sim.step()
        x = sim.state.cloth_x.numpy()
        assert len(intersecting_pairs(x, model.cloth_tri_np)) == 0, frame
        assert np.array_equal(x[pinned], x_pinned)
    # the load is real: the loose sheet lies on the pinned one, which sags under both and the fluid
    assert x[lower_count:, 2].mean() > x[:lower_count, 2].mean()
    assert x[:lower_count, 2].min() < 0.12 - 0.002


def test_off_for_one_cloth_costs_nothing_and_changes_nothing(monkeypatch):
    def run(patch: bool):
        sim = crumpled(False)
        assert sim.cloth_collision is None  # no arrays, no launch
        if patch:
            monkeypatch.setattr(sim, "solve_cloth_contacts", lambda s, t: None)
        for _ in range(30):
            sim.step()
        return sim.state.cloth_x.numpy(), sim.state.cloth_v.numpy()

    with_phase, without = run(False), run(True)
    assert all(np.array_equal(a, b) for a, b in zip(with_phase, without, strict=True))


@pytest.mark.parametrize(
    "field,value", [("thickness", -0.01), ("thickness", 0.0), ("friction", -0.5), ("self_collision", "yes")]
)
def test_bad_collision_keys_exit_2_with_one_line(tmp_path, field, value):
    scene = stacked_scene()
    scene["cloth"][0][field] = value
    assert_refused_in_one_line(write_scene(tmp_path, scene), f"cloth.0.{field}")


def test_builder_refuses_bad_thickness():
    sheet = ClothSheet(resolution=(3, 3), size=(0.1, 0.1), thickness=-1.0)
    b = ModelBuilder(
        domain_lower=(-1, -1, -1),
        domain_upper=(1, 1, 1),
        spacing=0.05,
        dt=1e-4,
        cloth_collision=True,
        coupling="harada2007",
        viscosity=0.5,
    )
    b.add_cloth_sheet(sheet)
    with pytest.raises(ModelError, match="cloth.0.thickness"):
        b.finalize("cpu")


def test_cloth_collision_off_runs_no_phase_even_for_two_cloths():
    # ModelBuilder(cloth_collision=False), the paper's cloth, and a scene's [simulation] cloth_collision =
    # false: no pair is tested, whatever the cloths' self_collision
    b = ModelBuilder(
        domain_lower=(-1, -1, -1),
        domain_upper=(1, 1, 1),
        spacing=0.05,
        dt=1e-4,
        coupling="harada2007",
        cloth_collision=False,
        viscosity=0.5,
    )
    for z in (0.0, 0.1):
        b.add_cloth_sheet(ClothSheet(resolution=(5, 5), size=(0.2, 0.2), center=(0.0, 0.0, z)))
    sim = Simulator(b.finalize("cpu"), threads=1)
    assert sim.cloth_collision is None


def test_a_scene_collides_its_cloth_unless_it_says_not_to():
    # [simulation] cloth_collision defaults to true in scene files: two sheets written without the key collide
    scene = stacked_scene()
    del scene["simulation"]["cloth_collision"]
    assert Simulator(build_model_builder(parse_scene(scene)).finalize("cpu"), threads=1).cloth_collision is not None
    scene["simulation"]["cloth_collision"] = False
    assert Simulator(build_model_builder(parse_scene(scene)).finalize("cpu"), threads=1).cloth_collision is None
