"""Running a sweep's variants on Ray: one task per variant, its CPU or GPU resources declared.

A local Ray is started by default (``workers`` tasks at once); ``address`` connects to a running cluster instead
(``ray start --head`` on one machine, ``ray start --address HEAD:6379`` on the others). Every task writes its own run
folder under ``out/runs/``, so ``out`` must be a path every node sees (a shared filesystem mounted at the same path),
and every node needs the same sphcloth installed (``pip install 'sphcloth[sweep]'``).

Robustness: a variant that goes unstable or fails is a row (``sweeps.worker``), and the others go on; a worker that
dies (killed, out of memory, the stall watchdog) has its task retried by Ray, ``retries`` times at most, then the
variant is recorded as failed; variants whose folders are complete are skipped, so rerunning the same sweep runs only
the rest; Ctrl-C stops the tasks in flight (Ray's shutdown ends them) and writes the table of what finished (the
others ``not run``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import signal
import socket
import threading
from pathlib import Path

from .table import build_table, contact_sheet, write_tables
from .variants import SweepError, Variant
from .worker import TEST_DIE_ENV, read_result, run_variant, write_result


@dataclasses.dataclass(frozen=True)
class SweepOptions:
    """How a sweep runs its variants: at ``particles`` fluid particles (None: each scene's count) on ``device``
    (``auto``: CUDA if the cluster has GPUs, ``cpu`` or ``cuda``), on the Ray cluster at ``address`` (None: a local
    one with ``workers`` tasks at once), each task with ``cpus_per_variant`` CPUs (and Warp threads), or one CPU and
    ``gpus_per_variant`` GPUs on CUDA, rerun ``retries`` times at most if its worker dies, stopped after
    ``stall_timeout`` [s] without a frame; ``progress``: a progress bar."""

    particles: int | None = None
    device: str = "auto"
    address: str | None = None
    workers: int | None = None
    cpus_per_variant: float = 1
    gpus_per_variant: float = 1
    retries: int = 2
    stall_timeout: float = 60.0
    progress: bool = False

    @classmethod
    def from_args(cls, args) -> SweepOptions:
        """The options ``sphcloth sweep``'s flags give (their names are the fields'; ``--no-progress`` turns the bar
        off)."""
        names = [f.name for f in dataclasses.fields(cls) if f.name != "progress"]
        return cls(**{name: getattr(args, name) for name in names}, progress=not args.no_progress)


def _test_die_hooks() -> dict[int, list]:
    text = os.environ.get(TEST_DIE_ENV)
    if not text:
        return {}
    return {int(k): v for k, v in json.loads(text).items()}


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored in the block (on the main thread; elsewhere Python cannot set handlers, and nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class RayCluster:
    """A connection to Ray for one sweep: a new local instance, a cluster at ``address``, or the one this process is
    already connected to (left connected at the end)."""

    def __init__(self, *, address: str | None, workers: int | None, cpus_per_variant: float, verbose: bool):
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no reports sent anywhere from a run
        import ray

        self.ray = ray
        self.started = False
        if ray.is_initialized():
            return
        options = {"logging_level": logging.INFO if verbose else logging.WARNING, "log_to_driver": verbose}
        if address:
            check_reachable(address)
            ray.init(address=address, **options)
        else:
            cores = os.cpu_count() or 1
            slots = workers if workers is not None else max(1, int(cores // cpus_per_variant))
            # Ctrl-C in a terminal signals the whole foreground process group, where Ray starts its GCS, raylet and
            # monitors: had they died with the driver, its cancelling and writing would meet a dead Ray (seen: the
            # driver aborted in Ray's C++ code). Started with SIGINT ignored, which they inherit, they stay up until
            # the driver's shutdown ends them.
            with _sigint_ignored():
                ray.init(
                    address="local",
                    num_cpus=max(1, math.ceil(slots * cpus_per_variant)),
                    include_dashboard=False,
                    object_store_memory=LOCAL_OBJECT_STORE_BYTES,
                    **options,
                )
        self.started = True

    def resources(self) -> dict:
        return self.ray.cluster_resources()

    def close(self):
        if self.started:
            self.started = False
            self.ray.shutdown()


def check_reachable(address: str, timeout_s: float = 10.0):
    """A ``HOST:PORT`` address answers a TCP connection, else one line: Ray itself would keep retrying for minutes.
    Other forms (``auto``, ``ray://...``) are left to Ray."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or "://" in address or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise SweepError(
            f"--address: nothing answers at {address} ({e.strerror or e}); start the head with `ray start --head`"
        ) from None


LOCAL_OBJECT_STORE_BYTES = 128 << 20
"""A local Ray's shared object store: the tasks pass small dicts only (frames go to disk)."""


def pick_device(device: str, resources: dict) -> str:
    """``auto``: CUDA where the cluster has GPUs, else the CPU; the name checked against what the cluster has."""
    gpus = resources.get("GPU", 0)
    if device == "auto":
        return "cuda" if gpus > 0 else "cpu"
    if device.startswith("cuda") and gpus <= 0:
        raise SweepError(f"--device: '{device}' but the Ray cluster has no GPUs (resources: {_resources(resources)})")
    return device


def _resources(resources: dict) -> str:
    return ", ".join(f"{k} {v:g}" for k, v in sorted(resources.items()) if k in ("CPU", "GPU", "memory")) or "none"


def run_sweep(
    variants: list[Variant],
    keys: list[str],
    *,
    out,
    frames: int,
    options: SweepOptions | None = None,
    verbose: bool = False,
    on_skip=None,
    dataset: dict | None = None,
):
    """Run the variants not yet finished under ``out/runs/``, then write ``out/sweep.parquet``, ``sweep.csv`` and
    ``sweep.png``; return the table (a pandas DataFrame). ``options``: how they run (``SweepOptions``, its defaults if
    None). ``on_skip(count)`` is told how many were already done.

    ``dataset``: ``{"format": "lagrangebench" | "gns", "split": (train, valid, test) shares, "split_seed": int}``: each
    task also writes its trajectory file, and once every variant has run the split files and ``metadata.json`` are
    assembled from them (``sweeps.dataset``); not after Ctrl-C, where the rerun that completes the sweep writes them.
    A finished folder keeps its trajectory file, so a resumed sweep has every trajectory once."""
    out = Path(out).resolve()
    (out / "runs").mkdir(parents=True, exist_ok=True)
    rows: dict[int, dict] = {}
    todo = []
    for v in variants:
        row = read_result(out / "runs" / v.id, v.id)
        if row is not None:
            rows[v.index] = row
        else:
            todo.append(v)
    if on_skip is not None:
        on_skip(len(variants) - len(todo))
    o = options or SweepOptions()
    picked = o.device
    if todo:
        cluster = RayCluster(address=o.address, workers=o.workers, cpus_per_variant=o.cpus_per_variant, verbose=verbose)
        try:
            picked = pick_device(o.device, cluster.resources())
            _run_on_ray(
                cluster,
                todo,
                rows,
                out=out,
                frames=frames,
                options=dataclasses.replace(o, device=picked),
                done=len(variants) - len(todo),
                total=len(variants),
                dataset=dataset is not None,
            )
        except KeyboardInterrupt:
            # a task in flight may finish between the interrupt and the shutdown that ends it: the table is written
            # after the shutdown, from what the folders then hold (result.json is written last and whole)
            cluster.close()
            for v in todo:
                if v.index not in rows and (row := read_result(out / "runs" / v.id, v.id)) is not None:
                    rows[v.index] = row
            _write_outputs(variants, rows, keys, out, picked)
            raise
        finally:
            cluster.close()
    df = _write_outputs(variants, rows, keys, out, picked)
    if dataset is not None:
        from .dataset_files import write_dataset

        df.attrs["dataset_files"] = write_dataset(
            out, variants, rows, keys, fmt=dataset["format"], shares=dataset["split"], seed=dataset["split_seed"]
        )
    return df


def _write_outputs(variants, rows, keys, out: Path, device: str):
    df = build_table(variants, rows, device)
    write_tables(df, out)
    contact_sheet(df, out, keys)
    return df


def _run_on_ray(
    cluster,
    todo,
    rows,
    *,
    out,
    frames,
    options: SweepOptions,
    done,
    total,
    dataset=False,
):
    ray = cluster.ray
    resources = cluster.resources()
    device, cpus, gpus, retries = options.device, options.cpus_per_variant, options.gpus_per_variant, options.retries
    on_gpu = device.startswith("cuda")
    need = {"CPU": 1 if on_gpu else cpus, **({"GPU": gpus} if on_gpu else {})}
    for name, amount in need.items():
        if resources.get(name, 0) < amount:
            raise SweepError(
                f"a variant needs {name} {amount:g} but the Ray cluster has {_resources(resources)}: no task could "
                "start"
            )
    task_options = {
        "num_cpus": need["CPU"],
        "num_gpus": need.get("GPU", 0),
        "max_retries": retries,
        "retry_exceptions": False,
    }
    if on_gpu:
        task_options["max_calls"] = 1  # a fresh process per GPU task: Warp sees the device Ray assigns it
    task = ray.remote(**task_options)(run_variant)
    hooks = _test_die_hooks()
    refs = {}
    for v in todo:
        spec = {
            "id": v.id,
            "index": v.index,
            "params": v.params,
            "scene": v.data,
            "folder": str(out / "runs" / v.id),
            "frames": frames,
            "particles": options.particles,
            "device": device,
            "threads": None if on_gpu else max(1, int(cpus)),
            "stall_timeout": options.stall_timeout,
            "dataset": dataset,
        }
        if v.index in hooks:
            spec["test_die"] = hooks[v.index]
        refs[task.remote(spec)] = (v, spec)
    bar = None
    if options.progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=done, unit="variant", desc="sweep", dynamic_ncols=True)
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in ready:
                v, spec = refs[ref]
                try:
                    rows[v.index] = ray.get(ref)
                except ray.exceptions.RayError as e:
                    first = str(e).strip().splitlines()[0] if str(e).strip() else ""
                    message = f"{type(e).__name__}: the task failed after {retries + 1} attempt(s) at most: {first}"
                    rows[v.index] = {"status": "failed", "message": message[:500]}
                    Path(spec["folder"]).mkdir(parents=True, exist_ok=True)
                    write_result(spec["folder"], spec, rows[v.index])
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(ok=sum(r["status"] == "ok" for r in rows.values()), refresh=False)
    # On KeyboardInterrupt the tasks in flight are not cancelled one by one: ray.cancel(force=True) sometimes aborted
    # the driver inside Ray ("Tried to complete task that was not pending", Ray 2.61, about one Ctrl-C in ten here);
    # run_sweep's shutdown ends them with their owner, then reads what their folders hold.
    finally:
        if bar is not None:
            bar.close()
