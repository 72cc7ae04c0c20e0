"""DFSPH (fluid/dfsph.py): schema, boundary tables, the adaptive step landing on frame times, incompressibility, the
weight of water on a sheet held flat."""

import math

import numpy as np
import pytest
import warp as wp
from helpers import fluid_scene, in_ci_tier, water_on_held_sheet
from leak_check import run_cli_checked

from sphcloth import ClothSheet, ModelBuilder, Run, SceneError, Simulator, parse_scene
from sphcloth.core.fluid_params import FluidParams
from sphcloth.fluid.dfsph_boundary import DFSPHBoundary, box_density, box_gradient
from sphcloth.fluid.emitter import emitter_previous_time, emitter_releases, emitter_time
from sphcloth.sph_kernels import cubic_spline_gradient_np, cubic_spline_np
from sphcloth.wall_tables import (
    compute_edge_tables,
    compute_wall_gradient_table,
    compute_wall_tables,
    lattice_kernel_sum,
)

G = 9.81


def dfsph_scene(**fluid):
    return fluid_scene(simulation={"frames": 3, "frame_rate": 10.0, "dt": 2e-3}, fluid={"pressure": "dfsph", **fluid})


def test_water_viscosity_is_valid_for_dfsph_only():
    parse_scene(dfsph_scene(viscosity=0.001))
    # WCSPH keeps its floor of 0.002 rho0 c h (0.6 Pa s here)
    with pytest.raises(SceneError, match=r"fluid.viscosity: 0.001 Pa s is below"):
        parse_scene(fluid_scene(fluid={"viscosity": 0.001}))
    # DFSPH's parameters are refused, in one line naming the key, under WCSPH
    with pytest.raises(SceneError, match=r"max_density_error applies to pressure = 'dfsph' only"):
        parse_scene(fluid_scene(fluid={"max_density_error": 0.001}))
    with pytest.raises(SceneError, match=r"fluid.cfl"):
        parse_scene(dfsph_scene(cfl=2.0))


def test_boundary_tables_are_the_gradients_of_the_density_tables():
    # the solver's boundary gradient must be the derivative of the boundary density it sums (same kernel): a plane
    # wall's grad_wall(d) = -d rho_wall / dd, and an edge overlap's grad_edge(da, db) = -d rho_edge / d da
    s, h = 0.01, 0.02
    m = 1000.0 / lattice_kernel_sum(s, h, cubic_spline_np)
    d, rho, _, _ = compute_wall_tables(s, h, m, 1000.0, cubic_spline_np)
    grad = compute_wall_gradient_table(s, h, m, cubic_spline_gradient_np)
    numeric = -np.gradient(rho, d)
    inner = slice(2, -3)  # central differences; the table's ends are one-sided
    assert np.allclose(grad[inner], numeric[inner], rtol=0.02, atol=0.002 * grad.max())
    rho_edge, grad_edge = compute_edge_tables(s, h, m, cubic_spline_np, cubic_spline_gradient_np)
    numeric_edge = -np.gradient(rho_edge, d, axis=0)
    assert np.allclose(grad_edge[inner, inner], numeric_edge[inner, inner], rtol=0.03, atol=0.003 * grad.max())
    # beyond either wall's reach the overlap is empty
    assert np.all(rho_edge[-1, :] == 0.0) and np.all(rho_edge[:, -1] == 0.0)


def test_adaptive_step_lands_on_frame_times_and_keeps_the_fluid_incompressible():
    scene = parse_scene(dfsph_scene(viscosity=0.001))
    run = Run(scene, device="cpu")
    h = run.model.fluid_spacing
    # each step's own dt and the fastest particle of the state it started from, seen after every step
    steps, speed = [], [0.0]

    def record():
        steps.append((run.frames_done, run.sim.dt, speed[-1]))
        v = run.sim.state.fluid_v.numpy()[: int(run.sim.state.fluid_active_count.numpy()[0])]
        speed.append(float(np.sqrt((v.astype(np.float64) ** 2).sum(1).max())))

    run.heartbeat = record
    for _ in range(3):
        run.advance_frame()
    steps = np.array(steps)
    for k, f in enumerate(run.stats["frames"]):
        frame, dt, v = steps[steps[:, 0] == k].T
        # the frame's steps add up to the frame's 0.1 s, whatever they were, and the frame time is their sum
        assert dt.sum() == pytest.approx(0.1, rel=1e-9, abs=1e-12)
        assert f["time"] == pytest.approx(steps[steps[:, 0] <= k, 1].sum(), abs=1e-12)
        assert f["steps"] == len(dt)
        # every step within the cap (simulation.dt) and the CFL limit 0.4 spacing / the fastest particle it began from
        assert np.all(dt <= np.minimum(2e-3, 0.4 * h / np.maximum(v, 1e-9)) * (1 + 1e-9)), (dt, v)
        assert f["solver_iterations"] >= 3  # at least one divergence and two density iterations
        # the solver's tolerance, 0.1 % mean compression, against WCSPH's several per cent
        assert f["compression_mean"] < 0.002
        # single particles compress more (measured up to 6 %, in the bottom corners, whose octant the edge tables
        # leave out)
        assert f["compression_max"] < 0.1


@wp.kernel
def eval_box_boundary(
    p: FluidParams,
    boundary: DFSPHBoundary,
    x: wp.array(dtype=wp.vec3),
    rho: wp.array(dtype=float),
    gradient: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    rho[i] = box_density(p, boundary, x[i])
    gradient[i] = box_gradient(p, boundary, x[i])


def test_box_boundary_sums_match_the_virtual_lattice():
    # Reference: brute-force sums over the fluid's rest lattice continued three layers beyond every wall (Akinci-style
    # virtual particles), at the column's particles, faces, edges and corners alike. The tables (plane + edge + corner
    # inclusion-exclusion, fluid/dfsph_boundary.py) average each surface over lateral offsets to the lattice, so they
    # differ from a particle sitting on it by the offset spread: measured 0.44 kg/m^3 in density (0.05 %), 2.3 % of
    # the wall's gradient at contact; the bounds leave a margin over those.
    run = Run(parse_scene(dfsph_scene(viscosity=0.001)), device="cpu")
    m, sim = run.model, run.sim
    s, h, mass = m.fluid_spacing, m.fluid_smoothing_length, m.fluid_particle_mass
    n = int(sim.state_0.fluid_active_count.numpy()[0])
    x = sim.state_0.fluid_x.numpy()[:n].astype(np.float64)
    x = x[x[:, 2] < 0.1][::3]
    rho, grad = (wp.zeros(len(x), dtype=t, device="cpu") for t in (float, wp.vec3))
    wp.launch(
        eval_box_boundary,
        len(x),
        inputs=[sim.params, sim.fluid_solver.fluid_boundary, wp.array(x, dtype=wp.vec3, device="cpu")],
        outputs=[rho, grad],
        device="cpu",
    )
    rho, grad = rho.numpy(), grad.numpy()
    lo, hi = np.asarray(m.domain_lower), np.asarray(m.domain_upper)
    side = np.arange(-3, round(hi[0] / s) + 4) * s
    virtual = np.stack(np.meshgrid(side, side, np.arange(-3, 14) * s, indexing="ij"), -1).reshape(-1, 3)
    virtual = virtual[np.any((virtual < lo + 1e-9) | (virtual > hi - 1e-9), axis=1)]
    scale = float(np.max(np.abs(grad)))
    for i, xi in enumerate(x):
        r = xi - virtual
        d = np.linalg.norm(r, axis=1)
        near = d < h
        g = cubic_spline_gradient_np(r[near], h)
        assert rho[i] == pytest.approx(mass * cubic_spline_np(d[near], h).sum(), abs=1.0)
        assert np.abs(grad[i] - mass * g.sum(0)).max() < 0.03 * scale


SETTLE_STEPS, REST_STEPS, SNAPSHOTS = 6000, 500, 10
"""The column's start on the lattice is not the solver's rest state (its wall layer sinks from 1.0 to 0.6 spacings under
the Akinci boundary with the particle's own stiffness; SPlisHSPlasH's rests at 0.8), and it goes on compacting for
seconds: under XSPH 0.1 its centre of mass sinks from 97.389 mm at 0.2 s to 97.106 at 1 s and 97.082 at 1.8 s, and stays
at 97.073 from 3.4 s on, where its largest speed is 3-4 mm/s (``tools/dfsph_rest.py``). Measured after 1 s, the energy
still being released kept a mean 8-9 mm/s at water's viscosity. It goes on ordering, micrometres at a time, for longer
still: settled 4 s, its potential energy fell by 11-43 uJ at the ten snapshots of the next second (36 at its end: its
centre of mass 1.6 um lower; a particle at 30 mm/s has 0.5 uJ), and single particles reached 14-32 mm/s; settled 8 s,
16.9 at most; settled 12 s, 8.4, the potential within -18 to +9 uJ of its start (the column's breathing). So it
settles 12 s under XSPH 0.1, then runs 1 s at the scene's settings (water, XSPH 0.01) and is measured there."""


@pytest.fixture(scope="module")
def column_at_rest():
    scene = parse_scene(dfsph_scene(viscosity=0.001))
    run = Run(scene, device="cpu")
    sim, m = run.sim, run.model
    xsph = m.fluid_xsph
    m.fluid_xsph = 0.1
    n = int(sim.state_0.fluid_active_count.numpy()[0])
    snapshots = []
    for k in range(SETTLE_STEPS + REST_STEPS):
        if k == SETTLE_STEPS:
            m.fluid_xsph = xsph
        sim.set_dt(2e-3)
        sim.step()
        if k >= SETTLE_STEPS and (k - SETTLE_STEPS + 1) % (REST_STEPS // SNAPSHOTS) == 0:
            fs = sim.fluid_solver
            rho = sim.fluid_density.numpy()[:n].astype(np.float64)
            k_total = fs.divergence_stiffness.numpy()[:n] + fs.density_stiffness.numpy()[:n]
            snapshots.append(
                {
                    "x": sim.state_0.fluid_x.numpy()[:n].astype(np.float64),
                    "v": sim.state_0.fluid_v.numpy()[:n].astype(np.float64),
                    "rho": rho,
                    "p": k_total * rho**2,  # p = k rho^2 (fluid.dfsph's notes)
                }
            )
    height = n * m.fluid_particle_mass / 1000.0 / (0.12 * 0.12)
    return snapshots, m, height


@in_ci_tier
def test_column_at_water_viscosity_is_incompressible_and_hydrostatic(column_at_rest):
    # Reference: hydrostatics, dp/dz = -rho0 g, and the solver's tolerance, a mean compression max(rho - rho0, 0) /
    # rho0 of max_density_error (0.1 %); measured 0.100 % and slopes of 1.01-1.08 rho0 g per snapshot, 1.05 on the mean
    # (``tools/dfsph_rest.py``)
    snapshots, m, _ = column_at_rest
    h = m.fluid_smoothing_length
    slopes = []
    for snap in snapshots:
        x, rho, p = snap["x"], snap["rho"], snap["p"]
        compression = np.maximum(rho / 1000.0 - 1.0, 0.0)
        assert compression.mean() <= 0.001 * 1.02  # the tolerance is on the predicted density; 2 % of it for the step
        assert compression.max() < 0.01
        top = np.percentile(x[:, 2], 99.5)
        inner = np.all((x[:, :2] > h) & (x[:, :2] < 0.12 - h), axis=1) & (x[:, 2] > h) & (x[:, 2] < top - h)
        slopes.append(np.polyfit(x[inner, 2], p[inner], 1)[0])
    # the mean over the snapshots: the flow left (the test below) moves each one's slope by a few per cent
    assert np.mean(slopes) == pytest.approx(-1000.0 * G, rel=0.05)


@in_ci_tier
def test_column_at_water_viscosity_is_at_rest(column_at_rest):
    snapshots, _, height = column_at_rest
    # "no boiling": every particle slower than 1 % of the speed of a fall from the column's height (17.7 mm/s; measured
    # 8.4 at most). Over that second the divergence solve and XSPH take kinetic energy out (-0.85 and -1.78 uJ), the
    # non-pressure forces with the density solve put 3.22 uJ in (``tools/dfsph_rest.py --energy``)
    for snap in snapshots:
        assert np.linalg.norm(snap["v"], axis=1).max() < 0.01 * math.sqrt(2 * G * height)


def test_an_emitter_releases_its_discs_on_time_under_either_solver():
    # Reference: a disc leaves every spacing / speed seconds from ``start``, so by time t the emitter has released
    # floor((t - start) speed / spacing) + 1 discs, whatever the step (fixed under WCSPH, adaptive under DFSPH)
    emitter = {"position": [0.06, 0.06, 0.25], "direction": [0.0, 0.0, -1.0], "radius": 0.02, "speed": 0.5}
    emitter["start"] = 0.012  # no release falls on a frame time (a disc leaves at the first step starting after it)
    counts = {}
    for pressure in ("wcsph", "dfsph"):
        fluid = {"pressure": pressure, "particle_count": 600, "blocks": [], "emitters": [emitter]}
        scene = parse_scene(fluid_scene(simulation={"frames": 3, "frame_rate": 20.0, "dt": 5e-4}, fluid=fluid))
        run = Run(scene, device="cpu")
        disc = len(run.model.emitters[0].disc_offsets)
        interval = run.model.emitters[0].layer_spacing / 0.5
        for k in range(3):
            frame = run.advance_frame()
            t = float(frame["time"])
            due = math.floor((t - 0.012) / interval) + 1
            counts.setdefault(pressure, []).append(len(frame["fluid_x"]))
            assert len(frame["fluid_x"]) == min(due * disc, run.model.fluid_particle_capacity), (pressure, k)
    assert counts["wcsph"] == counts["dfsph"]


def test_a_resumed_dfsph_run_is_bit_identical(tmp_path):
    # Reference: the straight run. A checkpoint keeps the clock, the warm starts and the speed that sizes the next
    # step, so the resumed run takes the same steps and lands on the same frames, bit for bit (CPU)
    from sphcloth.checkpoint import read_checkpoint, restore_checkpoint, save_checkpoint

    scene = parse_scene(dfsph_scene(viscosity=0.001))
    straight = Run(scene, device="cpu")
    straight.advance_frame()
    path = save_checkpoint(straight, tmp_path)
    expected = [straight.advance_frame() for _ in range(2)]
    resumed = Run(scene, device="cpu")
    restore_checkpoint(resumed, read_checkpoint(path))
    for want in expected:
        got = resumed.advance_frame()
        assert float(got["time"]) == float(want["time"])
        for key in ("fluid_x", "fluid_v", "fluid_rho"):
            np.testing.assert_array_equal(got[key], want[key])
    assert resumed.stats["frames"][-1]["steps"] == straight.stats["frames"][-1]["steps"]


@pytest.mark.parametrize("coupling", ["harada2007", "exact"])
def test_a_sheet_held_flat_carries_the_weight_of_water_on_it(coupling):
    # Reference: statics. At rest a pinned sheet under a layer of fluid carries its whole weight (the box's side walls
    # push only sideways); the cloth's boundary terms are pressure forces whose reaction goes to the cloth, so the force
    # on the cloth is -M g. Measured: 0.99-1.01 M g per 0.1 s window from 0.1 s on, both couplings, while the layer
    # still moves at a mean 6 cm/s (the flow left from the lattice start, as in the column above).
    sim = Simulator(water_on_held_sheet(coupling).finalize("cpu"), threads=2)
    n = sim.model.fluid_initial_count
    weight = n * sim.model.fluid_particle_mass * G
    forces = []
    for step in range(500):  # 1 s
        sim.set_dt(2e-3)
        sim.step()
        if step >= 350:
            forces.append(sim.stat_force_on_cloth.numpy()[0].astype(np.float64))
    f = np.mean(forces, axis=0)
    assert abs(-f[2] / weight - 1.0) < 0.05, (f, weight)
    assert np.all(np.abs(f[:2]) < 0.02 * weight)
    # and none of it went through: every particle above the sheet (z = 0.05 m)
    assert sim.state_0.fluid_x.numpy()[:n, 2].min() > 0.05


def test_water_thrown_onto_a_light_free_sheet_conserves_momentum_and_does_not_splash():
    # Reference: Newton's third law and free fall. A block of water thrown down at 3 m/s onto a free sheet a third of
    # the weight of its particles per vertex (0.30 g against 1 g), far from every wall, no damping and no XSPH (which
    # is not symmetric): total momentum grows by M g t, to float32 summation. The solvers see the cloth yield to the
    # pressure they put on it (coupling.boundary.apply_cloth_pressure_impulse), so water and sheet go on together
    # about as fast as the fall: measured 5.00 m/s (water) and 5.37 m/s (sheet) against v0 + g t = 4.84 m/s over the
    # 200 CFL steps (0.19 s). Where the solvers took the cloth for a wall at its start-of-step velocity, the reaction
    # sent the light vertices off faster than the water, and they flung it: 7.6 and 13.8 m/s here, 8-9 m/s from a
    # 3.7 m/s stream in the pour at 4,096 particles.
    v0, steps = 3.0, 200
    b = ModelBuilder(
        domain_lower=(-1, -1, -1),
        domain_upper=(1, 1, 1),
        spacing=0.01,
        dt=1e-3,
        viscosity=0.001,
        pressure="dfsph",
        xsph=0.0,
        coupling="harada2007",
        cloth_collision=False,
    )
    b.add_fluid_block((-0.05, -0.05, 0.012), (0.05, 0.05, 0.08), velocity=(0.0, 0.0, -v0))
    sheet = ClothSheet(
        resolution=(13, 13),
        size=(0.16, 0.16),
        center=(0.0, 0.0, 0.0),
        areal_density=2.0,
        damping=0.0,
        solver="xpbd",
        pin="none",
    )
    b.add_cloth_sheet(sheet)
    sim = Simulator(b.finalize("cpu"), threads=2)
    m = sim.model
    assert m.cloth_vertex_mass_np.max() < m.fluid_particle_mass / 3
    n = sim.model.fluid_initial_count

    def cloth_momentum():
        return (m.cloth_vertex_mass_np[:, None] * sim.state.cloth_v.numpy().astype(np.float64)).sum(0)

    def momentum():
        return m.fluid_particle_mass * sim.state.fluid_v.numpy()[:n].astype(np.float64).sum(0) + cloth_momentum()

    p0, pc0 = momentum(), cloth_momentum()
    mass = n * m.fluid_particle_mass + m.cloth_vertex_mass_np.sum()
    elapsed, fastest_fluid, fastest_cloth = 0.0, 0.0, 0.0
    for _ in range(steps):
        sim.set_dt(sim.fluid_solver.stable_dt())
        sim.step()
        elapsed += sim.dt
        fastest_fluid = max(fastest_fluid, float(np.linalg.norm(sim.state.fluid_v.numpy()[:n], axis=1).max()))
        fastest_cloth = max(fastest_cloth, float(np.linalg.norm(sim.state.cloth_v.numpy(), axis=1).max()))
    expected = mass * -G * elapsed
    p = momentum()
    assert abs((p[2] - p0[2]) / expected - 1.0) < 1e-3
    assert np.all(np.abs(p[:2]) < 1e-3 * abs(expected))
    # and momentum was exchanged: the sheet's change beyond its own fall is the impulse of the water on it (free fall
    # alone, no coupling, also gives P0 + M g t above, with none). A perfectly inelastic impact of the water on the
    # sheet gives it the reduced mass times v0 (the two then move together); the sheet took the water's speed
    # (measured 5.37 m/s against the water's 5.00: 1.15 of it), so half of it is a loose floor
    cloth_mass, water_mass = m.cloth_vertex_mass_np.sum(), n * m.fluid_particle_mass
    exchanged = cloth_momentum() - pc0 - cloth_mass * np.array([0.0, 0.0, -G]) * elapsed
    reduced = cloth_mass * water_mass / (cloth_mass + water_mass)
    print(f"momentum exchanged with the cloth {exchanged} kg m/s; reduced mass x closing speed {reduced * v0:.4g}")
    assert exchanged[2] < -0.5 * reduced * v0, (exchanged, reduced * v0)
    fall = v0 + G * elapsed
    assert fastest_fluid < fall + 0.5 and fastest_cloth < fall + 1.0, (fastest_fluid, fastest_cloth, fall)


def test_pour_water_from_the_command_line_leaks_nothing_and_does_not_splash(tmp_path):
    # The shipped water pour as users run it. No particle crosses the sheet (leak_count, the coupling's crossing
    # count, 0 in every frame), and no particle outruns the stream by much: it meets the sheet at about
    # sqrt(1.5^2 + 2 g 0.62) = 3.8 m/s. Measured: 3.78 m/s over these 12 frames (4.76 before the cloth yielded within
    # the solve, test above), 4.6 m/s at 16,384 particles over 1.5 s.
    import json

    out = tmp_path / "pour-water"
    argv = ["run", "pour-water", "--particles", "4096", "--frames", "12", "--device", "cpu", "--no-video"]
    # with the independent leak check (tests/leak_check.py) on every step of the command's run
    done, check = run_cli_checked(argv, out)
    assert done.returncode == 0, done.stderr[-2000:]
    frames = json.loads((out / "stats.json").read_text())["frames"]
    assert len(frames) == 12
    assert all(f["leak_count"] == 0 for f in frames)
    assert check["steps"] == frames[-1]["step"] and check["swept"] == check["flipped"] == 0, check
    assert max(f["max_speed"] for f in frames) < 1.15 * math.sqrt(1.5**2 + 2 * G * 0.62)
    assert frames[-1]["fluid_active_count"] > 1000  # the stream has reached the sheet (frame 7 on)


@wp.kernel
def eval_emitter_releases(dt: float, interval: float, released: wp.array(dtype=int)):
    step = wp.tid()
    t = emitter_time(step, dt, -1.0)
    released[step] = int(emitter_releases(t, emitter_previous_time(step, dt, -1.0, -1.0), 0.0, 1.0e9, interval))


@pytest.mark.parametrize(
    ("dt", "spacing", "speed"), [(1.5e-4, 0.006, 1.5), (2.2e-4, 0.006, 1.5), (3.5e-4, 0.0095, 1.5)]
)
def test_a_fixed_step_releases_every_disc_once(dt, spacing, speed):
    # Reference: disc n leaves at n s / v, so by step k (t = k dt) floor(k dt v / s) + 1 discs have left, each in one
    # step. The drape at 65,536 particles (dt 1.5e-4, s / v = 4 ms) released disc 21 twice in float32 when the previous
    # time was t - dt: the disc left again on top of itself and the stream blew up.
    steps = 20000
    released = wp.zeros(steps, dtype=int, device="cpu")
    interval = float(np.float32(spacing) / np.float32(speed))
    wp.launch(eval_emitter_releases, steps, inputs=[dt, interval], outputs=[released], device="cpu")
    r = released.numpy()
    t = np.arange(steps, dtype=np.float32) * np.float32(dt)
    layers = np.floor(t / np.float32(interval)).astype(int)
    assert r.sum() == layers[-1] + 1
    assert np.array_equal(np.flatnonzero(r), np.flatnonzero(np.diff(layers, prepend=-1)))


def test_the_solvers_neighbour_lists_hold_every_neighbour_even_past_their_first_capacity():
    # Reference: brute force over all pairs. The lists the solvers iterate on (fluid.dfsph_kernels) must hold every j
    # within h of i with its m grad W_ij, also where a particle has more neighbours than the lists' first capacity: two
    # interleaved lattices (twice the rest density, about 65 neighbours a particle against 48 slots) make them grow
    from sphcloth.fluid.dfsph_kernels import NEIGHBOUR_CAPACITY

    b = ModelBuilder(
        domain_lower=(0.0, 0.0, 0.0), domain_upper=(0.1, 0.1, 0.1), spacing=0.01, dt=1e-4, viscosity=0.001,
        pressure="dfsph", coupling="harada2007", cloth_collision=False, xsph=0.0,
)  # fmt: skip
    b.add_fluid_block((0.02, 0.02, 0.02), (0.07, 0.07, 0.07))
    b.add_fluid_block((0.025, 0.025, 0.025), (0.075, 0.075, 0.075))
    m = b.finalize("cpu")
    sim = Simulator(m, threads=1)
    sim.set_dt(1e-4)
    sim.step()
    fs = sim.fluid_solver
    n = int(sim.state.fluid_active_count.numpy()[0])
    x = sim.state.fluid_x.numpy()[:n].astype(np.float64) - 1e-4 * sim.state.fluid_v.numpy()[:n]  # the step's start
    count = fs.fluid_neighbour_count.numpy()[:n]
    cap = fs.neighbour_capacity
    assert count.max() > NEIGHBOUR_CAPACITY and cap >= count.max()
    index = fs.fluid_neighbour_index.numpy().reshape(-1, cap)[:n]
    scale = fs.fluid_neighbour_scale.numpy().reshape(-1, cap)[:n]
    h = m.fluid_smoothing_length
    r = x[:, None, :] - x[None, :, :]
    d = np.linalg.norm(r, axis=-1)
    for i in range(n):
        listed = index[i, : count[i]]
        expected = np.flatnonzero((d[i] < h) & (np.arange(n) != i))
        near_edge = np.flatnonzero(np.abs(d[i] - h) < 1e-6)  # float32 against float64 at the support's edge
        assert set(listed) ^ set(expected) <= set(near_edge), i
        reference = m.fluid_particle_mass * cubic_spline_gradient_np(r[i, listed], h)
        # the list holds s_ij of grad W_ij = s_ij (x_i - x_j); the passes form m grad W_ij from it and the positions
        gradient = m.fluid_particle_mass * scale[i, : count[i], None] * r[i, listed]
        assert np.allclose(gradient, reference, rtol=1e-3, atol=1e-4 * np.abs(reference).max()), i
    sim.close()
