"""Small scene dictionaries for tests (SI units)."""

import copy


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
