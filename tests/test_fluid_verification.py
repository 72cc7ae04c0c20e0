"""WCSPH verification: a column at rest (hydrostatics), a dam break that stays in its box, determinism."""

import math

import numpy as np
import pytest
from helpers import fluid_scene, in_ci_tier

from sphcloth import Run, SimulationUnstable, parse_scene, run_scene

G = 9.81


@in_ci_tier
def test_column_at_rest_is_hydrostatic():
    # 2 s of a 0.17 m column of water at rest in a 0.12 m box
    scene = parse_scene(fluid_scene(simulation={"frames": 20, "frame_rate": 10.0}))
    run = Run(scene, device="cpu")
    n0 = run.model.fluid_initial_count
    for _ in range(20):
        frame = run.advance_frame()
    x, v, rho = frame["fluid_x"], frame["fluid_v"], frame["fluid_rho"]
    assert len(x) == n0
    rho0 = run.model.fluid_rest_density
    height = len(x) * run.model.fluid_particle_mass / rho0 / (0.12 * 0.12)
    # at rest: every particle slower than 5 % of the speed a fall from the column's height would give
    v_ref = math.sqrt(2 * G * height)
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() < 0.05 * v_ref, (speed.max(), v_ref)
    # weakly compressible: mean density within 1 % of rho0 (the Tait EOS allows ~ g H / c^2 = 0.8 % here)
    assert abs(rho.mean() / rho0 - 1.0) < 0.01
    # stats.json's compression against the physics, not against sums of the same arrays: the linearised Tait EOS
    # compresses water at depth d by g d / c^2, so over a column of height H the mean is about g H / (2 c^2) and the
    # largest about g H / c^2 at the floor, up to 2.2-2.7 times that at the bottom edges, where two walls' tables add
    # (measured: mean 0.68 and max 2.74 of g H / c^2); a statistic of the wrong quantity misses both
    stats = run.stats["frames"][-1]
    bottom = G * height / run.model.fluid_speed_of_sound**2
    mean, largest = stats["compression_mean"], stats["compression_max"]
    print(f"compression mean {mean:.3g}, max {largest:.3g}; g H / c^2 {bottom:.3g}")
    assert 0.3 * bottom < mean < 1.0 * bottom
    assert 0.9 * bottom < largest < 4.0 * bottom
    assert stats["dt"] == run.model.dt
    # p = rho0 g (H - z): fit the slope of pressure against depth below the free surface, away from the surface
    # and the side walls (within h of them the kernel sum is incomplete); WCSPH pressure is noisy at the 10 % level
    sim = run.sim
    n = int(sim.state.fluid_active_count.numpy()[0])
    xs = sim.state.fluid_x.numpy()[:n]
    p = sim.fluid_pressure.numpy()[:n]
    h = run.model.fluid_smoothing_length
    surface = xs[:, 2].max() + 0.5 * run.model.fluid_spacing
    depth = surface - xs[:, 2]
    inner = (depth > h) & np.all((xs[:, :2] > h) & (xs[:, :2] < 0.12 - h), axis=1)
    slope, _ = np.polyfit(depth[inner], p[inner], 1)
    assert abs(slope / (rho0 * G) - 1.0) < 0.15, slope / (rho0 * G)
    # and the compression there follows the linearised Tait EOS, rho / rho0 - 1 = p / (rho0 c^2) = g d / c^2 (measured
    # median ratio 1.14: WCSPH's noise, and the depth taken from the top particle, half a spacing below the surface);
    # at the box's bottom edges, where two walls' tables add, it is 2.2-2.7 times the bottom's g H / c^2
    c = run.model.fluid_speed_of_sound
    rho_inner = sim.fluid_density.numpy()[:n][inner]
    ratio = np.median(np.maximum(rho_inner / rho0 - 1.0, 0.0) / (G * depth[inner] / c**2))
    assert 0.85 < ratio < 1.3, ratio


def test_dam_break_stays_in_box_and_keeps_its_particles(tmp_path):
    scene = parse_scene(
        fluid_scene(
            domain={"upper": [0.4, 0.12, 0.3]},
            simulation={"frames": 8, "frame_rate": 10.0},
            fluid={"particle_count": 1900, "blocks": [{"lower": [0.0, 0.0, 0.0], "upper": [0.12, 0.12, 0.2]}]},
        )
    )
    run = Run(scene, device="cpu")
    n0 = run.model.fluid_initial_count
    lower, upper = run.model.domain_lower, run.model.domain_upper
    front = []
    for _ in range(8):
        for _ in range(run.substeps):
            run.sim.step()
            # every step, not only every frame: no particle ever outside the walls
            n = int(run.sim.state.fluid_active_count.numpy()[0])
            x = run.sim.state.fluid_x.numpy()[:n]
            assert n == n0
            assert np.all(x >= lower) and np.all(x <= upper)
        front.append(x[:, 0].max())
    # the column collapses: its front runs out along the floor to the far wall
    assert front[-1] > 0.3


def test_same_seed_same_frames(tmp_path):
    scene = parse_scene(fluid_scene(simulation={"frames": 2, "jitter": 0.05, "seed": 7}))
    a = run_scene(scene, tmp_path / "a", device="cpu", threads=2)
    b = run_scene(scene, tmp_path / "b", device="cpu", threads=1)
    run_scene(scene, tmp_path / "c", device="cpu", seed=8)
    assert a["frames_written"] == b["frames_written"] == 2
    for k in range(2):
        fa = np.load(tmp_path / "a" / "frames" / f"frame_{k:05d}.npz")
        fb = np.load(tmp_path / "b" / "frames" / f"frame_{k:05d}.npz")
        fc = np.load(tmp_path / "c" / "frames" / f"frame_{k:05d}.npz")
        for key in fa.files:
            # split over threads or not, the same seed gives bit-identical frames
            np.testing.assert_array_equal(fa[key], fb[key], err_msg=key)
        assert not np.array_equal(fa["fluid_x"], fc["fluid_x"])


@pytest.mark.parametrize("cause", ["nan", "grid"])
def test_unstable_run_stops_naming_the_step(cause):
    run = Run(parse_scene(fluid_scene()), device="cpu")
    run.advance_frame()
    if cause == "nan":
        # a blown-up state (a particle at 100 c is no use: the walls' inelastic penalty stops it within the frame)
        v = run.sim.state.fluid_v.numpy()
        v[0] = np.nan
        run.sim.state.fluid_v.assign(v)
    else:
        run.sim.fluid_grid.row_overflow.fill_(1)  # as a build sets it (test_grid: a row of 65,536 points)
    with pytest.raises(SimulationUnstable, match=r"at step \d+ \(frame 1|by step \d+ \(frame 1"):
        run.advance_frame()
