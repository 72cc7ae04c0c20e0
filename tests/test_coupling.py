"""Fluid-cloth coupling of Harada 2007 (sections 5-6): distance, Newton's third law, momentum, weight, leaks."""

import numpy as np
import pytest
import warp as wp
from helpers import SLOW
from leak_check import LeakCheck

from sphcloth import ClothSheet, ModelBuilder, Run, Simulator, load_scene
from sphcloth.cloth.sheet import rotation_matrix
from sphcloth.grid import UniformGrid
from sphcloth.scene import shipped_scenes


def point_triangle_distance(p, a, b, c):
    """Exact distance from points p (N, 3) to one triangle (Ericson, Real-Time Collision Detection 5.1.5)."""
    best = np.full(len(p), np.inf)
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    d_plane = (p - a) @ n
    q = p - d_plane[:, None] * n

    # inside test by barycentric signs
    def inside(q):
        c1 = np.cross(b - a, q - a) @ n
        c2 = np.cross(c - b, q - b) @ n
        c3 = np.cross(a - c, q - c) @ n
        return (c1 >= 0) & (c2 >= 0) & (c3 >= 0)

    ins = inside(q)
    best[ins] = np.abs(d_plane[ins])
    for u, v in ((a, b), (b, c), (c, a)):
        t = np.clip(((p - u) @ (v - u)) / ((v - u) @ (v - u)), 0, 1)
        e = u + t[:, None] * (v - u)
        best = np.minimum(best, np.linalg.norm(p - e, axis=1))
    return best


def sheet_model(points, sheet: ClothSheet, spacing=0.01, lower=(-0.5, -0.5, -0.5), upper=(0.5, 0.5, 0.5)):
    b = ModelBuilder(
        domain_lower=lower,
        domain_upper=upper,
        spacing=spacing,
        dt=2e-4,
        viscosity=2.0,
        coupling="harada2007",
        cloth_collision=False,
    )
    b._add_points(np.asarray(points, float), (0.0, 0.0, 0.0))
    b.add_cloth_sheet(sheet)
    return Simulator(b.finalize("cpu"), threads=1)


def closest_triangles(sim):
    s, t = sim.state_0, sim.state_1
    sim.build_fluid_grid(s, t)
    sim.build_cloth_grid(s, t)
    sim.compute_cloth_distance(s, t)
    n = int(t.fluid_active_count.numpy()[0])
    order = np.argsort(t.fluid_id.numpy()[:n])
    side = t.fluid_cloth_side.numpy()[:n][order]  # 4 * closest triangle + contact and side bits, or -1 if none found
    return np.where(side >= 0, side // 4, -1), sim.fluid_cloth_distance.numpy()[:n][order]


def test_approximate_distance_on_flat_and_curved_sheets():
    rng = np.random.default_rng(2)
    sheet = ClothSheet(resolution=(17, 17), size=(0.32, 0.32), center=(0.0, 0.0, 0.0), pin="all")
    h = 0.02
    # flat sheet: away from the border the closest-centroid triangle's plane distance (eq. 6) is the exact distance
    pts = np.c_[rng.uniform(-0.12, 0.12, (400, 2)), rng.uniform(-0.95 * h, 0.95 * h, 400)]
    sim = sheet_model(pts, sheet)
    tri, d = closest_triangles(sim)
    m = sim.model
    x = m.cloth_x0.astype(np.float64)
    corners = x[m.cloth_tri_np]
    exact = np.min([point_triangle_distance(pts, *corners[k]) for k in range(len(corners))], axis=0)
    assert np.all(tri >= 0)
    np.testing.assert_allclose(np.abs(d), exact, atol=1e-6)
    # eq. 5 is a nearest-centroid search: it equals brute force over all triangles
    centroids = corners.mean(axis=1)
    brute = np.argmin(((pts[:, None, :] - centroids[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(tri, brute)
    # the same with the centroid grid wrapped at periods of 8 cells in y and z (the sheet is 11 cells wide, so rows
    # 8 cells apart share keys): shared keys must not change the result
    m = sim.model
    sim.coupling.cloth_grid = UniformGrid(
        m.domain_lower, m.domain_upper, m.cloth_grid_cell_size, m.cloth_tri_count, "cpu", 16
    )
    assert sim.coupling.cloth_grid.wrapped
    sim.state_0.fluid_cloth_side.fill_(-1)
    np.testing.assert_array_equal(closest_triangles(sim)[0], brute)
    # the remembered triangle (fluid_cloth_side // 4) seeds the search as a bound; any seed, the right one, a
    # neighbour's, a far one or none, must give the same answer
    nt = m.cloth_tri_count
    seeds = np.stack([brute, np.roll(brute, 1), rng.integers(0, nt, len(pts)), np.full(len(pts), -1)], 1)
    seeds = seeds[np.arange(len(pts)), rng.integers(0, 4, len(pts))]
    side = np.full(m.fluid_particle_capacity, -1, np.int32)
    side[: len(pts)] = np.where(seeds >= 0, 4 * seeds + rng.integers(0, 4, len(pts)), -1)
    sim.state_0.fluid_cloth_side.assign(side)
    np.testing.assert_array_equal(closest_triangles(sim)[0], brute)

    # curved sheet (a cylinder of radius R): the plane of the nearest triangle misses the exact distance by at most
    # the sagitta of a triangle, ~ (triangle size)^2 / (2 R), the error the paper accepts for small polygons
    R = 0.3
    bent = x.copy()
    bent[:, 2] = R - np.sqrt(R**2 - bent[:, 0] ** 2)
    surface_z = R - np.sqrt(R**2 - pts[:, 0] ** 2)
    pts_c = pts.copy()
    pts_c[:, 2] = surface_z + np.abs(pts[:, 2])
    sim = sheet_model(pts_c, sheet)
    sim.state.cloth_x.assign(bent.astype(np.float32))
    sim.state.cloth_v.zero_()
    tri, d = closest_triangles(sim)
    corners = bent[sim.model.cloth_tri_np]
    exact = np.min([point_triangle_distance(pts_c, *corners[k]) for k in range(len(corners))], axis=0)
    near = exact < h
    edge = 0.32 / 16 * np.sqrt(2)
    assert near.sum() > 200
    assert np.all(np.abs(np.abs(d[near]) - exact[near]) <= edge**2 / (2 * R) + 1e-6)
    brute = np.argmin(((pts_c[:, None, :] - corners.mean(1)[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(tri[near], brute[near])


def test_tilted_and_stacked_sheets_bound_the_search_without_losing_contacts():
    # the search is skipped beyond a voxel of each sheet's box along its own axes (compute_cloth_bounds): points
    # within 0.9 h of either sheet, a tilted one and a flat one above it, must still get the brute-force triangle
    rng = np.random.default_rng(4)
    h = 0.02
    tilted = ClothSheet(resolution=(17, 17), size=(0.32, 0.32), center=(0.0, 0.0, 0.0), rotation=(25.0, 10.0, 0.0))
    flat = ClothSheet(resolution=(17, 17), size=(0.32, 0.32), center=(0.0, 0.0, 0.15))
    b = ModelBuilder(
        domain_lower=(-0.5, -0.5, -0.5),
        domain_upper=(0.5, 0.5, 0.5),
        spacing=0.01,
        dt=2e-4,
        coupling="harada2007",
        cloth_collision=False,
        viscosity=0.5,
    )
    sheets = [tilted, flat]
    pts = []
    for sheet in sheets:
        R = rotation_matrix(sheet.rotation)
        local = np.c_[rng.uniform(-0.12, 0.12, (300, 2)), rng.uniform(-0.9 * h, 0.9 * h, 300)]
        pts.append(local @ R.T + np.asarray(sheet.center))
    pts = np.concatenate(pts)
    b._add_points(pts, (0.0, 0.0, 0.0))
    for sheet in sheets:
        b.add_cloth_sheet(sheet)
    sim = Simulator(b.finalize("cpu"), threads=1)
    assert sim.model.cloth_sheet_boxes == 1
    tri, _ = closest_triangles(sim)
    centroids = sim.model.cloth_x0[sim.model.cloth_tri_np].astype(np.float64).mean(1)
    brute = np.argmin(((pts[:, None, :] - centroids[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(tri, brute)
    # and the sheet boxes are tight: half way between the sheets, beyond a voxel of both, the search is not run
    bounds = sim.coupling.cloth_bounds.numpy().reshape(-1, 6)
    assert np.all(bounds[1:, 5] - bounds[1:, 2] < 1e-5)  # each sheet is flat along its own normal
    assert bounds[0, 5] - bounds[0, 2] > 0.2  # while the axis-aligned box of both is tall


def test_side_kept_only_across_the_plane_it_was_kept_against():
    # a sheet folded along x = 0 into a roof (z = -2 |x|): the planes of the two halves disagree about points near the
    # ridge. The kept side (fluid_cloth_side = 4 t + 2 in_contact + side, coupling notes) is relative to the kept
    # triangle's normal; a particle is a leak (signed distance < 0) only if it is past the kept plane itself
    sheet = ClothSheet(resolution=(17, 17), size=(0.32, 0.32), center=(0.0, 0.0, 0.0), pin="all")
    pts = np.array([[-0.012, 0.0, -0.018], [-0.002, 0.0, 0.006]])  # under the right half's plane / above both
    sim = sheet_model(pts, sheet)
    m = sim.model
    x = m.cloth_x0.astype(np.float64)
    x[:, 2] = -2.0 * np.abs(x[:, 0])
    for st in (sim.state_0, sim.state_1):
        st.cloth_x.assign(x.astype(np.float32))
        st.cloth_v.zero_()
    corners = x[m.cloth_tri_np]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    near = np.argmin(((pts[:, None] - corners.mean(1)[None]) ** 2).sum(-1), axis=1)
    # the kept triangle: the right-half one nearest the particle's mirror image
    mirror = pts * np.array([-1.0, 1.0, 1.0])
    kept = np.argmin(((mirror[:, None] - corners.mean(1)[None]) ** 2).sum(-1), axis=1)
    assert np.all(corners[near].mean(1)[:, 0] < 0) and np.all(corners[kept].mean(1)[:, 0] > 0)

    def bit(t, p):
        return int(np.dot(normals[t], p - corners[t, 0]) >= 0)

    observed = [bit(near[k], pts[k]) for k in range(2)]
    on_kept = [bit(kept[k], pts[k]) for k in range(2)]
    assert observed[0] != on_kept[0] and observed[1] == on_kept[1]  # point 0 is where the planes disagree

    def step_sides(codes):
        side = np.full(m.fluid_particle_capacity, -1, np.int32)
        side[:2] = codes
        sim.state_0.fluid_cloth_side.assign(side)
        _, d = closest_triangles(sim)
        return sim.state_1.fluid_cloth_side.numpy()[np.argsort(sim.state_1.fluid_id.numpy()[:2])], d

    # in contact, on its kept triangle's side: not past that plane, so the new triangle's side is observed, no leak
    codes, d = step_sides([4 * kept[0] + 2 + on_kept[0], 4 * kept[1] + 2 + on_kept[1]])
    np.testing.assert_array_equal(codes, 4 * near + 2 + np.array(observed))
    assert np.all(d >= 0)
    # in contact and past its kept triangle's plane (point 1, where the planes agree): a crossing, kept and counted
    codes, d = step_sides([-1, 4 * kept[1] + 2 + 1 - on_kept[1]])
    assert codes[1] == 4 * near[1] + 2 + 1 - observed[1] and d[1] < 0
    # the same side bit observed out of contact (beyond a border, or h away) is not kept: observed anew
    codes, d = step_sides([-1, 4 * kept[1] + 1 - on_kept[1]])
    assert codes[1] == 4 * near[1] + 2 + observed[1] and d[1] >= 0
    # and on the same triangle in contact, a side the particle is not on is a leak
    codes, d = step_sides([-1, 4 * near[1] + 2 + 1 - observed[1]])
    assert d[1] < 0


def falling_pair(pin="none", damping=0.0):
    """A block of fluid thrown down onto a free sheet just below it, far from every wall."""
    b = ModelBuilder(
        domain_lower=(-1, -1, -1),
        domain_upper=(1, 1, 1),
        spacing=0.01,
        dt=2.5e-4,
        viscosity=2.0,
        speed_of_sound=15.0,
        coupling="harada2007",
        cloth_collision=False,
    )
    b.add_fluid_block((-0.05, -0.05, 0.012), (0.05, 0.05, 0.08), velocity=(0.0, 0.0, -0.5))
    b.add_cloth_sheet(
        ClothSheet(
            resolution=(13, 13),
            size=(0.16, 0.16),
            center=(0.0, 0.0, 0.0),
            areal_density=4.0,
            stretch_stiffness=400.0,
            shear_stiffness=200.0,
            damping=damping,
            pin=pin,
        )
    )
    return Simulator(b.finalize("cpu"), threads=2)


def momentum(sim):
    m = sim.model
    n = int(sim.state.fluid_active_count.numpy()[0])
    p_fluid = m.fluid_particle_mass * sim.state.fluid_v.numpy()[:n].astype(np.float64).sum(0)
    v_cloth = sim.state.cloth_v.numpy().astype(np.float64)
    p_cloth = (m.cloth_vertex_mass_np[:, None] * v_cloth).sum(0)
    return p_fluid + p_cloth, n * m.fluid_particle_mass + m.cloth_vertex_mass_np.sum()


def test_newtons_third_law_and_free_fall_momentum():
    sim = falling_pair()
    p0, _ = momentum(sim)
    exchanged = []

    def check_exchange(phase):
        # at the start of the fluid forces the coupling forces on the fluid (as accelerations) and their reaction on
        # the cloth are in
        if phase != "forces":
            return
        n = int(sim.state_0.fluid_active_count.numpy()[0])
        on_fluid = sim.model.fluid_particle_mass * sim.fluid_acceleration.numpy()[:n].astype(np.float64)
        on_cloth = sim.cloth_fluid_force.numpy().astype(np.float64)
        # eq. 10-11: what the cloth receives is minus what the fluid receives, to float32 summation error
        scale = np.abs(on_fluid).sum() + 1e-30
        assert np.all(np.abs(on_fluid.sum(0) + on_cloth.sum(0)) <= 1e-5 * scale + 1e-9)
        exchanged.append(np.abs(on_fluid).sum())

    sim.phase_hook = check_exchange
    steps = 600
    for _ in range(steps):
        sim.step()
    assert len(exchanged) == steps
    assert max(exchanged) > 0.1, "the fluid must actually press on the sheet"
    # nothing pinned, no wall touched, no damping: total momentum grows by M g t exactly as in free fall
    p, mass = momentum(sim)
    expected = mass * -9.81 * steps * sim.model.dt
    assert abs((p[2] - p0[2]) / expected - 1.0) < 1e-3
    assert np.all(np.abs(p[:2]) < 1e-3 * abs(expected))


def test_sheet_held_flat_carries_the_weight_of_the_fluid_on_it():
    b = ModelBuilder(
        domain_lower=(0, 0, 0),
        domain_upper=(0.12, 0.12, 0.2),
        spacing=0.01,
        dt=3e-4,
        viscosity=2.0,
        speed_of_sound=15.0,
        coupling="harada2007",
        cloth_collision=False,
    )
    b.add_fluid_block((0.0, 0.0, 0.06), (0.12, 0.12, 0.12))
    b.add_cloth_sheet(ClothSheet(resolution=(13, 13), size=(0.12, 0.12), center=(0.06, 0.06, 0.05), pin="all"))
    sim = Simulator(b.finalize("cpu"), threads=2)
    weight = sim.model.fluid_initial_count * sim.model.fluid_particle_mass * 9.81
    forces = []
    for step in range(5000):  # 1.5 s
        sim.step()
        if step >= 4000:
            forces.append(sim.stat_force_on_cloth.numpy()[0].copy())
    f = np.mean(forces, axis=0)
    # at rest the sheet carries the whole weight (the side walls carry only friction, zero at rest); WCSPH settles
    # to within a few per cent over the last 0.3 s
    assert abs(-f[2] / weight - 1.0) < 0.05, (f, weight)
    assert np.all(np.abs(f[:2]) < 0.02 * weight)


LEAK_CASES = [
    # the paper's coupling at 4096 particles: the coarsest size at which a particle (1.5 cm) is still no wider than a
    # cloth quad (1.56 cm), its method's limit
    pytest.param("pour", "harada2007", 4096, 36, marks=SLOW),
    # two-sheets: its whole 80 frames (the README's claim), through the stream's landing on the second sheet
    pytest.param("two-sheets", "exact", 4096, 80, marks=SLOW),
    # the exact coupling: particles 2.4 cm wide on 1.56 cm quads (1,024), and the irregular tablecloth
    pytest.param("pour", "exact", 1024, 36, marks=SLOW),
    pytest.param("pour", "exact", 4096, 36, marks=SLOW),
    # the shipped sheets limit strain: drops rebounds (frames 15-17) and crumples near its border into flaps turned over
    # onto it, where a particle faces a flap's back without crossing anything (the side is observed anew)
    pytest.param("drops", "exact", 4096, 24, marks=SLOW),
    pytest.param("drape", "exact", 4096, 36, marks=SLOW),
    # 262,144 particles (3.8 mm) and 1,000,000 (2.4 mm, a tenth of the 1.56 cm quads) on the same sheet, to a frame or
    # two after the jet lands: 100-340 s and 980 s on 2 cores without the leak check
    *(
        pytest.param("pour", "exact", particles, frames, marks=SLOW)
        for particles, frames in ((262144, 9), (1000000, 11))
    ),
]


def leak_case_id(case) -> str:
    values = case if type(case) is tuple else case.values  # a pytest.param is a tuple too
    return "-".join(map(str, values[:3])) + ("" if values[3] in (36, 40, 24, 9, 11) else f"-{values[3]}-frames")


@pytest.mark.parametrize("name,coupling,particles,frames", LEAK_CASES, ids=[leak_case_id(c) for c in LEAK_CASES])
def test_no_fluid_leaks_through_the_cloth(name, coupling, particles, frames):
    scene = load_scene(name)
    scene = scene.model_copy(update={"simulation": scene.simulation.model_copy(update={"coupling": coupling})})
    run = Run(scene, device="cpu", particles=particles)
    # independent of the coupling's code and its counter: every particle's motion in every step swept against the
    # cloth's, and its side of the true closest face (tests/leak_check.py)
    check = LeakCheck(run)
    for _ in range(frames):
        frame = run.advance_frame()
    leaks = [f["leak_count"] for f in run.stats["frames"]]
    near = [f["near_cloth_count"] for f in run.stats["frames"]]
    assert max(near) > 0, "the fluid must reach the cloth"
    assert sum(leaks) == 0, leaks
    check.assert_no_leak()
    # and the cloth visibly sags under the fluid (the runs of 262,144 and more stop as the jet lands)
    sag = 0.05 if particles <= 65536 else 0.002
    assert frame["cloth_x"][:, 2].min() < run.model.cloth_x0[:, 2].min() - sag


@pytest.mark.parametrize("name", sorted(shipped_scenes()))
def test_every_shipped_scene_runs_a_few_frames(name):
    # every scene the package ships, stepped at a small size, with the independent leak check watching each step
    run = Run(load_scene(name), device="cpu", particles=2048)
    check = LeakCheck(run)
    for _ in range(2):
        frame = run.advance_frame()
    for key in ("fluid_x", "fluid_v", "fluid_rho", "cloth_x"):
        assert np.all(np.isfinite(frame[key])), key
    assert len(frame["fluid_x"]) > 0 or load_scene(name).fluid.emitters
    assert sum(f["leak_count"] for f in run.stats["frames"]) == 0
    check.assert_no_leak()
    wp.synchronize()
