"""Exporters: the frames of a run as USD, PLY and VTK files, written off the step's critical path.

Each format is one ``Recorder`` (see ``sphcloth.recorder``) in its own module, imported lazily so that ``usd-core``,
``plyfile`` and ``meshio`` load only when asked for:

    usd: ``out_dir/sphcloth.usdc``, one stage with a time sample per output frame (``usd.UsdExporter``).
    ply: ``out_dir/ply/fluid_00000.ply`` and ``out_dir/ply/cloth<k>_00000.ply`` per frame (``ply.PlyExporter``).
    vtk: ``out_dir/vtk/fluid_00000.vtu``, ``out_dir/vtk/cloth<k>_00000.vtu`` and one ``.pvd`` time series per object
        for ParaView (``vtk.VtkExporter``).

``make_exporters`` wraps each one in a ``BackgroundRecorder``: a writer thread behind a bounded queue.
"""

from __future__ import annotations

from .background import BackgroundRecorder

__all__ = ["FORMATS", "BackgroundRecorder", "ExportError", "make_exporters", "parse_export_formats"]

FORMATS = ("usd", "ply", "vtk")


class ExportError(ValueError):
    """Bad export input; the message is one line naming the flag and the value."""


def parse_export_formats(text: str) -> list[str]:
    """``"usd,ply"`` -> ``["usd", "ply"]``, in the order given, without repeats; raises ExportError."""
    formats: list[str] = []
    for item in (t.strip().lower() for t in str(text).split(",")):
        if item not in FORMATS:
            raise ExportError(f"--export: '{item}' (in '{text}') is not one of {', '.join(FORMATS)}")
        if item not in formats:
            formats.append(item)
    return formats


def make_exporters(formats: list[str], *, background: bool = True, queue_size: int = 4) -> list:
    """One Recorder per format name, each behind its own writer thread unless ``background`` is False."""
    recorders = []
    for name in formats:
        if name == "usd":
            from .usd import UsdExporter as cls
        elif name == "ply":
            from .ply import PlyExporter as cls
        elif name == "vtk":
            from .vtk import VtkExporter as cls
        else:
            raise ExportError(f"--export: '{name}' is not one of {', '.join(FORMATS)}")
        recorder = cls()
        recorders.append(BackgroundRecorder(recorder, queue_size=queue_size) if background else recorder)
    return recorders
