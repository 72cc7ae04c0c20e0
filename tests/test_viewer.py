"""Live viewer: ``sphcloth view`` serves the scene; real headless Chromium (software WebGL) shows the cloth."""

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from helpers import require_program, viscous_copy

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # viser draws with WebGL: SwiftShader is Chromium's software GL
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--window-size=1280,800",
    "--hide-scrollbars",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_http(url: str, process: subprocess.Popen, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise AssertionError(f"viewer exited early with code {process.returncode}")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise AssertionError(f"viewer did not answer at {url} within {timeout} s")


def stop(process: subprocess.Popen, *, group: bool = False):
    """Stop a process this test started (and, for Chromium, the process group it leads)."""
    if process.poll() is None:
        if group:
            os.killpg(process.pid, signal.SIGTERM)
        else:
            process.terminate()
        try:
            process.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL) if group else process.kill()
            process.wait(10)


def small_drops(folder: Path) -> Path:
    """The shipped drops scene with a viscosity that stays above the stability floor at test particle counts."""
    return viscous_copy(folder, "drops")


@pytest.fixture
def viewer_url(tmp_path):
    port = free_port()
    log = open(tmp_path / "viewer.log", "w")
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sphcloth.cli",
            "view",
            str(small_drops(tmp_path)),
            "--particles",
            "2048",
            "--port",
            str(port),
            "--paused",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        wait_for_http(url, process, timeout=120)
        time.sleep(2.0)  # the first frame is built after the server starts
        yield url, process
    finally:
        stop(process)
        log.close()
    assert process.returncode is not None


def test_viewer_binds_localhost_by_default():
    from sphcloth.cli import build_parser

    args = build_parser().parse_args(["view"])
    assert args.host == "127.0.0.1" and args.scene == "pour"


@pytest.fixture
def chromium() -> Path:
    """Debian's Chromium: the test skips without it, except under CI (CI=true), where .ci/run installs it."""
    return require_program(CHROMIUM, "apt-get install -y chromium")


def screenshot(url: str, shot: Path, profile: Path, budget_ms: int):
    browser = subprocess.Popen(
        [
            str(CHROMIUM),
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            f"--virtual-time-budget={budget_ms}",
            f"--screenshot={shot}",
            url,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        browser.wait(150)
    except subprocess.TimeoutExpired:
        pass
    finally:
        stop(browser, group=True)


def scene_pixels(image):
    """(variance, cloth pixels, fluid pixels) of the 3D view, leaving out the control panel and viser's toasts."""
    view = image[170:780, 330:930]
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    # by hue, not by shade: viser's lighting can come up saturated or washed out depending on when the environment
    # map arrives, so the cloth is any warm orange-to-peach pixel and the fluid any cool blue-to-lilac one
    cloth = (r > b + 40) & (r >= g) & (g > b) & (r > 120)
    fluid = (b > r + 30) & (b > g + 15) & (b > 120)
    return float(view.var()), int(cloth.sum()), int(fluid.sum())


def test_chromium_screenshot_shows_the_scene(chromium, viewer_url, tmp_path):
    import imageio.v3 as iio

    url, viewer = viewer_url
    # the scene fades in while WebGL (software-rendered here) compiles and the lighting loads; a screenshot can catch
    # it half-drawn, so up to three browsers are started with longer and longer budgets until one shows the scene; on a
    # loaded machine a browser may also end without writing one (seen once in a full CI-like run), and the next tries
    seen = []
    for attempt, budget in enumerate((15000, 30000, 45000)):
        shot = tmp_path / f"viewer{attempt}.png"
        screenshot(url, shot, tmp_path / f"chromium-profile{attempt}", budget)
        assert viewer.poll() is None, "the viewer should still be serving"
        if not shot.exists():
            seen.append("no screenshot")
            continue
        image = iio.imread(shot)[..., :3].astype(int)
        assert image.shape[:2] == (800, 1280)
        seen.append(scene_pixels(image))
        variance, cloth, fluid = seen[-1]
        if variance > 100.0 and cloth > 300 and fluid > 100:
            break
    assert seen[-1] != "no screenshot", f"chromium wrote no screenshot ({seen})"
    variance, cloth, fluid = seen[-1]
    assert variance > 100.0, f"the 3D view is blank (variance, cloth px, fluid px per attempt: {seen})"
    assert cloth > 300, f"cloth colour missing from the screenshot ({seen})"
    assert fluid > 100, f"fluid colour missing from the screenshot ({seen})"


def test_sliders_apply_between_frames_without_restarting(tmp_path):
    from sphcloth.viewer import LiveViewer

    viewer = LiveViewer(str(viscous_copy(tmp_path, "pour")), port=free_port(), particles=2048, paused=True)
    try:
        base = viewer.base_stiffness.copy()
        viewer.viscosity.value = 5.0
        viewer.stiffness.value = 2.0
        viewer.gravity.value = 4.0
        run = viewer.run
        viewer.advance()
        assert viewer.run is run and run.sim.step_count == run.substeps, "applied without a restart"
        assert run.sim.params.viscosity == pytest.approx(5.0)
        assert list(run.sim.params.gravity) == pytest.approx([0.0, 0.0, -4.0])
        assert run.model.cloth_spring_stiffness.numpy() == pytest.approx(2.0 * base)
        assert "leaks" in viewer.stats_text.content
        speed = run.model.emitters[0].speed
        viewer.emitter_rate.value = 2.0
        viewer.reset()
        assert viewer.run is not run and viewer.run.sim.step_count == 0
        assert viewer.run.model.emitters[0].speed == pytest.approx(2.0 * speed)
        assert viewer.run.sim.params.viscosity == pytest.approx(5.0), "sliders survive a reset"
    finally:
        viewer.close()


def test_viewer_steps_a_dfsph_scene_at_its_cfl_step():
    # the viewer advances a frame as a run does: DFSPH's CFL steps landing on the frame's time, and the panel's
    # steps/s counts the steps it took, not the fixed step's count
    from sphcloth.viewer import LiveViewer

    viewer = LiveViewer("pour-water", port=free_port(), particles=2048, paused=True)
    try:
        run = viewer.run
        started = time.perf_counter()
        viewer.advance()
        around = time.perf_counter() - started
        frame = run.stats["frames"][-1]
        assert run.sim.time == pytest.approx(1.0 / 30.0, abs=1e-12)
        assert frame["steps"] == run.sim.step_count and frame["dt"] <= run.model.dt * (1 + 1e-9)
        # the viewer's wall time holds the run's steps and a snapshot, and lies within the test's around it: its rate
        # is at most the run's and at least the frame's steps over the test's time (bounds by containment, which a
        # loaded machine cannot break, where a ratio of two timings could)
        assert viewer.steps_per_second * frame["ms_per_step"] * 1e-3 <= 1.0 + 1e-9
        assert viewer.steps_per_second >= frame["steps"] / around
    finally:
        viewer.close()
