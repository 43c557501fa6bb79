"""The hybrid: the network's predicted poses seed the core's pose solver (``--refine``).

The network's poses are uncertain priors: the solver searches lost in space's position grid
and yaw votes only within a window around each (``WINDOW_SIGMAS`` times the network's own
validation error, :func:`prior_sigma`) and falls back to the full lost-in-space search when
the window holds no pose that solves.  Samples the solver cannot solve keep the network's
pose, so the hybrid's errors cover every sample; ``hybrid_success_rate`` says how many were
refined.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from starnav.data.check import Sample
from starnav.solve.dataset import bound_for, solve_samples, solver_for
from trainer.metrics import KM_PER_UNIT, pose_metrics

GAUSS_RMS_PER_MAE = math.sqrt(math.pi / 2.0)
"""RMS over mean absolute error of a normal distribution: the yaw 1-sigma from a validation yaw MAE."""
GAUSS_MEDIAN_ABS = 0.6744897501960817
"""Median of |X| for a standard normal X: the yaw 1-sigma from a validation attitude error's median."""


def prior_sigma(row: Mapping[str, Any] | None) -> tuple[float, float] | None:
    """(position 1-sigma per axis in 1e6 km, yaw 1-sigma in degrees) of a network from one validation row.

    ``row``: a metrics.csv row (or a checkpoint's history entry) with ``val_position_rmse_km`` and
    ``val_yaw_mae_deg`` (seed-form runs) or ``val_attitude_median_deg`` (full-pose runs); the
    2-D position RMSE is split over two axes, the yaw MAE scaled as a normal distribution's and
    the attitude error's median as a normal's |error| median (for a yaw-only attitude the
    attitude error is the yaw error).  None when the row lacks them (the prior is then refined
    as exact).
    """
    if not row:
        return None
    try:
        pos = float(row["val_position_rmse_km"])
        if row.get("val_yaw_mae_deg") not in (None, ""):
            yaw = float(row["val_yaw_mae_deg"]) * GAUSS_RMS_PER_MAE
        else:
            yaw = float(row["val_attitude_median_deg"]) / GAUSS_MEDIAN_ABS
    except (KeyError, TypeError, ValueError):
        return None
    if not (math.isfinite(pos) and math.isfinite(yaw) and pos > 0 and yaw > 0):
        return None
    return pos / math.sqrt(2.0) / KM_PER_UNIT, yaw


def checkpoint_prior_sigma(ckpt: Mapping[str, Any]) -> tuple[float, float] | None:
    """The prior 1-sigma of a checkpoint's network: its own epoch's validation errors (see :func:`prior_sigma`)."""
    rows = [r for r in ckpt.get("history") or () if r.get("epoch") == ckpt.get("epoch")]
    return prior_sigma(rows[-1] if rows else None)


def run_prior_sigma(run: Path) -> tuple[float, float] | None:
    """The prior 1-sigma of RUN's best.pt from RUN/metrics.csv (the epoch of lowest validation loss)."""
    try:
        with open(Path(run) / "metrics.csv", newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.DictReader(fh) if r.get("val_loss") not in (None, "")]
        best = min(rows, key=lambda r: float(r["val_loss"])) if rows else None
    except (OSError, ValueError):
        return None
    return prior_sigma(best)


def network_priors(solver: Any, samples: Sequence[Sample], pred: Mapping[str, np.ndarray]) -> dict[int, np.ndarray]:
    """Each sample's network pose as the solver's prior: seed-form (x, z, yaw_deg) or full-pose (x, z, y, quat[, v]) predictions."""
    from starnav.solve.dataset import solver_prior

    y0 = 0.5 * sum(solver.bounds["y"])
    out = {}
    for k, s in enumerate(samples):
        if "quat" in pred:
            out[s.index] = solver_prior(solver, float(pred["x"][k]), float(pred["z"][k]), float(pred["y"][k]),
                                        quat=pred["quat"][k], velocity=pred["v"][k] if "v" in pred else None)
        else:
            out[s.index] = solver_prior(solver, float(pred["x"][k]), float(pred["z"][k]), y0, yaw_deg=float(pred["yaw_deg"][k]))
    return out


def hybrid_poses(pred: Mapping[str, np.ndarray], samples: Sequence[Sample], results: Mapping[int, Any]) -> dict[str, np.ndarray]:
    """The network's poses with the solver's where it solved: attitude (and velocity), and position where observable."""
    from starnav.geometry.frames import quaternion_to_matrix

    full = "quat" in pred
    hybrid = {key: np.array(v, dtype=np.float64).copy() for key, v in pred.items()}
    for k, s in enumerate(samples):
        r = results[s.index]
        if not r.solved:
            continue
        if full:
            q = np.asarray(r.quat, dtype=np.float64)
            hybrid["quat"][k], hybrid["rot"][k] = q, quaternion_to_matrix(q)
            if "v" in hybrid and r.velocity is not None:
                hybrid["v"][k] = r.velocity
        else:
            hybrid["yaw_deg"][k] = r.yaw_deg
        if r.position_observable:  # the solver holds position where neither stars nor bodies fix it: keep the network's
            hybrid["x"][k], hybrid["z"][k] = r.x, r.z
            if full:
                hybrid["y"][k] = r.y
    return hybrid


def refine(config: dict[str, Any], data_dir: Path, samples: Sequence[Sample], pred: dict[str, np.ndarray],
           true: dict[str, np.ndarray], workers: int = 1,
           sigma: tuple[float, float] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Refined poses (network pose where the solver failed) and the report's hybrid_* and crb_* keys.

    ``pred``/``true``: seed-form (x, z, yaw_deg) or full-pose (x, z, y, rot, quat[, v]) poses.
    ``sigma``: the network's (position per axis in 1e6 km, yaw in deg) 1-sigma (:func:`checkpoint_prior_sigma`):
    a yaw-only solver searches within its window; None (and any general-attitude solver) refines
    each pose as an exact prior, falling back to lost in space.
    """
    gen_config, solver = solver_for(config, Path(data_dir))
    full = "quat" in pred
    results = solve_samples(solver, samples, network_priors(solver, samples, pred), workers,
                            prior_sigma=sigma if solver.yaw_only else None)
    hybrid = hybrid_poses(pred, samples, results)
    solved = np.array([results[s.index].solved for s in samples], dtype=bool)
    fixed = np.array([results[s.index].solved and results[s.index].position_observable for s in samples], dtype=bool)
    if full:
        from trainer.fullpose import metrics as full_metrics

        m = full_metrics(hybrid, true)
        keys: dict[str, Any] = {
            "hybrid_position_rmse_km": m["position_rmse_km"], "hybrid_position_median_km": m["position_median_km"],
            "hybrid_attitude_error_median_deg": m["attitude_error_median_deg"],
            "hybrid_attitude_error_p95_deg": m["attitude_error_p95_deg"],
        }
        if "velocity_rmse_kms" in m:
            keys["hybrid_velocity_rmse_kms"] = m["velocity_rmse_kms"]
    else:
        m = pose_metrics(hybrid, true)
        keys = {
            "hybrid_position_rmse_km": m["position_rmse_km"], "hybrid_position_median_km": m["position_median_km"],
            "hybrid_yaw_mae_deg": m["yaw_mae_deg"], "hybrid_yaw_median_deg": m["yaw_median_deg"],
        }
    ok = [results[s.index] for s in samples if results[s.index].solved]
    sigma_px = float(np.median([r.sigma_px for r in ok])) if ok else float("nan")
    keys.update({
        "hybrid_success_rate": float(solved.mean()) if len(samples) else float("nan"),
        "hybrid_position_fixed_rate": float(fixed.mean()) if len(samples) else float("nan"),
        "hybrid_seconds_per_pair": float(np.mean([results[s.index].seconds for s in samples])) if samples else float("nan"),
        "hybrid_position_observable": bool(solver.position_free or fixed.any()), "centroid_sigma_px": sigma_px,
        "hybrid_prior_sigma_km": sigma[0] * KM_PER_UNIT if sigma and solver.yaw_only else None,
        "hybrid_prior_sigma_yaw_deg": sigma[1] if sigma and solver.yaw_only else None,
        "hybrid_lost_in_space_fallbacks": sum(results[s.index].mode == "lost-in-space after prior" for s in samples),
    })
    if ok:
        keys.update(bound_for(gen_config, solver, list(samples), sigma_px, 100))
    return hybrid, keys
