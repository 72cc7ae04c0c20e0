"""Small scene dictionaries for tests (SI units)."""

import copy
import os
import re
from pathlib import Path

import numpy as np
import pytest


def require_program(path: Path, install: str) -> Path:
    """``path`` if it exists; else skip the test with the reason, or fail it under CI (``CI=true``), where .ci/run
    installs every program the tests need and a missing one is a broken CI, not a reason to skip."""
    path = Path(path)
    if not (path.is_file() and os.access(path, os.X_OK)):
        message = f"needs {path} ({install})"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"{message}: missing under CI=true, where .ci/run installs it")
        pytest.skip(message)
    return path


def require_offscreen_gl():
    """Skip a test that renders where this machine has no OpenGL for VTK (``render.video.offscreen_gl_problem``), with
    the reason; under CI (``CI=true``), where .ci/run installs Mesa's EGL, fail it instead."""
    from sphcloth.render.video import offscreen_gl_problem

    problem = offscreen_gl_problem()
    if problem is not None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"needs OpenGL: {problem}: missing under CI=true, where .ci/run installs it")
        pytest.skip(f"needs OpenGL: {problem}")


SLOW = pytest.mark.slow
"""Tests of minutes to hours on CPU: deselected by ``pytest -q`` (pyproject's addopts), run by ``pytest -m slow``."""

CI_TIER = (pytest.mark.slow, pytest.mark.ci)
"""Slow tests that fit CI's budget: deselected by ``pytest -q``, run by ``.ci/run`` after it (``pytest -m ci``) and by
``pytest -m slow``. Use as ``marks=CI_TIER`` on a parameter, or ``@in_ci_tier`` on a test."""


def in_ci_tier(test):
    """Mark ``test`` slow and part of CI's second tier (``CI_TIER``)."""
    for mark in CI_TIER:
        test = mark(test)
    return test


def under_ci() -> bool:
    """``CI=true``: .ci/run installed every dependency, so a missing one fails a test instead of skipping it."""
    return os.environ.get("CI", "").lower() == "true"


def require_module(name: str, install: str):
    """``import name``; else skip with the reason, or fail under CI, where .ci/run installs it."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as e:
        message = f"needs {name} ({install}): {e}"
        if under_ci():
            pytest.fail(f"{message}: missing under CI=true, where .ci/run installs it")
        pytest.skip(message, allow_module_level=True)


def validate_in_subprocess(path, timeout: float = 120):
    """``sphcloth validate path`` as users run it: the completed process."""
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "sphcloth.cli", "validate", str(path)], capture_output=True, text=True, timeout=timeout
    )


def assert_refused_in_one_line(path, field: str):
    """``sphcloth validate`` exits 2 with one line that names ``field``."""
    done = validate_in_subprocess(path)
    assert done.returncode == 2, done
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], done.stderr


def fluid_scene(**overrides) -> dict:
    scene = {
        "name": "test-fluid",
        "simulation": {"dt": 4.0e-4, "frame_rate": 10.0, "frames": 5, "seed": 0},
        "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.12, 0.12, 0.3]},
        "fluid": {
            "particle_count": 2299,
            "spacing": 0.01,
            "speed_of_sound": 15.0,
            "viscosity": 1.0,
            "blocks": [{"lower": [0.0, 0.0, 0.0], "upper": [0.12, 0.12, 0.2]}],
        },
    }
    return merge(scene, overrides)


def merge(base: dict, overrides: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in overrides.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def viscous_copy(folder, name: str, viscosity: float = 3.0) -> Path:
    """A shipped scene written to ``folder`` with its viscosity raised, to stay above the stability floor at the
    coarse particle counts of the tests."""
    from sphcloth.scene import shipped_scenes

    text = shipped_scenes()[name].read_text()
    pattern = r"^viscosity = [0-9.]+$"
    assert re.search(pattern, text, re.M)
    path = Path(folder) / f"{name}.toml"
    path.write_text(re.sub(pattern, f"viscosity = {viscosity}", text, flags=re.M))
    return path


def ball_scene(speed: float, coupling: str = "exact") -> dict:
    """A ball of fluid thrown down at ``speed`` [m/s] onto a 0.6 m sheet pinned on all four edges."""
    return {
        "name": "fast-ball",
        "simulation": {"dt": 2e-4, "frame_rate": 60.0, "frames": 12, "coupling": coupling},
        "domain": {"lower": [-0.4, -0.4, 0.0], "upper": [0.4, 0.4, 0.8]},
        "fluid": {
            "particle_count": 4169,
            "spacing": 0.008,
            "speed_of_sound": 20.0,
            "viscosity": 2.0,
            "spheres": [{"center": [0.0, 0.0, 0.45], "radius": 0.08, "velocity": [0.0, 0.0, -speed]}],
        },
        "cloth": [
            {
                "resolution": [41, 41],
                "size": [0.6, 0.6],
                "center": [0.0, 0.0, 0.3],
                "stretch_stiffness": 2000.0,
                "shear_stiffness": 1000.0,
                "damping": 2.0,
                "pin": "edges",
            }
        ],
    }


def below_sheet(x, cloth_x, nx, ny, size, margin):
    """Particles over the inner 90 % of a grid sheet that lie below its surface, along the vertical through them
    (found among the triangles of the quads around the particle's rest cell): independent of the coupling code."""
    g = cloth_x.reshape(nx, ny, 3)
    dx, dy = size[0] / (nx - 1), size[1] / (ny - 1)
    x = x[(np.abs(x[:, 0]) < 0.45 * size[0]) & (np.abs(x[:, 1]) < 0.45 * size[1])]
    i0 = np.floor((x[:, 0] + size[0] / 2) / dx).astype(int)
    j0 = np.floor((x[:, 1] + size[1] / 2) / dy).astype(int)
    surface = np.full(len(x), np.nan)
    for di in range(-3, 4):
        for dj in range(-3, 4):
            i, j = np.clip(i0 + di, 0, nx - 2), np.clip(j0 + dj, 0, ny - 2)
            for corners in (((0, 0), (1, 0), (1, 1)), ((0, 0), (1, 1), (0, 1))):
                a, b, c = (g[i + p, j + q] for p, q in corners)
                e0, e1, r = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2], x[:, :2] - a[:, :2]
                det = e0[:, 0] * e1[:, 1] - e1[:, 0] * e0[:, 1]
                wb = (r[:, 0] * e1[:, 1] - e1[:, 0] * r[:, 1]) / det
                wc = (e0[:, 0] * r[:, 1] - r[:, 0] * e0[:, 1]) / det
                wa = 1.0 - wb - wc
                hit = (wa >= 0) & (wb >= 0) & (wc >= 0) & np.isnan(surface)
                surface[hit] = (wa * a[:, 2] + wb * b[:, 2] + wc * c[:, 2])[hit]
    return int(np.sum(~np.isnan(surface) & (x[:, 2] < surface - margin)))


def water_on_held_sheet(coupling: str = "harada2007", **sheet):
    """A 6 cm layer of water (DFSPH, 0.001 Pa s, dt 2 ms) on a 0.12 m sheet pinned everywhere, filling a 0.12 m box's
    floor: a ``ModelBuilder`` to finalize; ``sheet`` updates the ``ClothSheet``."""
    from sphcloth import ClothSheet, ModelBuilder

    b = ModelBuilder(
        domain_lower=(0, 0, 0),
        domain_upper=(0.12, 0.12, 0.2),
        spacing=0.01,
        dt=2e-3,
        viscosity=0.001,
        speed_of_sound=15.0,
        pressure="dfsph",
        coupling=coupling,
        cloth_collision=False,
        xsph=0.0,
    )
    b.add_fluid_block((0.0, 0.0, 0.06), (0.12, 0.12, 0.12))
    b.add_cloth_sheet(ClothSheet(resolution=(13, 13), size=(0.12, 0.12), center=(0.06, 0.06, 0.05), pin="all", **sheet))
    return b


def paddle_tank(speed: float, **fluid):
    """A ModelBuilder of a tank of fluid, 0.4 x 0.2 m, 0.1 m deep (spacing 1.25 cm), in which a vertical box paddle
    moves along x at ``speed`` [m/s] from t = 0.02 to 0.2 s; ``fluid``: the builder's fluid keywords (dt included)."""
    from sphcloth.builder import ModelBuilder
    from sphcloth.collision.shapes import Collider

    b = ModelBuilder(domain_lower=(0.0, 0.0, 0.0), domain_upper=(0.4, 0.2, 0.3), spacing=0.0125, **fluid)
    b.add_fluid_block((0.0, 0.0, 0.0), (0.4, 0.2, 0.1))
    paddle = Collider(
        "box", lower=(0.06, 0.02, 0.02), upper=(0.09, 0.18, 0.25), velocity=(speed, 0.0, 0.0), start=0.02, stop=0.2
    )
    b.add_collider(paddle)
    return b


def run_cli(argv: list[str], out, timeout: float = 600):
    """``sphcloth ARGV --no-progress --out OUT`` in a subprocess, as users run it: the completed process."""
    import subprocess
    import sys

    command = [sys.executable, "-m", "sphcloth.cli", *argv, "--no-progress", "--out", str(out)]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout)
