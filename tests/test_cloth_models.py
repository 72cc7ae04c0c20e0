"""Cloth models beyond the paper (``cloth/bending.py``, ``cloth/xpbd.py``, ``cloth/solver.py``): bending energy
against the cylinder, strain limiting's momentum, XPBD's inextensible hanging sheet, presets, frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sphcloth import ClothSheet, ModelBuilder, Simulator
from sphcloth.cloth.bending import bending_energy, bending_stencils
from sphcloth.cloth.sheet import build_sheet, rotation_matrix
from sphcloth.cloth.solver import edge_strain
from sphcloth.scene import SceneError, parse_scene


def cloth_only(sheet: ClothSheet, dt: float, gravity=(0.0, 0.0, -9.81), half_size=1.0):
    b = ModelBuilder(
        domain_lower=(-half_size, -half_size, -half_size),
        domain_upper=(half_size, half_size, half_size),
        spacing=0.1,  # no fluid: a coarse fluid grid keeps the empty grid pass cheap
        dt=dt,
        gravity=gravity,
    )
    b.add_cloth_sheet(sheet)
    return Simulator(b.finalize("cpu"), threads=1)


def test_bending_energy_of_a_cylinder_and_of_rigid_motions():
    # E = 1/2 D integral |Laplacian x|^2 dA: a sheet rolled onto a cylinder of radius R stores D A / (2 R^2) over the
    # area its interior vertices cover (border vertices carry no stencil); the cotangent Laplacian is second-order
    # accurate, so 21 x 21 vertices on a 0.5 m sheet bent to R = 0.5 m are within 1e-3 of it, along x, y or the
    # diagonal alike (a stencil per edge, Bergou's own, was 2.7 x too stiff along x and 8.4 x along the diagonal)
    n, size, D, R = 21, 0.5, 2.0e-3, 0.5
    b = build_sheet(ClothSheet(resolution=(n, n), size=(size, size), pin="none"))
    st = bending_stencils(b.x, b.tri, D)
    exact = 0.5 * D * (size * (n - 2) / (n - 1)) ** 2 / R**2
    for direction in (0.0, 45.0, 90.0):
        local = b.x @ rotation_matrix((0.0, 0.0, -direction)).T
        u = local[:, 0]
        rolled = np.stack([R * np.sin(u / R), local[:, 1], R * (1.0 - np.cos(u / R))], axis=1)
        rolled = rolled @ rotation_matrix((0.0, 0.0, direction)).T
        assert bending_energy(st, rolled) == pytest.approx(exact, rel=1e-3)
    # isometric: no energy in the rest shape, nor after any rigid motion of it
    moved = b.x @ rotation_matrix((30.0, -20.0, 75.0)).T + np.array([0.3, -1.0, 2.0])
    assert bending_energy(st, b.x) < 1e-12 * exact
    assert bending_energy(st, moved) < 1e-12 * exact


def test_strain_limiting_conserves_linear_momentum():
    # a free sheet (no pins) in free fall, started 30 % stretched and at rest: strain limiting moves each edge's two
    # vertices against each other in proportion to their inverse masses, m_a dx_a + m_b dx_b = 0, so the momentum
    # follows P(t) = P0 + M g t (float32 sums over 441 vertices: 1e-5 of M g t), while the strain is brought down
    # (self-collision off: its per-step displacement cap would slow the fast recoil, collision.cloth)
    sheet = ClothSheet(
        resolution=(21, 21),
        size=(0.4, 0.4),
        pin="none",
        damping=0.0,
        max_strain=0.1,
        strain_iterations=8,
        self_collision=False,
    )
    sim = cloth_only(sheet, dt=2e-4)
    x0 = sim.state.cloth_x.numpy()
    sim.state.cloth_x.assign((1.3 * x0).astype(np.float32))
    m = sim.model.cloth_vertex_mass_np
    cs = sim.model.cloth_solver
    first = edge_strain(sim.state.cloth_x.numpy(), cs.stat_edges, cs.stat_rest).max()
    steps = 200
    for _ in range(steps):
        sim.step()
    p = (m[:, None] * sim.state.cloth_v.numpy()).sum(0)
    mg_t = m.sum() * 9.81 * steps * sim.model.dt
    np.testing.assert_allclose(p, [0.0, 0.0, -mg_t], atol=1e-5 * mg_t)
    last = edge_strain(sim.state.cloth_x.numpy(), cs.stat_edges, cs.stat_rest).max()
    assert first > 0.29 and last < 0.1 + 0.02


def test_xpbd_hanging_sheet_reaches_an_inextensible_rest_shape():
    # a 0.5 m cotton sheet (0.15 kg/m^2, k = 1e4 N/m: an explicit step would need dt < 2e-5 s) pinned at two corners,
    # at the pour scene's step 2.2e-4 s: it swings down and settles with every edge within 1 % of its rest length
    # (the drape of an inextensible cloth), its lowest point near the free corners' reach L = 0.5 m below the pins
    sheet = ClothSheet(
        resolution=(17, 17),
        size=(0.5, 0.5),
        rotation=(90.0, 0.0, 0.0),
        center=(0.0, 0.0, 0.0),
        areal_density=0.15,
        stretch_stiffness=1.0e4,
        shear_stiffness=100.0,
        bend_stiffness=1.0e-5,
        damping=8.0,
        pin=[[0, 16], [16, 16]],
        solver="xpbd",
        iterations=5,
        max_strain=0.01,
    )
    sim = cloth_only(sheet, dt=2.2e-4)
    cs = sim.model.cloth_solver
    worst = 0.0
    for k in range(int(0.8 / sim.model.dt)):
        sim.step()
        if k % 100 == 0:
            worst = max(worst, edge_strain(sim.state.cloth_x.numpy(), cs.stat_edges, cs.stat_rest).max())
    x = sim.state.cloth_x.numpy()
    assert np.all(np.isfinite(x))
    assert worst <= 0.01 + 1e-4
    assert edge_strain(x, cs.stat_edges, cs.stat_rest).max() <= 0.01 + 1e-4
    pins_z = sim.model.cloth_x0[[16, 16 * 17 + 16], 2].mean()
    assert pins_z - x[:, 2].min() > 0.45
    assert np.abs(sim.state.cloth_v.numpy()).max() < 0.1


def test_mass_spring_without_bending_or_limits_is_the_papers_verlet():
    # bend_stiffness = 0 and no strain limit: eq. 3-4 exactly as before these models existed, checked against a
    # numpy float64 transcription of eq. 3 (velocity form) and eq. 4 for 30 steps (float32: 1e-6 m)
    sheet = ClothSheet(resolution=(6, 5), size=(0.2, 0.15), pin="corners", damping=1.5)
    sim = cloth_only(sheet, dt=1e-4)  # the springs' limit is 3.5e-4 s
    m = sim.model
    assert not m.cloth_solver.has_constraints and m.cloth_solver.explicit_bend_count == 0
    x = m.cloth_x0.astype(np.float64)
    v = np.zeros_like(x)
    pairs, rest = m.cloth_spring_pairs_np, m.cloth_spring_rest_length_np
    k = build_sheet(sheet).spring_k
    w = m.cloth_inv_mass.numpy().astype(np.float64)
    for _ in range(30):
        sim.step()
        d = x[pairs[:, 1]] - x[pairs[:, 0]]
        length = np.linalg.norm(d, axis=1)
        f = np.zeros_like(x)
        fs = (k * (length - rest) / length)[:, None] * d
        np.add.at(f, pairs[:, 0], fs)
        np.add.at(f, pairs[:, 1], -fs)
        v = np.where(w[:, None] > 0, math.exp(-1.5e-4) * v + (np.array([0, 0, -9.81]) + f * w[:, None]) * 1e-4, 0)
        x = x + v * 1e-4
    np.testing.assert_allclose(sim.state.cloth_x.numpy(), x, atol=1e-6)


def scene_with_cloth(**cloth):
    return {
        "name": "c",
        "simulation": {"dt": 2e-4, "frame_rate": 30.0, "frames": 1},
        "domain": {"lower": [-1, -1, 0], "upper": [1, 1, 1]},
        "fluid": {
            "particle_count": 1000,
            "viscosity": 3.0,
            "spacing": 0.02,
            "blocks": [{"lower": [-0.1, -0.1, 0.5], "upper": [0.1, 0.1, 0.7]}],
        },
        "cloth": [{"center": [0, 0, 0.3], "resolution": [9, 9], **cloth}],
    }


def test_material_presets_fill_what_the_table_leaves_out():
    c = parse_scene(scene_with_cloth(material="denim", stretch_stiffness=5.0e4, solver="xpbd")).cloth[0]
    assert (c.areal_density, c.bend_stiffness, c.stretch_stiffness, c.max_strain) == (0.40, 3.0e-4, 5.0e4, 0.03)
    # the paper's explicit springs cannot hold denim at this step, and the error says so
    with pytest.raises(SceneError, match="stable limit set by the springs of cloth.0"):
        parse_scene(scene_with_cloth(material="denim", solver="mass-spring", resolution=[33, 33]))
    with pytest.raises(SceneError, match="material"):
        parse_scene(scene_with_cloth(material="tweed"))
    with pytest.raises(SceneError, match="solver"):
        parse_scene(scene_with_cloth(solver="fem"))
    with pytest.raises(SceneError, match="max_strain"):
        parse_scene(scene_with_cloth(max_strain=-0.1))
