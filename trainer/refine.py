"""The hybrid: the network's predicted poses seed the core's pose solver (``--refine``).

Samples the solver cannot solve keep the network's pose, so the hybrid's errors
cover every sample; ``hybrid_success_rate`` says how many were refined.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from starnav.solve_dataset import bound_for, solve_samples, solver_for
from starnav.validate import Sample
from trainer.metrics import pose_metrics


def refine(config: dict[str, Any], data_dir: Path, samples: Sequence[Sample], pred: dict[str, np.ndarray],
           true: dict[str, np.ndarray], workers: int = 1) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Refined poses (network pose where the solver failed) and the report's hybrid_* and crb_* keys."""
    gen_config, solver = solver_for(config, Path(data_dir))
    y0 = 0.5 * sum(solver.bounds["y"])
    priors = {s.index: np.array([pred["x"][k], pred["z"][k], y0, pred["yaw_deg"][k]]) for k, s in enumerate(samples)}
    results = solve_samples(solver, samples, priors, workers)
    hybrid = {key: np.array(pred[key], dtype=np.float64).copy() for key in ("x", "z", "yaw_deg")}
    solved = np.zeros(len(samples), dtype=bool)
    for k, s in enumerate(samples):
        r = results[s.index]
        if r.solved:
            solved[k] = True
            hybrid["x"][k], hybrid["z"][k], hybrid["yaw_deg"][k] = r.x, r.z, r.yaw_deg
            if not r.position_observable:  # the solver holds position where stars cannot fix it: keep the network's
                hybrid["x"][k], hybrid["z"][k] = pred["x"][k], pred["z"][k]
    m = pose_metrics(hybrid, true)
    ok = [results[s.index] for s in samples if results[s.index].solved]
    sigma = float(np.median([r.sigma_px for r in ok])) if ok else float("nan")
    keys: dict[str, Any] = {
        "hybrid_position_rmse_km": m["position_rmse_km"], "hybrid_position_median_km": m["position_median_km"],
        "hybrid_yaw_mae_deg": m["yaw_mae_deg"], "hybrid_yaw_median_deg": m["yaw_median_deg"],
        "hybrid_success_rate": float(solved.mean()) if len(samples) else float("nan"),
        "hybrid_seconds_per_pair": float(np.mean([results[s.index].seconds for s in samples])) if samples else float("nan"),
        "hybrid_position_observable": bool(solver.position_free), "centroid_sigma_px": sigma,
    }
    if ok:
        keys.update(bound_for(gen_config, solver, list(samples), sigma, 100))
    return hybrid, keys
