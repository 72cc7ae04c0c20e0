"""Untangling crossed sheets: a global intersection analysis that tells the contact solve which side is the right one.

The contact solve (``collision.cloth``) keeps each pair on the side it had at the step's start, so sheets that are
crossed (given so by a scene, or crossed where the solve could not prevent it) stay crossed: their contacts hold the
crossing in place. After Baraff, Witkin and Kass, *Untangling cloth* (SIGGRAPH 2003), the crossing is found and a
side is chosen for the vertices caught in it:

1. Every cloth edge that passes through a triangle of another cloth is found (``collision.intersections``: the BVH
   and the float64 segment-triangle test).
2. For each pair of cloths (A, B), A's mesh less its edges through B falls into pieces where the intersection path
   closes a region of A (or runs from A's border to its border): every piece but the largest is on the wrong side
   of B. The same is done for B against A, and the side with the fewer vertices caught is chosen (the smaller move).
3. The caught vertices are given B's sheet and the side of B that A's largest piece is on where the path cuts it
   (the majority over the crossing edges' outer ends, B's triangles being consistently wound). The contact solve
   then pushes each caught vertex toward that side of B's triangles (through them) instead of keeping it where it
   was, and leaves alone the other pairs between the caught vertices and B, which would hold the crossing; the
   crossing path shrinks step by step until none is left.

Crossings of a cloth with itself are counted (``cloth_intersections``) but not untangled. The analysis runs on the
host, every ``UNTANGLE_EVERY`` steps, and only where two cloths or more collide.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .intersections import ClothIntersections

UNTANGLE_EVERY = 20
"""Steps between two analyses: a crossing region's side is kept that long, the contacts' step limit moving its
vertices at most 5 thicknesses in that time."""


@wp.struct
class ClothSides:
    """The untangling's verdict for the contact solve: each vertex's cloth it is caught on the wrong side of
    (``sheet``, -1 for none) and the side of that cloth's triangles it is to reach (``side``, +1 or -1)."""

    sheet: wp.array(dtype=int)
    side: wp.array(dtype=float)


def caught_regions(x, tri, edges, vertex_sheet, crossing_tri):
    """Step 2 and 3 of the module notes on the host: (vertices (K,), the sheet each is caught against (K,), the side
    of that sheet's triangles each is to reach (K,))."""
    crossing = np.flatnonzero(crossing_tri >= 0)
    own = vertex_sheet[edges[crossing, 0]]
    other = vertex_sheet[tri[crossing_tri[crossing], 0]]
    options = {}
    for a, b in sorted(set(zip(own.tolist(), other.tolist(), strict=True))):
        cut = crossing[(own == a) & (other == b)]
        region, side = _region_of(a, x, tri, edges, vertex_sheet, cut, crossing_tri[cut])
        if len(region):
            key = (min(a, b), max(a, b))
            if key not in options or len(region) < len(options[key][0]):
                options[key] = (region, b, side)
    if not options:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    vertices = np.concatenate([r for r, _, _ in options.values()])
    sheets = np.concatenate([np.full(len(r), b) for r, b, _ in options.values()])
    sides = np.concatenate([np.full(len(r), s, float) for r, _, s in options.values()])
    return vertices, sheets, sides


def _region_of(sheet, x, tri, edges, vertex_sheet, cut, cut_tri):
    """The vertices of ``sheet`` cut off from its largest piece by its edges ``cut`` (through the triangles
    ``cut_tri`` of one other cloth), and the side of those triangles the largest piece is on."""
    from scipy.sparse import coo_matrix  # imported on the main thread first by ClothUntangle
    from scipy.sparse.csgraph import connected_components

    vertices = np.flatnonzero(vertex_sheet == sheet)
    index = np.full(len(vertex_sheet), -1)
    index[vertices] = np.arange(len(vertices))
    keep = np.ones(len(edges), bool)
    keep[cut] = False
    mine = keep & (vertex_sheet[edges[:, 0]] == sheet)
    e = index[edges[mine]]
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(vertices),) * 2)
    count, label = connected_components(graph, directed=False)
    if count < 2:
        return np.zeros(0, np.int64), 0.0
    main = np.argmax(np.bincount(label))
    region = vertices[label != main]
    # the side of the cut triangles that the crossing edges' ends in the largest piece lie on
    ends = edges[cut]
    outer = np.where(label[index[ends[:, 0]]] == main, ends[:, 0], ends[:, 1])
    a, b, c = (x[tri[cut_tri, k]] for k in range(3))
    normal = np.cross(b - a, c - a)
    side = 1.0 if np.sum(np.sign(np.einsum("ij,ij->i", x[outer] - a, normal))) >= 0 else -1.0
    return region, side


class ClothUntangle:
    """The analysis for one Simulator's cloths (two or more that collide): its BVH over a copy of the positions,
    the edges' crossing triangles and the verdict (``sides``) the contact solve reads."""

    def __init__(self, ctx):
        import scipy.sparse.csgraph  # noqa: F401 - on the main thread, where the model is built

        m, d = ctx.model, ctx.device
        self.ctx = ctx
        self.tri_np = np.asarray(m.cloth_tri_np, np.int64)
        self.vertex_sheet_np = m.cloth_vertex_sheet.numpy().astype(np.int64)
        self.intersections = ClothIntersections(m.cloth_tri_np, m.cloth_vertex_count, d, self.vertex_sheet_np)
        self.edges_np = self.intersections.edges_np.astype(np.int64)
        self.sides = ClothSides()
        self.sides.sheet = wp.full(m.cloth_vertex_count, -1, dtype=int, device=d)
        self.sides.side = wp.zeros(m.cloth_vertex_count, dtype=float, device=d)
        self.caught = 0
        """Vertices caught on the wrong side at the last analysis."""

    def state_arrays(self) -> dict:
        """The verdict, kept until the next analysis: a resumed run goes on with it (``contracts.Checkpointed``)."""
        return {"sheet": self.sides.sheet, "side": self.sides.side}

    def state_values(self) -> dict:
        return {"caught": self.caught}

    def load_state(self, values: dict) -> None:
        self.caught = int(values["caught"])

    def update(self, state_in):
        """Steps 1-3 of the module notes at ``state_in``'s cloth positions (host work; not under a CUDA capture)."""
        self.intersections.check(state_in.cloth_x)
        crossing_tri = self.intersections.other_tri.numpy()
        if self.caught == 0 and not np.any(crossing_tri >= 0):
            return
        sheet = np.full(len(self.vertex_sheet_np), -1, np.int32)
        side = np.zeros(len(self.vertex_sheet_np), np.float32)
        x = self.intersections.x.numpy().astype(np.float64)
        vertices, sheets, sides = caught_regions(x, self.tri_np, self.edges_np, self.vertex_sheet_np, crossing_tri)
        sheet[vertices], side[vertices] = sheets, sides
        self.sides.sheet.assign(sheet)
        self.sides.side.assign(side)
        self.caught = len(vertices)
