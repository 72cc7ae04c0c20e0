"""Never hang, never a traceback: the command line as users run it, in subprocesses, under bad input and faults.

- Deadlock by construction: no module is first imported on a thread other than the main one (an import audit hook
  over a real run with every recorder), and the export / surface commands finish, 10 times each, under a timeout.
- The stall watchdog ends a stalled run with every thread's stack and a non-zero exit, in Python and with the GIL held.
- Every listed bad input: exit 2, one line on stderr, before any model, simulator or kernel (an audit).
- A run killed with SIGKILL at random moments leaves only whole files; ``--resume`` ends with frames bit-identical to
  an uninterrupted run's (CPU); the temporaries a kill leaves between a write and its rename are removed by the
  next run on that folder.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import CI_TIER, SLOW, fluid_scene, in_ci_tier, merge, require_offscreen_gl, viscous_copy

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "src" / "sphcloth" / "scenes"
EXPORT_COMMAND = ["run", "pour", "--frames", "5", "--particles", "4096", "--device", "cpu", "--export", "usd,ply,vtk"]
SURFACE_COMMAND = ["run", "pour", "--frames", "5", "--particles", "4096", "--device", "cpu", "--surface"]
# a run of these takes 4-5 s on 2 cores once the kernels are cached; a hang was forever (0 % CPU)
RUN_TIMEOUT_S = 120


def sphcloth(args, *, cwd, timeout=RUN_TIMEOUT_S, env=None, **kwargs) -> subprocess.CompletedProcess:
    """The command line as a user runs it: a new process; a hang fails the test instead of blocking it."""
    return subprocess.run(
        [sys.executable, "-m", "sphcloth.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
        **kwargs,
    )


def assert_ran(result: subprocess.CompletedProcess, out: Path, frames: int):
    assert result.returncode == 0, result.stderr[-2000:]
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames_written"] == frames
    assert len(list((out / "frames").glob("frame_*.npz"))) == frames


AUDIT = """
import json, sys, threading
main, seen = threading.main_thread(), []
def hook(event, args):
    if event == "import" and threading.current_thread() is not main:
        seen.append([threading.current_thread().name, args[0]])
sys.addaudithook(hook)
from sphcloth.cli import main as cli
rc = cli(sys.argv[1:])
# an import that failed (an optional plugin that is not installed) loaded nothing: it cannot deadlock a loader
loaded = [s for s in seen if s[1] in sys.modules]
print("AUDIT " + json.dumps(loaded))
sys.exit(rc)
"""


def test_no_module_is_first_imported_off_the_main_thread(tmp_path):
    require_offscreen_gl()
    # the deadlock needs two first imports at once on two threads; with every module loaded on the main thread
    # before any thread starts, the writer, renderer and launcher threads only find modules already loaded
    out = tmp_path / "run"
    command = [*SURFACE_COMMAND, "--export", "usd,ply,vtk", "--checkpoint-every", "2", "--threads", "2"]
    result = subprocess.run(
        [sys.executable, "-c", AUDIT, *command, "--out", str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    line = next(x for x in result.stdout.splitlines() if x.startswith("AUDIT "))
    assert json.loads(line[6:]) == [], f"modules first imported on a worker thread: {line}"
    assert (out / "sphcloth.usdc").exists() and (out / "preview.mp4").exists() and (out / "surface").is_dir()


@pytest.mark.parametrize("runs", [pytest.param(3, marks=CI_TIER), pytest.param(10, marks=SLOW)])
@pytest.mark.parametrize("command", [EXPORT_COMMAND, SURFACE_COMMAND], ids=["export", "surface"])
def test_video_export_and_surface_runs_never_hang(tmp_path, command, runs):
    require_offscreen_gl()
    # on d437340 the export command hung in 5 of 6 runs: three in a row all finish (a hang that likely is missed by
    # all three with (1/6)^3 = 0.5 %), ten in the slow tier
    for k in range(runs):
        out = tmp_path / f"run{k}"
        assert_ran(sphcloth([*command, "--out", out, "--no-progress"], cwd=tmp_path), out, 5)
        assert (out / "preview.mp4").stat().st_size > 0
    if "--export" in command:
        assert (out / "sphcloth.usdc").exists() and len(list((out / "vtk").glob("fluid_*.vtu"))) == 5
    else:
        assert len(list((out / "surface").glob("surface_*.ply"))) == 5


@pytest.mark.parametrize("mode", ["", ":gil"], ids=["python", "gil-held"])
def test_watchdog_ends_a_stalled_run_with_stacks(tmp_path, mode):
    # the 400th beat is past the second frame (152 steps a frame); the stall never returns
    out = tmp_path / "run"
    # a stall the watchdog missed ends in the subprocess's timeout (TimeoutExpired), not in these asserts
    result = sphcloth(
        ["run", "pour", "--particles", "2048", "--device", "cpu", "--no-video", "--frames", "50"]
        + ["--stall-timeout", "2", "--out", out],
        cwd=tmp_path,
        env={"SPHCLOTH_TEST_STALL": f"400{mode}"},
        timeout=90,
    )
    assert result.returncode != 0
    if mode:
        # the GIL is held: no Python thread runs, faulthandler's C timer dumps the stacks and exits
        assert "Timeout (" in result.stderr
    else:
        assert result.returncode == 4
        assert "stalled: no step or frame completed" in result.stderr
    assert "most recent call first" in result.stderr.lower() and "stall_for_test" in result.stderr
    stats = json.loads((out / "stats.json").read_text())  # kept whole
    assert len(stats["frames"]) >= 2
    for f in stats["frames"]:
        with np.load(out / "frames" / f"frame_{f['frame']:05d}.npz") as frame:
            assert frame["fluid_x"].shape[1] == 3


def test_an_output_folder_removed_during_a_run_ends_it_in_one_line(tmp_path):
    # the run writes a frame file every frame; once one is there its folder goes, and the next write fails
    out = tmp_path / "run"
    args = [sys.executable, "-m", "sphcloth.cli", "run", "drops", "--particles", "1024", "--device", "cpu"]
    args += ["--no-video", "--no-progress", "--frames", "60", "--out", str(out)]
    process = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while not list((out / "frames").glob("frame_*.npz")) and time.monotonic() < deadline:
        time.sleep(0.05)
    shutil.rmtree(out / "frames")
    _, stderr = process.communicate(timeout=RUN_TIMEOUT_S)
    assert process.returncode == 5, stderr[-2000:]
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sphcloth: error: file error on ") and "frames" in lines[0]


def write_variant(folder: Path, name: str, pattern: str, replacement: str) -> Path:
    text = (SCENES / "pour.toml").read_text()
    assert pattern in text
    path = folder / f"{name}.toml"
    path.write_text(text.replace(pattern, replacement, 1))
    return path


def bad_inputs(folder: Path) -> dict[str, tuple[list, str]]:
    """The cases of issue 11 (3) and more: argv and a piece of the expected line."""
    binary = folder / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    latin = folder / "latin1.toml"
    latin.write_bytes((SCENES / "pour.toml").read_text().replace("pour", "p\xf6ur").encode("latin-1"))
    not_toml = folder / "not.toml"
    not_toml.write_text("this is [not toml\n")
    return {
        "binary file": (["validate", binary], "is not UTF-8 text"),
        "latin-1 file": (["run", latin], "is not UTF-8 text"),
        "not TOML": (["validate", not_toml], "not valid TOML"),
        "folder as scene": (["validate", folder], "cannot be read"),
        "10^10 particles": (["run", "pour", "--particles", "10000000000"], "of memory available"),
        "4096^2 cloth": (
            ["validate", write_variant(folder, "big", "resolution = [65, 65]", "resolution = [4096, 4096]")],
            "cloth.0.resolution: [4096, 4096]",
        ),
        "emitter at 1e9 m/s": (
            ["validate", write_variant(folder, "fast", "speed = 1.5", "speed = 1e9")],
            "fluid.emitters.0.speed: 1e+09 m/s",
        ),
        "cuda:7": (["run", "pour", "--device", "cuda:7"], "device: 'cuda:7'"),
        "time step": (
            ["validate", write_variant(folder, "dt", "dt = 2.2e-4", "dt = 2.2e-2")],
            "simulation.dt: 0.022 s exceeds 0.00032 s, the stable limit set by the speed of sound",
        ),
        "threads": (["run", "pour", "--threads", "100000"], "--threads"),
        "port": (["view", "pour", "--port", "70000"], "--port"),
        "stall timeout": (["run", "pour", "--stall-timeout", "nan"], "--stall-timeout"),
        "out not writable": (["run", "pour", "--out", "/proc/sphcloth"], "--out: '/proc/sphcloth'"),
        "resume nothing": (["run", "--resume", folder / "nothing"], "--resume"),
        "export format": (["run", "pour", "--export", "usd,obj"], "--export: 'obj'"),
        "no scene": (["run", "no-such-scene"], "neither a file nor a shipped scene"),
        "unknown flag": (["run", "pour", "--particels", "5"], "unrecognized arguments"),
    }


REFUSAL_AUDIT = """
import json, sys
from sphcloth.cli import main as cli
from sphcloth.builder import ModelBuilder
from sphcloth.simulator import Simulator
built = []
def watch(cls, name):
    original = getattr(cls, name)
    def wrapper(*args, **kwargs):
        built.append(cls.__name__ + "." + name)
        return original(*args, **kwargs)
    setattr(cls, name, wrapper)
watch(ModelBuilder, "finalize")
watch(Simulator, "__init__")
try:
    rc = cli(sys.argv[1:])
except SystemExit as e:
    rc = e.code
print("AUDIT " + json.dumps(built), file=sys.stderr)
sys.exit(rc)
"""


def test_every_bad_input_is_one_line_exit_2_before_any_work(tmp_path):
    # the refusal comes before any simulation work, which is what makes it quick (the seconds it takes are timed in
    # benchmarks/refusal_time.py, not here, where a loaded machine would fail it by chance): in the subprocess no
    # model is finalized, no simulator is made, and no kernel is compiled or loaded (an empty Warp kernel cache stays
    # without a module)
    failures = []
    for label, (argv, expected) in bad_inputs(tmp_path).items():
        cache = tmp_path / f"cache-{len(failures)}-{abs(hash(label))}"
        result = subprocess.run(
            [sys.executable, "-c", REFUSAL_AUDIT, *map(str, argv)],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, "WARP_CACHE_PATH": str(cache)},
        )
        lines = result.stderr.strip().splitlines()
        audit = json.loads(lines[-1].removeprefix("AUDIT ")) if lines and lines[-1].startswith("AUDIT ") else None
        kernels = [p.name for p in cache.rglob("*") if p.is_file()] if cache.exists() else []
        ok = (
            result.returncode == 2
            and len(lines) == 2
            and expected in lines[0]
            and audit == []
            and not kernels
            and "Warp" not in result.stdout + result.stderr
        )
        if not ok:
            failures.append(
                f"{label}: exit {result.returncode}, built {audit}, kernels {kernels[:3]}, stderr {result.stderr!r}"
            )
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("cache", ["shared", pytest.param("cold", marks=SLOW)])
def test_quiet_by_default_and_warp_lines_with_verbose(tmp_path, cache):
    # Warp prints a line for every module it loads, from its cache or compiled; the cold variant starts from an empty
    # kernel cache, so that every module is compiled first (the compiler's own output included)
    env = {"WARP_CACHE_PATH": str(tmp_path / "cache")} if cache == "cold" else {}
    scene = tmp_path / "tiny.toml"
    import tomli_w

    scene.write_text(tomli_w.dumps(merge(fluid_scene(), {"simulation": {"frames": 1}})))
    # a cold cache compiles every module first: 110 s alone on the 2-core machine (RUN_TIMEOUT_S is 120)
    quiet = sphcloth(
        ["run", scene, "--no-video", "--out", tmp_path / "a", "--no-progress"], cwd=tmp_path, env=env, timeout=400
    )
    assert quiet.returncode == 0, quiet.stderr
    assert "Warp" not in quiet.stdout + quiet.stderr and "Module" not in quiet.stdout + quiet.stderr
    assert "test-fluid on cpu: 1 frames" in quiet.stdout
    loud = sphcloth(["validate", scene, "--verbose"], cwd=tmp_path, env=env)
    assert loud.returncode == 0 and "Warp 1." in loud.stdout + loud.stderr


def frame_files(folder: Path) -> dict[int, dict]:
    frames = {}
    for path in sorted((folder / "frames").glob("frame_*.npz")):
        with np.load(path) as f:  # a half-written file would fail here
            frames[int(path.stem[6:])] = {k: f[k] for k in f.files}
    return frames


@in_ci_tier
def test_killed_at_random_moments_then_resumed_matches_an_uninterrupted_run(tmp_path):
    from sphcloth.checkpoint import CheckpointError, read_checkpoint

    frames = 12
    scene = viscous_copy(tmp_path, "drops")
    base = ["run", scene, "--particles", "2048", "--device", "cpu", "--threads", "2", "--no-video"]
    base += ["--checkpoint-every", "1", "--export", "ply", "--no-progress", "--frames", frames]
    whole = tmp_path / "whole"
    assert_ran(sphcloth([*base, "--out", whole], cwd=tmp_path), whole, frames)
    reference = frame_files(whole)

    out = tmp_path / "killed"
    rng = random.Random(11)
    kills = 0
    for _ in range(8):
        has_checkpoint = (out / "checkpoints").is_dir() and any((out / "checkpoints").glob("checkpoint_*.npz"))
        argv = ["run", "--resume", out, "--no-video", "--no-progress"] if has_checkpoint else [*base, "--out", out]
        process = subprocess.Popen(
            [sys.executable, "-m", "sphcloth.cli", *map(str, argv)],
            cwd=tmp_path,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        if not has_checkpoint:
            # a loaded machine can take longer than the kill's delay to start (import, kernels, scene): kill only
            # after the first checkpoint, else every run dies before one and the resume has nothing (seen under CI
            # with four other runs on two cores)
            deadline = time.monotonic() + RUN_TIMEOUT_S
            while process.poll() is None and time.monotonic() < deadline:
                if (out / "checkpoints").is_dir() and any((out / "checkpoints").glob("checkpoint_*.npz")):
                    break
                time.sleep(0.05)
        time.sleep(rng.uniform(1.0, 4.0))
        if process.poll() is None:
            process.send_signal(signal.SIGKILL)
            kills += 1
        process.wait(RUN_TIMEOUT_S)
        # after a kill: every frame file loads whole, stats.json parses, every checkpoint verifies
        if (out / "stats.json").exists():
            stats = json.loads((out / "stats.json").read_text())
            assert len(stats["frames"]) <= frames
        for k, frame in frame_files(out).items():
            assert np.array_equal(frame["fluid_x"], reference[k]["fluid_x"]), f"frame {k} differs after a kill"
        for path in (out / "checkpoints").glob("*") if (out / "checkpoints").is_dir() else []:
            if path.name.startswith(".checkpoint_") and ".npz.tmp" in path.name:
                continue  # killed between write and rename: the temporary stays until the next run removes it
            assert path.name.startswith("checkpoint_") and path.suffix == ".npz", f"a partial file was left: {path}"
            try:
                read_checkpoint(path)
            except CheckpointError as e:
                pytest.fail(f"a checkpoint left by a kill does not load: {e}")
        if kills >= 3 and process.returncode == 0:
            break
    assert kills >= 3, "the runs finished before three kills; lengthen them"
    if process.returncode != 0:
        result = sphcloth(["run", "--resume", out, "--no-video", "--no-progress"], cwd=tmp_path)
        assert result.returncode == 0, result.stderr[-2000:]
    resumed = frame_files(out)
    assert sorted(resumed) == list(range(frames))
    assert not [p for p in out.rglob(".*") if ".tmp" in p.name], "a killed run's temporaries outlived the resume"
    for k in range(frames):
        for key in ("fluid_x", "fluid_v", "cloth_x", "cloth_v"):
            assert np.array_equal(resumed[k][key], reference[k][key]), f"frame {k} {key} not bit-identical"
    assert len(list((out / "ply").glob("fluid_*.ply"))) == frames


def test_a_killed_writers_temporaries_are_removed_by_the_next_run(tmp_path):
    """A kill between a file's write and its rename leaves ``.name.tmpPID``; the next run on that folder removes it
    (its writer is gone) and keeps one whose writer still runs (this test's own pid stands in for a live writer)."""
    from sphcloth.recorder import remove_stale_temporaries

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "run"
    base = ["run", viscous_copy(tmp_path, "pour"), "--particles", "2048", "--device", "cpu", "--no-video"]
    base += ["--checkpoint-every", "1", "--no-progress", "--frames", "2", "--out", out]
    assert_ran(sphcloth(base, cwd=tmp_path), out, 2)
    stale = [
        out / "checkpoints" / f".checkpoint_00001.npz.tmp{dead.pid}",
        out / "frames" / f".frame_00001.npz.tmp{dead.pid}",
        out / f".preview.tmp{dead.pid}.png",  # export._common.atomic_path keeps the suffix
    ]
    live = out / "frames" / f".frame_00002.npz.tmp{os.getpid()}"
    for path in [*stale, live]:
        path.write_bytes(b"half a file")
    user_file = out / ".notes.tmp"  # not ours: no pid
    user_file.write_text("kept")
    result = sphcloth(["run", "--resume", out, "--no-video", "--no-progress", "--frames", "3"], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert not [p for p in stale if p.exists()], "a dead writer's temporaries survived the resume"
    assert live.exists() and user_file.exists()
    assert remove_stale_temporaries(out) == []


def test_an_unstable_run_exits_3_in_one_line_and_keeps_its_frames(tmp_path):
    # drops under 8 times Earth's gravity on the paper's cloth (no bending, no strain limit): it validates (the fall
    # across the box stays below c) but the impact throws particles past the speed of sound (test_sweep measures it)
    import tomllib

    import tomli_w

    data = tomllib.loads((SCENES / "drops.toml").read_text())
    data["fluid"]["gravity"] = [0.0, 0.0, -78.0]
    data["cloth"][0].update(bend_stiffness=0.0, max_strain=1.0e9)
    scene = tmp_path / "drops-78.toml"
    scene.write_text(tomli_w.dumps(data))
    out = tmp_path / "run"
    result = sphcloth(
        ["run", scene, "--particles", "1024", "--frames", "5", "--device", "cpu", "--no-video", "--no-progress"]
        + ["--out", out],
        cwd=tmp_path,
        timeout=300,
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 3, result.stderr[-2000:]
    assert len(lines) == 1 and "simulation unstable" in lines[0] and "speed of sound" in lines[0], lines
    assert "Traceback" not in result.stderr
    stats = json.loads((out / "stats.json").read_text())
    assert 0 < len(stats["frames"]) < 5
    assert f"at step {stats['frames'][-1]['step'] + stats['substeps_per_frame']} " in lines[0], lines[0]
    assert len(list((out / "frames").glob("frame_*.npz"))) == len(stats["frames"])
