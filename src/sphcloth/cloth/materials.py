"""Fabric presets for ``[[cloth]] material``: areal density, stretch, shear and bending, overridable key by key.

The values are representative of each fabric, inside the ranges reported for woven fabrics measured with Kawabata's
KES-F instruments (Kawabata, "The Standardization and Analysis of Hand Evaluation", Textile Machinery Society of Japan,
1980: tensile, shear and pure-bending testers) and with Peirce's cantilever test (Peirce, "The 'Handle' of Cloth as a
Measurable Quantity", J. Textile Institute 21, 1930), in which a fabric of areal weight rho_a g and bending stiffness D
overhangs by its bending length c = (D / (rho_a g))^(1/3). Each preset's c is given so it can be checked against a
cantilever test of the user's own fabric. ``stretch_stiffness`` and ``shear_stiffness`` are the springs' k [N/m],
which on a square grid equal the fabric's tensile and shear moduli per unit width (a spring carries k * strain across
the width of one quad, one spring per quad). Rubber is a 1 mm sheet of E = 2 MPa: k = E t, D = E t^3 / 12.

| preset | rho_a [kg/m^2] | stretch [N/m] | shear [N/m] | bend D [N m] | bending length c |
| --- | --- | --- | --- | --- | --- |
| cotton | 0.15 | 1.0e4 | 100 | 1.0e-5 | 1.9 cm |
| silk   | 0.05 | 5.0e3 | 30  | 1.0e-6 | 1.3 cm |
| denim  | 0.40 | 3.0e4 | 300 | 3.0e-4 | 4.2 cm |
| rubber | 1.10 | 2.0e3 | 700 | 1.7e-4 | 2.5 cm |

Woven fabrics stretch a few percent at most: their presets limit strain to 3 % (cotton, denim) and 5 % (silk);
rubber to 100 %.
"""

MATERIALS = {
    "cotton": {
        "areal_density": 0.15,
        "stretch_stiffness": 1.0e4,
        "shear_stiffness": 100.0,
        "bend_stiffness": 1.0e-5,
        "max_strain": 0.03,
    },
    "silk": {
        "areal_density": 0.05,
        "stretch_stiffness": 5.0e3,
        "shear_stiffness": 30.0,
        "bend_stiffness": 1.0e-6,
        "max_strain": 0.05,
    },
    "denim": {
        "areal_density": 0.40,
        "stretch_stiffness": 3.0e4,
        "shear_stiffness": 300.0,
        "bend_stiffness": 3.0e-4,
        "max_strain": 0.03,
    },
    "rubber": {
        "areal_density": 1.10,
        "stretch_stiffness": 2.0e3,
        "shear_stiffness": 700.0,
        "bend_stiffness": 1.7e-4,
        "max_strain": 1.0,
    },
}
MATERIAL_NAMES = tuple(MATERIALS)
