"""Command line: ``sphcloth run | sweep | view | scenes | validate | bench``."""

from __future__ import annotations

import argparse
import sys

from .recorder import UsageError, check_output_folder
from .render import SURFACE_METHODS

EXIT_BAD_INPUT = 2
EXIT_UNSTABLE = 3
EXIT_STALLED = 4  # watchdog.EXIT_STALLED
EXIT_FILE_ERROR = 5
MAX_THREADS = 1024


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"sphcloth: error: {message}\n")


def integer_in(text: str, lowest: int, highest: int, what: str) -> int:
    """``text`` as an integer in lowest..highest, else argparse's one-line error naming ``what`` is allowed."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
    if not lowest <= value <= highest:
        raise argparse.ArgumentTypeError(f"{value} is not {what}")
    return value


def positive_int(text: str) -> int:
    return integer_in(text, 1, 2**63 - 1, "positive")


def positive_number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text} is not a positive, finite number")
    return value


def seed_value(text: str) -> int:
    return integer_in(text, 0, 2**63 - 1, "a seed in 0..2^63-1")


def thread_count(text: str) -> int:
    return integer_in(text, 1, MAX_THREADS, f"a thread count in 1..{MAX_THREADS}")


def port_number(text: str) -> int:
    return integer_in(text, 1, 65535, "a TCP port (1..65535)")


def seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number of seconds") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} must be a positive, finite number of seconds")
    return value


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--verbose", action="store_true", help="show Warp's banner, module loads and warnings")
    parser = ArgumentParser(
        prog="sphcloth",
        description="SPH fluid two-way coupled with mass-spring cloth (Harada, Koshizuka, Kawaguchi 2007), on NVIDIA "
        "Warp: the same kernels on CPU and CUDA.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)

    def add_parser(name, **kwargs):
        return sub.add_parser(name, parents=[common], **kwargs)

    run = add_parser("run", help="run a scene and write frames, stats.json and a summary")
    run.add_argument("scene", nargs="?", default=None, help="shipped scene name or TOML path (default: pour)")
    run.add_argument("--frames", type=positive_int, help="output frames (default: the scene's simulation.frames)")
    run.add_argument("--out", default=None, help="output folder (default: runs/<scene>)")
    run.add_argument("--device", default="auto", help="auto (CUDA if available, else CPU), cpu, cuda or cuda:N")
    run.add_argument("--particles", type=positive_int, help="fluid particle count (rescales spacing and time step)")
    run.add_argument(
        "--seed", type=seed_value, help="seed of the initial jitter (default: the scene's simulation.seed)"
    )
    run.add_argument("--threads", type=thread_count, help="CPU worker threads (default: all cores)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument(
        "--stall-timeout",
        type=seconds,
        default=60.0,
        metavar="S",
        help="end the run, printing every thread's stack, when no step or frame completes for the larger of S "
        "seconds and 20 x the slowest step or frame (default: 60)",
    )
    # -- preview (sphcloth.render) --
    run.add_argument("--no-video", action="store_true", help="write no preview.mp4 / preview.png")
    run.add_argument("--surface", action="store_true", help="render the fluid surface; save surface/surface_NNNNN.ply")
    run.add_argument(
        "--surface-method",
        choices=SURFACE_METHODS,
        default=SURFACE_METHODS[0],
        help="how --surface meshes the fluid: splashsurf (smoothed, the default) or colour-field (Warp marching cubes)",
    )
    # -- end preview --
    # -- exports and checkpoints (sphcloth.export, sphcloth.checkpoint) --
    run.add_argument("--export", default=None, help="also write these formats, comma-separated: usd, ply, vtk")
    run.add_argument("--checkpoint-every", type=positive_int, help="save a checkpoint every N output frames")
    run.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR from its last checkpoint")
    # -- end exports and checkpoints --

    # -- live viewer (sphcloth.viewer) --
    view = add_parser("view", help="simulate a scene live in the browser (viser)")
    view.add_argument("scene", nargs="?", default="pour", help="shipped scene name or TOML path (default: pour)")
    view.add_argument("--port", type=port_number, default=8080, help="HTTP port (default: 8080)")
    view.add_argument("--host", default="127.0.0.1", help="address to bind (default: 127.0.0.1)")
    view.add_argument("--particles", type=positive_int, help="fluid particle count (rescales spacing and time step)")
    view.add_argument("--device", default="auto", help="auto (CUDA if available, else CPU), cpu, cuda or cuda:N")
    view.add_argument("--threads", type=thread_count, help="CPU worker threads (default: all cores)")
    view.add_argument("--paused", action="store_true", help="start paused")
    # -- end live viewer --

    # -- parameter sweeps (sphcloth.sweeps) --
    sweep = add_parser("sweep", help="run a scene for every combination of varied values, on Ray")
    sweep.add_argument("scene", help="shipped scene name, scene TOML, or sweep TOML (a scene plus a [sweep] table)")
    sweep.add_argument(
        "--vary",
        action="append",
        metavar="KEY=V1,V2,...",
        help="a dotted scene key and its values (TOML values: 1.5, [0,0,-1], exact); repeat for more keys: the "
        "variants are the cartesian product",
    )
    sweep.add_argument("--seeds", type=positive_int, help="also run each variant with simulation.seed = 0..N-1")
    sweep.add_argument("--frames", type=positive_int, help="output frames per variant (default: the scene's)")
    sweep.add_argument(
        "--out", default=None, help="the sweep's folder (default: sweeps/<scene>); on a cluster, a path every node sees"
    )
    sweep.add_argument("--address", default=None, help="a running Ray cluster (HEAD:6379); default: a local Ray")
    sweep.add_argument("--particles", type=positive_int, help="fluid particle count (rescales spacing and time step)")
    sweep.add_argument("--device", default="auto", help="auto (CUDA if the Ray cluster has GPUs), cpu or cuda")
    sweep.add_argument("--workers", type=thread_count, help="variants at once on the local Ray (default: cores)")
    sweep.add_argument("--cpus-per-variant", type=thread_count, default=1, help="CPUs (Warp threads) per variant")
    sweep.add_argument(
        "--gpus-per-variant", type=positive_number, default=1.0, help="GPUs per variant on CUDA (0.5: two share one)"
    )
    sweep.add_argument(
        "--retries",
        type=lambda t: integer_in(t, 0, 100, "a retry count in 0..100"),
        default=2,
        help="times Ray reruns a variant whose worker died (default: 2)",
    )
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar")
    sweep.add_argument("--stall-timeout", type=seconds, default=60.0, metavar="S", help="as for run (default: 60)")
    sweep.add_argument(
        "--dataset", default=None, metavar="FORMAT", help="also write training data: lagrangebench (.h5) or gns (.npz)"
    )
    sweep.add_argument(
        "--split", default="0.8,0.1,0.1", metavar="T,V,T", help="dataset shares of train, valid, test (0.8,0.1,0.1)"
    )
    sweep.add_argument("--split-seed", type=int, default=0, help="seed of the draw of trajectories into splits (0)")
    # -- end parameter sweeps --

    add_parser("scenes", help="list the shipped scenes")

    validate = add_parser("validate", help="check a scene file and print what it would build")
    validate.add_argument("scene", help="shipped scene name or TOML path")
    validate.add_argument("--particles", type=positive_int, help="check at this particle count")

    bench = add_parser("bench", help="time the paper's scenes (Table 1) and print ms/step per phase")
    bench.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    bench.add_argument("--particles", default="16384,65536", help="comma-separated particle counts")
    bench.add_argument("--scenes", default="pour,two-sheets,drops,fluid-only", help="comma-separated scene names")
    bench.add_argument(
        "--coupling",
        default="harada2007,exact",
        help="comma-separated coupling methods: harada2007 (the paper's, Table 1) and exact (default: both)",
    )
    bench.add_argument(
        "--cloth-collision",
        action="store_true",
        help="cloth against itself and other cloth on in every scene (the cloth_contacts phase; off otherwise, as in "
        "Table 1, though the scenes' default is on)",
    )
    bench.add_argument(
        "--cloth",
        choices=("auto", "paper", "scene"),
        default="auto",
        help="cloth model of every row: the paper's (springs only) or the scene's own (strain limit, bending); "
        "auto: the paper's for harada2007 (Table 1), the scene's for the other couplings",
    )
    bench.add_argument("--steps", type=positive_int, default=20, help="timed steps per repeat")
    bench.add_argument("--repeats", type=positive_int, default=3, help="repeats (median, min and max reported)")
    bench.add_argument("--threads", type=thread_count, help="CPU worker threads (default: all cores)")
    bench.add_argument("--json", default=None, help="also write the results as JSON to this file")
    return parser


def cmd_scenes(args) -> int:
    from .scene import load_scene, shipped_scenes

    for name, path in sorted(shipped_scenes().items()):
        scene = load_scene(path)
        print(f"{name:12s} {scene.description}")
    return 0


def cmd_validate(args) -> int:
    from .scene import build_model_builder, built_cloth, load_scene, resolution

    scene = load_scene(args.scene)
    builder = build_model_builder(scene, particles=args.particles)
    n, spacing, dt = resolution(scene, args.particles)
    vertices = [len(built_cloth(scene, k).x) for k in range(len(scene.cloth))]
    if not vertices:
        cloth = "no cloth"
    else:
        sheets = "1 cloth sheet" if len(vertices) == 1 else f"{len(vertices)} cloth sheets"
        cloth = f"{sheets} ({' + '.join(str(v) for v in vertices)} vertices)"
    colliders = len(scene.colliders)
    parts = [f"{builder.fluid_capacity} fluid particles (spacing {spacing:.4g} m, dt {dt:.3g} s)", cloth]
    if colliders:
        parts.append("1 collider" if colliders == 1 else f"{colliders} colliders")
    print(f"{args.scene}: ok: {', '.join(parts)}")
    return 0


# -- preview and live viewer (sphcloth.render, sphcloth.viewer) --
def preview_recorders(args) -> tuple[list, str | None]:
    """The rendered preview (and fluid surface meshes) that ``run`` writes unless --no-video, and why there is no
    preview where this machine cannot render (None otherwise): the run still writes its frames, stats and exports."""
    skipped = None
    if not args.no_video:
        from .render.video import VideoRecorder, offscreen_gl_problem

        skipped = offscreen_gl_problem()
        if skipped is None:
            surface = {"surface": args.surface, "save_surface": args.surface, "surface_method": args.surface_method}
            return [VideoRecorder(**surface)], None
    if args.surface:
        from .render.surface import SurfaceWriter

        return [SurfaceWriter(args.surface_method)], skipped
    return [], skipped


def cmd_view(args) -> int:
    from .viewer import serve

    return serve(
        args.scene,
        host=args.host,
        port=args.port,
        particles=args.particles,
        device=args.device,
        threads=args.threads,
        paused=args.paused,
    )


# -- end preview and live viewer --


def cmd_run(args) -> int:
    from pathlib import Path

    # -- exports and checkpoints: the run options, from the flags or the checkpoint resumed --
    from .checkpoint import CheckpointError, read_checkpoint, resume_options
    from .export import make_exporters, parse_export_formats
    from .model import resolve_device
    from .run import run_scene, summarize
    from .scene import check_scene, load_scene

    scene_arg = args.scene
    if scene_arg is not None and Path(scene_arg).is_file():
        scene_arg = str(Path(scene_arg).resolve())
    given = {
        "scene": scene_arg,
        "particles": args.particles,
        "seed": args.seed,
        "frames": args.frames,
        "export": parse_export_formats(args.export) if args.export is not None else None,
        "checkpoint_every": args.checkpoint_every,
    }
    checkpoint = None
    if args.resume is not None:
        if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
            raise CheckpointError(
                f"--out: '{args.out}' differs from --resume '{args.resume}' (a resumed run goes on there)"
            )
        checkpoint = read_checkpoint(args.resume)
        options = resume_options(checkpoint, given)
    else:
        options = {**given, "scene": given["scene"] or "pour"}
    scene = load_scene(options["scene"])
    # every input checked before anything heavy loads or is built
    check_scene(scene, particles=options["particles"])
    resolve_device(args.device)
    out = Path(args.resume or args.out or Path("runs") / scene.name)
    check_output_folder(out, "--resume" if args.resume else "--out")
    previews, preview_skipped = preview_recorders(args)
    from .watchdog import Watchdog

    watchdog = Watchdog(floor_s=args.stall_timeout, what=f"sphcloth run {scene.name}")
    stats = run_scene(
        scene,
        out,
        frames=options["frames"],
        device=args.device,
        particles=options["particles"],
        seed=options["seed"],
        threads=args.threads,
        progress=not args.no_progress,
        recorders=[*make_exporters(options["export"] or []), *previews],
        checkpoint_every=options["checkpoint_every"],
        resume=checkpoint,
        options=options,
        watchdog=watchdog,
    )
    # -- end exports and checkpoints --
    print(summarize(stats))
    for r in previews:
        print(r.summary())
    if preview_skipped is not None:
        # said once the run is done, so that a refused run still answers in its one line
        print(f"preview: skipped: {preview_skipped}; or run with --no-video", file=sys.stderr)
    print(f"wrote {stats['frames_written']} frames to {out / 'frames'} and {out / 'stats.json'}")
    return 0


def cmd_sweep(args) -> int:
    from .sweeps.command import cmd_sweep as sweep_main

    return sweep_main(args)


def cmd_bench(args) -> int:
    from .bench import main as bench_main

    return bench_main(args)


def main(argv: list[str] | None = None) -> int:
    from .checkpoint import CheckpointError
    from .export import ExportError
    from .model import ModelError
    from .runtime import init_warp
    from .scene import SceneError

    args = build_parser().parse_args(argv)
    init_warp(verbose=args.verbose)
    commands = {"run": cmd_run, "scenes": cmd_scenes, "validate": cmd_validate, "bench": cmd_bench, "view": cmd_view}
    commands["sweep"] = cmd_sweep
    try:
        return commands[args.command](args)
    except (SceneError, ModelError, CheckpointError, ExportError, UsageError) as e:
        print(f"sphcloth: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("sphcloth: interrupted; files written so far are kept", file=sys.stderr)
        return 130
    except OSError as e:
        # the machine's, not the input's: an output folder removed during the run, a full disk
        where = f" {e.filename}" if e.filename else ""
        print(
            f"sphcloth: error: file error on{where}: {e.strerror or e}; files written so far are kept", file=sys.stderr
        )
        return EXIT_FILE_ERROR
    except Exception as e:
        from .run import SimulationUnstable

        if isinstance(e, SimulationUnstable):
            print(f"sphcloth: error: {e}; frames written so far are kept", file=sys.stderr)
            return EXIT_UNSTABLE
        raise


if __name__ == "__main__":
    sys.exit(main())
