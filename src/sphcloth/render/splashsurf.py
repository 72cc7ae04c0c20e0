"""The fluid surface by splashsurf (``pysplashsurf``; Löschner, Böttcher, Jeske, Bender, "Weighted Laplacian Smoothing
for Surface Reconstruction of Particle-based Fluids", VMV 2023), the default of ``--surface``.

splashsurf samples the SPH colour field on a sparse marching-cubes grid around the particles only, then cleans the
mesh (Moore and Warren 1992), removes the small "barnacle" bumps that single particles raise on a flat surface, and
smooths it with weights that leave thin sheets and splashes alone (the weights fall where a vertex's particles have
few neighbours) while flattening the bulk's particle-scale bumps. The isotropic colour field (``surface.py``) gives
the same level set before smoothing, bumpy at the particle scale.

Parameters are those of ``SurfaceMesher`` where both have one: kernel support 2 s (splashsurf's smoothing length is
2 particle radii, half the support), grid cells of ``node_ratio`` s, iso level 0.6 of the colour field. Ten smoothing
iterations: on a ball of particles of radius 10 s the enclosed volume is 0.97 of the ball's (1.00 unsmoothed, 0.92
after 25) and every vertex lies within 0.35 s of one radius (0.60 s for the colour field).
"""

from __future__ import annotations

import numpy as np


class SplashsurfMesher:
    """Turns a frame's fluid particles into a smoothed triangle mesh of the fluid surface (``extract``).

    Args:
        spacing: particle spacing s [m].
        node_ratio: marching-cubes cell size / s.
        threshold: level of the colour field taken as the surface.
        smoothing_iterations: weighted Laplacian smoothing passes (0: the raw level set).
        threads: let splashsurf use all cores (its own thread pool).
    """

    def __init__(
        self,
        spacing: float,
        *,
        node_ratio: float = 0.6,
        threshold: float = 0.6,
        smoothing_iterations: int = 10,
        threads: bool = True,
    ):
        import pysplashsurf  # imported on the caller's thread; ``load_surface_kernels`` does it on the main one

        self._pipeline = pysplashsurf.reconstruction_pipeline
        self.spacing = float(spacing)
        self.node_ratio = float(node_ratio)
        self.threshold = float(threshold)
        self.smoothing_iterations = int(smoothing_iterations)
        self.threads = bool(threads)

    def extract(self, fluid_x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (vertices (M, 3) float32 [m], triangles (K, 3) int32, wound outwards) of the surface around
        ``fluid_x`` (N, 3)."""
        fluid_x = np.ascontiguousarray(fluid_x, dtype=np.float64)
        if len(fluid_x) == 0:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
        radius = 0.5 * self.spacing
        smoothing = dict(mesh_smoothing_iters=self.smoothing_iterations, mesh_smoothing_weights=True)
        reconstruction = self._pipeline(
            fluid_x,
            particle_radius=radius,
            rest_density=1000.0,  # no effect on the mesh (checked: 1 and 1000 give the same vertices)
            smoothing_length=2.0,
            cube_size=self.node_ratio * self.spacing / radius,
            iso_surface_threshold=self.threshold,
            multi_threading=self.threads,
            mesh_cleanup=True,
            decimate_barnacles=True,
            **(smoothing if self.smoothing_iterations > 0 else {}),
        )
        mesh = reconstruction[0].mesh
        vertices = np.asarray(mesh.vertices, dtype=np.float32).reshape(-1, 3)
        triangles = np.asarray(mesh.triangles).reshape(-1, 3).astype(np.int32)
        return vertices, triangles
