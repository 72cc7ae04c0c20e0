"""Cloth models beyond the paper (``cloth/bending.py``, ``cloth/xpbd.py``, ``cloth/solver.py``): bending energy
against the cylinder, strain limiting's momentum, XPBD's inextensible hanging sheet, presets, frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sphcloth import ClothSheet, ModelBuilder, Simulator
from sphcloth.cloth.bending import bending_energy, bending_stencils, explicit_bending_stable_dt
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
        coupling="harada2007",
        cloth_collision=False,
        viscosity=0.5,
    )
    b.add_cloth_sheet(sheet)
    return Simulator(b.finalize("cpu"), threads=1)


def test_bending_energy_of_a_cylinder_a_saddle_and_rigid_motions():
    # E = 1/2 D integral kappa_1^2 + kappa_2^2 dA (a plate of Poisson's ratio 0 bent without stretching): a sheet
    # rolled onto a cylinder of radius R stores D A / (2 R^2) over the area its interior triangles cover (border ones
    # carry no stencil); the quadratic fit is exact for quadratics, so 21 x 21 vertices on a 0.5 m sheet bent to
    # R = 0.5 m are within 1e-3 of it in any direction. A saddle z = (x^2 - y^2) / 2 has kappa = +-1: D A; the trace
    # alone (Bergou's Laplacian) would give it none
    n, size, D, R = 21, 0.5, 2.0e-3, 0.5
    b = build_sheet(ClothSheet(resolution=(n, n), size=(size, size), pin="none"))
    st = bending_stencils(b.x, b.tri, D)
    inner = st.stiffness[0::3].sum() / D
    assert inner == pytest.approx(size**2 * (1 - 1 / (n - 1)) ** 2, rel=1e-9)  # all but a half-cell rim
    for direction in (0.0, 30.0, 45.0, 90.0):
        local = b.x @ rotation_matrix((0.0, 0.0, -direction)).T
        u = local[:, 0]
        rolled = np.stack([R * np.sin(u / R), local[:, 1], R * (1.0 - np.cos(u / R))], axis=1)
        rolled = rolled @ rotation_matrix((0.0, 0.0, direction)).T
        assert bending_energy(st, rolled) == pytest.approx(0.5 * D * inner / R**2, rel=1e-3)
    saddle = b.x.copy()
    saddle[:, 2] = 0.5 * (b.x[:, 0] ** 2 - b.x[:, 1] ** 2)
    assert bending_energy(st, saddle) == pytest.approx(D * inner, rel=1e-6)
    # zero in the rest shape and after any rigid motion of it
    moved = b.x @ rotation_matrix((30.0, -20.0, 75.0)).T + np.array([0.3, -1.0, 2.0])
    exact = 0.5 * D * inner / R**2
    assert bending_energy(st, b.x) < 1e-12 * exact
    assert bending_energy(st, moved) < 1e-12 * exact


def strip(nx, ny, rho, D, **keys):
    """A strip 0.2 m x 0.04 m along x from x = 0, clamped by pinning its first two columns."""
    return ClothSheet(
        resolution=(nx, ny),
        size=(0.2, 0.04),
        center=(0.1, 0.0, 0.0),
        areal_density=rho,
        pin=[[i, j] for i in range(2) for j in range(ny)],
        bend_stiffness=D,
        self_collision=False,
        **keys,
    )


def beam_tip(nx, ny, rho, D, g=9.81):
    """Euler-Bernoulli: w_tip = q L^4 / (8 D b_eff) with q = rho g b, L from the clamp (the second column) and b_eff
    = b - dy, the width the interior triangles cover (``bending``)."""
    dx, dy = 0.2 / (nx - 1), 0.04 / (ny - 1)
    return rho * g * 0.04 * (0.2 - dx) ** 4 / (8.0 * D * (0.04 - dy))


def static_tip(nx, ny, rho, D):
    """The small-deflection tip of the discrete strip: K w = f with K the bending energy's Hessian over the vertices'
    out-of-plane displacement and f their weights, solved directly (numpy)."""
    b = build_sheet(strip(nx, ny, rho, D))
    st = bending_stencils(b.x, b.tri, D)
    K = np.zeros((len(b.x), len(b.x)))
    for s in range(len(st)):
        v, w = st.vertex[st.start[s] : st.start[s + 1]], st.weight[st.start[s] : st.start[s + 1]]
        np.add.at(K, (v[:, None], v[None, :]), st.stiffness[s] * np.outer(w, w))
    free = ~b.pinned
    w = np.zeros(len(b.x))
    w[free] = np.linalg.solve(K[np.ix_(free, free)], -9.81 * b.mass[free])
    return -w.reshape(nx, ny)[-1].mean()


def test_bending_converges_to_beam_theory_under_refinement():
    # the fit's second derivatives are first-order accurate next to the clamp, so the tip's error halves with the
    # edge length (measured 12.7 %, 6.1 %, 3.0 % at dx = L / 20, L / 40, L / 80)
    errors = [
        static_tip(nx, ny, 20.0, 1.0) / beam_tip(nx, ny, 20.0, 1.0) - 1.0 for nx, ny in ((21, 5), (41, 9), (81, 17))
    ]
    assert 0.0 < errors[2] < errors[1] < errors[0] < 0.15
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.2)
    assert errors[1] / errors[2] == pytest.approx(2.0, rel=0.2)


def test_cantilever_tip_deflection_matches_beam_theory():
    # the strip simulated with the explicit bending force (the kernels), stiff springs, damped to rest, D set for
    # w / L = 5 % in beam theory: the tip lands on the discrete small-deflection solution above within 1 % (the
    # geometric nonlinearity ~(w/L)^2 = 0.25 %, the springs' stretch). Against beam theory: the discrete solution's
    # error is first order in dx (test above), so its part at this resolution, r(dx) - r(0) with r(0) Richardson's
    # 2 r(dx / 2) - r(dx), is taken off the simulated tip's, which must then be within that 1 % plus twice the
    # extrapolation's own uncertainty (its change from the pair (dx, dx / 2) to (dx / 2, dx / 4)): not a tolerance
    # set to the error seen at one resolution
    nx, ny, rho = 21, 5, 20.0
    r = [static_tip(a, b, rho, 1.0) / beam_tip(a, b, rho, 1.0) - 1.0 for a, b in ((21, 5), (41, 9), (81, 17))]
    limit, limit_finer = 2.0 * r[1] - r[0], 2.0 * r[2] - r[1]
    tolerance = 0.01 + 2.0 * abs(limit - limit_finer)
    D = beam_tip(nx, ny, rho, 1.0) / (0.05 * 0.2)
    sheet = strip(nx, ny, rho, D, stretch_stiffness=2.0e4, shear_stiffness=1.0e4, damping=30.0)
    # explicit bending's step limit (omega dt = sqrt(3), as scene validation uses it), here at omega dt = 1.56 < 2
    sim = cloth_only(sheet, dt=0.9 * explicit_bending_stable_dt(build_sheet(sheet), D))
    for _ in range(int(0.25 / sim.model.dt)):  # the first mode's period is 0.15 s; damping leaves e^-7.5 of it
        sim.step()
    x = sim.state.cloth_x.numpy().reshape(nx, ny, 3)
    assert -x[-1, :, 2].mean() == pytest.approx(static_tip(nx, ny, rho, D), rel=0.01)
    simulated = -x[-1, :, 2].mean() / (0.05 * 0.2) - 1.0
    corrected = simulated - (r[0] - limit)
    print(f"tip vs beam theory: {simulated:+.4f} at L / 20, {corrected:+.4f} corrected, tolerance {tolerance:.4f}")
    assert abs(corrected) < tolerance, (simulated, r, corrected, tolerance)
    assert tolerance < 0.03  # the convergence is first order as measured, or the extrapolation means nothing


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
        resolution=(13, 13),
        size=(0.5, 0.5),
        rotation=(90.0, 0.0, 0.0),
        center=(0.0, 0.0, 0.0),
        areal_density=0.15,
        stretch_stiffness=1.0e4,
        shear_stiffness=100.0,
        bend_stiffness=1.0e-5,
        damping=8.0,
        pin=[[0, 12], [12, 12]],
        solver="xpbd",
        iterations=5,
        max_strain=0.01,
        self_collision=False,
    )
    sim = cloth_only(sheet, dt=2.2e-4)
    cs = sim.model.cloth_solver
    worst = 0.0
    for k in range(int(0.6 / sim.model.dt)):
        sim.step()
        if k % 100 == 0:
            worst = max(worst, edge_strain(sim.state.cloth_x.numpy(), cs.stat_edges, cs.stat_rest).max())
    x = sim.state.cloth_x.numpy()
    assert np.all(np.isfinite(x))
    assert worst <= 0.01 + 1e-4
    assert edge_strain(x, cs.stat_edges, cs.stat_rest).max() <= 0.01 + 1e-4
    pins_z = sim.model.cloth_x0[[12, 12 * 13 + 12], 2].mean()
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
