"""One registry of methods, one set of defaults, one pass from scene to model.

- The scene schema, ``ModelBuilder`` and ``Simulator`` read the same names (``sphcloth.registry``), and a name the
  registry does not know is refused by each with the field and the choices.
- ``ModelBuilder(...)`` given only the geometry and a scene file that leaves every method key out build the same
  model, attribute for attribute.
- Each cloth of a scene is read and built once on the way to its model.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import sphcloth
from sphcloth import registry
from sphcloth.builder import ModelBuilder
from sphcloth.cloth.sheet import ClothSheet
from sphcloth.model import Model, ModelError
from sphcloth.scene import SceneError, build_model_builder, parse_scene

LOWER, UPPER, SPACING, DT, VISCOSITY = (0.0, 0.0, 0.0), (0.4, 0.4, 0.4), 0.02, 2.0e-4, 2.0
SHEET = {"resolution": [9, 9], "size": [0.3, 0.3], "center": [0.2, 0.2, 0.15]}


def minimal_scene(**overrides) -> dict:
    """A block of fluid above a sheet, with no key that names a method (the viscosity is WCSPH's floor's, above)."""
    data = {
        "name": "minimal",
        "simulation": {"dt": DT},
        "domain": {"lower": list(LOWER), "upper": list(UPPER)},
        "fluid": {
            "particle_count": 1000,
            "spacing": SPACING,
            "viscosity": VISCOSITY,
            "blocks": [{"lower": [0.1, 0.1, 0.2], "upper": [0.3, 0.3, 0.3]}],
        },
        "cloth": [dict(SHEET)],
    }
    for section, values in overrides.items():
        data[section].update(values)
    return data


BUILT_FROM = {
    "cloth_solver",
    "cloth_sheets",
    "wet",
    "colliders",
    "collider_meshes",
    "emitter_disc_offsets",
    "wall_tables",
}
"""Attributes compared by their type alone: objects and structs built from arrays that are compared on their own."""


def model_values(m: Model) -> dict:
    """Every declared attribute of ``m`` as something ``==`` can compare: arrays as numpy, objects by their fields."""
    out = {}
    for key, value in vars(m).items():
        if isinstance(value, wp.array):
            value = value.numpy()
        elif key in BUILT_FROM:
            value = type(value).__name__ if value is not None else None  # built from the compared arrays
        out[key] = value
    return out


def test_the_python_api_and_a_scene_file_default_to_the_same_model():
    scene = parse_scene(minimal_scene())
    from_scene = build_model_builder(scene).finalize("cpu")
    builder = ModelBuilder(
        domain_lower=LOWER, domain_upper=UPPER, spacing=from_scene.fluid_spacing, dt=from_scene.dt, viscosity=VISCOSITY
    )
    builder.add_fluid_block((0.1, 0.1, 0.2), (0.3, 0.3, 0.3))
    builder.add_cloth_sheet(ClothSheet(resolution=(9, 9), size=(0.3, 0.3), center=(0.2, 0.2, 0.15)))
    from_api = builder.finalize("cpu")
    assert from_api.coupling == from_scene.coupling == registry.DEFAULTS["coupling"]
    assert from_api.fluid_pressure_solver == from_scene.fluid_pressure_solver == registry.DEFAULTS["fluid_solver"]
    a, b = model_values(from_api), model_values(from_scene)
    assert a.keys() == b.keys()
    differ = [k for k in a if not np.array_equal(np.asarray(a[k], dtype=object), np.asarray(b[k], dtype=object))]
    assert not differ, f"the API and the scene file build different models in {differ}"


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"simulation": {"coupling": "nearest"}}, "simulation.coupling"),
        ({"fluid": {"pressure": "pcisph"}}, "fluid.pressure"),
    ],
)
def test_an_unregistered_name_is_refused_with_the_field_and_the_choices(overrides, field):
    with pytest.raises(SceneError) as e:
        parse_scene(minimal_scene(**overrides))
    message = str(e.value)
    assert field in message and "not one of" in message
    kind = "coupling" if "coupling" in field else "fluid_solver"
    assert all(repr(n) in message for n in registry.names(kind)), message


def test_an_unregistered_cloth_model_is_refused():
    data = minimal_scene()
    data["cloth"][0]["solver"] = "fem"
    with pytest.raises(SceneError, match=r"cloth\.0\.solver: not one of 'mass-spring', 'xpbd'"):
        parse_scene(data)


def test_the_builder_refuses_an_unregistered_name():
    with pytest.raises(ModelError, match="coupling: 'nearest' is not one of"):
        ModelBuilder(domain_lower=LOWER, domain_upper=UPPER, spacing=SPACING, dt=DT, coupling="nearest")


def test_a_name_cannot_be_registered_twice_or_the_default_removed():
    with pytest.raises(ValueError, match="registered already"):
        registry.register("coupling", "exact", object)
    with pytest.raises(ValueError, match="is the default"):
        registry.unregister("coupling", registry.DEFAULTS["coupling"])


def test_each_registered_class_is_the_contract_it_is_registered_for():
    """Every built-in class has the members its contract names (``sphcloth.contracts``)."""
    from sphcloth import contracts

    protocol = {"fluid_solver": contracts.FluidSolver, "coupling": contracts.Coupling, "cloth_solver": None}
    for kind in registry.KINDS:
        for name in registry.names(kind):
            cls = registry.get(kind, name)
            assert cls.name == name
            if protocol[kind] is None:
                assert isinstance(cls.explicit_forces, bool)
                continue
            members = [m for m in dir(protocol[kind]) if not m.startswith("_")]
            missing = [m for m in members if not hasattr(cls, m) and m not in cls.__init__.__code__.co_names]
            assert not missing, f"{kind} {name} lacks {missing}"


def test_each_cloth_is_built_once_from_scene_to_model(monkeypatch):
    """The drape's mesh and the two sheets: one build each, shared by the scene's checks and the model."""
    import sphcloth.builder as builder_module
    import sphcloth.scene as scene_module

    builds = []
    for module in (scene_module, builder_module):
        for name in ("build_mesh", "build_sheet"):
            original = getattr(module, name)
            monkeypatch.setattr(module, name, lambda *a, _o=original, _n=name, **k: builds.append(_n) or _o(*a, **k))
    for name, expected in (("drape", ["build_mesh"]), ("two-sheets", ["build_sheet", "build_sheet"])):
        builds.clear()
        scene = sphcloth.load_scene(name)
        build_model_builder(scene, particles=2048)  # the scene's checks at a count of its own
        build_model_builder(scene, particles=4096).finalize("cpu")
        assert builds == expected, f"{name}: built {builds}"
