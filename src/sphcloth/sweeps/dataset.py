"""Training data for learned simulators from a sweep: every variant one trajectory (``--dataset``, ``--split``).

A trajectory is the run's output frames (the frame files' ``time`` order, frame 0 one frame interval after the start),
its particles on one axis: the fluid in creation order, then the cloth vertices in the model's order, then the
colliders' surface vertices (``collider_x``); each has a kind (``KINDS``) that each format codes as its particle type
(``datasets.PARTICLE_TYPES``).

The particle count is fixed along a trajectory, as both formats need (one ``particle_type`` [N] per trajectory): a
scene whose fluid gains or loses particles (``fluid.emitters``; a cloth with ``absorbency`` > 0 soaks particles up
and drips new ones) is refused before anything runs (``check_dataset``). Padding with a "not yet emitted" type was
not taken: the type is per trajectory, not per frame, so a padded particle would stay padding after its emission.

Each Ray task writes its trajectory as ``runs/<id>/trajectory.h5`` while it runs (``TrajectoryRecorder``: one gzip
chunk per frame, nothing held in memory but the last two frames of fluid), with the sums the normalisation statistics
need, and the driver assembles the split files from those (``datasets.write_dataset``), one trajectory at a time. The
tasks do not write the split files themselves: HDF5 has no safe concurrent writers without MPI (and none at all
across the nodes of a cluster on a shared filesystem), and a split's groups are numbered 00000, 00001, ... in variant
order, which is known only once the sweep knows which variants finished.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..recorder import Recorder
from .variants import SweepError

FORMATS = ("lagrangebench", "gns")
SPLITS = ("train", "valid", "test")
KINDS = {"fluid": 0, "cloth": 1, "cloth_pinned": 2, "collider": 3}
"""Format-neutral particle kinds in ``trajectory.h5``."""
TRAJECTORY_FILE = "trajectory.h5"
PARTIAL_SUFFIX = ".part"
MIN_FRAMES = 3
"""Velocities and accelerations are differences of frames: the first acceleration needs three."""


def parse_split(text) -> tuple[float, float, float]:
    """``"0.8,0.1,0.1"`` (or three numbers) -> the shares of train, valid and test, normalised to sum to 1."""
    items = text.split(",") if isinstance(text, str) else list(text)
    try:
        shares = [float(s) for s in items]
    except (TypeError, ValueError):
        shares = []
    if len(shares) != 3 or not all(math.isfinite(s) and s >= 0 for s in shares) or sum(shares) <= 0:
        raise SweepError(f"--split: {text!r} is not three shares TRAIN,VALID,TEST >= 0 (such as 0.8,0.1,0.1)")
    total = sum(shares)
    return tuple(s / total for s in shares)


def split_counts(n: int, shares) -> list[int]:
    """How many of ``n`` trajectories each split gets: the largest remainders of ``n * share``, then at least one
    for every split with a share > 0 where ``n`` allows (taken from the largest), as LagrangeBench's own generator
    keeps one validation and one test trajectory."""
    raw = [n * s for s in shares]
    counts = [math.floor(r) for r in raw]
    for k in sorted(range(3), key=lambda k: (-(raw[k] - counts[k]), k))[: n - sum(counts)]:
        counts[k] += 1
    wanted = [k for k in range(3) if shares[k] > 0]
    if n >= len(wanted):
        for k in wanted:
            if counts[k] == 0:
                counts[max(range(3), key=lambda j: (counts[j], -j))] -= 1
                counts[k] = 1
    return counts


def assign_splits(n: int, shares, seed: int) -> list[str]:
    """The split of each of ``n`` variants (by index): a permutation drawn from ``seed`` cut at ``split_counts``.
    It depends on ``n``, the shares and the seed alone, not on which variants finished or in what order."""
    order = np.random.default_rng(seed).permutation(n)
    names = [""] * n
    start = 0
    for name, count in zip(SPLITS, split_counts(n, shares), strict=True):
        for index in order[start : start + count]:
            names[int(index)] = name
        start += count
    return names


def check_dataset(variants, frames: int, dataset: str):
    """Refuse, in one line, a dataset the formats cannot hold: an unknown format, too few frames, or a variant whose
    particle count changes along its run (emitters, absorbing cloth)."""
    if dataset not in FORMATS:
        raise SweepError(f"--dataset: '{dataset}' is not one of {', '.join(FORMATS)}")
    if frames < MIN_FRAMES:
        raise SweepError(
            f"--dataset needs at least {MIN_FRAMES} frames per trajectory (velocities and accelerations "
            f"are differences of frames), not --frames {frames}"
        )
    for v in variants:
        scene = v.scene
        where = f"variant {v.index} ({v.label})"
        if scene.fluid.emitters:
            raise SweepError(
                f"{where}: --dataset needs a fixed particle count per trajectory, but fluid.emitters adds particles "
                "over time: give the fluid as fluid.blocks or fluid.spheres, or run without --dataset"
            )
        for k, cloth in enumerate(scene.cloth):
            if getattr(cloth, "absorbency", 0.0) > 0:
                raise SweepError(
                    f"{where}: --dataset needs a fixed particle count per trajectory, but cloth.{k}.absorbency = "
                    f"{cloth.absorbency:g} soaks particles up and drips new ones: set cloth.{k}.absorbency = 0"
                )


class DifferenceSums:
    """Running sums of the fluid's frame-to-frame displacements ("velocities", [m per frame]) and of their
    differences ("accelerations", [m per frame^2]), per axis, in float64: enough to give LagrangeBench's statistics
    (``datasets.normalisation``) without a second pass over the positions."""

    def __init__(self, dim: int = 3):
        self.prev_x = self.prev_v = None
        self.vel = np.zeros((3, dim))  # rows: count, sum, sum of squares
        self.acc = np.zeros((3, dim))

    def add(self, x: np.ndarray):
        x = np.asarray(x, np.float64)
        if self.prev_x is not None:
            v = x - self.prev_x
            self.vel += [np.full(x.shape[1], len(v)), v.sum(0), np.square(v).sum(0)]
            if self.prev_v is not None:
                a = v - self.prev_v
                self.acc += [np.full(x.shape[1], len(a)), a.sum(0), np.square(a).sum(0)]
            self.prev_v = v
        self.prev_x = x


class DatasetError(RuntimeError):
    """A trajectory that cannot be one: its particle count changed along the run."""


class TrajectoryRecorder(Recorder):
    """Writes the run's trajectory to ``path`` as it runs: ``position`` float32 (T, N, 3) (gzip, one chunk a frame),
    ``kind`` int8 (N) (``KINDS``), ``cloth_tri`` int32 (F, 3) (indices along the particle axis), ``time`` float64 (T)
    [s], and at the end the attributes ``spacing`` [m], ``domain_lower``/``domain_upper`` [m] and the fluid's
    ``vel_sums``/``acc_sums`` (``DifferenceSums``). Raises DatasetError on a frame whose particle counts differ from
    the first's."""

    modules = ("h5py",)

    def __init__(self, path):
        self.path = Path(path)
        self.file = None
        self.counts = None
        self.sums = DifferenceSums()
        self.info: dict = {}

    def begin(self, run_info: dict):
        self.info = run_info

    def log_frame(self, frame: dict):
        import h5py

        parts = [frame["fluid_x"], frame["cloth_x"], frame.get("collider_x", np.zeros((0, 3), np.float32))]
        counts = tuple(len(p) for p in parts)
        if self.file is None:
            self.counts = counts
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.file = h5py.File(self.path, "w")
            n = sum(counts)
            self.file.create_dataset(
                "position",
                shape=(0, n, 3),
                maxshape=(None, n, 3),
                chunks=(1, max(n, 1), 3),
                dtype=np.float32,
                compression="gzip",
            )
            self.file.create_dataset("time", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
            self.file.create_dataset("kind", data=particle_kinds(counts, frame["cloth_pinned"]))
            self.file.create_dataset("cloth_tri", data=np.asarray(frame["cloth_tri"], np.int32) + counts[0])
        elif counts != self.counts:
            raise DatasetError(
                f"frame {frame['frame_index']}: {counts[0]} fluid particles, {counts[1]} cloth and {counts[2]} "
                f"collider vertices, not the first frame's {self.counts}: a dataset needs a fixed particle count"
            )
        position, time = self.file["position"], self.file["time"]
        t = position.shape[0]
        position.resize(t + 1, axis=0)
        position[t] = np.concatenate(parts).astype(np.float32, copy=False)
        time.resize(t + 1, axis=0)
        time[t] = float(frame["time"])
        self.sums.add(frame["fluid_x"])

    def end(self):
        if self.file is None:
            return
        attrs = self.file.attrs
        attrs["spacing"] = float(self.info.get("spacing", math.nan))
        attrs["domain_lower"] = np.asarray(self.info.get("domain_lower", [math.nan] * 3), np.float64)
        attrs["domain_upper"] = np.asarray(self.info.get("domain_upper", [math.nan] * 3), np.float64)
        attrs["vel_sums"] = self.sums.vel
        attrs["acc_sums"] = self.sums.acc
        self.file.close()
        self.file = None


def particle_kinds(counts, pinned) -> np.ndarray:
    fluid, cloth, collider = counts
    kinds = np.concatenate(
        [
            np.full(fluid, KINDS["fluid"], np.int8),
            np.where(np.asarray(pinned, bool), KINDS["cloth_pinned"], KINDS["cloth"]).astype(np.int8),
            np.full(collider, KINDS["collider"], np.int8),
        ]
    )
    return kinds


def trajectory_recorder(folder) -> TrajectoryRecorder:
    """The recorder a task adds to its run: it writes under a partial name that ``finish_trajectory`` renames."""
    return TrajectoryRecorder(Path(folder) / (TRAJECTORY_FILE + PARTIAL_SUFFIX))


def finish_trajectory(folder, keep: bool):
    """Rename the partial trajectory file of a run that completed (``keep``), else remove it: an unstable or failed
    run is no training data."""
    partial = Path(folder) / (TRAJECTORY_FILE + PARTIAL_SUFFIX)
    if keep and partial.is_file():
        os.replace(partial, Path(folder) / TRAJECTORY_FILE)
    else:
        partial.unlink(missing_ok=True)


def trajectory_from_frames(folder) -> Path:
    """``folder/trajectory.h5`` from the run folder's frame files, for a folder finished by a sweep run without
    ``--dataset`` (the one case with a second pass over the frames)."""
    import json

    folder = Path(folder)
    stats = json.loads((folder / "stats.json").read_text())
    recorder = trajectory_recorder(folder)
    recorder.begin({"spacing": stats.get("fluid_spacing", math.nan), **_domain(folder)})
    try:
        for k in range(int(stats.get("frames_written", len(stats.get("frames", []))))):
            with np.load(folder / "frames" / f"frame_{k:05d}.npz") as f:
                recorder.log_frame({"frame_index": k, **{name: f[name] for name in f.files}})
    finally:
        recorder.end()
    finish_trajectory(folder, keep=True)
    return folder / TRAJECTORY_FILE


def _domain(folder: Path) -> dict:
    """The box of the run's scene, for a trajectory rebuilt from frames."""
    import tomllib

    from ..scene import parse_scene

    scene = parse_scene(tomllib.loads((folder / "scene.toml").read_text()), source=str(folder / "scene.toml"))
    return {"domain_lower": list(scene.domain.lower), "domain_upper": list(scene.domain.upper)}
