"""Live viewer: ``sphcloth view SCENE`` simulates a scene and shows it in the browser through viser.

``ViserRecorder`` is the Recorder that draws frames into a viser scene (fluid as point sprites coloured by speed, cloth
as a two-sided mesh, the floor grid, the domain box); ``LiveViewer`` owns a ``Run`` and a viser server, steps the
simulation one output frame at a time on the calling thread and feeds the recorder. Its panel has play / pause,
step (one output frame), reset, sliders applied between frames without restarting (viscosity, cloth stiffness as a
multiplier of the scene's, gravity), an emitter-rate multiplier applied on reset (emitters are preallocated when the
model is built: the multiplier scales each emitter's speed, so particles per second scale with it), and a statistics
panel (steps/s, particle count, leaks). The server binds 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from .recorder import Recorder

CLOTH_RGB = (235, 107, 31)
"""Cloth colour in the viewer (the preview's orange)."""
COLLIDER_RGB = (148, 158, 178)
"""Colliders in the viewer (the preview's blue-grey)."""


def box_edges(lower, upper) -> np.ndarray:
    """The 12 edges of an axis-aligned box [m] as line segments, shape (12, 2, 3)."""
    corners = np.array([[(lower, upper)[(k >> a) & 1][a] for a in range(3)] for k in range(8)], np.float32)
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return np.stack([corners[[a, b]] for a, b in pairs])


class ViserRecorder(Recorder):
    """Draws each frame into the scene of a running ``viser.ViserServer``."""

    def __init__(self, server):
        self.server = server
        self.fluid = None
        self.cloth = None
        self.colliders = []

    def begin(self, run_info: dict):
        from .render.video import frame_camera

        scene = self.server.scene
        scene.set_up_direction("+z")
        lower, upper = np.asarray(run_info["domain_lower"]), np.asarray(run_info["domain_upper"])
        center, extent = 0.5 * (lower + upper), upper - lower
        self.spacing = float(run_info["spacing"])
        self.speed_max = math.sqrt(2.0 * 9.81 * float(extent[2]))
        scene.add_grid(
            "/floor",
            width=1.3 * float(extent[0]),
            height=1.3 * float(extent[1]),
            cell_size=0.1,
            section_size=0.5,
            plane_color=(170, 170, 165),
            plane_opacity=1.0,
            position=(float(center[0]), float(center[1]), float(lower[2]) - 1e-3),
        )
        scene.add_line_segments(
            "/domain", box_edges(lower, upper), (110, 110, 110), thickness=1.5, thickness_units="screen"
        )
        cam = frame_camera(lower, upper)
        # viser's canvas is wider than the preview's and has a panel on the right: step back a little
        position = np.asarray(cam["focal_point"]) + 1.25 * (np.asarray(cam["position"]) - cam["focal_point"])
        self.server.initial_camera.position = tuple(position.tolist())
        self.server.initial_camera.look_at = tuple(cam["focal_point"])
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self.server.initial_camera.fov = math.radians(cam["view_angle"])
        self.fluid = self.cloth = None
        self.collider_ranges = run_info.get("colliders") or []
        self.colliders = []

    def log_frame(self, frame: dict):
        from .render.video import speed_colors, wet_shade

        scene = self.server.scene
        x = np.asarray(frame["fluid_x"], np.float32)
        colors = speed_colors(np.asarray(frame["fluid_v"]), self.speed_max)
        if len(x) == 0:  # viser wants at least one point: hide a placeholder
            x, colors = np.zeros((1, 3), np.float32), np.zeros((1, 3), np.uint8)
        with self.server.atomic():
            if self.fluid is None:
                self.fluid = scene.add_point_cloud(
                    "/fluid", x, colors, point_size=1.1 * self.spacing, point_shape="circle", precision="float32"
                )
            else:
                self.fluid.points, self.fluid.colors = x, colors
            self.fluid.visible = len(frame["fluid_x"]) > 0
            cloth_x, tri = np.asarray(frame["cloth_x"], np.float32), np.asarray(frame["cloth_tri"], np.int32)
            if len(tri) and self.cloth is None:
                self.cloth = scene.add_mesh_simple("/cloth", cloth_x, tri, color=CLOTH_RGB, side="double")
            elif len(tri):
                self.cloth.vertices = cloth_x
            if self.cloth is not None and "cloth_saturation" in frame:
                # wet cloth darkens as it soaks (one colour per mesh here: the mean saturation; the video and the USD
                # export shade each vertex)
                shade = float(wet_shade(np.mean(frame["cloth_saturation"])))
                self.cloth.color = tuple(int(round(c * shade)) for c in CLOTH_RGB)
            self._log_colliders(frame)
        self.server.flush()

    def _log_colliders(self, frame: dict):
        """Each collider as a mesh, added once; a moving one's vertices are updated every frame."""
        for k, c in enumerate(self.collider_ranges):
            (v0, v1), (t0, t1) = c["vertices"], c["triangles"]
            x = np.asarray(frame["collider_x"][v0:v1], np.float32)
            if k == len(self.colliders):
                tri = np.asarray(frame["collider_tri"][t0:t1], np.int32) - v0
                opacity = 0.5 if c["shape"] == "mesh" else 1.0
                self.colliders.append(
                    self.server.scene.add_mesh_simple(
                        f"/colliders/{k}",
                        x,
                        tri,
                        color=COLLIDER_RGB,
                        opacity=opacity,
                        flat_shading=c["shape"] not in ("sphere", "capsule"),
                        side="double",
                    )
                )
            elif c["moves"]:
                self.colliders[k].vertices = x

    def end(self):
        pass


class LiveViewer:
    """A scene simulated live and shown by a viser server.

    Args:
        scene: a ``Scene`` (or a shipped scene name / TOML path).
        host, port: where the server listens (default 127.0.0.1:8080).
        particles, device, threads: as for ``sphcloth run``.
        paused: start paused (the first frame is shown either way).
    """

    def __init__(
        self,
        scene,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        particles: int | None = None,
        device: str = "auto",
        threads: int | None = None,
        paused: bool = False,
    ):
        import viser

        from .runtime import RUN_MODULES, load_modules
        from .scene import load_scene

        # what the methods below import lazily, loaded before viser's server starts its threads (``runtime``)
        load_modules(("sphcloth.run", "sphcloth.render.video", *RUN_MODULES))

        self.scene = load_scene(scene) if isinstance(scene, str) else scene
        self.particles, self.device, self.threads = particles, device, threads
        self.host = host
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.recorder = ViserRecorder(self.server)
        self.run = None
        self.playing = not paused
        self.requests: set[str] = set()
        self.lock = threading.Lock()
        self.stopped = threading.Event()
        self.leak_total = 0
        self.steps_per_second = 0.0
        self.message = ""
        try:
            self._build_gui()
            self.reset()
        except BaseException:
            self.server.stop()
            raise

    # -- GUI -------------------------------------------------------------------------------------------------------
    def _build_gui(self):
        gui = self.server.gui
        gui.configure_theme(control_width="medium", show_share_button=False)
        gui.add_markdown(f"**sphcloth** · {self.scene.name}")
        with gui.add_folder("Simulation"):
            self.play_button = gui.add_button("Pause" if self.playing else "Play")
            self.step_button = gui.add_button("Step (one frame)")
            self.reset_button = gui.add_button("Reset")
        f = self.scene.fluid
        mu0 = float(f.viscosity)
        g0 = float(np.linalg.norm(f.gravity))
        with gui.add_folder("Parameters"):
            self.viscosity = gui.add_slider(
                "Viscosity [Pa s]", min=0.0, max=max(5.0 * mu0, 1.0), step=0.01, initial_value=mu0
            )
            self.stiffness = gui.add_slider("Cloth stiffness x", min=0.1, max=3.0, step=0.05, initial_value=1.0)
            self.gravity = gui.add_slider("Gravity [m/s^2]", min=0.0, max=20.0, step=0.1, initial_value=g0)
            self.emitter_rate = gui.add_slider(
                "Emitter rate x (on reset)",
                min=0.25,
                max=3.0,
                step=0.05,
                initial_value=1.0,
                disabled=not f.emitters,
                hint="scales each emitter's speed, and so its particles per second; applied on Reset",
            )
        with gui.add_folder("Statistics"):
            self.stats_text = gui.add_markdown("")

        @self.play_button.on_click
        def _(_event):
            self._request("toggle")

        @self.step_button.on_click
        def _(_event):
            self._request("step")

        @self.reset_button.on_click
        def _(_event):
            self._request("reset")

    def _request(self, what: str):
        with self.lock:
            self.requests.add(what)

    def _take_requests(self) -> set[str]:
        with self.lock:
            taken, self.requests = self.requests, set()
        return taken

    # -- simulation ------------------------------------------------------------------------------------------------
    def reset(self):
        """Rebuild the run from the scene, with the emitter-rate multiplier, and show its first frame."""
        from .run import Run, frame_snapshot, run_info

        if self.run is not None:
            self.run.close()
        scene = self.scene
        k = float(self.emitter_rate.value)
        if scene.fluid.emitters and k != 1.0:
            emitters = [e.model_copy(update={"speed": e.speed * k}) for e in scene.fluid.emitters]
            scene = scene.model_copy(update={"fluid": scene.fluid.model_copy(update={"emitters": emitters})})
        self.run = Run(scene, device=self.device, particles=self.particles, threads=self.threads)
        self.base_stiffness = self.run.model.cloth_spring_stiffness.numpy().copy()
        self.applied = {}
        self.leak_total = 0
        self.steps_per_second = 0.0
        self.message = ""
        self.apply_parameters()
        info = run_info(scene, self.run.model, None, 0)
        self.recorder.begin(info)
        self.recorder.log_frame(frame_snapshot(self.run.sim, 0))
        self.update_stats()

    def apply_parameters(self):
        """Push the slider values into the simulator (between steps), where they changed."""
        sim = self.run.sim
        values = {"viscosity": self.viscosity.value, "stiffness": self.stiffness.value, "gravity": self.gravity.value}
        changed = {k: v for k, v in values.items() if self.applied.get(k) != v}
        if "viscosity" in changed:
            sim.set_fluid_parameters(viscosity=float(changed["viscosity"]))
        if "gravity" in changed:
            direction = np.asarray(self.scene.fluid.gravity, float)
            norm = np.linalg.norm(direction)
            direction = direction / norm if norm > 0 else np.array([0.0, 0.0, -1.0])
            sim.set_fluid_parameters(gravity=(float(changed["gravity"]) * direction).tolist())
        if "stiffness" in changed:
            self.set_cloth_stiffness_scale(float(changed["stiffness"]))
        self.applied.update(changed)

    def set_cloth_stiffness_scale(self, scale: float):
        """Every spring's stiffness [N/m] becomes ``scale`` times the scene's."""
        import warp as wp

        stiffness = self.run.model.cloth_spring_stiffness
        stiffness.assign(wp.array(self.base_stiffness * scale, dtype=float, device=stiffness.device))

    def advance(self):
        """One output frame: substeps, snapshot, show."""
        from .run import SimulationUnstable

        self.apply_parameters()
        start = time.perf_counter()
        try:
            frame = self.run.advance_frame()
        except SimulationUnstable as e:
            self.playing = False
            self.play_button.label = "Play"
            self.message = f"{e}; press Reset"
            return
        wall = time.perf_counter() - start
        # the frame's own steps: an adaptive solver's (DFSPH) vary with the flow, a fixed step's are run.substeps
        steps = self.run.stats["frames"][-1]["steps"]
        self.steps_per_second = steps / wall if wall > 0 else 0.0
        self.leak_total += self.run.stats["frames"][-1]["leak_count"]
        self.recorder.log_frame(frame)

    def update_stats(self):
        sim = self.run.sim
        n = int(sim.state.fluid_active_count.numpy()[0])
        lines = [
            f"**steps/s** {self.steps_per_second:.0f}  ",
            f"**time** {sim.step_count * self.run.model.dt:.3f} s ({sim.step_count} steps)  ",
            f"**fluid particles** {n}  ",
            f"**cloth vertices** {self.run.model.cloth_vertex_count}  ",
            f"**leaks** {self.leak_total} (last frame {int(sim.stat_leak_count.numpy()[0])})  ",
        ]
        if self.message:
            lines.append(f"**stopped:** {self.message}")
        self.stats_text.content = "\n".join(lines)

    def loop(self):
        """Serve until ``stop()`` (or Ctrl-C): step while playing, handle the buttons."""
        while not self.stopped.is_set():
            requests = self._take_requests()
            if "reset" in requests:
                self.reset()
            if "toggle" in requests:
                self.playing = not self.playing
                self.play_button.label = "Pause" if self.playing else "Play"
            if self.playing or "step" in requests:
                self.advance()
                self.update_stats()
            else:
                self.stopped.wait(0.05)

    def stop(self):
        self.stopped.set()

    def close(self):
        if self.run is not None:
            self.run.close()
        self.server.stop()


def serve(scene: str, **options) -> int:
    """``sphcloth view``: run the live viewer, ``LiveViewer(scene, **options)``, until Ctrl-C."""
    viewer = LiveViewer(scene, **options)
    import signal

    signal.signal(signal.SIGTERM, lambda *_: viewer.stop())
    print(
        f"sphcloth view: {viewer.scene.name} at http://{viewer.host}:{viewer.server.get_port()} (Ctrl-C to stop)",
        flush=True,
    )
    try:
        viewer.loop()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
    return 0
