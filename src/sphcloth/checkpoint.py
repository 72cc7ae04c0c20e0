"""Checkpoints: the full state of a ``Run`` saved every N output frames, and resuming from the last one.

A checkpoint is ``out_dir/checkpoints/checkpoint_<frames_done:05d>.npz`` (uncompressed ``np.savez``) holding

    state0_* / state1_*: every array of both double-buffered States (fluid_x, fluid_v, fluid_id, fluid_cloth_side,
        cloth_x, cloth_v, and with wet cloth fluid_mass and cloth_water) as they are, rows in cell order; the shared
        fluid_active_count and step_index;
    emitter<k>_emitted: each emitter's counter;
    <component>_<name>: what each component keeps across steps, by its own ``state_arrays()`` (``contracts.
        Checkpointed``): the pressure solver's warm starts (``solver_``), the wet cloth's counters (``wetting_``);
    meta: JSON with sim.step_count, run.frames_done, the clock, the fluid parameters that a viewer may change
        (viscosity, gravity), each component's ``state_values()``, the statistics so far, the run options (scene
        source, particles, seed, frames, exports, checkpoint interval), a fingerprint and a sha256 digest of the
        arrays.

Everything else the Simulator holds (grids, density, forces, closest triangles, counters) is scratch that a step
recomputes before reading it (``stat_leak_count`` is zeroed at the start of each frame), so a run restored at a frame
boundary steps exactly as the uninterrupted run: on CPU the frames are bit-identical.

The fingerprint (scene name and content hash, sphcloth and Warp versions, particle capacity and initial count,
cloth vertex count, device kind) must match the Run being resumed, else ``CheckpointError`` (one line; the CLI
exits with code 2). Files are written to a temporary name and renamed (``atomic_write_bytes``), and a file that
fails its digest or cannot be read is refused, never half-used. The newest ``keep`` checkpoints are kept.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
from importlib import metadata
from pathlib import Path

import numpy as np
import warp as wp

from .recorder import atomic_write_bytes

__all__ = [
    "CHECKPOINT_FOLDER",
    "CheckpointError",
    "fingerprint",
    "latest_checkpoint",
    "read_checkpoint",
    "restore_checkpoint",
    "save_checkpoint",
]

CHECKPOINT_FOLDER = "checkpoints"
# 6: components' arrays and values by their contract; 5: the clock and an adaptive solver's warm starts; 4: cloth_v
# for cloth_x_prev; 3: fluid_cloth_side = 4 t + 2 c + side (2: 2 t + side)
FORMAT_VERSION = 7
STATE_ARRAYS = ("fluid_x", "fluid_v", "fluid_id", "fluid_cloth_side", "cloth_x", "cloth_v")
SHARED_ARRAYS = ("fluid_active_count", "step_index")
WET_ARRAYS = ("fluid_mass", "cloth_water")
"""State arrays of wet cloth (``coupling.wetting``), saved where the scene has them."""


def _state_names(sim) -> tuple[str, ...]:
    return STATE_ARRAYS + (WET_ARRAYS if sim.wetting is not None else ())


_NAME = re.compile(r"^checkpoint_(\d{5,})\.npz$")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (missing, corrupt, or from another scene/version); one line."""


def package_version() -> str:
    try:
        return metadata.version("sphcloth")
    except metadata.PackageNotFoundError:
        return "unknown"


def fingerprint(run) -> dict:
    """What must match between the run that wrote a checkpoint and the run that resumes it."""
    scene_json = run.scene.model_dump_json()
    return {
        "scene": run.scene.name,
        "scene_sha256": hashlib.sha256(scene_json.encode()).hexdigest(),
        "sphcloth_version": package_version(),
        "fluid_particle_capacity": int(run.model.fluid_particle_capacity),
        "fluid_initial_count": int(run.model.fluid_initial_count),
        "cloth_vertex_count": int(run.model.cloth_vertex_count),
        "warp_version": wp.config.version,
        "device_kind": "cuda" if wp.get_device(run.model.device).is_cuda else "cpu",
    }


def _digest(arrays: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _state_arrays(run) -> dict:
    sim = run.sim
    arrays = {}
    for k, state in enumerate((sim.state_0, sim.state_1)):
        for name in _state_names(sim):
            arrays[f"state{k}_{name}"] = getattr(state, name).numpy().copy()
    for name in SHARED_ARRAYS:
        arrays[name] = getattr(sim.state_0, name).numpy().copy()
    for k, emitted in enumerate(sim.emitter_emitted):
        arrays[f"emitter{k}_emitted"] = emitted.numpy().copy()
    for prefix, component in sim.checkpointed().items():
        for name, array in component.state_arrays().items():
            arrays[f"{prefix}_{name}"] = array.numpy().copy()
    return arrays


def save_checkpoint(run, out_dir, *, options: dict | None = None, recorders=(), keep: int = 2) -> Path:
    """Flush ``recorders`` (so every frame before the checkpoint is on disk), then save ``run``; returns the path."""
    for r in recorders:
        r.flush()
    wp.synchronize_device(run.model.device)
    sim = run.sim
    arrays = _state_arrays(run)
    meta = {
        "format": FORMAT_VERSION,
        "fingerprint": fingerprint(run),
        "frames_done": int(run.frames_done),
        "step_count": int(sim.step_count),
        # an adaptive solver's clock and the speed its next step is sized by (fluid.dfsph)
        "time": float(sim.time),
        "previous_time": float(sim.previous_time),
        "components": {prefix: c.state_values() for prefix, c in sim.checkpointed().items()},
        "viscosity": float(sim.params.viscosity),
        "gravity": [float(g) for g in sim.params.gravity],
        "stats": run.stats,
        "options": options or {},
        "sha256": _digest(arrays),
    }
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    folder = Path(out_dir) / CHECKPOINT_FOLDER
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"checkpoint_{run.frames_done:05d}.npz"
    atomic_write_bytes(path, buffer.getvalue())
    for old in _checkpoints(folder)[:-keep] if keep > 0 else []:
        old.unlink(missing_ok=True)
    return path


def _checkpoints(folder: Path) -> list[Path]:
    found = [(int(m.group(1)), p) for p in folder.glob("checkpoint_*.npz") if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_checkpoint(out_dir) -> Path:
    """The newest checkpoint under ``out_dir`` (temporary files of a killed write are never picked)."""
    out_dir = Path(out_dir)
    folder = out_dir / CHECKPOINT_FOLDER
    found = _checkpoints(folder) if folder.is_dir() else []
    if not found:
        raise CheckpointError(f"--resume: no checkpoint in '{out_dir}' (expected {folder}/checkpoint_*.npz)")
    return found[-1]


class Checkpoint:
    """A checkpoint read and verified: ``path``, ``meta`` (dict) and ``arrays`` (dict of numpy arrays)."""

    def __init__(self, path: Path, meta: dict, arrays: dict):
        self.path = path
        self.meta = meta
        self.arrays = arrays

    @property
    def options(self) -> dict:
        return dict(self.meta.get("options") or {})


def read_checkpoint(path) -> Checkpoint:
    """Read a checkpoint file, or a folder's newest one; raises CheckpointError if it is corrupt."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"--resume: '{path}' does not exist")
    if path.is_dir():
        path = latest_checkpoint(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        meta = json.loads(arrays.pop("meta").tobytes().decode())
    except Exception as e:
        raise CheckpointError(f"checkpoint '{path}' is corrupt or unreadable ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_VERSION:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise CheckpointError(f"checkpoint '{path}' has format {found!r}, this sphcloth reads format {FORMAT_VERSION}")
    if meta.get("sha256") != _digest(arrays):
        raise CheckpointError(f"checkpoint '{path}' is corrupt (its arrays do not match their sha256 digest)")
    return Checkpoint(path, meta, arrays)


RUN_DEFINING_OPTIONS = ("scene", "particles", "seed")


def resume_options(checkpoint: Checkpoint, given: dict) -> dict:
    """The checkpoint's run options updated with the ``given`` ones that are not None.

    ``frames``, ``export`` and ``checkpoint_every`` may change on resume; a given scene, particle count or seed that
    differs from the checkpoint's raises CheckpointError.
    """
    options = checkpoint.options
    for key, value in given.items():
        if value is None:
            continue
        if key in RUN_DEFINING_OPTIONS and key in options and options[key] != value:
            raise CheckpointError(
                f"checkpoint '{checkpoint.path}' was written with {key} {options[key]!r}, not {value!r}"
            )
        options[key] = value
    return options


def check_fingerprint(run, checkpoint: Checkpoint):
    """Raise CheckpointError naming every field that differs between the checkpoint and ``run``."""
    saved = checkpoint.meta.get("fingerprint") or {}
    now = fingerprint(run)
    diffs = [f"{key} {saved.get(key)!r} != {value!r}" for key, value in now.items() if saved.get(key) != value]
    if diffs:
        raise CheckpointError(
            f"checkpoint '{checkpoint.path}' was written by another run (checkpoint vs this run: {'; '.join(diffs)})"
        )


def restore_checkpoint(run, checkpoint: Checkpoint):
    """Put the saved state into a freshly built ``run`` (same scene, version, particles, device kind)."""
    check_fingerprint(run, checkpoint)
    sim, a, meta = run.sim, checkpoint.arrays, checkpoint.meta
    expected = _state_arrays(run)
    if sorted(expected) != sorted(a):
        raise CheckpointError(f"checkpoint '{checkpoint.path}' holds arrays {sorted(a)}, expected {sorted(expected)}")
    for key, value in expected.items():
        if a[key].shape != value.shape or a[key].dtype != value.dtype:
            raise CheckpointError(
                f"checkpoint '{checkpoint.path}': {key} has shape {a[key].shape} {a[key].dtype}, "
                f"expected {value.shape} {value.dtype}"
            )
    for k, state in enumerate((sim.state_0, sim.state_1)):
        for name in _state_names(sim):
            getattr(state, name).assign(a[f"state{k}_{name}"])
    for name in SHARED_ARRAYS:
        getattr(sim.state_0, name).assign(a[name])  # shared by both states
    for k, emitted in enumerate(sim.emitter_emitted):
        emitted.assign(a[f"emitter{k}_emitted"])
    sim.step_count = int(meta["step_count"])
    sim.time, sim.previous_time = meta["time"], meta["previous_time"]
    for prefix, component in sim.checkpointed().items():
        for name, array in component.state_arrays().items():
            array.assign(a[f"{prefix}_{name}"])
        component.load_state(meta["components"][prefix])
    sim.set_fluid_parameters(viscosity=meta["viscosity"], gravity=meta["gravity"])
    run.frames_done = int(meta["frames_done"])
    run.stats = meta["stats"]
    run.stats["resumed_from_frame"] = run.frames_done
    wp.synchronize_device(run.model.device)
