"""Colliders under DFSPH: a plane collider holds a column as the box floor does, a kinematic paddle moves water at the
adaptive step (poses from the host's clock), and water poured into the shipped cup from the command line stays out of
its walls and comes to rest at the level its volume fills."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import fluid_scene, in_ci_tier, paddle_tank, run_cli

import sphcloth
from sphcloth.collision.colliders import collider_distance_at
from sphcloth.run import Run
from sphcloth.scene import build_model_builder, parse_scene

G = 9.81
SPACING = 0.01
PLANE = 0.05
"""Height [m] of the plane collider above the box floor: more than h = 2 cm, so the floor's boundary never reaches."""
STEPS = 400


def settle_column(plane: bool) -> dict:
    """The test column (0.12 x 0.12 m, spacing 1 cm, 2,299 particles) at water's viscosity on the box floor or on a
    plane collider ``PLANE`` above it, after ``STEPS`` steps of 2 ms under XSPH 0.1 (the notes of ``fluid.dfsph``: the
    start on the lattice is not the rest state); heights from the floor it stands on."""
    scene = fluid_scene(
        simulation={"frames": 3, "frame_rate": 10.0, "dt": 2e-3},
        fluid={"pressure": "dfsph", "viscosity": 0.001, "xsph": 0.1},
    )
    del scene["fluid"]["speed_of_sound"]
    floor = 0.0
    if plane:
        floor = PLANE
        scene["domain"]["upper"][2] = 0.35
        # particles closer than a spacing to a collider are dropped at build: the block starts one spacing above
        scene["fluid"]["blocks"] = [{"lower": [0.0, 0.0, PLANE + 1.01 * SPACING], "upper": [0.12, 0.12, 0.26]}]
        scene["colliders"] = [{"shape": "plane", "center": [0.06, 0.06, PLANE], "normal": [0.0, 0.0, 1.0]}]
    run = Run(parse_scene(scene), device="cpu")
    sim = run.sim
    n = int(sim.state_0.fluid_active_count.numpy()[0])
    for _ in range(STEPS):
        sim.set_dt(2e-3)
        sim.step()
    fs = sim.fluid_solver
    rho = sim.fluid_density.numpy()[:n].astype(np.float64)
    x = sim.state_0.fluid_x.numpy()[:n].astype(np.float64)
    x[:, 2] -= floor
    k = fs.divergence_stiffness.numpy()[:n] + fs.density_stiffness.numpy()[:n]
    run.close()
    return {"n": n, "x": x, "rho": rho, "p": k * rho**2}


def test_a_plane_collider_holds_water_as_the_box_floor_does():
    # Reference: the box floor. A plane collider is the same boundary (virtual particles of the fluid's mass on the
    # rest lattice behind a plane, fluid.dfsph_boundary), so the column standing on it rests as on the floor: its
    # bottom layer at the same distance, its surface at the same height, hydrostatic, within the solver's tolerance.
    # Measured: bottom layer 0.695 against 0.714 spacings (the plane meets the side walls without the box's edge
    # correction: more boundary there), 99.5th percentile height 0.1844 m in both, mean compression 0.100 %.
    floor, plane = settle_column(False), settle_column(True)
    assert floor["n"] == plane["n"] == 2299
    h = 2 * SPACING
    bottoms, tops = [], []
    for c in (floor, plane):
        x = c["x"]
        inner = np.all((x[:, :2] > h) & (x[:, :2] < 0.12 - h), axis=1)
        z = np.sort(x[inner, 2])
        bottoms.append(z[:36].mean() / SPACING)  # the interior's 6 x 6 lowest: its bottom layer
        tops.append(np.percentile(x[:, 2], 99.5))
        compression = np.maximum(c["rho"] / 1000.0 - 1.0, 0.0)
        assert compression.mean() <= 0.001 * 1.02  # the solver's tolerance (test_dfsph)
        assert x[:, 2].min() > 0.5 * SPACING  # none at the colliders' backstop (FLUID_GAP) or the floor's guard
        body = inner & (x[:, 2] > h) & (x[:, 2] < tops[-1] - h)
        slope = np.polyfit(x[body, 2], c["p"][body], 1)[0]
        assert slope == pytest.approx(-1000.0 * G, rel=0.1), slope  # one snapshot: the flow left moves it
    assert abs(bottoms[1] - bottoms[0]) < 0.05, bottoms
    assert abs(tops[1] - tops[0]) < 0.1 * SPACING, tops


def paddle_momentum(speed: float) -> tuple[list[float], float, list[float]]:
    """test_colliders_scenes' paddle tank in water under DFSPH: x-momentum [kg m/s] every 0.02 s from t = 0.02, the
    fluid's mass [kg], and the least distance [m] from a particle to the paddle at its pose at each sample time."""
    m = paddle_tank(speed, dt=2e-3, viscosity=0.001, pressure="dfsph", xsph=0.01).finalize("cpu")
    sim = sphcloth.Simulator(m, threads=1)
    momentum, clearance = [], []
    for k in range(10):
        end = 0.02 * (k + 1)
        while sim.time < end - 1e-9:
            sim.set_dt(min(sim.fluid_solver.stable_dt(), end - sim.time))
            sim.step()
        n = int(sim.state.fluid_active_count.numpy()[0])
        x = sim.state.fluid_x.numpy()[:n]
        momentum.append(float(sim.state.fluid_v.numpy()[:n, 0].sum()) * m.fluid_particle_mass)
        d, _ = collider_distance_at(m.collider_params, x, sim.time, m.fluid_smoothing_length, "cpu")
        clearance.append(float(d.min()))
    sim.close()
    return momentum, m.fluid_initial_count * m.fluid_particle_mass, clearance


def test_a_kinematic_paddle_moves_water_at_the_adaptive_step():
    # Reference: the still paddle's run. The paddle's pose at each step comes from the host's clock (the step varies):
    # before it starts the two runs are one run; once it moves, the momentum it gives the water along its motion
    # rises, and no particle is ever inside it at its true pose (a pose from the step counter times the last dt
    # would leave it behind or ahead of where the fluid met it)
    speed = 0.4
    moving, mass, clearance = paddle_momentum(speed)
    still, _, _ = paddle_momentum(0.0)
    effect = [a - b for a, b in zip(moving, still, strict=True)]
    assert effect[0] == 0.0
    assert min(clearance) >= 0.5 * 0.0125 * (1 - 1e-3), clearance  # the backstop's gap (colliders.FLUID_GAP)
    # measured, as shares of M v (M the water's mass, v the paddle's speed): 0.12 after 0.02 s, 0.48 after 0.18 s. Water
    # takes less of the paddle's motion at first than test_colliders_scenes' fluid at 2 Pa s (0.27): its viscosity
    # drags no boundary layer along, and the paddle's push goes into the wave it raises (the added mass of the wetted
    # plate, rho pi d^2 / 2 a metre of width for a depth d = 8 cm, is 0.3 M)
    assert min(effect[1:]) > 0.08 * mass * speed, (effect, mass)
    assert effect[-1] > 0.35 * mass * speed and effect[-1] > 2.5 * effect[1], (effect, mass)


# the shipped cup (test_colliders_scenes): inner radius, outer radius, height, inner floor [m]
CUP_INNER, CUP_OUTER, CUP_HEIGHT, CUP_FLOOR = 0.08, 0.105, 0.16, 0.025
SCENES = Path(sphcloth.__file__).resolve().parent / "scenes"


@in_ci_tier
def test_water_poured_into_the_cup_from_the_command_line_rests_in_it(tmp_path):
    # The cup in water: DFSPH at 0.001 Pa s, `sphcloth run` in a subprocess as users run it, 2,048 particles for 2 s
    # (the pour ends at 0.62 s). References: the cup's closed form (no particle inside its walls or base in any
    # frame), the volume poured (the level it fills, as test_colliders_scenes computes it) and rest.
    text = (SCENES / "cup.toml").read_text()
    text = text.replace("speed_of_sound = 15.0\nviscosity = 1.0\n", 'pressure = "dfsph"\nviscosity = 0.001\n')
    assert 'pressure = "dfsph"' in text
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "cup.obj").write_bytes((SCENES / "meshes" / "cup.obj").read_bytes())
    path = tmp_path / "cup-water.toml"
    path.write_text(text)
    out = tmp_path / "out"
    argv = ["run", str(path), "--particles", "2048", "--frames", "60", "--device", "cpu", "--no-video"]
    done = run_cli(argv, out, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    files = sorted((out / "frames").glob("frame_*.npz"))
    assert len(files) == 60
    for f in files:
        with np.load(f) as frame:
            x = frame["fluid_x"].astype(np.float64)
        r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
        in_wall = ((r > CUP_INNER) & (r < CUP_OUTER) & (z < CUP_HEIGHT)) | ((r <= CUP_INNER) & (z < CUP_FLOOR))
        assert not in_wall.any(), (f.name, x[in_wall][:3])
    with np.load(files[-1]) as frame:
        x, v, rho = (frame[k].astype(np.float64) for k in ("fluid_x", "fluid_v", "fluid_rho"))
    assert len(x) == 2048
    r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
    held = (r < CUP_INNER) & (z > CUP_FLOOR) & (z < CUP_HEIGHT)
    # water splashes: measured 1,954 of 2,048 held, the rest thrown over the rim while the stream hit the pool
    # (1.5 m/s from 0.42 m, 3.2 m/s at the cup); under WCSPH at 1 Pa s none leaves
    assert held.sum() > 0.9 * len(x), held.sum()
    stats = json.loads((out / "stats.json").read_text())["frames"]
    assert stats[-1]["compression_mean"] < 0.002
    # at rest in the cup after 1.4 s (measured: 12 mm/s median, 56 mm/s at most)
    speed = np.linalg.norm(v[held], axis=1)
    assert np.median(speed) < 0.03 and speed.max() < 0.2, (np.median(speed), speed.max())
    # the level the held volume fills, N m / rho0 in the cavity shrunk by s / 2 (test_colliders_scenes), within half a
    # spacing; DFSPH rests its wall layer nearer than s (0.6-0.7 spacings), which raises nothing measurable here
    m = build_model_builder(sphcloth.load_scene(path), particles=2048).finalize("cpu")
    s = m.fluid_spacing
    volume = held.sum() * m.fluid_particle_mass / m.fluid_rest_density
    level = CUP_FLOOR + 0.5 * s + volume / (math.pi * (CUP_INNER - 0.5 * s) ** 2)
    top = np.percentile(z[held], 97)
    assert abs(top + 0.5 * s - level) < 0.5 * s, (top, level, s)
    assert rho[held].mean() / m.fluid_rest_density == pytest.approx(1.0, abs=0.02)
