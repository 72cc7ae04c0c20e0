"""Adding a method is one class and one registry line: a fluid solver and a coupling written in this file alone.

Both follow ``docs/extending.md``: a class with the contract of ``sphcloth.contracts``, built from the step's
``context.StepContext``, registered with ``sphcloth.registry.register``, then named by a scene file. The fluid solver
is a pressure-free one (each particle in free fall), so its frames must match symplectic Euler under gravity exactly;
the coupling is one that sees no cloth, so the fluid must fall through the sheet it would otherwise land on.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from sphcloth import registry
from sphcloth.contracts import Stateless
from sphcloth.run import run_scene
from sphcloth.scene import parse_scene

G = -9.81
DT = 2.5e-4
FRAME_RATE = 50.0


@wp.kernel
def integrate_free_fall(
    active_count: wp.array(dtype=int),
    gravity: wp.vec3,
    dt: float,
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
):
    """Symplectic Euler under gravity alone [m/s^2]: v += g dt, then x += v dt."""
    i = wp.tid()
    if i >= active_count[0]:
        return
    v = fluid_v[i] + gravity * dt
    fluid_v[i] = v
    fluid_x[i] = fluid_x[i] + v * dt


class FreeFallSolver(Stateless):
    """A pressure solver with no pressure: every particle falls freely (the test's toy)."""

    name = "free-fall"
    kernel_modules = (__name__,)
    penalty_distance = 1.0
    adaptive = False
    colliders_in_solve = False
    iterations = (0, 0)

    def __init__(self, ctx):
        self.ctx = ctx

    def stable_dt(self) -> float:
        return self.ctx.model.dt

    def compute_density(self, state_in, state_out):
        self.ctx.fluid_density.fill_(self.ctx.model.fluid_rest_density)

    def solve_divergence(self, state_in, state_out):
        pass

    def eval_forces(self, state_in, state_out):
        pass

    def integrate(self, state_in, state_out):
        ctx = self.ctx
        ctx.launcher.launch_whole(
            integrate_free_fall,
            ctx.model.fluid_particle_capacity,
            inputs=[state_out.fluid_active_count, ctx.params.gravity, ctx.dt],
            outputs=[state_out.fluid_x, state_out.fluid_v],
        )


class BlindCoupling(Stateless):
    """A coupling that never finds the cloth: no distance, no force, no crossing test (the test's toy)."""

    name = "blind"
    kernel_modules = ()
    closest_point = False

    def __init__(self, ctx):
        self.ctx = ctx

    def build(self, state_in, state_out):
        pass

    def compute_distance(self, state_in, state_out):
        self.ctx.fluid_cloth_distance.fill_(1.0e9)

    def eval_forces(self, state_in, state_out):
        self.ctx.fluid_acceleration.zero_()  # the coupling writes it; the fluid solver adds its forces to it
        self.ctx.zero_coupling_counters()

    def grids(self):
        return ()

    def solve_crossings(self, state_in, state_out):
        pass


def scene_table(**simulation) -> dict:
    """A block of fluid just above a sheet pinned at its corners, in a tall box."""
    return {
        "name": "extending",
        "simulation": {"dt": DT, "frame_rate": FRAME_RATE, "frames": 8, **simulation},
        "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.5, 0.5, 1.0]},
        "fluid": {
            "particle_count": 384,
            "spacing": 0.02,
            "viscosity": 2.0,
            "blocks": [{"lower": [0.17, 0.17, 0.5], "upper": [0.33, 0.33, 0.62]}],
        },
        "cloth": [{"resolution": [17, 17], "size": [0.4, 0.4], "center": [0.25, 0.25, 0.45]}],
    }


@pytest.fixture
def registered():
    """Register the toys for one test and remove them after (the registry is the package's one table)."""
    registry.register("fluid_solver", "free-fall", FreeFallSolver, description="no pressure: free fall")
    registry.register("coupling", "blind", BlindCoupling, description="never sees the cloth")
    yield
    registry.unregister("fluid_solver", "free-fall")
    registry.unregister("coupling", "blind")


def frames_of(out) -> list[dict]:
    return [dict(np.load(f)) for f in sorted((out / "frames").glob("frame_*.npz"))]


def test_a_fluid_solver_from_this_file_runs_a_scene(registered, tmp_path):
    table = scene_table()
    table["fluid"]["pressure"] = "free-fall"
    scene = parse_scene(table)
    run_scene(scene, tmp_path, device="cpu", frames=4)
    frames = frames_of(tmp_path)
    x0 = frames[0]["fluid_x"].astype(np.float64)
    steps_per_frame = round(1.0 / (FRAME_RATE * DT))
    n0 = steps_per_frame  # frame k is written after (k + 1) frames of steps
    for k, f in enumerate(frames[1:], start=1):
        n = (k + 1) * steps_per_frame
        # symplectic Euler from rest: v_n = n g dt, z_n = z_0 + g dt^2 n (n + 1) / 2, from the first saved frame
        expected = x0[:, 2] + G * DT * DT * (n * (n + 1) - n0 * (n0 + 1)) / 2
        np.testing.assert_allclose(f["fluid_x"][:, 2], expected, atol=5e-6)
        np.testing.assert_allclose(f["fluid_v"][:, 2], n * G * DT, rtol=1e-4)
        np.testing.assert_array_equal(f["fluid_x"][:, :2], frames[0]["fluid_x"][:, :2])


def below_the_cloth(frame: dict) -> np.ndarray:
    """Per particle: below the cloth vertex nearest to it in x-y (the sheet's side it started above)."""
    fx, cx = frame["fluid_x"].astype(np.float64), frame["cloth_x"].astype(np.float64)
    nearest = np.argmin(((fx[:, None, :2] - cx[None, :, :2]) ** 2).sum(-1), axis=1)
    inside = np.all((fx[:, :2] > cx[:, :2].min(0)) & (fx[:, :2] < cx[:, :2].max(0)), axis=1)
    return inside & (fx[:, 2] < cx[nearest, 2])


def test_a_coupling_from_this_file_runs_a_scene(registered, tmp_path):
    """Blind to the cloth, the fluid falls through the sheet; the same scene under the default coupling holds it."""
    below = {}
    for coupling in ("blind", registry.DEFAULTS["coupling"]):
        out = tmp_path / coupling
        run_scene(parse_scene(scene_table(coupling=coupling)), out, device="cpu", frames=12)
        below[coupling] = below_the_cloth(frames_of(out)[-1]).mean()
    assert below["blind"] > 0.9, f"blind coupling: only {below['blind']:.0%} of the fluid fell through the sheet"
    assert below[registry.DEFAULTS["coupling"]] == 0.0, f"default coupling: {below} of the fluid passed the sheet"


def test_an_unregistered_toy_is_refused_again(registered):
    registry.unregister("coupling", "blind")
    table = scene_table(coupling="blind")
    with pytest.raises(ValueError, match="simulation.coupling"):
        parse_scene(table)
    registry.register("coupling", "blind", BlindCoupling)
