"""What the SPlisHSPlasH benchmarks share: the data-folder option and starting a scene headless. Import it after
``pysplishsplash``, which must load before numpy (see the scripts)."""

import json
import os
import sys

import pysplishsplash as sph
import pysplishsplash.Exec as Exec

CFL_FACTOR = 1.0


class StepCounter:
    """Counts SPlisHSPlasH's steps and its DFSPH solvers' iterations (``SimulatorBase.setTimeStepCB``, which holds one
    callback: ``then`` is called after the count, each step)."""

    def __init__(self, base, then=None):
        self.then = then
        self.steps, self.density_iterations, self.divergence_iterations = 0, 0, 0
        self.time_step = sph.Simulation.getCurrent().getTimeStep()
        names = {self.time_step.getName(i): i for i in range(self.time_step.numParameters())}
        self._density, self._divergence = names["iterations"], names["iterationsV"]
        base.setTimeStepCB(self)

    def __call__(self, *_):
        self.steps += 1
        self.density_iterations += self.time_step.getValueUInt(self._density)
        self.divergence_iterations += self.time_step.getValueUInt(self._divergence)
        if self.then is not None:
            self.then()

    def summary(self) -> dict:
        n = max(self.steps, 1)
        return {
            "steps": self.steps,
            "density_iterations_per_step": self.density_iterations / n,
            "divergence_iterations_per_step": self.divergence_iterations / n,
        }


def configuration(radius: float, boundary: int, stop_at: float) -> dict:
    """The scenes' "Configuration": DFSPH with SPlisHSPlasH's dam-break solver settings but max_error 0.1 %, the time
    step of sphcloth's ``cfl = 0.4`` up to 2 ms, gravity along -y (SPlisHSPlasH's up is y).

    SPlisHSPlasH's CFL step is cflFactor x 0.4 x diameter / max |v + a dt| (its TimeStep's CFL update), so its
    cflFactor 1.0 is sphcloth's 0.4 spacing / max |v| (the diameter is the spacing). Until stop 30 these scripts set
    cflFactor 0.4, a step 0.4 times sphcloth's."""
    return {
        "particleRadius": radius,
        "simulationMethod": 4,
        "gravitation": [0, -9.81, 0],
        "timeStepSize": 0.002,
        "cflMethod": 1,
        "cflFactor": CFL_FACTOR,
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
