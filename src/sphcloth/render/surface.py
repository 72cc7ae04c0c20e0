"""The fluid surface. Two methods, chosen by name (``SURFACE_METHODS``, ``make_surface_mesher``): ``splashsurf``
(the default, ``splashsurf.py``) and ``colour-field``, this module's own: a smoothed colour field of the particles on
a node grid, meshed by Warp's marching cubes.

The colour field is c(x) = sum_j V_j W(|x - x_j|, R) with the rest volume V_j = s^3 of a particle of spacing s and
the poly6 kernel W(r, R) = 315 / (64 pi R^3) (1 - r^2 / R^2)^3 of radius R = ``radius_ratio`` s (Müller, Charypar,
Gross 2003, eq. 20). Inside the bulk c is about 1 and far from the fluid it is 0; the surface is its 0.5 level set
(the "colour field" of Zhu & Bridson 2005 in its simplest form, without their anisotropy). The grid spans the fluid's
bounding box padded by R, so the surface closes, with a node spacing of ``node_ratio`` s, coarsened if the box would
hold more than ``max_nodes`` nodes. Marching cubes is ``warp.geometry.IsoSurfaceMarchingCubes``, which runs on CPU
and CUDA alike in Warp 1.19.

Limitations: blobby at the particle scale (isotropic kernel), and thin sheets thinner than about one spacing vanish.
splashsurf smooths those bumps away at about the same cost or less (``benchmarks/surface.py``), hence the default.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import warp as wp

from ..recorder import Recorder, atomic_write_bytes
from . import SURFACE_METHODS


@wp.kernel
def compute_surface_field(
    grid: wp.uint64,
    fluid_x: wp.array(dtype=wp.vec3),
    lower: wp.vec3,
    node_spacing: float,
    radius: float,
    particle_volume: float,
    field: wp.array3d(dtype=float),
):
    """Colour field c at each grid node [dimensionless], poly6 kernel of radius ``radius`` [m]."""
    i, j, k = wp.tid()
    x = lower + wp.vec3(float(i), float(j), float(k)) * node_spacing
    r2 = radius * radius
    coefficient = 315.0 / (64.0 * wp.pi * r2 * radius)
    c = float(0.0)
    query = wp.hash_grid_query(grid, x, radius)
    p = int(0)
    while wp.hash_grid_query_next(query, p):
        d2 = wp.length_sq(x - fluid_x[p])
        if d2 < r2:
            q = 1.0 - d2 / r2
            c += q * q * q
    field[i, j, k] = c * coefficient * particle_volume


class SurfaceMesher:
    """Turns a frame's fluid particles into a triangle mesh of the fluid surface.

    Args:
        spacing: particle spacing s [m].
        radius_ratio: kernel radius R / s.
        node_ratio: grid node spacing / s.
        threshold: level of the colour field taken as the surface.
        max_nodes: largest grid; the node spacing grows to stay under it.
        device: Warp device of the field and marching cubes (default: CPU, where the frames live).
    """

    def __init__(
        self,
        spacing: float,
        *,
        radius_ratio: float = 2.0,
        node_ratio: float = 0.6,
        threshold: float = 0.5,
        max_nodes: int = 8_000_000,
        device: str = "cpu",
    ):
        self.spacing = float(spacing)
        self.radius = radius_ratio * self.spacing
        self.node_spacing = node_ratio * self.spacing
        self.threshold = float(threshold)
        self.max_nodes = int(max_nodes)
        self.device = device
        wp.init()
        self.hash_grid = wp.HashGrid(64, 64, 64, device=device)

    def extract(self, fluid_x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (vertices (M, 3) float32 [m], triangles (K, 3) int32) of the surface around ``fluid_x`` (N, 3)."""
        fluid_x = np.asarray(fluid_x, dtype=np.float32)
        if len(fluid_x) == 0:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
        pad = self.radius + 2.0 * self.node_spacing
        lower = fluid_x.min(0) - pad
        upper = fluid_x.max(0) + pad
        node = self.node_spacing
        extent = upper - lower
        count = np.prod(extent / node + 1.0)
        if count > self.max_nodes:
            node *= (count / self.max_nodes) ** (1.0 / 3.0)
        shape = tuple(int(math.ceil(e / node)) + 1 for e in extent)
        points = wp.array(fluid_x, dtype=wp.vec3, device=self.device)
        self.hash_grid.build(points, self.radius)
        field = wp.zeros(shape, dtype=float, device=self.device)
        wp.launch(
            compute_surface_field,
            dim=shape,
            inputs=[self.hash_grid.id, points, wp.vec3(*lower.tolist()), node, self.radius, self.spacing**3],
            outputs=[field],
            device=self.device,
        )
        from warp.geometry import IsoSurfaceMarchingCubes

        top = lower + node * (np.array(shape) - 1)
        verts, indices = IsoSurfaceMarchingCubes.extract(
            field, self.threshold, lower=tuple(lower.tolist()), upper=tuple(top.tolist())
        )
        # Warp's marching cubes winds its triangles inwards (a ball's signed volume came out negative): turned outwards,
        # as the PLY files' readers expect
        triangles = indices.numpy().reshape(-1, 3)[:, ::-1].astype(np.int32)
        return verts.numpy().astype(np.float32), np.ascontiguousarray(triangles)


def make_surface_mesher(spacing: float, method: str = SURFACE_METHODS[0]):
    """The mesher of ``method`` (``SURFACE_METHODS``) for particles of spacing ``spacing`` [m]: an object whose
    ``extract(fluid_x)`` returns (vertices, triangles)."""
    if method == "splashsurf":
        from .splashsurf import SplashsurfMesher

        return SplashsurfMesher(spacing)
    if method == "colour-field":
        return SurfaceMesher(spacing)
    raise ValueError(f"surface method {method!r}: expected one of {', '.join(SURFACE_METHODS)}")


def encode_ply(vertices: np.ndarray, triangles: np.ndarray) -> bytes:
    """A binary little-endian PLY of a triangle mesh (vertices [m])."""
    vertices = np.ascontiguousarray(vertices, dtype="<f4")
    triangles = np.ascontiguousarray(triangles, dtype="<i4")
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment sphcloth fluid surface, metres, z up\n"
        f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(triangles)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    faces = np.empty(len(triangles), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    faces["n"] = 3
    faces["v"] = triangles
    return header + vertices.tobytes() + faces.tobytes()


def decode_ply(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Read back what ``encode_ply`` wrote (for tests and tools)."""
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    nv = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    nf = int(next(h for h in header if h.startswith("element face")).split()[-1])
    vertices = np.frombuffer(data, dtype="<f4", count=3 * nv, offset=end).reshape(nv, 3)
    faces = np.frombuffer(data, dtype=[("n", "u1"), ("v", "<i4", (3,))], count=nf, offset=end + 12 * nv)
    return vertices.copy(), faces["v"].copy()


def surface_path(out_dir, frame_index: int) -> Path:
    return Path(out_dir) / "surface" / f"surface_{frame_index:05d}.ply"


def load_surface_kernels(device: str = "cpu", method: str = SURFACE_METHODS[0]):
    """Load ``method``'s code on this thread, the main one: a C extension or a Warp module first loaded on a
    renderer's thread could deadlock against an import on the main thread (``runtime``). For the colour field,
    compile its kernels and Warp's marching cubes, which lives in a module ``wp.load_module`` does not list, by
    extracting a tiny surface; for splashsurf, import its extension and run it once (its thread pool starts then)."""
    spacing = 0.01
    cube = np.stack(np.meshgrid(*[np.arange(3) * spacing] * 3, indexing="ij"), -1).reshape(-1, 3)
    if method == "colour-field":
        SurfaceMesher(spacing, device=device).extract(cube)
    else:
        make_surface_mesher(spacing, method).extract(cube)


class SurfaceWriter(Recorder):
    """Writes the fluid surface of every frame as ``out_dir/surface/surface_00000.ply`` ... (binary PLY, metres), by
    ``method`` (``SURFACE_METHODS``)."""

    def __init__(self, method: str = SURFACE_METHODS[0]):
        self.method = method

    def prepare(self):
        load_surface_kernels(method=self.method)

    def begin(self, run_info: dict):
        self.out_dir = Path(run_info["out_dir"])
        (self.out_dir / "surface").mkdir(parents=True, exist_ok=True)
        self.mesher = make_surface_mesher(run_info["spacing"], self.method)

    def log_frame(self, frame: dict):
        vertices, triangles = self.mesher.extract(frame["fluid_x"])
        atomic_write_bytes(surface_path(self.out_dir, frame["frame_index"]), encode_ply(vertices, triangles))
        self.frames_written = getattr(self, "frames_written", 0) + 1

    def summary(self) -> str:
        return f"wrote {getattr(self, 'frames_written', 0)} fluid surfaces to {self.out_dir / 'surface'}"
