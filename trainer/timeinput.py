"""The sample's epoch as a network input (``--time-input``): time features and the model that reads them.

On a dataset whose epoch varies (``starnav gen --epoch-range START END``, e.g. the ``solar`` preset)
the Sun, Moon and planets sit elsewhere at every sample's ``epoch_tdb``, so the same probe position
shows other bodies in other places: the network can turn bodies into a position only if it knows
the time.  Three features, float32:

- ``t``: TDB Julian years since J2000, centred on the training dataset's epoch range and divided by
  its half-span (in [-1, 1] on the training range; the secular part: the slow outer planets);
- ``sin_year``, ``cos_year``: sin and cos of 2 pi x (Julian years since J2000), the Earth's orbital
  phase.  Earth and Moon are the brightest nearby bodies and go once round the Sun a year: over the
  solar preset's ten years that is ten turns, which a function of ``t`` alone would have to resolve
  as ten oscillations; the phase gives it directly, the same on every dataset (it is not scaled).

The scaling (centre and half-span in years) is the training dataset's and is stored in the
checkpoint's meta (``meta["time"]``), so eval and predict on another dataset use the same one.

:class:`TimeModel` wraps any image model of :func:`trainer.model.build_model`: the backbone with its
final Linear removed gives the pooled features, the time features are concatenated to them, and a
head ``Linear(F + 3, TIME_HIDDEN) -> ReLU -> Linear(TIME_HIDDEN, outputs)`` gives the outputs.  The
hidden layer is there because a single Linear could only add an offset that depends on the time;
where a body appears means another position at another epoch, so the time must act *with* the
image features.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn as nn

from trainer.errors import TrainerError
from trainer.options import TIME_FEATURES, TIME_HIDDEN

DAYS_PER_JULIAN_YEAR = 365.25


def julian_years(epoch_tdb: str, option: str = "epoch_tdb") -> float:
    """TDB Julian years since J2000.0 of an ISO 8601 (TDB) date; TrainerError (one line) when unreadable."""
    from starnav.errors import ConfigError
    from starnav.sky.ephemeris import J2000_JD, parse_epoch

    try:
        return (parse_epoch(epoch_tdb, option) - J2000_JD) / DAYS_PER_JULIAN_YEAR
    except ConfigError as exc:
        raise TrainerError(str(exc)) from None


@dataclass(frozen=True)
class TimeScaling:
    """How an epoch becomes the time features: ``t = (years - center_years) / half_span_years``."""

    center_years: float
    half_span_years: float
    range_tdb: tuple[str, str]
    """The training dataset's epoch range (ISO 8601 TDB), for messages."""

    def features(self, epochs_tdb: Sequence[str]) -> np.ndarray:
        """(N, 3) float32 time features (t, sin_year, cos_year) of ISO 8601 TDB epochs."""
        years = np.array([julian_years(e) for e in epochs_tdb], dtype=np.float64).reshape(-1)
        phase = 2.0 * np.pi * years
        return np.stack([(years - self.center_years) / self.half_span_years, np.sin(phase), np.cos(phase)],
                        axis=1).astype(np.float32).reshape(-1, len(TIME_FEATURES))

    def meta(self) -> dict[str, Any]:
        """What :func:`scaling_from_meta` needs (``meta["time"]`` of a checkpoint)."""
        return {"features": list(TIME_FEATURES), "center_years": self.center_years,
                "half_span_years": self.half_span_years, "range_tdb": list(self.range_tdb), "hidden": TIME_HIDDEN}


def scaling_from_meta(meta: dict[str, Any]) -> TimeScaling | None:
    """The time scaling a checkpoint was trained with; None for runs without ``--time-input`` (and old checkpoints)."""
    t = meta.get("time")
    if not t:
        return None
    return TimeScaling(float(t["center_years"]), float(t["half_span_years"]), tuple(t["range_tdb"]))


def scaling_for(config: dict[str, Any], samples: Sequence[Any], where: str) -> TimeScaling:
    """The time scaling of a training dataset (its manifest config and samples); TrainerError (one line) when the
    dataset has no epochs or one fixed epoch."""
    fixed = config.get("epoch")
    span = config.get("epoch_range")
    if fixed is not None and not span:
        raise TrainerError(f"--time-input: {where} has one fixed --epoch {fixed}; a constant time carries nothing "
                           "(drop --time-input, or generate with --epoch-range START END)")
    if not span or any(getattr(s, "epoch_tdb", None) is None for s in samples):
        raise TrainerError(f"--time-input: {where} has no epochs (epoch_tdb); generate it with --epoch-range START END "
                           "(e.g. --preset solar), or drop --time-input")
    parts = str(span).split("/")
    if len(parts) != 2:
        raise TrainerError(f"--time-input: {where} has an unreadable epoch range {span!r}")
    start, end = julian_years(parts[0], "epoch_range"), julian_years(parts[1], "epoch_range")
    if not end > start:
        raise TrainerError(f"--time-input: {where} has the epoch range {parts[0]} .. {parts[1]}, one instant; "
                           "a constant time carries nothing (drop --time-input)")
    return TimeScaling(0.5 * (start + end), 0.5 * (end - start), (parts[0], parts[1]))


def sample_times(scaling: TimeScaling, samples: Sequence[Any], where: str) -> torch.Tensor:
    """(N, 3) time features of samples; TrainerError (one line) naming ``where`` when a sample has no epoch."""
    missing = [s.index for s in samples if getattr(s, "epoch_tdb", None) is None]
    if missing:
        raise TrainerError(f"{where}: sample {missing[0]} has no epoch_tdb; the run was trained with --time-input "
                           "and needs each sample's time")
    if not samples:
        return torch.zeros(0, len(TIME_FEATURES))
    return torch.from_numpy(scaling.features([s.epoch_tdb for s in samples]))


def range_note(scaling: TimeScaling, samples: Sequence[Any], where: str) -> str | None:
    """A note when samples' epochs fall outside the training range (the features extrapolate), else None."""
    if not samples or any(getattr(s, "epoch_tdb", None) is None for s in samples):
        return None
    t = sample_times(scaling, samples, where)[:, 0]
    lo, hi = float(t.min()), float(t.max())
    if lo >= -1.0 - 1e-6 and hi <= 1.0 + 1e-6:
        return None
    return (f"note: {where} has epochs outside the training range {scaling.range_tdb[0]} .. {scaling.range_tdb[1]} "
            "(the time input extrapolates)")


def _last_linear(model: nn.Module) -> tuple[str, nn.Linear]:
    linears = [(n, m) for n, m in model.named_modules() if isinstance(m, nn.Linear)]
    if not linears:
        raise TrainerError("--time-input: the model has no final Linear layer to put the time features before")
    return linears[-1]


class TimeModel(nn.Module):
    """An image model whose pooled features meet the time features before the head.

    ``forward(x, t)``: ``x`` the image input, ``t`` the (N, 3) time features of :class:`TimeScaling`.
    The backbone is the image model with its final Linear replaced by Identity.
    """

    def __init__(self, image_model: nn.Module, outputs: int, n_time: int = len(TIME_FEATURES), hidden: int = TIME_HIDDEN):
        super().__init__()
        from trainer.model import _set

        name, last = _last_linear(image_model)
        features = last.in_features
        _set(image_model, name, nn.Identity())
        self.backbone = image_model
        self.n_time = n_time
        self.head = nn.Sequential(nn.Linear(features + n_time, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, outputs))

    def forward(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        feats = torch.flatten(self.backbone(x), 1)
        return self.head(torch.cat([feats, t.to(feats.dtype)], dim=1))


def build_time_model(arch: str, channels: int, outputs: int, weights: str = "none", norm: str = "batch") -> TimeModel:
    """:func:`trainer.model.build_model` wrapped in :class:`TimeModel`.

    ``weights``: none, imagenet (the backbone's), or a file: a ``--time-input`` checkpoint (or its state dict)
    loads whole; a run without time input loads into the backbone (its head is left out).
    """
    from trainer.archs import STAR_ARCHS
    from trainer.model import build_model

    if arch in STAR_ARCHS:
        raise TrainerError(f"--time-input: --arch {arch} reads star lists of the seed's two cameras; use an image model "
                           "such as resnet18")
    if weights in ("none", "imagenet"):
        return TimeModel(build_model(arch, channels, outputs, weights, norm), outputs)
    path = Path(weights)
    state = _state_of(path)
    if any(k.startswith("backbone.") for k in state):
        model = TimeModel(build_model(arch, channels, outputs, "none", norm), outputs)
        try:
            model.load_state_dict(state)
        except Exception as exc:
            first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
            raise TrainerError(f"--weights: {path}: not weights of {arch} with {channels} channels, {outputs} outputs "
                               f"and the time input ({first})") from None
        return model
    return TimeModel(build_model(arch, channels, outputs, weights, norm), outputs)


def _state_of(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise TrainerError(f"--weights: {path}: no such file (use none, imagenet or a weights file)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise TrainerError(f"--weights: {path}: unreadable ({type(exc).__name__})") from None
    state = state.get("model", state) if isinstance(state, dict) else state
    if not isinstance(state, dict):
        raise TrainerError(f"--weights: {path}: not a state dict or a starnav checkpoint")
    return state


def model_inputs(batch: Any, device: torch.device) -> tuple[torch.Tensor, ...]:
    """A DataLoader batch's network inputs on ``device``: (images,) or (images, times) for ``--time-input``."""
    if isinstance(batch, (list, tuple)):
        return tuple(b.to(device, non_blocking=True) for b in batch)
    return (batch.to(device, non_blocking=True),)


def check_samples(meta: dict[str, Any], samples: Sequence[Any], where: str, log: Any = None) -> None:
    """For a run trained with ``--time-input``: TrainerError (one line) when a sample of ``where`` has no epoch, a note
    (``log``) when the epochs fall outside the training range.  Nothing for runs without time input."""
    scaling = scaling_from_meta(meta)
    if scaling is None:
        return
    if any(getattr(s, "epoch_tdb", None) is None for s in samples):
        raise TrainerError(f"{where}: its samples have no epochs (epoch_tdb); the run was trained with --time-input "
                           "and needs each sample's time")
    note = range_note(scaling, samples, where)
    if note and log is not None:
        log(note)


__all__ = ["TimeModel", "TimeScaling", "build_time_model", "check_samples", "julian_years", "model_inputs", "range_note",
           "sample_times", "scaling_for", "scaling_from_meta"]
