"""The cloth models a scene names (``[[cloth]] solver``), as registered in ``sphcloth.registry``.

A cloth model says how a sheet's springs and bending enter the step; ``cloth.solver`` and ``ModelBuilder`` ask the
model class of each sheet rather than its name. Both models share the sheet's springs (eq. 4), bending stencils
(``cloth.bending``) and strain limits; they differ in whether those act as explicit forces or as constraints.
"""

from __future__ import annotations


class MassSpringCloth:
    """The paper's cloth: springs and bending as explicit forces in the damped Verlet step (eq. 3-4)."""

    name = "mass-spring"
    explicit_forces = True
    """Springs and bending are forces of ``integrate_cloth``; the fluid's step must stay below their stable step
    (``cloth.sheet.max_stable_dt``), else the cloth is sub-stepped or refused."""


class XPBDCloth:
    """Springs and bending as XPBD constraints (Macklin, Müller and Chentanez 2016), compliance 1 / k: stable at any
    stiffness and step, solved in coloured Gauss-Seidel sweeps (``cloth.xpbd``)."""

    name = "xpbd"
    explicit_forces = False
    """Springs and bending are constraints of ``solve_cloth_constraints``; no step limit of their own."""
