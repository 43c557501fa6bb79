"""One interface over the trainer's two kinds of pose target, so the loop, eval and predict never branch on them.

:class:`SeedCodec`: the seed's labels (two cameras, yaw-only attitude): targets ``yaw`` or
``theta`` of :mod:`trainer.targets`, errors of :mod:`trainer.metrics`, unchanged by the coding.
:class:`FullPoseCodec`: general labels (any rig, any attitude, velocity): target ``rot6d``
of :mod:`trainer.fullpose`.  :func:`codec_for` picks by the dataset, :func:`codec_from_meta`
rebuilds a checkpoint's.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from trainer import fullpose, targets
from trainer.errors import TrainerError
from trainer.metrics import baseline_metrics as seed_baseline_metrics
from trainer.metrics import baseline_of as seed_baseline_of
from trainer.metrics import pose_metrics
from trainer.targets import FULL_TARGET


class SeedCodec:
    """(x, z, yaw) of the seed's label form; ``target`` yaw or theta."""

    full = False

    def __init__(self, target: str, position_range: float):
        self.target, self.position_range = target, float(position_range)
        self.outputs = targets.OUTPUTS[target]

    def truth(self, samples: Sequence[Any]) -> dict[str, np.ndarray]:
        """The samples' labels as arrays: x, z (1e6 km), yaw_deg."""
        return {"x": np.array([s.x for s in samples]), "z": np.array([s.z for s in samples]),
                "yaw_deg": np.array([s.yaw_deg for s in samples])}

    def encode(self, samples: Sequence[Any]) -> np.ndarray:
        """(N, outputs) float32 targets."""
        t = self.truth(samples)
        return targets.encode(t["x"], t["z"], t["yaw_deg"], self.target, self.position_range)

    def decode(self, out: np.ndarray) -> dict[str, np.ndarray]:
        """Network outputs -> x, z (1e6 km), yaw_deg."""
        x, z, yaw = targets.decode(out, self.target, self.position_range)
        return {"x": x, "z": z, "yaw_deg": yaw}

    def metrics(self, pred: dict[str, np.ndarray], true: dict[str, np.ndarray]) -> dict[str, float]:
        """Errors in km and degrees (report.json keys)."""
        return pose_metrics(pred, true)

    def baseline(self, samples: Sequence[Any]) -> dict[str, Any]:
        """The constant 'training mean' prediction."""
        t = self.truth(samples)
        return seed_baseline_of(t["x"], t["z"], t["yaw_deg"])

    def baseline_metrics(self, baseline: dict[str, Any], true: dict[str, np.ndarray]) -> dict[str, float]:
        """The baseline's errors (``baseline_`` keys)."""
        return seed_baseline_metrics(baseline, true)

    val_columns = ("val_position_rmse_km", "val_yaw_mae_deg", "val_yaw_median_deg")

    def val_row(self, m: dict[str, float]) -> dict[str, float]:
        """The metrics.csv columns of one epoch's validation metrics."""
        return {"val_position_rmse_km": m["position_rmse_km"], "val_yaw_mae_deg": m["yaw_mae_deg"],
                "val_yaw_median_deg": m["yaw_median_deg"]}

    def epoch_text(self, m: dict[str, float]) -> str:
        """The per-epoch log's error part."""
        return f"pos RMSE {m['position_rmse_km']:.4g} km  yaw MAE {m['yaw_mae_deg']:.3g} deg"

    def prediction_lines(self, samples: Sequence[Any], pred: dict[str, np.ndarray]) -> list[str]:
        """predictions_<split>.csv: header and one line per sample."""
        lines = ["index,x_true,z_true,yaw_true_deg,x_pred,z_pred,yaw_pred_deg"]
        for k, s in enumerate(samples):
            lines.append(f"{s.index},{s.x!r},{s.z!r},{s.yaw_deg!r},{pred['x'][k]!r},{pred['z'][k]!r},{pred['yaw_deg'][k]!r}")
        return lines

    def pose_dicts(self, pred: dict[str, np.ndarray]) -> list[dict[str, float]]:
        """Predicted poses as plain dicts (``starnav predict``)."""
        return [{"x": float(pred["x"][k]), "z": float(pred["z"][k]), "yaw_deg": float(pred["yaw_deg"][k])}
                for k in range(len(pred["x"]))]

    def pose_text(self, p: dict[str, Any]) -> str:
        """One predicted pose as a line of text."""
        return f"x {p['x']:.4f}  z {p['z']:.4f} (1e6 km)  yaw {p['yaw_deg']:.2f} deg"

    def meta(self) -> dict[str, Any]:
        """What :func:`codec_from_meta` needs (stored in checkpoints)."""
        return {"target": self.target, "position_range": self.position_range, "outputs": self.outputs}


class FullPoseCodec:
    """(x, z, y, attitude[, velocity]) of general labels, target rot6d."""

    full = True
    target = FULL_TARGET

    def __init__(self, scales: fullpose.FullPoseScales):
        self.scales = scales
        self.outputs = scales.outputs
        self.position_range = scales.position_range

    def truth(self, samples: Sequence[Any]) -> dict[str, np.ndarray]:
        """x, z, y (1e6 km), quat, rot and (with velocity) v of the samples."""
        return fullpose.truth_arrays(samples, self.scales.velocity)

    def encode(self, samples: Sequence[Any]) -> np.ndarray:
        """(N, outputs) float32 targets."""
        return fullpose.encode(self.truth(samples), self.scales)

    def decode(self, out: np.ndarray) -> dict[str, np.ndarray]:
        """Network outputs -> x, z, y, rot, quat[, v]."""
        return fullpose.decode(out, self.scales)

    def metrics(self, pred: dict[str, np.ndarray], true: dict[str, np.ndarray]) -> dict[str, float]:
        """Full-pose errors (report.json keys)."""
        return fullpose.metrics(pred, true)

    def baseline(self, samples: Sequence[Any]) -> dict[str, Any]:
        """Mean position (and velocity), chordal mean attitude of the samples."""
        return fullpose.baseline_of(self.truth(samples))

    def baseline_metrics(self, baseline: dict[str, Any], true: dict[str, np.ndarray]) -> dict[str, float]:
        """The baseline's errors (``baseline_`` keys)."""
        return fullpose.baseline_metrics(baseline, true)

    @property
    def val_columns(self) -> tuple[str, ...]:
        cols = ("val_position_rmse_km", "val_attitude_median_deg", "val_attitude_p95_deg")
        return cols + (("val_velocity_rmse_kms",) if self.scales.velocity else ())

    def val_row(self, m: dict[str, float]) -> dict[str, float]:
        """The metrics.csv columns of one epoch's validation metrics."""
        row = {"val_position_rmse_km": m["position_rmse_km"], "val_attitude_median_deg": m["attitude_error_median_deg"],
               "val_attitude_p95_deg": m["attitude_error_p95_deg"]}
        if self.scales.velocity:
            row["val_velocity_rmse_kms"] = m["velocity_rmse_kms"]
        return row

    def epoch_text(self, m: dict[str, float]) -> str:
        """The per-epoch log's error part."""
        text = f"pos RMSE {m['position_rmse_km']:.4g} km  attitude median {m['attitude_error_median_deg']:.3g} deg"
        return text + (f"  v RMSE {m['velocity_rmse_kms']:.3g} km/s" if self.scales.velocity else "")

    def _columns(self, suffix: str) -> list[str]:
        cols = ["x", "z", "y", "qw", "qx", "qy", "qz"] + (["vx", "vy", "vz"] if self.scales.velocity else [])
        return [f"{c}_{suffix}" for c in cols]

    @staticmethod
    def _values(d: dict[str, np.ndarray], k: int, velocity: bool) -> list[float]:
        vals = [float(d["x"][k]), float(d["z"][k]), float(d["y"][k]), *map(float, d["quat"][k])]
        return vals + ([*map(float, d["v"][k])] if velocity else [])

    def prediction_lines(self, samples: Sequence[Any], pred: dict[str, np.ndarray]) -> list[str]:
        """predictions_<split>.csv: truth, prediction and the attitude error per sample."""
        true = self.truth(samples)
        err = fullpose.attitude_error_deg(pred["rot"], true["rot"])
        v = self.scales.velocity
        lines = [",".join(["index"] + self._columns("true") + self._columns("pred") + ["attitude_error_deg"])]
        for k, s in enumerate(samples):
            vals = self._values(true, k, v) + self._values(pred, k, v) + [float(err[k])]
            lines.append(",".join([str(s.index)] + [repr(x) for x in vals]))
        return lines

    def pose_dicts(self, pred: dict[str, np.ndarray]) -> list[dict[str, float]]:
        """Predicted poses as plain dicts (``starnav predict``): x, z, y, qw..qz[, vx..vz]."""
        keys = ["x", "z", "y", "qw", "qx", "qy", "qz"] + (["vx", "vy", "vz"] if self.scales.velocity else [])
        return [dict(zip(keys, self._values(pred, k, self.scales.velocity))) for k in range(len(pred["x"]))]

    def pose_text(self, p: dict[str, Any]) -> str:
        """One predicted pose as a line of text."""
        text = (f"x {p['x']:.4f}  z {p['z']:.4f}  y {p['y']:.4f} (1e6 km)  "
                f"q ({p['qw']:.5f}, {p['qx']:.5f}, {p['qy']:.5f}, {p['qz']:.5f})")
        return text + (f"  v ({p['vx']:.3f}, {p['vy']:.3f}, {p['vz']:.3f}) km/s" if "vx" in p else "")

    def meta(self) -> dict[str, Any]:
        """What :func:`codec_from_meta` needs (stored in checkpoints)."""
        s = self.scales
        return {"target": self.target, "position_range": s.position_range, "y_scale": s.y_scale, "velocity": s.velocity,
                "velocity_scale_kms": s.velocity_scale_kms, "outputs": self.outputs}


Codec = SeedCodec | FullPoseCodec


def general_labels(samples: Sequence[Any]) -> bool:
    """Whether the samples carry general labels (a quaternion per sample)."""
    return bool(samples) and samples[0].quat is not None


def codec_for(target: str, config: dict[str, Any], samples: Sequence[Any], where: str) -> Codec:
    """The codec for a ``--target`` on a dataset (its manifest config and samples); TrainerError if impossible."""
    general = general_labels(samples)
    if target == "auto":
        target = FULL_TARGET if general else "yaw"
    position_range = float(config["position_range"])
    probe = f"--rig {config.get('rig', 'seed')} --attitude {config.get('attitude', 'yaw')}"
    if general and target != FULL_TARGET:
        raise TrainerError(f"--target {target}: {where} has general labels ({probe}, a quaternion per sample); "
                           f"use --target {FULL_TARGET} (the default)")
    if not general and target == FULL_TARGET:
        raise TrainerError(f"--target {FULL_TARGET}: {where} has the seed's labels (x, z, yaw); use --target yaw or theta")
    if not general:
        return SeedCodec(target, position_range)
    velocity = all(s.velocity is not None for s in samples)
    y_range = float(config.get("y_range", 0.0) or 0.0)
    return FullPoseCodec(fullpose.FullPoseScales(position_range, y_range if y_range > 0 else 1.0, velocity))


def codec_from_meta(meta: dict[str, Any]) -> Codec:
    """The codec a checkpoint was trained with (checkpoints before the full pose hold only target and data)."""
    c = meta.get("codec")
    if c is None or c["target"] != FULL_TARGET:
        return SeedCodec(meta["target"], float(meta["data"]["position_range"]))
    return FullPoseCodec(fullpose.FullPoseScales(float(c["position_range"]), float(c["y_scale"]), bool(c["velocity"]),
                                                 float(c["velocity_scale_kms"])))

