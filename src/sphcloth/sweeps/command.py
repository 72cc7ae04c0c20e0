"""``sphcloth sweep SCENE --vary KEY=V1,V2,... [--vary ...] [--seeds N] --frames F --out DIR [--address ADDR]
[--dataset lagrangebench|gns --split 0.8,0.1,0.1 --split-seed S]``.

Every variant is validated before Ray starts: a bad key, value or an empty product exits with code 2 and one line
(``sphcloth sweep: variant 3 (fluid.viscosity=-1): fluid.viscosity: ...``). Exit 0 when every variant ran (ok or
unstable: an unstable variant is a result), 1 when some failed, 130 on Ctrl-C (what finished is kept).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

EXIT_SOME_FAILED = 1
DEVICES = ("auto", "cpu", "cuda")


def vary_table(texts: list[str]) -> dict[str, list]:
    from .variants import SweepError, parse_vary

    table: dict[str, list] = {}
    for text in texts:
        key, values = parse_vary(text)
        if key in table:
            raise SweepError(f"--vary {key}: given twice; list all its values in one --vary")
        table[key] = values
    return table


def cmd_sweep(args) -> int:
    from ..recorder import UsageError, check_output_folder
    from ..scene import SceneError
    from . import dataset_options, plan, require_ray
    from .variants import SweepError

    started = time.perf_counter()
    try:
        if args.device not in DEVICES:
            # a task sees only the GPUs Ray gives it, so a device number would name another task's
            raise SweepError(f"--device: '{args.device}' is not one of {', '.join(DEVICES)}")
        if args.address and args.workers is not None:
            raise SweepError("--workers sets the size of a local Ray; a cluster at --address has its own")
        variants, keys, frames = plan(
            args.scene, vary_table(args.vary or []), seeds=args.seeds, frames=args.frames, particles=args.particles
        )
        out = Path(args.out) if args.out else Path("sweeps") / variants[0].scene.name
        dataset = None
        if args.dataset is not None:
            dataset = dataset_options(variants, frames, args.dataset, args.split, args.split_seed)
        require_ray()
        if args.address:
            from .driver import check_reachable

            check_reachable(args.address)
        check_output_folder(out, "--out")
    except (SweepError, SceneError, UsageError) as e:
        print(f"sphcloth sweep: {e}", file=sys.stderr)
        return 2
    from .driver import SweepOptions, run_sweep

    skipped = []
    try:
        df = run_sweep(
            variants,
            keys,
            out=out,
            frames=frames,
            options=SweepOptions.from_args(args),
            verbose=args.verbose,
            on_skip=skipped.append,
            dataset=dataset,
        )
    except SweepError as e:  # what only the cluster can tell: no GPUs, too few CPUs for one task
        print(f"sphcloth sweep: {e}", file=sys.stderr)
        return 2
    counts = df["status"].value_counts().to_dict()
    print(
        f"sweep {variants[0].scene.name}: {len(df)} variants ({skipped[0]} already finished): "
        + ", ".join(f"{counts.get(s, 0)} {s}" for s in ("ok", "unstable", "failed"))
        + f" in {time.perf_counter() - started:.1f} s; wrote {out / 'sweep.parquet'}, {out / 'sweep.csv'}, "
        f"{out / 'sweep.png'} and {len(df)} run folders under {out / 'runs'}"
    )
    if dataset is not None:
        files = df.attrs["dataset_files"]
        print(f"dataset ({dataset['format']}): wrote " + ", ".join(p.name for p in files) + f" in {out}")
    for record in df[df["status"] == "failed"].to_dict("records"):
        print(f"sphcloth sweep: variant {record['variant']} failed: {record['message']}", file=sys.stderr)
    return EXIT_SOME_FAILED if counts.get("failed", 0) else 0
