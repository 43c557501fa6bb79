"""The README's main job, `starnav demo`, end to end on a tiny setting (real Blender, real training)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def test_demo_generates_trains_evaluates_and_reports(tmp_path: Path) -> None:
    args = ["--out", "demo", "--n", "16", "--resolution", "32", "--samples", "2", "--epochs", "1", "--image-size", "32"]
    proc = subprocess.run([sys.executable, "-m", "starnav", "demo", *args], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    manifest = json.loads((tmp_path / "demo" / "data" / "shards" / "0000000.json").read_text())
    assert manifest["run"]["renderer"] == "cycles" and manifest["status"] == "complete"
    report = json.loads((tmp_path / "demo" / "run" / "report.json").read_text())
    assert report["split"] == "test" and report["n"] > 0 and report["distance_model"] == "sphere"
    assert "blender_gen/make.py" in proc.stdout and "-m trainer" in proc.stdout and "starnav eval" in proc.stdout
    assert "hybrid_success_rate" in report and "starnav solve" in proc.stdout
    solve = json.loads((tmp_path / "demo" / "run" / "solve_test.json").read_text())
    assert solve["n"] == report["n"] and 0 <= solve["solved"] <= solve["n"]
    for row in ("network", "solver, lost in space", "hybrid (network + solver)", "Cramer-Rao bound"):
        assert row in proc.stdout
    # Rerunning resumes: nothing is rendered again and training continues from the run folder.
    again = subprocess.run([sys.executable, "-m", "starnav", "demo", *args], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "0 rendered now" in again.stdout and "--resume" in again.stdout
