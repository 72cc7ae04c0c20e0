"""Cloth from triangle mesh files (sphcloth.cloth.mesh): readers, placement, springs, masses, pins, validation."""

import collections
import importlib.util
import math
from pathlib import Path

import meshio
import numpy as np
import pytest

from sphcloth.cloth.mesh import ClothMesh, build_mesh, max_stable_dt_mesh, read_mesh
from sphcloth.cloth.sheet import ClothSheet, build_sheet, max_stable_dt, rotation_matrix

ROOT = Path(__file__).resolve().parents[1]
TABLECLOTH = ROOT / "src" / "sphcloth" / "scenes" / "meshes" / "tablecloth.obj"


def small_mesh():
    """A 3 x 3 vertex patch (8 triangles) with a bump, all coordinates dyadic so every format stores them exactly."""
    ii, jj = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    z = np.where((ii == 1) & (jj == 1), 0.125, 0.0)
    points = np.stack([ii.ravel() * 0.25, jj.ravel() * 0.5, z.ravel()], axis=1)
    tris = []
    for i in range(2):
        for j in range(2):
            a, b, c, d = 3 * i + j, 3 * (i + 1) + j, 3 * (i + 1) + j + 1, 3 * i + j + 1
            tris += [(a, b, c), (a, c, d)]
    return points, np.array(tris)


def write_obj(path, points, faces):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in points]
    lines += ["f " + " ".join(str(v + 1) for v in f) for f in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_usd(path, points, tris, parent_ops=None, left_handed=False):
    from pxr import Gf, Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(path))
    xf = UsdGeom.Xform.Define(stage, "/World")
    if parent_ops:
        xf.AddTranslateOp().Set(Gf.Vec3d(*parent_ops[0]))
        xf.AddScaleOp().Set(Gf.Vec3f(*parent_ops[1]))
    mesh = UsdGeom.Mesh.Define(stage, "/World/Cloth")
    mesh.GetPointsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in points]))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray([len(t) for t in tris]))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray([int(v) for t in tris for v in t]))
    if left_handed:
        mesh.GetOrientationAttr().Set(UsdGeom.Tokens.leftHanded)
    stage.GetRootLayer().Save()
    return path


def edge_counter(tri):
    return collections.Counter(tuple(sorted((int(t[a]), int(t[b])))) for t in tri for a, b in ((0, 1), (1, 2), (2, 0)))


def spring_set(b, k):
    sel = b.spring_k == k
    return {tuple(sorted(p)) for p in zip(b.spring_i[sel].tolist(), b.spring_j[sel].tolist(), strict=True)}


def test_obj_ply_stl_usd_read_the_same_mesh(tmp_path):
    # reference: the arrays written; STL stores unshared facets, so its points are matched back by position
    points, tris = small_mesh()
    m = meshio.Mesh(points, [("triangle", tris)])
    for suffix in ("obj", "ply"):
        meshio.write(tmp_path / f"m.{suffix}", m)
        p, t = read_mesh(tmp_path / f"m.{suffix}")
        np.testing.assert_array_equal(p, points)
        np.testing.assert_array_equal(t, tris)
    for binary in (True, False):
        meshio.write(tmp_path / "m.stl", m, binary=binary)
        p, t = read_mesh(tmp_path / "m.stl")
        match = np.argmin(np.linalg.norm(p[:, None, :] - points[None, :, :], axis=2), axis=1)
        np.testing.assert_array_equal(p, points[match])
        np.testing.assert_array_equal(match[t], tris)
    for suffix in ("usda", "usdc", "usd"):
        p, t = read_mesh(write_usd(tmp_path / f"m.{suffix}", points, tris))
        np.testing.assert_array_equal(p, points)
        np.testing.assert_array_equal(t, tris)


def test_polygons_are_fan_triangulated(tmp_path):
    # reference: fan (0, i, i + 1) of each polygon, in the file's order
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [-0.5, 0.5, 0]], float)
    _, t = read_mesh(write_obj(tmp_path / "q.obj", square, [(0, 1, 2, 3)]))
    np.testing.assert_array_equal(t, [[0, 1, 2], [0, 2, 3]])
    _, t = read_mesh(write_usd(tmp_path / "p.usda", square, [(0, 1, 2, 3, 4)]))
    np.testing.assert_array_equal(t, [[0, 1, 2], [0, 2, 3], [0, 3, 4]])


def test_usd_applies_local_to_world_transform_and_handedness(tmp_path):
    # reference: parent translate (1, 2, 3) after scale 2 maps p to 2 p + (1, 2, 3); leftHanded reverses the winding
    points, tris = small_mesh()
    p, t = read_mesh(write_usd(tmp_path / "x.usda", points, tris, parent_ops=((1, 2, 3), (2, 2, 2)), left_handed=True))
    np.testing.assert_allclose(p, 2 * points + [1, 2, 3], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(t, tris[:, [0, 2, 1]])


def test_total_mass_is_areal_density_times_area():
    # reference: shoelace area of the file's triangles (x-y plane), times scale^2
    points, tris = read_mesh(TABLECLOTH)
    p = points[:, :2]
    e1, e2 = p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    b = build_mesh(ClothMesh(path=TABLECLOTH, scale=2.0, areal_density=0.3))
    assert b.mass.sum() == pytest.approx(0.3 * area * 4.0, rel=1e-12)
    assert b.mass.min() > 0


def test_tablecloth_springs_match_brute_force_and_euler():
    # reference: edges counted by a Python Counter; Euler's formula for a disc V - E + F = 1 and 3 F = 2 E - B
    _, tris = read_mesh(TABLECLOTH)
    b = build_mesh(ClothMesh(path=TABLECLOTH, stretch_stiffness=1000.0, shear_stiffness=500.0))
    count = edge_counter(b.tri)
    border = sum(1 for c in count.values() if c == 1)
    V, F = len(b.x), len(b.tri)
    E = V + F - 1
    assert len(count) == E and 3 * F == 2 * E - border
    assert spring_set(b, 1000.0) == set(count) and np.sum(b.spring_k == 1000.0) == E
    # shear: for each interior edge, the third vertices of its two triangles
    third = collections.defaultdict(list)
    for t in b.tri.tolist():
        for k in range(3):
            third[tuple(sorted((t[(k + 1) % 3], t[(k + 2) % 3])))].append(t[k])
    expected = {tuple(sorted(v)) for v in third.values() if len(v) == 2}
    assert np.sum(b.spring_k == 500.0) == E - border
    assert spring_set(b, 500.0) == expected


def test_rest_lengths_are_placed_edge_lengths():
    # reference: placement redone by hand, x = (p * s) R^T shifted so the bbox centre lands on center
    points, _ = read_mesh(TABLECLOTH)
    s, rot, c = np.array([1.5, 0.5, 1.0]), (30.0, -20.0, 75.0), np.array([0.1, -0.2, 0.7])
    q = (points * s) @ rotation_matrix(rot).T
    q += c - (q.min(0) + q.max(0)) / 2
    b = build_mesh(
        ClothMesh(
            path=TABLECLOTH,
            scale=tuple(s),
            rotation=rot,
            center=tuple(c),
            stretch_stiffness=1000.0,
            shear_stiffness=500.0,
        )
    )
    np.testing.assert_allclose(b.x, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.spring_rest, np.linalg.norm(q[b.spring_j] - q[b.spring_i], axis=1), rtol=1e-12)
    # the longest stretch spring is the centroid spacing
    assert b.centroid_spacing == pytest.approx(b.spring_rest[b.spring_k == 1000.0].max(), rel=1e-12)


def test_placement_centre_scale_rotation_and_frame():
    # reference: a radius-0.3 disc in x-y with +z normal; Rx(90 deg) maps +z to -y
    b = build_mesh(ClothMesh(path=TABLECLOTH, scale=(2.0, 1.0, 1.0), center=(1.0, 2.0, 3.0), rotation=(90, 0, 0)))
    lo, hi = b.x.min(0), b.x.max(0)
    np.testing.assert_allclose((lo + hi) / 2, [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(hi - lo, [1.2, 0.0, 0.6], atol=1e-3)
    np.testing.assert_allclose(b.normal, [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(b.center, [1, 2, 3])
    # axes: orthonormal, right-handed, normal last; the long (x) axis first since x was stretched twice
    np.testing.assert_allclose(b.axes.T @ b.axes, np.eye(3), atol=1e-12)
    assert np.linalg.det(b.axes) == pytest.approx(1.0)
    np.testing.assert_allclose(b.axes[:, 2], b.normal)
    assert abs(b.axes[0, 0]) == pytest.approx(1.0, abs=1e-6)
    assert b.size == pytest.approx((1.2, 0.6), abs=1e-3)


def test_pins_by_index_and_by_box(tmp_path):
    # reference: pinned = listed file vertices, plus vertices inside the placed box (bounds included)
    points, tris = small_mesh()
    path = write_obj(tmp_path / "m.obj", points, tris)
    b = build_mesh(ClothMesh(path=path, pin_vertices=[0, 8]))
    assert np.flatnonzero(b.pinned).tolist() == [0, 8]
    # placed at the origin, the patch spans x in [-0.25, 0.25]: the box takes the x = -0.25 column exactly
    b = build_mesh(ClothMesh(path=path, pin_vertices=[4], pin_box=((-0.25, -1, -1), (-0.25, 1, 1))))
    assert np.flatnonzero(b.pinned).tolist() == [0, 1, 2, 4]


def test_unused_vertices_are_dropped_and_pins_follow_file_indices(tmp_path):
    # reference: an unreferenced vertex 0 shifts every other vertex down by one; pins still name file indices
    points, tris = small_mesh()
    path = write_obj(tmp_path / "m.obj", np.concatenate([[[9.0, 9.0, 9.0]], points]), tris + 1)
    b = build_mesh(ClothMesh(path=path, pin_vertices=[9]))
    assert len(b.x) == 9 and np.flatnonzero(b.pinned).tolist() == [8]


def test_orientation_made_consistent_keeping_the_first_triangle(tmp_path):
    # reference: every interior directed edge appears once each way; triangle 0 keeps the file's winding
    points, tris = small_mesh()
    scrambled = tris.copy()
    scrambled[[1, 4, 5, 7]] = scrambled[[1, 4, 5, 7]][:, [0, 2, 1]]
    b = build_mesh(ClothMesh(path=write_obj(tmp_path / "m.obj", points, scrambled)))
    np.testing.assert_array_equal(b.tri, tris)
    flipped = scrambled.copy()
    flipped[0] = flipped[0][[0, 2, 1]]
    b = build_mesh(ClothMesh(path=write_obj(tmp_path / "f.obj", points, flipped)))
    np.testing.assert_array_equal(b.tri, tris[:, [0, 2, 1]])
    np.testing.assert_allclose(b.normal, -build_mesh(ClothMesh(path=tmp_path / "m.obj")).normal)


def test_moebius_strip_builds(tmp_path):
    # reference: a non-orientable strip cannot be made consistent; it must still build (8 quads, 16 triangles)
    n = 8
    a = 2 * np.pi * np.arange(n) / n
    pts = []
    for s in (-0.1, 0.1):
        r = 1 + s * np.cos(a / 2)
        pts.append(np.stack([r * np.cos(a), r * np.sin(a), s * np.sin(a / 2)], 1))
    pts = np.concatenate(pts)
    tris = []
    for i in range(n):
        j = (i + 1) % n
        lo, hi = (j, j + n) if j else (n, 0)  # the half twist swaps the strip's sides at the seam
        tris += [(i, lo, hi), (i, hi, i + n)]
    b = build_mesh(ClothMesh(path=write_obj(tmp_path / "moebius.obj", pts, tris)))
    assert len(b.tri) == 2 * n and np.all(b.mass > 0)


def test_shipped_tablecloth_is_an_irregular_oriented_manifold_disc(tmp_path):
    # reference: the generator's own description (tools/make_tablecloth.py): disc r = 0.3 m, +z normal, >= 10:1 areas
    points, tris = read_mesh(TABLECLOTH)
    assert 1500 <= len(tris) <= 3000
    np.testing.assert_allclose(points[:, 2], 0.0)
    assert np.hypot(points[:, 0], points[:, 1]).max() == pytest.approx(0.3, abs=1e-9)
    count = edge_counter(tris)
    assert max(count.values()) == 2
    directed = collections.Counter((int(t[a]), int(t[b])) for t in tris for a, b in ((0, 1), (1, 2), (2, 0)))
    assert max(directed.values()) == 1  # each interior edge once in each direction: consistently oriented
    e1, e2 = points[tris[:, 1]] - points[tris[:, 0]], points[tris[:, 2]] - points[tris[:, 0]]
    area = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert area.min() > 0 and area.max() / area.min() >= 10
    V, E, F = len(points), len(count), len(tris)
    assert V - E + F == 1  # a disc
    border_vertices = {v for e, c in count.items() if c == 1 for v in e}
    assert np.allclose(np.hypot(*points[sorted(border_vertices), :2].T), 0.3)
    # the file is what the deterministic generator writes
    spec = importlib.util.spec_from_file_location("make_tablecloth", ROOT / "tools" / "make_tablecloth.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    gen.main([str(tmp_path / "again.obj")])
    assert (tmp_path / "again.obj").read_bytes() == TABLECLOTH.read_bytes()


def test_grid_sheet_as_mesh_matches_build_sheet(tmp_path):
    # reference: sheet.build_sheet of a 5 x 4 sheet, its x and tri exported to OBJ. Checked: same vertices, masses
    # totalling density * area, same triangles and border flags; mesh stretch springs = the sheet's adjacent springs
    # plus its diagonals that are triangle edges (v00-v11); the sheet's other diagonals (v10-v01) are among the mesh's
    # shear springs, which number one per quad plus one per interior grid edge; same max_stable_dt on the sheet.
    sheet = ClothSheet(resolution=(5, 4), size=(0.4, 0.3), pin="none", stretch_stiffness=800.0, shear_stiffness=300.0)
    g = build_sheet(sheet)
    path = write_obj(tmp_path / "grid.obj", g.x, g.tri)
    b = build_mesh(
        ClothMesh(path=path, areal_density=sheet.areal_density, stretch_stiffness=800.0, shear_stiffness=300.0)
    )
    nx, ny = sheet.resolution
    np.testing.assert_allclose(b.x, g.x, atol=1e-12)
    assert b.mass.sum() == pytest.approx(g.mass.sum(), rel=1e-12) == sheet.areal_density * 0.4 * 0.3
    np.testing.assert_array_equal(b.tri, g.tri)
    np.testing.assert_array_equal(b.tri_boundary, g.tri_boundary)
    adjacent, diagonal, tri_edges = spring_set(g, 800.0), spring_set(g, 300.0), set(edge_counter(g.tri))
    assert spring_set(b, 800.0) == adjacent | (diagonal & tri_edges)
    assert len(diagonal & tri_edges) == len(diagonal - tri_edges) == (nx - 1) * (ny - 1)
    assert diagonal - tri_edges <= spring_set(b, 300.0)
    interior_grid_edges = len(adjacent) - 2 * (nx - 1) - 2 * (ny - 1)
    assert np.sum(b.spring_k == 300.0) == (nx - 1) * (ny - 1) + interior_grid_edges
    np.testing.assert_allclose(b.normal, [0, 0, 1])
    assert b.size == pytest.approx((0.4, 0.3)) and b.resolution is None
    assert max_stable_dt_mesh(g) == pytest.approx(max_stable_dt(sheet), rel=1e-12)


def test_max_stable_dt_mesh_is_worst_unpinned_vertex():
    # reference: the docstring's bound, dt = sqrt(3) / max over unpinned v of sqrt(2 * sum k / m), by a Python loop
    b = build_mesh(ClothMesh(path=TABLECLOTH, pin_box=((-1, -1, -1), (-0.25, 1, 1))))
    k = collections.defaultdict(float)
    for i, j, s in zip(b.spring_i.tolist(), b.spring_j.tolist(), b.spring_k.tolist(), strict=True):
        k[i] += s
        k[j] += s
    omega = max(math.sqrt(2 * k[v] / b.mass[v]) for v in range(len(b.x)) if not b.pinned[v])
    assert max_stable_dt_mesh(b) == pytest.approx(math.sqrt(3) / omega, rel=1e-12)
    b.pinned[:] = True
    assert max_stable_dt_mesh(b) == math.inf


def _bad_files(tmp_path):
    """(field, fragment the message must hold, ClothMesh, build keywords) for each refusal."""
    pts, tris = small_mesh()
    good = write_obj(tmp_path / "good.obj", pts, tris)
    (tmp_path / "junk.ply").write_bytes(b"ply\nformat nonsense\n\x00\x01")
    (tmp_path / "junk.usda").write_text("#usda 1.0\n(\n this is not usd\n")
    empty_stage = tmp_path / "empty.usda"
    empty_stage.write_text('#usda 1.0\ndef Xform "World"\n{\n}\n')
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    (tmp_path / "m.xyz").write_text("0 0 0\n")
    flat = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], float)
    fin = pts.copy()
    fin[3, 1] = np.inf
    fan3 = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    return [
        ("mesh", "nothere.obj' does not exist", ClothMesh(path=tmp_path / "nothere.obj"), {}),
        ("mesh", "unsupported format '.xyz'", ClothMesh(path=tmp_path / "m.xyz"), {}),
        ("mesh", "junk.ply' could not be read: ", ClothMesh(path=tmp_path / "junk.ply"), {}),
        ("mesh", "junk.usda' could not be read: ", ClothMesh(path=tmp_path / "junk.usda"), {}),
        ("mesh", "no UsdGeom.Mesh prim", ClothMesh(path=empty_stage), {}),
        ("mesh", "points.obj' has no triangles", ClothMesh(path=tmp_path / "points.obj"), {}),
        ("mesh", "refers to vertex 9", ClothMesh(path=write_obj(tmp_path / "oob.obj", pts, [(0, 1, 9)])), {}),
        ("mesh", "vertex 3 has a non-finite", ClothMesh(path=write_obj(tmp_path / "inf.obj", fin, tris)), {}),
        ("mesh", "triangle 1 (vertices 0, 1, 2) is degenerate",
         ClothMesh(path=write_obj(tmp_path / "deg.obj", flat, [(0, 1, 3), (0, 1, 2)])), {}),
        ("mesh", "edge (0, 1) is shared by 3 triangles",
         ClothMesh(path=write_obj(tmp_path / "nm.obj", fan3, [(0, 1, 2), (1, 0, 3), (0, 1, 4)])), {}),
        ("mesh", "triangles 0 and 8 are duplicates",
         ClothMesh(path=write_obj(tmp_path / "dup.obj", pts, [*tris, tris[0][::-1]])), {}),
        ("mesh", "9 vertices, more than the limit of 5", ClothMesh(path=good), {"mesh_vertex_count_limit": 5}),
        ("pin_vertices", "9 is not a vertex index", ClothMesh(path=good, pin_vertices=[9]), {}),
        ("pin_vertices", "-1 is not a vertex index", ClothMesh(path=good, pin_vertices=[-1]), {}),
        ("pin_box", "[2, 2, 2] to [3, 3, 3] holds no vertex", ClothMesh(path=good, pin_box=((2, 2, 2), (3, 3, 3))), {}),
        ("pin_box", "is above upper", ClothMesh(path=good, pin_box=((1, 1, 1), (0, 0, 0))), {}),
        ("scale", "-1.0 must be positive", ClothMesh(path=good, scale=-1.0), {}),
        ("areal_density", "0.0 must be a positive number", ClothMesh(path=good, areal_density=0.0), {}),
    ]  # fmt: skip


def test_every_refusal_is_one_line_naming_the_field(tmp_path):
    # reference: spec of build_mesh/read_mesh errors: ValueError, one line, "<field>: ..." naming the value
    for field, fragment, mesh, kwargs in _bad_files(tmp_path):
        with pytest.raises(ValueError) as info:
            build_mesh(mesh, **kwargs)
        msg = str(info.value)
        assert "\n" not in msg, msg
        assert msg.startswith(f"{field}: "), msg
        assert fragment in msg, msg
