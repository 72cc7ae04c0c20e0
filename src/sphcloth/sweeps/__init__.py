"""Parameter sweeps on Ray: the same scene run for every combination of varied values (``sphcloth sweep``).

    import sphcloth
    df = sphcloth.sweep("drops", vary={"fluid.viscosity": [1.5, 3.0], "cloth.0.stretch_stiffness": [2000, 4000]},
                        frames=30, particles=4096, out="sweeps/drops")
    df[["fluid.viscosity", "cloth.0.stretch_stiffness", "status", "final_sag", "force_on_cloth"]]

- ``variants``: keys, values, the product, validation (one bad value refuses the whole sweep);
- ``worker``: one variant as a Ray task runs it, its run folder and its row;
- ``driver``: Ray (local or a cluster), retries, skipping what finished, Ctrl-C;
- ``table``: ``sweep.parquet``, ``sweep.csv``, ``sweep.png``;
- ``dataset``, ``dataset_files``: the runs as training data for learned simulators (``--dataset``).

Ray, pandas, pyarrow and h5py (for ``--dataset``) come with the optional extra ``pip install 'sphcloth[sweep]'``;
nothing here imports them until a sweep runs.
"""

from __future__ import annotations

from .variants import SweepError, Variant, expand, load_sweep_spec, parse_vary

DEFAULT_FRAMES = 150
"""``simulation.frames`` where a scene gives none (``scene.SimulationConfig``)."""

__all__ = ["SweepError", "Variant", "expand", "load_sweep_spec", "parse_vary", "plan", "sweep"]


def plan(scene, vary=None, *, seeds=None, frames=None, particles=None) -> tuple[list[Variant], list[str], int]:
    """The validated variants, the varied keys (seed last) and the frame count, before anything runs."""
    spec = load_sweep_spec(scene, vary, seeds)
    if frames is None:
        simulation = spec.base.get("simulation")
        frames = simulation.get("frames", DEFAULT_FRAMES) if isinstance(simulation, dict) else DEFAULT_FRAMES
    variants = expand(spec, frames=frames, particles=particles)
    return variants, list(variants[0].params), frames


def dataset_options(variants, frames: int, dataset: str, split, split_seed: int) -> dict:
    """The driver's ``dataset`` argument, checked (``sweeps.dataset.check_dataset``): SweepError in one line."""
    import importlib.util

    from .dataset import check_dataset, parse_split

    if importlib.util.find_spec("h5py") is None:
        raise SweepError("--dataset needs h5py, not installed here: pip install 'sphcloth[sweep]'")
    shares = parse_split(split)
    if isinstance(split_seed, bool) or not isinstance(split_seed, int) or split_seed < 0:
        raise SweepError(f"--split-seed: {split_seed!r} is not a seed (an integer >= 0)")
    check_dataset(variants, frames, dataset)
    return {"format": dataset, "split": shares, "split_seed": split_seed}


def require_ray():
    """Ray, pandas and pyarrow importable, else one line saying how to install them."""
    import importlib.util

    missing = [m for m in ("ray", "pandas", "pyarrow", "tomli_w") if importlib.util.find_spec(m) is None]
    if missing:
        raise SweepError(f"a sweep needs {', '.join(missing)}, not installed here: pip install 'sphcloth[sweep]'")


def sweep(
    scene,
    vary: dict[str, list] | None = None,
    *,
    seeds: int | None = None,
    frames: int | None = None,
    out=None,
    particles: int | None = None,
    device: str = "auto",
    address: str | None = None,
    workers: int | None = None,
    cpus_per_variant: float = 1,
    gpus_per_variant: float = 1,
    retries: int = 2,
    stall_timeout: float = 60.0,
    progress: bool = False,
    dataset: str | None = None,
    split="0.8,0.1,0.1",
    split_seed: int = 0,
):
    """Run ``scene`` (a shipped name, a scene or sweep file, a Scene or a scene table) for every combination of the
    ``vary`` values (dotted key -> list), times ``seeds`` seeds of ``simulation.seed``, on Ray, and return the table
    (a pandas DataFrame, also written to ``out/sweep.parquet`` and ``out/sweep.csv``; ``out/sweep.png`` is the contact
    sheet). Every variant is validated before anything runs (raises SweepError naming the variant, key and value).

    ``frames``: output frames per variant (default: the scene's). ``out``: the sweep's folder (default
    ``sweeps/<scene name>``), each variant in ``out/runs/<id>/``. ``device``: ``auto`` (CUDA if the Ray cluster has
    GPUs), ``cpu`` or ``cuda``. ``address``: a running Ray cluster (default: this process's Ray if connected, else a
    new local one with ``workers`` tasks at once, default one per ``cpus_per_variant`` cores). Each task declares
    ``cpus_per_variant`` CPUs (and runs that many Warp threads), or one CPU and ``gpus_per_variant`` GPUs on CUDA.
    ``retries``: how often Ray reruns a variant whose worker died. Variants already finished under ``out`` are not run
    again.

    ``dataset``: also write the runs as training data for learned simulators, ``lagrangebench`` (``train.h5``,
    ``valid.h5``, ``test.h5``) or ``gns`` (``train.npz``, ...), with ``metadata.json``, next to the table; ``split``:
    the shares of train, valid and test (``"0.8,0.1,0.1"`` or three numbers), whole trajectories drawn from
    ``split_seed`` (``sweeps.dataset``; the paths written are in the table's ``attrs["dataset_files"]``).
    """
    from pathlib import Path

    variants, keys, frames = plan(scene, vary, seeds=seeds, frames=frames, particles=particles)
    options = None
    if dataset is not None:
        options = dataset_options(variants, frames, dataset, split, split_seed)
    require_ray()
    from .driver import SweepOptions, run_sweep

    out = Path(out) if out is not None else Path("sweeps") / variants[0].scene.name
    how = SweepOptions(
        particles=particles,
        device=device,
        address=address,
        workers=workers,
        cpus_per_variant=cpus_per_variant,
        gpus_per_variant=gpus_per_variant,
        retries=retries,
        stall_timeout=stall_timeout,
        progress=progress,
    )
    return run_sweep(variants, keys, out=out, frames=frames, options=how, dataset=options)
