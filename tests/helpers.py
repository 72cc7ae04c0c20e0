"""Small scene dictionaries for tests (SI units)."""

import copy
import os
import re
from pathlib import Path

import pytest


def require_program(path: Path, install: str) -> Path:
    """``path`` if it exists; else skip the test with the reason, or fail it under CI (``CI=true``), where .ci/run
    installs every program the tests need and a missing one is a broken CI, not a reason to skip."""
    path = Path(path)
    if not path.exists():
        message = f"needs {path} ({install})"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"{message}: missing under CI=true, where .ci/run installs it")
        pytest.skip(message)
    return path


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
