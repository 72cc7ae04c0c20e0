"""Rendered preview and fluid surface: a small run renders a decodable, non-blank video; the surface mesh is right."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import require_offscreen_gl, viscous_copy

from sphcloth.cli import main
from sphcloth.recorder import Recorder
from sphcloth.render import SURFACE_METHODS
from sphcloth.render.surface import decode_ply, encode_ply, make_surface_mesher
from sphcloth.render.video import SceneRenderer, VideoRecorder, frame_camera, speed_colors
from sphcloth.run import run_scene
from sphcloth.scene import load_scene

FRAMES = 4
PARTICLES = 2048
WIDTH, HEIGHT = 960, 720


def cloth_mask(rgb: np.ndarray) -> np.ndarray:
    """Orange, lit or in shade: red well above green, green above blue."""
    r, g, b = (rgb[..., k].astype(int) for k in range(3))
    return (r > g + 40) & (g > b + 15) & (r > 90)


def fluid_mask(rgb: np.ndarray) -> np.ndarray:
    """Blue: the speed colours all have blue well above red."""
    r, g, b = (rgb[..., k].astype(int) for k in range(3))
    return (b > r + 60) & (b > 100)


def small_drops(folder: Path) -> Path:
    """The shipped drops scene with a viscosity that stays above the stability floor at test particle counts."""
    return viscous_copy(folder, "drops")


class LastFrame(Recorder):
    def log_frame(self, frame):
        self.frame = frame


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    require_offscreen_gl()
    out = tmp_path_factory.mktemp("render")
    video, last = VideoRecorder(), LastFrame()
    run_scene(load_scene(small_drops(out)), out, frames=FRAMES, particles=PARTICLES, recorders=[video, last])
    return out, video, last.frame


def test_preview_decodes_with_the_stated_size_and_frame_count(rendered):
    import imageio.v2 as imageio

    out, video, _ = rendered
    reader = imageio.get_reader(out / "preview.mp4", format="FFMPEG")
    meta = reader.get_meta_data()
    frames = [np.asarray(f) for f in reader]
    reader.close()
    assert meta["fps"] == pytest.approx(30.0)
    assert meta["codec"] == "h264"
    assert len(frames) == FRAMES == video.frames_written
    assert all(f.shape == (HEIGHT, WIDTH, 3) for f in frames)
    assert not (out / ".preview.partial.mp4").exists()


def test_preview_is_not_blank_and_shows_cloth_and_fluid(rendered):
    import imageio.v3 as iio

    out, _, _ = rendered
    image = iio.imread(out / "preview.png")[..., :3]
    assert image.shape == (HEIGHT, WIDTH, 3)
    assert image.astype(float).var() > 200.0
    # drops: eight balls above a sheet; both are in view and take a visible share of the picture
    assert cloth_mask(image).sum() > 2000, "cloth colour missing from preview.png"
    assert fluid_mask(image).sum() > 2000, "fluid colour missing from preview.png"
    import imageio.v2 as imageio

    reader = imageio.get_reader(out / "preview.mp4", format="FFMPEG")
    last = [np.asarray(f) for f in reader][-1]
    reader.close()
    # after H.264 the last video frame still shows both
    assert cloth_mask(last).sum() > 2000 and fluid_mask(last).sum() > 2000


def test_render_cost_is_measured_and_reported(rendered):
    _, video, _ = rendered
    assert len(video.render_seconds) == FRAMES and all(s > 0 for s in video.render_seconds)
    assert "ms/frame" in video.summary()


def test_wet_cloth_is_drawn_darker(rendered):
    # the same frame with its cloth dry and saturated (cloth_saturation 0 and 1, coupling.wetting): the cloth's pixels
    # keep their hue and lose brightness, by WET_DARKENING (0.55) of the colour before lighting
    out, video, frame = rendered
    renderer = SceneRenderer(video.run_info)
    try:
        images = []
        for s in (0.0, 1.0):
            images.append(renderer.render({**frame, "cloth_saturation": np.full(len(frame["cloth_x"]), s)}))
    finally:
        renderer.close()
    dry, wet = images
    where = cloth_mask(dry)
    assert where.sum() > 2000
    ratio = wet[where].astype(float).sum() / dry[where].astype(float).sum()
    assert 0.3 < ratio < 0.6, ratio


def test_camera_frames_the_domain():
    cam = frame_camera([-0.8, -0.8, 0.0], [0.8, 0.8, 1.0])
    position, focal = np.array(cam["position"]), np.array(cam["focal_point"])
    assert np.all(np.abs(focal[:2]) < 1e-9) and 0.0 < focal[2] < 1.0
    assert position[2] > 1.0 and cam["distance"] > 1.6, "the camera looks down at the box from outside it"


def test_speed_colours_run_from_dark_to_light_blue():
    v = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -10.0]], np.float32)
    c = speed_colors(v, 5.0).astype(int)
    assert c.shape == (2, 3) and np.all(c[:, 2] > c[:, 0] + 60)
    assert c[1].sum() > c[0].sum()


# per method: how far the median vertex may lie from the ball's radius, and the largest spread of the vertices' radii,
# in spacings. The colour field's level set is bumpy at the particle scale (measured spread 0.60 s); splashsurf's
# smoothing flattens the bumps (0.35 s) and shrinks the ball a little (median radius 0.992 R)
BALL_TOLERANCES = {"colour-field": (1.0, 1.5), "splashsurf": (0.5, 0.6)}


@pytest.mark.parametrize("method", SURFACE_METHODS)
def test_surface_of_a_ball_of_particles_is_a_sphere_of_its_radius(method):
    # a ball of radius 0.1 m sampled on a cubic lattice of spacing s: the surface is a closed sphere of radius about
    # R, wound outwards, enclosing the ball's volume 4/3 pi R^3 (the particles' own volume n s^3 is 0.994 of it)
    s, radius = 0.01, 0.1
    g = np.arange(-radius, radius + s / 2, s)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x = x[np.linalg.norm(x, axis=1) <= radius].astype(np.float32)
    vertices, triangles = make_surface_mesher(s, method).extract(x)
    assert vertices.dtype == np.float32 and triangles.dtype == np.int32
    assert len(triangles) > 500
    assert triangles.min() >= 0 and triangles.max() < len(vertices)
    r = np.linalg.norm(vertices, axis=1)
    off, spread = BALL_TOLERANCES[method]
    assert abs(np.median(r) - radius) < off * s
    assert r.max() - r.min() < spread * s
    # closed: every edge is shared by two triangles
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)
    # wound outwards, enclosing the ball's volume (measured: 0.98 of it for the colour field, 0.97 for splashsurf)
    v = vertices.astype(np.float64)
    volume = np.einsum("ij,ij->i", v[triangles[:, 0]], np.cross(v[triangles[:, 1]], v[triangles[:, 2]])).sum() / 6.0
    assert volume == pytest.approx(4.0 / 3.0 * np.pi * radius**3, rel=0.05)
    v2, t2 = decode_ply(encode_ply(vertices, triangles))
    assert np.array_equal(v2, vertices) and np.array_equal(t2, triangles)


@pytest.mark.parametrize("method", SURFACE_METHODS)
def test_surface_of_no_fluid_is_empty(method):
    vertices, triangles = make_surface_mesher(0.01, method).extract(np.zeros((0, 3), np.float32))
    assert vertices.shape == (0, 3) and triangles.shape == (0, 3)


def test_unknown_surface_method_is_refused():
    with pytest.raises(ValueError, match="surface method 'anisotropic'"):
        make_surface_mesher(0.01, "anisotropic")


def test_surface_methods_from_the_command_line(tmp_path):
    # as users run it, in a subprocess: both methods write one closed-ish PLY per frame; a wrong name exits 2 in one
    # line naming the option and the value
    scene = small_drops(tmp_path)
    for method in SURFACE_METHODS:
        out = tmp_path / method
        args = ["run", str(scene), "--particles", "2048", "--frames", "2", "--surface", "--no-video", "--no-progress"]
        args += ["--surface-method", method, "--out", str(out), "--device", "cpu"]
        result = subprocess.run([sys.executable, "-m", "sphcloth.cli", *args], capture_output=True, text=True)
        assert result.returncode == 0, result.stderr[-2000:]
        meshes = sorted((out / "surface").glob("surface_*.ply"))
        assert [m.name for m in meshes] == ["surface_00000.ply", "surface_00001.ply"], method
        vertices, triangles = decode_ply(meshes[-1].read_bytes())
        assert len(triangles) > 100 and triangles.max() < len(vertices), method
    args = ["run", str(scene), "--surface", "--surface-method", "anisotropic", "--out", str(tmp_path / "bad")]
    result = subprocess.run([sys.executable, "-m", "sphcloth.cli", *args], capture_output=True, text=True)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--surface-method" in lines[0] and "anisotropic" in lines[0], result.stderr


def test_cli_surface_writes_meshes_and_renders_them(tmp_path, capsys):
    require_offscreen_gl()
    out = tmp_path / "run"
    code = main(
        [
            "run",
            str(small_drops(tmp_path)),
            "--particles",
            "2048",
            "--frames",
            "2",
            "--surface",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    assert (out / "preview.mp4").stat().st_size > 0 and (out / "preview.png").stat().st_size > 0
    meshes = sorted((out / "surface").glob("surface_*.ply"))
    assert [m.name for m in meshes] == ["surface_00000.ply", "surface_00001.ply"]
    vertices, triangles = decode_ply(meshes[-1].read_bytes())
    assert len(triangles) > 100
    import imageio.v3 as iio

    image = iio.imread(out / "preview.png")[..., :3]
    assert cloth_mask(image).sum() > 2000 and fluid_mask(image).sum() > 2000
    assert "preview.mp4" in capsys.readouterr().out


def test_cli_no_video_writes_no_preview(tmp_path):
    out = tmp_path / "run"
    args = [
        "run",
        str(small_drops(tmp_path)),
        "--particles",
        "2048",
        "--frames",
        "1",
        "--no-video",
        "--no-progress",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    assert (out / "frames" / "frame_00000.npz").exists()
    assert not (out / "preview.mp4").exists() and not (out / "preview.png").exists()


def test_offscreen_gl_is_found_here_and_a_machine_without_it_is_told_so(monkeypatch):
    from sphcloth.render import video

    # the machine the preview tests render on has it (.ci/run installs Mesa's EGL)
    require_offscreen_gl()
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(video, "GL_LIBRARIES", {k: ("libsphcloth-missing.so.0",) for k in video.GL_LIBRARIES})
    problem = video.offscreen_gl_problem()
    assert problem is not None and "libEGL" in problem and "\n" not in problem


def test_a_run_on_a_machine_without_opengl_skips_the_preview_in_one_line(tmp_path):
    # VTK with no OpenGL library crashed the process (a segmentation fault, measured with libEGL and libGL hidden):
    # the run now asks first, says in one line why there is no preview, and writes its frames and stats (exit 0).
    # The machine is simulated by library names that do not exist, in a subprocess as users run it.
    out = tmp_path / "run"
    argv = ["run", str(small_drops(tmp_path)), "--particles", "2048", "--frames", "1", "--no-progress"]
    code = (
        "import sys; import sphcloth.render.video as v; "
        "v.GL_LIBRARIES = {k: ('libsphcloth-missing.so.0',) for k in v.GL_LIBRARIES}; "
        "from sphcloth.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    done = subprocess.run(
        [sys.executable, "-c", code, *argv, "--out", str(out)], capture_output=True, text=True, timeout=600, env=env
    )
    assert done.returncode == 0, done.stderr[-2000:]
    lines = [line for line in done.stderr.splitlines() if line.startswith("preview:")]
    assert len(lines) == 1 and "no OpenGL" in lines[0] and "--no-video" in lines[0], done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    assert (out / "frames" / "frame_00000.npz").exists() and (out / "stats.json").exists()
    assert not (out / "preview.mp4").exists() and not (out / "preview.png").exists()
