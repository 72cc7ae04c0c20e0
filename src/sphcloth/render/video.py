"""Rendered output of a run: ``preview.mp4`` (H.264, 30 fps) and ``preview.png`` (the last frame), headless.

Rendering is VTK (through pyvista) in an offscreen window: on a machine without a display VTK opens an EGL context
on Mesa's software rasterizer (llvmpipe), so no X server and no GPU are needed. The fluid is drawn as shaded point
sprites ("spheres") coloured by speed, or, with ``surface=True``, as the marching-cubes surface of ``surface.py``; the
cloth as a lit, smooth-shaded, two-sided mesh; colliders as blue-grey solids (mesh colliders see-through); a floor at
the bottom of the domain; a fixed camera framing the domain.
Frames are encoded by the ffmpeg that ``imageio-ffmpeg`` ships.

Everything heavy runs in one background thread (the OpenGL context lives there): ``log_frame`` only queues the frame,
so the simulation never waits for the renderer unless it is more than ``queue_size`` frames ahead.
"""

from __future__ import annotations

import ctypes
import math
import os
import queue
import sys
import threading
import time
from pathlib import Path

import numpy as np

from ..recorder import Recorder, atomic_write_bytes

CLOTH_COLOR = (0.92, 0.42, 0.12)
"""Cloth, front and back (RGB 0..1): an orange no fluid colour comes near."""
CLOTH_BACK_COLOR = (0.80, 0.33, 0.10)
WET_DARKENING = 0.55
"""Wet cloth is drawn darker: its colour times 1 - WET_DARKENING x saturation (as wet fabric looks)."""
FLOOR_COLOR = (0.62, 0.62, 0.60)
COLLIDER_COLOR = (0.58, 0.62, 0.70)
"""Colliders: a blue-grey between the floor and the fluid; mesh colliders (containers, often) are drawn see-through."""
MESH_COLLIDER_OPACITY = 0.45
SURFACE_COLOR = (0.20, 0.50, 0.95)
BACKGROUND = ((0.97, 0.97, 0.97), (0.80, 0.80, 0.82))
SPEED_STOPS = np.array([[0.05, 0.20, 0.65], [0.10, 0.55, 0.95], [0.55, 0.90, 1.00]], dtype=np.float32)
"""Fluid colour from slow (dark blue) through blue to fast (pale cyan)."""


def wet_shade(saturation) -> np.ndarray:
    """The factor on the cloth's colour at ``saturation`` (0 dry .. 1 saturated, clipped)."""
    return 1.0 - WET_DARKENING * np.clip(np.asarray(saturation, np.float64), 0.0, 1.0)


def wet_cloth_colors(saturation: np.ndarray) -> np.ndarray:
    """RGB (V, 3) uint8 of cloth vertices at ``saturation``."""
    return np.round(255.0 * wet_shade(saturation)[:, None] * np.asarray(CLOTH_COLOR)[None]).astype(np.uint8)


def speed_colors(v: np.ndarray, speed_max: float) -> np.ndarray:
    """RGB (N, 3) uint8 for velocities ``v`` (N, 3) [m/s], ``speed_max`` [m/s] mapping to the last stop."""
    t = np.clip(np.sqrt((v * v).sum(1)) / max(speed_max, 1e-6), 0.0, 1.0) * (len(SPEED_STOPS) - 1)
    k = np.minimum(t.astype(int), len(SPEED_STOPS) - 2)
    f = (t - k)[:, None]
    rgb = SPEED_STOPS[k] * (1.0 - f) + SPEED_STOPS[k + 1] * f
    return (255.0 * rgb).astype(np.uint8)


def frame_camera(lower, upper, *, view_angle: float = 30.0, aspect: float = 4.0 / 3.0) -> dict:
    """A fixed camera that frames the domain box [m], looking down at it from the front right.

    Returns ``position``, ``focal_point``, ``up`` (z), ``view_angle`` [deg] and ``distance`` [m].
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    center = 0.5 * (lower + upper)
    radius = 0.5 * float(np.linalg.norm(upper - lower))
    direction = np.array([0.55, -1.0, 0.62])
    direction /= np.linalg.norm(direction)
    half = math.radians(view_angle) / 2.0
    # the bounding sphere is loose for a box seen obliquely: 0.9 of the distance that fits it
    distance = 0.9 * radius / math.sin(min(half, math.atan(aspect * math.tan(half))))
    focal = center - np.array([0.0, 0.0, 0.1 * (upper[2] - lower[2])])
    return {
        "position": (focal + distance * direction).tolist(),
        "focal_point": focal.tolist(),
        "up": [0.0, 0.0, 1.0],
        "view_angle": view_angle,
        "distance": distance,
    }


def vertex_normals(x: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals of a triangle mesh."""
    n = np.zeros_like(x, dtype=np.float32)
    if len(tri):
        face = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
        for c in range(3):
            np.add.at(n, tri[:, c], face)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.maximum(length, 1e-12)).astype(np.float32)


GL_LIBRARIES = {"glx": ("libGL.so.1",), "egl": ("libEGL.so.1",), "osmesa": ("libOSMesa.so.8", "libOSMesa.so")}
"""The OpenGL libraries VTK can render through on Linux: GLX on a display, else EGL (with a vendor, Mesa's
libEGL_mesa.so.0 on a machine without a GPU), else OSMesa."""


def _load(names) -> ctypes.CDLL | None:
    for name in names:
        try:
            return ctypes.CDLL(name)
        except OSError:
            continue
    return None


def offscreen_gl_problem() -> str | None:
    """None where VTK can open an OpenGL context here, else why not, in one line.

    VTK does not report a machine with no OpenGL: its EGL and OSMesa windows fail with warnings and the first render
    crashes the process (``sphcloth run`` dies of a segmentation fault with libEGL and libGL hidden). So the
    run asks first: a display's libGL, else libEGL with a display of its default vendor, else libOSMesa. Off Linux
    VTK uses the system's own OpenGL."""
    if not sys.platform.startswith("linux"):
        return None
    if os.environ.get("DISPLAY") and _load(GL_LIBRARIES["glx"]) is not None:
        return None
    egl = _load(GL_LIBRARIES["egl"])
    if egl is not None:
        egl.eglGetDisplay.restype = ctypes.c_void_p
        egl.eglGetDisplay.argtypes = [ctypes.c_void_p]
        if egl.eglGetDisplay(None):  # EGL_DEFAULT_DISPLAY: a vendor library answered
            return None
    if _load(GL_LIBRARIES["osmesa"]) is not None:
        return None
    return (
        "no OpenGL to render with (libEGL.so.1 with Mesa's EGL vendor, libOSMesa, or a display's libGL): on "
        "Debian or Ubuntu, apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri"
    )


def use_headless_gl():
    """Pick VTK's EGL window where there is no display (the X window would fail first, with a warning)."""
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


class SceneRenderer:
    """An offscreen VTK scene of one run: floor, fluid, cloth, fixed camera. ``render(frame)`` returns RGB pixels.

    Args:
        run_info: the recorder's run info (domain bounds [m], spacing [m]).
        size: image (width, height) in pixels.
        surface: draw the fluid as the marching-cubes surface instead of spheres.
    """

    def __init__(self, run_info: dict, *, size=(960, 720), surface: bool = False):
        use_headless_gl()
        import pyvista as pv

        self.pv = pv
        self.size = tuple(int(s) for s in size)
        self.surface = surface
        lower, upper = np.asarray(run_info["domain_lower"]), np.asarray(run_info["domain_upper"])
        self.spacing = float(run_info["spacing"])
        self.speed_max = math.sqrt(2.0 * 9.81 * float(upper[2] - lower[2]))
        p = pv.Plotter(off_screen=True, window_size=self.size, lighting="three lights")
        p.set_background(BACKGROUND[1], top=BACKGROUND[0])
        p.renderer.SetTwoSidedLighting(True)
        cam = frame_camera(lower, upper, aspect=self.size[0] / self.size[1])
        p.camera.position, p.camera.focal_point, p.camera.up = cam["position"], cam["focal_point"], cam["up"]
        p.camera.view_angle = cam["view_angle"]
        pixels_per_metre = self.size[1] / (2.0 * cam["distance"] * math.tan(math.radians(cam["view_angle"]) / 2.0))
        self.point_size = max(2.0, 1.25 * self.spacing * pixels_per_metre)

        center, extent = 0.5 * (lower + upper), upper - lower
        floor = pv.Plane(
            center=(center[0], center[1], lower[2]), direction=(0, 0, 1), i_size=1.3 * extent[0], j_size=1.3 * extent[1]
        )
        p.add_mesh(floor, color=FLOOR_COLOR, ambient=0.25, diffuse=0.8, specular=0.0)
        p.add_mesh(pv.Box(bounds=(lower[0], upper[0], lower[1], upper[1], lower[2], upper[2])).outline(), color="gray")

        self.fluid_mesh = pv.PolyData(np.zeros((1, 3), np.float32))
        self.fluid_mesh["rgb"] = np.zeros((1, 3), np.uint8)
        self.fluid_actor = p.add_mesh(
            self.fluid_mesh,
            scalars="rgb",
            rgb=True,
            render_points_as_spheres=True,
            point_size=self.point_size,
            ambient=0.25,
            diffuse=0.8,
            specular=0.3,
            specular_power=20.0,
        )
        self.surface_mesh = pv.PolyData(np.zeros((3, 3), np.float32), faces=np.array([3, 0, 1, 2]))
        self.surface_actor = p.add_mesh(
            self.surface_mesh, color=SURFACE_COLOR, smooth_shading=False, ambient=0.2, specular=0.5, specular_power=30
        )
        self.cloth_mesh = pv.PolyData(np.zeros((3, 3), np.float32), faces=np.array([3, 0, 1, 2]))
        self.cloth_actor = p.add_mesh(
            self.cloth_mesh, color=CLOTH_COLOR, ambient=0.25, diffuse=0.75, specular=0.15, specular_power=15.0
        )
        back = pv.Property(color=CLOTH_BACK_COLOR, ambient=0.25, diffuse=0.75, specular=0.1)
        self.cloth_actor.backface_prop = back
        self.fluid_actor.visibility = self.surface_actor.visibility = self.cloth_actor.visibility = False
        self.collider_actors = []
        for c in run_info.get("colliders") or []:
            opacity = MESH_COLLIDER_OPACITY if c["shape"] == "mesh" else 1.0
            mesh = pv.PolyData(np.zeros((3, 3), np.float32), faces=np.array([3, 0, 1, 2]))
            actor = p.add_mesh(mesh, color=COLLIDER_COLOR, opacity=opacity, ambient=0.3, diffuse=0.7, specular=0.2)
            actor.visibility = False
            self.collider_actors.append((c, actor))
        self.plotter = p

    def _set_mesh(self, actor, x: np.ndarray, tri: np.ndarray, smooth: bool = True, colors=None):
        pv = self.pv
        if len(tri) == 0:
            actor.visibility = False
            return
        faces = np.hstack([np.full((len(tri), 1), 3, np.int64), tri.astype(np.int64)]).ravel()
        mesh = pv.PolyData(np.asarray(x, np.float32), faces=faces)
        if smooth:  # flat shading (VTK's face normals) keeps the sharp edges of boxes and meshes
            mesh.point_data["Normals"] = vertex_normals(np.asarray(x, np.float32), tri)
            mesh.point_data.active_normals_name = "Normals"
        mapper = actor.mapper
        if colors is not None:  # per-vertex RGB (wet cloth), drawn as they are on both faces
            mesh.point_data["rgb"] = colors
            mapper.SetScalarModeToUsePointFieldData()
            mapper.SelectColorArray("rgb")
            mapper.SetColorModeToDirectScalars()
            mapper.ScalarVisibilityOn()
        else:
            mapper.ScalarVisibilityOff()
        mapper.SetInputData(mesh)
        actor.visibility = True

    def render(self, frame: dict, surface_mesh=None) -> np.ndarray:
        """Draw ``frame`` (and the fluid surface ``(vertices, triangles)`` when rendering surfaces): (H, W, 3) uint8."""
        pv = self.pv
        x = np.asarray(frame["fluid_x"], np.float32)
        if self.surface:
            self.fluid_actor.visibility = False
            if surface_mesh is None:
                self.surface_actor.visibility = False
            else:
                self._set_mesh(self.surface_actor, *surface_mesh)
        elif len(x):
            cloud = pv.PolyData(x)
            cloud["rgb"] = speed_colors(np.asarray(frame["fluid_v"]), self.speed_max)
            self.fluid_actor.mapper.SetInputData(cloud)
            self.fluid_actor.visibility = True
        else:
            self.fluid_actor.visibility = False
        wet = frame.get("cloth_saturation")
        colors = wet_cloth_colors(wet) if wet is not None else None
        self._set_mesh(self.cloth_actor, frame["cloth_x"], frame["cloth_tri"], colors=colors)
        for c, actor in self.collider_actors:
            (v0, v1), (t0, t1) = c["vertices"], c["triangles"]
            smooth = c["shape"] in ("sphere", "capsule")
            self._set_mesh(actor, frame["collider_x"][v0:v1], frame["collider_tri"][t0:t1] - v0, smooth)
        self.plotter.render()
        return np.asarray(self.plotter.screenshot(return_img=True))[..., :3].copy()

    def close(self):
        self.plotter.close()


def encode_png(image: np.ndarray) -> bytes:
    import io

    import imageio.v3 as iio

    buffer = io.BytesIO()
    iio.imwrite(buffer, image, extension=".png")
    return buffer.getvalue()


class VideoRecorder(Recorder):
    """Writes ``out_dir/preview.mp4`` (H.264, yuv420p, ``fps``) and ``out_dir/preview.png`` (the last frame).

    Args:
        size: (width, height) in pixels; both multiples of 16 so the encoder needs no resize.
        fps: frames per second of the video.
        surface: render the fluid surface instead of spheres.
        save_surface: also write each frame's surface mesh to ``out_dir/surface/surface_00000.ply`` ...
        surface_method: how the surface is made (``surface.SURFACE_METHODS``; default splashsurf).
        background: render in a background thread (the default), else inside ``log_frame``.
        queue_size: frames that may wait for the renderer before ``log_frame`` blocks.
    """

    def __init__(
        self,
        *,
        size=(960, 720),
        fps: int = 30,
        surface: bool = False,
        save_surface: bool = False,
        surface_method: str = "splashsurf",
        background: bool = True,
        queue_size: int = 8,
    ):
        if size[0] % 16 or size[1] % 16:
            raise ValueError(f"video size {tuple(size)}: width and height must be multiples of 16")
        self.size = tuple(size)
        self.fps = int(fps)
        self.surface = surface
        self.save_surface = save_surface
        self.surface_method = surface_method
        self.background = background
        self.queue_size = queue_size
        self.render_seconds: list[float] = []
        """Wall time of each frame's render + encode [s] (surface extraction included)."""
        self.frames_written = 0
        self.error: BaseException | None = None

    # -- Recorder ---------------------------------------------------------------------------------------------------
    modules = ("pyvista", "pyvista.plotting", "vtk", "imageio", "imageio.v2", "imageio.v3", "imageio_ffmpeg")

    def prepare(self):
        super().prepare()
        use_headless_gl()
        encode_png(np.zeros((16, 16, 3), np.uint8))  # Pillow imports its image plugins on the first encode
        if self.surface or self.save_surface:
            from .surface import load_surface_kernels

            load_surface_kernels(method=self.surface_method)

    def begin(self, run_info: dict):
        self.run_info = run_info
        self.out_dir = Path(run_info["out_dir"])
        self.video_path = self.out_dir / "preview.mp4"
        self.image_path = self.out_dir / "preview.png"
        self._partial = self.out_dir / ".preview.partial.mp4"
        self._renderer = self._writer = self._mesher = None
        self._last_image = None
        if not self.background:
            self._render_earlier_frames()
        else:
            self._queue: queue.Queue = queue.Queue(maxsize=self.queue_size)
            self._thread = threading.Thread(target=self._work, name="sphcloth-video", daemon=True)
            self._thread.start()

    def log_frame(self, frame: dict):
        keys = ("frame_index", "fluid_x", "fluid_v", "cloth_x", "cloth_tri", "cloth_saturation", "collider_x")
        keys += ("collider_tri",)
        frame = {k: np.array(frame[k]) for k in keys if k in frame}
        if not self.background:
            self._render_one(frame)
            return
        if self.error is not None:
            raise RuntimeError(f"video renderer failed: {self.error}") from self.error
        self._queue.put(frame)

    def end(self):
        if self.background:
            self._queue.put(None)
            self._thread.join()
        else:
            self._finish()
        if self.error is not None:
            raise RuntimeError(f"video renderer failed: {self.error}") from self.error

    # -- work ------------------------------------------------------------------------------------------------------
    def _render_earlier_frames(self):
        """A resumed run (``run_info["start_frame"]`` > 0) renders the frames already on disk first: one whole video."""
        for k in range(int(self.run_info.get("start_frame", 0) or 0)):
            path = self.out_dir / "frames" / f"frame_{k:05d}.npz"
            if path.exists():
                with np.load(path) as f:
                    self._render_one({**{key: f[key] for key in f.files}, "frame_index": k})

    def _work(self):
        try:
            self._render_earlier_frames()
            while (frame := self._queue.get()) is not None:
                if self.error is None:
                    self._render_one(frame)
        except BaseException as e:  # reported by the next log_frame or end
            self.error = e
            while self._queue.get() is not None:
                pass
        finally:
            try:
                self._finish()
            except BaseException as e:
                self.error = self.error or e

    def _render_one(self, frame: dict):
        start = time.perf_counter()
        if self._renderer is None:
            self._renderer = SceneRenderer(self.run_info, size=self.size, surface=self.surface)
        mesh = None
        if self.surface or self.save_surface:
            from .surface import encode_ply, make_surface_mesher, surface_path

            if self._mesher is None:
                self._mesher = make_surface_mesher(self.run_info["spacing"], self.surface_method)
                (self.out_dir / "surface").mkdir(parents=True, exist_ok=True)
            mesh = self._mesher.extract(frame["fluid_x"])
            if self.save_surface:
                atomic_write_bytes(surface_path(self.out_dir, int(frame["frame_index"])), encode_ply(*mesh))
        image = self._renderer.render(frame, mesh)
        if self._writer is None:
            import imageio.v2 as imageio

            self._writer = imageio.get_writer(
                self._partial,
                format="FFMPEG",
                fps=self.fps,
                codec="libx264",
                pixelformat="yuv420p",
                quality=8,
                macro_block_size=16,
                ffmpeg_log_level="error",
            )
        self._writer.append_data(image)
        self._last_image = image
        self.frames_written += 1
        self.render_seconds.append(time.perf_counter() - start)

    def _finish(self):
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            os.replace(self._partial, self.video_path)
        if self._last_image is not None:
            atomic_write_bytes(self.image_path, encode_png(self._last_image))
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def summary(self) -> str:
        if not self.render_seconds:
            return "no preview frames rendered"
        ms = sorted(1e3 * s for s in self.render_seconds)
        where = ", in a background thread" if self.background else ""
        return (
            f"wrote {self.video_path} ({self.frames_written} frames, {self.size[0]}x{self.size[1]}, {self.fps} fps; "
            f"median {ms[len(ms) // 2]:.0f} ms/frame to render and encode{where}) and "
            f"{self.image_path}"
        )
