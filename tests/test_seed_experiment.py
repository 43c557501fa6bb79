"""The seed experiment script in --quick mode: it runs end to end and its table is complete and consistent."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_quick_seed_experiment(tmp_path: Path) -> None:
    out = tmp_path / "se"
    proc = subprocess.run([sys.executable, "bench/seed_experiment.py", "--quick", "--pairs", "40", "--blender-pairs", "2",
                           "--out", str(out)], capture_output=True, text=True, cwd=REPO, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((out / "results.json").read_text())
    rows = {r["experiment"]: r for r in result["rows"]}
    assert len(rows) == 6
    for r in rows.values():
        for key in ("position_rmse_km", "yaw_mae_deg", "seed_mse", "baseline_position_rmse_km", "crb_position_km", "crb_yaw_deg"):
            assert math.isfinite(r[key]) and r[key] >= 0, (r["experiment"], key)
        assert r["n_test"] > 0 and r["command"]
    # Physics from `starnav observe`: the position bound grows with the star distance; yaw's does not.
    crb = [rows[k]["crb_position_km"] for k in ("seed preset, our recipe", "seed preset, radius 1e4", "seed preset, radius 1e5",
                                                 "physical preset (real sky)")]
    assert crb == sorted(crb) and crb[-1] > 1e4 * crb[0]
    assert rows["physical preset (real sky)"]["star_distance_model"] == "Hipparcos distances"
    assert "| experiment |" in (out / "results.md").read_text()
