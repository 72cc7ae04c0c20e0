"""The one small interface shared by everything that consumes frames: writers, exporters, renderers, viewers.

A recorder sees ``begin(run_info)`` once, ``log_frame(frame)`` for every output frame and ``end()`` once (also after a
failure, so what was written stays valid). ``frame`` is a dict of numpy arrays with the frame-file keys:

    time (s), fluid_x, fluid_v (float32, (N, 3), active particles in creation order), fluid_rho (N), fluid_mass (N),
    cloth_x, cloth_v ((V, 3)), cloth_mass (V), cloth_pinned (V, bool), cloth_tri ((T, 3) int32)

(``fluid_mass``: each particle's own mass where cloth absorbs; then also cloth_water (V) [kg] and cloth_saturation
(V), water / capacity, see ``coupling.wetting``)

plus ``frame_index`` (int), and in a scene with colliders ``collider_x`` ((C, 3) float32, every collider's surface
at the frame's time) and ``collider_tri`` ((K, 3) int32). ``run_info`` is a dict with ``out_dir`` (Path or None),
``scene`` (name), ``frame_rate``, ``frames``, ``spacing`` [m], ``domain_lower``, ``domain_upper``, ``cloth_sheets``
(list of vertex/tri ranges) and ``colliders`` (shape, moves, vertex/tri ranges).
A new output format is one new Recorder. ``prepare()`` comes first, on the main thread, before the run starts any
thread: a recorder names the modules its threads import in ``modules`` (a first import on a writer thread can
deadlock against one on the main thread, see ``sphcloth.runtime``).
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import numpy as np


class Recorder:
    modules: tuple[str, ...] = ()
    """Modules this recorder uses on any thread; ``prepare`` imports them on the main thread (``sphcloth.runtime``)."""

    def prepare(self):
        """Called on the main thread before the run starts any thread: load what this recorder's threads will use."""
        from .runtime import load_modules

        load_modules(self.modules)

    def begin(self, run_info: dict):
        pass

    def log_frame(self, frame: dict):
        pass

    def flush(self):
        """Block until every frame logged so far is on disk (a checkpoint is saved only after its frames are)."""

    def end(self):
        pass


# ".name.tmpPID" here, ".stem.tmpPID.suffix" in export._common.atomic_path (a format chosen by suffix)
_TEMPORARY = re.compile(r"^\..+\.tmp(\d+)(\.\w+)?$")


def temporary_name(path: Path) -> Path:
    """The name ``atomic_write_bytes`` writes ``path`` under before its rename: hidden, tagged with the writer's pid."""
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Remove the temporaries that killed writers left under ``folder`` (a kill between write and rename leaves one;
    the file it was to replace is whole). A temporary whose writer still runs is kept. Returns what was removed."""
    removed = []
    for path in Path(folder).rglob(".*.tmp*"):
        m = _TEMPORARY.match(path.name)
        if m is None or not path.is_file() or _process_alive(int(m.group(1))):
            continue
        path.unlink(missing_ok=True)
        removed.append(path)
    return removed


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def atomic_write_bytes(path: Path, data: bytes):
    """Write to a temporary name in the same folder, then rename: a killed run never leaves a half file."""
    path = Path(path)
    tmp = temporary_name(path)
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
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **{k: v for k, v in frame.items() if k != "frame_index"})
        atomic_write_bytes(self.folder / f"frame_{frame['frame_index']:05d}.npz", buffer.getvalue())


class UsageError(ValueError):
    """A flag whose value cannot be used; one line naming the flag and the value."""


def check_output_folder(out, flag: str):
    """The output folder exists or can be made, and is writable: else one line, before anything is built."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{flag}: '{out}' cannot be made: {e.strerror or e}") from None
    if not out.is_dir() or not os.access(out, os.W_OK | os.X_OK):
        raise UsageError(f"{flag}: '{out}' is not a writable folder")
