"""The exact coupling (``coupling/exact.py``): closest points against brute force, no crossing, exact momentum."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from helpers import ball_scene, below_sheet, in_ci_tier
from leak_check import LeakCheck
from test_coupling import closest_triangles, point_triangle_distance

from sphcloth import Run, Simulator, parse_scene
from sphcloth.builder import ModelBuilder
from sphcloth.cloth.mesh import ClothMesh
from sphcloth.cloth.sheet import ClothSheet
from sphcloth.core.surface import FAR, closest_point_weights
from sphcloth.scene import shipped_scenes

TABLECLOTH = str(shipped_scenes()["drape"].parent / "meshes" / "tablecloth.obj")


@wp.kernel
def eval_weights(
    a: wp.array(dtype=wp.vec3), b: wp.array(dtype=wp.vec3), c: wp.array(dtype=wp.vec3), p: wp.array(dtype=wp.vec3),
    w: wp.array(dtype=wp.vec3),
):  # fmt: skip
    i = wp.tid()
    w[i] = closest_point_weights(a[i], b[i], c[i], p[i])


def test_closest_point_weights_against_brute_force():
    # random triangles, thin and obtuse among them, and points in every Voronoi region (face, edges, vertices):
    # the point the weights give is in the triangle and as close to p as the brute-force minimum over face and edges
    rng = np.random.default_rng(5)
    n = 4000
    a, b, c = (rng.normal(size=(n, 3)) for _ in range(3))
    c[: n // 4] = a[: n // 4] + 0.02 * (c[: n // 4] - a[: n // 4]) + (b[: n // 4] - a[: n // 4]) * 0.5  # thin
    p = (a + b + c) / 3 + rng.normal(scale=1.5, size=(n, 3))
    a, b, c, p = (v.astype(np.float32).astype(np.float64) for v in (a, b, c, p))
    arrays = [wp.array(v.astype(np.float32), dtype=wp.vec3) for v in (a, b, c, p)]
    w = wp.zeros(n, dtype=wp.vec3)
    wp.launch(eval_weights, n, inputs=arrays, outputs=[w])
    w = w.numpy().astype(np.float64)
    assert np.all(w >= -1e-6) and np.allclose(w.sum(1), 1.0, atol=1e-5)
    q = w[:, :1] * a + w[:, 1:2] * b + w[:, 2:] * c
    brute = np.array([point_triangle_distance(p[k : k + 1], a[k], b[k], c[k])[0] for k in range(n)])
    error = np.abs(np.linalg.norm(p - q, axis=1) - brute)
    assert np.all(error <= 2e-5 * (1.0 + brute)), error.max()


def mesh_sim(points, fold: bool, h_ratio=2.0):
    b = ModelBuilder(
        domain_lower=(-0.5, -0.5, -0.5),
        domain_upper=(0.5, 0.5, 0.5),
        spacing=0.01,
        dt=2e-4,
        coupling="exact",
        cloth_collision=False,
        viscosity=0.5,
    )
    b._add_points(np.asarray(points, float), (0.0, 0.0, 0.0))
    b.add_cloth_sheet(ClothMesh(path=TABLECLOTH, pin_vertices=[0]))
    sim = Simulator(b.finalize("cpu"), threads=1)
    x = sim.model.cloth_x0.astype(np.float64)
    if fold:
        # fold the cloth along x = 0.05 by 120 degrees: a sharp crease, the case where nearest planes disagree
        angle = np.radians(120.0)
        right = x[:, 0] > 0.05
        u = x[right, 0] - 0.05
        x[right, 0] = 0.05 + u * np.cos(angle)
        x[right, 2] = u * np.sin(angle)
    for state in (sim.state_0, sim.state_1):
        state.cloth_x.assign(x.astype(np.float32))
        state.cloth_v.zero_()
    return sim, x


@pytest.mark.parametrize("fold", [False, True], ids=["flat", "folded"])
def test_exact_distance_against_every_triangle(fold):
    rng = np.random.default_rng(7 + fold)
    h = 0.02
    # points near the irregular tablecloth (triangle areas 66:1), flat or folded
    sim, _ = mesh_sim(np.zeros((1, 3)), fold)
    x = sim.state.cloth_x.numpy().astype(np.float64)
    tri = sim.model.cloth_tri_np
    faces = x[tri]
    pick = rng.integers(0, len(tri), 600)
    w = rng.dirichlet([1, 1, 1], 600)
    normals = np.cross(faces[:, 1] - faces[:, 0], faces[:, 2] - faces[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    pts = (w[:, :, None] * faces[pick]).sum(1) + normals[pick] * rng.uniform(-0.9 * h, 0.9 * h, (600, 1))
    sim, _ = mesh_sim(pts, fold)
    closest, d = closest_triangles(sim)
    d = d.astype(np.float64)
    brute = np.min([point_triangle_distance(pts, *faces[k]) for k in range(len(tri))], axis=0)
    contact = d < FAR
    # every point within h of the surface and over it (not beyond the rim) is in contact
    assert contact.sum() > 0.9 * len(pts)
    np.testing.assert_allclose(np.abs(d[contact]), brute[contact], atol=2e-6)
    # the triangle kept is a closest one (ties between neighbours allowed): its own distance is the minimum
    t_kept = closest[contact]
    own = np.array(
        [
            point_triangle_distance(pts[k : k + 1], *faces[j])[0]
            for k, j in zip(np.flatnonzero(contact), t_kept, strict=True)
        ]
    )
    np.testing.assert_allclose(own, brute[contact], atol=2e-6)


@in_ci_tier
def test_fast_ball_onto_an_edge_pinned_sheet_does_not_leak():
    # 6 m/s, 7.5 mm a step: the paper's method lets fluid through here (leak counts in the hundreds at 16,384
    # particles and 8 m/s); with the closest point and the swept test no particle ends below the sheet
    run = Run(parse_scene(ball_scene(6.0)), device="cpu", threads=2)
    check = LeakCheck(run)
    try:
        worst = 0
        for _ in range(12):
            frame = run.advance_frame()
            worst = max(worst, below_sheet(frame["fluid_x"], frame["cloth_x"], 41, 41, (0.6, 0.6), 0.002))
        stats = run.stats["frames"]
        assert max(f["near_cloth_count"] for f in stats) > 100, "the ball must hit the sheet"
        check.assert_no_leak()
        assert sum(f["leak_count"] for f in stats) == 0
        assert worst == 0
        # the swept test did stop particles (at 6 m/s the forces alone do not hold all of them)
        assert sum(f["crossings_stopped"] for f in stats) > 0
    finally:
        run.close()


def test_mid_air_collision_conserves_momentum():
    # a ball of fluid thrown at a free tablecloth (no pins, no damping), both falling, far from every wall: the
    # coupling's forces and the swept test's impulses act in equal and opposite pairs, so the total momentum follows
    # P(t) = P0 + M g t; float32 sums over ~3,000 bodies and 1,500 steps keep it to 1e-4 of M g t
    scene = {
        "name": "mid-air",
        "simulation": {"dt": 2e-4, "frame_rate": 50.0, "frames": 6, "coupling": "exact"},
        "domain": {"lower": [-0.5, -0.5, 0.0], "upper": [0.5, 0.5, 2.0]},
        "fluid": {
            "particle_count": 2109,
            "spacing": 0.008,
            "speed_of_sound": 20.0,
            "viscosity": 2.0,
            "spheres": [{"center": [0.0, 0.0, 1.62], "radius": 0.064, "velocity": [0.3, 0.0, -1.5]}],
        },
        "cloth": [
            {
                "mesh": TABLECLOTH,
                "scale": 0.5,
                "center": [0.0, 0.0, 1.5],
                "areal_density": 10.0,
                "stretch_stiffness": 200.0,
                "shear_stiffness": 100.0,
                "damping": 0.0,
            }
        ],
    }
    run = Run(parse_scene(scene), device="cpu", threads=2)
    try:
        m = run.model
        mass_f = m.fluid_particle_mass
        mass_c = m.cloth_vertex_mass_np
        total = mass_f * m.fluid_initial_count + mass_c.sum()
        g = np.asarray(m.gravity)

        def momentum(frame):
            return mass_f * frame["fluid_v"].astype(np.float64).sum(0) + (
                mass_c[:, None] * frame["cloth_v"].astype(np.float64)
            ).sum(0)

        def cloth_momentum(frame):
            return (mass_c[:, None] * frame["cloth_v"].astype(np.float64)).sum(0)

        frame = run.advance_frame()
        p0, t0, pc0 = momentum(frame), float(frame["time"]), cloth_momentum(frame)
        for _ in range(5):
            frame = run.advance_frame()
            elapsed = float(frame["time"]) - t0
            error = momentum(frame) - (p0 + total * g * elapsed)
            assert np.linalg.norm(error) < 1e-4 * total * 9.81 * elapsed, (error, elapsed)
        assert max(f["near_cloth_count"] for f in run.stats["frames"]) > 50, "the ball must hit the cloth"
        # and momentum was exchanged (no coupling at all also gives P0 + M g t): the cloth's change beyond its own fall
        # is the ball's impulse on it. A perfectly inelastic impact at the closing speed (1.5 m/s down) gives the cloth
        # the reduced mass times that (measured: 0.95 of it by the last frame), so half of it is a loose floor, and
        # zero, the uncoupled fall, is far below it
        fluid_mass, cloth_mass = mass_f * m.fluid_initial_count, mass_c.sum()
        exchanged = cloth_momentum(frame) - pc0 - cloth_mass * g * elapsed
        reduced = fluid_mass * cloth_mass / (fluid_mass + cloth_mass)
        print(f"momentum exchanged with the cloth {exchanged} kg m/s; reduced mass x closing speed {reduced * 1.5:.4g}")
        assert exchanged[2] < -0.5 * reduced * 1.5, (exchanged, reduced * 1.5)
        assert frame["fluid_x"][:, 2].min() > 0.5 and frame["cloth_x"][:, 2].min() > 0.5, "far from the floor"
    finally:
        run.close()


@in_ci_tier
def test_fluid_slides_off_a_tilted_sheet_without_leaking():
    # a 0.6 m sheet tilted 35 degrees about y, pinned on its edges, with a ball of fluid dropped onto its upper half:
    # the fluid runs down the slope and off the low edge. Leaks are counted in the sheet's own frame (positions turned
    # back by the tilt, where the sheet is nearly the plane z = 0) by ``below_sheet``, which does not use the
    # coupling's code, among particles within 5 cm of the sheet (a leaked particle at <= 3 m/s is still there a
    # frame later; fluid that has fallen off the low edge onto the floor, 18 cm below it, is not counted)
    from sphcloth.cloth.sheet import rotation_matrix

    scene = ball_scene(1.0)
    scene["domain"] = {"lower": [-0.4, -0.4, 0.0], "upper": [0.8, 0.4, 0.8]}
    scene["simulation"]["frames"] = 24
    scene["fluid"]["particle_count"] = 1767
    scene["fluid"]["spheres"] = [{"center": [-0.05, 0.0, 0.5], "radius": 0.06, "velocity": [0.0, 0.0, -1.0]}]
    scene["cloth"][0].update(center=[0.0, 0.0, 0.35], rotation=[0.0, 35.0, 0.0])
    run = Run(parse_scene(scene), device="cpu", threads=2)
    check = LeakCheck(run)
    R, center = rotation_matrix((0.0, 35.0, 0.0)), np.array([0.0, 0.0, 0.35])
    try:
        worst, off_edge = 0, 0
        for _ in range(24):
            frame = run.advance_frame()
            x = (frame["fluid_x"] - center) @ R
            cloth = (frame["cloth_x"] - center) @ R
            worst = max(worst, below_sheet(x[x[:, 2] > -0.05], cloth, 41, 41, (0.6, 0.6), 0.002))
        off_edge = int(np.sum(x[:, 0] > 0.3))
        stats = run.stats["frames"]
        assert max(f["near_cloth_count"] for f in stats) > 100, "the ball must land on the sheet"
        assert (worst, off_edge > 100) == (0, True), f"{worst} below the sheet, {off_edge} off its low edge"
        assert sum(f["leak_count"] for f in stats) == 0
        check.assert_no_leak()
    finally:
        run.close()


def test_side_is_observed_anew_over_a_flap_folded_onto_the_sheet():
    # a sheet with its right part folded over by 180 degrees about x = 0.04, the flap lying 2 mm above the rest: a
    # particle above the stack faces the flap's back. Its kept side (above the sheet under it) does not carry over to
    # the flap, whose normal points the other way, without any crossing: observed anew, not a leak (a leak there was
    # pushed through the flap by the penalty: drops with strain limiting, before the fix)
    sheet = ClothSheet(resolution=(17, 17), size=(0.32, 0.32), center=(0.0, 0.0, 0.0), pin="all")
    pts = np.array([[-0.005, 0.003, 0.009], [-0.005, 0.003, 0.009]])
    b = ModelBuilder(
        domain_lower=(-0.5, -0.5, -0.5),
        domain_upper=(0.5, 0.5, 0.5),
        spacing=0.01,
        dt=2e-4,
        coupling="exact",
        cloth_collision=False,
        viscosity=0.5,
    )
    b._add_points(pts, (0.0, 0.0, 0.0))
    b.add_cloth_sheet(sheet)
    sim = Simulator(b.finalize("cpu"), threads=1)
    m = sim.model
    x = m.cloth_x0.astype(np.float64)
    flap = x[:, 0] > 0.04 + 1e-9
    x[flap, 0] = 0.08 - x[flap, 0]
    x[flap, 2] = 0.002
    for st in (sim.state_0, sim.state_1):
        st.cloth_x.assign(x.astype(np.float32))
        st.cloth_v.zero_()
    corners = x[m.cloth_tri_np]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    centroid = corners.mean(1)
    up, down = normals[:, 2] > 0, normals[:, 2] < 0
    assert up.sum() and down.sum()
    planar = ((centroid[:, :2] - pts[0, :2]) ** 2).sum(1)
    under = int(np.flatnonzero(up)[np.argmin(planar[up])])  # the sheet's triangle under the particle, facing up
    over = np.flatnonzero(down)[np.argsort(planar[down])[:2]]  # the flap's two triangles nearest, facing down
    h = m.fluid_smoothing_length
    assert pts[0, 2] - 0.002 < h

    def step_sides(codes):
        side = np.full(m.fluid_particle_capacity, -1, np.int32)
        side[: len(codes)] = codes
        sim.state_0.fluid_cloth_side.assign(side)
        closest, d = closest_triangles(sim)
        return closest, sim.state_1.fluid_cloth_side.numpy()[np.argsort(sim.state_1.fluid_id.numpy()[:2])], d

    # 0: kept above the sheet's triangle (facing up); 1: kept on the normal's side of a flap triangle (facing down,
    # the same way as the closest), where the particle is not: that is still a leak
    closest, codes, d = step_sides([4 * under + 2 + 1, 4 * int(over[1]) + 2 + 1])
    assert np.all(down[closest]), closest  # the closest triangle is the flap's
    assert codes[0] % 2 == 0 and d[0] > 0, (codes, d)  # observed anew: on the flap's back, in contact, no leak
    assert d[1] < 0  # kept across two flap triangles facing the same way: a leak


def test_a_kept_side_counts_a_leak_only_within_one_step_of_the_face():
    # Reference: a particle crosses the cloth at most LEAK_REACH h a step (CFL: 0.4 h at the speed of sound), so one
    # found on the other side of a face from its kept side, with the closest point inside the face, has leaked only
    # if it lies within that reach of the face. Farther it cannot have crossed since the last step: its kept side was
    # wrong (adopted at a fold's crease, where the pseudo-normal averages faces of opposite orientation: fold at
    # 65,536 particles, 0.79 h) and it is observed anew, not counted and not pushed through the cloth.
    sheet = ClothSheet(resolution=(17, 17), size=(0.32, 0.32), center=(0.0, 0.0, 0.0), pin="all")
    b = ModelBuilder(
        domain_lower=(-0.5, -0.5, -0.5),
        domain_upper=(0.5, 0.5, 0.5),
        spacing=0.01,
        dt=2e-4,
        coupling="exact",
        cloth_collision=False,
        viscosity=0.5,
    )
    h = 2.0 * 0.01
    heights = [0.79 * h, 0.3 * h, 0.79 * h]
    pts = np.array([[-0.005 + 0.04 * k, 0.003, z] for k, z in enumerate(heights)])
    b._add_points(pts, (0.0, 0.0, 0.0))
    b.add_cloth_sheet(sheet)
    sim = Simulator(b.finalize("cpu"), threads=1)
    assert sim.model.fluid_smoothing_length == pytest.approx(h)
    tri = sim.model.cloth_tri_np
    x = sim.model.cloth_x0.astype(np.float64)
    corners = x[tri]
    assert np.all(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])[:, 2] > 0)  # facing up
    closest, _ = closest_triangles(sim)
    # kept below (side bit 0) for the first two, in contact; the third keeps the side it is on
    codes = [4 * int(closest[0]) + 2, 4 * int(closest[1]) + 2, 4 * int(closest[2]) + 2 + 1]
    side = np.full(sim.model.fluid_particle_capacity, -1, np.int32)
    side[:3] = codes
    sim.state_0.fluid_cloth_side.assign(side)
    closest, d = closest_triangles(sim)
    t = sim.state_1
    out = t.fluid_cloth_side.numpy()[np.argsort(t.fluid_id.numpy()[:3])]
    np.testing.assert_allclose(np.abs(d), heights, rtol=1e-5)
    assert out[0] % 2 == 1 and d[0] > 0, (out, d)  # beyond the reach: observed anew, above, no leak
    assert out[1] % 2 == 0 and d[1] < 0, (out, d)  # within it: kept below, a leak
    assert out[2] % 2 == 1 and d[2] > 0, (out, d)


def slabs_scene(name: str, bottoms: list[float], cloth: bool = True, coupling: str = "exact") -> dict:
    """Slabs of fluid at rest, without gravity, each 19 x 19 x 3 particles at 1 cm from its bottom z in ``bottoms``
    [m] (a block's layers lie half a spacing inside it), 3 mm off the sheet's 1 cm grid so that particles project
    inside its faces; with ``cloth``, a pinned sheet lies in z = 0.2 m."""
    scene = {
        "name": name,
        "simulation": {"dt": 1e-4, "frame_rate": 60.0, "frames": 1, "coupling": coupling, "cloth_collision": False},
        "domain": {"lower": [-0.2, -0.2, 0.0], "upper": [0.2, 0.2, 0.4]},
        "fluid": {
            "particle_count": len(bottoms) * 1083,
            "spacing": 0.01,
            "speed_of_sound": 15.0,
            "viscosity": 1.0,
            "gravity": [0.0, 0.0, 0.0],
            "blocks": [{"lower": [-0.092, -0.092, z], "upper": [0.098, 0.098, z + 0.03]} for z in bottoms],
        },
    }
    if cloth:
        sheet = {"resolution": [31, 31], "size": [0.3, 0.3], "center": [0.0, 0.0, 0.2], "pin": "all"}
        scene["cloth"] = [{**sheet, "stretch_stiffness": 2000.0, "shear_stiffness": 1000.0}]
    return scene


def sandwich_scene(cloth: bool) -> dict:
    """Two slabs on either side of z = 0.2 m, the layers next to that plane half a spacing from it (``slabs_scene``)."""
    return slabs_scene("sandwich", [0.2, 0.17], cloth)


def test_a_particle_that_has_leaked_counts_no_wall_density():
    # Reference: a particle that has leaked through a sheet is in the fluid on the sheet's far side, where its
    # neighbours' sum is its density; the sheet's wall table stands for fluid on that side too, so it must not be
    # added as well (at d = 0, the table's largest value, it doubled the density here). Here the lower slab is made
    # to have leaked (its kept side flipped to the upper one's), and its densities must be the ones with no sheet.
    def densities(cloth: bool) -> dict:
        run = Run(parse_scene(sandwich_scene(cloth)), device="cpu")
        sim = run.sim
        s, t = sim.state_0, sim.state_1
        sim.emit_fluid(s, t)
        sim.build_grids(s, t)
        sim.compute_cloth_distance(s, t)
        n = int(t.fluid_active_count.numpy()[0])
        x0 = run.model.fluid_x0[t.fluid_id.numpy()[:n]]
        if cloth:
            codes = t.fluid_cloth_side.numpy()
            below = np.nonzero(x0[:, 2] < 0.2)[0]
            codes[below] ^= 1  # the other side kept: observed below, they now count as leaked
            wp.copy(t.fluid_cloth_side, wp.array(codes, dtype=int))
            sim.compute_cloth_distance(s, t)
        sim.compute_fluid_density(s, t)
        d = sim.fluid_cloth_distance.numpy()[:n]
        rho = sim.fluid_density.numpy()[:n]
        keys = [tuple(np.round(x * 1e4).astype(int)) for x in x0]
        return {k: (float(r), float(dd)) for k, r, dd in zip(keys, rho, d, strict=True)}

    bare, sheet = densities(False), densities(True)
    leaked = [k for k, (_, d) in sheet.items() if d < 0.0]
    # the lower slab's layer next to the sheet (0.25 h below it), over its faces; the next layer, 0.75 h below, is
    # farther than a particle crosses in one step (LEAK_REACH): observed anew on its own side, not leaked
    assert len(leaked) > 140
    assert all(k[2] == 1950 for k in leaked)
    for k in leaked:
        assert sheet[k][0] == pytest.approx(bare[k][0], rel=1e-6)
    # and the upper slab, on its kept side, does count the sheet's wall
    above = [k for k, (_, d) in sheet.items() if k[2] == 2050 and 0.0 <= d < FAR]
    assert len(above) > 300 and all(sheet[k][0] > bare[k][0] + 100.0 for k in above)


def pressed_scene(coupling: str, depth: float) -> dict:
    """One slab on the pinned sheet in z = 0.2 m with its lowest layer ``depth`` [m] above it (``slabs_scene``): at
    1 cm, the rest spacing, it rests; nearer, it is in contact."""
    return slabs_scene("pressed", [0.2 + depth - 0.005], coupling=coupling)


@pytest.mark.parametrize("coupling", ["exact", "harada2007"])
@pytest.mark.parametrize("depth", [0.001, 0.005])
def test_a_slab_pressed_into_a_sheet_leaves_it_no_faster_than_the_contact_speed(coupling, depth):
    # Reference: eq. 7, made an inelastic contact, resolves a depth at no more than contact_speed = 0.1 c = 1.5 m/s:
    # the pressed layer leaves the sheet at that speed, a piston into the slab at rest, which moves the slab at it;
    # the wave's reflection at the slab's free top doubles the speed there, so no particle should exceed
    # 2 x 1.5 m/s. Before the contact set the particle's speed (it added its push on top of the particle's own
    # separation every step) and the sheet's wall density was read at the pressed distance (810 kg/m^3 at d = 0
    # against 195 at the rest spacing), these slabs were thrown at 17.8 and 12.5 m/s within 40 steps (exact coupling).
    run = Run(parse_scene(pressed_scene(coupling, depth)), device="cpu")
    sim = run.sim
    fastest = 0.0
    for _ in range(40):
        sim.step()
        n = int(sim.state_0.fluid_active_count.numpy()[0])
        fastest = max(fastest, float(np.linalg.norm(sim.state_0.fluid_v.numpy()[:n], axis=1).max()))
    assert fastest <= 2.0 * 1.5, fastest
    assert sim.state_0.fluid_x.numpy()[:n, 2].min() > 0.2  # and nothing went through
