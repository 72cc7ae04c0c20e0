"""Bad scene input: one line naming the field and the value, exit code 2, nothing written."""

import tomllib

import pytest
from helpers import fluid_scene, merge

from sphcloth.cli import main
from sphcloth.scene import SceneError, load_scene, parse_scene, shipped_scenes


def write_scene(tmp_path, data: dict):
    lines = []

    def emit(prefix, table):
        scalars = {
            k: v
            for k, v in table.items()
            if not isinstance(v, (dict, list)) or (isinstance(v, list) and not (v and isinstance(v[0], dict)))
        }
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {toml_value(v)}")
        for k, v in table.items():
            if isinstance(v, dict):
                emit(f"{prefix}.{k}" if prefix else k, v)
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    lines.append(f"[[{prefix + '.' if prefix else ''}{k}]]")
                    for kk, vv in item.items():
                        lines.append(f"{kk} = {toml_value(vv)}")

    emit("", data)
    path = tmp_path / "scene.toml"
    path.write_text("\n".join(lines) + "\n")
    assert tomllib.loads(path.read_text()) == data
    return path


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


BAD = [
    ("unknown key", {"fluid": {"viscosty": 1.0}}, "unknown key 'fluid.viscosty'"),
    ("wrong type", {"fluid": {"spacing": "0.01"}}, "fluid.spacing"),
    ("non-positive size", {"fluid": {"spacing": -0.01}}, "fluid.spacing"),
    ("non-positive radius", {"fluid": {"spheres": [{"center": [0.06, 0.06, 0.1], "radius": 0.0}]}}, "radius"),
    ("short vector", {"domain": {"lower": [0.0, 0.0]}}, "domain.lower"),
    ("inverted domain", {"domain": {"upper": [0.12, -1.0, 0.3]}}, "upper.y = -1.0"),
    (
        "block outside domain",
        {"fluid": {"blocks": [{"lower": [0.0, 0.0, 0.0], "upper": [0.5, 0.1, 0.1]}]}},
        "fluid.blocks.0.upper: [0.5, 0.1, 0.1] is outside the domain",
    ),
    (
        "emitter outside domain",
        {
            "fluid": {
                "emitters": [{"position": [1.0, 0.0, 0.0], "direction": [0, 0, -1.0], "radius": 0.02, "speed": 1.0}]
            }
        },
        "fluid.emitters.0.position: [1.0, 0.0, 0.0] is outside the domain",
    ),
    (
        "time step above CFL",
        {"simulation": {"dt": 1.0e-3}},
        "simulation.dt: 0.001 s exceeds 0.0005333 s, the stable limit set by the speed of sound",
    ),
    ("viscosity too low", {"fluid": {"viscosity": 0.01}}, "fluid.viscosity: 0.01 Pa s is below"),
    (
        "unknown pin",
        {"cloth": [{"center": [0.06, 0.06, 0.25], "size": [0.1, 0.1], "resolution": [5, 5], "pin": "middle"}]},
        "cloth.0.pin",
    ),
    (
        "cloth outside",
        {"cloth": [{"center": [0.06, 0.06, 0.25], "size": [1.0, 1.0], "resolution": [5, 5]}]},
        "cloth.0: corner",
    ),
    (
        "cloth step",
        {
            "cloth": [
                {"center": [0.06, 0.06, 0.25], "size": [0.1, 0.1], "resolution": [11, 11], "stretch_stiffness": 1.0e6}
            ]
        },
        "set by the springs of cloth.0",
    ),
]


@pytest.mark.parametrize("label,override,expected", BAD, ids=[b[0] for b in BAD])
def test_bad_scene_is_rejected_with_one_line(tmp_path, capsys, label, override, expected):
    data = merge(fluid_scene(), override)
    path = write_scene(tmp_path, data)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert expected in err, err
    assert not out.exists(), "a rejected scene must not leave output behind"
    with pytest.raises(SceneError):
        parse_scene(data)


def test_bad_arguments_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["run", "pour", "--particles", "0"])
    assert e.value.code == 2
    assert main(["run", "no-such-scene", "--out", str(tmp_path / "x")]) == 2
    assert "neither a file nor a shipped scene" in capsys.readouterr().err
    assert main(["run", "pour", "--device", "tpu", "--out", str(tmp_path / "y"), "--frames", "1"]) == 2
    assert "device: 'tpu'" in capsys.readouterr().err


def test_shipped_scenes_validate():
    names = set(shipped_scenes())
    assert {"pour", "two-sheets", "drops", "fluid-only", "dam-break", "drape"} <= names
    for name in names:
        scene = load_scene(name)
        assert scene.name == name
