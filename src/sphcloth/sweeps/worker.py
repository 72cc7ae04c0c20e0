"""One variant of a sweep, as a Ray task runs it: the run folder ``runs/<id>/`` and the variant's row of the table.

The folder holds what ``sphcloth run`` writes (``frames/``, ``stats.json``, ``preview.mp4``, ``preview.png``), in a
sweep that makes a dataset ``trajectory.h5`` (``sweeps.dataset``), the variant's scene (``scene.toml``, runnable with
``sphcloth run``), ``variant.json`` (its index, id and values) and, last,
``result.json`` (its row). A folder with a ``result.json`` whose status is ``ok`` or ``unstable`` is complete: a rerun
of the sweep skips it. A task that starts on a folder left by an attempt that died begins it anew.

The row's columns (``row_from_folder``), all read back from the folder:
- ``status``: ``ok``, ``unstable`` (``unstable_step``: the step at which the run stopped) or ``failed`` (``message``);
- ``wall_time_s`` (the whole variant: build, kernels, steps, preview), ``ms_per_step`` (median over frames),
  ``steps``, ``frames_written``, ``particles`` (active at the last frame);
- ``max_speed`` [m/s] (the fastest particle over all frames), ``compression`` (the largest (rho - rho0) / rho0 over
  all frames), ``density_error_mean`` (mean |rho - rho0| / rho0 at the last frame);
- with cloth (NaN without): ``leaks`` (particles found on the wrong side of a sheet, summed over frames),
  ``crossings_stopped``, ``force_on_cloth`` and ``force_on_cloth_max`` [N] (the magnitude of the force the fluid
  exerts on the cloth at the last frame, and the largest over frames), ``final_sag`` [m] (see ``final_sag``).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np

from ..recorder import Recorder, atomic_write_bytes

FINISHED = ("ok", "unstable")
"""Statuses of a complete folder: a rerun keeps it. A failed variant is run again."""
TEST_DIE_ENV = "SPHCLOTH_TEST_SWEEP_DIE"
"""Test hook, read by the driver: JSON ``{"<variant index>": ["<log file>", N]}``: each attempt of that variant
appends a line to the log file, and the first N attempts end their worker process with ``os._exit(1)`` after the
first frame is written (a worker that dies mid-task)."""


def final_sag(initial_x: np.ndarray, final_x: np.ndarray) -> float:
    """The largest drop of any cloth vertex below its own initial height at the last frame [m]:
    max over vertices of z_initial - z_final, 0 if none went down. For a flat sheet pinned at its corners this is how
    far its lowest point hangs below the pins. NaN without cloth."""
    if len(initial_x) == 0 or len(final_x) != len(initial_x):
        return math.nan
    return max(0.0, float(np.max(initial_x[:, 2] - final_x[:, 2])))


def initial_cloth_x(scene) -> np.ndarray:
    """Every cloth vertex's position before the first step [m], in the model's order (sheets one after another)."""
    from ..cloth.mesh import build_mesh
    from ..cloth.sheet import ClothSheet, build_sheet
    from ..scene import cloth_of

    xs = []
    for c in scene.cloth:
        sheet = cloth_of(c)
        xs.append((build_sheet(sheet) if isinstance(sheet, ClothSheet) else build_mesh(sheet)).x)
    return np.concatenate(xs).astype(np.float64) if xs else np.zeros((0, 3))


class _DieOnFirstFrame(Recorder):
    """Ends the worker process after the first frame is written (``TEST_DIE_ENV``)."""

    def log_frame(self, frame: dict):
        os._exit(1)


def _die_hook(spec: dict) -> list[Recorder]:
    hook = spec.get("test_die")
    if not hook:
        return []
    log, deaths = Path(hook[0]), int(hook[1])
    attempts = len(log.read_text().splitlines()) if log.exists() else 0
    with open(log, "a") as f:
        f.write(f"attempt {attempts + 1} pid {os.getpid()}\n")
    return [_DieOnFirstFrame()] if attempts < deaths else []


def one_line(error: BaseException) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    return text if len(text) <= 500 else text[:497] + "..."


def unstable_step(message: str) -> int | None:
    """The step named in a SimulationUnstable message ('... at step 760 (frame 4, ...')."""
    match = re.search(r"\bstep (\d+)", message)
    return int(match.group(1)) if match else None


def run_variant(spec: dict) -> dict:
    """Run one variant into ``spec["folder"]`` and return its row (also written to ``result.json``).

    ``spec``: ``id``, ``index``, ``params``, ``scene`` (the scene table), ``folder`` (absolute), ``frames``,
    ``particles``, ``device``, ``threads``, ``stall_timeout`` [s], ``dataset`` (write ``trajectory.h5``), optionally
    ``test_die``. A run that goes unstable or fails is a row, not an exception: only a dead worker fails the task (and
    Ray retries it).
    """
    started = time.perf_counter()
    from ..render.video import VideoRecorder, offscreen_gl_problem
    from ..runtime import RUN_MODULES, init_warp, load_modules

    # a Ray task runs on its worker's main thread: load here whatever the run's threads will import
    init_warp(verbose=False)
    load_modules(RUN_MODULES + VideoRecorder.modules)
    from ..run import SimulationUnstable, run_scene
    from ..scene import parse_scene
    from ..watchdog import Watchdog

    folder = Path(spec["folder"])
    # a node without OpenGL runs the variant without its preview rather than crashing in VTK
    previews = [VideoRecorder()] if offscreen_gl_problem() is None else []
    trajectory = []
    if spec.get("dataset"):
        from .dataset import trajectory_recorder

        trajectory = [trajectory_recorder(folder)]
    if folder.exists():
        shutil.rmtree(folder)  # what an earlier attempt left
    folder.mkdir(parents=True)
    write_variant_files(folder, spec)
    status, message, step = "ok", "", None
    scene = None
    try:
        scene = parse_scene(spec["scene"], source=f"variant {spec['index']}")
        run_scene(
            scene,
            folder,
            frames=spec["frames"],
            device=spec["device"],
            particles=spec["particles"],
            threads=spec.get("threads"),
            recorders=[*previews, *trajectory, *_die_hook(spec)],
            watchdog=Watchdog(floor_s=spec.get("stall_timeout", 60.0), what=f"sphcloth sweep variant {spec['id']}"),
        )
    except SimulationUnstable as e:
        status, message, step = "unstable", one_line(e), unstable_step(str(e))
    except Exception as e:  # noqa: BLE001 - a failed variant is recorded and the sweep goes on
        status, message = "failed", f"{type(e).__name__}: {one_line(e)}"
    if trajectory:
        from .dataset import finish_trajectory

        finish_trajectory(folder, keep=status == "ok")
    row = row_from_folder(folder, scene, status=status, message=message, step=step)
    row["wall_time_s"] = time.perf_counter() - started
    row["device"] = spec["device"]
    write_result(folder, spec, row)
    return row


def write_variant_files(folder: Path, spec: dict):
    import tomli_w

    atomic_write_bytes(folder / "scene.toml", tomli_w.dumps(spec["scene"]).encode())
    keys = ("index", "id", "params", "frames", "particles", "device")
    atomic_write_bytes(folder / "variant.json", json.dumps({k: spec[k] for k in keys}, indent=1).encode())


def write_result(folder: Path, spec: dict, row: dict):
    """``result.json``: the row, written last and whole (a folder with it is complete)."""
    record = {"id": spec["id"], "index": spec["index"], "params": spec["params"], "row": row}
    atomic_write_bytes(Path(folder) / "result.json", json.dumps(record, indent=1, allow_nan=True).encode())


def read_result(folder: Path, variant_id: str) -> dict | None:
    """The row in ``folder/result.json`` if it is this variant's and finished, else None."""
    try:
        record = json.loads((Path(folder) / "result.json").read_text())
    except (OSError, ValueError):
        return None
    row = record.get("row") if isinstance(record, dict) else None
    if record.get("id") != variant_id or not isinstance(row, dict) or row.get("status") not in FINISHED:
        return None
    return row


def row_from_folder(folder: Path, scene, *, status: str, message: str = "", step: int | None = None) -> dict:
    """The variant's measures from its ``stats.json`` and last frame (see the module docstring)."""
    nan = math.nan
    row = {"status": status, "unstable_step": step, "message": message}
    try:
        stats = json.loads((Path(folder) / "stats.json").read_text())
    except (OSError, ValueError):
        stats = {"frames": []}
    frames = stats.get("frames", [])
    has_cloth = scene is not None and len(scene.cloth) > 0

    def over(name, how, default=nan):
        values = [f[name] for f in frames if name in f]
        return how(values) if values else default

    row.update(
        frames_written=len(frames),
        steps=frames[-1]["step"] if frames else 0,
        particles=frames[-1]["fluid_active_count"] if frames else 0,
        ms_per_step=over("ms_per_step", lambda v: float(np.median(v))),
        max_speed=over("max_speed", max),
        compression=over("density_error_max", max),
        density_error_mean=frames[-1]["density_error_mean"] if frames else nan,
        leaks=over("leak_count", sum) if has_cloth else nan,
        crossings_stopped=over("crossings_stopped", sum) if has_cloth else nan,
        force_on_cloth=frames[-1]["force_on_cloth_norm"] if has_cloth and frames else nan,
        force_on_cloth_max=over("force_on_cloth_norm", max) if has_cloth else nan,
        final_sag=nan,
    )
    if has_cloth and frames:
        last = Path(folder) / "frames" / f"frame_{len(frames) - 1:05d}.npz"
        try:
            with np.load(last) as f:
                row["final_sag"] = final_sag(initial_cloth_x(scene), f["cloth_x"].astype(np.float64))
        except (OSError, ValueError, KeyError):
            pass
    return row
