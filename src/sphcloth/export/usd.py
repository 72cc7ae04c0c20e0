"""USD export: one ``out_dir/sphcloth.usdc`` stage per run, a time sample per output frame.

Layout (``/World`` is the default prim; metres (``metersPerUnit = 1``), Z up, ``timeCodesPerSecond`` and
``framesPerSecond`` = the frame rate, time code = frame index):

    /World/Fluid        UsdGeomPoints: points [m], velocities [m/s], widths [m] (= the particle spacing, the
                        particle diameter), ids (creation index), primvars:density [kg/m^3]; the particle count may
                        change from frame to frame (emitters), every time-sampled array has that frame's length.
    /World/Cloth/Sheet<k>  UsdGeomMesh, double sided: static topology, time-sampled points [m], velocities [m/s] and
                        vertex normals; with wet cloth, primvars:wetness (per vertex: water held / capacity, 0 dry,
                        1 saturated, a little above where water gathers to drip).
    /World/Colliders/Collider<k>  UsdGeomMesh of each collider's surface (its tessellation for analytic shapes):
                        static topology; points [m] time-sampled for a moving collider, a default value otherwise.
    /World/FluidSurface UsdGeomMesh, only for frames whose dict holds ``surface_vertices`` (M, 3) [m] and
                        ``surface_faces`` (F, 3) (a surface reconstruction, e.g. ``--surface``): time-sampled points,
                        topology and normals.

The stage is kept in memory and saved atomically (exported to a temporary file, then renamed) by ``flush`` (called
before every checkpoint) and ``end``; a run resumed from frame k reopens the file and replaces samples from k on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..recorder import Recorder
from ._common import atomic_path, cloth_sheets, colliders, vertex_normals

USD_FILE = "sphcloth.usdc"


def _extent(points: np.ndarray):
    from pxr import Vt

    if len(points) == 0:
        return Vt.Vec3fArray.FromNumpy(np.zeros((2, 3), dtype=np.float32))
    return Vt.Vec3fArray.FromNumpy(np.stack([points.min(0), points.max(0)]).astype(np.float32))


class UsdExporter(Recorder):
    """Writes the run as one USD stage (see the module docstring)."""

    modules = ("pxr.Tf", "pxr.Sdf", "pxr.Usd", "pxr.UsdGeom", "pxr.Vt", "pxr.Gf")

    def begin(self, run_info: dict):
        from pxr import Sdf, Usd, UsdGeom

        self.info = run_info
        self.path = Path(run_info["out_dir"]) / USD_FILE
        self.start = int(run_info.get("start_frame", 0))
        self.last_frame = self.start - 1
        layer = Sdf.Layer.CreateAnonymous(".usdc")
        if self.start > 0 and self.path.exists():
            layer.TransferContent(Sdf.Layer.FindOrOpen(str(self.path)))
        self.stage = Usd.Stage.Open(layer)
        stage = self.stage
        rate = float(run_info["frame_rate"])
        stage.SetTimeCodesPerSecond(rate)
        stage.SetFramesPerSecond(rate)
        stage.SetStartTimeCode(0)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        world = UsdGeom.Xform.Define(stage, "/World")
        stage.SetDefaultPrim(world.GetPrim())
        stage.SetMetadata("comment", f"sphcloth run of scene '{run_info['scene']}'")
        self.fluid = UsdGeom.Points.Define(stage, "/World/Fluid")
        self.density = UsdGeom.PrimvarsAPI(self.fluid).CreatePrimvar(
            "density", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex
        )
        self.sheets = []
        if run_info.get("cloth_sheets"):
            UsdGeom.Scope.Define(stage, "/World/Cloth")
        for k in range(len(run_info.get("cloth_sheets") or [])):
            self.sheets.append(UsdGeom.Mesh.Define(stage, f"/World/Cloth/Sheet{k}"))
        self.colliders = []
        if run_info.get("colliders"):
            UsdGeom.Scope.Define(stage, "/World/Colliders")
        for k in range(len(run_info.get("colliders") or [])):
            self.colliders.append(UsdGeom.Mesh.Define(stage, f"/World/Colliders/Collider{k}"))
        self.surface = None
        self.last_count = None
        self._clear_from(self.start)

    def _clear_from(self, start: int):
        """Drop time samples at frames >= start (left by a run that went on past its last checkpoint)."""
        for prim in self.stage.Traverse():
            for attr in prim.GetAttributes():
                for t in attr.GetTimeSamples():
                    if t >= start:
                        attr.ClearAtTime(t)
        samples = [t for p in self.stage.Traverse() for a in p.GetAttributes() for t in a.GetTimeSamples()]
        self.last_frame = int(max(samples)) if samples else -1

    def log_frame(self, frame: dict):
        from pxr import Sdf, Usd, UsdGeom, Vt

        t = float(frame["frame_index"])
        x = np.ascontiguousarray(frame["fluid_x"], dtype=np.float32)
        n = len(x)
        self.fluid.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(x), t)
        self.fluid.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(frame["fluid_v"])), t)
        self.density.Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(frame["fluid_rho"], dtype=np.float32)), t)
        self.fluid.GetExtentAttr().Set(_extent(x), t)
        if n != self.last_count:
            # held values: widths and ids change only with the count, so they are sampled only then
            widths = np.full(n, self.info["spacing"], dtype=np.float32)
            self.fluid.GetWidthsAttr().Set(Vt.FloatArray.FromNumpy(widths), t)
            self.fluid.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
            self.fluid.GetIdsAttr().Set(Vt.Int64Array.FromNumpy(np.arange(n, dtype=np.int64)), t)
            self.last_count = n
        for k, points, velocities, tri in cloth_sheets(frame, self.info):
            mesh = self.sheets[k]
            if not mesh.GetFaceVertexIndicesAttr().HasAuthoredValue():
                mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(tri), 3, dtype=np.int32)))
                mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(tri.reshape(-1).astype(np.int32)))
                mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
                mesh.GetDoubleSidedAttr().Set(True)
                mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
            p = np.ascontiguousarray(points, dtype=np.float32)
            mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p), t)
            mesh.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(velocities)), t)
            mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(vertex_normals(p, tri)), t)
            mesh.GetExtentAttr().Set(_extent(p), t)
            if "cloth_saturation" in frame:
                v0, v1 = self.info["cloth_sheets"][k]["vertices"]
                wetness = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
                    "wetness", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex
                )
                wetness.Set(
                    Vt.FloatArray.FromNumpy(np.ascontiguousarray(frame["cloth_saturation"][v0:v1], np.float32)), t
                )
        for k, _shape, moves, points, tri in colliders(frame, self.info):
            mesh = self.colliders[k]
            first = not mesh.GetFaceVertexIndicesAttr().HasAuthoredValue()
            if first:
                mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(tri), 3, dtype=np.int32)))
                mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(tri.reshape(-1).astype(np.int32)))
                mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
            if moves or first:
                p = np.ascontiguousarray(points, dtype=np.float32)
                when = t if moves else Usd.TimeCode.Default()
                mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p), when)
                mesh.GetExtentAttr().Set(_extent(p), when)
        if "surface_vertices" in frame and "surface_faces" in frame:
            self._log_surface(frame, t)
        self.last_frame = max(self.last_frame, int(t))

    def _log_surface(self, frame: dict, t: float):
        """The hook for a fluid surface mesh: topology and points both time-sampled (they change every frame)."""
        from pxr import UsdGeom, Vt

        if self.surface is None:
            self.surface = UsdGeom.Mesh.Define(self.stage, "/World/FluidSurface")
            self.surface.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
            self.surface.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        p = np.ascontiguousarray(frame["surface_vertices"], dtype=np.float32)
        faces = np.asarray(frame["surface_faces"], dtype=np.int32).reshape(-1, 3)
        self.surface.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p), t)
        self.surface.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)), t)
        self.surface.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(faces.reshape(-1)), t)
        self.surface.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(vertex_normals(p, faces)), t)
        self.surface.GetExtentAttr().Set(_extent(p), t)

    def flush(self):
        """Save the stage as it is (atomically)."""
        self.stage.SetEndTimeCode(max(self.last_frame, 0))
        with atomic_path(self.path) as tmp:
            if not self.stage.GetRootLayer().Export(str(tmp)):
                raise OSError(f"could not write {tmp}")

    def end(self):
        if getattr(self, "stage", None) is not None:
            self.flush()
            self.stage = None
