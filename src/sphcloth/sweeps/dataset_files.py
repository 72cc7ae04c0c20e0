"""The split files of a sweep's dataset, assembled by the driver from the tasks' ``runs/<id>/trajectory.h5``.

LagrangeBench (``lagrangebench.data.H5Dataset``): ``train.h5``, ``valid.h5``, ``test.h5``, every top-level group one
trajectory named by five digits (``00000``, ...), holding ``position`` float32 [T, N, 3] (gzip) and ``particle_type``
int32 [N], plus ``cloth_tri`` int32 [F, 3] (indices along the particle axis) and ``params`` (the varied values, JSON
text), which its loader does not read; and ``metadata.json``.

GNS (geoelements/gns ``data_loader.load_npz_data``, after DeepMind's ``learning_to_simulate``): ``train.npz``,
``valid.npz``, ``test.npz``, one entry ``simulation_trajectory_<k>`` per trajectory, an object array holding the tuple
(positions float32 [T, N, 3], particle types int64 [N]); the cloth's triangles in ``<split>_cloth_tri.npz`` under the
same names (the loader takes every entry of a split file for a trajectory); and ``metadata.json``.

Both write the same trajectories in the same splits and order, and the same statistics; only the particle type codes
differ (``PARTICLE_TYPES``). Every file is written under a temporary name and renamed, the metadata last, with no
timestamps inside, so the same sweep gives the same bytes however often it was interrupted and resumed.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import zipfile
from pathlib import Path

import numpy as np

from .dataset import KINDS, SPLITS, TRAJECTORY_FILE, assign_splits, trajectory_from_frames

PARTICLE_TYPES = {
    # LagrangeBench's NodeType: 0 fluid, 1 solid wall and 2 moving wall (kinematic: their positions are given, not
    # learned), 3 rigid body; 4 is free, below its embedding size of 9
    "lagrangebench": {"fluid": 0, "cloth": 4, "cloth_pinned": 1, "collider": 2},
    # GNS: 3 is its one kinematic type (KINEMATIC_PARTICLE_ID), 9 types in all
    "gns": {"fluid": 0, "cloth": 4, "cloth_pinned": 3, "collider": 3},
}
"""The particle type of each kind (``dataset.KINDS``) in each format; recorded in ``metadata.json``."""
MIN_STD = 1e-7
"""A statistic's standard deviation below this is written as 1, as LagrangeBench's generator does."""
ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def type_codes(kinds: np.ndarray, fmt: str) -> np.ndarray:
    table = np.zeros(len(KINDS), np.int64)
    for name, kind in KINDS.items():
        table[kind] = PARTICLE_TYPES[fmt][name]
    return table[np.asarray(kinds, np.int64)]


def normalisation(sums: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    """``vel_mean``, ``vel_std``, ``acc_mean``, ``acc_std`` from the training trajectories' ``DifferenceSums``, as
    LagrangeBench's generator computes them from positions: each trajectory's mean over its frames and fluid particles,
    the mean of those over trajectories, and the standard deviation as the root of the mean over trajectories of each
    one's mean squared deviation from that mean (a trajectory's own mean square is sum2 / n - 2 mu m + mu^2)."""
    out = {}
    for name, k in (("vel", 0), ("acc", 1)):
        rows = [s[k] for s in sums if np.all(s[k][0] > 0)]
        if not rows:
            dim = len(sums[0][k][0]) if sums else 3
            out[f"{name}_mean"], out[f"{name}_std"] = [0.0] * dim, [1.0] * dim
            continue
        means = np.array([r[1] / r[0] for r in rows])
        mu = means.mean(0)
        squares = np.array([r[2] / r[0] - 2 * mu * m + mu**2 for r, m in zip(rows, means, strict=True)])
        std = np.sqrt(np.maximum(squares.mean(0), 0.0))
        out[f"{name}_mean"] = mu.tolist()
        out[f"{name}_std"] = np.where(std < MIN_STD, 1.0, std).tolist()
    return out


def git_commit() -> str | None:
    """The commit of the sphcloth source tree if it is a git checkout, else None."""
    try:
        result = subprocess.run(
            ["git", "-C", str(Path(__file__).resolve().parent), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if result.returncode != 0:
        return None
    return result.stdout.strip() or None


def collect(out: Path, variants, rows: dict, shares, seed: int) -> tuple[dict[str, list], list[dict]]:
    """The trajectories of each split (variants ``ok``, in index order, with their trajectory file) and the record of
    every variant for the metadata (its split and group name, or why it is not in the dataset)."""
    splits = assign_splits(len(variants), shares, seed)
    members: dict[str, list] = {s: [] for s in SPLITS}
    records = []
    for v in variants:
        row = rows.get(v.index) or {"status": "not run"}
        record = {"variant": v.index, "id": v.id, "params": v.params, "split": splits[v.index], "status": row["status"]}
        if row["status"] == "ok":
            path = out / "runs" / v.id / TRAJECTORY_FILE
            if not path.is_file():
                path = trajectory_from_frames(path.parent)
            record["name"] = f"{len(members[splits[v.index]]):05d}"
            members[splits[v.index]].append((v, path))
        records.append(record)
    return members, records


def write_dataset(out, variants, rows: dict, keys: list[str], *, fmt: str, shares, seed: int) -> list[Path]:
    """Write the dataset's split files and ``metadata.json`` under ``out``; return their paths."""
    out = Path(out)
    members, records = collect(out, variants, rows, shares, seed)
    written = []
    summary = {"sums": [], "sequence": set(), "particles": 0, "spacing": [], "dt": [], "t_end": [], "box": None}
    for split in SPLITS:
        if fmt == "lagrangebench":
            written.append(_write_h5(out / f"{split}.h5", members[split], split, summary))
        else:
            written += _write_npz(out, split, members[split], summary)
    metadata = build_metadata(variants, keys, records, members, summary, fmt=fmt, shares=shares, seed=seed)
    path = out / "metadata.json"
    _atomic_text(path, json.dumps(metadata, indent=1, allow_nan=False))
    return [*written, path]


def _read_summary(src, split: str, summary: dict):
    """What the metadata needs from one trajectory file (``src``: open h5py.File)."""
    t, n, _ = src["position"].shape
    summary["sequence"].add(t)
    summary["particles"] = max(summary["particles"], n)
    time = src["time"][:]
    summary["dt"].append(float((time[-1] - time[0]) / (t - 1)) if t > 1 else math.nan)
    summary["t_end"].append(float(time[-1]))
    summary["spacing"].append(float(src.attrs["spacing"]))
    if summary["box"] is None:
        summary["box"] = [
            [float(lo), float(hi)] for lo, hi in zip(src.attrs["domain_lower"], src.attrs["domain_upper"], strict=True)
        ]
    if split == "train":
        summary["sums"].append((np.asarray(src.attrs["vel_sums"]), np.asarray(src.attrs["acc_sums"])))


def _write_h5(path: Path, members, split: str, summary: dict) -> Path:
    import h5py

    partial = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with h5py.File(partial, "w", track_order=False) as dst:
        for k, (v, source) in enumerate(members):
            group = dst.create_group(f"{k:05d}")
            with h5py.File(source, "r") as src:
                _read_summary(src, split, summary)
                src.copy(src["position"], group, name="position")  # the chunks as the task compressed them
                group.create_dataset("particle_type", data=type_codes(src["kind"][:], "lagrangebench").astype(np.int32))
                group.create_dataset("cloth_tri", data=src["cloth_tri"][:])
            group.create_dataset("params", data=json.dumps(v.params, sort_keys=True))
            group.attrs["variant"] = v.index
            group.attrs["id"] = v.id
    os.replace(partial, path)
    return path


def _write_npz(out: Path, split: str, members, summary: dict) -> list[Path]:
    import h5py

    paths = [out / f"{split}.npz", out / f"{split}_cloth_tri.npz"]
    partials = [p.with_name(f".{p.name}.tmp{os.getpid()}") for p in paths]
    with (
        zipfile.ZipFile(partials[0], "w", zipfile.ZIP_DEFLATED) as data,
        zipfile.ZipFile(partials[1], "w", zipfile.ZIP_DEFLATED) as extra,
    ):
        for k, (_, source) in enumerate(members):
            with h5py.File(source, "r") as src:
                _read_summary(src, split, summary)
                entry = np.empty(2, dtype=object)
                entry[0] = src["position"][:]
                entry[1] = type_codes(src["kind"][:], "gns")
                tri = src["cloth_tri"][:]
            _zip_array(data, f"simulation_trajectory_{k}", entry)
            _zip_array(extra, f"simulation_trajectory_{k}", tri)
            del entry
    for partial, path in zip(partials, paths, strict=True):
        os.replace(partial, path)
    return paths


def _zip_array(archive: zipfile.ZipFile, name: str, array: np.ndarray):
    """One ``.npy`` entry, as ``np.savez`` writes it, with a fixed time stamp (the same sweep, the same bytes)."""
    info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_TIME)
    info.compress_type = zipfile.ZIP_DEFLATED
    with archive.open(info, "w", force_zip64=True) as f:
        np.lib.format.write_array(f, array, allow_pickle=array.dtype == object)


def build_metadata(variants, keys, records, members, summary, *, fmt: str, shares, seed: int) -> dict:
    """LagrangeBench's or GNS's ``metadata.json``: the keys its loader reads, then sphcloth's own."""
    from .. import __version__

    lengths = sorted(summary["sequence"])
    sequence = lengths[0] - 1 if lengths else 0  # a window's last frame is a target, as in both formats
    spacing = summary["spacing"][0] if summary["spacing"] else math.nan
    dt = float(np.mean(summary["dt"])) if summary["dt"] else math.nan
    radius = float(f"{1.45 * spacing:.2g}") if math.isfinite(spacing) else None  # LagrangeBench: about 1.5 dx
    stats = normalisation(summary["sums"])
    counts = {s: len(members[s]) for s in SPLITS}
    base = variants[0].scene
    if fmt == "lagrangebench":
        metadata = {
            "case": base.name.upper(),
            "solver": base.fluid.pressure.upper(),
            "dim": 3,
            "dx": spacing,
            "dt": dt,
            "write_every": 1,  # LagrangeBench's frame interval is dt * write_every; dt here is the frames' already
            "t_end": max(summary["t_end"]) if summary["t_end"] else 0.0,
            "viscosity": base.fluid.viscosity,
            "sequence_length_train": sequence,
            "sequence_length_test": sequence,
            "num_trajs_train": counts["train"],
            "num_trajs_test": counts["test"],
            "num_particles_max": summary["particles"],
            "periodic_boundary_conditions": [False, False, False],
            "bounds": summary["box"],
            "default_connectivity_radius": radius,
        }
    else:
        metadata = {
            "bounds": summary["box"],
            "sequence_length": sequence,
            "default_connectivity_radius": radius,
            "dim": 3,
            "dt": dt,
        }
    metadata.update(stats)
    metadata.update(
        {
            "format": fmt,
            "particle_types": PARTICLE_TYPES[fmt],
            "num_trajs_valid": counts["valid"],
            "frames_per_trajectory": lengths[0] if lengths else 0,
            "statistics": "fluid particles of the training split; displacements per frame [m] and their differences",
            "sphcloth_version": __version__,
            "git_commit": git_commit(),
            "scene": base.name,
            "scene_table": variants[0].data,
            "varied_keys": keys,
            "split_shares": dict(zip(SPLITS, shares, strict=True)),
            "split_seed": seed,
            "trajectories": records,
        }
    )
    return metadata


def _atomic_text(path: Path, text: str):
    partial = path.with_name(f".{path.name}.tmp{os.getpid()}")
    partial.write_text(text)
    os.replace(partial, path)
