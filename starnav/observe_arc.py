"""What a sequence of sightings can tell: the linearised covariance of the probe's state along an arc.

Issue 30's ``observe --trajectory``: frames every ``every_days`` along a :class:`~starnav.sky.trajectories.Trajectory`,
each seeing the Moon and the planets farther than ``sun_exclusion_deg`` from the Sun as lines of sight with an angular
1-sigma of ``sigma_px / focal_px`` per axis.  The lines of sight are tied to the initial state by the dynamics' state
transition matrix (central differences of :func:`starnav.sky.gravity.propagate`, the full gravity), so the Fisher
information of the whole arc is ``sum_k (H_k Phi_k)^T (H_k Phi_k) / sigma^2`` and its inverse, carried to each epoch
by ``Phi_k``, is the best covariance any unbiased estimator of the state can reach there (no process noise, no
prior).  A body's line of sight ``u`` from the probe at distance ``rho`` moves by ``(I - u u^T) dr / rho`` for a
probe displacement ``dr``: its two components across ``u`` are the measurement.

Pure numpy + scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STM_STEP_KM = 10.0
"""Central-difference step of the initial position (km) for the state transition matrix."""
STM_STEP_KMS = 1e-5
"""...and of the initial velocity (km/s)."""
BEACONS = ("moon", "mercury", "venus", "earth", "mars", "jupiter", "saturn", "uranus", "neptune")
"""The bodies seen as beacons (never the Sun)."""


_DURATION_UNITS = {"m": 1.0 / 1440.0, "h": 1.0 / 24.0, "d": 1.0}


def parse_duration_days(text: str, option: str) -> float:
    """Days in a duration such as ``6h``, ``30d`` or ``90m`` (ConfigError naming ``option`` otherwise)."""
    from starnav.errors import ConfigError

    t = str(text).strip().lower()
    unit = t[-1:] if t[-1:] in _DURATION_UNITS else ""
    try:
        value = float(t[:-1] if unit else t)
    except ValueError:
        value = math.nan
    if not unit or not math.isfinite(value) or value <= 0.0:
        raise ConfigError(f"{option}: {text!r} is not a positive duration such as 6h, 30d or 90m")
    return value * _DURATION_UNITS[unit]


def format_bound(name: str, bound: "ArcBound", sigma_px: float, focal_px: float, rows: int = 6) -> str:
    """The bound as a short table: a few epochs along the arc and the last one."""
    from starnav.sky.ephemeris import format_epoch

    lines = [f"trajectory {name}: {len(bound.jd_tdb)} frames, {bound.jd_tdb[-1] - bound.jd_tdb[0]:g} days, "
             f"{sigma_px:g} px at a focal length of {focal_px:.1f} px ({sigma_px / focal_px * 206264.806:.3g} arcsec per axis)",
             "  epoch (TDB)           bodies  position 1-sigma RSS km  velocity 1-sigma RSS m/s"]
    picks = sorted(set(np.linspace(0, len(bound.jd_tdb) - 1, rows).round().astype(int)))
    for k in picks:
        lines.append(f"  {format_epoch(float(bound.jd_tdb[k]))[:19]}  {int(bound.sightings[k]):6d}  "
                     f"{float(np.sqrt(np.sum(bound.position_sigma_km[k] ** 2))):23.4g}  "
                     f"{float(np.sqrt(np.sum(bound.velocity_sigma_kms[k] ** 2))) * 1000.0:24.4g}")
    return "\n".join(lines)


@dataclass(frozen=True)
class ArcBound:
    """The bound along an arc: epochs, per-epoch 1-sigma of position (km) and velocity (km/s) per ICRF axis, sightings."""

    jd_tdb: np.ndarray
    position_sigma_km: np.ndarray
    """(n, 3) 1-sigma per axis."""
    velocity_sigma_kms: np.ndarray
    sightings: np.ndarray
    """(n,) bodies seen at each epoch."""

    @property
    def final_position_rss_km(self) -> float:
        """The last epoch's position 1-sigma, root sum of squares over the axes."""
        return float(np.sqrt(np.sum(self.position_sigma_km[-1] ** 2)))

    @property
    def final_velocity_rss_ms(self) -> float:
        """The last epoch's velocity 1-sigma (m/s), root sum of squares over the axes."""
        return float(np.sqrt(np.sum(self.velocity_sigma_kms[-1] ** 2)) * 1000.0)


def state_transition(gravity, state_km_kms: np.ndarray, jd0: float, jd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(nominal states (n, 6), state transition matrices (n, 6, 6) from ``jd0``) by central differences."""
    from starnav.sky.gravity import propagate

    x0 = np.asarray(state_km_kms, dtype=np.float64)
    nominal = propagate(gravity, x0, jd0, jd)
    phi = np.zeros((len(jd), 6, 6))
    for i in range(6):
        h = STM_STEP_KM if i < 3 else STM_STEP_KMS
        dx = np.zeros(6)
        dx[i] = h
        plus, minus = propagate(gravity, x0 + dx, jd0, jd), propagate(gravity, x0 - dx, jd0, jd)
        phi[:, :, i] = (plus - minus) / (2.0 * h)
    return nominal, phi


def arc_bound(trajectory, every_days: float, span_days: float, sigma_px: float, focal_px: float,
              sun_exclusion_deg: float = 45.0, beacons: tuple[str, ...] = BEACONS, eph=None) -> ArcBound:
    """The covariance bound along ``trajectory``'s first ``span_days`` with a frame every ``every_days`` (see the module)."""
    from starnav.errors import ConfigError
    from starnav.sky.ephemeris import load_ephemeris
    from starnav.sky.gravity import Gravity

    if not every_days > 0.0 or not span_days > 0.0:
        raise ConfigError(f"--every and --span must be positive, got {every_days:g} and {span_days:g} days")
    eph = load_ephemeris() if eph is None else eph
    jd = trajectory.jd0_tdb + np.arange(0.0, span_days + 1e-9, every_days)
    for t in (jd[0], jd[-1]):
        eph.check(float(t), "--trajectory")
    nominal, phi = state_transition(Gravity(eph, radiation=trajectory.radiation), trajectory.state_km_kms,
                                    trajectory.jd0_tdb, jd)
    sigma = sigma_px / focal_px
    info = np.zeros((6, 6))
    seen = np.zeros(len(jd), dtype=np.int64)
    cos_excl = math.cos(math.radians(sun_exclusion_deg))
    for k, t in enumerate(jd):
        r = nominal[k, :3]
        to_sun = eph.barycentric_km("sun", float(t)) - r
        to_sun /= np.linalg.norm(to_sun)
        for body in beacons:
            d = eph.barycentric_km(body, float(t)) - r
            rho = float(np.linalg.norm(d))
            u = d / rho
            if float(u @ to_sun) > cos_excl:
                continue  # within the exclusion angle of the Sun: a blinded camera
            helper = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
            e1 = np.cross(u, helper)
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(u, e1)
            h = np.stack([e1, e2]) / rho  # (2, 3): the line of sight's change across u per km of probe displacement
            hp = h @ phi[k, :3, :]
            info += hp.T @ hp / sigma**2
            seen[k] += 1
    p0 = np.linalg.pinv(info, rcond=1e-15)
    cov = np.einsum("kij,jl,kml->kim", phi, p0, phi)
    diag = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))
    return ArcBound(jd_tdb=jd, position_sigma_km=diag[:, :3], velocity_sigma_kms=diag[:, 3:], sightings=seen)
