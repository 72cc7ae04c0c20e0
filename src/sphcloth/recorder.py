"""The one small interface shared by everything that consumes frames: writers, exporters, renderers, viewers.

A recorder sees ``begin(run_info)`` once, ``log_frame(frame)`` for every output frame and ``end()`` once (also after a
failure, so what was written stays valid). ``frame`` is a dict of numpy arrays with the frame-file keys:

    time (s), fluid_x, fluid_v (float32, (N, 3), active particles in creation order), fluid_rho (N), fluid_mass (N),
    cloth_x, cloth_v ((V, 3)), cloth_mass (V), cloth_pinned (V, bool), cloth_tri ((T, 3) int32)

plus ``frame_index`` (int). ``run_info`` is a dict with ``out_dir`` (Path or None), ``scene`` (name), ``frame_rate``,
``frames``, ``spacing`` [m], ``domain_lower``, ``domain_upper`` and ``cloth_sheets`` (list of vertex/tri ranges).
A new output format is one new Recorder.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


class Recorder:
    def begin(self, run_info: dict):
        pass

    def log_frame(self, frame: dict):
        pass

    def end(self):
        pass


def atomic_write_bytes(path: Path, data: bytes):
    """Write to a temporary name in the same folder, then rename: a killed run never leaves a half file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class NpzFrameWriter(Recorder):
    """Writes ``out_dir/frames/frame_00000.npz`` ... (the default output)."""

    def begin(self, run_info: dict):
        self.folder = Path(run_info["out_dir"]) / "frames"
        self.folder.mkdir(parents=True, exist_ok=True)

    def log_frame(self, frame: dict):
        import io

        buffer = io.BytesIO()
        np.savez_compressed(buffer, **{k: v for k, v in frame.items() if k != "frame_index"})
        atomic_write_bytes(self.folder / f"frame_{frame['frame_index']:05d}.npz", buffer.getvalue())
