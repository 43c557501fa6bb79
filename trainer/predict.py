"""`starnav predict RUN TOP.png BOTTOM.png` (one image per camera of the run's rig) or `starnav predict RUN DATA_DIR`: poses."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import torch

from starnav.data.check import load_checked
from trainer import checkpoint
from trainer.codec import codec_from_meta
from trainer.data import load_input
from trainer.distributed import resolve_device
from trainer.errors import TrainerError
from trainer.evaluate import compatible, select
from trainer.infer import check_image_files, model_from_checkpoint, predict_samples, spec_of
from trainer.metrics import KM_PER_UNIT
from trainer.timeinput import check_samples as check_time_samples
from trainer.timeinput import julian_years, scaling_from_meta


def predict_images(ckpt: dict[str, Any], paths: Sequence[Path], device: torch.device,
                   epoch: str | None = None) -> dict[str, float]:
    """The pose of one sample from one image per camera, in the run's camera order.

    ``epoch`` (ISO 8601, TDB): the images' time, required for a run trained with ``--time-input`` and refused otherwise.
    """
    spec = spec_of(ckpt)
    scaling = scaling_from_meta(ckpt["meta"])
    if scaling is not None and epoch is None:
        raise TrainerError("--epoch: the run was trained with --time-input; give the images' time, --epoch ISO8601 (TDB)")
    if scaling is None and epoch is not None:
        raise TrainerError("--epoch: the run was trained without --time-input; drop --epoch")
    inputs = [] if scaling is None else [torch.from_numpy(scaling.features([_epoch_text(epoch)]))]
    check_image_files(paths, spec)
    x = load_input(spec, *paths)[None]
    model = model_from_checkpoint(ckpt).to(device)
    with torch.no_grad():
        out = model(x.to(device), *(t.to(device) for t in inputs)).float().cpu().numpy()
    codec = codec_from_meta(ckpt["meta"])
    return codec.pose_dicts(codec.decode(out))[0]


def _epoch_text(epoch: str | None) -> str:
    """``--epoch`` checked (TrainerError naming the option when it is not an ISO 8601 date)."""
    julian_years(str(epoch), "--epoch")
    return str(epoch)


def run_predict(run: Path, inputs: Sequence[str], which: str = "best", device: str = "auto", split: str = "all",
                as_json: bool = False, out: Path | None = None, skip_bad: bool = False, log=print,
                refine: bool = False, epoch: str | None = None) -> list[dict[str, Any]]:
    """Predict and print (or write to ``out``: .json or .csv) the poses; returns them.

    ``epoch`` (ISO 8601, TDB): the images' time for a run trained with ``--time-input`` (a DATA_DIR's samples carry
    their own ``epoch_tdb``; ``epoch`` is refused there).

    With ``refine`` (a DATA_DIR only) each pose seeds the pose solver; solved samples take the
    solver's attitude (and velocity), and its position where it fixed one, and every row gains ``status``,
    ``position_fixed`` (0/1), ``position_fix`` ("stars", "bodies", "body+prior" or ""), ``sigma_x_km``, ``sigma_z_km`` and
    ``sigma_yaw_arcsec``.
    """
    ckpt = checkpoint.load(checkpoint.find(Path(run), which))
    dev = resolve_device(device)
    paths = [Path(p) for p in inputs]
    spec, codec = spec_of(ckpt), codec_from_meta(ckpt["meta"])
    cameras = tuple(spec.cameras)
    images = len(paths) == len(cameras) and not (len(paths) == 1 and paths[0].is_dir())
    if images:
        for p in paths:
            if not p.is_file():
                raise TrainerError(f"{p}: no such image file")
        poses = [{**{c: str(p) for c, p in zip(cameras, paths)}, **predict_images(ckpt, paths, dev, epoch)}]
        if epoch is not None:
            poses[0]["epoch_tdb"] = str(epoch)
    elif len(paths) == 1:
        data = paths[0]
        if data.is_file():
            raise TrainerError(f"{data}: give {' '.join(c.upper() for c in cameras)} images, or a dataset folder")
        if epoch is not None:
            raise TrainerError(f"--epoch is for images; the samples of {data} carry their own epoch_tdb")
        check = load_checked(data, spec_of(ckpt).kind, skip_bad, log=lambda m: log(m, err=True))
        compatible(ckpt, check.config, data, lambda m: log(m, err=True))
        samples = select(check.samples, split, ckpt["meta"]["split"])
        if not samples:
            raise TrainerError(f"--split {split}: no samples of {data} fall in this split")
        check_time_samples(ckpt["meta"], samples, str(data), lambda m: log(m, err=True))
        pred = predict_samples(ckpt, samples, dev)
        poses = [{"index": int(s.index), **p} for s, p in zip(samples, codec.pose_dicts(pred))]
        if refine:
            from trainer.refine import checkpoint_prior_sigma

            _refine_rows(poses, check.config, data, samples, pred, codec, checkpoint_prior_sigma(ckpt))
    else:
        raise TrainerError(f"give {' '.join(c.upper() + '.png' for c in cameras)} (one image per camera) or one DATA_DIR")
    if refine and images:
        raise TrainerError("--refine needs a DATA_DIR (the solver reads the dataset's configuration)")
    for p in poses:
        p["x_km"], p["z_km"] = p["x"] * KM_PER_UNIT, p["z"] * KM_PER_UNIT
        if "y" in p:
            p["y_km"] = p["y"] * KM_PER_UNIT
    if out is not None:
        out = Path(out)
        from starnav.io.atomic import write_text_atomic

        if out.suffix == ".json":
            write_text_atomic(out, json.dumps(poses, indent=2) + "\n")
        else:
            keys = list(poses[0])
            write_text_atomic(out, "\n".join([",".join(keys)] + [",".join(str(p[k]) for k in keys) for p in poses]) + "\n")
        log(f"wrote {len(poses)} poses to {out}", err=True)
    elif as_json:
        log(json.dumps(poses[0] if images else poses, indent=None))
    else:
        for p in poses:
            name = f"index {p['index']}" if "index" in p else Path(p[cameras[0]]).name
            log(f"{name}: {codec.pose_text(p)}")
    return poses


def _refine_rows(poses: list[dict[str, Any]], config: dict[str, Any], data: Path, samples, pred, codec,
                 sigma=None) -> None:
    """Replace the rows' poses by the hybrid's (:func:`trainer.refine.hybrid_poses`) and add the solver's status and 1-sigma columns.

    ``sigma``: the prior's window (see :func:`trainer.refine.refine`).
    """
    import math

    from starnav.solve.dataset import solve_samples, solver_for
    from trainer.refine import hybrid_poses, network_priors

    _, solver = solver_for(config, data)
    results = solve_samples(solver, samples, network_priors(solver, samples, pred),
                            prior_sigma=sigma if solver.yaw_only else None)
    for p, h in zip(poses, codec.pose_dicts(hybrid_poses(pred, samples, results))):
        r = results[p["index"]]
        p.update(h)
        p.update(status=r.status.replace(",", ";"), position_fixed=int(r.solved and r.position_observable), position_fix=r.position_fix,
                 sigma_x_km=r.sigma_x * KM_PER_UNIT, sigma_z_km=r.sigma_z * KM_PER_UNIT,
                 sigma_yaw_arcsec=r.sigma_yaw_deg * 3600.0 if math.isfinite(r.sigma_yaw_deg) else float("nan"))
