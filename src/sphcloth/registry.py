"""The methods a scene names, registered once: fluid (pressure) solvers, particle-cloth couplings, cloth models.

Every layer reads this table: the scene schema validates ``fluid.pressure``, ``simulation.coupling`` and
``[[cloth]] solver`` against it, ``ModelBuilder`` checks the names it is given and takes its defaults from it, and
``Simulator`` builds each component from the class registered under the model's name. A built-in method is
registered here by the dotted path of its class, so that the names are known (and a scene checked) without importing
Warp or compiling a kernel; its module is imported when a simulator first needs it. A method from outside the package
is one class (with the contract in ``sphcloth.contracts``) and one ``register`` call::

    from sphcloth import registry
    registry.register("coupling", "my-coupling", MyCoupling, description="...")

This module is the one table of the package that other code writes to: ``register`` and ``unregister`` are its only
writers, and a name is refused if it is taken, so a method cannot be replaced by accident.
"""

from __future__ import annotations

import dataclasses
import importlib

KINDS = ("fluid_solver", "coupling", "cloth_solver")
"""What a registered class is: a pressure solver (``contracts.FluidSolver``), a particle-cloth coupling
(``contracts.Coupling``) or a cloth model (``contracts.ClothModel``)."""

FIELDS = {"fluid_solver": "fluid.pressure", "coupling": "simulation.coupling", "cloth_solver": "cloth.solver"}
"""The scene-file key that names each kind."""

DEFAULTS = {"fluid_solver": "wcsph", "coupling": "exact", "cloth_solver": "mass-spring"}
"""The method each kind defaults to, from a scene file and from ``ModelBuilder`` alike."""


@dataclasses.dataclass(frozen=True)
class Entry:
    kind: str
    name: str
    target: object
    """The class, or ``"module:Class"`` for one imported when first asked for."""
    description: str = ""


_ENTRIES: dict[str, dict[str, Entry]] = {kind: {} for kind in KINDS}


def _check_kind(kind: str):
    if kind not in KINDS:
        raise ValueError(f"registry kind: '{kind}' is not one of {', '.join(KINDS)}")


def register(kind: str, name: str, target, *, description: str = "") -> None:
    """Register ``target`` (a class, or ``"module:Class"``) as the ``kind`` method called ``name``."""
    _check_kind(kind)
    if not isinstance(name, str) or not name:
        raise ValueError(f"registry name: {name!r} must be a non-empty string")
    if name in _ENTRIES[kind]:
        raise ValueError(f"registry: {kind} '{name}' is registered already; unregister it first")
    _ENTRIES[kind][name] = Entry(kind, name, target, description)


def unregister(kind: str, name: str) -> None:
    """Remove a method registered with ``register`` (the built-ins can be removed too, and registered again)."""
    _check_kind(kind)
    if name == DEFAULTS[kind]:
        raise ValueError(f"registry: {kind} '{name}' is the default and cannot be removed")
    _ENTRIES[kind].pop(name, None)


def names(kind: str) -> tuple[str, ...]:
    """The registered names of ``kind``, in the order they were registered."""
    _check_kind(kind)
    return tuple(_ENTRIES[kind])


def describe(kind: str) -> dict[str, str]:
    """name -> one-line description, for ``kind``."""
    _check_kind(kind)
    return {e.name: e.description for e in _ENTRIES[kind].values()}


def check(kind: str, name, field: str | None = None) -> str:
    """``name`` if it is a registered ``kind``, else ValueError naming the field, the value and the choices."""
    _check_kind(kind)
    if name not in _ENTRIES[kind]:
        field = field or FIELDS[kind]
        raise ValueError(f"{field}: {name!r} is not one of {', '.join(repr(n) for n in _ENTRIES[kind])}")
    return name


def get(kind: str, name: str) -> type:
    """The class registered as ``kind`` ``name`` (imported now if it was registered by path)."""
    entry = _ENTRIES[kind].get(check(kind, name))
    target = entry.target
    if isinstance(target, str):
        module, _, attr = target.partition(":")
        target = getattr(importlib.import_module(module), attr)
    return target


register(
    "fluid_solver",
    "wcsph",
    "sphcloth.fluid.wcsph:WCSPHSolver",
    description="weakly compressible SPH with the Tait equation of state (Müller et al. 2003; the paper's)",
)
register(
    "fluid_solver",
    "dfsph",
    "sphcloth.fluid.dfsph:DFSPHSolver",
    description="divergence-free SPH (Bender and Koschier 2015): incompressible, at an adaptive CFL step",
)
register(
    "coupling",
    "exact",
    "sphcloth.coupling.exact:ExactCoupling",
    description="the exact closest point of the cloth surface (Warp's BVH) with a swept test against crossings",
)
register(
    "coupling",
    "harada2007",
    "sphcloth.coupling.harada2007:Harada2007Coupling",
    description="the paper's closest triangle centroid on a grid and the plane distance (eq. 5-11)",
)
register(
    "cloth_solver",
    "mass-spring",
    "sphcloth.cloth.models:MassSpringCloth",
    description="the paper's explicit springs with damped Verlet (eq. 3-4); stable below the springs' step limit",
)
register(
    "cloth_solver",
    "xpbd",
    "sphcloth.cloth.models:XPBDCloth",
    description="the springs and bending as XPBD constraints (Macklin et al. 2016): stable at any stiffness",
)
