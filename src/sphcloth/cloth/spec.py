"""What every cloth has besides its shape: its model (``cloth.solver``) and its collision keys (``collision.cloth``),
shared by sheets (``cloth.sheet.ClothSheet``) and meshes (``cloth.mesh.ClothMesh``)."""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(kw_only=True)
class ClothModelSpec:
    """``solver`` (a registered cloth model, ``sphcloth.registry``), ``bend_stiffness`` D [N m], ``max_strain`` and
    ``max_compression`` (fractions of the rest length; inf: no limit), ``iterations`` (XPBD sweeps a step) and
    ``strain_iterations`` (strain-limiting sweeps a step). The defaults are the paper's model."""

    solver: str = "mass-spring"
    bend_stiffness: float = 0.0
    max_strain: float = math.inf
    max_compression: float = math.inf
    iterations: int = 10
    strain_iterations: int = 4


@dataclasses.dataclass(kw_only=True)
class ClothSpec(ClothModelSpec):
    """The model's keys, and ``self_collision``, ``thickness`` [m] (None: half the mean edge length) and ``friction``
    (Coulomb's coefficient) of its collision with itself, other cloth and colliders."""

    self_collision: bool = True
    thickness: float | None = None
    friction: float = 0.3
    # wet cloth (``cloth.wetting``): absorbency [kg of water per kg of dry cloth at saturation] (0: waterproof),
    # absorption_rate [1/s], wicking D [m^2/s], drainage speed [m/s] and drip_threshold (a saturation)
    absorbency: float = 0.0
    absorption_rate: float = 20.0
    wicking: float = 2.0e-4
    drainage: float = 5.0e-3
    drip_threshold: float = 0.9


@dataclasses.dataclass(kw_only=True)
class PlacedClothSpec(ClothSpec):
    """A cloth's placement and material, shared by sheets and meshes: its centre [m], its ``rotation`` (Euler angles
    in degrees as in sheet.rotation_matrix), ``areal_density`` [kg/m^2], ``stretch_stiffness`` and
    ``shear_stiffness`` [N/m] (k_adj and k_diag of Harada 2007, eq. 4) and ``damping`` [1/s] (eq. 3's
    d = exp(-damping * dt))."""

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    areal_density: float = 2.0
    stretch_stiffness: float = 2000.0
    shear_stiffness: float = 1000.0
    damping: float = 1.0


def spec_keys(source, spec=ClothSpec) -> dict:
    """Every field of ``spec`` (``ClothSpec``, or ``PlacedClothSpec`` with the placement and material) that
    ``source`` has (a scene's cloth table, or any object with those attributes)."""
    return {f.name: getattr(source, f.name) for f in dataclasses.fields(spec)}
