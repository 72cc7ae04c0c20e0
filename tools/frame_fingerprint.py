"""Run every shipped scene under each coupling and pressure solver it accepts and save its frames; compare two saves.

A refactor that must not change the physics is checked by saving the frames before it and after it:

    python tools/frame_fingerprint.py save OUT_BEFORE            # on the revision before
    python tools/frame_fingerprint.py save OUT_AFTER             # on the change
    python tools/frame_fingerprint.py compare OUT_BEFORE OUT_AFTER

Each variant (scene, coupling, pressure solver) runs ``--frames`` output frames at ``--particles`` on the CPU and
writes ``VARIANT.npz`` with every frame's arrays under ``fK/key``; a variant the scene refuses is recorded as such.
``compare`` prints, for each variant and key, whether the arrays are equal bit for bit, else the largest absolute
difference and the first frame that differs, and exits 1 if any differs.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

COUPLINGS = ("exact", "harada2007")
PRESSURES = ("wcsph", "dfsph")


def variants(names=None):
    """(name, scene table) for every shipped scene as it ships, then each other coupling and pressure solver."""
    from sphcloth.scene import parse_toml, shipped_scenes

    for scene_name, path in sorted(shipped_scenes().items()):
        if names and scene_name not in names:
            continue
        data = parse_toml(path)
        yield f"{scene_name}", data, path.parent
        has_cloth = bool(data.get("cloth"))
        coupling = data.get("simulation", {}).get("coupling", "exact")
        pressure = data.get("fluid", {}).get("pressure", "wcsph")
        if has_cloth:
            for c in COUPLINGS:
                if c != coupling:
                    other = json.loads(json.dumps(data))
                    other.setdefault("simulation", {})["coupling"] = c
                    yield f"{scene_name}+{c}", other, path.parent
        for p in PRESSURES:
            if p != pressure:
                other = json.loads(json.dumps(data))
                other.setdefault("fluid", {})["pressure"] = p
                yield f"{scene_name}+{p}", other, path.parent


def save(out: Path, frames: int, particles: int, names=None) -> int:
    from sphcloth.run import run_scene
    from sphcloth.scene import SceneError, parse_scene

    out.mkdir(parents=True, exist_ok=True)
    for name, data, base in variants(names):
        try:
            scene = parse_scene(data, source=name, base_dir=base)
        except SceneError as e:
            (out / f"{name}.refused").write_text(str(e) + "\n")
            print(f"{name}: refused: {e}", flush=True)
            continue
        with tempfile.TemporaryDirectory() as tmp:
            try:
                run_scene(scene, tmp, frames=frames, device="cpu", particles=particles)
            except Exception as e:  # an unstable variant is a result too: record it and go on
                (out / f"{name}.failed").write_text(f"{type(e).__name__}: {e}\n")
                print(f"{name}: failed: {e}", flush=True)
                continue
            arrays = {}
            for k, f in enumerate(sorted(Path(tmp, "frames").glob("frame_*.npz"))):
                with np.load(f) as z:
                    for key in z.files:
                        arrays[f"f{k}/{key}"] = z[key]
            np.savez(out / f"{name}.npz", **arrays)
        print(f"{name}: {frames} frames saved", flush=True)
    return 0


def compare(a: Path, b: Path) -> int:
    differ = 0
    names = sorted({p.stem for p in a.iterdir()} | {p.stem for p in b.iterdir()})
    for name in names:
        fa, fb = a / f"{name}.npz", b / f"{name}.npz"
        if not fa.exists() or not fb.exists():
            ka = [p.suffix for p in a.glob(f"{name}.*")]
            kb = [p.suffix for p in b.glob(f"{name}.*")]
            same = ka == kb
            differ += not same
            print(f"{name}: {'same outcome' if same else 'differs'} ({ka} / {kb})")
            continue
        with np.load(fa) as za, np.load(fb) as zb:
            if set(za.files) != set(zb.files):
                differ += 1
                print(f"{name}: keys differ: {sorted(set(za.files) ^ set(zb.files))}")
                continue
            bad = []
            for key in sorted(za.files, key=lambda s: (int(s.split("/")[0][1:]), s)):
                x, y = za[key], zb[key]
                if x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
                    d = np.inf if x.shape != y.shape else float(np.max(np.abs(x.astype(float) - y.astype(float))))
                    bad.append(f"{key} (max |diff| {d:.3g})")
            if bad:
                differ += 1
                print(f"{name}: {len(bad)} arrays differ, first {bad[:4]}")
            else:
                print(f"{name}: bit-identical ({len(za.files)} arrays)")
    print(f"{differ} of {len(names)} variants differ")
    return 1 if differ else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("save")
    s.add_argument("out", type=Path)
    s.add_argument("--frames", type=int, default=6)
    s.add_argument("--particles", type=int, default=4096)
    s.add_argument("--scenes", nargs="*", help="only these shipped scenes")
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = ap.parse_args(argv)
    if args.command == "save":
        return save(args.out, args.frames, args.particles, args.scenes)
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())
