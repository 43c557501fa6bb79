"""The full pose as network targets: position (x, z, y), attitude as the 6-D rotation representation, velocity.

Target ``rot6d`` (datasets with general labels: any rig, any attitude; see starnav/data/layout.py):

    (x / R, z / R, y / Y, a1 (3), a2 (3)[, v / V (3)])

R is the dataset's position_range, Y its y_range (1 when y is fixed at 0), V =
:data:`VELOCITY_SCALE_KMS`; a1, a2 are the first two columns of the body-to-world
rotation matrix (the label quaternion ``qw, qx, qy, qz`` rotates body vectors into the
world).  This is the continuous representation of Zhou et al. (CVPR 2019, "On the
continuity of rotation representations in neural networks"): every rotation has one
encoding and nearby rotations nearby ones, which no quaternion or Euler angle target
has.  Outputs decode by Gram-Schmidt into a proper rotation (det +1), whatever the
network emits.

Errors: attitude error is the angle of R_pred^T R_true (degrees, in [0, 180]); position
is the 3-D distance in km; velocity the 3-D difference in km/s.  The constant baseline
is the training split's mean position and velocity and its chordal mean rotation (the
mean matrix projected onto SO(3)).  For attitudes uniform on SO(3) every constant has a
median error of 132.35 degrees (the angle's distribution function is (t - sin t) / pi).  Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from starnav.geometry.frames import matrix_to_quaternion, quaternion_to_matrix

VELOCITY_SCALE_KMS = 30.0
"""Velocity targets are v / 30 km/s (about the Earth's orbital speed), so they are O(1)."""
KM_PER_UNIT = 1e6
"""Labels are in 1e6 km."""


def quats_to_matrices(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) body-to-world rotations of (N, 4) unit quaternions (w, x, y, z)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    return np.stack([quaternion_to_matrix(v) for v in q]) if len(q) else np.zeros((0, 3, 3))


def matrices_to_quats(m: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w >= 0) of (N, 3, 3) rotations."""
    m = np.asarray(m, dtype=np.float64).reshape(-1, 3, 3)
    return np.stack([matrix_to_quaternion(r) for r in m]) if len(m) else np.zeros((0, 4))


def rot6d_from_matrices(m: np.ndarray) -> np.ndarray:
    """(N, 6): the first two columns of each rotation, column after column."""
    m = np.asarray(m, dtype=np.float64).reshape(-1, 3, 3)
    return np.concatenate([m[:, :, 0], m[:, :, 1]], axis=1)


def matrices_from_rot6d(six: np.ndarray) -> np.ndarray:
    """(N, 3, 3) proper rotations from (N, 6) outputs by Gram-Schmidt (Zhou et al. 2019, eq. 16).

    A degenerate output (a zero or parallel pair) still gives a rotation: the first
    column falls back to the x axis, the second to any unit vector orthogonal to it.
    """
    six = np.asarray(six, dtype=np.float64).reshape(-1, 6)
    a1, a2 = six[:, :3], six[:, 3:]
    n1 = np.linalg.norm(a1, axis=1, keepdims=True)
    b1 = np.where(n1 > 1e-12, a1 / np.maximum(n1, 1e-300), np.array([1.0, 0.0, 0.0]))
    a2 = a2 - np.sum(b1 * a2, axis=1, keepdims=True) * b1
    n2 = np.linalg.norm(a2, axis=1, keepdims=True)
    fallback = np.cross(b1, np.where(np.abs(b1[:, :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])))
    fallback /= np.linalg.norm(fallback, axis=1, keepdims=True)
    b2 = np.where(n2 > 1e-12, a2 / np.maximum(n2, 1e-300), fallback)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=2)


def attitude_error_deg(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Rotation angle (degrees, in [0, 180]) between (N, 3, 3) predicted and true rotations."""
    pred, true = np.asarray(pred, dtype=np.float64), np.asarray(true, dtype=np.float64)
    cos = (np.einsum("nij,nij->n", pred, true) - 1.0) / 2.0  # trace(P^T T) = sum of elementwise products
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def chordal_mean(m: np.ndarray) -> np.ndarray:
    """The rotation nearest (Frobenius) to the mean of (N, 3, 3) rotations: their chordal L2 mean."""
    u, _, vt = np.linalg.svd(np.mean(np.asarray(m, dtype=np.float64), axis=0))
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


@dataclass(frozen=True)
class FullPoseScales:
    """How physical labels become O(1) targets; stored in the checkpoint (``meta['codec']``)."""

    position_range: float
    y_scale: float
    velocity: bool
    velocity_scale_kms: float = VELOCITY_SCALE_KMS

    @property
    def outputs(self) -> int:
        return 9 + 3 * int(self.velocity)


def truth_arrays(samples: Sequence[Any], velocity: bool) -> dict[str, np.ndarray]:
    """x, z, y (1e6 km), quat (N, 4), rot (N, 3, 3) and, with ``velocity``, v (N, 3, km/s) of general-label samples."""
    q = np.array([s.quat for s in samples], dtype=np.float64).reshape(-1, 4)
    out = {"x": np.array([s.x for s in samples], dtype=np.float64), "z": np.array([s.z for s in samples], dtype=np.float64),
           "y": np.array([s.y for s in samples], dtype=np.float64), "quat": q, "rot": quats_to_matrices(q)}
    if velocity:
        out["v"] = np.array([s.velocity for s in samples], dtype=np.float64).reshape(-1, 3)
    return out


def encode(truth: dict[str, np.ndarray], scales: FullPoseScales) -> np.ndarray:
    """(N, outputs) float32 targets of :func:`truth_arrays`."""
    cols = [truth["x"][:, None] / scales.position_range, truth["z"][:, None] / scales.position_range,
            truth["y"][:, None] / scales.y_scale, rot6d_from_matrices(truth["rot"])]
    if scales.velocity:
        cols.append(truth["v"] / scales.velocity_scale_kms)
    return np.concatenate(cols, axis=1).astype(np.float32)


def decode(out: np.ndarray, scales: FullPoseScales) -> dict[str, np.ndarray]:
    """Network outputs (N, outputs) -> x, z, y (1e6 km), rot (N, 3, 3), quat (N, 4)[, v (N, 3) km/s]."""
    out = np.asarray(out, dtype=np.float64).reshape(-1, scales.outputs)
    rot = matrices_from_rot6d(out[:, 3:9])
    pred = {"x": out[:, 0] * scales.position_range, "z": out[:, 1] * scales.position_range,
            "y": out[:, 2] * scales.y_scale, "rot": rot, "quat": matrices_to_quats(rot)}
    if scales.velocity:
        pred["v"] = out[:, 9:12] * scales.velocity_scale_kms
    return pred


def metrics(pred: dict[str, np.ndarray], true: dict[str, np.ndarray]) -> dict[str, float]:
    """Full-pose errors (keys as in report.json): position in 3-D km, attitude in degrees, velocity in km/s."""
    d = {k: (np.asarray(pred[k]) - np.asarray(true[k])) * KM_PER_UNIT for k in ("x", "z", "y")}
    dist = np.sqrt(d["x"] ** 2 + d["z"] ** 2 + d["y"] ** 2)
    att = attitude_error_deg(pred["rot"], true["rot"])
    m = {
        "position_rmse_km": float(np.sqrt(np.mean(dist**2))),
        "position_median_km": float(np.median(dist)),
        "position_p95_km": float(np.percentile(dist, 95)),
        "x_rmse_km": float(np.sqrt(np.mean(d["x"] ** 2))),
        "z_rmse_km": float(np.sqrt(np.mean(d["z"] ** 2))),
        "y_rmse_km": float(np.sqrt(np.mean(d["y"] ** 2))),
        "attitude_error_mean_deg": float(np.mean(att)),
        "attitude_error_median_deg": float(np.median(att)),
        "attitude_error_p95_deg": float(np.percentile(att, 95)),
    }
    if "v" in true and "v" in pred:
        dv = np.asarray(pred["v"]) - np.asarray(true["v"])
        m["velocity_rmse_kms"] = float(np.sqrt(np.mean(np.sum(dv**2, axis=1))))
    return m


def baseline_of(truth: dict[str, np.ndarray]) -> dict[str, Any]:
    """The constant prediction: mean x, z, y (and v) and the chordal mean rotation, as JSON-able values."""
    base: dict[str, Any] = {k: float(np.mean(truth[k])) for k in ("x", "z", "y")}
    base["quat"] = [float(v) for v in matrix_to_quaternion(chordal_mean(truth["rot"]))]
    if "v" in truth:
        base["v"] = [float(v) for v in np.mean(truth["v"], axis=0)]
    return base


def baseline_metrics(baseline: dict[str, Any], true: dict[str, np.ndarray]) -> dict[str, float]:
    """Errors of the constant baseline on the given truth (``baseline_`` keys)."""
    n = len(true["x"])
    pred: dict[str, np.ndarray] = {k: np.full(n, baseline[k]) for k in ("x", "z", "y")}
    pred["rot"] = np.repeat(quaternion_to_matrix(np.asarray(baseline["quat"]))[None], n, axis=0)
    if "v" in baseline:
        pred["v"] = np.repeat(np.asarray(baseline["v"], dtype=np.float64)[None], n, axis=0)
    m = metrics(pred, true)
    keys = ["position_rmse_km", "y_rmse_km", "attitude_error_median_deg", "attitude_error_p95_deg"]
    keys += ["velocity_rmse_kms"] if "velocity_rmse_kms" in m else []
    return {f"baseline_{k}": m[k] for k in keys}
