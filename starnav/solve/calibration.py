"""Are the solver's sigmas honest?  Normalised errors of solved poses against their labels.

For each solved sample and each fitted component (x and z where the position is fitted from the
stars, the attitude about each axis) the normalised error is the error divided by the solve's
own 1-sigma of that component.  Honest sigmas give normalised errors of RMS about 1; a sample
whose error in any component is beyond :data:`CONFIDENT_SIGMAS` of its own sigma (and, for the
attitude, beyond :data:`CONFIDENT_FLOOR_ARCSEC`) is *confidently wrong*: worse than a failure,
since nothing in the output warns of it.  Attitude errors are the rotation vector from the label
attitude to the solved one, in body axes (the axes of ``sigma_att*``); for yaw-only attitudes the
wrapped yaw difference against ``sigma_yaw``.  Pure numpy.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from starnav.geometry.frames import UNITS_KM, quaternion_to_matrix

CONFIDENT_SIGMAS = 5.0
"""A solved pose off by more than this many of its own sigmas in any fitted component is confidently wrong."""
CONFIDENT_FLOOR_ARCSEC = 1.0
"""...for the attitude also by more than this (sub-arcsec errors are below any use of the attitude)."""


def body_rotation_vector(q_est: Sequence[float], q_true: Sequence[float]) -> np.ndarray:
    """Rotation vector (rad, body axes) ``e`` with ``R_est = R_true @ R(e)`` for body-to-world quaternions (w, x, y, z)."""
    d = quaternion_to_matrix(np.asarray(q_true, dtype=np.float64)).T @ quaternion_to_matrix(np.asarray(q_est, dtype=np.float64))
    angle = math.acos(min(1.0, max(-1.0, 0.5 * (float(np.trace(d)) - 1.0))))
    axis = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]])
    s = math.sin(angle)
    if s < 1e-12:
        return 0.5 * axis
    return axis * (angle / (2.0 * s))


def normalised_errors(sample, result, yaw_only: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(position normalised errors, attitude normalised errors, attitude errors in arcsec, position errors in km).

    Position: (dx / sigma_x, dz / sigma_z) where the result's position was fitted (``position_fix``
    set), else empty.  Attitude: yaw (one) or the three body axes.
    """
    if result.position_fix and result.position_fix != "body+prior":
        dpos = np.array([result.x - sample.x, result.z - sample.z]) * UNITS_KM
        spos = np.array([result.sigma_x, result.sigma_z]) * UNITS_KM
        npos = dpos / np.maximum(spos, 1e-300)
    else:
        dpos, npos = np.zeros(0), np.zeros(0)
    if yaw_only or result.sigma_attitude_arcsec is None or sample.quat is None or result.quat is None:
        datt = np.array([((result.yaw_deg - sample.yaw_deg + 180.0) % 360.0 - 180.0) * 3600.0])
        satt = np.array([result.sigma_yaw_deg * 3600.0])
    else:
        datt = np.degrees(body_rotation_vector(result.quat, sample.quat)) * 3600.0
        satt = np.asarray(result.sigma_attitude_arcsec, dtype=np.float64)
    return npos, datt / np.maximum(satt, 1e-300), datt, dpos


def sigma_figures(samples: Sequence, results: dict, yaw_only: bool) -> dict[str, Any]:
    """The calibration figures of the solved samples: normalised-error RMS, confidently wrong count and fraction.

    Keys: ``normalised_position_rms`` (x and z pooled, over samples whose position was fitted),
    ``normalised_attitude_rms`` (all attitude axes pooled), ``normalised_rms`` (all pooled),
    ``confident_wrong`` (samples beyond CONFIDENT_SIGMAS in any component), its share of the solved
    ``confident_wrong_fraction`` and ``confident_wrong_position``/``confident_wrong_attitude``, and
    ``confident_wrong_indices`` (the first 20).
    """
    pos, att, wrong, wrong_pos, wrong_att = [], [], [], 0, 0
    solved = [s for s in samples if results[s.index].solved]
    for s in solved:
        npos, natt, datt, _ = normalised_errors(s, results[s.index], yaw_only)
        pos.append(npos)
        att.append(natt)
        bad_pos = bool(np.any(~(np.abs(npos) <= CONFIDENT_SIGMAS)))
        bad_att = bool(np.any(~(np.abs(natt) <= CONFIDENT_SIGMAS) & ~(np.abs(datt) <= CONFIDENT_FLOOR_ARCSEC)))
        wrong_pos += bad_pos
        wrong_att += bad_att
        if bad_pos or bad_att:
            wrong.append(int(s.index))
    p = np.concatenate(pos) if pos else np.zeros(0)
    a = np.concatenate(att) if att else np.zeros(0)
    rms = lambda v: float(np.sqrt(np.mean(v**2))) if v.size else math.nan  # noqa: E731
    return {
        "normalised_position_rms": rms(p), "normalised_attitude_rms": rms(a), "normalised_rms": rms(np.r_[p, a]),
        "confident_wrong": len(wrong), "confident_wrong_fraction": len(wrong) / len(solved) if solved else math.nan,
        "confident_wrong_position": wrong_pos, "confident_wrong_attitude": wrong_att,
        "confident_wrong_indices": wrong[:20],
    }


def read_solve_csv(path) -> dict:
    """Index -> :class:`~starnav.solve.solver.SolveResult` from a `starnav solve` CSV (the fields scoring needs)."""
    import csv

    from starnav.solve.solver import SolveResult

    def num(row: dict, key: str, scale: float = 1.0) -> float:
        text = row.get(key, "")
        return float(text) * scale if text not in ("", None) else math.nan

    out = {}
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            quat = tuple(num(row, k) for k in ("qw", "qx", "qy", "qz"))
            att = tuple(num(row, k) for k in ("sigma_att1_arcsec", "sigma_att2_arcsec", "sigma_att3_arcsec"))
            out[int(row["index"])] = SolveResult(
                status=row["status"], x=num(row, "x"), z=num(row, "z"), y=num(row, "y"), yaw_deg=num(row, "yaw_deg"),
                sigma_x=num(row, "sigma_x_km", 1.0 / UNITS_KM), sigma_z=num(row, "sigma_z_km", 1.0 / UNITS_KM),
                sigma_yaw_deg=num(row, "sigma_yaw_arcsec", 1.0 / 3600.0),
                quat=quat if all(math.isfinite(q) for q in quat) else None,
                sigma_attitude_arcsec=att if all(math.isfinite(a) for a in att) else None,
                position_fix=row.get("position_fix", ""), note=row.get("note", ""),
                position_observable=row.get("position_observable", "1") == "1")
    return out
