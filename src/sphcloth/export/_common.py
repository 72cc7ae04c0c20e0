"""Helpers shared by the exporters: per-sheet views of a frame, vertex normals, atomic file writes."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np


def cloth_sheets(frame: dict, run_info: dict):
    """Yield ``(k, points, velocities, triangles)`` per cloth sheet, triangles indexing that sheet's points."""
    for k, sheet in enumerate(run_info.get("cloth_sheets") or []):
        v0, v1 = sheet["vertices"]
        t0, t1 = sheet["triangles"]
        tri = np.asarray(frame["cloth_tri"][t0:t1], dtype=np.int32) - np.int32(v0)
        yield k, frame["cloth_x"][v0:v1], frame["cloth_v"][v0:v1], tri


def colliders(frame: dict, run_info: dict):
    """Yield ``(k, shape, moves, points, triangles)`` per collider, triangles indexing that collider's points."""
    for k, c in enumerate(run_info.get("colliders") or []):
        (v0, v1), (t0, t1) = c["vertices"], c["triangles"]
        tri = np.asarray(frame["collider_tri"][t0:t1], dtype=np.int32) - np.int32(v0)
        yield k, c["shape"], c["moves"], frame["collider_x"][v0:v1], tri


def vertex_normals(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals of a triangle mesh, float32 (V, 3); zero where a vertex has no area."""
    p = np.asarray(points, dtype=np.float64)
    face = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    normals = np.zeros_like(p)
    for corner in range(3):
        for axis in range(3):
            normals[:, axis] += np.bincount(tri[:, corner], weights=face[:, axis], minlength=len(p))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0).astype(np.float32)


@contextlib.contextmanager
def atomic_path(path: Path):
    """Yield a temporary path beside ``path`` (same suffix) to write to; on success fsync it and rename it over."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
