"""`starnav eval RUN DATA_DIR`: pose errors of a trained run on a dataset split, in physical units."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable


from starnav.dataset import config_differences, write_text_atomic
from trainer import checkpoint
from trainer.distributed import resolve_device
from trainer.errors import TrainerError
from trainer.infer import predict_samples, spec_of, truth_of
from trainer.metrics import baseline_metrics, finite_or_none, pose_metrics
from starnav.split import assign
from starnav.validate import Sample
from trainer.probe import load_checked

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
    res = int(check_config["resolution"])
    if res != spec.resolution:
        raise TrainerError(f"{data_dir}: images are {res} px, the run was trained on {spec.resolution} px images")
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
    pred = predict_samples(ckpt, samples, resolve_device(device), batch_size, workers)
    true = truth_of(samples)
    report: dict[str, Any] = pose_metrics(pred, true)
    report.update(baseline_metrics(meta["baseline"], true))
    dm = check.config.get("distance_model")
    report.update({
        "n": len(samples), "split": split, "distance_model": dm,
        "radius": check.config.get("radius") if dm == "sphere" else None,
        "data_dir": str(data_dir.resolve()), "checkpoint": str(path), "epoch": ckpt["epoch"], "arch": meta["arch"],
        "target": meta["target"], "skipped_bad_rows": check.bad_rows,
    })
    if refine:
        from trainer.refine import refine as refine_poses

        _, hybrid = refine_poses(check.config, data_dir, samples, pred, true, max(1, workers))
        report.update(hybrid)
    report = finite_or_none(report)
    write_text_atomic(run / "report.json", json.dumps(report, indent=2) + "\n")
    lines = ["index,x_true,z_true,yaw_true_deg,x_pred,z_pred,yaw_pred_deg"]
    for k, s in enumerate(samples):
        lines.append(f"{s.index},{s.x!r},{s.z!r},{s.yaw_deg!r},{pred['x'][k]!r},{pred['z'][k]!r},{pred['yaw_deg'][k]!r}")
    write_text_atomic(run / f"predictions_{split}.csv", "\n".join(lines) + "\n")
    from trainer.plots import scatter

    scatter(pred, true, run / f"scatter_{split}.png", f"{run.name}: {split} split, n={len(samples)}")
    log(format_table(report))
    return report


def format_table(r: dict[str, Any]) -> str:
    """A short text table of the report."""
    def f(v: Any) -> str:
        return "-" if v is None else f"{v:,.4g}"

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
            ("bound x / z (km), yaw (arcsec)", f"{f(r.get('crb_x_km'))} / {f(r.get('crb_z_km'))}, {f(r.get('crb_yaw_arcsec'))}", ""),
        ]
    w0 = max(len(a) for a, _, _ in rows)
    w1 = max(len(b) for _, b, _ in rows)
    head = f"{r['split']} split: n={r['n']}, stars: {r['distance_model']}" + (f" radius {r['radius']:g}e6 km" if r.get("radius") else "")
    return "\n".join([head] + [f"  {a:<{w0}}  {b:>{w1}}  {c}" for a, b, c in rows])
