"""PLY sequences (binary little endian, via ``plyfile``), one file per object per output frame.

    out_dir/ply/fluid_00000.ply    element vertex: x y z [m], vx vy vz [m/s], density [kg/m^3], mass [kg] (float32)
    out_dir/ply/cloth<k>_00000.ply element vertex: x y z, nx ny nz (unit vertex normal), vx vy vz, pinned (uint8);
                                   element face: vertex_indices (list of 3 int32, indexing that sheet's vertices)

Blender (stop-motion / mesh-sequence importers), Houdini and MeshLab read these. Every file is written to a
temporary name and renamed, so a killed run leaves only whole files.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..recorder import Recorder, atomic_write_bytes
from ._common import cloth_sheets, vertex_normals


def _ply_bytes(elements) -> bytes:
    from plyfile import PlyData

    buffer = io.BytesIO()
    PlyData(elements, text=False, byte_order="<").write(buffer)
    return buffer.getvalue()


def fluid_ply(frame: dict) -> bytes:
    from plyfile import PlyElement

    x, v = frame["fluid_x"], frame["fluid_v"]
    names = ("x", "y", "z", "vx", "vy", "vz", "density", "mass")
    rows = np.empty(len(x), dtype=[(name, "<f4") for name in names])
    for k in range(3):
        rows["xyz"[k]] = x[:, k]
        rows["v" + "xyz"[k]] = v[:, k]
    rows["density"] = frame["fluid_rho"]
    rows["mass"] = frame["fluid_mass"]
    return _ply_bytes([PlyElement.describe(rows, "vertex")])


def cloth_ply(points, velocities, tri, pinned) -> bytes:
    from plyfile import PlyElement

    normals = vertex_normals(points, tri)
    names = ("x", "y", "z", "nx", "ny", "nz", "vx", "vy", "vz")
    rows = np.empty(len(points), dtype=[*[(name, "<f4") for name in names], ("pinned", "u1")])
    for k, axis in enumerate("xyz"):
        rows[axis] = points[:, k]
        rows["n" + axis] = normals[:, k]
        rows["v" + axis] = velocities[:, k]
    rows["pinned"] = pinned
    faces = np.empty(len(tri), dtype=[("vertex_indices", "<i4", (3,))])
    faces["vertex_indices"] = tri
    return _ply_bytes([PlyElement.describe(rows, "vertex"), PlyElement.describe(faces, "face")])


class PlyExporter(Recorder):
    """Writes ``out_dir/ply/*.ply`` (see the module docstring)."""

    modules = ("plyfile",)

    def begin(self, run_info: dict):
        self.info = run_info
        self.folder = Path(run_info["out_dir"]) / "ply"
        self.folder.mkdir(parents=True, exist_ok=True)

    def log_frame(self, frame: dict):
        i = int(frame["frame_index"])
        atomic_write_bytes(self.folder / f"fluid_{i:05d}.ply", fluid_ply(frame))
        for k, points, velocities, tri in cloth_sheets(frame, self.info):
            v0, v1 = self.info["cloth_sheets"][k]["vertices"]
            data = cloth_ply(points, velocities, tri, frame["cloth_pinned"][v0:v1])
            atomic_write_bytes(self.folder / f"cloth{k}_{i:05d}.ply", data)
