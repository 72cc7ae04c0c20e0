"""Wet cloth (``coupling/wetting/``): water conserved, saturation, wicking against the diffusion equation, the load
a wet sheet carries, drips born outside the cloth, and a waterproof cloth unchanged."""

import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest
from helpers import assert_refused_in_one_line, ball_scene, in_ci_tier
from test_scene_validation import write_scene

from sphcloth import ClothSheet, ModelBuilder, Run, Simulator
from sphcloth.coupling.wetting import DRIP_FRACTION, REMOVE_FRACTION
from sphcloth.scene import parse_scene

G = 9.81


def wet_ball_scene(**cloth) -> dict:
    """A ball of fluid dropped at 1 m/s onto a 0.6 m absorbent sheet pinned on its edges (``helpers.ball_scene``)."""
    scene = ball_scene(1.0)
    scene["cloth"][0].update({"absorbency": 2.0, **cloth})
    return scene


def total_water(frame) -> float:
    return float(frame["fluid_mass"].astype(np.float64).sum() + frame["cloth_water"].astype(np.float64).sum())


def test_total_water_is_conserved_while_the_cloth_soaks_wicks_drains_and_drips():
    # every transfer is an equal and opposite pair (absorption by the contact's weights, wicking fluxes F_ji = -F_ij,
    # a drip's mass out of its vertex), so sum(fluid_mass) + sum(cloth_water) changes by float32 round-off only: each
    # step adds a few ulps (6e-8) of the amounts moved, far below 1e-6 of the total over these 3,000 steps
    scene = wet_ball_scene(drip_threshold=0.3, drainage=0.05, wicking=1e-3)
    scene["simulation"]["frames"] = 15
    run = Run(parse_scene(scene), device="cpu", threads=2)
    try:
        frames = [run.advance_frame() for _ in range(15)]
        totals = np.array([total_water(f) for f in frames])
        start = run.model.fluid_initial_count * run.model.fluid_particle_mass
        assert np.all(np.abs(totals - start) < 1e-6 * start), totals - start
        stats = run.stats["frames"][-1]
        assert stats["particles_dripped"] > 0 and stats["water_in_cloth_kg"] > 0.01 * start
        # the stats against what they count, not against sums of the same frame arrays: the water they report is
        # the water the scene started with, and each particle gone from the frame was soaked up (none leaves the box)
        assert stats["water_in_fluid_kg"] + stats["water_in_cloth_kg"] == pytest.approx(start, rel=1e-6)
        gone = run.model.fluid_initial_count - len(frames[-1]["fluid_x"])
        assert stats["particles_absorbed"] > 0 and stats["particles_absorbed"] >= gone
        assert sum(f["leak_count"] for f in run.stats["frames"]) == 0
    finally:
        run.close()


def test_absorption_stops_at_saturation():
    # no wicking, drainage or drips: a vertex under the pool fills to its capacity C and takes no more; the only water
    # past C is a nearly empty particle's last REMOVE_FRACTION m0, given whole (at most that over C at one vertex)
    scene = wet_ball_scene(absorbency=0.3, wicking=0.0, drainage=0.0, drip_threshold=1.0)
    scene["simulation"]["frames"] = 14
    run = Run(parse_scene(scene), device="cpu", threads=2)
    try:
        m = run.model
        capacity = m.wet.capacity_np
        last = REMOVE_FRACTION * m.fluid_particle_mass * 1.0001
        previous = None
        for _ in range(14):
            frame = run.advance_frame()
            water = frame["cloth_water"].astype(np.float64)
            assert np.max(water - capacity) <= last, np.max(water - capacity)
            if previous is not None:
                # a vertex full at the last frame took no more since, under the fluid still on it
                full = previous >= capacity * (1 - 1e-6)
                assert np.all(water[full] - previous[full] <= last)
            previous = water
        assert (frame["cloth_saturation"] >= 0.999).sum() > 20, "the ball must saturate the sheet under it"
    finally:
        run.close()


def strip_model(wicking: float, resolution=(121, 3), size=(0.6, 0.01), **sheet) -> ModelBuilder:
    b = ModelBuilder(
        domain_lower=(-0.5, -0.5, -0.5),
        domain_upper=(0.5, 0.5, 0.5),
        spacing=0.01,
        dt=1e-3,
        coupling="harada2007",
        cloth_collision=False,
        viscosity=0.5,
    )
    cloth = dict(resolution=resolution, size=size, pin="all", absorbency=1.0, wicking=wicking, drainage=0.0)
    b.add_cloth_sheet(ClothSheet(**{**cloth, **sheet}))
    return b


def test_wicking_spreads_water_as_the_diffusion_equation_predicts():
    # a strip, half saturated and half dry at t = 0, with no drainage: S(x, t) = erfc(x / (2 sqrt(D t))) / 2, x from
    # the step (the 1D diffusion equation on a line; the strip's ends stay dry and full over these 0.5 s, as the
    # spread 2 sqrt(D t) = 3.2 cm is far from them). The cotangent weights of the grid's right triangles are the
    # five-point Laplacian's (1 along the axes, 0 on the diagonals), second order in the 5 mm spacing: about 1 % of
    # saturation where the front is 6 cells wide, so 0.02 is the tolerance
    d = 5e-4
    model = strip_model(d).finalize("cpu")
    sim = Simulator(model, threads=1)
    x = model.cloth_x0[:, 0].astype(np.float64)
    capacity = model.wet.capacity_np
    sim.state.cloth_water.assign(np.where(x < -1e-6, 1.0, np.where(x < 1e-6, 0.5, 0.0)) * capacity)
    steps = 500
    for _ in range(steps):
        sim.step()
    s = sim.state.cloth_water.numpy() / capacity
    t = steps * model.dt
    expected = 0.5 * np.array([math.erfc(v / (2.0 * math.sqrt(d * t))) for v in x])
    np.testing.assert_allclose(s, expected, atol=0.02)
    # and the front did move: a cell three spread-lengths in is wet now
    assert s[np.argmin(np.abs(x - 0.02))] > 0.1


def test_drips_start_above_the_threshold_and_are_born_below_the_cloth():
    # a sheet held flat, its water set by hand: below the threshold nothing leaves it; above, each vertex with
    # DRIP_FRACTION of a particle's mass over the threshold releases a drip one spacing below it, outside the cloth
    # (no leak count), and the water in the cloth drops by what the drips carry
    b = ModelBuilder(
        domain_lower=(-0.3, -0.3, 0.0),
        domain_upper=(0.3, 0.3, 0.6),
        spacing=0.01,
        dt=2e-4,
        coupling="harada2007",
        cloth_collision=False,
        viscosity=0.5,
    )
    b.add_fluid_block((-0.05, -0.05, 0.02), (0.05, 0.05, 0.06))  # some fluid on the floor, far from the sheet
    b.add_cloth_sheet(
        ClothSheet(resolution=(11, 11), size=(0.2, 0.2), center=(0.0, 0.0, 0.3), pin="all", absorbency=2.0)
    )
    b.sheets[0].drip_threshold = 0.5
    b.sheets[0].wicking = 0.0
    model = b.finalize("cpu")
    sim = Simulator(model, threads=1)
    capacity = model.wet.capacity_np
    m0 = model.fluid_particle_mass
    start = model.fluid_initial_count
    sim.state.cloth_water.assign(0.49 * capacity)
    for _ in range(20):
        sim.step()
    assert int(sim.state.fluid_active_count.numpy()[0]) == start
    assert int(sim.wetting.drip_count.numpy()[0]) == 0
    # above the threshold by at least DRIP_FRACTION m0 at the middle vertex only
    water = 0.49 * capacity
    middle = 60
    water[middle] = 0.5 * capacity[middle] + 1.5 * DRIP_FRACTION * m0
    sim.state.cloth_water.assign(water)
    held = water.astype(np.float64).sum()
    sim.step()
    n = int(sim.state.fluid_active_count.numpy()[0])
    assert n == start + 1 and int(sim.wetting.drip_count.numpy()[0]) == 1
    rows = np.arange(n)
    mass = sim.state.fluid_mass.numpy()[:n]
    x = sim.state.fluid_x.numpy()[:n]
    born = rows[np.abs(x[:, 2] - (0.3 - b.spacing)) < 0.2 * b.spacing]
    assert len(born) == 1
    assert mass[born[0]] == pytest.approx(1.5 * DRIP_FRACTION * m0, rel=1e-4)
    assert np.linalg.norm(x[born[0], :2]) < 1e-6
    assert sim.state.cloth_water.numpy().astype(np.float64).sum() == pytest.approx(held - mass[born[0]], rel=1e-6)
    for _ in range(50):
        sim.step()
    assert int(sim.stat_leak_count.numpy()[0]) == 0


def test_a_sheet_held_flat_carries_the_fluid_and_the_water_it_soaks_up():
    # pinned everywhere (a sponge-like sheet that holds 20 times its dry mass): what the fluid weighed is carried by
    # the sheet as the fluid's force on it plus the weight of the water now in the cloth (the pins hold both); WCSPH
    # at rest settles to within a few per cent, the tolerance of the dry test
    # (test_coupling.test_sheet_held_flat_carries_the_weight_of_the_fluid_on_it)
    box = dict(domain_lower=(0, 0, 0), domain_upper=(0.12, 0.12, 0.2))
    b = ModelBuilder(
        **box, spacing=0.01, dt=3e-4, viscosity=2.0, speed_of_sound=15.0, coupling="harada2007", cloth_collision=False
    )
    b.add_fluid_block((0.0, 0.0, 0.06), (0.12, 0.12, 0.12))
    sheet = ClothSheet(resolution=(13, 13), size=(0.12, 0.12), center=(0.06, 0.06, 0.05), pin="all", absorbency=20.0)
    b.add_cloth_sheet(sheet)
    sim = Simulator(b.finalize("cpu"), threads=2)
    weight = sim.model.fluid_initial_count * sim.model.fluid_particle_mass * G
    loads = []
    for step in range(5000):  # 1.5 s
        sim.step()
        if step >= 4000:
            held = sim.state.cloth_water.numpy().astype(np.float64).sum()
            loads.append(-sim.stat_force_on_cloth.numpy()[0][2] + held * G)
    held = sim.state.cloth_water.numpy().astype(np.float64).sum()
    assert held * G > 0.05 * weight, "the sheet must have soaked up a good share"
    assert abs(np.mean(loads) / weight - 1.0) < 0.05, (np.mean(loads), weight)


def test_a_wet_sheet_sags_more_than_a_dry_one():
    # the water held is mass in the cloth's dynamics: a sheet pinned at its corners, soaked to capacity (absorbency 1,
    # so twice its dry mass), hangs lower than the same sheet dry. A pinned-corner membrane of linear springs sags as
    # a power of its load below 1, so doubling the mass gives a deeper sag by a good margin but less than double
    def sag(water: bool) -> float:
        b = ModelBuilder(
            domain_lower=(-0.3, -0.3, -0.3),
            domain_upper=(0.3, 0.3, 0.3),
            spacing=0.01,
            dt=2e-4,
            coupling="harada2007",
            cloth_collision=False,
            viscosity=0.5,
        )
        sheet = ClothSheet(resolution=(11, 11), size=(0.2, 0.2), pin="corners", damping=20.0, absorbency=1.0)
        sheet.wicking = sheet.drainage = 0.0
        sheet.drip_threshold = 1.0
        b.add_cloth_sheet(sheet)
        model = b.finalize("cpu")
        sim = Simulator(model, threads=1)
        if water:
            sim.state.cloth_water.assign(model.wet.capacity_np)
            sim.wetting.update_inverse_mass(sim.state)
        for _ in range(6000):
            sim.step()
        assert np.abs(sim.state.cloth_v.numpy()).max() < 1e-3, "settled"
        return -float(sim.state.cloth_x.numpy()[:, 2].min())

    dry, wet = sag(False), sag(True)
    assert 1.1 * dry < wet < 2.0 * dry, (dry, wet)


def test_a_cloth_that_stays_dry_steps_bit_for_bit_as_a_waterproof_one():
    # absorbent or not, a sheet the fluid has not reached yet must step identically: the kernels multiply each
    # neighbour by m_j / m0 = 1.0 exactly, a dry vertex keeps the model's inverse mass, and the extra particle slots
    # for drips change no active row (so a waterproof cloth's frames are today's)
    def frames(absorbency: float):
        scene = ball_scene(1.0)
        scene["cloth"][0]["absorbency"] = absorbency
        scene["fluid"]["spheres"][0]["center"] = [0.0, 0.0, 0.7]  # falls for 0.2 s before it reaches the sheet
        run = Run(parse_scene(scene), device="cpu", threads=2)
        try:
            return [run.advance_frame() for _ in range(3)], run.sim.wetting
        finally:
            run.close()

    (dry, no_wetting), (wet, wetting) = frames(0.0), frames(2.0)
    assert no_wetting is None and wetting is not None
    for a, b in zip(dry, wet, strict=True):
        for key in ("fluid_x", "fluid_v", "fluid_rho", "cloth_x", "cloth_v"):
            assert np.array_equal(a[key], b[key]), key
        assert "cloth_water" not in a and np.all(b["cloth_water"] == 0.0)


@pytest.mark.parametrize(
    "field,value", [("absorbency", -1.0), ("absorption_rate", 0.0), ("wicking", -1e-3), ("drip_threshold", 1.5)]
)
def test_bad_wet_keys_exit_2_with_one_line(tmp_path, field, value):
    scene = wet_ball_scene()
    scene["cloth"][0][field] = value
    assert_refused_in_one_line(write_scene(tmp_path, scene), f"cloth.0.{field}")


@in_ci_tier
def test_a_wet_run_resumed_from_a_checkpoint_is_bit_identical(tmp_path):
    # the particles' masses, the water in the cloth and the wet counters are state: saved in the checkpoint and put
    # back, the resumed frames are the uninterrupted run's (CLI in subprocesses, as users run it)
    def sphcloth(*args):
        done = subprocess.run(
            [sys.executable, "-m", "sphcloth.cli", *args, "--no-progress", "--no-video"],
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert done.returncode == 0, done.stderr[-2000:]

    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    common = ["--particles", "2048", "--device", "cpu", "--frames", "14"]
    sphcloth("run", "wet", *common, "--out", str(straight), "--checkpoint-every", "9")
    shutil.copytree(straight, resumed)
    for f in sorted((resumed / "frames").glob("frame_*.npz"))[9:]:
        f.unlink()
    sphcloth("run", "--resume", str(resumed), "--frames", "14")
    names = sorted(p.name for p in (straight / "frames").glob("frame_*.npz"))
    assert len(names) == 14
    for name in names[9:]:
        with np.load(straight / "frames" / name) as a, np.load(resumed / "frames" / name) as b:
            for key in ("fluid_x", "fluid_v", "fluid_mass", "cloth_x", "cloth_water"):
                assert np.array_equal(a[key], b[key]), (name, key)
    stats = json.loads((straight / "stats.json").read_text())["frames"]
    assert stats[8]["water_in_cloth_kg"] > 0, "the water must be in the towel by the checkpoint"
