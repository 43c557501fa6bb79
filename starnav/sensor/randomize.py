"""Domain randomisation: per-parameter distributions read from a TOML file, and each sample's sensor drawn from them."""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from starnav.errors import ConfigError
from starnav.sensor.model import _BOUNDS, _FIELDS, _INT_KEYS, LIMIT_KEYS, Sensor, _check_value, physical_problem, read_toml
from starnav.sensor.rng import RANDOM_STREAM

DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice")


@dataclass(frozen=True)
class Randomization:
    """Per-parameter distributions, drawn per sample: {key: (kind, args)}."""

    path: str
    ranges: dict[str, tuple[str, tuple[Any, ...]]] = field(default_factory=dict)

    def table(self) -> dict[str, Any]:
        """JSON-ready {key: {kind: args}}."""
        return {k: {kind: list(args)} for k, (kind, args) in self.ranges.items()}


def load_randomization(path: str, base: Sensor) -> Randomization:
    """Read a TOML file of ``key = {uniform = [lo, hi]}`` (or loguniform, normal = [mean, sd], choice = [...]) entries.

    Every key must be a Sensor key, every end of a range a valid value of it; ConfigError in one line.
    """
    where = f"--randomize {path}"
    data = read_toml(Path(path), where)
    ranges: dict[str, tuple[str, tuple[Any, ...]]] = {}
    for key, spec in data.items():
        if key not in _FIELDS or key in ("name", "description", "source", "ideal"):
            raise ConfigError(f"{where}: unknown key {key!r}")
        if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
            raise ConfigError(f"{where}: key {key!r}: give one of {', '.join(d + ' = [...]' for d in DISTRIBUTIONS)}")
        kind, args = next(iter(spec.items()))
        if not isinstance(args, list) or not args:
            raise ConfigError(f"{where}: key {key!r}: {kind} needs a list")
        if kind == "choice":
            for v in args:
                _check_value(key, v, where)
        else:
            if len(args) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args):
                raise ConfigError(f"{where}: key {key!r}: {kind} needs two numbers")
            if isinstance(_FIELDS[key].default, (tuple, str, bool)):
                raise ConfigError(f"{where}: key {key!r}: only 'choice' fits a non-numeric key")
            if kind in ("uniform", "loguniform"):
                if args[0] > args[1]:
                    raise ConfigError(f"{where}: key {key!r}: {kind} [{args[0]}, {args[1]}] has low > high")
                for a in args:
                    _check_value(key, a, where)
                if kind == "loguniform" and args[0] <= 0:
                    raise ConfigError(f"{where}: key {key!r}: loguniform needs positive ends")
            elif args[1] < 0:
                raise ConfigError(f"{where}: key {key!r}: normal sd must be >= 0")
        ranges[key] = (kind, tuple(args))
    _check_extremes(base, ranges, where)
    return Randomization(path=str(path), ranges=ranges)


NORMAL_REACH_SD = 6.0
"""How far out a normal distribution's draws are checked against :func:`physical_problem` when the file is read (a draw
beyond is refused when drawn, a chance below 1e-8 a sample)."""


def _check_extremes(base: Sensor, ranges: dict[str, tuple[str, tuple[Any, ...]]], where: str) -> None:
    """ConfigError when some draw of the ranges could give a sensor :func:`physical_problem` refuses.

    The limits are monotonic in each key, so checking every corner of the ranges of the keys they read covers each draw.
    """
    ends: dict[str, list[float]] = {}
    for key, (kind, args) in ranges.items():
        if key not in LIMIT_KEYS:
            continue
        if kind == "choice":
            values = [float(v) for v in args]
        elif kind == "normal":
            values = [_clip_to_bounds(key, args[0] + sign * NORMAL_REACH_SD * args[1]) for sign in (-1.0, 1.0)]
        else:
            values = [float(args[0]), float(args[1])]
        ends[key] = sorted({int(round(v)) if key in _INT_KEYS else v for v in (min(values), max(values))})
    keys = sorted(ends)
    for corner in itertools.product(*(ends[k] for k in keys)):
        problem = physical_problem(dataclasses.replace(base, **dict(zip(keys, corner))))
        if problem:
            raise ConfigError(f"{where}: a draw could reach {problem}")


def _clip_to_bounds(key: str, value: float) -> float:
    lo, incl, hi = _BOUNDS[key]
    if lo is not None:
        value = max(value, lo if incl else math.nextafter(lo, math.inf))
    if hi is not None:
        value = min(value, hi)
    return value


def draw_sensor(base: Sensor, randomization: Randomization | None, seed: int, index: int) -> tuple[Sensor, dict[str, Any]]:
    """The sensor of sample ``index``: ``base`` with each randomised key drawn from its distribution; also the drawn values."""
    if randomization is None or not randomization.ranges:
        return base, {}
    rng = np.random.default_rng([RANDOM_STREAM, int(seed), int(index)])
    drawn: dict[str, Any] = {}
    for key in sorted(randomization.ranges):
        kind, args = randomization.ranges[key]
        if kind == "choice":
            value = args[int(rng.integers(len(args)))]
        elif kind == "uniform":
            value = float(rng.uniform(args[0], args[1]))
        elif kind == "loguniform":
            value = float(math.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
        else:
            value = _clip_to_bounds(key, float(rng.normal(args[0], args[1])))
        if key in _INT_KEYS and not isinstance(value, (list, tuple)):
            value = int(round(value))
        drawn[key] = value
    where = f"--randomize {randomization.path}"
    checked = {k: _check_value(k, v, where) for k, v in drawn.items()}
    sensor = dataclasses.replace(base, **checked)
    problem = physical_problem(sensor)
    if problem:
        raise ConfigError(f"{where}: sample {index} drew {problem}")
    return sensor, drawn
