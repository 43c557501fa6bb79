"""Network targets <-> physical pose (x, z in 1e6 km, yaw in degrees).

``yaw`` (default): (x/R, z/R, cos yaw, sin yaw), R = the dataset's position_range;
continuous and unambiguous over 360 degrees.
``theta``: the seed's (x/R, z/R, theta = sin(yaw/2)); theta cannot tell yaw from
360 - yaw, so decoded yaw lies in [0, 180].
``rot6d``: the full pose of general labels (any rig, any attitude), in :mod:`trainer.fullpose`.
"""

from __future__ import annotations

import math

import numpy as np

TARGETS = ("yaw", "theta")
OUTPUTS = {"yaw": 4, "theta": 3}
FULL_TARGET = "rot6d"
"""The full pose of general labels (trainer/fullpose.py)."""
ALL_TARGETS = ("auto",) + TARGETS + (FULL_TARGET,)
"""``--target`` choices; ``auto`` is yaw for the seed's labels and rot6d for general labels."""


def encode(x: np.ndarray, z: np.ndarray, yaw_deg: np.ndarray, mode: str, position_range: float) -> np.ndarray:
    """(N, outputs) float32 targets."""
    x, z, yaw = (np.asarray(a, dtype=np.float64) for a in (x, z, yaw_deg))
    rad = np.radians(yaw)
    cols = [x / position_range, z / position_range]
    cols += [np.cos(rad), np.sin(rad)] if mode == "yaw" else [np.sin(rad / 2.0)]
    return np.stack(cols, axis=-1).astype(np.float32)


def decode(out: np.ndarray, mode: str, position_range: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Network outputs (N, outputs) -> x, z (1e6 km), yaw in [0, 360) degrees."""
    out = np.asarray(out, dtype=np.float64)
    x, z = out[:, 0] * position_range, out[:, 1] * position_range
    if mode == "yaw":
        yaw = np.degrees(np.arctan2(out[:, 3], out[:, 2])) % 360.0
    else:
        yaw = np.degrees(2.0 * np.arcsin(np.clip(out[:, 2], 0.0, 1.0)))  # theta = sin(yaw/2) >= 0 on [0, 360]
    return x, z, yaw


def yaw_error_deg(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Absolute circular difference in degrees, in [0, 180]."""
    d = (np.asarray(pred, dtype=np.float64) - np.asarray(true, dtype=np.float64)) % 360.0
    return np.minimum(d, 360.0 - d)


def circular_mean_deg(yaw_deg: np.ndarray) -> float:
    """Circular mean of angles in degrees, in [0, 360)."""
    rad = np.radians(np.asarray(yaw_deg, dtype=np.float64))
    return float(math.degrees(math.atan2(np.sin(rad).mean(), np.cos(rad).mean())) % 360.0)
