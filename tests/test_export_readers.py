"""Exports read back by readers that share no code with their writers, the wet cloth's fields included.

- VTU (written by meshio): VTK's own XML reader (``vtkXMLUnstructuredGridReader``), every point array and cell.
- PLY (written by plyfile): plyfile's reader for the header's elements, properties and types, and meshio for values.
- USD (written through pxr's Sdf/UsdGeom): usd-core's validators (``UsdValidation``, which replaced the removed
  ``UsdUtils.ComplianceChecker``) find no error, and every authored attribute of every prim is read back at every
  time sample and compared with the frame it came from; an attribute this test does not know fails it.

The run: the shipped ``wet`` scene at 1,024 particles with its emitter lowered to 12 cm above the towel, so that
water is held in the cloth from the third frame on (``cloth_water``, ``cloth_saturation``).
"""

from __future__ import annotations

import numpy as np
import pytest
from plyfile import PlyData

from sphcloth.export import make_exporters
from sphcloth.run import Run, run_info, run_scene
from sphcloth.scene import load_scene

FRAMES = 5
PARTICLES = 1024


@pytest.fixture(scope="module")
def wet_exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("wet-export")
    scene = load_scene("wet")
    emitter = scene.fluid.emitters[0]
    lowered = emitter.model_copy(update={"position": [emitter.position[0], emitter.position[1], 0.62]})
    scene = scene.model_copy(update={"fluid": scene.fluid.model_copy(update={"emitters": [lowered]})})
    stats = run_scene(scene, out, frames=FRAMES, particles=PARTICLES, recorders=make_exporters(["usd", "ply", "vtk"]))
    frames = [dict(np.load(out / "frames" / f"frame_{i:05d}.npz")) for i in range(FRAMES)]
    run = Run(scene, particles=PARTICLES)
    sheets = run_info(scene, run.model, out, FRAMES)["cloth_sheets"]
    run.close()
    assert len(sheets) == 1
    assert frames[-1]["cloth_water"].max() > 0.0, "the towel must hold water for the wet fields to mean anything"
    assert len(frames[-1]["fluid_x"]) > 0
    return out, stats, sheets, frames


def vtk_points_and_arrays(path):
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    reader = vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    assert not reader.GetErrorCode(), path
    grid = reader.GetOutput()
    points = vtk_to_numpy(grid.GetPoints().GetData()) if grid.GetNumberOfPoints() else np.zeros((0, 3))
    data = grid.GetPointData()
    arrays = {data.GetArrayName(k): vtk_to_numpy(data.GetArray(k)) for k in range(data.GetNumberOfArrays())}
    cells = grid.GetCells()
    connectivity = vtk_to_numpy(cells.GetConnectivityArray()) if grid.GetNumberOfCells() else np.zeros(0)
    offsets = vtk_to_numpy(cells.GetOffsetsArray()) if grid.GetNumberOfCells() else np.zeros(1)
    types = np.array([grid.GetCellType(k) for k in range(grid.GetNumberOfCells())])
    return points, arrays, connectivity, np.diff(offsets), types


def test_vtu_reads_back_with_vtks_own_xml_reader(wet_exported):
    out, _, sheets, frames = wet_exported
    (v0, v1), (t0, t1) = sheets[0]["vertices"], sheets[0]["triangles"]
    for i, f in enumerate(frames):
        points, arrays, connectivity, sizes, types = vtk_points_and_arrays(out / "vtk" / f"fluid_{i:05d}.vtu")
        n = len(f["fluid_x"])
        np.testing.assert_array_equal(points, f["fluid_x"])
        assert set(arrays) == {"velocity", "density", "mass"}
        np.testing.assert_array_equal(arrays["velocity"], f["fluid_v"])
        np.testing.assert_array_equal(arrays["density"], f["fluid_rho"])
        np.testing.assert_array_equal(arrays["mass"], f["fluid_mass"])
        assert len(types) == n and set(types) <= {1} and np.all(sizes == 1)  # VTK_VERTEX
        np.testing.assert_array_equal(connectivity, np.arange(n))
        points, arrays, connectivity, sizes, types = vtk_points_and_arrays(out / "vtk" / f"cloth0_{i:05d}.vtu")
        np.testing.assert_array_equal(points, f["cloth_x"][v0:v1])
        assert {"velocity", "water", "wetness"} <= set(arrays), sorted(arrays)
        np.testing.assert_array_equal(arrays["velocity"], f["cloth_v"][v0:v1])
        np.testing.assert_array_equal(arrays["water"], f["cloth_water"][v0:v1])
        np.testing.assert_array_equal(arrays["wetness"], f["cloth_saturation"][v0:v1].astype(np.float32))
        assert set(types) == {5} and np.all(sizes == 3)  # VTK_TRIANGLE
        np.testing.assert_array_equal(connectivity.reshape(-1, 3), f["cloth_tri"][t0:t1] - v0)
    # the water read back is the water the run held: some vertex wet in the last frame
    assert arrays["water"].max() > 0.0 and arrays["wetness"].max() > 0.0


def test_ply_header_and_values_read_back_with_plyfile_and_meshio(wet_exported):
    import meshio

    out, _, sheets, frames = wet_exported
    (v0, v1), (t0, t1) = sheets[0]["vertices"], sheets[0]["triangles"]
    for i, f in enumerate(frames):
        ply = PlyData.read(str(out / "ply" / f"fluid_{i:05d}.ply"))
        assert [e.name for e in ply.elements] == ["vertex"] and not ply.text and ply.byte_order == "<"
        vertex = ply["vertex"].data
        assert vertex.dtype.names == ("x", "y", "z", "vx", "vy", "vz", "density", "mass")
        assert all(vertex.dtype[k] == np.dtype("<f4") for k in vertex.dtype.names)
        np.testing.assert_array_equal(np.stack([vertex[a] for a in "xyz"], 1), f["fluid_x"])
        np.testing.assert_array_equal(np.stack([vertex["v" + a] for a in "xyz"], 1), f["fluid_v"])
        np.testing.assert_array_equal(vertex["density"], f["fluid_rho"])
        np.testing.assert_array_equal(vertex["mass"], f["fluid_mass"])
        np.testing.assert_array_equal(meshio.read(out / "ply" / f"fluid_{i:05d}.ply").points, f["fluid_x"])
        path = out / "ply" / f"cloth0_{i:05d}.ply"
        ply = PlyData.read(str(path))
        assert [e.name for e in ply.elements] == ["vertex", "face"]
        vertex, face = ply["vertex"].data, ply["face"].data
        assert vertex.dtype.names == ("x", "y", "z", "nx", "ny", "nz", "vx", "vy", "vz", "pinned")
        assert vertex.dtype["pinned"] == np.dtype("u1")
        x = np.stack([vertex[a] for a in "xyz"], 1)
        np.testing.assert_array_equal(x, f["cloth_x"][v0:v1])
        np.testing.assert_array_equal(np.stack([vertex["v" + a] for a in "xyz"], 1), f["cloth_v"][v0:v1])
        np.testing.assert_array_equal(vertex["pinned"].astype(bool), f["cloth_pinned"][v0:v1])
        tri = np.stack(face["vertex_indices"])
        np.testing.assert_array_equal(tri, f["cloth_tri"][t0:t1] - v0)
        # the normals are unit and face the way the triangles wind (area-weighted face normals, recomputed here)
        normals = np.stack([vertex["n" + a] for a in "xyz"], 1).astype(np.float64)
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
        xd = x.astype(np.float64)
        face_n = np.cross(xd[tri[:, 1]] - xd[tri[:, 0]], xd[tri[:, 2]] - xd[tri[:, 0]])
        summed = np.zeros_like(xd)
        for k in range(3):
            np.add.at(summed, tri[:, k], face_n)
        assert np.all((summed * normals).sum(1) > 0.0)
        mesh = meshio.read(path)
        np.testing.assert_array_equal(mesh.points, f["cloth_x"][v0:v1])
        np.testing.assert_array_equal(mesh.cells_dict["triangle"], tri)


# every attribute the exporter authors, by prim: how it is checked against the frame (None: structure, checked below)
FLUID_ATTRIBUTES = {"extent", "ids", "points", "primvars:density", "velocities", "widths"}
SHEET_ATTRIBUTES = {
    "doubleSided", "extent", "faceVertexCounts", "faceVertexIndices", "normals", "points", "primvars:wetness",
    "subdivisionScheme", "velocities",
}  # fmt: skip


def test_usd_passes_the_validators_and_every_attribute_reads_back(wet_exported):
    from pxr import Usd, UsdGeom, UsdValidation

    out, stats, sheets, frames = wet_exported
    path = str(out / "sphcloth.usdc")
    stage = Usd.Stage.Open(path)
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert len(validators) > 10
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    assert not errors, [(e.GetName(), e.GetMessage()) for e in errors]
    prims = {str(p.GetPath()): p for p in stage.Traverse()}
    assert set(prims) == {"/World", "/World/Fluid", "/World/Cloth", "/World/Cloth/Sheet0"}
    authored = {
        name: {a.GetName() for a in prim.GetAttributes() if a.HasAuthoredValue()} for name, prim in prims.items()
    }
    assert authored == {
        "/World": set(),
        "/World/Cloth": set(),
        "/World/Fluid": FLUID_ATTRIBUTES,
        "/World/Cloth/Sheet0": SHEET_ATTRIBUTES,
    }
    fluid, sheet = prims["/World/Fluid"], prims["/World/Cloth/Sheet0"]
    (v0, v1), (t0, t1) = sheets[0]["vertices"], sheets[0]["triangles"]
    for prim, names in ((fluid, FLUID_ATTRIBUTES), (sheet, SHEET_ATTRIBUTES)):
        for name in names:
            attribute = prim.GetAttribute(name)
            samples = attribute.GetTimeSamples()
            assert samples in ([], list(range(FRAMES))), (prim.GetPath(), name, samples)
    for i, f in enumerate(frames):
        value = lambda prim, name: np.asarray(prim.GetAttribute(name).Get(i))  # noqa: E731, B023
        np.testing.assert_array_equal(value(fluid, "points"), f["fluid_x"])
        np.testing.assert_array_equal(value(fluid, "velocities"), f["fluid_v"])
        np.testing.assert_array_equal(value(fluid, "primvars:density"), f["fluid_rho"])
        np.testing.assert_array_equal(value(fluid, "ids"), np.arange(len(f["fluid_x"])))
        assert value(fluid, "widths").shape == (len(f["fluid_x"]),)
        np.testing.assert_allclose(value(fluid, "widths"), stats["fluid_spacing"], rtol=1e-6)
        np.testing.assert_array_equal(value(fluid, "extent"), [f["fluid_x"].min(0), f["fluid_x"].max(0)])
        x = f["cloth_x"][v0:v1]
        np.testing.assert_array_equal(value(sheet, "points"), x)
        np.testing.assert_array_equal(value(sheet, "velocities"), f["cloth_v"][v0:v1])
        np.testing.assert_array_equal(value(sheet, "extent"), [x.min(0), x.max(0)])
        np.testing.assert_allclose(np.linalg.norm(value(sheet, "normals"), axis=1), 1.0, atol=1e-5)
        np.testing.assert_array_equal(value(sheet, "primvars:wetness"), f["cloth_saturation"][v0:v1].astype(np.float32))
    mesh = UsdGeom.Mesh(sheet)
    np.testing.assert_array_equal(
        np.asarray(mesh.GetFaceVertexIndicesAttr().Get()), (frames[0]["cloth_tri"][t0:t1] - v0).ravel()
    )
    assert set(np.asarray(mesh.GetFaceVertexCountsAttr().Get())) == {3}
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none and mesh.GetDoubleSidedAttr().Get()
    assert UsdGeom.PrimvarsAPI(mesh).GetPrimvar("wetness").GetInterpolation() == UsdGeom.Tokens.vertex
    assert np.asarray(mesh.GetPrim().GetAttribute("primvars:wetness").Get(FRAMES - 1)).max() > 0.0
