"""Exports (issue 6): USD, PLY and VTK files of a short run read back with independent readers equal the npz frames.

Regression tier: one small run of the shipped ``two-sheets`` scene (an emitter, so the particle count grows every
frame, and two cloth sheets) feeds all three exporters; each file is then read with a reader other than the writer
(``pxr.Usd`` for the stage, ``meshio`` for the PLY files written by ``plyfile``, ``meshio`` and ElementTree for the
VTK files).
"""

import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from sphcloth import cli
from sphcloth.export import BackgroundRecorder, ExportError, make_exporters, parse_export_formats
from sphcloth.recorder import Recorder
from sphcloth.run import Run, run_info, run_scene
from sphcloth.scene import load_scene

FRAMES = 3
SHEETS = 2
PARTICLES = 2048


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    scene = load_scene("two-sheets")
    stats = run_scene(scene, out, frames=FRAMES, particles=PARTICLES, recorders=make_exporters(["usd", "ply", "vtk"]))
    frames = [dict(np.load(out / "frames" / f"frame_{i:05d}.npz")) for i in range(FRAMES)]
    run = Run(scene, particles=PARTICLES)
    stats["sheets"] = run_info(scene, run.model, out, FRAMES)["cloth_sheets"]
    run.close()
    assert len(stats["sheets"]) == SHEETS
    return out, scene, stats, frames


def sheet_range(stats, k):
    sheet = stats["sheets"][k]
    return tuple(sheet["vertices"]), tuple(sheet["triangles"])


def test_run_exports_every_format(exported):
    out, _, _, frames = exported
    assert (out / "sphcloth.usdc").is_file()
    for i in range(FRAMES):
        for name in (f"ply/fluid_{i:05d}.ply", f"ply/cloth1_{i:05d}.ply", f"vtk/cloth1_{i:05d}.vtu"):
            assert (out / name).is_file(), name
    counts = [len(f["fluid_x"]) for f in frames]
    assert counts == sorted(counts) and counts[0] < counts[-1], "the emitter should add particles every frame"
    assert not list(out.rglob(".*tmp*")), "no temporary files are left behind"


def test_usd_stage_metadata_prims_and_values(exported):
    from pxr import Usd, UsdGeom

    out, scene, stats, frames = exported
    stage = Usd.Stage.Open(str(out / "sphcloth.usdc"))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert stage.GetTimeCodesPerSecond() == scene.simulation.frame_rate
    assert stage.GetFramesPerSecond() == scene.simulation.frame_rate
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, FRAMES - 1)
    assert stage.GetDefaultPrim().GetPath() == "/World"
    fluid = UsdGeom.Points(stage.GetPrimAtPath("/World/Fluid"))
    sheets = [UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/Cloth/Sheet{k}")) for k in range(SHEETS)]
    assert fluid and all(sheets)
    assert not stage.GetPrimAtPath(f"/World/Cloth/Sheet{SHEETS}")
    assert fluid.GetPointsAttr().GetTimeSamples() == list(range(FRAMES))
    density = UsdGeom.PrimvarsAPI(fluid).GetPrimvar("density")
    for i, f in enumerate(frames):
        n = len(f["fluid_x"])
        points = np.asarray(fluid.GetPointsAttr().Get(i))
        assert points.shape == (n, 3)
        np.testing.assert_array_equal(points, f["fluid_x"])
        np.testing.assert_array_equal(np.asarray(fluid.GetVelocitiesAttr().Get(i)), f["fluid_v"])
        np.testing.assert_array_equal(np.asarray(density.Get(i)), f["fluid_rho"])
        widths = np.asarray(fluid.GetWidthsAttr().Get(i))
        assert widths.shape == (n,)
        np.testing.assert_allclose(widths, stats["fluid_spacing"], rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(fluid.GetIdsAttr().Get(i)), np.arange(n))
        for k, sheet in enumerate(sheets):
            (v0, v1), _ = sheet_range(stats, k)
            np.testing.assert_array_equal(np.asarray(sheet.GetPointsAttr().Get(i)), f["cloth_x"][v0:v1])
            np.testing.assert_array_equal(np.asarray(sheet.GetVelocitiesAttr().Get(i)), f["cloth_v"][v0:v1])
            normals = np.asarray(sheet.GetNormalsAttr().Get(i))
            assert normals.shape == (v1 - v0, 3)
            np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
        lo, hi = np.asarray(fluid.GetExtentAttr().Get(i))
        np.testing.assert_array_equal(lo, f["fluid_x"].min(0))
        np.testing.assert_array_equal(hi, f["fluid_x"].max(0))
    for k, sheet in enumerate(sheets):
        (v0, v1), (t0, t1) = sheet_range(stats, k)
        tri = frames[0]["cloth_tri"][t0:t1] - v0
        np.testing.assert_array_equal(np.asarray(sheet.GetFaceVertexIndicesAttr().Get()), tri.reshape(-1))
        assert set(np.asarray(sheet.GetFaceVertexCountsAttr().Get())) == {3}


def test_usd_surface_mesh_hook(tmp_path, exported):
    """A frame holding ``surface_vertices``/``surface_faces`` gets a time-sampled /World/FluidSurface mesh."""
    from pxr import Usd, UsdGeom

    from sphcloth.export.usd import UsdExporter

    _, _, _, frames = exported
    info = {"out_dir": tmp_path, "scene": "t", "frame_rate": 24.0, "frames": 2, "spacing": 0.01, "cloth_sheets": []}
    tetra = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float32)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int32)
    exporter = UsdExporter()
    exporter.begin(info)
    for i in range(2):
        frame = {**frames[i], "frame_index": i, "surface_vertices": tetra * (i + 1), "surface_faces": faces[: 3 + i]}
        exporter.log_frame(frame)
    exporter.end()
    stage = Usd.Stage.Open(str(tmp_path / "sphcloth.usdc"))
    surface = UsdGeom.Mesh(stage.GetPrimAtPath("/World/FluidSurface"))
    assert surface and stage.GetTimeCodesPerSecond() == 24.0
    for i in range(2):
        np.testing.assert_array_equal(np.asarray(surface.GetPointsAttr().Get(i)), tetra * (i + 1))
        np.testing.assert_array_equal(np.asarray(surface.GetFaceVertexIndicesAttr().Get(i)), faces[: 3 + i].ravel())


def test_ply_reads_back_with_meshio(exported):
    out, _, stats, frames = exported
    for i, f in enumerate(frames):
        fluid = meshio.read(out / "ply" / f"fluid_{i:05d}.ply")
        np.testing.assert_array_equal(fluid.points, f["fluid_x"])
        velocity = np.stack([fluid.point_data[k] for k in ("vx", "vy", "vz")], axis=1)
        np.testing.assert_array_equal(velocity, f["fluid_v"])
        np.testing.assert_array_equal(fluid.point_data["density"], f["fluid_rho"])
        np.testing.assert_array_equal(fluid.point_data["mass"], f["fluid_mass"])
        for k in range(SHEETS):
            (v0, v1), (t0, t1) = sheet_range(stats, k)
            cloth = meshio.read(out / "ply" / f"cloth{k}_{i:05d}.ply")
            np.testing.assert_array_equal(cloth.points, f["cloth_x"][v0:v1])
            np.testing.assert_array_equal(cloth.cells_dict["triangle"], f["cloth_tri"][t0:t1] - v0)
            velocity = np.stack([cloth.point_data[a] for a in ("vx", "vy", "vz")], axis=1)
            np.testing.assert_array_equal(velocity, f["cloth_v"][v0:v1])
            np.testing.assert_array_equal(cloth.point_data["pinned"].astype(bool), f["cloth_pinned"][v0:v1])


def test_vtk_reads_back_with_meshio_and_pvd_lists_the_frames(exported):
    out, _, stats, frames = exported
    for i, f in enumerate(frames):
        fluid = meshio.read(out / "vtk" / f"fluid_{i:05d}.vtu")
        np.testing.assert_array_equal(fluid.points, f["fluid_x"])
        np.testing.assert_array_equal(fluid.point_data["velocity"], f["fluid_v"])
        np.testing.assert_array_equal(fluid.point_data["density"], f["fluid_rho"])
        assert len(fluid.cells_dict["vertex"]) == len(f["fluid_x"])
        for k in range(SHEETS):
            (v0, v1), (t0, t1) = sheet_range(stats, k)
            cloth = meshio.read(out / "vtk" / f"cloth{k}_{i:05d}.vtu")
            np.testing.assert_array_equal(cloth.points, f["cloth_x"][v0:v1])
            np.testing.assert_array_equal(cloth.cells_dict["triangle"], f["cloth_tri"][t0:t1] - v0)
            np.testing.assert_array_equal(cloth.point_data["velocity"], f["cloth_v"][v0:v1])
    for name in ("fluid", *[f"cloth{k}" for k in range(SHEETS)]):
        sets = list(ET.parse(out / "vtk" / f"{name}.pvd").getroot().iter("DataSet"))
        assert [d.get("file") for d in sets] == [f"{name}_{i:05d}.vtu" for i in range(FRAMES)]
        assert [float(d.get("timestep")) for d in sets] == [float(f["time"]) for f in frames]


def test_background_recorder_copies_frames_and_reraises_errors():
    class Keep(Recorder):
        def begin(self, run_info):
            self.frames = []

        def log_frame(self, frame):
            self.frames.append(frame)

    keep = BackgroundRecorder(Keep(), queue_size=1)
    keep.begin({})
    x = np.zeros(3)
    keep.log_frame({"fluid_x": x, "frame_index": 0})
    x[:] = 1.0  # the caller's buffer is reused (on CPU frame arrays may alias device memory)
    keep.end()
    np.testing.assert_array_equal(keep.inner.frames[0]["fluid_x"], 0.0)

    class Fail(Recorder):
        def log_frame(self, frame):
            raise OSError("disk full")

    fail = BackgroundRecorder(Fail())
    fail.begin({})
    fail.log_frame({"frame_index": 0})
    with pytest.raises(RuntimeError, match="disk full"):
        fail.flush()
    fail.end()


def test_parse_export_formats():
    assert parse_export_formats("usd") == ["usd"]
    assert parse_export_formats("vtk, PLY,vtk") == ["vtk", "ply"]
    with pytest.raises(ExportError, match="--export: 'obj'"):
        parse_export_formats("usd,obj")


def test_cli_unknown_export_format_exits_2(tmp_path, capsys):
    code = cli.main(["run", "pour", "--frames", "1", "--out", str(tmp_path), "--export", "usd,abc"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "--export" in err and "'abc'" in err
    assert not (tmp_path / "frames").exists()
