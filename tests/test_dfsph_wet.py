"""Wet cloth under DFSPH (fluid/dfsph.py with coupling/wetting/): particles of masses of their own in the density,
the DFSPH factor and the pressure, the cloth's reaction by each particle's mass, and the wetting phase at the adaptive
step, from the command line as users run it."""

import json

import numpy as np
import pytest
from helpers import ball_scene, run_cli, water_on_held_sheet
from test_scene_validation import write_scene

from sphcloth import ClothSheet, ModelBuilder, Simulator
from sphcloth.sph_kernels import cubic_spline_gradient_np, cubic_spline_np

G = 9.81


def blob(scale: float = 1.0, gravity=(0.0, 0.0, 0.0), seed: int = 0) -> Simulator:
    """A cube of fluid in the middle of a box, far from its walls, with masses of 0.6-1.0 m0 (an absorbent sheet far
    below makes the model one of particles of their own masses), its lattice scaled by ``scale`` about its centre."""
    b = ModelBuilder(
        domain_lower=(0, 0, 0),
        domain_upper=(0.3, 0.3, 0.3),
        spacing=0.01,
        dt=1e-3,
        viscosity=0.001,
        gravity=gravity,
        pressure="dfsph",
        xsph=0.0,
        coupling="harada2007",
        cloth_collision=False,
    )
    b.add_fluid_block((0.1, 0.1, 0.15), (0.2, 0.2, 0.25))
    b.add_cloth_sheet(
        ClothSheet(resolution=(5, 5), size=(0.1, 0.1), center=(0.15, 0.15, 0.03), pin="all", absorbency=1.0)
    )
    model = b.finalize("cpu")
    sim = Simulator(model, threads=2)
    n = model.fluid_initial_count
    rng = np.random.default_rng(seed)
    masses = np.zeros(model.fluid_particle_capacity, np.float32)
    masses[:n] = model.fluid_particle_mass * rng.uniform(0.6, 1.0, n)
    sim.state.fluid_mass.assign(masses)
    x = sim.state.fluid_x.numpy()
    centre = np.array([0.15, 0.15, 0.2], np.float32)
    x[:n] = centre + scale * (x[:n] - centre)
    sim.state.fluid_x.assign(x)
    return sim


def test_density_and_factor_take_each_particles_own_mass():
    # Reference: brute force over all pairs, rho_i = sum_j m_j W_ij and the DFSPH factor
    # alpha_i = 1 / (|sum_j m_j grad W_ij|^2 + m_i sum_j m_j |grad W_ij|^2) (the density change of i's own stiffness:
    # the pair's pressure moves j by m_i / m_j of what it moves i). The blob is below rest density everywhere (masses
    # of 0.6-1.0 m0 on the rest lattice), so no pressure moves it and the step's densities are at its positions.
    sim = blob()
    sim.set_dt(1e-3)
    sim.step()
    m = sim.model
    n = m.fluid_initial_count
    x = sim.state.fluid_x.numpy()[:n].astype(np.float64)
    mass = sim.state.fluid_mass.numpy()[:n].astype(np.float64)
    assert np.abs(sim.state.fluid_v.numpy()[:n]).max() == 0.0
    h = m.fluid_smoothing_length
    r = x[:, None, :] - x[None, :, :]
    d = np.linalg.norm(r, axis=2)
    rho = (mass[None, :] * cubic_spline_np(d, h)).sum(axis=1)
    grad = mass[None, :, None] * cubic_spline_gradient_np(r.reshape(-1, 3), h).reshape(n, n, 3)
    square = mass[:, None] * mass[None, :] * (cubic_spline_gradient_np(r.reshape(-1, 3), h) ** 2).sum(1).reshape(n, n)
    alpha = 1.0 / ((grad.sum(axis=1) ** 2).sum(axis=1) + square.sum(axis=1))
    # float32 sums of about 30 terms
    np.testing.assert_allclose(sim.fluid_density.numpy()[:n], rho, rtol=2e-5)
    np.testing.assert_allclose(sim.fluid_solver.fluid_alpha.numpy()[:n], alpha, rtol=2e-4)
    # the masses do matter here: with every mass m0 the densities would differ by 10-40 %
    assert np.abs(rho / (m.fluid_particle_mass * cubic_spline_np(d, h).sum(axis=1)) - 1.0).max() > 0.1


def test_pressure_between_particles_of_unequal_masses_conserves_momentum():
    # Reference: the pressure is pairwise, m_i a_i = -m_i m_j (k_i + k_j) grad W_ij = -m_j a_j, so a blob compressed
    # to 0.9 of its spacing (up to 1.37 of rest density) that springs apart in free space keeps sum m v = 0, whatever
    # the masses; float32 leaves 1e-6 of the momentum that moves. With m0 in place of m_j in the pressure's gradient it
    # would be off by the masses' spread (tens of per cent).
    sim = blob(scale=0.9, seed=1)
    for _ in range(10):
        sim.set_dt(1e-3)
        sim.step()
    n = sim.model.fluid_initial_count
    v = sim.state.fluid_v.numpy()[:n].astype(np.float64)
    mass = sim.state.fluid_mass.numpy()[:n].astype(np.float64)
    moving = (mass * np.linalg.norm(v, axis=1)).sum()
    assert moving > 1e-4, "the blob must have sprung apart"
    assert np.linalg.norm((mass[:, None] * v).sum(axis=0)) < 1e-5 * moving


def test_a_sheet_held_flat_carries_the_water_on_it_and_in_it_under_dfsph():
    # Reference: statics, as test_wetting's WCSPH test and test_dfsph's dry one: a sheet pinned everywhere that holds 20
    # times its dry mass carries the fluid's force on it plus the weight of the water now in the cloth, M g within 5 %.
    # The particles it has partly soaked press on it with their own mass (fluid.wcsph.fluid_particle_mass):
    # measured 1.000 M g, with 19 % of it held in the cloth; with the nominal mass in the reaction, 1.77 M g.
    sim = Simulator(water_on_held_sheet(absorbency=20.0).finalize("cpu"), threads=2)
    weight = sim.model.fluid_initial_count * sim.model.fluid_particle_mass * G
    loads, partial = [], 0
    for step in range(500):  # 1 s
        sim.set_dt(2e-3)
        sim.step()
        if step >= 350:
            held = sim.state.cloth_water.numpy().astype(np.float64).sum()
            loads.append(-sim.stat_force_on_cloth.numpy()[0][2] + held * G)
            n = int(sim.state.fluid_active_count.numpy()[0])
            share = sim.state.fluid_mass.numpy()[:n] / sim.model.fluid_particle_mass
            partial = max(partial, int(np.sum((share > 0.05) & (share < 0.95))))
    assert held * G > 0.05 * weight, "the sheet must have soaked up a good share"
    assert partial > 0, "some particles on the sheet must be partly soaked"
    assert abs(np.mean(loads) / weight - 1.0) < 0.05, (np.mean(loads), weight)


@pytest.mark.parametrize("coupling", ["harada2007", "exact"])
def test_water_soaks_into_cloth_from_the_command_line_under_dfsph(coupling, tmp_path):
    # Reference: every transfer is an equal and opposite pair (test_wetting), so the water in the fluid and in the
    # cloth adds up to the start in every frame, to float32 round-off, at whatever step the CFL condition takes
    scene = ball_scene(1.0, coupling)
    scene["simulation"].update(frames=12, dt=1e-3)
    scene["fluid"].update(pressure="dfsph", viscosity=0.001)
    scene["cloth"][0].update(absorbency=2.0, drip_threshold=0.3, drainage=0.05, wicking=1e-3)
    path = write_scene(tmp_path, scene)
    result = run_cli(["run", str(path), "--no-video", "--device", "cpu"], tmp_path / "out")
    assert result.returncode == 0, result.stderr[-3000:]
    frames = json.loads((tmp_path / "out" / "stats.json").read_text())["frames"]
    totals = np.array([f["water_in_fluid_kg"] + f["water_in_cloth_kg"] for f in frames])
    assert np.all(np.abs(totals / totals[0] - 1.0) < 1e-6), totals
    assert frames[-1]["water_in_cloth_kg"] > 0.05 * totals[0]
    assert frames[-1]["particles_dripped"] > 0
    assert sum(f["leak_count"] for f in frames) == 0
    steps = [f["dt"] for f in frames]
    assert max(steps) <= 1e-3 * (1 + 1e-9) and min(steps) < 0.9e-3, "the CFL step, capped by simulation.dt"
