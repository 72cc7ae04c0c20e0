"""Visual output: the rendered preview (``video.py``) and the fluid surface mesh (``surface.py``).

Both are Recorders. Importing this package is cheap: pyvista, VTK and imageio load when a recorder first renders.
"""

__all__ = ["SURFACE_METHODS", "SurfaceMesher", "SurfaceWriter", "VideoRecorder"]

SURFACE_METHODS = ("splashsurf", "colour-field")
"""Fluid surface reconstruction methods by name (``surface.make_surface_mesher``); the first is the default."""


def __getattr__(name):
    if name == "VideoRecorder":
        from .video import VideoRecorder

        return VideoRecorder
    if name in ("SurfaceMesher", "SurfaceWriter"):
        from . import surface

        return getattr(surface, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
