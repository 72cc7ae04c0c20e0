"""``sphcloth bench`` harness smoke test: structure and positive timings (never their size: machines are noisy)."""

import json

import pytest

from sphcloth.cli import main
from sphcloth.simulator import PHASES


def test_bench_writes_every_field(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--steps", "2", "--repeats", "2", "--particles", "4096", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "coupled / fluid-only" in table and "per-phase" in table
    report = json.loads(out.read_text())
    env = report["environment"]
    for key in ("device", "device_name", "warp_version", "commit", "threads"):
        assert key in env
    assert env["peak_rss_bytes"] > 0
    results = report["results"]
    assert {r["scene"] for r in results} == {"pour", "two-sheets", "drops", "fluid-only"}
    for r in results:
        assert 0 < r["ms_per_step_min"] <= r["ms_per_step_median"] <= r["ms_per_step_max"]
        assert r["steps_per_s"] > 0
        assert set(r["phases_ms"]) == set(PHASES)
        assert all(v >= 0 for v in r["phases_ms"].values())
        assert r["device_bytes_per_particle"] > 0
        assert abs(r["particles"] - 4096) < 0.05 * 4096
        if r["scene"] != "fluid-only":
            # the benchmark state has the fluid on the cloth, so coupling is exercised
            assert r["coupled_particle_count"] > 0, r["scene"]
            assert r["force_on_cloth_n"] > 0.0, r["scene"]
            assert r["cloth_triangles"] >= 8192
            # Table 1 (the paper's coupling) runs the paper's cloth; the exact coupling the scene's fabric sheet
            assert r["cloth_model"] == ("paper" if r["coupling"] == "harada2007" else "scene")
            assert not r["cloth_collision"]


def test_bench_times_cloth_collision_when_asked(tmp_path, capsys):
    out = tmp_path / "bench.json"
    args = ["bench", "--steps", "2", "--repeats", "1", "--particles", "4096", "--scenes", "two-sheets"]
    assert main([*args, "--coupling", "exact", "--cloth-collision", "--json", str(out)]) == 0
    (r,) = json.loads(out.read_text())["results"]
    assert r["cloth_collision"] and r["label"] == "two-sheets/exact+collision"
    assert r["phases_ms"]["cloth_contacts"] > 0 and 0 < r["collision_share"] < 1
    assert "collision" in capsys.readouterr().out


def test_bench_runs_the_coupling_on_the_papers_cloth_when_asked(tmp_path):
    # --cloth paper: the exact coupling's cost against fluid-only without the fabric's constraints; the rounds pair the
    # repeats of every case, so the ratio is taken per round
    out = tmp_path / "bench.json"
    args = ["bench", "--steps", "2", "--repeats", "3", "--particles", "4096", "--scenes", "pour,fluid-only"]
    assert main([*args, "--coupling", "exact", "--cloth", "paper", "--json", str(out)]) == 0
    pour, fluid = json.loads(out.read_text())["results"]
    assert pour["cloth_model"] == "paper" and pour["label"] == "pour/exact (paper cloth)"
    assert fluid["cloth_model"] is None
    assert len(pour["ms_per_step_repeats"]) == len(fluid["ms_per_step_repeats"]) == 3
    assert sorted(pour["ms_per_step_repeats"])[1] == pour["ms_per_step_median"]


def test_bench_times_a_dfsph_scene_per_simulated_second(tmp_path):
    # pour-water's simulation.dt (2 ms, scaled with the spacing) is only its cap: the bench takes DFSPH's CFL step as
    # a run does, keeps the scene's XPBD cloth (the paper's explicit springs are unstable at that step), and reports
    # the wall time per simulated second beside ms/step, the only comparison across solvers whose steps differ
    out = tmp_path / "bench.json"
    args = ["bench", "--steps", "2", "--repeats", "2", "--particles", "4096", "--scenes", "pour-water"]
    assert main([*args, "--coupling", "harada2007", "--json", str(out)]) == 0
    (r,) = json.loads(out.read_text())["results"]
    assert r["cloth_model"] == "scene" and r["label"] == "pour-water"
    assert not r["cuda_graph"]
    from sphcloth import load_scene
    from sphcloth.scene import resolution

    _, spacing, cap = resolution(load_scene("pour-water"), 4096)
    assert 0 < r["dt_mean_s"] <= cap * (1 + 1e-9)
    assert r["wall_s_per_simulated_s"] == pytest.approx(r["ms_per_step_median"] * 1e-3 / r["dt_mean_s"], rel=0.5)
