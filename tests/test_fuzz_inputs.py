"""Fuzzed scene files and flags (hypothesis): every input either works or is refused with exit 2 and one line.

The reference is the contract of the command line: a scene file that validates builds and steps stably; anything
else is refused by ``sphcloth validate`` / ``run`` with exit code 2 and one line on stderr naming the field or flag,
never a traceback. The scenes are small valid ones mutated at random: a value replaced by another of any type or by
a scaled copy of itself, a key deleted or an unknown one added, or the file's bytes damaged.
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
from pathlib import Path

import numpy as np
import tomli_w
from helpers import fluid_scene, merge
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from sphcloth.cli import main

SETTINGS = settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow], database=None
)

BASES = [
    fluid_scene(),
    merge(
        fluid_scene(),
        {
            "domain": {"upper": [0.12, 0.12, 0.4]},
            "fluid": {"blocks": [{"lower": [0.0, 0.0, 0.25], "upper": [0.12, 0.12, 0.33]}]},
            "cloth": [
                {"center": [0.06, 0.06, 0.2], "size": [0.1, 0.1], "resolution": [11, 11], "pin": "edges"}
                | {"stretch_stiffness": 200.0, "shear_stiffness": 100.0}
            ],
        },
    ),
    merge(
        fluid_scene(),
        {
            "fluid": {
                "blocks": [],
                "spheres": [{"center": [0.06, 0.06, 0.1], "radius": 0.04, "velocity": [0.0, 0.0, -1.0]}],
                "emitters": [{"position": [0.06, 0.06, 0.25], "direction": [0, 0, -1], "radius": 0.02, "speed": 1.0}],
            }
        },
    ),
]


def paths(node, prefix=()):
    """Every key path in a scene dictionary (into tables and lists)."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += paths(v, (*prefix, i))
    return out


ANY_VALUE = st.one_of(
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.booleans(),
    st.lists(st.floats(-1e3, 1e3), max_size=4),
    st.lists(st.integers(-5, 5000), max_size=3),
    st.just({}),
)
SCALES = st.sampled_from([-1.0, 0.0, 1e-6, 1e-3, 0.1, 0.5, 0.8, 0.9, 0.95, 1.05, 1.1, 1.25, 2.0, 10.0, 1e3, 1e6])


@st.composite
def mutated_scene(draw) -> dict:
    scene = merge(draw(st.sampled_from(BASES)), {})
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(paths(scene)))
        parent = scene
        for key in path[:-1]:
            parent = parent[key]
        key = path[-1]
        op = draw(st.sampled_from(["scale"] * 5 + ["replace", "delete", "unknown"]))
        old = parent[key]
        if op == "scale" and isinstance(old, int | float) and not isinstance(old, bool):
            value = old * draw(SCALES)
            parent[key] = int(value) if isinstance(old, int) else float(value)
        elif op == "scale" and isinstance(old, list) and old and all(isinstance(v, int | float) for v in old):
            factor = draw(SCALES)
            parent[key] = [type(v)(v * factor) for v in old]
        elif op == "delete" and isinstance(parent, dict):
            del parent[key]
        elif op == "unknown" and isinstance(parent, dict):
            parent[draw(st.text("abcxyz_", min_size=1, max_size=8))] = draw(ANY_VALUE)
        else:
            parent[key] = draw(ANY_VALUE)
    return scene


def cli(argv) -> tuple[int, str]:
    """``sphcloth ARGV`` in this process: (exit code, stderr). Any exception escapes and fails the test."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as e:  # argparse
            code = e.code
    return code, err.getvalue()


def assert_refused_in_one_line(code: int, err: str, what):
    assert code in (0, 2), f"{what}: exit {code}, stderr {err!r}"
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(("sphcloth: error: ", "usage: ")), f"{what}: {err!r}"


def runs_a_few_steps(path: Path):
    """A validated scene builds and steps: finite state, fluid slower than sound."""
    from sphcloth import Run, load_scene
    from sphcloth.run import frame_snapshot

    scene = load_scene(path)
    if scene.fluid.particle_count > 6000 or sum(c.resolution[0] * c.resolution[1] for c in scene.cloth) > 20000:
        return  # valid, but too large to step within a fuzz example
    run = Run(scene, device="cpu", threads=1)
    try:
        for _ in range(3):
            run.sim.step()
        frame = frame_snapshot(run.sim, 0)
        for key in ("fluid_x", "fluid_v", "cloth_x"):
            assert np.all(np.isfinite(frame[key])), f"validated scene went non-finite in 3 steps: {path.read_text()}"
        speed = float(np.sqrt((frame["fluid_v"] ** 2).sum(1)).max()) if len(frame["fluid_v"]) else 0.0
        assert speed <= scene.fluid.speed_of_sound, f"validated scene ran away ({speed} m/s): {path.read_text()}"
    finally:
        run.close()


@SETTINGS
@given(mutated_scene())
def test_fuzzed_scene_files_validate_and_run_or_are_refused(scene):
    try:
        text = tomli_w.dumps(scene)
    except (TypeError, ValueError):
        assume(False)  # not expressible as TOML (a table inside an array of numbers, say)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "scene.toml"
        path.write_text(text)
        code, err = cli(["validate", path])
        assert_refused_in_one_line(code, err, text)
        event("refused" if code else "validated")
        if code == 0:
            runs_a_few_steps(path)


@SETTINGS
@given(st.data())
def test_damaged_scene_bytes_are_refused_in_one_line(data):
    raw = bytearray(tomli_w.dumps(data.draw(st.sampled_from(BASES))).encode())
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "insert", "truncate"]))
        at = data.draw(st.integers(0, len(raw) - 1))
        if op == "flip":
            raw[at] = data.draw(st.integers(0, 255))
        elif op == "insert":
            raw[at:at] = data.draw(st.binary(min_size=1, max_size=8))
        else:
            del raw[at:]
            if not raw:
                break
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "scene.toml"
        path.write_bytes(bytes(raw))
        code, err = cli(["validate", path])
        assert_refused_in_one_line(code, err, bytes(raw))


# valid values first, repeated, so that about half the draws run
FLAG_VALUES = {
    "--particles": ["700", "2300", "2300", "-1", "0", "1", "60", "10000000000", "abc", "1e3"],
    "--frames": ["1", "2", "2", "0", "-3", "x"],
    "--seed": ["0", "7", str(2**40), "7", "-5", "z"],
    "--threads": ["1", "2", "2", "0", "5000"],
    "--device": ["cpu", "auto", "cpu", "cuda", "cuda:3", "gpu", ""],
    "--export": ["usd", "ply,vtk", "vtk", "obj", "", ",,"],
    "--checkpoint-every": ["1", "1", "0", "q"],
    "--stall-timeout": ["30", "30", "0", "-1", "inf", "nan"],
}


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(st.data())
def test_fuzzed_flags_run_or_are_refused_in_one_line(data):
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        # one substep per frame: a run that is accepted takes a fraction of a second
        scene = merge(fluid_scene(), {"simulation": {"frame_rate": 2500.0, "frames": 2}})
        path = folder / "tiny.toml"
        path.write_text(tomli_w.dumps(scene))
        argv = ["run", path, "--no-video", "--no-progress", "--out", folder / "out"]
        for flag in data.draw(st.lists(st.sampled_from(sorted(FLAG_VALUES)), max_size=4, unique=True)):
            argv += [flag, data.draw(st.sampled_from(FLAG_VALUES[flag]))]
        if data.draw(st.booleans()):
            argv += ["--resume", data.draw(st.sampled_from([folder / "out", folder / "missing"]))]
        code, err = cli(argv)
        assert_refused_in_one_line(code, err, argv)
        event("refused" if code else "ran")
        if code == 0:
            stats = json.loads((folder / "out" / "stats.json").read_text())
            assert stats["frames_written"] == len(list((folder / "out" / "frames").glob("frame_*.npz"))) >= 1
