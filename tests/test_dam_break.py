"""The dam break in water (scene ``dam-break-water``, DFSPH at 0.001 Pa s) against Martin and Moyce's measurements.

Reference: J. C. Martin and W. J. Moyce, "An experimental study of the collapse of liquid columns on a rigid
horizontal plane", Phil. Trans. R. Soc. Lond. A 244 (1952) 312-324: the surge front Z = z / a of a column a wide
and n^2 a high (n^2 = 2 here) against T = t sqrt(2 g / a) (= n t sqrt(g / a)). The 15 pairs below are their
n^2 = 2, a = 2.25 in values as the open-source Ocellaris code tabulates them ("Table 2 and 6"); PySPH's
digitisation of their Figure 3 (examples/db_exp_data.py, a = 1.125 and 2.25 in) agrees with them within 3 % at
these times, and its two column sizes differ from each other by at most 4.2 % up to T = 3.33.

Front: the furthest particle of the body of fluid (at least 6 others within 2 spacings), plus half a spacing, not
the single furthest particle, which one droplet thrown ahead would set.

Tolerance, from outside this code: SPH fronts run ahead of dam-break experiments (Jonsson et al., "Modelling dam
break evolution over a wet bed with SPH: a parameter study", Engineering 7 (2015) no. 5, saw it throughout theirs), and
SPlisHSPlasH 2.19's DFSPH on this geometry at water's viscosity (benchmarks/splishsplash_dam_break.py, 12,597
particles) leads Martin and Moyce by 1-8 % for T >= 0.84. The band at each T from 0.84 (at T = 0.41 the front has
barely moved) is therefore the experiment's own spread (its two column sizes differ by up to 4.2 %) below, that plus
the independent solver's largest lead (8 %) above, each widened by the front's resolution, one particle spacing
(sampled at 8,000 particles: 6 % of A, so 6 % / Z of the front). The front's speed between T = 1.98 and 3.33: within
15 % of the measured dZ / dT = 1.32 (SPlisHSPlasH: 1.47, 11 % above it, plus the experiment's spread).
"""

import math
import tomllib

import numpy as np
from helpers import merge

from sphcloth import Run, parse_scene
from sphcloth.scene import shipped_scenes

MEASURED_T = [0.41, 0.84, 1.19, 1.43, 1.63, 1.83, 1.98, 2.20, 2.32, 2.51, 2.65, 2.83, 2.98, 3.11, 3.33]
MEASURED_Z = [1.11, 1.22, 1.44, 1.67, 1.89, 2.11, 2.33, 2.56, 2.78, 3.00, 3.22, 3.44, 3.67, 3.89, 4.11]
A = 0.2  # the scene's column width [m]; its height is 2 A
SPREAD = 0.042  # Martin and Moyce's two column sizes against each other
SOLVER_LEAD = 0.08  # SPlisHSPlasH's DFSPH ahead of the measurements
NEIGHBOURS = 6  # of a particle in the body (a full lattice has 32 within 2 spacings; a surface one about half)
G = 9.81


def body_front(x: np.ndarray, spacing: float, neighbours: int = NEIGHBOURS) -> float:
    """The surge front of the body of fluid: the largest x of a particle with at least ``neighbours`` others within 2
    spacings (a droplet thrown ahead, or a thin sheet a particle thick, does not set it)."""
    ahead = np.argsort(x[:, 0])[::-1]
    for start in range(0, len(x), 256):
        rows = ahead[start : start + 256]
        d2 = ((x[rows, None, :] - x[None, :, :]) ** 2).sum(2)
        count = (d2 < (2.0 * spacing) ** 2).sum(1) - 1
        hit = np.flatnonzero(count >= neighbours)
        if len(hit):
            return float(x[rows[hit[0]], 0])
    return float(x[:, 0].max())


def test_dam_break_front_follows_martin_and_moyce():
    scale = math.sqrt(2 * G / A)  # T per second
    frame_rate = 100.0
    frames = math.ceil(3.4 / scale * frame_rate)
    data = tomllib.loads(shipped_scenes()["dam-break-water"].read_text())
    assert data["fluid"]["blocks"] == [{"lower": [0.0, 0.0, 0.0], "upper": [A, 0.2, 2 * A]}]
    data = merge(data, {"simulation": {"frame_rate": frame_rate, "frames": frames}})
    run = Run(parse_scene(data), device="cpu", particles=8000)
    half = run.model.fluid_spacing / 2  # a particle's front face lies half a spacing ahead of its centre
    n0 = None
    t, z = [0.0], [1.0]
    for _ in range(frames):
        frame = run.advance_frame()
        x = frame["fluid_x"]
        n0 = n0 or len(x)
        assert len(x) == n0 and np.isfinite(x).all()
        t.append(float(frame["time"]) * scale)
        z.append((body_front(x, run.model.fluid_spacing) + half) / A)
    simulated = np.interp(MEASURED_T, t, z)
    ratio = simulated / np.array(MEASURED_Z)
    table = ", ".join(f"T {tm}: {zs:.2f} / {zm}" for tm, zs, zm in zip(MEASURED_T, simulated, MEASURED_Z, strict=True))
    print(table)
    resolution = run.model.fluid_spacing / A / np.array(MEASURED_Z)
    lower, upper = 1.0 - SPREAD - resolution, 1.0 + SPREAD + SOLVER_LEAD + resolution
    assert np.all((ratio[1:] > lower[1:]) & (ratio[1:] < upper[1:])), table
    k0, k1 = MEASURED_T.index(1.98), MEASURED_T.index(3.33)
    speed = (simulated[k1] - simulated[k0]) / (MEASURED_T[k1] - MEASURED_T[k0])
    measured_speed = (MEASURED_Z[k1] - MEASURED_Z[k0]) / (MEASURED_T[k1] - MEASURED_T[k0])
    assert abs(speed / measured_speed - 1) < 0.15, (speed, measured_speed, table)
    # and it stayed water: the solver's mean compression (0.1 %) and no particle left the tank
    for f in run.stats["frames"]:
        assert f["compression_mean"] < 0.002
        assert f["fluid_active_count"] == n0
