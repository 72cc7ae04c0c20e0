"""The ``cloth_intersections`` stat (``collision.intersections``): the device count of (edge, triangle) pairs of cloth
through cloth equals the brute-force float64 reference (``cloth_intersections.intersecting_edge_triangle_pairs``) on
crumpled meshes and on sheets crossed by hand, is 0 for sheets apart, reaches stats.json and the run's summary, and
leaves the frames as they were."""

import json

import numpy as np
import pytest
import tomli_w
import warp as wp
from cloth_intersections import intersecting_edge_triangle_pairs, intersecting_pairs
from helpers import fluid_scene, merge, run_cli

from sphcloth.collision.intersections import ClothIntersections
from sphcloth.run import Run, summarize
from sphcloth.scene import parse_scene


def grid_sheet(nx: int, ny: int, spacing: float, first: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A flat nx x ny grid in the x-y plane from the origin (points (nx ny, 3) [m]) and its triangles (two a quad,
    split along the (i, j)-(i + 1, j + 1) diagonal), vertex indices from ``first``."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x = np.stack([i.ravel() * spacing, j.ravel() * spacing, np.zeros(nx * ny)], 1)
    v = (i[:-1, :-1] * ny + j[:-1, :-1]).ravel() + first
    tri = np.concatenate([np.stack([v, v + ny, v + ny + 1], 1), np.stack([v, v + ny + 1, v + 1], 1)])
    return x, tri


def device_count(x: np.ndarray, tri: np.ndarray) -> int:
    device = wp.get_device()  # cpu, or the --device of the test run
    check = ClothIntersections(tri, len(x), device)
    return check.count(wp.array(np.asarray(x, np.float32), dtype=wp.vec3, device=device))


@pytest.mark.parametrize("seed", range(4))
def test_the_count_on_crumpled_meshes_is_the_brute_force_count(seed):
    rng = np.random.default_rng(seed)
    # one sheet crumpled by noise of twice its spacing, and a second one crumpled into it
    x0, t0 = grid_sheet(9, 9, 0.01)
    x1, t1 = grid_sheet(7, 8, 0.012, first=len(x0))
    x = np.concatenate([x0, x1 + [0.01, 0.005, 0.0]]) + rng.normal(0.0, 0.02, (len(x0) + len(x1), 3))
    x = x.astype(np.float32)
    tri = np.concatenate([t0, t1])
    reference = len(intersecting_edge_triangle_pairs(x, tri))
    assert reference > 1000  # measured 1,461-1,860: these meshes pass through themselves many times
    assert len(intersecting_pairs(x, tri)) > 0  # the triangle-pair reference agrees that they intersect
    assert device_count(x, tri) == reference


def crossed_sheets(y: float):
    """A horizontal 9 x 9 sheet (1 cm spacing, z = 0) and a vertical 7 x 6 one in the plane y = ``y`` across it,
    x from 0.0125 m, z from -0.0231 m (so that no vertex or edge of either lies on the other)."""
    xa, ta = grid_sheet(9, 9, 0.01)
    xb, tb = grid_sheet(7, 6, 0.009, first=len(xa))
    xb = np.stack([xb[:, 0] + 0.0125, np.full(len(xb), y), xb[:, 1] - 0.0231], 1)
    return np.concatenate([xa, xb]).astype(np.float32), np.concatenate([ta, tb])


def test_two_crossed_sheets_count_what_the_brute_force_and_a_hand_count_find():
    x, tri = crossed_sheets(0.0437)
    # by hand: the 7 edges along z and the 6 diagonals of the vertical sheet's row of quads across z = 0 pass through
    # the horizontal sheet; of the horizontal sheet's row of quads across y = 0.0437, 5 edges along y (at x = 0.02 ..
    # 0.06 m) and 6 diagonals (meeting y = 0.0437 at x = 0.0137 .. 0.0637 m) lie within the vertical sheet's x range
    # (0.0125 .. 0.0665 m) and pass through it: 13 + 11, each through one triangle
    assert len(intersecting_edge_triangle_pairs(x, tri)) == 24
    assert device_count(x, tri) == 24


def test_two_parallel_sheets_apart_count_nothing():
    xa, ta = grid_sheet(9, 9, 0.01)
    xb, tb = grid_sheet(9, 9, 0.01, first=len(xa))
    # 3 mm above, a third of the spacing, shifted and turned a little: apart however close
    turn = np.deg2rad(20.0)
    rot = np.array([[np.cos(turn), -np.sin(turn), 0.0], [np.sin(turn), np.cos(turn), 0.0], [0.0, 0.0, 1.0]])
    xb = xb @ rot.T + [0.01, -0.01, 0.003]
    x, tri = np.concatenate([xa, xb]).astype(np.float32), np.concatenate([ta, tb])
    assert len(intersecting_edge_triangle_pairs(x, tri)) == 0
    assert device_count(x, tri) == 0


def crossed_scene() -> dict:
    """Two sheets pinned everywhere, one through the other (a crossing that nothing can undo), over a little fluid."""
    sheet = {"solver": "xpbd", "pin": "all"}
    return fluid_scene(
        name="crossed",
        simulation={"frame_rate": 100.0, "frames": 2},
        fluid={"particle_count": 720, "blocks": [{"lower": [0.0, 0.0, 0.0], "upper": [0.12, 0.12, 0.05]}]},
        cloth=[
            {**sheet, "resolution": [9, 9], "size": [0.08, 0.08], "center": [0.06, 0.06, 0.2]},
            {
                **sheet,
                "resolution": [6, 6],
                "size": [0.05, 0.05],
                "center": [0.0613, 0.0637, 0.2031],
                "rotation": [90.0, 0.0, 0.0],
            },
        ],
    )


def test_a_run_of_crossed_sheets_counts_them_in_stats_json_and_warns(tmp_path):
    path = tmp_path / "crossed.toml"
    path.write_text(tomli_w.dumps(crossed_scene()))
    done = run_cli(["run", str(path), "--no-video", "--device", "cpu", "--threads", "1"], tmp_path / "out")
    assert done.returncode == 0, done.stderr
    frames = json.loads((tmp_path / "out" / "stats.json").read_text())["frames"]
    with np.load(tmp_path / "out" / "frames" / "frame_00001.npz") as f:
        reference = len(intersecting_edge_triangle_pairs(f["cloth_x"], f["cloth_tri"]))
    assert reference > 0
    assert [f["cloth_intersections"] for f in frames] == [reference, reference]
    warning = "warning: cloth intersects itself or another cloth in 2 frames (first: frame 0); see docs/limitations.md"
    assert warning in done.stdout.splitlines(), done.stdout


def test_fluid_alone_has_no_count_and_cloth_apart_counts_zero_and_the_frames_do_not_change():
    fluid = fluid_scene(
        fluid={"particle_count": 720, "blocks": [{"lower": [0.0, 0.0, 0.0], "upper": [0.12] * 2 + [0.05]}]}
    )
    run = Run(parse_scene(merge(fluid, {"simulation": {"frame_rate": 100.0}})), device="cpu", threads=1)
    run.advance_frame()
    assert run.intersections is None and "cloth_intersections" not in run.stats["frames"][0]
    run.close()
    # a sheet falling onto the fluid, with and without the check: the same frames bit for bit
    falling = merge(
        fluid,
        {
            "simulation": {"frame_rate": 100.0},
            "cloth": [
                {"resolution": [9, 9], "size": [0.1, 0.1], "center": [0.06, 0.06, 0.1], "pin": "none", "solver": "xpbd"}
            ],
        },
    )
    frames = []
    for check in (True, False):
        run = Run(parse_scene(falling), device="cpu", threads=1)
        if not check:
            run.intersections = None
        frames.append([run.advance_frame() for _ in range(3)])
        counts = [f.get("cloth_intersections") for f in run.stats["frames"]]
        assert counts == ([0, 0, 0] if check else [None, None, None])
        run.close()
    for a, b in zip(*frames, strict=True):
        for key in ("fluid_x", "fluid_v", "cloth_x", "cloth_v"):
            assert np.array_equal(a[key], b[key]), key


def test_the_summary_warns_only_where_a_frame_counts_an_intersection():
    frame = {"ms_per_step": 1.0, "step": 1, "fluid_active_count": 1, "max_speed": 0.0, "density_error_max": 0.0}
    stats = {"scene": "s", "device": "cpu", "cloth_vertex_count": 4}
    stats["frames"] = [{**frame, "frame": k, "leak_count": 0, "cloth_intersections": n} for k, n in enumerate([0, 0])]
    assert "warning" not in summarize(stats)
    stats["frames"] = [
        {**frame, "frame": k, "leak_count": 0, "cloth_intersections": n} for k, n in enumerate([0, 3, 0, 5])
    ]
    last = summarize(stats).splitlines()[-1]
    assert (
        last
        == "warning: cloth intersects itself or another cloth in 2 frames (first: frame 1); see docs/limitations.md"
    )
