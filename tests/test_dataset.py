"""Sweeps written as training data for learned simulators (``--dataset``, ``sphcloth.sweeps.dataset``).

One sweep shared by the module: ``drops`` at 1,024 particles (1,064 built) on a 17 x 17 sheet, 120 frames a second,
5 frames, fluid.viscosity 2 and 3 times seeds 0 and 1 (4 trajectories), split 0.5, 0.25, 0.25 (2, 1, 1), on a local
Ray of 2 CPUs.

- The LagrangeBench files read back with the reads of ``lagrangebench.data.H5Dataset`` (its ``__init__``,
  ``get_window`` and ``get_trajectory``: top-level keys as trajectories, ``00000/position``'s first axis as the
  sequence length, windows of ``input_seq_length + 1`` frames transposed to [N, t, dim], ``particle_type``, the
  metadata keys its case setup reads); the statistics recomputed from the training positions as LagrangeBench's
  ``gen_dataset.compute_statistics_h5`` computes them.
- The GNS files read back by numpy alone (``np.load(..., allow_pickle=True)``, as ``gns.data_loader.load_npz_data``)
  and compared entry by entry with the frames.
- Every trajectory's positions equal the run folder's frames, array for array.
- A sweep interrupted (two variants finished, one killed mid-run, one not started) and resumed gives the same bytes
  in every dataset file as the uninterrupted one.
- Emitters and absorbing cloth are refused before anything runs, in one line naming the fix.
"""

from __future__ import annotations

import bisect
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray")
h5py = pytest.importorskip("h5py")

from sphcloth.sweeps import SweepError  # noqa: E402
from sphcloth.sweeps.dataset import (  # noqa: E402
    DatasetError,
    TrajectoryRecorder,
    assign_splits,
    parse_split,
    split_counts,
)
from sphcloth.sweeps.worker import TEST_DIE_ENV  # noqa: E402

VARY = {"fluid.viscosity": [2.0, 3.0], "simulation.frame_rate": [120.0], "cloth.0.resolution": [[17, 17]]}
SWEEP = {"vary": VARY, "seeds": 2, "frames": 5, "particles": 1024, "device": "cpu", "split": "0.5,0.25,0.25"}
SPLITS = ("train", "valid", "test")
LB_KEYS = (
    "case",
    "solver",
    "dim",
    "dx",
    "dt",
    "t_end",
    "viscosity",
    "sequence_length_train",
    "sequence_length_test",
    "num_trajs_train",
    "num_trajs_test",
    "num_particles_max",
    "periodic_boundary_conditions",
    "bounds",
    "default_connectivity_radius",
    "vel_mean",
    "vel_std",
    "acc_mean",
    "acc_std",
)


@pytest.fixture(scope="module")
def local_ray():
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=128 << 20, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def lb_sweep(tmp_path_factory, local_ray):
    import sphcloth

    out = tmp_path_factory.mktemp("lagrangebench")
    df = sphcloth.sweep("drops", **SWEEP, out=out, dataset="lagrangebench")
    assert list(df["status"]) == ["ok"] * 4
    return out


def frame_positions(folder: Path, t: int) -> tuple[np.ndarray, np.ndarray]:
    with np.load(folder / "frames" / f"frame_{t:05d}.npz") as f:
        return np.concatenate([f["fluid_x"], f["cloth_x"]]), f["cloth_pinned"]


def lagrangebench_stats(path: Path) -> dict:
    """LagrangeBench's two loops over a split file's fluid particles (type 0), velocities and accelerations as
    differences of positions, here on the training file alone."""
    vels, accs, vels_sq, accs_sq = [], [], [], []
    with h5py.File(path, "r") as f:
        trajectories = [v["position"][:][:, v["particle_type"][:] == 0].astype(np.float64) for v in f.values()]
    for r in trajectories:
        vel = r[1:] - r[:-1]
        vels.append(vel.mean((0, 1)))
        accs.append((vel[1:] - vel[:-1]).mean((0, 1)))
    vel_mean, acc_mean = np.stack(vels).mean(0), np.stack(accs).mean(0)
    for r in trajectories:
        vel = r[1:] - r[:-1]
        vels_sq.append(np.square(vel - vel_mean).mean((0, 1)))
        accs_sq.append(np.square(vel[1:] - vel[:-1] - acc_mean).mean((0, 1)))
    vel_std, acc_std = np.stack(vels_sq).mean(0) ** 0.5, np.stack(accs_sq).mean(0) ** 0.5
    return {
        "vel_mean": vel_mean,
        "acc_mean": acc_mean,
        "vel_std": np.where(vel_std < 1e-7, 1, vel_std),
        "acc_std": np.where(acc_std < 1e-7, 1, acc_std),
    }


def test_lagrangebench_files_read_as_its_h5dataset_reads_them(lb_sweep):
    with open(lb_sweep / "metadata.json") as f:
        metadata = json.loads(f.read())
    for key in LB_KEYS:
        assert key in metadata, key
    assert metadata["dim"] == 3 and metadata["periodic_boundary_conditions"] == [False, False, False]
    assert metadata["bounds"] == [[-0.8, 0.8], [-0.8, 0.8], [0.0, 1.4]]  # drops.toml's domain
    assert metadata["dt"] * metadata["write_every"] == pytest.approx(1 / 120, rel=0.01)  # whole steps per frame
    assert (metadata["num_trajs_train"], metadata["num_trajs_valid"], metadata["num_trajs_test"]) == (2, 1, 1)
    assert metadata["particle_types"] == {"fluid": 0, "cloth": 4, "cloth_pinned": 1, "collider": 2}
    assert metadata["git_commit"] is None or len(metadata["git_commit"]) == 40
    assert metadata["scene"] == "drops" and metadata["sphcloth_version"]
    input_seq_length = 2  # >= 2 for one past velocity; windows of input_seq_length + 1 = 3 frames
    for split in SPLITS:
        with h5py.File(lb_sweep / f"{split}.h5", "r") as f:
            traj_keys = list(f.keys())
            sequence_length = f["00000/position"].shape[0]
        assert traj_keys == [f"{k:05d}" for k in range(len(traj_keys))]
        assert sequence_length == 5 == metadata["sequence_length_train"] + 1 == metadata["sequence_length_test"] + 1
        if split == "train":
            subseq_length = input_seq_length + 1  # extra_seq_length 0: no pushforward
            samples_per_traj = sequence_length - subseq_length + 1
            cumulative = np.cumsum([samples_per_traj] * len(traj_keys)).tolist()
            windows = []
            for idx in range(sum([samples_per_traj] * len(traj_keys))):
                traj_idx = bisect.bisect(cumulative, idx)
                el_idx = idx - cumulative[traj_idx - 1] if traj_idx != 0 else idx
                with h5py.File(lb_sweep / f"{split}.h5", "r") as db:
                    traj = db[f"{traj_keys[traj_idx]}"]
                    window = traj["position"][el_idx : el_idx + subseq_length].transpose((1, 0, 2))
                    particle_type = traj["particle_type"][:]
                windows.append((traj_idx, el_idx, window, particle_type))
            assert len(windows) == 2 * 3
            expected_length = subseq_length
        else:
            extra_seq_length = 1
            subseq_length = input_seq_length + extra_seq_length
            n_splits = sequence_length // subseq_length
            windows = []
            for idx in range(n_splits * len(traj_keys)):
                traj_idx = idx // n_splits if n_splits > 1 else idx
                slice_from = (idx % n_splits) * subseq_length if n_splits > 1 else 0
                slice_to = slice_from + subseq_length if n_splits > 1 else sequence_length
                with h5py.File(lb_sweep / f"{split}.h5", "r") as db:
                    traj = db[f"{traj_keys[traj_idx]}"]
                    window = traj["position"][slice_from:slice_to].transpose((1, 0, 2))
                    particle_type = traj["particle_type"][:]
                windows.append((traj_idx, slice_from, window, particle_type))
            expected_length = subseq_length if n_splits > 1 else sequence_length  # 5 // 3: one whole trajectory
        for _, _, window, particle_type in windows:
            n = window.shape[0]
            assert window.dtype == np.float32 and window.shape[1:] == (expected_length, 3)
            assert particle_type.shape == (n,) and np.issubdtype(particle_type.dtype, np.integer)
            assert n <= metadata["num_particles_max"]
            # 1,064 fluid particles, a 17 x 17 sheet pinned at its 4 corners
            assert [int((particle_type == t).sum()) for t in (0, 1, 4)] == [1064, 4, 285]
            assert np.isfinite(window).all()
        with h5py.File(lb_sweep / f"{split}.h5", "r") as f:
            for group in f.values():
                assert group["position"].compression == "gzip"
                tri = group["cloth_tri"][:]
                assert tri.shape == (2 * 16 * 16, 3) and tri.min() == 1064 and tri.max() == 1064 + 17 * 17 - 1
                assert json.loads(group["params"][()])["simulation.frame_rate"] == 120.0
    stats = lagrangebench_stats(lb_sweep / "train.h5")
    for key, value in stats.items():
        assert np.allclose(metadata[key], value, rtol=1e-6, atol=1e-12), (key, metadata[key], value)
    assert metadata["vel_mean"][2] < 0 and metadata["acc_mean"][2] < 0  # falling, faster and faster


def test_positions_equal_the_run_folders_frames(lb_sweep):
    metadata = json.loads((lb_sweep / "metadata.json").read_text())
    splits = {}
    for record in metadata["trajectories"]:
        assert record["status"] == "ok"
        splits.setdefault(record["split"], []).append(record["name"])
        folder = lb_sweep / "runs" / record["id"]
        assert json.loads((folder / "variant.json").read_text())["params"] == record["params"]
        with h5py.File(lb_sweep / f"{record['split']}.h5", "r") as f:
            position = f[record["name"]]["position"][:]
            particle_type = f[record["name"]]["particle_type"][:]
        for t in range(5):
            expected, pinned = frame_positions(folder, t)
            assert np.array_equal(position[t], expected)
        assert np.array_equal(particle_type[1064:] == 1, pinned)
    # whole trajectories, each once, numbered in variant order within its split
    assert {s: sorted(n) for s, n in splits.items()} == {
        "train": ["00000", "00001"],
        "valid": ["00000"],
        "test": ["00000"],
    }


def test_the_gns_layout_read_by_numpy_alone_matches_the_frames(lb_sweep, tmp_path):
    import sphcloth

    out = tmp_path / "gns"
    shutil.copytree(lb_sweep / "runs", out / "runs")
    # two folders as a sweep without --dataset leaves them: the driver builds their trajectories from the frames
    lb_metadata = json.loads((lb_sweep / "metadata.json").read_text())
    for record in lb_metadata["trajectories"][:2]:
        (out / "runs" / record["id"] / "trajectory.h5").unlink()
    df = sphcloth.sweep("drops", **SWEEP, out=out, dataset="gns")  # every variant finished: only the files
    assert [p.name for p in df.attrs["dataset_files"]][-1] == "metadata.json"
    metadata = json.loads((out / "metadata.json").read_text())
    for key in ("bounds", "sequence_length", "default_connectivity_radius", "dim", "dt"):
        assert key in metadata, key
    assert metadata["sequence_length"] == 4 and metadata["dim"] == 3 and "train" not in metadata
    for key in ("vel_mean", "vel_std", "acc_mean", "acc_std", "bounds", "dt", "default_connectivity_radius"):
        assert metadata[key] == lb_metadata[key], key  # the same trajectories, the same splits
    assert metadata["particle_types"] == {"fluid": 0, "cloth": 4, "cloth_pinned": 3, "collider": 3}
    by_split = {}
    for record in metadata["trajectories"]:
        by_split.setdefault(record["split"], {})[int(record["name"])] = record
    for split in SPLITS:
        with np.load(out / f"{split}.npz", allow_pickle=True) as data, np.load(out / f"{split}_cloth_tri.npz") as tri:
            assert sorted(data.files) == sorted(tri.files) == [f"simulation_trajectory_{k}" for k in by_split[split]]
            for k, record in by_split[split].items():
                entry = data[f"simulation_trajectory_{k}"]
                assert len(entry) == 2  # (positions, particle types): no material property
                positions, particle_type = entry
                assert positions.dtype == np.float32 and positions.shape == (5, 1064 + 289, 3)
                assert particle_type.shape == (1064 + 289,)
                folder = out / "runs" / record["id"]
                for t in range(5):
                    expected, pinned = frame_positions(folder, t)
                    assert np.array_equal(positions[t], expected)
                assert np.array_equal(particle_type, np.concatenate([np.zeros(1064), np.where(pinned, 3, 4)]))
                with np.load(folder / "frames" / "frame_00000.npz") as f:
                    assert np.array_equal(tri[f"simulation_trajectory_{k}"], f["cloth_tri"] + 1064)
                # gns.data_loader.SamplesDataset: inputs of 3 frames, the next one the label
                window = np.transpose(positions[0:3], (1, 0, 2))
                assert window.shape == (1353, 3, 3) and np.array_equal(positions[3], frame_positions(folder, 3)[0])


def test_an_interrupted_and_resumed_sweep_writes_the_same_files(lb_sweep, tmp_path, monkeypatch):
    import sphcloth

    out = tmp_path / "resumed"
    records = json.loads((lb_sweep / "metadata.json").read_text())["trajectories"]
    # the state a Ctrl-C leaves: two variants finished, one killed mid-run (some frames, a partial trajectory file,
    # no result.json), one not started, and no dataset files
    for record in records[:3]:
        shutil.copytree(lb_sweep / "runs" / record["id"], out / "runs" / record["id"])
    killed = out / "runs" / records[2]["id"]
    (killed / "result.json").unlink()
    os.replace(killed / "trajectory.h5", killed / "trajectory.h5.part")
    for t in (3, 4):
        (killed / "frames" / f"frame_{t:05d}.npz").unlink()
    # and the resumed one loses a worker once more on the last variant: Ray retries it
    log = tmp_path / "attempts.log"
    monkeypatch.setenv(TEST_DIE_ENV, json.dumps({"3": [str(log), 1]}))
    before = {r["id"]: (out / "runs" / r["id"] / "trajectory.h5").stat().st_mtime_ns for r in records[:2]}
    df = sphcloth.sweep("drops", **SWEEP, out=out, dataset="lagrangebench")
    assert list(df["status"]) == ["ok"] * 4 and len(log.read_text().splitlines()) == 2
    for variant_id, mtime in before.items():
        assert (out / "runs" / variant_id / "trajectory.h5").stat().st_mtime_ns == mtime  # not run again
    assert not list(out.glob("runs/*/trajectory.h5.part"))
    for name in ("train.h5", "valid.h5", "test.h5", "metadata.json"):
        assert (out / name).read_bytes() == (lb_sweep / name).read_bytes(), name


@pytest.mark.skipif(
    not os.environ.get("SPHCLOTH_LAGRANGEBENCH_PYTHON"),
    reason="set SPHCLOTH_LAGRANGEBENCH_PYTHON to a Python with lagrangebench installed (it pins old jax and torch)",
)
def test_lagrangebench_itself_loads_the_dataset(lb_sweep):
    code = (
        "import sys; from lagrangebench.data import H5Dataset\n"
        "train = H5Dataset('train', sys.argv[1], name='drops', input_seq_length=2)\n"
        "valid = H5Dataset('valid', sys.argv[1], name='drops', input_seq_length=2, extra_seq_length=1)\n"
        "x, t = train[0]; y, u = valid[0]\n"
        "print(len(train), x.shape, t.shape, len(valid), y.shape)\n"
    )
    result = subprocess.run(
        [os.environ["SPHCLOTH_LAGRANGEBENCH_PYTHON"], "-c", code, str(lb_sweep)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.split()[:1] == ["6"] and "(1353, 3, 3)" in result.stdout


def test_splits_are_whole_trajectories_reproducible_from_the_seed():
    assert parse_split("0.8,0.1,0.1") == pytest.approx((0.8, 0.1, 0.1))
    assert parse_split([8, 1, 1]) == pytest.approx((0.8, 0.1, 0.1))
    for bad in ("0.8,0.2", "a,b,c", "0,0,0", "1,-1,1"):
        with pytest.raises(SweepError, match="--split"):
            parse_split(bad)
    assert split_counts(10, (0.8, 0.1, 0.1)) == [8, 1, 1]
    assert split_counts(3, (0.8, 0.1, 0.1)) == [1, 1, 1]  # one of each where a share asks for it
    assert split_counts(100, (1.0, 0.0, 0.0)) == [100, 0, 0]
    assert split_counts(7, (0.5, 0.25, 0.25)) == [3, 2, 2]
    a = assign_splits(200, (0.8, 0.1, 0.1), seed=3)
    assert a == assign_splits(200, (0.8, 0.1, 0.1), seed=3) != assign_splits(200, (0.8, 0.1, 0.1), seed=4)
    assert [a.count(s) for s in SPLITS] == [160, 20, 20]


def test_a_changing_particle_count_is_refused(tmp_path):
    import sphcloth

    with pytest.raises(SweepError, match=r"variant 1 \(cloth.0.absorbency=0.5\): .*set cloth.0.absorbency = 0"):
        sphcloth.sweep("drops", vary={"cloth.0.absorbency": [0.0, 0.5]}, frames=5, out=tmp_path, dataset="gns")
    with pytest.raises(SweepError, match="'tfrecord' is not one of lagrangebench, gns"):
        sphcloth.sweep("drops", vary={"fluid.viscosity": [2.0]}, frames=5, out=tmp_path, dataset="tfrecord")
    with pytest.raises(SweepError, match="at least 3 frames"):
        sphcloth.sweep("drops", vary={"fluid.viscosity": [2.0]}, frames=2, out=tmp_path, dataset="gns")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphcloth.cli",
            "sweep",
            "pour",
            "--seeds",
            "2",
            "--frames",
            "5",
            "--out",
            tmp_path / "pour",
            "--dataset",
            "lagrangebench",
            "--device",
            "cpu",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"},
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert "fluid.emitters adds particles over time: give the fluid as fluid.blocks or fluid.spheres" in lines[0]
    assert not (tmp_path / "pour").exists()
    # the recorder's own check, where a count changes anyway
    recorder = TrajectoryRecorder(tmp_path / "t.h5")
    recorder.begin({})
    frame = {
        "frame_index": 0,
        "time": 0.0,
        "fluid_x": np.zeros((4, 3), np.float32),
        "cloth_x": np.zeros((0, 3)),
        "cloth_pinned": np.zeros(0, bool),
        "cloth_tri": np.zeros((0, 3), np.int32),
    }
    recorder.log_frame(frame)
    with pytest.raises(DatasetError, match="5 fluid particles.*fixed particle count"):
        recorder.log_frame({**frame, "frame_index": 1, "fluid_x": np.zeros((5, 3), np.float32)})
    recorder.end()
