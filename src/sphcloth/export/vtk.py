"""VTK XML for ParaView (via ``meshio``): ``.vtu`` files per object per output frame and a ``.pvd`` time series each.

    out_dir/vtk/fluid_00000.vtu     vertex cells; point data velocity [m/s] (N, 3), density [kg/m^3], mass [kg]
    out_dir/vtk/cloth<k>_00000.vtu  triangle cells; point data velocity, normal, pinned (uint8), and with wet cloth
                                    water [kg] and wetness (saturation)
    out_dir/vtk/collider<k>_00000.vtu  triangle cells of each collider's surface (its tessellation for analytic shapes)
    out_dir/vtk/fluid.pvd, out_dir/vtk/cloth<k>.pvd, out_dir/vtk/collider<k>.pvd
                                    collections: one DataSet per frame, timestep = time [s]

Open the ``.pvd`` files in ParaView for the animation. Files are written to a temporary name and renamed; the
``.pvd`` is rewritten after every frame, so it always lists whole files only. A resumed run keeps the entries of the
frames before its first.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..recorder import Recorder, atomic_write_bytes
from ._common import atomic_path, cloth_sheets, colliders, vertex_normals


def write_vtu(path: Path, points, cells: list, point_data: dict):
    import meshio

    mesh = meshio.Mesh(np.asarray(points, dtype=np.float32), cells, point_data=point_data)
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format="vtu", binary=True, compression="zlib")


def pvd_bytes(entries: list[tuple[float, str]]) -> bytes:
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">']
    lines.append("  <Collection>")
    for time, name in entries:
        lines.append(f'    <DataSet timestep="{time!r}" group="" part="0" file="{name}"/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    return "\n".join(lines).encode()


def read_pvd(path: Path) -> list[tuple[float, str]]:
    """The (timestep, file) entries of a ``.pvd`` collection, [] when it does not exist."""
    if not path.exists():
        return []
    root = ET.parse(path).getroot()
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


class VtkExporter(Recorder):
    """Writes ``out_dir/vtk`` (see the module docstring)."""

    modules = ("meshio", "meshio.vtu", "meshio._cxml", "meshio._cxml.etree", "xml.etree.ElementTree")

    def begin(self, run_info: dict):
        self.info = run_info
        self.folder = Path(run_info["out_dir"]) / "vtk"
        self.folder.mkdir(parents=True, exist_ok=True)
        start = int(run_info.get("start_frame", 0))
        names = ["fluid", *[f"cloth{k}" for k in range(len(run_info.get("cloth_sheets") or []))]]
        names += [f"collider{k}" for k in range(len(run_info.get("colliders") or []))]
        self.series = {}
        for name in names:
            pattern = re.compile(rf"{name}_(\d+)\.vtu$")
            kept = []
            for time, file in read_pvd(self.folder / f"{name}.pvd") if start > 0 else []:
                match = pattern.search(file)
                if match and int(match.group(1)) < start:
                    kept.append((time, file))
            self.series[name] = kept

    def log_frame(self, frame: dict):
        i = int(frame["frame_index"])
        time = float(frame["time"])
        x = frame["fluid_x"]
        cells = [("vertex", np.arange(len(x), dtype=np.int64).reshape(-1, 1))] if len(x) else []
        point_data = {"velocity": frame["fluid_v"], "density": frame["fluid_rho"], "mass": frame["fluid_mass"]}
        self._write("fluid", i, time, x, cells, point_data)
        for k, points, velocities, tri in cloth_sheets(frame, self.info):
            v0, v1 = self.info["cloth_sheets"][k]["vertices"]
            point_data = {
                "velocity": velocities,
                "normal": vertex_normals(points, tri),
                "pinned": frame["cloth_pinned"][v0:v1].astype(np.uint8),
            }
            if "cloth_water" in frame:  # wet cloth (coupling.wetting): water held [kg] and saturation
                point_data["water"] = frame["cloth_water"][v0:v1]
                point_data["wetness"] = frame["cloth_saturation"][v0:v1].astype(np.float32)
            self._write(f"cloth{k}", i, time, points, [("triangle", tri.astype(np.int64))], point_data)
        for k, _shape, _moves, points, tri in colliders(frame, self.info):
            point_data = {"normal": vertex_normals(points, tri)}
            self._write(f"collider{k}", i, time, points, [("triangle", tri.astype(np.int64))], point_data)

    def _write(self, name: str, i: int, time: float, points, cells, point_data):
        file = f"{name}_{i:05d}.vtu"
        write_vtu(self.folder / file, points, cells, point_data)
        entries = [e for e in self.series[name] if e[1] != file]
        entries.append((time, file))
        self.series[name] = entries
        atomic_write_bytes(self.folder / f"{name}.pvd", pvd_bytes(entries))
