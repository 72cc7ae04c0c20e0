"""Colliders: signed distances against closed forms, kinematic poses, cloth resting on a sphere, Coulomb friction on a
slope (tan(theta) = mu), and a scene without colliders stepping exactly as before."""

import math
from pathlib import Path

import numpy as np
import pytest
import warp as wp

import sphcloth
from sphcloth.bench import paper_cloth
from sphcloth.builder import ModelBuilder
from sphcloth.cloth.sheet import ClothSheet
from sphcloth.collision.colliders import collider_distance_at, upload_colliders
from sphcloth.collision.shapes import Collider, axis_angle_matrix, build_collider, posed_vertices

CUP = Path(sphcloth.__file__).parent / "scenes" / "meshes" / "cup.obj"
# float32 positions of order 1 m carry ~6e-8 m; a projection and a distance evaluation are a few roundings each
FLOAT32_TOLERANCE = 2e-6


def sdf_box(p, half):
    q = np.abs(p) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def distances(collider: Collider, points, time=0.0, reach=10.0):
    built = build_collider(collider)
    params, meshes = upload_colliders([built], "cpu")
    d, n = collider_distance_at(params, points, time, reach, "cpu")
    del meshes
    return d, n


def random_points(n=2000, seed=1, scale=0.6):
    return np.random.default_rng(seed).uniform(-scale, scale, (n, 3))


def test_analytic_signed_distances_match_closed_forms_and_normals_are_their_gradients():
    p = random_points()
    rotation = (20.0, -35.0, 50.0)
    R = sphcloth.cloth.sheet.rotation_matrix(rotation)
    center = np.array([0.05, -0.02, 0.1])
    local = (p - center) @ R  # R^T (p - c), row-wise
    cases = [
        (Collider("sphere", center=tuple(center), radius=0.25), np.linalg.norm(p - center, axis=1) - 0.25),
        (
            Collider("box", lower=(-0.2, -0.1, -0.3), upper=(0.2, 0.3, 0.1), rotation=rotation),
            sdf_box((p - [0.0, 0.1, -0.1]) @ R, np.array([0.2, 0.2, 0.2])),
        ),
        (
            Collider("capsule", center=tuple(center), radius=0.1, half_height=0.2, rotation=rotation),
            np.linalg.norm(local - np.c_[0 * local[:, :2], np.clip(local[:, 2], -0.2, 0.2)], axis=1) - 0.1,
        ),
        (Collider("plane", center=tuple(center), normal=(1.0, 2.0, 2.0)), (p - center) @ (np.array([1, 2, 2]) / 3.0)),
    ]
    for collider, expected in cases:
        d, n = distances(collider, p)
        np.testing.assert_allclose(d, expected, atol=FLOAT32_TOLERANCE, err_msg=collider.shape)
        # the normal is grad d: a small step along it changes d by the step (away from the shape's creases)
        step = 1e-3
        d2, _ = distances(collider, p + step * n)
        smooth = np.abs(d) > 2 * step
        np.testing.assert_allclose((d2 - d)[smooth], step, atol=2e-5, err_msg=collider.shape)


def test_mesh_collider_distance_and_sign_match_the_cup_it_tessellates():
    # the cup (tools/make_cup.py): outer radius 0.105, inner 0.08, height 0.16, inner floor 0.025; a 64-gon, whose
    # flats lie up to R (1 - cos(pi / 64)) = 1.3e-4 m inside the circle
    center = np.array([0.0, 0.0, 0.1])
    p = random_points(4000, seed=2, scale=0.2) + center
    d, _ = distances(Collider("mesh", mesh=str(CUP), center=tuple(center)), p, reach=0.3)
    x = p - center + [0.0, 0.0, 0.08]  # the file's frame: base on z = 0
    r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
    # the cup as a union of the wall ring and the base slab, by 2-d distances in (r, z)
    wall = np.stack([np.maximum(0.08 - r, r - 0.105), np.maximum(-z, z - 0.16)], 1)
    base = np.stack([r - 0.105, np.maximum(-z, z - 0.025)], 1)

    def sdf2(q):
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)

    # the union's distance is the least of its pieces' outside it; inside, where the pieces overlap, only its sign
    expected = np.minimum(sdf2(wall), sdf2(base))
    outside = expected > 0
    np.testing.assert_allclose(d[outside], expected[outside], atol=2e-4)
    clear = np.abs(expected) > 2e-4
    assert np.all(np.sign(d[clear]) == np.sign(expected[clear]))
    assert (~outside).sum() > 100  # the sample reaches into the walls


def test_kinematic_pose_moves_between_start_and_stop_only():
    c = Collider(
        "box",
        lower=(-0.1, -0.05, -0.05),
        upper=(0.1, 0.05, 0.05),
        velocity=(0.2, 0.0, 0.1),
        angular_velocity=(0.0, 0.0, 2.0),
        start=0.1,
        stop=0.4,
    )
    built = build_collider(c)
    p = random_points(500, seed=3, scale=0.4)
    for time in (0.0, 0.1, 0.25, 0.4, 0.9):
        tau = min(max(time - 0.1, 0.0), 0.3)
        center = np.array([0.2, 0.0, 0.1]) * tau
        R = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), 2.0 * tau)
        d, _ = distances(c, p, time)
        np.testing.assert_allclose(d, sdf_box((p - center) @ R, np.array([0.1, 0.05, 0.05])), atol=FLOAT32_TOLERANCE)
        corners = posed_vertices(built, time)
        np.testing.assert_allclose(corners.mean(0), center, atol=1e-6)


def builder_with_a_drop(lower=(-0.5, -0.5, 0.0), upper=(0.5, 0.5, 1.0), spacing=0.02, dt=2e-4):
    """A box with a few fluid particles resting in one corner (a scene must have fluid), for cloth-collider tests."""
    b = ModelBuilder(
        domain_lower=lower,
        domain_upper=upper,
        spacing=spacing,
        dt=dt,
        viscosity=2.0,
        speed_of_sound=15.0,
        coupling="harada2007",
        cloth_collision=False,
    )
    b.add_fluid_block(lower, np.add(lower, [0.06, 0.06, 0.04]))
    return b


def cloth_energy(m, v):
    return 0.5 * float((m.cloth_vertex_mass_np * (v.astype(np.float64) ** 2).sum(1)).sum())


def test_cloth_falls_onto_a_sphere_keeps_its_thickness_and_comes_to_rest():
    b = builder_with_a_drop()
    b.add_cloth_sheet(
        ClothSheet(
            resolution=(17, 17),
            size=(0.6, 0.6),
            center=(0.0, 0.0, 0.58),
            areal_density=0.5,
            stretch_stiffness=500.0,
            shear_stiffness=250.0,
            damping=2.0,
            pin="none",
        )
    )
    b.add_collider(Collider("sphere", center=(0.0, 0.0, 0.3), radius=0.2, friction=0.8))
    m = b.finalize("cpu")
    sim = sphcloth.Simulator(m, threads=1)
    thickness = m.cloth_thickness.numpy()
    # the default thickness: half the mean edge of the grid's triangles, 2 * 16 * 17 sides of 0.0375 m and 16 * 16
    # diagonals of 0.0375 sqrt(2)
    sides, diagonals = 2 * 16 * 17, 16 * 16
    mean_edge = 0.0375 * (sides + diagonals * math.sqrt(2)) / (sides + diagonals)
    assert thickness[0] == pytest.approx(0.5 * mean_edge, rel=1e-5)
    energies, gaps = [], []
    for _ in range(50):  # 1 s
        for _ in range(100):
            sim.step()
        x, v = sim.state.cloth_x.numpy(), sim.state.cloth_v.numpy()
        d = np.linalg.norm(x - [0.0, 0.0, 0.3], axis=1) - 0.2  # the sphere's distance, closed form
        gaps.append(float((d - thickness).min()))
        energies.append(cloth_energy(m, v))
    # every vertex at its thickness or farther after every step (within float32 rounding), and the sheet touches
    assert min(gaps) >= -FLOAT32_TOLERANCE, gaps
    assert gaps[-1] < 1e-4
    # it falls (energy rises), lands, and the springs' damping and friction bring it to rest
    peak = max(energies)
    assert energies[-1] < 0.01 * peak, energies
    # it rests on the sphere: its middle over the top, at the thickness
    top = x[np.argmax(x[:, 2])]
    assert top[2] == pytest.approx(0.5 + thickness[0], abs=2e-3)


@pytest.mark.parametrize("degrees", [20.0, 35.0])
def test_friction_holds_a_sheet_below_the_friction_angle_and_lets_it_slide_above(degrees):
    mu = 0.5  # friction angle atan(0.5) = 26.6 degrees
    theta = math.radians(degrees)
    normal = np.array([0.0, -math.sin(theta), math.cos(theta)])
    thickness = 0.005
    b = builder_with_a_drop(lower=(-0.5, -0.5, -0.5), upper=(0.5, 0.5, 0.5), dt=1e-4)
    b.add_cloth_sheet(
        ClothSheet(
            resolution=(5, 5),
            size=(0.1, 0.1),
            center=tuple(thickness * normal),
            rotation=(degrees, 0.0, 0.0),
            areal_density=0.5,
            stretch_stiffness=500.0,
            shear_stiffness=250.0,
            damping=0.0,  # no air damping: the slide follows Coulomb alone
            pin="none",
            thickness=thickness,
        )
    )
    b.add_collider(Collider("plane", normal=tuple(normal), friction=mu))
    m = b.finalize("cpu")
    sim = sphcloth.Simulator(m, threads=1)
    x0 = sim.state.cloth_x.numpy().mean(0)
    steps = 2000
    for _ in range(steps):
        sim.step()
    moved = sim.state.cloth_x.numpy().mean(0) - x0
    t = steps * m.dt
    # down the slope: s(t) = g (sin theta - mu cos theta) t^2 / 2 when tan theta > mu, else it stays
    downhill = np.array([0.0, -math.cos(theta), -math.sin(theta)])
    expected = max(9.81 * (math.sin(theta) - mu * math.cos(theta)), 0.0) * t * t / 2
    assert abs(moved @ normal) < FLOAT32_TOLERANCE  # it stays on the plane, at its thickness
    if math.tan(theta) < mu:
        assert np.linalg.norm(moved) < 1e-6, moved
    else:
        # first order in dt: the discrete slide differs by about dt / t = 0.05 % (measured 0.05 %)
        assert moved @ downhill == pytest.approx(expected, rel=0.005)


def test_a_scene_without_colliders_launches_nothing_new_and_steps_as_before():
    """The steps of today's pipeline (the phases before colliders existed, called in their order) give bit-identical
    states to Simulator.step, and no collider kernel is launched. The paper's cloth model: the shipped sheet's bending
    and strain limiting are phases of their own, after the colliders' time."""
    scene = paper_cloth(sphcloth.load_scene("pour"))
    model = sphcloth.build_model_builder(scene, particles=1024).finalize("cpu")
    assert model.collider_count == 0
    a, b = sphcloth.Simulator(model, threads=1), sphcloth.Simulator(model, threads=1)
    launched = []
    for name in ("launch_rows", "launch_whole"):
        original = getattr(a.launcher, name)

        def record(kernel, *args, _original=original, **kwargs):
            launched.append(kernel.key)
            return _original(kernel, *args, **kwargs)

        setattr(a.launcher, name, record)

    def reference_step(sim):
        s, t = sim.state_0, sim.state_1
        sim.emit_fluid(s, t)
        sim.build_grids(s, t)
        sim.compute_cloth_distance(s, t)
        sim.compute_fluid_density(s, t)
        sim.eval_coupling_forces(s, t)
        sim.eval_fluid_forces(s, t)
        sim.integrate_cloth(s, t)
        sim.integrate_fluid(s, t)
        sim.solve_cloth_crossings(s, t)
        sim.state_0, sim.state_1 = t, s
        sim.step_count += 1

    for _ in range(400):  # the emitter's first discs reach and settle on nothing yet: fluid moves, cloth sags
        a.step()
        reference_step(b)
    for key in ("fluid_x", "fluid_v", "fluid_id", "cloth_x", "cloth_v"):
        assert np.array_equal(getattr(a.state, key).numpy(), getattr(b.state, key).numpy()), key
    assert np.array_equal(a.fluid_density.numpy(), b.fluid_density.numpy())
    assert not [k for k in launched if "collider" in k]
    assert int(a.state.fluid_active_count.numpy()[0]) > 0
    wp.synchronize()
