"""sphcloth: SPH fluid two-way coupled with mass-spring cloth (Harada, Koshizuka, Kawaguchi 2007), in NVIDIA Warp.

import sphcloth
scene = sphcloth.load_scene("pour")                      # a shipped scene, or a path to a TOML file
model = sphcloth.build_model_builder(scene, particles=4096).finalize("cpu")
sim = sphcloth.Simulator(model)
for _ in range(100):
    sim.step()
frame = sphcloth.frame_snapshot(sim, 0)                  # numpy arrays: fluid_x, fluid_v, cloth_x, ...
"""

from . import registry
from .builder import ModelBuilder
from .cloth.mesh import ClothMesh
from .cloth.sheet import ClothSheet
from .model import Model, ModelError, State
from .run import Run, SimulationUnstable, frame_snapshot, run_scene
from .scene import Scene, SceneError, build_model_builder, load_scene, parse_scene, shipped_scenes
from .simulator import Simulator
from .sweeps import sweep

__version__ = "0.1.0"

__all__ = [
    "ClothMesh",
    "ClothSheet",
    "Model",
    "ModelBuilder",
    "ModelError",
    "Run",
    "Scene",
    "SceneError",
    "SimulationUnstable",
    "Simulator",
    "State",
    "build_model_builder",
    "frame_snapshot",
    "load_scene",
    "parse_scene",
    "registry",
    "run_scene",
    "shipped_scenes",
    "sweep",
]
