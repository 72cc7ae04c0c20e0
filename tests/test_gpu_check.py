"""The GPU check (benchmarks/gpu_check.py) runs every part on CPU at tiny sizes and writes results that parse."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
from gpu_check import PARTS  # noqa: E402
from helpers import in_ci_tier  # noqa: E402


@in_ci_tier
def test_dry_run_writes_every_part_with_a_status(tmp_path):
    out, work = tmp_path / "out", tmp_path / "work"
    command = [sys.executable, str(ROOT / "benchmarks" / "gpu_check.py"), "--device", "cpu", "--small"]
    done = subprocess.run(
        [*command, "--out", str(out), "--work", str(work)], capture_output=True, text=True, timeout=900
    )
    report = json.loads((out / "gpu_check.json").read_text())
    assert (out / "gpu_check.log").stat().st_size > 0
    assert sorted(p.name for p in out.iterdir()) == ["gpu_check.json", "gpu_check.log"]  # what the device returns
    assert list(report["parts"]) == list(PARTS)
    for name, entry in report["parts"].items():
        assert entry["status"] == "ok", (name, entry.get("reason"), done.stdout[-3000:])
        assert isinstance(entry["result"], dict) and entry["result"]["part"] == name
        assert entry["seconds"] <= entry["limit_s"] + 5
    assert done.returncode == 0, done.stdout[-3000:]
    parts = {name: entry["result"] for name, entry in report["parts"].items()}
    assert report["environment"]["warp_version"] and report["environment"]["device"] == "cpu"
    assert parts["compile"]["modules"] > 0
    assert set(parts["compare"]["scenes"]) == {"pour-water", "wet"}
    assert all(s["worst"]["leaks"] == 0 for s in parts["compare"]["scenes"].values())
    assert parts["tests"]["counts"].get("PASSED", 0) > 0
    assert parts["run"]["base"]["frames"] == parts["run"]["full"]["frames"] == 1
    rows = [r for name in PARTS if name.startswith("bench-") for r in parts[name]["rows"]]
    scenes = {(r["scene"], r["requested_particles"]) for r in rows}
    assert {s for s, _ in scenes} == {"pour", "drops", "two-sheets", "pour-water", "wet"}
    assert all(r["eager_steps_per_s"] > 0 and r["device_bytes_per_particle"] > 0 for r in rows)
