"""Generate ``src/sphcloth/scenes/meshes/cup.obj``: a thick-walled cup, a closed surface for a mesh collider.

The cup is a surface of revolution about z, its base on z = 0, in metres: outer radius ``OUTER_RADIUS``, inner radius
``INNER_RADIUS``, height ``HEIGHT``, an inner floor at ``FLOOR``. Its profile in the (r, z) half-plane runs from the
axis along the base, up the outside, across the rim, down the inside and along the inner floor back to the axis;
revolved in ``SEGMENTS`` steps it is a closed, outward-wound surface (the generator checks that every edge has two
triangles and that the enclosed volume is the wall's, pi (R^2 H - r^2 (H - b)), within the polygon's error). The
walls are thicker than the fluid's smoothing length at the test's resolution (19 mm at 2,048 particles in
``scenes/cup.toml``), so a particle never sees the inside and the outside of a wall at once.

Regenerate (deterministic; byte-identical on every run)::

    .venv/bin/python tools/make_cup.py            # writes src/sphcloth/scenes/meshes/cup.obj
    .venv/bin/python tools/make_cup.py out.obj    # or somewhere else
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

OUTER_RADIUS = 0.105  # [m]
INNER_RADIUS = 0.08  # [m]
HEIGHT = 0.16  # [m]
FLOOR = 0.025  # [m] height of the inner floor: the bottom's thickness
SEGMENTS = 64
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "src" / "sphcloth" / "scenes" / "meshes" / "cup.obj"
PROFILE = [(OUTER_RADIUS, 0.0), (OUTER_RADIUS, HEIGHT), (INNER_RADIUS, HEIGHT), (INNER_RADIUS, FLOOR)]
"""The profile's rings (r, z) [m] between the two points on the axis, (0, 0) first and (0, FLOOR) last."""


def make_cup() -> tuple[np.ndarray, np.ndarray]:
    phi = 2.0 * math.pi * np.arange(SEGMENTS) / SEGMENTS
    rings = [np.stack([r * np.cos(phi), r * np.sin(phi), np.full(SEGMENTS, z)], 1) for r, z in PROFILE]
    points = np.concatenate([[[0.0, 0.0, 0.0]], *rings, [[0.0, 0.0, FLOOR]]])
    j = np.arange(SEGMENTS)
    j1 = (j + 1) % SEGMENTS
    tris = [np.stack([np.zeros(SEGMENTS, int), 1 + j1, 1 + j], 1)]  # the base, seen from below
    for k in range(len(PROFILE) - 1):
        a, b = 1 + k * SEGMENTS, 1 + (k + 1) * SEGMENTS
        tris += [np.stack([a + j, a + j1, b + j1], 1), np.stack([a + j, b + j1, b + j], 1)]
    top, last = len(points) - 1, 1 + (len(PROFILE) - 1) * SEGMENTS
    tris.append(np.stack([np.full(SEGMENTS, top), last + j, last + j1], 1))  # the inner floor, seen from above
    return points, np.concatenate(tris)


def check(points: np.ndarray, tris: np.ndarray) -> None:
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2), "not closed"
    volume = np.einsum("ij,ij->i", points[tris[:, 0]], np.cross(points[tris[:, 1]], points[tris[:, 2]])).sum() / 6
    # a regular polygon of n sides inscribed in radius r has area (n / 2) r^2 sin(2 pi / n)
    polygon = SEGMENTS / 2 * math.sin(2 * math.pi / SEGMENTS)
    expected = polygon * (OUTER_RADIUS**2 * HEIGHT - INNER_RADIUS**2 * (HEIGHT - FLOOR))
    assert abs(volume - expected) < 1e-9, (volume, expected)


def write_obj(path: Path, points: np.ndarray, tris: np.ndarray) -> None:
    lines = ["# thick-walled cup for sphcloth mesh colliders (tools/make_cup.py); metres, z up, outward faces"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in points]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in tris]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str]) -> None:
    out = Path(argv[1]) if len(argv) > 1 else DEFAULT_OUT
    points, tris = make_cup()
    check(points, tris)
    write_obj(out, points, tris)
    print(f"wrote {out}: {len(points)} vertices, {len(tris)} triangles")


if __name__ == "__main__":
    main(sys.argv)
