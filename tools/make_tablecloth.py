"""Generate ``src/sphcloth/scenes/meshes/tablecloth.obj``: an irregular round tablecloth (a disc) for mesh cloth.

The disc has radius 0.3 m, lies in the x-y plane centred at the origin and has its triangles wound counter-clockwise
seen from +z (normal +z). It is built from concentric rings of vertices:

* ring spacing grows from about 6 mm at the centre to about 24 mm at the rim, and the vertices on a ring are bunched
  towards -x (an angle warp), so triangle areas vary by well over 10:1 (fine centre and -x side, coarse +x rim);
* angles (and, inside the rim, radii) are jittered with a fixed seed, so the mesh is irregular but reproducible;
* consecutive rings are stitched by merging their vertices in angle order, the centre by a fan; the rim ring lies
  exactly on the 0.3 m circle.

The generator checks that every triangle is counter-clockwise and that the triangle areas add up to the area of the
rim polygon (so the rings tile the disc without overlaps or gaps) before writing.

Regenerate (deterministic, seed fixed; the output is byte-identical on every run)::

    .venv/bin/python tools/make_tablecloth.py            # writes src/sphcloth/scenes/meshes/tablecloth.obj
    .venv/bin/python tools/make_tablecloth.py out.obj    # or somewhere else
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

RADIUS = 0.3  # [m]
SPACING_CENTRE = 0.006  # [m] ring spacing at the centre
SPACING_RIM = 0.024  # [m] ring spacing at the rim
WARP = 0.3  # angle warp theta = phi + WARP * sin(phi): vertices bunch towards -x (phi = pi)
ANGLE_JITTER = 0.3  # of a ring's angular step
RADIUS_JITTER = 0.15  # of the local ring spacing; interior rings only so the rim stays round
SEED = 20070  # fixed so the shipped file is reproducible
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "src" / "sphcloth" / "scenes" / "meshes" / "tablecloth.obj"


def spacing(r: float) -> float:
    """Target edge length [m] at radius r [m]: linear from centre to rim."""
    return SPACING_CENTRE + (SPACING_RIM - SPACING_CENTRE) * r / RADIUS


def ring_radii() -> np.ndarray:
    """Radii [m] of the rings (excluding the centre vertex), stepped by the local spacing, rescaled to end at RADIUS."""
    radii = [0.0]
    while radii[-1] < RADIUS:
        radii.append(radii[-1] + spacing(radii[-1]))
    radii = np.array(radii[1:])
    return radii * (RADIUS / radii[-1])


def stitch(inner: np.ndarray, inner_theta: np.ndarray, outer: np.ndarray, outer_theta: np.ndarray) -> list:
    """Triangles between two rings (vertex ids sorted by angle), merging them in angle order; counter-clockwise."""
    # start both rings at their smallest angle so the first rung (inner[0], outer[0]) does not cross any other
    a, b = np.roll(inner, -np.argmin(inner_theta)), np.roll(outer, -np.argmin(outer_theta))
    ta, tb = np.roll(inner_theta, -np.argmin(inner_theta)), np.roll(outer_theta, -np.argmin(outer_theta))
    na, nb = len(a), len(b)
    tris, i, j = [], 0, 0
    while i < na or j < nb:
        next_a = ta[(i + 1) % na] + (2 * math.pi if i + 1 >= na else 0.0)
        next_b = tb[(j + 1) % nb] + (2 * math.pi if j + 1 >= nb else 0.0)
        if j >= nb or (i < na and next_a <= next_b):
            tris.append((a[i % na], b[j % nb], a[(i + 1) % na]))
            i += 1
        else:
            tris.append((a[i % na], b[j % nb], b[(j + 1) % nb]))
            j += 1
    return tris


def make_tablecloth() -> tuple[np.ndarray, np.ndarray]:
    """Points (V, 3) [m] and counter-clockwise triangles (T, 3) of the irregular disc."""
    rng = np.random.default_rng(SEED)
    radii = ring_radii()
    points = [np.zeros(3)]
    rings = []  # (vertex ids, their angles) per ring
    for k, r in enumerate(radii):
        n = max(6, round(2 * math.pi * r / spacing(r)))
        phi = 2 * math.pi * (np.arange(n) + ANGLE_JITTER * rng.uniform(-1, 1, n) + rng.uniform()) / n
        theta = np.mod(phi + WARP * np.sin(phi), 2 * math.pi)
        rim = k == len(radii) - 1
        rr = np.full(n, r) if rim else r + RADIUS_JITTER * spacing(r) * rng.uniform(-1, 1, n)
        order = np.argsort(theta)
        theta, rr = theta[order], rr[order]
        ids = np.arange(len(points), len(points) + n)
        points.extend(np.stack([rr * np.cos(theta), rr * np.sin(theta), np.zeros(n)], 1))
        rings.append((ids, theta))
    ids, _ = rings[0]
    tris = [(0, ids[m], ids[(m + 1) % len(ids)]) for m in range(len(ids))]
    for (ia, ta), (ib, tb) in zip(rings[:-1], rings[1:], strict=True):
        tris.extend(stitch(ia, ta, ib, tb))
    return np.array(points), np.array(tris, dtype=np.int64)


def check(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Signed areas [m^2]; raises when a triangle is clockwise or the triangles do not tile the rim polygon."""
    p = points[:, :2]
    e1, e2 = p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]]
    area = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    if area.min() <= 0:
        raise RuntimeError(f"triangle {int(area.argmin())} is not counter-clockwise")
    rim = p[np.hypot(p[:, 0], p[:, 1]) > RADIUS * (1 - 1e-9)]
    rim = rim[np.argsort(np.arctan2(rim[:, 1], rim[:, 0]))]
    polygon = 0.5 * np.sum(rim[:, 0] * np.roll(rim[:, 1], -1) - np.roll(rim[:, 0], -1) * rim[:, 1])
    # positive triangles whose areas sum to the boundary polygon's area cover it exactly once
    if abs(area.sum() - polygon) > 1e-9 * polygon:
        raise RuntimeError(f"triangles cover {area.sum():.9f} m^2, the rim polygon {polygon:.9f} m^2")
    return area


def write_obj(path: Path, points: np.ndarray, tris: np.ndarray) -> None:
    lines = [
        "# irregular round tablecloth, radius 0.3 m, x-y plane, normal +z; generated by tools/make_tablecloth.py",
        f"# {len(points)} vertices, {len(tris)} triangles",
    ]
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in points]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in tris]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str]) -> None:
    out = Path(argv[0]) if argv else DEFAULT_OUT
    points, tris = make_tablecloth()
    area = check(points, tris)
    write_obj(out, points, tris)
    print(f"wrote {out}: {len(points)} vertices, {len(tris)} triangles, area max/min {area.max() / area.min():.1f}")


if __name__ == "__main__":
    main(sys.argv[1:])
