"""Pose errors in physical units: km for position, degrees for yaw; the seed's MSE."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from trainer.targets import circular_mean_deg, yaw_error_deg

KM_PER_UNIT = 1e6
"""Labels are in 1e6 km."""


def pose_metrics(pred: dict[str, np.ndarray], true: dict[str, np.ndarray]) -> dict[str, float]:
    """Errors of predicted x, z (1e6 km) and yaw (deg) against the truth; keys as in report.json."""
    dx = (np.asarray(pred["x"]) - np.asarray(true["x"])) * KM_PER_UNIT
    dz = (np.asarray(pred["z"]) - np.asarray(true["z"])) * KM_PER_UNIT
    dist = np.hypot(dx, dz)
    dyaw = yaw_error_deg(pred["yaw_deg"], true["yaw_deg"])
    theta_p = np.sin(np.radians(np.asarray(pred["yaw_deg"])) / 2.0)
    theta_t = np.sin(np.radians(np.asarray(true["yaw_deg"])) / 2.0)
    seed_sq = np.concatenate([(dx / KM_PER_UNIT) ** 2, (dz / KM_PER_UNIT) ** 2, (theta_p - theta_t) ** 2])
    return {
        "position_rmse_km": float(np.sqrt(np.mean(dist**2))),
        "position_median_km": float(np.median(dist)),
        "position_p95_km": float(np.percentile(dist, 95)),
        "x_rmse_km": float(np.sqrt(np.mean(dx**2))),
        "z_rmse_km": float(np.sqrt(np.mean(dz**2))),
        "yaw_mae_deg": float(np.mean(dyaw)),
        "yaw_median_deg": float(np.median(dyaw)),
        "yaw_p95_deg": float(np.percentile(dyaw, 95)),
        "seed_mse": float(np.mean(seed_sq)),
    }


def baseline_of(x: np.ndarray, z: np.ndarray, yaw_deg: np.ndarray) -> dict[str, float]:
    """The constant prediction 'training-split mean' (circular mean for yaw)."""
    return {"x": float(np.mean(x)), "z": float(np.mean(z)), "yaw_deg": circular_mean_deg(yaw_deg)}


def baseline_metrics(baseline: dict[str, float], true: dict[str, np.ndarray]) -> dict[str, float]:
    """Errors of the constant baseline on the given truth."""
    n = len(true["x"])
    pred = {k: np.full(n, baseline[k]) for k in ("x", "z", "yaw_deg")}
    m = pose_metrics(pred, true)
    return {"baseline_position_rmse_km": m["position_rmse_km"], "baseline_yaw_mae_deg": m["yaw_mae_deg"],
            "baseline_seed_mse": m["seed_mse"]}


def finite_or_none(d: dict[str, Any]) -> dict[str, Any]:
    """JSON-safe copy: non-finite floats become None."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}
