"""Command line: ``sphcloth run | scenes | validate | bench``."""

from __future__ import annotations

import argparse
import sys

EXIT_BAD_INPUT = 2
EXIT_UNSTABLE = 3


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"sphcloth: error: {message}\n")


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value} must be positive")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="sphcloth",
        description="SPH fluid two-way coupled with mass-spring cloth (Harada, Koshizuka, Kawaguchi 2007), on NVIDIA "
        "Warp: the same kernels on CPU and CUDA.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)

    run = sub.add_parser("run", help="run a scene and write frames, stats.json and a summary")
    run.add_argument("scene", nargs="?", default="pour", help="shipped scene name or TOML path (default: pour)")
    run.add_argument("--frames", type=positive_int, help="output frames (default: the scene's simulation.frames)")
    run.add_argument("--out", default=None, help="output folder (default: runs/<scene>)")
    run.add_argument("--device", default="auto", help="auto (CUDA if available, else CPU), cpu, cuda or cuda:N")
    run.add_argument("--particles", type=positive_int, help="fluid particle count (rescales spacing and time step)")
    run.add_argument("--seed", type=int, help="seed of the initial jitter (default: the scene's simulation.seed)")
    run.add_argument("--threads", type=positive_int, help="CPU worker threads (default: all cores)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")

    sub.add_parser("scenes", help="list the shipped scenes")

    validate = sub.add_parser("validate", help="check a scene file and print what it would build")
    validate.add_argument("scene", help="shipped scene name or TOML path")
    validate.add_argument("--particles", type=positive_int, help="check at this particle count")

    bench = sub.add_parser("bench", help="time the paper's scenes (Table 1) and print ms/step per phase")
    bench.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    bench.add_argument("--particles", default="16384,65536", help="comma-separated particle counts")
    bench.add_argument("--scenes", default="pour,two-sheets,drops,fluid-only", help="comma-separated scene names")
    bench.add_argument("--steps", type=positive_int, default=20, help="timed steps per repeat")
    bench.add_argument("--repeats", type=positive_int, default=3, help="repeats (median, min and max reported)")
    bench.add_argument("--threads", type=positive_int, help="CPU worker threads (default: all cores)")
    bench.add_argument("--json", default=None, help="also write the results as JSON to this file")
    return parser


def cmd_scenes(args) -> int:
    from .scene import load_scene, shipped_scenes

    for name, path in sorted(shipped_scenes().items()):
        scene = load_scene(path)
        print(f"{name:12s} {scene.description}")
    return 0


def cmd_validate(args) -> int:
    from .scene import build_model_builder, load_scene, resolution

    scene = load_scene(args.scene)
    builder = build_model_builder(scene, particles=args.particles)
    n, spacing, dt = resolution(scene, args.particles)
    print(
        f"{args.scene}: ok: {builder.fluid_capacity} fluid particles (spacing {spacing:.4g} m, dt {dt:.3g} s), "
        f"{len(builder.sheets)} cloth sheet(s)"
    )
    return 0


def cmd_run(args) -> int:
    from pathlib import Path

    from .run import run_scene, summarize
    from .scene import load_scene

    scene = load_scene(args.scene)
    out = Path(args.out) if args.out else Path("runs") / scene.name
    stats = run_scene(
        scene,
        out,
        frames=args.frames,
        device=args.device,
        particles=args.particles,
        seed=args.seed,
        threads=args.threads,
        progress=not args.no_progress,
    )
    print(summarize(stats))
    print(f"wrote {stats['frames_written']} frames to {out / 'frames'} and {out / 'stats.json'}")
    return 0


def cmd_bench(args) -> int:
    from .bench import main as bench_main

    return bench_main(args)


def main(argv: list[str] | None = None) -> int:
    from .model import ModelError
    from .scene import SceneError

    args = build_parser().parse_args(argv)
    commands = {"run": cmd_run, "scenes": cmd_scenes, "validate": cmd_validate, "bench": cmd_bench}
    try:
        return commands[args.command](args)
    except (SceneError, ModelError) as e:
        print(f"sphcloth: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as e:
        from .run import SimulationUnstable

        if isinstance(e, SimulationUnstable):
            print(f"sphcloth: error: {e}; frames written so far are kept", file=sys.stderr)
            return EXIT_UNSTABLE
        raise


if __name__ == "__main__":
    sys.exit(main())
