"""Run a stacking scene and report, per frame, cloth through cloth and cloth inside colliders, by checks of its own.

Issue 38: sheets stacked on a collider under fluid are pushed through each other. This runs a scene in process on
the CPU (or ``--device``) and after every output frame prints

- ``between`` / ``within``: the pairs of triangles, sharing no vertex, that intersect, between two sheets and within
  one, by the brute-force float64 test of ``tests/cloth_intersections.py`` (``intersecting_pairs``);
- ``edge_tri``: the (edge, triangle) pairs of the same kind (``intersecting_edge_triangle_pairs``), which is what
  the run's ``cloth_intersections`` stat counts; ``stat``: that stat, where the run records it;
- ``deep`` / ``inside``: cloth vertices inside a collider by more than their thickness / at all, from the collider's
  analytic shape in numpy (sphere and box, static and unrotated: nothing of sphcloth's collider code), and ``min_d``,
  the least signed distance of a vertex to a collider [mm];
- ``at_d``: the range of the distance [mm] from the colliders of the centroids of the triangles that intersect
  between sheets, which says where the sheets cross (on the collider's surface: about one or two thicknesses);
- ``strain``: the largest edge strain (stats' ``cloth_strain_max``) and the frame's wall time [s].

    python tools/stacking_check.py stacking-sphere --frames 24
    python tools/stacking_check.py stacking-sphere --set simulation.cloth_collision=false
    python tools/stacking_check.py tests/scenes/stacking-blade.toml --particles 2048 --json out.json

A scene is a path, a name in ``tests/scenes/`` (without ``.toml``) or a shipped scene. ``--set KEY=VALUE`` sets a
dotted scene key (the sweeps' keys: ``cloth.0.max_strain=0.1``, ``simulation.cloth_collision=false``) to a TOML
value before the scene is validated; repeat it for several. Exits 0 whatever it finds; ``--json`` keeps the numbers.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from cloth_intersections import intersecting_edge_triangle_pairs, intersecting_pairs  # noqa: E402

TEST_SCENES = ROOT / "tests" / "scenes"


def scene_path(name: str) -> Path:
    """A scene file: ``name`` as a path, else ``tests/scenes/NAME.toml``, else the shipped scene of that name."""
    from sphcloth.scene import shipped_scenes

    for path in (Path(name), TEST_SCENES / f"{name}.toml"):
        if path.is_file():
            return path
    shipped = shipped_scenes()
    if name in shipped:
        return shipped[name]
    known = sorted(p.stem for p in TEST_SCENES.glob("*.toml"))
    sys.exit(f"stacking_check: '{name}' is neither a file, a scene in tests/scenes ({', '.join(known)}) nor shipped")


def load(name: str, settings: list[str], frames: int | None):
    """The validated scene with ``settings`` (KEY=VALUE) applied, and its table."""
    from sphcloth.scene import parse_scene, parse_toml
    from sphcloth.sweeps.variants import parse_value, set_dotted

    path = scene_path(name)
    data = parse_toml(path)
    for item in settings:
        key, sep, value = item.partition("=")
        if not sep:
            sys.exit(f"stacking_check: --set '{item}' is not KEY=VALUE")
        set_dotted(data, key.strip(), parse_value(value.strip(), key))
    if frames is not None:
        data.setdefault("simulation", {})["frames"] = frames
    return parse_scene(data, source=str(path), base_dir=path.resolve().parent), data


def collider_distance(colliders: list[dict], x: np.ndarray) -> np.ndarray:
    """Least signed distance [m] of points ``x`` (N, 3) to the colliders (> 0 outside), from each shape's closed form
    in float64: a sphere |p - c| - r; an axis-aligned box |max(q, 0)| + min(max_k q_k, 0), q = |p - c| - b."""
    x = np.asarray(x, np.float64)
    d = np.full(len(x), np.inf)
    for k, c in enumerate(colliders):
        if any(v != 0.0 for v in [*c.get("velocity", [0.0] * 3), *c.get("angular_velocity", [0.0] * 3)]):
            sys.exit(f"stacking_check: colliders.{k} moves; this check knows static colliders only")
        if c["shape"] == "sphere":
            dk = np.linalg.norm(x - np.asarray(c["center"]), axis=1) - c["radius"]
        elif c["shape"] == "box" and not any(c.get("rotation", [0.0] * 3)):
            lo, hi = np.asarray(c["lower"], np.float64), np.asarray(c["upper"], np.float64)
            q = np.abs(x - 0.5 * (lo + hi)) - 0.5 * (hi - lo)
            dk = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(1), 0.0)
        else:
            sys.exit(f"stacking_check: colliders.{k}: a {c['shape']} (rotated?) is not known to this check")
        d = np.minimum(d, dk)
    return d


def check_frame(frame: dict, vertex_sheet: np.ndarray, thickness: np.ndarray, colliders: list[dict]) -> dict:
    """The counts of one frame (see the module notes)."""
    x, tri = frame["cloth_x"], frame["cloth_tri"]
    pairs = intersecting_pairs(x, tri)
    tri_sheet = vertex_sheet[tri[:, 0]]
    across = tri_sheet[pairs[:, 0]] != tri_sheet[pairs[:, 1]]
    out = {
        "frame": int(frame["frame_index"]),
        "time": float(frame["time"]),
        "between": int(across.sum()),
        "within": int((~across).sum()),
        "edge_tri": len(intersecting_edge_triangle_pairs(x, tri)),
    }
    if colliders:
        d = collider_distance(colliders, x)
        out["deep"] = int((d < -thickness).sum())
        out["inside"] = int((d < 0.0).sum())
        out["min_d_mm"] = 1e3 * float(d.min())
        crossed = np.unique(pairs[across])
        if len(crossed):
            dc = collider_distance(colliders, x[tri[crossed]].astype(np.float64).mean(1))
            out["at_d_mm"] = [1e3 * float(dc.min()), 1e3 * float(dc.max())]
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scene", help="a path, a name in tests/scenes (no .toml) or a shipped scene")
    parser.add_argument("--frames", type=int, default=None, help="output frames (default: the scene's)")
    parser.add_argument("--particles", type=int, default=None, help="fluid particles (default: the scene's)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="set a dotted scene key")
    parser.add_argument("--device", default="cpu", help="cpu (default), cuda or cuda:N")
    parser.add_argument("--threads", type=int, default=None, help="CPU worker threads (default: all cores)")
    parser.add_argument("--json", default=None, metavar="PATH", help="also write the per-frame numbers here")
    args = parser.parse_args(argv)

    from sphcloth.run import Run
    from sphcloth.runtime import init_warp

    init_warp(verbose=False)
    scene, data = load(args.scene, args.set, args.frames)
    colliders = data.get("colliders", [])
    run = Run(scene, device=args.device, particles=args.particles, threads=args.threads)
    m = run.model
    vertex_sheet = np.repeat(np.arange(len(m.cloth_sheets)), [len(b.x) for b in m.cloth_sheets])
    thickness = m.cloth_thickness_np.astype(np.float64)
    sheets = ", ".join(
        f"{len(b.x)} vertices h {1e3 * t:.1f} mm"
        for b, t in zip(m.cloth_sheets, _per_sheet(thickness, vertex_sheet), strict=True)
    )
    print(
        f"{scene.name}: {m.fluid_particle_capacity} particles, dt {m.dt:.3g} s, {run.substeps} steps a frame; "
        f"sheets: {sheets}; cloth collision {'on' if scene.simulation.cloth_collision else 'off'}"
        + (f"; set {', '.join(args.set)}" if args.set else ""),
        flush=True,
    )
    print(
        f"{'frame':>5} {'t [s]':>6} {'between':>7} {'within':>6} {'edge_tri':>8} {'stat':>5} {'deep':>5} "
        f"{'inside':>6} {'min_d':>7} {'at_d [mm]':>13} {'strain':>6} {'wall':>5}",
        flush=True,
    )
    rows = []
    try:
        for _ in range(scene.simulation.frames):
            start = time.perf_counter()
            frame = run.advance_frame()
            wall = time.perf_counter() - start
            row = check_frame(frame, vertex_sheet, thickness, colliders)
            stats = run.stats["frames"][-1]
            row["stat"] = stats.get("cloth_intersections")
            row["strain"] = stats["cloth_strain_max"]
            row["wall_s"] = wall
            rows.append(row)
            at = "-" if "at_d_mm" not in row else f"{row['at_d_mm'][0]:.1f}..{row['at_d_mm'][1]:.1f}"
            print(
                f"{row['frame']:5d} {row['time']:6.3f} {row['between']:7d} {row['within']:6d} {row['edge_tri']:8d} "
                f"{'-' if row['stat'] is None else row['stat']:>5} {row.get('deep', '-'):>5} "
                f"{row.get('inside', '-'):>6} {row.get('min_d_mm', float('nan')):7.2f} {at:>13} "
                f"{100 * row['strain']:5.1f}% {wall:5.1f}",
                flush=True,
            )
    finally:
        run.close()
        if args.json:
            Path(args.json).write_text(json.dumps({"scene": scene.name, "set": args.set, "frames": rows}, indent=1))
    pierced = [r["frame"] for r in rows if r["between"] or r["within"]]
    deep = [r["frame"] for r in rows if r.get("deep")]
    print(
        f"piercing in {len(pierced)} of {len(rows)} frames"
        + (
            f" (first: frame {pierced[0]}, most: {max(r['between'] + r['within'] for r in rows)} pairs)"
            if pierced
            else ""
        )
        + f"; vertices deeper than the thickness in a collider in {len(deep)} frames"
    )
    return 0


def _per_sheet(values: np.ndarray, vertex_sheet: np.ndarray) -> list[float]:
    return [float(values[vertex_sheet == k].mean()) for k in range(int(vertex_sheet.max()) + 1)]


if __name__ == "__main__":
    sys.exit(main())
