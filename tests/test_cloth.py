"""Mass-spring cloth with damped Verlet (paper section 4, eq. 3-4): spring period, settling, stretch at rest."""

import math

import numpy as np

from sphcloth import ClothSheet, ModelBuilder, Simulator


def cloth_only(sheet: ClothSheet, dt: float, gravity=(0.0, 0.0, -9.81), half_size=0.6):
    b = ModelBuilder(
        domain_lower=(-half_size, -half_size, -half_size),
        domain_upper=(half_size, half_size, half_size),
        spacing=0.05,  # no fluid: a coarse fluid grid keeps the empty grid pass cheap
        dt=dt,
        gravity=gravity,
        coupling="harada2007",
        cloth_collision=False,
        viscosity=0.5,
    )
    b.add_cloth_sheet(sheet)
    return Simulator(b.finalize("cpu"), threads=1)


def test_single_spring_period_matches_harmonic_oscillator():
    # a 2 x 2 sheet with three corners pinned and no shear springs leaves vertex (1, 1) on two perpendicular springs;
    # moved along x it feels only the x spring to first order: omega = sqrt(k / m), T = 2 pi sqrt(m / k)
    k = 50.0
    sheet = ClothSheet(
        resolution=(2, 2),
        size=(0.1, 0.1),
        areal_density=4.0,
        stretch_stiffness=k,
        shear_stiffness=0.0,
        damping=0.0,
        pin=[[0, 0], [0, 1], [1, 0]],
    )
    m = 4.0 * 0.01 / 4
    omega = math.sqrt(k / m)
    dt = 0.02 / omega  # omega dt = 0.02: Verlet's frequency error (omega dt)^2 / 24 ~ 2e-5
    sim = cloth_only(sheet, dt, gravity=(0.0, 0.0, 0.0))
    x = sim.state.cloth_x.numpy()
    x[3, 0] += 1e-3
    sim.state.cloth_x.assign(x)
    sim.state.cloth_v.zero_()
    xs = []
    for _ in range(int(5 * 2 * math.pi / (omega * dt))):
        sim.step()
        xs.append(sim.state.cloth_x.numpy()[3, 0] - 0.05)
    xs = np.array(xs)
    crossings = np.where(np.sign(xs[1:]) != np.sign(xs[:-1]))[0]
    t = (crossings + np.abs(xs[crossings]) / np.abs(xs[crossings + 1] - xs[crossings])) * dt
    period = 2 * np.mean(np.diff(t))
    assert abs(period / (2 * math.pi / omega) - 1.0) < 1e-3
    # undamped Verlet keeps the amplitude
    assert abs(np.abs(xs[-int(len(xs) / 5) :]).max() / 1e-3 - 1.0) < 0.02


def kinetic_energy(sim):
    m = sim.model.cloth_vertex_mass_np
    v = sim.state.cloth_v.numpy()
    return 0.5 * float((m * (v * v).sum(1)).sum())


def test_sheet_pinned_at_two_corners_swings_and_settles():
    def swing(damping):
        sheet = ClothSheet(
            resolution=(9, 9),
            size=(0.4, 0.4),
            areal_density=1.0,
            stretch_stiffness=200.0,
            shear_stiffness=100.0,
            damping=damping,
            pin=[[0, 0], [8, 0]],
        )
        sim = cloth_only(sheet, 5e-4)
        energy = []
        for _ in range(8):
            for _ in range(500):
                sim.step()
            energy.append(kinetic_energy(sim))
        return sim, np.array(energy)

    sim, damped = swing(3.0)
    _, undamped = swing(0.0)
    x = sim.state.cloth_x.numpy()
    # it swung down: the free edge hangs below the pinned one
    assert x[:, 2].min() < -0.3
    # with damping the kinetic energy decays (exp(-2 * 3 t) over the last 2 s leaves < 1 %); without, it does not
    assert damped[-1] < 0.01 * damped.max()
    assert undamped[-4:].mean() > 0.2 * undamped.max()


def test_hanging_sheet_stretch_at_rest_within_its_own_weight():
    # a sheet hanging from its top edge: the top row of vertical springs carries the weight of everything below;
    # even if the adjacent springs carried it all, each stretches by at most (column weight) / k
    nx, ny, k = 9, 9, 500.0
    sheet = ClothSheet(
        resolution=(nx, ny),
        size=(0.4, 0.4),
        rotation=(90.0, 0.0, 0.0),
        areal_density=1.0,
        stretch_stiffness=k,
        shear_stiffness=250.0,
        damping=5.0,
        pin="edge-y1",
    )
    sim = cloth_only(sheet, 5e-4)
    for _ in range(6000):
        sim.step()
    assert kinetic_energy(sim) < 1e-6
    m = sim.model
    x = sim.state.cloth_x.numpy()
    pairs = m.cloth_spring_pairs_np
    stretch = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1) / m.cloth_spring_rest_length_np - 1.0
    column_weight = m.cloth_vertex_mass_np[0] * (ny - 1) * 9.81
    bound = column_weight / k / (0.4 / (ny - 1))
    assert 0.0 < stretch.max() <= bound
    assert stretch.max() > 0.3 * bound  # and the springs do carry it
