"""`starnav eval RUN DATA_DIR`: pose errors of a trained run on a dataset split, in physical units."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

from starnav.data.check import Sample, load_checked
from starnav.data.layout import config_differences
from starnav.data.split import assign
from starnav.io.atomic import write_text_atomic
from trainer import checkpoint
from trainer.codec import codec_from_meta, general_labels
from trainer.data import spec_problem
from trainer.distributed import resolve_device
from trainer.errors import TrainerError
from trainer.infer import predict_samples, spec_of
from trainer.metrics import finite_or_none
from trainer.timeinput import check_samples as check_time_samples

EVAL_SPLITS = ("test", "val", "train", "all")


def select(samples: list[Sample], split: str, fractions: list[float]) -> list[Sample]:
    """The samples of one split under the run's fractions ('all': every sample)."""
    if split == "all":
        return list(samples)
    if split not in EVAL_SPLITS:
        raise TrainerError(f"--split: unknown split {split!r}; choose test, val, train or all")
    by_index = {s.index: s for s in samples}
    return [by_index[i] for i in assign(by_index, fractions)[split]]


def compatible(ckpt: dict[str, Any], check_config: dict[str, Any], data_dir: Path, log: Callable[[str], None]) -> None:
    """TrainerError if the network cannot read this dataset's images; a note if its config differs."""
    spec = spec_of(ckpt)
    problem = spec_problem(spec, check_config, codec_from_meta(ckpt["meta"]).full)
    if problem:
        raise TrainerError(f"{data_dir}: {problem}")
    diffs = config_differences(ckpt["meta"]["data"]["config"], check_config)
    if diffs:
        log(f"note: {data_dir} differs from the training data ({'; '.join(diffs[:4])})")


def evaluate(run: Path, data_dir: Path, split: str = "test", which: str = "best", device: str = "auto",
             batch_size: int = 32, workers: int = 0, skip_bad: bool = False, log: Callable[[str], None] = print,
             refine: bool = False) -> dict[str, Any]:
    """Write RUN/report.json, RUN/scatter_<split>.png and RUN/predictions_<split>.csv; return the report.

    With ``refine`` the network's poses seed the pose solver (:mod:`trainer.refine`) and the
    report gains the hybrid's errors and the Cramer-Rao bound.
    """
    run, data_dir = Path(run), Path(data_dir)
    path = checkpoint.find(run, which)
    ckpt = checkpoint.load(path)
    meta = ckpt["meta"]
    spec = spec_of(ckpt)
    check = load_checked(data_dir, spec.kind, skip_bad, log=log)
    compatible(ckpt, check.config, data_dir, log)
    samples = select(check.samples, split, meta["split"])
    if not samples:
        raise TrainerError(f"--split {split}: no samples of {data_dir} fall in this split")
    check_time_samples(meta, samples, str(data_dir), log)
    codec = codec_from_meta(meta)
    if codec.full != general_labels(samples):
        raise TrainerError(f"{data_dir}: its labels are {'general' if general_labels(samples) else 'the seed form'}; "
                           f"the run was trained on {'general labels' if codec.full else 'the seed form'}")
    pred = predict_samples(ckpt, samples, resolve_device(device), batch_size, workers)
    true = codec.truth(samples)
    report: dict[str, Any] = codec.metrics(pred, true)
    report.update(codec.baseline_metrics(meta["baseline"], true))
    dm = check.config.get("distance_model")
    report.update({
        "n": len(samples), "split": split, "distance_model": dm,
        "radius": check.config.get("radius") if dm == "sphere" else None,
        "data_dir": str(data_dir.resolve()), "checkpoint": str(path), "epoch": ckpt["epoch"], "arch": meta["arch"],
        "target": meta["target"], "skipped_bad_rows": check.bad_rows,
    })
    if meta.get("time"):
        report["time_input"] = list(meta["time"]["features"])
    if codec.full:
        report.update(rig=check.config.get("rig", "seed"), attitude=check.config.get("attitude", "yaw"),
                      velocity=check.config.get("velocity", "none"), aberration=bool(check.config.get("aberration", False)))
    hybrid_pred = None
    if refine:
        from trainer.refine import checkpoint_prior_sigma
        from trainer.refine import refine as refine_poses

        hybrid_pred, hybrid = refine_poses(check.config, data_dir, samples, pred, true, max(1, workers),
                                           checkpoint_prior_sigma(ckpt))
        report.update(hybrid)
    report = finite_or_none(report)
    write_text_atomic(run / "report.json", json.dumps(report, indent=2) + "\n")
    write_text_atomic(run / f"predictions_{split}.csv", "\n".join(codec.prediction_lines(samples, pred)) + "\n")
    if hybrid_pred is not None:  # the hybrid's poses, in the same columns (the solver's where it solved)
        write_text_atomic(run / f"predictions_hybrid_{split}.csv", "\n".join(codec.prediction_lines(samples, hybrid_pred)) + "\n")
    from trainer.plots import full_pose_scatter, scatter

    title = f"{run.name}: {split} split, n={len(samples)}"
    (full_pose_scatter if codec.full else scatter)(pred, true, run / f"scatter_{split}.png", title)
    log(format_table(report))
    return report


def _f(v: Any) -> str:
    return "-" if v is None else f"{v:,.4g}"


def _head(r: dict[str, Any]) -> str:
    return f"{r['split']} split: n={r['n']}, stars: {r['distance_model']}" + (f" radius {r['radius']:g}e6 km" if r.get("radius") else "")


def _table(head: str, rows: list[tuple[str, str, str]]) -> str:
    w0 = max(len(a) for a, _, _ in rows)
    w1 = max(len(b) for _, b, _ in rows)
    return "\n".join([head] + [f"  {a:<{w0}}  {b:>{w1}}  {c}" for a, b, c in rows])


def format_full_pose_table(r: dict[str, Any]) -> str:
    """A short text table of a full-pose (rot6d) report."""
    f = _f
    rows = [
        ("", "model", "mean baseline"),
        ("position RMSE (km, 3-D)", f(r["position_rmse_km"]), f(r["baseline_position_rmse_km"])),
        ("position median / p95 (km)", f"{f(r['position_median_km'])} / {f(r['position_p95_km'])}", ""),
        ("x / z / y RMSE (km)", f"{f(r['x_rmse_km'])} / {f(r['z_rmse_km'])} / {f(r['y_rmse_km'])}", f(r["baseline_y_rmse_km"])),
        ("attitude error median (deg)", f(r["attitude_error_median_deg"]), f(r["baseline_attitude_error_median_deg"])),
        ("attitude error p95 (deg)", f(r["attitude_error_p95_deg"]), f(r["baseline_attitude_error_p95_deg"])),
    ]
    if "velocity_rmse_kms" in r:
        rows.append(("velocity RMSE (km/s)", f(r["velocity_rmse_kms"]), f(r["baseline_velocity_rmse_kms"])))
    if "hybrid_success_rate" in r:
        rows += [
            ("hybrid (network + solver) position RMSE (km)", f(r["hybrid_position_rmse_km"]), ""),
            ("hybrid position median (km)", f(r["hybrid_position_median_km"]), ""),
            ("hybrid attitude error median / p95 (deg)",
             f"{f(r['hybrid_attitude_error_median_deg'])} / {f(r['hybrid_attitude_error_p95_deg'])}", ""),
        ]
        if "hybrid_velocity_rmse_kms" in r:
            rows.append(("hybrid velocity RMSE (km/s)", f(r["hybrid_velocity_rmse_kms"]), ""))
        rows += [
            ("hybrid success rate / position fixed", f"{f(r['hybrid_success_rate'])} / {f(r['hybrid_position_fixed_rate'])}", ""),
            ("hybrid seconds per pair", f(r.get("hybrid_seconds_per_pair")), ""),
        ]
    return _table(_head(r), rows)


def format_table(r: dict[str, Any]) -> str:
    """A short text table of the report."""
    if "attitude_error_median_deg" in r:
        return format_full_pose_table(r)
    f = _f
    rows = [
        ("", "model", "mean baseline"),
        ("position RMSE (km)", f(r["position_rmse_km"]), f(r["baseline_position_rmse_km"])),
        ("position median / p95 (km)", f"{f(r['position_median_km'])} / {f(r['position_p95_km'])}", ""),
        ("x / z RMSE (km)", f"{f(r['x_rmse_km'])} / {f(r['z_rmse_km'])}", ""),
        ("yaw MAE (deg)", f(r["yaw_mae_deg"]), f(r["baseline_yaw_mae_deg"])),
        ("yaw median / p95 (deg)", f"{f(r['yaw_median_deg'])} / {f(r['yaw_p95_deg'])}", ""),
        ("seed MSE (1e6 km, theta)", f(r["seed_mse"]), f(r.get("baseline_seed_mse"))),
    ]
    if "hybrid_success_rate" in r:
        rows += [
            ("hybrid (network + solver) position RMSE (km)", f(r["hybrid_position_rmse_km"]), ""),
            ("hybrid yaw MAE (deg)", f(r["hybrid_yaw_mae_deg"]), ""),
            ("hybrid success rate", f(r["hybrid_success_rate"]), ""),
            ("hybrid seconds per pair", f(r.get("hybrid_seconds_per_pair")), ""),
            ("hybrid window 1-sigma: position (km), yaw (deg)",
             f"{f(r.get('hybrid_prior_sigma_km'))}, {f(r.get('hybrid_prior_sigma_yaw_deg'))}", ""),
            ("bound x / z (km), yaw (arcsec)", f"{f(r.get('crb_x_km'))} / {f(r.get('crb_z_km'))}, {f(r.get('crb_yaw_arcsec'))}", ""),
        ]
    return _table(_head(r), rows)
