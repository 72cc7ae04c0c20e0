"""What the SPlisHSPlasH benchmarks share: the data-folder option and starting a scene headless. Import it after
``pysplishsplash``, which must load before numpy (see the scripts)."""

import json
import os
import sys

import pysplishsplash as sph
import pysplishsplash.Exec as Exec


def configuration(radius: float, boundary: int, stop_at: float) -> dict:
    """The scenes' "Configuration": DFSPH with SPlisHSPlasH's dam-break solver settings but max_error 0.1 %, cfl 0.4 up
    to 2 ms, gravity along -y (SPlisHSPlasH's up is y)."""
    return {
        "particleRadius": radius,
        "simulationMethod": 4,
        "gravitation": [0, -9.81, 0],
        "timeStepSize": 0.002,
        "cflMethod": 1,
        "cflFactor": 0.4,
        "cflMaxTimeStepSize": 0.002,
        "boundaryHandlingMethod": boundary,
        "stopAt": stop_at,
        "DFSPH": {
            "minIterations": 2,
            "maxIterations": 100,
            "maxError": 0.1,
            "maxIterationsV": 100,
            "maxErrorV": 0.1,
            "enableDivergenceSolver": True,
        },
    }


def box_walls(data: str, translation: list, scale: list, resolution: list) -> dict:
    """A static box of walls from SPlisHSPlasH's UnitBox (in ``data``/models), the fluid inside it (the map inverted),
    centred at ``translation`` with sides ``scale`` [m] and a volume map of ``resolution`` cells."""
    return {
        "geometryFile": os.path.join(data, "models", "UnitBox.obj"),
        "translation": translation,
        "scale": scale,
        "isDynamic": False,
        "isWall": True,
        "mapInvert": True,
        "mapThickness": 0.0,
        "mapResolution": resolution,
    }


def add_data_argument(parser):
    parser.add_argument(
        "--data",
        default=os.path.join(sys.prefix, "bin", "data"),
        help="SPlisHSPlasH's data folder, with models/UnitBox.obj (the wheel installs it in the environment's bin)",
    )


def start(out: str, scene: dict):
    """Write ``scene`` to OUT/scene.json and start SPlisHSPlasH on it without a GUI: (simulator base, the first fluid
    model, the time manager)."""
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "scene.json")
    with open(path, "w") as f:
        json.dump(scene, f)
    base = Exec.SimulatorBase()
    base.init(useGui=False, sceneFile=path, outputDir=out)
    base.initSimulation()
    return base, sph.Simulation.getCurrent().getFluidModel(0), sph.TimeManager.getCurrent()
