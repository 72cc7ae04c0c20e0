"""Checkpoints (issue 6): a run killed after a checkpoint and resumed gives the frames of an uninterrupted run.

Regression tier, CPU: the ``two-sheets`` scene (an emitter, so the active count and the emitter counter carry state;
the stream reaches the upper sheet at frame 5, so the resumed frames have fluid-cloth contact and the kept cloth
sides matter) runs uninterrupted in this process; the same run in a subprocess with ``--checkpoint-every 3`` is
killed (SIGKILL) once checkpoint 6 is on disk, the frames after it are deleted, and ``sphcloth run --resume`` in
another subprocess must write frames bit-identical to the uninterrupted ones. Corrupt, foreign and missing
checkpoints exit with code 2.
"""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import in_ci_tier

from sphcloth import cli
from sphcloth.checkpoint import CheckpointError, latest_checkpoint, read_checkpoint
from sphcloth.run import run_scene
from sphcloth.scene import load_scene

SCENE = "two-sheets"
FRAMES = 8
PARTICLES = 2048
EVERY = 3
KILL_AFTER = 6


def sphcloth(*args, **kwargs):
    command = [sys.executable, "-m", "sphcloth.cli", *args, "--no-progress"]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def frame_files(out: Path) -> list[Path]:
    return sorted((out / "frames").glob("frame_*.npz"))


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("straight")
    run_scene(load_scene(SCENE), out, frames=FRAMES, particles=PARTICLES)
    return out


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A run killed with SIGKILL mid-frame after its first checkpoint; its frames after the checkpoint removed."""
    out = tmp_path_factory.mktemp("killed")
    # many more frames than needed, so the process is surely still running when it is killed
    args = ["run", SCENE, "--particles", str(PARTICLES), "--frames", "40", "--out", str(out)]
    proc = sphcloth(*args, "--checkpoint-every", str(EVERY), "--export", "usd,vtk")
    deadline = time.monotonic() + 120
    while not (out / "checkpoints" / f"checkpoint_{KILL_AFTER:05d}.npz").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint within 120 s"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    checkpoint = latest_checkpoint(out)
    done = int(checkpoint.stem.split("_")[1])
    assert done == KILL_AFTER
    for f in frame_files(out)[done:]:
        f.unlink()
    # what a write killed before its rename leaves: a temporary name that resume must never pick
    (out / "checkpoints" / f".checkpoint_{done + EVERY:05d}.npz.tmp999").write_bytes(b"half a file")
    return out, done


@pytest.fixture(scope="module")
def resumed(tmp_path_factory, killed):
    src, done = killed
    out = tmp_path_factory.mktemp("resumed") / "run"
    shutil.copytree(src, out)
    proc = sphcloth("run", "--resume", str(out), "--frames", str(FRAMES))
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    return out, done


@in_ci_tier
def test_resume_after_kill_is_bit_identical(straight, resumed):
    out, done = resumed
    expected, got = frame_files(straight), frame_files(out)
    assert [p.name for p in got] == [p.name for p in expected] and len(got) == FRAMES
    for a_path, b_path in zip(expected, got, strict=True):
        a, b = np.load(a_path), np.load(b_path)
        assert a.files == b.files
        for key in a.files:
            assert a[key].dtype == b[key].dtype, (b_path.name, key)
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{b_path.name}: {key}")
    counts = [len(np.load(p)["fluid_x"]) for p in expected]
    assert counts[done] > counts[done - 1], "the emitter must still be running across the checkpoint"
    straight_stats = json.loads((straight / "stats.json").read_text())["frames"]
    assert all(f["near_cloth_count"] > 0 for f in straight_stats[done:]), "the resumed frames must have contact"
    stats = json.loads((out / "stats.json").read_text())
    assert stats["resumed_from_frame"] == done
    kept = sorted(p.name for p in (out / "checkpoints").glob("checkpoint_*.npz"))
    assert kept == ["checkpoint_00003.npz", "checkpoint_00006.npz"], "the newest two are kept"
    assert [f["frame"] for f in stats["frames"]] == list(range(FRAMES))
    assert [f["step"] for f in stats["frames"]] == [
        f["step"] for f in json.loads((straight / "stats.json").read_text())["frames"]
    ]


@in_ci_tier
def test_resumed_exports_cover_every_frame(straight, resumed):
    from pxr import Usd, UsdGeom

    out, _ = resumed
    stage = Usd.Stage.Open(str(out / "sphcloth.usdc"))
    fluid = UsdGeom.Points(stage.GetPrimAtPath("/World/Fluid"))
    assert fluid.GetPointsAttr().GetTimeSamples() == list(range(FRAMES))
    assert stage.GetEndTimeCode() == FRAMES - 1
    for i, path in enumerate(frame_files(straight)):
        np.testing.assert_array_equal(np.asarray(fluid.GetPointsAttr().Get(i)), np.load(path)["fluid_x"])
    pvd = (out / "vtk" / "fluid.pvd").read_text()
    assert all(f"fluid_{i:05d}.vtu" in pvd for i in range(FRAMES)) and f"fluid_{FRAMES:05d}.vtu" not in pvd


def test_checkpoint_holds_both_states_and_counters(killed):
    out, done = killed
    c = read_checkpoint(out)
    assert c.meta["frames_done"] == done and c.meta["step_count"] == c.arrays["step_index"][0]
    assert {"state0_fluid_x", "state1_fluid_x", "state0_cloth_v", "state1_fluid_cloth_side"} <= set(c.arrays)
    assert c.arrays["emitter0_emitted"][0] > 0
    assert c.meta["fingerprint"]["scene"] == SCENE and c.meta["fingerprint"]["device_kind"] == "cpu"
    assert len(c.meta["stats"]["frames"]) == done
    assert c.path.name == f"checkpoint_{done:05d}.npz", "the temporary file of a killed write is never picked"


def resume_in_process(out: Path, capsys, *extra) -> tuple[int, str]:
    code = cli.main(["run", "--resume", str(out), "--no-progress", *extra])
    return code, capsys.readouterr().err.strip()


def copy_run(killed, tmp_path) -> tuple[Path, Path]:
    src, _ = killed
    out = tmp_path / "run"
    shutil.copytree(src, out)
    return out, latest_checkpoint(out)


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_corrupt_checkpoint_is_refused(killed, tmp_path, capsys, damage):
    out, path = copy_run(killed, tmp_path)
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    else:
        data[len(data) // 3] ^= 0xFF
    path.write_bytes(bytes(data))
    code, err = resume_in_process(out, capsys)
    assert code == 2
    assert len(err.splitlines()) == 1 and "corrupt" in err and path.name in err


def rewrite_meta(path: Path, change):
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(arrays["meta"].tobytes())
    change(meta)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(path, **arrays)


@pytest.mark.parametrize(
    "field, value",
    [("sphcloth_version", "0.0.0-other"), ("device_kind", "cuda"), ("fluid_particle_capacity", 12345)],
)
def test_checkpoint_of_another_version_or_device_is_refused(killed, tmp_path, capsys, field, value):
    out, path = copy_run(killed, tmp_path)
    rewrite_meta(path, lambda m: m["fingerprint"].update({field: value}))
    code, err = resume_in_process(out, capsys)
    assert code == 2
    assert len(err.splitlines()) == 1 and field in err and repr(value) in err


def test_checkpoint_of_another_scene_is_refused(killed, tmp_path, capsys):
    out, path = copy_run(killed, tmp_path)
    code, err = resume_in_process(out, capsys, "drops")
    assert code == 2 and len(err.splitlines()) == 1 and "'drops'" in err
    # the scene the checkpoint names changed under it (another scene hash)
    rewrite_meta(path, lambda m: m["fingerprint"].update(scene_sha256="0" * 64))
    code, err = resume_in_process(out, capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "scene_sha256" in err


def test_missing_checkpoint_is_refused(tmp_path, capsys):
    code, err = resume_in_process(tmp_path, capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "no checkpoint" in err
    with pytest.raises(CheckpointError):
        latest_checkpoint(tmp_path)
