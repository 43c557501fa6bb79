"""The training run: config, data, model, the epoch loop, checkpoints, metrics, resume, DDP.

Determinism: every random choice is seeded from --seed: model init, and the sample
order of epoch e (DistributedSampler(seed, epoch e), so a resumed run sees the same
order without replaying anything).  On CPU torch's deterministic algorithms are on,
so resuming after epoch k gives bitwise the same weights as an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import platform
import random
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, DistributedSampler

from starnav.data.check import DatasetCheck, Sample, load_checked
from starnav.data.split import assign, parse_fractions
from starnav.errors import ConfigError, DatasetError
from starnav.io.atomic import write_text_atomic
from trainer import checkpoint, distributed
from trainer.codec import codec_for
from trainer.data import EpochSampler, PairDataset, detect_all, input_spec, preload_inputs
from trainer.errors import TrainerError
from trainer.infer import autocast, outputs_for, spec_of
from trainer.model import build_model
from trainer.options import TrainConfig
from trainer.timeinput import build_time_model, model_inputs, sample_times, scaling_for

METRIC_COLUMNS = ("epoch", "train_loss", "val_loss", "val_position_rmse_km", "val_yaw_mae_deg", "val_yaw_median_deg",
                  "lr", "seconds")
"""metrics.csv of the seed's targets; full-pose runs have their codec's val_ columns in the middle."""
RESUME_MAY_CHANGE = ("epochs", "patience", "workers", "device", "progress", "time_limit", "cache")
"""Options a --resume may set differently from the original run; any other must match."""


def _jsonable(cfg: TrainConfig) -> dict[str, Any]:
    d = dataclasses.asdict(cfg)
    d["split"] = list(d["split"])
    return d


def resolve(options: dict[str, Any], explicit: set[str], resume: str | None) -> TrainConfig:
    """The run's config: the options, or for --resume the saved config with the allowed changes."""
    if resume is None:
        cfg = TrainConfig(**options)
        cfg.check()
        return cfg
    run = Path(resume)
    path = run / "config.json"
    if not run.is_dir():
        raise TrainerError(f"--resume: {run}: no such run folder")
    if not path.is_file():
        raise TrainerError(f"--resume: {path}: missing; not a run folder")
    if not (run / checkpoint.LAST).is_file():
        raise TrainerError(f"--resume: {run / checkpoint.LAST}: missing; nothing to resume")
    try:
        saved = json.loads(path.read_text(encoding="utf-8"))["train"]
    except (OSError, ValueError, KeyError) as exc:
        raise TrainerError(f"--resume: {path}: unreadable run config ({exc})") from None
    if options.get("out") not in (None, str(run)) and Path(options["out"]).resolve() != run.resolve():
        raise TrainerError(f"--out {options['out']}: a resumed run continues in its own folder {run}")
    merged = {**saved, "out": str(run), "data_dir": options["data_dir"]}
    for key in explicit - {"out", "data_dir"}:
        new, old = options[key], saved.get(key)
        if key == "split":
            new, old = list(parse_fractions(new)), list(old)
        if key in RESUME_MAY_CHANGE:
            merged[key] = options[key]
        elif new != old:
            raise TrainerError(f"--{key.replace('_', '-')} {new}: {path} has {old}; drop the option to resume the run as it was")
    merged["split"] = tuple(merged["split"])
    cfg = TrainConfig(**{k: v for k, v in merged.items() if k in {f.name for f in dataclasses.fields(TrainConfig)}})
    cfg.check()
    return cfg


def new_run_dir(base: Path = Path("runs")) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    path, k = base / stamp, 1
    while path.exists():
        k += 1
        path = base / f"{stamp}-{k}"
    return path


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_states() -> dict[str, Any]:
    """RNG states as tensors and plain Python values, so checkpoints load with torch.load(weights_only=True)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    s = {"python": random.getstate(), "numpy": [name, keys.tolist(), int(pos), int(has_gauss), float(cached)],
         "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        s["cuda"] = torch.cuda.get_rng_state_all()
    return s


def set_rng_states(s: dict[str, Any]) -> None:
    random.setstate(s["python"])
    name, keys, pos, has_gauss, cached = s["numpy"]
    np.random.set_state((name, np.array(keys, dtype=np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(s["torch"])
    if "cuda" in s and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(s["cuda"])


def lr_factor(schedule: str, epoch: int, epochs: int) -> float:
    """Closed-form LR multiplier of an epoch (0-based): a resumed or extended run recomputes it exactly.

    cosine: 0.5 (1 + cos(pi e / epochs)); step: x0.1 every max(1, epochs // 3) epochs; none: 1.
    """
    if schedule == "cosine":
        return 0.5 * (1.0 + math.cos(math.pi * min(epoch, epochs) / epochs))
    if schedule == "step":
        return 0.1 ** (epoch // max(1, epochs // 3))
    return 1.0


def make_scheduler(opt: torch.optim.Optimizer, cfg: TrainConfig) -> torch.optim.lr_scheduler.LambdaLR:
    """A per-epoch LambdaLR over lr_factor; reads cfg.epochs at each step, so --resume --epochs N extends the curve."""
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda e: lr_factor(cfg.lr_schedule, e, cfg.epochs))


def metric_columns(codec: Any) -> tuple[str, ...]:
    """metrics.csv's columns for a codec (the seed's: METRIC_COLUMNS)."""
    return ("epoch", "train_loss", "val_loss") + tuple(codec.val_columns) + ("lr", "seconds")


def write_metrics(history: list[dict[str, Any]], run: Path, columns: tuple[str, ...] = METRIC_COLUMNS) -> None:
    """metrics.csv, one row per epoch, written atomically."""
    lines = [",".join(columns)]
    for h in history:
        lines.append(",".join(repr(h[c]) if isinstance(h[c], float) else str(h[c]) for c in columns))
    write_text_atomic(run / "metrics.csv", "\n".join(lines) + "\n")


class MixedDataset(torch.utils.data.Dataset):
    """A folder's training samples followed by online ones; item j is item j % len in epoch j // len."""

    def __init__(self, folder: PairDataset, online: Any):
        self.folder, self.online = folder, online
        self.targets = folder.targets

    def __len__(self) -> int:
        return len(self.folder) + len(self.online)

    def __getitem__(self, j: int) -> Any:
        epoch, i = divmod(int(j), len(self))
        nf = len(self.folder)
        if i < nf:
            return self.folder[epoch * nf + i]
        return self.online[epoch * len(self.online) + i - nf]


def _prepare_data(cfg: TrainConfig, dist: distributed.Dist, log: Callable[[str], None],
                  online: Any = None) -> DatasetCheck:
    """Rank 0 checks the dataset (rendering the held-out folder first for --online alone); every rank gets its result."""
    result: Any = None
    if dist.main:
        try:
            if online is not None and not cfg.data_dir:
                from trainer.online import render_heldout

                render_heldout(online, Path(cfg.out) / "heldout", cfg.heldout, log)
                cfg.data_dir = str(Path(cfg.out) / "heldout")
            result = load_checked(cfg.data_dir, cfg.input, cfg.skip_bad, log=log)
        except (TrainerError, DatasetError, ConfigError) as exc:
            result = exc
    result = dist.broadcast(result)
    if isinstance(result, (TrainerError, DatasetError, ConfigError)):
        raise result
    return result


def _splits(cfg: TrainConfig, check: DatasetCheck) -> dict[str, list[Sample]]:
    samples = check.samples[: cfg.max_samples] if cfg.max_samples else check.samples
    by_index = {s.index: s for s in samples}
    parts = assign(by_index, cfg.split)
    out = {k: [by_index[i] for i in v] for k, v in parts.items()}
    for name in ("train", "val"):
        if not out[name]:
            raise TrainerError(f"--split: the {name} split of {cfg.data_dir} is empty ({len(samples)} samples); use more samples")
    return out


def _check_full_pose_options(cfg: TrainConfig, config: dict[str, Any], online: bool) -> None:
    """TrainerError for options that hold only for the seed's two cameras and yaw-only labels."""
    from trainer.archs import STAR_ARCHS

    probe = f"--rig {config.get('rig', 'seed')} --attitude {config.get('attitude', 'yaw')}"
    if cfg.arch in STAR_ARCHS:
        raise TrainerError(f"--arch {cfg.arch}: star-list models read the seed's two cameras; {cfg.data_dir} has {probe} "
                           "(use an image model such as resnet18)")
    if cfg.augment != "none":
        raise TrainerError(f"--augment {cfg.augment}: exact only for the seed's two cameras and yaw; {cfg.data_dir} has {probe}")
    if online:
        raise TrainerError(f"--online renders the seed's label form; {cfg.data_dir} has general labels ({probe})")


def _check_time_options(cfg: TrainConfig) -> None:
    """TrainerError for options ``--time-input`` cannot go with (``--online`` is refused by TrainConfig.check)."""
    from trainer.archs import STAR_ARCHS

    if cfg.arch in STAR_ARCHS:
        raise TrainerError(f"--time-input: --arch {cfg.arch} reads star lists of the seed's two cameras; "
                           "use an image model such as resnet18")


def train(cfg: TrainConfig, log: Callable[[str], None] = print, resume: bool = False) -> Path:
    """Train as configured; returns the run folder.  ``resume``: continue cfg.out from its last.pt."""
    dist = distributed.setup(cfg.device)
    try:
        return _train(cfg, dist, log if dist.main else (lambda _m: None), resume)
    finally:
        dist.close()


def _train(cfg: TrainConfig, dist: distributed.Dist, log: Callable[[str], None], resume: bool) -> Path:
    device = dist.device
    if device.type == "cpu":
        torch.use_deterministic_algorithms(True, warn_only=True)
    else:
        torch.backends.cudnn.benchmark = True
    if cfg.time_input:
        _check_time_options(cfg)
    online = None
    if cfg.online:
        from trainer.online import parse_online

        online = parse_online(cfg.online)
        if not cfg.data_dir:
            if not cfg.out:
                cfg.out = str(dist.broadcast(str(new_run_dir()) if dist.main else None))
            if not resume and ((Path(cfg.out) / checkpoint.LAST).exists() or (Path(cfg.out) / "config.json").exists()):
                raise TrainerError(f"--out {cfg.out}: already holds a run; use --resume {cfg.out} or another folder")
            Path(cfg.out).mkdir(parents=True, exist_ok=True)
    check = _prepare_data(cfg, dist, log, online)
    if not cfg.data_dir:
        cfg.data_dir = str(Path(cfg.out) / "heldout")
    config = check.config
    if online is not None:
        from trainer.online import ONLINE_BASE, check_compatible

        check_compatible(online, config, cfg.data_dir)
        if max(s.index for s in check.samples) >= ONLINE_BASE:
            raise TrainerError(f"--online: {cfg.data_dir} has indices >= {ONLINE_BASE}, where online samples start")
    from trainer.archs import STAR_ARCHS

    stars = cfg.stars if cfg.arch in STAR_ARCHS else 0
    position_range = float(config["position_range"])
    codec = codec_for(cfg.target, config, check.samples, cfg.data_dir)
    if codec.full:
        _check_full_pose_options(cfg, config, online is not None)
    scaling = scaling_for(config, check.samples, cfg.data_dir) if cfg.time_input else None
    spec = input_spec(config, cfg.input, cfg.image_size, cfg.downsample, cfg.channels, stars, codec.full)
    resolution = spec.resolution
    parts = _splits(cfg, check)
    train_s, val_s = parts["train"], parts["val"]

    if resume:
        run = Path(cfg.out)
    elif cfg.out:
        run = Path(cfg.out)
        if (run / checkpoint.LAST).exists() or (run / "config.json").exists():
            raise TrainerError(f"--out {run}: already holds a run; use --resume {run} or another folder")
    else:
        run = Path(dist.broadcast(str(new_run_dir()) if dist.main else None))
    if dist.main:
        try:
            run.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise TrainerError(f"--out {run}: cannot create the run folder ({exc.strerror})") from None
    dist.barrier()

    seed_everything(cfg.seed)
    outputs = codec.outputs
    net = (build_time_model if scaling is not None else build_model)(cfg.arch, cfg.channels, outputs, cfg.weights,
                                                                        cfg.norm).to(device)
    model: torch.nn.Module = net
    closed_form = bool(getattr(net, "closed_form", False))
    if closed_form and dist.active:
        raise TrainerError(f"--arch {cfg.arch}: is fitted in closed form on one process; run it without torchrun")
    if dist.active:
        model = torch.nn.parallel.DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    sched = make_scheduler(opt, cfg)
    amp = cfg.amp and device.type == "cuda"
    use_scaler = amp and not torch.cuda.is_bf16_supported()
    scaler = torch.amp.GradScaler("cuda", enabled=use_scaler)

    baseline = codec.baseline(train_s)
    meta = {
        "arch": cfg.arch, "norm": cfg.norm, "target": codec.target, "codec": codec.meta(), "input": dataclasses.asdict(spec),
        "split": list(cfg.split),
        "online": None if online is None else {"config": cfg.online, "samples_per_epoch": cfg.online_samples},
        "baseline": baseline,
        "data": {"dir": str(Path(cfg.data_dir).resolve()), "position_range": position_range, "resolution": resolution,
                 "distance_model": config.get("distance_model"), "radius": config.get("radius"),
                 "sampler": config.get("sampler"), "config": config},
    }
    if scaling is not None:
        meta["time"] = scaling.meta()
    history: list[dict[str, Any]] = []
    start_epoch, best_loss, since_best = 0, float("inf"), 0
    if resume:
        state = checkpoint.load(run / checkpoint.LAST)
        if dataclasses.asdict(spec_of(state)) != meta["input"] or state["meta"]["data"]["config"] != config:
            raise TrainerError(f"--resume: {run / checkpoint.LAST} was trained on another dataset configuration or input")
        if state["meta"].get("time") != meta.get("time"):
            raise TrainerError(f"--resume: {run / checkpoint.LAST} was trained "
                               f"{'with' if state['meta'].get('time') else 'without'} --time-input; resume it as it was")
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        for group, base in zip(opt.param_groups, sched.base_lrs):  # --epochs may have changed the curve
            group["lr"] = base * lr_factor(cfg.lr_schedule, state["epoch"], cfg.epochs)
        scaler.load_state_dict(state["scaler"])
        set_rng_states(state["rng"])
        start_epoch, best_loss, since_best = state["epoch"], state["best_val_loss"], state["epochs_since_best"]
        history = list(state["history"])
        baseline = state["meta"]["baseline"]
        meta["baseline"] = baseline
        if start_epoch >= cfg.epochs:
            log(f"{run}: already trained {start_epoch} epochs (--epochs {cfg.epochs}); nothing to do")
            return run

    if dist.main:
        info = {
            "train": _jsonable(cfg), "meta": {k: v for k, v in meta.items() if k != "data"}, "data": meta["data"],
            "samples": {k: len(v) for k, v in parts.items()}, "skipped_bad_rows": check.bad_rows,
            "world_size": dist.world, "effective_batch_size": cfg.batch_size * dist.world,
            "lr_rule": "--lr used as given for the effective batch (no automatic scaling)",
            "device": str(device), "amp": amp, "torch": torch.__version__, "python": platform.python_version(),
            "machine": platform.platform(), "command": " ".join(sys.argv), "resumed_at_epoch": start_epoch if resume else None,
        }
        write_text_atomic(run / "config.json", json.dumps(info, indent=2, default=str) + "\n")
        log(f"{run}: {cfg.arch} on {device} x{dist.world}, input {'x'.join(map(str, spec.shape()))}"
            f"{' + time (' + ', '.join(meta['time']['features']) + ')' if scaling is not None else ''}, "
            f"{len(train_s)} train / {len(val_s)} val / {len(parts['test'])} test samples")

    val_part = val_s[dist.rank::dist.world]
    if stars:
        cache = detect_all(list(train_s) + list(val_part), stars, max(1, cfg.workers), log)
    elif cfg.cache:
        cache = preload_inputs(list(train_s) + list(val_part), spec, max(1, cfg.workers), log)
    else:
        cache = None
    train_t = None if scaling is None else sample_times(scaling, train_s, cfg.data_dir)
    val_t = None if scaling is None else sample_times(scaling, val_part, cfg.data_dir)
    train_ds: Any = PairDataset(train_s, spec, codec.target, position_range, cfg.augment, cfg.seed, cache, codec=codec,
                                times=train_t)
    val_ds = PairDataset(val_part, spec, codec.target, position_range, cache=cache, codec=codec, times=val_t)
    if online is not None:
        from trainer.online import OnlineDataset

        online_ds = OnlineDataset(online, cfg.online_samples, spec, codec.target, cfg.seed, cfg.augment)
        online_ds.renderer()  # built once here; forked workers inherit it
        train_ds = MixedDataset(train_ds, online_ds)
    sampler = DistributedSampler(train_ds, num_replicas=dist.world, rank=dist.rank, shuffle=True, seed=cfg.seed)
    per_rank = len(sampler)
    loader_gen = torch.Generator()
    loader = DataLoader(train_ds, batch_size=cfg.batch_size, sampler=EpochSampler(sampler, len(train_ds)), num_workers=cfg.workers,
                        pin_memory=device.type == "cuda", persistent_workers=cfg.workers > 0,
                        drop_last=not closed_form and per_rank > 1 and per_rank % cfg.batch_size == 1, generator=loader_gen)
    show = dist.main and (sys.stderr.isatty() if cfg.progress is None else cfg.progress)
    from tqdm import tqdm

    t_start = time.perf_counter()
    for epoch in range(start_epoch, cfg.epochs):
        t0 = time.perf_counter()
        sampler.set_epoch(epoch)
        loader_gen.manual_seed(cfg.seed * 100003 + epoch)
        model.train()
        total, count = 0.0, 0
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not show, leave=False, dynamic_ncols=True)
        for x, y, _ in bar:
            inputs, y = model_inputs(x, device), y.to(device, non_blocking=True)
            if closed_form:  # the loss of the fit so far, then the batch joins its normal equations
                with torch.no_grad():
                    loss = F.mse_loss(model(*inputs).float(), y)
                net.accumulate(*inputs, y)
            else:
                opt.zero_grad(set_to_none=True)
                with autocast(device, amp):
                    out = model(*inputs)
                loss = F.mse_loss(out.float(), y)
                scaler.scale(loss).backward()
                scaler.step(opt)
                scaler.update()
            total += float(loss.detach()) * len(y)
            count += len(y)
            bar.set_postfix(loss=f"{total / count:.4g}")
        total, count = dist.sum([total, count])
        train_loss = total / max(count, 1)
        if closed_form:
            net.solve()
        lr_now = float(opt.param_groups[0]["lr"])
        if not closed_form:
            sched.step()

        idx, out = outputs_for(net, val_ds, device, cfg.batch_size, 0, amp)
        gathered = dist.gather((idx, out))
        idx = np.concatenate([g[0] for g in gathered])
        out = np.concatenate([g[1] for g in gathered])
        order = np.argsort(idx, kind="stable")
        idx, out = idx[order], out[order]
        val_sorted = sorted(val_s, key=lambda s: s.index)
        y_true = codec.encode(val_sorted)
        val_loss = float(np.mean((out.astype(np.float64) - y_true) ** 2))
        m = codec.metrics(codec.decode(out), codec.truth(val_sorted))
        row = {"epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss, **codec.val_row(m),
               "lr": lr_now, "seconds": round(time.perf_counter() - t0, 3)}
        history.append(row)
        improved = val_loss < best_loss
        if improved:
            best_loss, since_best = val_loss, 0
        else:
            since_best += 1
        if dist.main:
            state = {"model": net.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                     "scaler": scaler.state_dict(), "rng": rng_states(), "epoch": epoch + 1, "best_val_loss": best_loss,
                     "epochs_since_best": since_best, "history": history, "meta": meta, "train": _jsonable(cfg)}
            checkpoint.save(state, run / checkpoint.LAST)
            if improved:
                checkpoint.save(state, run / checkpoint.BEST)
            write_metrics(history, run, metric_columns(codec))
            from trainer.plots import loss_curve

            loss_curve(history, run / "loss.png")
            log(f"epoch {epoch + 1}/{cfg.epochs}: train {train_loss:.4g}  val {val_loss:.4g}  "
                f"{codec.epoch_text(m)}"
                f"{'  *best' if improved else ''}  ({row['seconds']:.1f} s)")
        dist.barrier()
        if cfg.time_limit and (time.perf_counter() - t_start) / 60.0 >= cfg.time_limit:
            log(f"time limit: stopped after epoch {epoch + 1} ({(time.perf_counter() - t_start) / 60.0:.1f} min, "
                f"--time-limit {cfg.time_limit:g})")
            break
        if cfg.patience and since_best >= cfg.patience:
            log(f"early stop: validation loss has not improved for {since_best} epochs (--patience {cfg.patience})")
            break
    return run
