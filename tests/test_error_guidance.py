"""Messages that say what to do: the cloth springs' step limit names the fix and a step that passes, and
``sphcloth validate`` says what it would build in words a reader can split."""

from __future__ import annotations

import re

import pytest

from sphcloth.cli import main
from sphcloth.scene import SceneError, parse_scene


def stiff_cloth_scene(dt: float = 2.0e-4, **cloth) -> dict:
    return {
        "name": "stiff",
        "simulation": {"dt": dt, "frames": 2},
        "domain": {"lower": [0, 0, 0], "upper": [0.5, 0.5, 0.5]},
        "fluid": {
            "particle_count": 1000,
            "spacing": 0.02,
            "viscosity": 2.0,
            "blocks": [{"lower": [0.15, 0.15, 0.3], "upper": [0.35, 0.35, 0.45]}],
        },
        "cloth": [{"center": [0.25, 0.25, 0.2], "size": [0.4, 0.4], "resolution": [21, 21], **cloth}],
    }


def test_cloth_step_limit_suggests_xpbd_and_a_step_that_passes():
    with pytest.raises(SceneError) as caught:
        parse_scene(stiff_cloth_scene(stretch_stiffness=1.0e6))
    message = str(caught.value)
    assert "simulation.dt: 0.0002 s" in message and "exceeds" in message and "the springs of cloth.0" in message
    assert 'solver = "xpbd" in cloth.0' in message, message
    suggested = float(re.search(r"simulation\.dt <= ([0-9.e+-]+) s", message).group(1))
    assert suggested < 2.0e-4
    # both fixes the message names are accepted
    parse_scene(stiff_cloth_scene(dt=suggested, stretch_stiffness=1.0e6))
    parse_scene(stiff_cloth_scene(stretch_stiffness=1.0e6, solver="xpbd"))


def test_validate_separates_the_sheets_and_their_vertices(capsys):
    assert main(["validate", "two-sheets", "--particles", "1024"]) == 0
    out = capsys.readouterr().out.strip()
    assert out.endswith("2 cloth sheets (4225 + 4225 vertices)"), out
    assert main(["validate", "sphere-drape", "--particles", "1024"]) == 0
    assert capsys.readouterr().out.strip().endswith("1 cloth sheet (2401 vertices), 1 collider")
