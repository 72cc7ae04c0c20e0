"""Cloth meshes in scene files: paths relative to the scene, validation in one line, the shipped ``drape`` scene."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from helpers import fluid_scene, in_ci_tier, merge, validate_in_subprocess

from sphcloth import Run, load_scene
from sphcloth.cloth.mesh import read_mesh
from sphcloth.scene import SceneError, shipped_scenes

PIN_Y = 0.06  # the rim reaches down to y = 0.05 m
TABLECLOTH = Path(shipped_scenes()["drape"]).parent / "meshes" / "tablecloth.obj"


def mesh_scene(folder: Path, **cloth) -> Path:
    """A block of fluid above the shipped tablecloth (0.3 m radius, copied next to the scene), pinned along its rim
    at the lowest y."""
    (folder / "meshes").mkdir(exist_ok=True)
    shutil.copy(TABLECLOTH, folder / "meshes" / "cloth.obj")
    entry = {
        "mesh": "meshes/cloth.obj",
        "center": [0.35, 0.35, 0.3],
        "stretch_stiffness": 200.0,
        "shear_stiffness": 100.0,
        "pin_box": {"lower": [0.0, 0.0, 0.2], "upper": [0.7, PIN_Y, 0.4]},
    } | cloth
    entry = {k: v for k, v in entry.items() if v is not None}
    data = merge(
        fluid_scene(),
        {
            "simulation": {"dt": 2.0e-4},  # the mesh's smallest triangles set the springs' limit, 2.3e-4 s
            "domain": {"upper": [0.7, 0.7, 0.5]},
            "fluid": {"particle_count": 3200, "blocks": [{"lower": [0.25, 0.25, 0.33], "upper": [0.45, 0.45, 0.41]}]},
        },
    )
    data["cloth"] = [entry]
    path = folder / "scene.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def test_mesh_path_is_relative_to_the_scene_file(tmp_path, monkeypatch):
    path = mesh_scene(tmp_path)
    monkeypatch.chdir("/")
    scene = load_scene(path)
    assert Path(scene.cloth[0].mesh) == (tmp_path / "meshes" / "cloth.obj").resolve()
    run = Run(scene, device="cpu", threads=1)
    try:
        x, tri = read_mesh(tmp_path / "meshes" / "cloth.obj")
        assert run.model.cloth_vertex_count == len(x) and run.model.cloth_tri_count == len(tri)
        # the pin box holds the rim's vertices with y <= PIN_Y after placement, and only those
        x0, pinned = run.model.cloth_x0, run.model.cloth_pinned_np
        assert pinned.sum() >= 3 and np.all(x0[pinned, 1] <= PIN_Y + 1e-6) and np.all(x0[~pinned, 1] > PIN_Y - 1e-6)
        # lumped masses: the cloth weighs its areal density times its area (float64 on the host)
        a, b, c = (x0[tri[:, k]].astype(np.float64) for k in range(3))
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
        assert run.model.cloth_vertex_mass_np.sum() == pytest.approx(scene.cloth[0].areal_density * area, rel=1e-5)
    finally:
        run.close()


BAD = [
    ({"mesh": "meshes/missing.obj"}, "mesh:"),
    ({"resolution": [5, 5]}, "resolution does not apply to a mesh cloth"),
    ({"pin_vertices": [100000]}, "pin_vertices:"),
    ({"pin_box": {"lower": [0.0, 0.0, 0.0], "upper": [0.01, 0.01, 0.01]}}, "pin_box:"),
    ({"center": [0.55, 0.35, 0.3]}, "outside the domain"),
]


@pytest.mark.parametrize("cloth,expected", BAD, ids=[b[1].split(":")[0] for b in BAD])
def test_bad_mesh_cloth_is_refused_in_one_line(tmp_path, cloth, expected):
    path = mesh_scene(tmp_path, **cloth)
    with pytest.raises(SceneError, match=expected):
        load_scene(path)
    result = validate_in_subprocess(path, timeout=60)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr


def test_degenerate_mesh_file_is_refused(tmp_path):
    path = mesh_scene(tmp_path)
    (tmp_path / "meshes" / "cloth.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n")
    with pytest.raises(SceneError, match="cloth.0.mesh"):
        load_scene(path)


@in_ci_tier
def test_mesh_cloth_carries_fluid(tmp_path):
    # a block of fluid falls onto the tablecloth pinned all round its rim: the cloth catches it and sags, no leaks
    x, _ = read_mesh(TABLECLOTH)
    rim = np.flatnonzero(np.linalg.norm(x[:, :2], axis=1) > 0.299).tolist()
    run = Run(load_scene(mesh_scene(tmp_path, pin_vertices=rim, pin_box=None)), device="cpu", threads=2)
    try:
        lowest = []
        for _ in range(3):
            frame = run.advance_frame()
            lowest.append(frame["cloth_x"][:, 2].min())
            # no particle below the cloth: the rim holds it up, so fluid under its lowest point went through
            assert frame["fluid_x"][:, 2].min() > lowest[-1] - run.model.fluid_smoothing_length
        assert max(f["near_cloth_count"] for f in run.stats["frames"]) > 50
        assert sum(f["leak_count"] for f in run.stats["frames"]) == 0
        assert min(lowest) < run.model.cloth_x0[:, 2].min() - 0.1, "the cloth sags under the fluid"
    finally:
        run.close()
