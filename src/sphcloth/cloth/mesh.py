"""Cloth from a triangle mesh file: the same ``BuiltSheet`` as sheet.build_sheet, for any manifold surface.

A user's mesh (OBJ, PLY, STL through meshio; USD through pxr) is placed (scaled, rotated, its bounding-box centre
moved to ``center``), made consistently oriented, and given Harada 2007's two kinds of springs (Fig. 2, eq. 4) in
their mesh form: a stretch spring along every edge, and a shear spring across every interior edge between the two
vertices opposite it (on a grid sheet's quads this is exactly the second diagonal). Vertex masses are lumped: each
triangle's mass (area [m^2] * areal density [kg/m^2]) goes a third to each of its vertices.

Every problem with the file or the fields raises ``ValueError`` with one line that starts with the field's name.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import re
from pathlib import Path

import numpy as np

from .sheet import BuiltSheet, rotation_matrix
from .spec import PlacedClothSpec

MESH_VERTEX_COUNT_LIMIT = 2_000_000  # vertices or triangles; beyond this the numpy topology work needs gigabytes
MESHIO_FORMATS = {".obj": "obj", ".ply": "ply", ".stl": "stl"}
USD_SUFFIXES = (".usd", ".usda", ".usdc")
DEGENERATE_AREA = 1e-12  # of the bounding-box diagonal squared


@dataclasses.dataclass
class ClothMesh(PlacedClothSpec):
    """Cloth from the triangle mesh at ``path`` (already resolved by the caller).

    The file's vertices are scaled by ``scale`` (one factor or one per axis), turned by ``rotation`` (Euler angles in
    degrees as in sheet.rotation_matrix) and moved so that their axis-aligned bounding-box centre lies at ``center``
    [m]. ``areal_density`` [kg/m^2] sets the lumped vertex masses; ``stretch_stiffness`` and ``shear_stiffness`` [N/m]
    are k_adj and k_diag of eq. 4 (along the edges / across the interior edges); ``damping`` [1/s] as in ClothSheet.
    ``pin_vertices`` are indices into the file's vertices; ``pin_box`` = (lower, upper) [m], applied after placement,
    pins every vertex inside it (bounds included). The cloth model's fields, ``self_collision``, ``thickness`` [m]
    and ``friction`` as in ClothSheet.
    """

    path: str | Path
    scale: float | tuple[float, float, float] = 1.0
    pin_vertices: list[int] = dataclasses.field(default_factory=list)
    pin_box: tuple | None = None


class _Unreadable(Exception):
    """A reader's own reason why a file holds no usable mesh (it becomes the 'could not be read' line)."""


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    # pxr's errors wrap each message in "Error in '<function>' at line N in file <source> : '<message>'"
    messages = re.findall(r"Error in '[^']*' at line \d+ in file \S+ : '(.*?)'(?= Error in |$)", text)
    return "; ".join(messages) or text or type(error).__name__


def _fmt(v) -> str:
    return "[" + ", ".join(f"{float(c):.6g}" for c in np.ravel(v)) + "]"


def _fan(faces: np.ndarray) -> np.ndarray:
    """Triangles (0, i, i + 1) of polygons given as rows of equal length n >= 3 (exact for convex polygons)."""
    n = faces.shape[1]
    return np.concatenate([faces[:, [0, i, i + 1]] for i in range(1, n - 1)]) if n > 3 else faces


def _read_meshio(path: Path, file_format: str) -> tuple[np.ndarray, np.ndarray]:
    import meshio

    # the format's own reader: meshio.read prints and calls sys.exit on a bad file instead of raising;
    # the STL reader's binary-size probe overflows harmlessly on ASCII files
    with np.errstate(over="ignore"):
        m = getattr(meshio, file_format).read(str(path))
    tris = []
    for block in m.cells:
        kind = block.type
        if kind in ("vertex", "line"):
            continue  # points and polylines carry no cloth area
        if kind not in ("triangle", "quad", "polygon"):
            raise _Unreadable(f"cells of type '{kind}' are not polygons (only triangles, quads and polygons are)")
        faces = block.data if isinstance(block.data, np.ndarray) and block.data.ndim == 2 else None
        if faces is None:  # ragged polygon lists: fan each one
            tris.extend(_fan(np.asarray(f, np.int64)[None, :]) for f in block.data if len(f) >= 3)
        elif faces.shape[1] >= 3:
            tris.append(_fan(faces.astype(np.int64)))
    points = np.asarray(m.points, np.float64)
    if points.ndim != 2 or points.shape[1] < 2:
        raise _Unreadable(f"points have shape {points.shape}, not (n, 3)")
    if points.shape[1] == 2:  # planar formats store x, y only
        points = np.concatenate([points, np.zeros((len(points), 1))], axis=1)
    return points[:, :3], np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)


def _read_usd(path: Path) -> tuple[np.ndarray, np.ndarray]:
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise _Unreadable("USD could not open the stage")
    prim = next((p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)), None)
    if prim is None:
        raise _Unreadable("the stage has no UsdGeom.Mesh prim")
    mesh = UsdGeom.Mesh(prim)
    # the earliest time sample, or the default value when there are none: the mesh as it starts
    time = Usd.TimeCode.EarliestTime()
    points = np.array(mesh.GetPointsAttr().Get(time) or [], np.float64).reshape(-1, 3)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get(time) or [], np.int64)
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(time) or [], np.int64)
    if counts.sum() != len(indices):
        raise _Unreadable(f"{prim.GetPath()}: faceVertexCounts add up to {counts.sum()}, not {len(indices)} indices")
    if np.any(counts < 3):
        raise _Unreadable(f"{prim.GetPath()}: face {int(np.argmax(counts < 3))} has fewer than 3 vertices")
    start = np.cumsum(counts) - counts
    per_face = counts - 2
    face = np.repeat(np.arange(len(counts)), per_face)
    corner = np.arange(per_face.sum()) - np.repeat(np.cumsum(per_face) - per_face, per_face) + 1
    s = start[face]
    tris = np.stack([indices[s], indices[s + corner], indices[s + corner + 1]], axis=1)
    if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
        tris = tris[:, [0, 2, 1]]  # clockwise faces: reverse so the normal follows the right-hand rule
    # USD matrices act on row vectors: world = [p, 1] @ M
    xf = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time), np.float64)
    return points @ xf[:3, :3] + xf[3, :3], tris


def read_mesh(path, *, mesh_vertex_count_limit: int = MESH_VERTEX_COUNT_LIMIT) -> tuple[np.ndarray, np.ndarray]:
    """Points (V, 3) float64 in the file's units and triangles (T, 3) int64 of a mesh file.

    OBJ, PLY and STL go through meshio, USD (.usd, .usda, .usdc) through pxr (the first UsdGeom.Mesh prim, with its
    local-to-world transform applied). Quads and polygons are fan-triangulated. Refuses (ValueError, ``mesh: ...``)
    missing, unreadable or unsupported files, files without triangles or with more than ``mesh_vertex_count_limit``
    vertices or triangles, triangle indices outside the vertex list, and non-finite coordinates.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"mesh: '{path}' does not exist")
    suffix = path.suffix.lower()
    if suffix not in MESHIO_FORMATS and suffix not in USD_SUFFIXES:
        known = ", ".join([*MESHIO_FORMATS, *USD_SUFFIXES])
        raise ValueError(f"mesh: '{path}' has an unsupported format '{path.suffix}' (use one of {known})")
    try:
        points, tris = _read_usd(path) if suffix in USD_SUFFIXES else _read_meshio(path, MESHIO_FORMATS[suffix])
    except Exception as e:  # any reader failure, whatever its type, is one line naming the file
        raise ValueError(f"mesh: '{path}' could not be read: {_one_line(e)}") from e
    for what, n in (("vertices", len(points)), ("triangles", len(tris))):
        if n > mesh_vertex_count_limit:
            raise ValueError(f"mesh: '{path}' has {n} {what}, more than the limit of {mesh_vertex_count_limit}")
    if len(tris) == 0:
        raise ValueError(f"mesh: '{path}' has no triangles")
    bad = (tris < 0) | (tris >= len(points))
    if bad.any():
        t = int(np.argmax(bad.any(axis=1)))
        v = int(tris[t][bad[t]][0])
        raise ValueError(f"mesh: '{path}' triangle {t} refers to vertex {v}, but the file has {len(points)} vertices")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        v = int(np.argmin(finite))
        raise ValueError(f"mesh: '{path}' vertex {v} has a non-finite coordinate {_fmt(points[v])}")
    return points, tris


def _vector(name: str, value, length: int = 3) -> np.ndarray:
    try:
        v = np.broadcast_to(np.asarray(value, np.float64), (length,)).copy()
    except (ValueError, TypeError):
        raise ValueError(f"{name}: {value!r} is not {length} numbers") from None
    if not np.isfinite(v).all():
        raise ValueError(f"{name}: {value!r} is not finite")
    return v


def _unique_rows(rows: np.ndarray, **kwargs):
    """np.unique(rows, axis=0) for non-negative int rows, through one int64 key per row when that cannot overflow
    (row-wise unique sorts structured records, which is slower); the rows come back sorted either way."""
    rows = rows.astype(np.int64)
    base = int(rows.max()) + 1 if rows.size else 1
    if base ** rows.shape[1] >= 2**63:
        out = np.unique(rows, axis=0, **kwargs)
        return (out[0], *(o.ravel() for o in out[1:])) if kwargs else out
    key = np.zeros(len(rows), np.int64)
    for c in range(rows.shape[1]):
        key = key * base + rows[:, c]
    out = np.unique(key, **kwargs)
    keys = out[0] if kwargs else out
    unique = np.stack([keys // base ** (rows.shape[1] - 1 - c) % base for c in range(rows.shape[1])], axis=1)
    return (unique, *out[1:]) if kwargs else unique


def mesh_edges(tri: np.ndarray):
    """Unique undirected edges, and for each of the 3T edge slots (slot k*T + t: the edge of triangle t opposite its
    vertex k, ordered as sheet.py orders them) its edge id; plus each edge's triangle count."""
    slots = np.concatenate([tri[:, [1, 2]], tri[:, [2, 0]], tri[:, [0, 1]]])
    edges, inverse, counts = _unique_rows(np.sort(slots, axis=1), return_inverse=True, return_counts=True)
    return edges, inverse, counts, slots


def orient_triangles(tri: np.ndarray) -> np.ndarray:
    """Triangles flipped so that every interior edge is traversed in opposite directions by its two triangles.

    Breadth-first over shared edges, starting each connected piece at its lowest-index triangle, which keeps the
    file's winding. A non-orientable surface (a Moebius strip) keeps the orientation of its spanning tree.
    """
    n = len(tri)
    _, inverse, counts, slots = mesh_edges(tri)
    occurrence = np.argsort(inverse, kind="stable")
    first = np.cumsum(counts) - counts
    shared = first[counts == 2]
    s1, s2 = occurrence[shared], occurrence[shared + 1]
    t1, t2 = s1 % n, s2 % n
    # the same direction in both triangles means exactly one of them must be flipped
    same = slots[s1, 0] == slots[s2, 0]
    a = np.concatenate([t1, t2])
    b = np.concatenate([t2, t1])
    flip_rel = np.concatenate([same, same])
    order = np.argsort(a, kind="stable")
    a, b, flip_rel = a[order], b[order], flip_rel[order]
    start = np.searchsorted(a, np.arange(n + 1))
    nbr, rel = b.tolist(), flip_rel.tolist()
    flip = np.zeros(n, bool)
    seen = np.zeros(n, bool)
    for seed in range(n):
        if seen[seed]:
            continue
        seen[seed] = True
        queue = collections.deque([seed])
        while queue:
            t = queue.popleft()
            ft = flip[t]
            for m in range(start[t], start[t + 1]):
                u = nbr[m]
                if not seen[u]:
                    seen[u] = True
                    flip[u] = ft ^ rel[m]
                    queue.append(u)
    out = tri.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


def _frame(x: np.ndarray, cross: np.ndarray):
    """Unit normal (area-weighted mean triangle normal), axes (in-plane principal axes, normal last) and in-plane
    extent [m]."""
    centered = x - x.mean(axis=0)
    cov = centered.T @ centered
    normal = cross.sum(axis=0)
    if np.linalg.norm(normal) <= 1e-9 * np.abs(cross).sum():
        normal = np.linalg.eigh(cov)[1][:, 0]  # closed or folded shut: the direction of least spread
    normal = normal / np.linalg.norm(normal)
    p = np.eye(3) - np.outer(normal, normal)
    values, vectors = np.linalg.eigh(p @ cov @ p)
    a1 = vectors[:, 2]
    if values[2] <= 0.0:  # no in-plane spread at all: any direction across the normal
        a1 = np.cross(normal, np.eye(3)[np.argmin(np.abs(normal))])
    a1 = a1 - a1.dot(normal) * normal
    a1 /= np.linalg.norm(a1)
    a1 *= np.sign(a1[np.argmax(np.abs(a1))])  # eigenvector signs are arbitrary: make the result reproducible
    a2 = np.cross(normal, a1)  # a1 x a2 = normal: right-handed
    axes = np.stack([a1, a2, normal], axis=1)
    along = centered @ axes[:, :2]
    size = tuple(float(s) for s in along.max(axis=0) - along.min(axis=0))
    return normal, axes, size


def build_mesh(mesh: ClothMesh, *, mesh_vertex_count_limit: int = MESH_VERTEX_COUNT_LIMIT) -> BuiltSheet:
    """Place the mesh and give it springs, masses, pins, border flags and a frame (see the module docstring).

    Vertices no triangle uses are dropped (they would have no mass), so ``BuiltSheet.x`` may be shorter than the
    file's vertex list; ``pin_vertices`` still index the file's vertices. ``resolution`` is None (no grid).
    """
    path = Path(mesh.path)
    scale = _vector("scale", mesh.scale)
    if np.any(scale <= 0):
        raise ValueError(f"scale: {mesh.scale!r} must be positive")
    center = _vector("center", mesh.center)
    R = rotation_matrix(_vector("rotation", mesh.rotation))
    if not (math.isfinite(mesh.areal_density) and mesh.areal_density > 0):
        raise ValueError(f"areal_density: {mesh.areal_density!r} must be a positive number of kg/m^2")
    points, tris = read_mesh(path, mesh_vertex_count_limit=mesh_vertex_count_limit)
    n_file = len(points)

    used = np.unique(tris)
    new_index = np.full(n_file, -1, np.int64)
    new_index[used] = np.arange(len(used))
    tri = new_index[tris]
    placed = (points[used] * scale) @ R.T
    x = placed - (placed.min(axis=0) + placed.max(axis=0)) / 2 + center

    def file_ids(t: int) -> str:
        return ", ".join(str(int(v)) for v in tris[t])

    cross = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    diagonal = np.linalg.norm(x.max(axis=0) - x.min(axis=0))
    degenerate = area <= DEGENERATE_AREA * diagonal**2
    if degenerate.any():
        t = int(np.argmax(degenerate))
        raise ValueError(f"mesh: '{path}' triangle {t} (vertices {file_ids(t)}) is degenerate (area {area[t]:.3g} m^2)")
    _, first, dup_inverse = _unique_rows(np.sort(tri, axis=1), return_index=True, return_inverse=True)
    dup = first[dup_inverse] != np.arange(len(tri))
    if dup.any():
        t = int(np.argmax(dup))
        t0 = int(first[dup_inverse[t]])
        raise ValueError(f"mesh: '{path}' triangles {t0} and {t} are duplicates (vertices {file_ids(t)})")
    edges, _, counts, _ = mesh_edges(tri)
    if counts.max() > 2:
        e = int(np.argmax(counts > 2))
        a, b = (int(used[v]) for v in edges[e])
        raise ValueError(
            f"mesh: '{path}' edge ({a}, {b}) is shared by {counts[e]} triangles; cloth must be a manifold surface "
            "(at most two triangles per edge)"
        )

    pinned = np.zeros(len(x), bool)
    for v in mesh.pin_vertices:
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 0 <= v < n_file:
            raise ValueError(f"pin_vertices: {v!r} is not a vertex index of '{path}' (0 to {n_file - 1})")
        if new_index[v] < 0:
            raise ValueError(f"pin_vertices: vertex {v} of '{path}' belongs to no triangle")
        pinned[new_index[v]] = True
    if mesh.pin_box is not None:
        try:
            lower, upper = (_vector("pin_box", c) for c in mesh.pin_box)
        except (ValueError, TypeError):
            raise ValueError(f"pin_box: {mesh.pin_box!r} is not (lower, upper), two sets of 3 numbers") from None
        if np.any(lower > upper):
            raise ValueError(f"pin_box: lower {_fmt(lower)} is above upper {_fmt(upper)} on some axis")
        inside = np.all((x >= lower) & (x <= upper), axis=1)
        if not inside.any():
            raise ValueError(
                f"pin_box: {_fmt(lower)} to {_fmt(upper)} holds no vertex of '{path}' (placed, it spans "
                f"{_fmt(x.min(axis=0))} to {_fmt(x.max(axis=0))})"
            )
        pinned |= inside

    tri = orient_triangles(tri)
    cross = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
    edges, inverse, counts, _ = mesh_edges(tri)
    # the edge opposite vertex k of a triangle is on the cloth's border when no other triangle shares it
    border = (counts[inverse] == 1).reshape(3, -1).T
    tri_boundary = (border * np.array([1, 2, 4])).sum(axis=1).astype(np.int32)

    # shear: across each interior edge, between the vertices opposite it in its two triangles
    occurrence = np.argsort(inverse, kind="stable")
    shared = (np.cumsum(counts) - counts)[counts == 2]
    opposite = tri.T.ravel()  # slot k*T + t -> vertex k of triangle t, the one opposite that slot's edge
    shear = np.stack([opposite[occurrence[shared]], opposite[occurrence[shared + 1]]], axis=1)
    pairs = np.concatenate([edges, shear])
    spring_i, spring_j = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    stiff = np.concatenate(
        [np.full(len(edges), float(mesh.stretch_stiffness)), np.full(len(shear), float(mesh.shear_stiffness))]
    )

    area = 0.5 * np.linalg.norm(cross, axis=1)
    mass = np.bincount(tri.ravel(), weights=np.repeat(area * mesh.areal_density / 3.0, 3), minlength=len(x))
    edge_length = np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1)
    normal, axes, size = _frame(x, cross)
    return BuiltSheet(
        x=x,
        mass=mass,
        pinned=pinned,
        tri=tri.astype(np.int32),
        tri_boundary=tri_boundary,
        spring_i=spring_i,
        spring_j=spring_j,
        spring_rest=np.linalg.norm(x[spring_j] - x[spring_i], axis=1),
        spring_k=stiff,
        damping=float(mesh.damping),
        centroid_spacing=float(edge_length.max()),
        resolution=None,
        normal=normal,
        center=center,
        axes=axes,
        size=size,
    )


def max_stable_dt_mesh(built: BuiltSheet) -> float:
    """Largest stable step [s] of a built cloth (mesh or grid) in contact with fluid, from its real springs.

    As sheet.max_stable_dt, per vertex: Verlet is stable while omega dt < 2; a vertex's springs give
    omega^2 <= 2 * sum(k over its springs) [N/m] / m_vertex [kg] (Gershgorin bound on the stiffness matrix row over
    the mass), and a fluid contact, a spring with omega_c dt = 1 (eq. 7), adds in quadrature, so
    dt = sqrt(3) / omega_max with omega_max over the unpinned vertices. Infinite when no unpinned vertex has a spring.
    """
    n = len(built.x)
    k_sum = np.bincount(built.spring_i, weights=built.spring_k, minlength=n)
    k_sum += np.bincount(built.spring_j, weights=built.spring_k, minlength=n)
    free = ~np.asarray(built.pinned, bool) & (k_sum > 0)
    if not free.any():
        return math.inf
    omega2 = 2.0 * k_sum[free] / built.mass[free]
    return math.sqrt(3.0) / math.sqrt(float(omega2.max()))
