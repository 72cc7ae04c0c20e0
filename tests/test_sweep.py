"""Parameter sweeps on Ray (``sphcloth sweep``, ``sphcloth.sweep``), at 1,024 particles and 2-5 frames of ``drops``.

- A 4-variant sweep on a local Ray with 2 workers: 4 complete run folders, a 4-row table whose
  values are those of the folders' scenes and whose measures are those of the folders' stats and frames, a contact
  sheet of 2 x 2 tiles.
- A variant made unstable on purpose (gravity 8 times Earth's, which validates but drives the fluid past its speed of
  sound on the sheet): recorded as unstable at the step where its run stopped; the other three complete.
- A worker killed mid-task (``os._exit`` after the first frame, the test hook of ``sweeps.worker``): Ray retries the
  task and the variant completes; a variant whose worker always dies is tried 1 + retries times, then recorded failed.
- Ctrl-C (SIGINT to the process group, as a terminal sends it) stops the sweep with exit 130 and keeps what finished;
  the same command again runs only the rest and leaves the finished folders' files untouched.
- Bad keys, bad values, an empty product: exit 2 with one line naming the variant, key and value, before anything runs.
The API tests share one local Ray (2 CPUs); each command-line test starts its own, as a user's command does.
"""

from __future__ import annotations

import glob
import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from helpers import in_ci_tier, require_module, require_offscreen_gl

require_module("ray", "pip install -e .[sweep]")
import pandas as pd  # noqa: E402

from sphcloth.sweeps import SweepError, parse_vary, plan  # noqa: E402
from sphcloth.sweeps.worker import TEST_DIE_ENV  # noqa: E402

SMALL = ["--particles", "1024", "--device", "cpu", "--no-progress"]
TIMEOUT_S = 240  # a 4-variant sweep takes 10-15 s here; a hang was forever
RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0"}


def sphcloth(args, *, cwd, timeout=TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sphcloth.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **RAY_ENV},
    )


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the API tests of this module: 2 CPUs, so 2 variants at once."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=128 << 20, log_to_driver=False)
    yield ray
    ray.shutdown()


def run_folder_files(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in sorted(folder.rglob("*")) if p.is_file()}


@in_ci_tier
def test_ctrl_c_keeps_what_finished_and_a_rerun_runs_only_the_rest(tmp_path):
    out = tmp_path / "sweep"
    command = ["sweep", "drops", "--vary", "fluid.viscosity=1.5,2,3", "--frames", 2, "--workers", 2, "--out", out]
    # Python leaves SIGINT ignored in a process that inherits it ignored (a test run started with & by a non-interactive
    # shell: seen, the sweep never saw the interrupt and finished all three, exit 0): the child sets Ctrl-C's usual
    # handler itself before it runs the command line, as a terminal's process has it
    bootstrap = (
        "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "sys.argv[0] = 'sphcloth'; runpy.run_module('sphcloth.cli', run_name='__main__')"
    )
    process = subprocess.Popen(
        [sys.executable, "-c", bootstrap, *map(str, command), *SMALL],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **RAY_ENV},
        start_new_session=True,
    )
    deadline = time.monotonic() + TIMEOUT_S
    while not glob.glob(str(out / "runs" / "*" / "result.json")):
        assert process.poll() is None and time.monotonic() < deadline, process.communicate()
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends: the whole foreground group
    _, stderr = process.communicate(timeout=TIMEOUT_S)
    assert process.returncode == 130, stderr[-3000:]
    assert "interrupted" in stderr
    df = pd.read_parquet(out / "sweep.parquet")
    finished = df[df["status"] == "ok"]
    # 2 workers, 3 equal variants: the interrupt came while the third ran
    assert 1 <= len(finished) < 3 and set(df["status"]) <= {"ok", "not run"}
    # the table is written after the shutdown that ends the tasks, so it lists every folder finished by then
    on_disk = {p.parent.name for p in (out / "runs").glob("*/result.json")}
    assert on_disk == set(finished["id"]), (on_disk, list(finished["id"]))
    before = {v: run_folder_files(out / "runs" / v) for v in on_disk}

    result = sphcloth([*command, *SMALL], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"3 variants ({len(on_disk)} already finished): 3 ok" in result.stdout
    for variant_id, files in before.items():
        assert run_folder_files(out / "runs" / variant_id) == files  # not run again: same files, same times
    df = pd.read_parquet(out / "sweep.parquet")
    assert list(df["status"]) == ["ok"] * 3 and list(df["frames_written"]) == [2] * 3
    assert (out / "sweep.png").is_file() and (out / "sweep.csv").is_file()


@pytest.mark.parametrize(
    "args, words",
    [
        (["--vary", "fluid.viscosty=1,2"], "variant 0 (fluid.viscosty=1): unknown key 'fluid.viscosty'"),
        (["--vary", "fluid.viscosity=1.5,3,-1"], "variant 2 (fluid.viscosity=-1): fluid.viscosity: "),
        (["--vary", "cloth.0.damping=1", "--vary", "fluid.viscosity="], "fluid.viscosity: no values, so the product"),
        (["--vary", "cloth.1.damping=1,2"], "variant 0 (cloth.1.damping=1): cloth.1: cloth has 1 entries"),
        (["--vary", "fluid.spheres.0.velocity=[0,0,-1],[0,0,-50]"], "variant 1 (fluid.spheres.0.velocity=[0,0,-50]): "),
        (["--vary", "fluid.viscosity=1.5,3", "--address", "127.0.0.1:1"], "--address: nothing answers at 127.0.0.1:1"),
    ],
)
def test_bad_keys_values_and_an_empty_product_exit_2_before_anything_runs(tmp_path, args, words):
    out = tmp_path / "sweep"
    result = sphcloth(["sweep", "drops", *args, "--frames", 2, "--out", out, *SMALL], cwd=tmp_path, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sphcloth sweep: ") and words in lines[0], result.stderr
    assert not out.exists()  # nothing ran, nothing was written


def test_a_sweep_file_is_the_base_scene_plus_a_sweep_table(tmp_path):
    from sphcloth.scene import shipped_scenes

    path = tmp_path / "sweep.toml"
    table = '\n[sweep]\n"fluid.viscosity" = [1.5, 3.0]\ncloth.0.damping = [1, 4]\nseeds = 2\n'
    path.write_text(shipped_scenes()["drops"].read_text() + table)
    variants, keys, frames = plan(path, {"cloth.0.areal_density": [4.0, 5.0]}, frames=3, particles=1024)
    assert keys == ["fluid.viscosity", "cloth.0.damping", "cloth.0.areal_density", "simulation.seed"]
    assert len(variants) == 2 * 2 * 2 * 2 and len({v.id for v in variants}) == len(variants)
    last = variants[-1]
    assert last.params == {
        "fluid.viscosity": 3.0,
        "cloth.0.damping": 4.0,
        "cloth.0.areal_density": 5.0,
        "simulation.seed": 1,
    }
    assert last.scene.cloth[0].damping == 4.0 and last.scene.simulation.seed == 1 and last.data["fluid"]["viscosity"]
    # the same variant, the same folder: ids depend on the variant, not on its place in the product
    again, _, _ = plan(path, {"cloth.0.areal_density": [5.0]}, frames=3, particles=1024)
    assert again[-1].id == last.id
    with pytest.raises(SweepError, match="varies it already"):
        plan(path, {"fluid.viscosity": [2.0]}, frames=3)
    with pytest.raises(SweepError, match="seeds = 2 already"):
        plan(path, {}, seeds=3, frames=3)


def test_values_on_the_command_line_are_toml_values_or_bare_words():
    assert parse_vary("fluid.viscosity=1.5, 3") == ("fluid.viscosity", [1.5, 3])
    assert parse_vary("fluid.spheres.1.velocity=[0,0,-1],[0, 0.5, -2]") == (
        "fluid.spheres.1.velocity",
        [[0, 0, -1], [0, 0.5, -2]],
    )
    assert parse_vary("simulation.coupling=exact,harada2007") == ("simulation.coupling", ["exact", "harada2007"])
    assert parse_vary('name="a,b",c') == ("name", ["a,b", "c"])
    assert parse_vary("fluid.viscosity=") == ("fluid.viscosity", [])
    for bad in ("fluid.viscosity", "=1,2", "fluid.viscosity=1,,2", "fluid.viscosity=[1,"):
        with pytest.raises(SweepError):
            parse_vary(bad)


@in_ci_tier
def test_a_four_variant_sweep_writes_four_run_folders_the_table_and_the_contact_sheet(tmp_path, local_ray):
    require_offscreen_gl()
    import sphcloth

    out = tmp_path / "sweep"
    vary = {"fluid.viscosity": [1.5, 3], "cloth.0.stretch_stiffness": [2000, 4000]}
    returned = sphcloth.sweep("drops", vary=vary, frames=2, particles=1024, device="cpu", out=out)
    df = pd.read_parquet(out / "sweep.parquet")
    assert len(df) == 4 and list(df["status"]) == ["ok"] * 4
    assert list(returned["id"]) == list(df["id"]) and np.allclose(returned["final_sag"], df["final_sag"])
    csv = pd.read_csv(out / "sweep.csv")
    assert list(csv["id"]) == list(df["id"]) and np.allclose(csv["final_sag"], df["final_sag"])
    # the product in order, the last key fastest
    assert list(zip(df["fluid.viscosity"], df["cloth.0.stretch_stiffness"], strict=True)) == [
        (1.5, 2000.0),
        (1.5, 4000.0),
        (3.0, 2000.0),
        (3.0, 4000.0),
    ]
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(df["id"])
    for row in df.to_dict("records"):
        folder = out / row["folder"]
        scene = tomllib.loads((folder / "scene.toml").read_text())
        assert scene["fluid"]["viscosity"] == row["fluid.viscosity"]
        assert scene["cloth"][0]["stretch_stiffness"] == row["cloth.0.stretch_stiffness"]
        assert json.loads((folder / "variant.json").read_text())["params"]["fluid.viscosity"] == row["fluid.viscosity"]
        # the folder is a complete run: what `sphcloth run` writes
        stats = json.loads((folder / "stats.json").read_text())
        assert stats["frames_written"] == 2 == row["frames_written"]
        assert sorted(p.name for p in (folder / "frames").iterdir()) == ["frame_00000.npz", "frame_00001.npz"]
        assert (folder / "preview.png").stat().st_size > 0 and (folder / "preview.mp4").stat().st_size > 0
        # the measures are the folder's: stats.json, and the sag from the last frame against the sheet's start at
        # z = 0.65 m (drops.toml: a flat sheet, pinned corners, so the sag is how far its lowest vertex hangs below)
        assert row["steps"] == stats["frames"][-1]["step"]
        assert row["max_speed"] == pytest.approx(max(f["max_speed"] for f in stats["frames"]), rel=1e-12)
        assert row["leaks"] == sum(f["leak_count"] for f in stats["frames"])
        with np.load(folder / "frames" / "frame_00001.npz") as f:
            lowest = float(f["cloth_x"][:, 2].min())
            assert np.all(f["cloth_x"][f["cloth_pinned"], 2] == np.float32(0.65))
        # float32 positions at 0.65 m: 6e-8 m resolution
        assert row["final_sag"] == pytest.approx(0.65 - lowest, abs=1e-6) and row["final_sag"] > 0

    from PIL import Image

    with Image.open(out / "sweep.png") as sheet:
        # 2 x 2 tiles of 320 px, 8 px apart (sweeps.table.contact_sheet)
        assert sheet.size[0] == 2 * (320 + 8) + 8
        pixels = np.asarray(sheet.convert("RGB"))
    assert pixels.std() > 10  # pictures, not a blank sheet


@in_ci_tier
def test_an_unstable_variant_is_recorded_with_its_step_and_the_others_complete(tmp_path, local_ray):
    import sphcloth

    gravities = [[0.0, 0.0, -9.81], [0.0, 0.0, -20.0], [0.0, 0.0, -40.0], [0.0, 0.0, -78.0]]
    # g = 78 m/s^2 validates (fluid falling the 1.4 m box reaches 14.8 m/s < c = 15 m/s) but the balls hit the sheet
    # at about 5 m/s in frame 4 and the pressure throws particles past c (measured: 22 m/s), on the paper's cloth (no
    # bending, a strain limit never reached): the shipped fabric sheet holds the balls without that
    vary = {"fluid.gravity": gravities, "cloth.0.bend_stiffness": [0.0], "cloth.0.max_strain": [1.0e9]}
    df = sphcloth.sweep("drops", vary=vary, frames=5, particles=1024, device="cpu", out=tmp_path)
    assert list(df["status"]) == ["ok", "ok", "ok", "unstable"]
    assert list(df["frames_written"][:3]) == [5, 5, 5]
    bad = df.iloc[3]
    assert list(bad["fluid.gravity"]) == [0.0, 0.0, -78.0]
    stats = json.loads((tmp_path / bad["folder"] / "stats.json").read_text())
    # it stopped in the frame after the last one written: at the step the check ran, named in the message
    assert 0 < bad["frames_written"] < 5
    assert bad["unstable_step"] == stats["frames"][-1]["step"] + stats["substeps_per_frame"]
    assert f"at step {bad['unstable_step']}" in bad["message"] and "speed of sound" in bad["message"]
    assert json.loads((tmp_path / bad["folder"] / "result.json").read_text())["row"]["status"] == "unstable"


@in_ci_tier
def test_a_worker_killed_mid_task_is_retried_and_one_that_always_dies_is_recorded_failed(
    tmp_path, local_ray, monkeypatch
):
    import sphcloth

    once, always = tmp_path / "attempts-1.log", tmp_path / "attempts-2.log"
    monkeypatch.setenv(TEST_DIE_ENV, json.dumps({"1": [str(once), 1], "2": [str(always), 99]}))
    retries = 1
    df = sphcloth.sweep(
        "drops",
        vary={"fluid.viscosity": [1.5, 2.0, 3.0]},
        frames=2,
        particles=1024,
        device="cpu",
        retries=retries,
        out=tmp_path / "sweep",
    )
    assert list(df["status"]) == ["ok", "ok", "failed"]
    # variant 1: its first worker died after writing frame 0; the retry ran it from the start, to the end
    assert len(once.read_text().splitlines()) == 2
    assert df.iloc[1]["frames_written"] == 2
    assert len(list((tmp_path / "sweep" / df.iloc[1]["folder"] / "frames").iterdir())) == 2
    # variant 2: tried 1 + retries times, no more
    assert len(always.read_text().splitlines()) == 1 + retries
    assert "failed after" in df.iloc[2]["message"]
