"""Colliders in scenes: fluid poured into the shipped cup stays in it, a kinematic paddle moves fluid, bad collider
input exits 2 in one line, and colliders reach the frames, the preview, the viewer and the USD / VTK exports."""

import math
import subprocess
import sys
from unittest import mock

import numpy as np
import pytest
from helpers import fluid_scene, paddle_tank, require_offscreen_gl

import sphcloth
from sphcloth.collision.colliders import collider_distance_at
from sphcloth.run import Run, frame_snapshot, run_info
from sphcloth.scene import parse_scene

# the shipped cup (tools/make_cup.py): inner radius, outer radius, height, inner floor [m]; its base on z = 0
CUP_INNER, CUP_OUTER, CUP_HEIGHT, CUP_FLOOR = 0.08, 0.105, 0.16, 0.025


def test_fluid_poured_into_the_cup_stays_in_it_and_the_cup_holds_all_of_it():
    scene = sphcloth.load_scene("cup")
    run = Run(scene, device="cpu", particles=2048)
    m = run.model
    poured = 0
    for _ in range(33):  # 1.1 s: the emitter pours for 0.62 s, the fluid settles
        frame = run.advance_frame()
        x = frame["fluid_x"].astype(np.float64)
        r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
        # never inside the walls or the base (closed form of the cup), nor inside the collider by its own distance
        in_wall = ((r > CUP_INNER) & (r < CUP_OUTER) & (z < CUP_HEIGHT)) | ((r <= CUP_INNER) & (z < CUP_FLOOR))
        assert not in_wall.any(), (frame["frame_index"], x[in_wall][:3])
        d, _ = collider_distance_at(m.collider_params, x, float(frame["time"]), m.fluid_smoothing_length, "cpu")
        assert d.min() > 0.0, frame["frame_index"]
        poured = len(x)
    run.close()
    assert poured == m.fluid_particle_capacity == 2048  # the emitter poured everything
    # held: inside the cavity, below the rim; none spilled
    held = (r < CUP_INNER) & (z > CUP_FLOOR) & (z < CUP_HEIGHT)
    assert held.sum() == poured
    # the volume held is the volume poured, N m / rho0 (a cell of s^3 per particle at rest): walls keep particle
    # centres at eq. 7's rest distance s, so the cells fill the cavity shrunk by s / 2 at the wall and the floor, and
    # the top layer's centres lie s / 2 below the level that volume reaches; within half a spacing
    s = m.fluid_spacing
    volume = poured * m.fluid_particle_mass / m.fluid_rest_density
    level = CUP_FLOOR + 0.5 * s + volume / (math.pi * (CUP_INNER - 0.5 * s) ** 2)
    top = np.percentile(z, 97)
    assert abs(top + 0.5 * s - level) < 0.5 * s, (top, level, s)
    # at rest: the mean density within 2 % of rho0 (a weakly compressible fluid under its own weight)
    assert abs(frame["fluid_rho"].mean() / m.fluid_rest_density - 1.0) < 0.02


def paddle_momentum(speed: float) -> list[float]:
    """x-momentum [kg m/s] of a tank of fluid, 0.4 x 0.2 m, 0.1 m deep, in which a vertical paddle moves along x at
    ``speed`` [m/s] from t = 0.02 to 0.2 s; sampled every 0.02 s from t = 0.02; and the fluid's mass [kg]."""
    b = paddle_tank(speed, dt=5e-4, viscosity=2.0, speed_of_sound=15.0)
    m = b.finalize("cpu")
    # the fluid inside the paddle was dropped, the rest kept
    assert 0 < m.fluid_initial_count < len(b.fluid_points[0])
    sim = sphcloth.Simulator(m, threads=1)
    momentum = []
    for _ in range(10):
        for _ in range(40):
            sim.step()
        n = int(sim.state.fluid_active_count.numpy()[0])
        momentum.append(float(sim.state.fluid_v.numpy()[:n, 0].sum()) * m.fluid_particle_mass)
    sim.close()
    return momentum, m.fluid_initial_count * m.fluid_particle_mass


def test_a_kinematic_paddle_moves_the_fluid():
    speed = 0.4
    moving, mass = paddle_momentum(speed)
    still, _ = paddle_momentum(0.0)  # the control: the same tank, its paddle never moving
    effect = [a - b for a, b in zip(moving, still, strict=True)]
    # before the paddle starts the two runs are the same run
    assert effect[0] == 0.0
    # once it moves, the momentum it gave the fluid along its motion rises (measured 0.27 M v after 0.02 s and 0.63 M v
    # after 0.18 s, M the fluid's mass, v the paddle's speed; the fluid settling under gravity around the still
    # paddle drifts by 0.1 M v at most)
    assert min(effect[1:]) > 0.2 * mass * speed, (effect, mass)
    assert effect[-1] > 0.5 * mass * speed and effect[-1] > 1.5 * effect[1], (effect, mass)


def write(tmp_path, text: str):
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


BASE = """
name = "bad"
[simulation]
dt = 4.0e-4
frame_rate = 10.0
frames = 5
[domain]
lower = [0.0, 0.0, 0.0]
upper = [0.12, 0.12, 0.3]
[fluid]
particle_count = 2299
spacing = 0.01
speed_of_sound = 15.0
viscosity = 1.0
[[fluid.blocks]]
lower = [0.0, 0.0, 0.0]
upper = [0.12, 0.12, 0.2]
"""

BAD = [
    ('[[colliders]]\nshape = "cone"\ncenter = [0.06, 0.06, 0.1]\nradius = 0.02\n', "colliders.0.shape", "'cone'"),
    (
        '[[colliders]]\nshape = "mesh"\nmesh = "missing.obj"\ncenter = [0.06, 0.06, 0.1]\n',
        "colliders.0.mesh",
        "missing.obj",
    ),
    ('[[colliders]]\nshape = "sphere"\ncenter = [0.06, 0.06, 0.1]\nradius = -0.02\n', "colliders.0.radius", "-0.02"),
    (
        "[[cloth]]\nresolution = [5, 5]\nsize = [0.1, 0.1]\ncenter = [0.06, 0.06, 0.25]\nthickness = -0.001\n",
        "cloth.0.thickness",
        "-0.001",
    ),
    (
        '[[colliders]]\nshape = "sphere"\ncenter = [0.06, 0.06, 0.5]\nradius = 0.02\n',
        "colliders.0",
        "[0.06, 0.06, 0.5]",
    ),
    (
        '[[colliders]]\nshape = "box"\nlower = [0.0, 0.0, 0.0]\nupper = [0.05, 0.05, 0.05]\nvelocity = [1.0, 0, 0]\n',
        "colliders.0",
        "outside the domain",
    ),
]


@pytest.mark.parametrize(("extra", "field", "value"), BAD, ids=["shape", "mesh", "radius", "thickness", "out", "moves"])
def test_bad_collider_input_exits_2_in_one_line(tmp_path, extra, field, value):
    path = write(tmp_path, BASE + extra)
    # as users run it: one case through ``run`` (nothing may be written), the others through ``validate``
    args = (
        ["run", str(path), "--out", str(tmp_path / "out")] if field == "colliders.0.shape" else ["validate", str(path)]
    )
    out = subprocess.run([sys.executable, "-m", "sphcloth.cli", *args], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert field in lines[0] and value in lines[0], lines[0]
    assert not (tmp_path / "out").exists()


def collider_scene():
    scene = fluid_scene(
        colliders=[
            {"shape": "sphere", "center": [0.06, 0.06, 0.24], "radius": 0.03, "velocity": [0.0, 0.0, -0.05]},
            {"shape": "box", "lower": [0.0, 0.0, 0.2], "upper": [0.03, 0.12, 0.22]},
        ]
    )
    return parse_scene(scene)


def test_colliders_reach_frames_preview_viewer_and_exports(tmp_path):
    require_offscreen_gl()
    from pxr import Usd

    from sphcloth.export import make_exporters
    from sphcloth.render.video import SceneRenderer
    from sphcloth.run import run_scene
    from sphcloth.viewer import ViserRecorder

    scene = collider_scene()
    run_scene(scene, tmp_path, frames=2, particles=512, recorders=make_exporters(["usd", "vtk"]))
    frames = [dict(np.load(tmp_path / "frames" / f"frame_{i:05d}.npz")) for i in range(2)]
    # the moving sphere's surface moves down by v t between the frames (a whole number of steps, about 0.1 s), the box
    # stays
    run = Run(scene, particles=512)
    info = run_info(scene, run.model, tmp_path, 2)
    sphere, box = info["colliders"]
    (s0, s1), (b0, b1) = sphere["vertices"], box["vertices"]
    dz = frames[1]["collider_x"][s0:s1, 2] - frames[0]["collider_x"][s0:s1, 2]
    np.testing.assert_allclose(dz, -0.05 * float(frames[1]["time"] - frames[0]["time"]), atol=1e-6)
    assert np.array_equal(frames[1]["collider_x"][b0:b1], frames[0]["collider_x"][b0:b1])
    # USD: a prim per collider; the moving one time-sampled, the still one a default value
    stage = Usd.Stage.Open(str(tmp_path / "sphcloth.usdc"))
    moving = stage.GetPrimAtPath("/World/Colliders/Collider0").GetAttribute("points")
    still = stage.GetPrimAtPath("/World/Colliders/Collider1").GetAttribute("points")
    assert moving.GetNumTimeSamples() == 2 and still.GetNumTimeSamples() == 0
    np.testing.assert_allclose(np.array(moving.Get(1.0)), frames[1]["collider_x"][s0:s1], atol=1e-6)
    np.testing.assert_allclose(np.array(still.Get()), frames[0]["collider_x"][b0:b1], atol=1e-6)
    # VTK: a series per collider
    for k in range(2):
        assert (tmp_path / "vtk" / f"collider{k}.pvd").read_text().count("<DataSet") == 2
    # the preview draws them: the same frame with and without its colliders differs where they are
    frame = frame_snapshot(run.sim, 0)
    renderer = SceneRenderer(info, size=(320, 240))
    with_colliders = renderer.render(frame).astype(int)
    renderer.close()
    renderer = SceneRenderer({**info, "colliders": []}, size=(320, 240))
    without = renderer.render(frame).astype(int)
    renderer.close()
    changed = np.abs(with_colliders - without).sum(axis=2) > 30
    assert changed.mean() > 0.01, changed.mean()
    # the viewer adds a mesh per collider and moves the moving one
    server = mock.MagicMock()
    recorder = ViserRecorder(server)
    recorder.begin(info)
    recorder.log_frame(frame)
    recorder.log_frame(frames[1])
    names = [c.args[0] for c in server.scene.add_mesh_simple.call_args_list]
    assert "/colliders/0" in names and "/colliders/1" in names
    np.testing.assert_allclose(recorder.colliders[0].vertices, frames[1]["collider_x"][s0:s1])
    run.close()
