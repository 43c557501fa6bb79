"""`starnav solve DATA_DIR`'s library side: the pose solver over a dataset, scored against its labels and the bound.

:func:`run` writes one CSV row per sample (``out``) and a summary JSON (``json_path``) with the
success rate, position and yaw errors against the labels, seconds per pair and
the Cramer-Rao bound of :mod:`starnav.observe` for the dataset's own poses at the
centroid noise the solver measured, with the star distance model.  Priors:
``none`` (lost in space), ``labels`` (the labels themselves, a test of the fit), or
a CSV with ``index,x,z,yaw_deg`` columns (``starnav predict RUN DATA --out``; the
``starnav solve`` command also takes a run folder and predicts first).  ``prior_sigma`` (``KM,DEG``) makes the
prior uncertain (a network's poses): the solver searches lost in space's position grid and yaw
votes only within 3 sigma of it and falls back to the full search (a run folder given as
``--prior`` brings its validation errors).  Pure numpy; a usage mistake or an unusable dataset
raises :class:`~starnav.errors.ConfigError` or :class:`~starnav.errors.DatasetError` with a
one-line message; a bad image is a failed status of its sample.  The command line is
:mod:`starnav.cli.solve`.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from starnav.config import GenConfig
from starnav.data.check import Sample, check_dataset
from starnav.data.split import SPLITS, assign, parse_fractions
from starnav.errors import ConfigError, DatasetError
from starnav.geometry.frames import UNITS_KM
from starnav.io.atomic import check_writable, write_text_atomic
from starnav.parallel import fork_map, shared
from starnav.solve.calibration import CONFIDENT_SIGMAS, sigma_figures
from starnav.solve.solver import PoseSolver, SolveResult, load_linear

SOLVE_SPLITS = ("all",) + SPLITS


@dataclass(frozen=True)
class SolveOptions:
    """What `starnav solve` is asked to do; the fields are its options (see :mod:`starnav.cli.solve`)."""

    data_dir: Path
    split: str = "all"
    """One of :data:`SOLVE_SPLITS`: all samples, or one part of the hash split."""
    fractions: str = "0.7,0.15,0.15"
    """train,val,test fractions of the hash split."""
    prior: str = "none"
    """none (lost in space), labels, or the path of a CSV of index,x,z,yaw_deg (see :func:`read_prior_csv`)."""
    prior_sigma: str = "none"
    """none (an exact prior) or KM,DEG, the prior's 1-sigma (see :func:`parse_prior_sigma`)."""
    out: Path | None = None
    """The poses CSV; None: DATA_DIR/solve_<split>.csv."""
    json_path: Path | None = None
    """The summary JSON; None: DATA_DIR/solve_<split>.json."""
    workers: int = 1
    limit: int | None = None
    """Solve only the first N samples of the split."""
    bound_poses: int = 100
    """Samples the bound is averaged over."""
    quiet: bool = False

    @classmethod
    def of(cls, options: SolveOptions | Mapping[str, Any]) -> SolveOptions:
        """The options themselves, or built from a mapping of their field names (unknown names: ConfigError)."""
        if isinstance(options, SolveOptions):
            return options
        unknown = set(options) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown solve option(s): {', '.join(sorted(unknown))}")
        return cls(**options)


def parse_prior_sigma(text: str) -> tuple[float, float] | None:
    """``--prior-sigma``: None for 'none', else (position 1-sigma per axis in 1e6 km, yaw 1-sigma in deg); ConfigError."""
    if str(text).strip().lower() == "none":
        return None
    try:
        km, deg = (float(v) for v in str(text).split(","))
    except ValueError:
        raise ConfigError(f"--prior-sigma: give none or KM,DEG (e.g. 2.5e7,3), got {text!r}") from None
    if not (math.isfinite(km) and math.isfinite(deg) and km > 0 and deg > 0):
        raise ConfigError(f"--prior-sigma: both 1-sigma must be positive and finite, got {text!r}")
    return km / UNITS_KM, deg


def solver_prior(solver: PoseSolver, x: float, z: float, y: float, yaw_deg: float | None = None,
                 quat: Sequence[float] | None = None, velocity: Sequence[float] | None = None) -> np.ndarray:
    """A pose prior in the form :meth:`PoseSolver.solve` takes for this solver's attitude model.

    Give the attitude as ``yaw_deg`` or as a body-to-world quaternion ``quat`` (w, x, y, z);
    either converts to the other: a yaw-only solver takes the yaw of the quaternion's
    nearest yaw-only attitude (:func:`starnav.geometry.frames.nearest_yaw_deg`), a general one the
    quaternion of the yaw.  ``velocity`` (km/s, world) is passed on where the solver fits one
    and it is finite.  ``y`` is clipped to the sampled range (a range of zero width, as the
    ecliptic presets' y = 0, holds it there).
    """
    from starnav.geometry.frames import matrix_to_quaternion, nearest_yaw_deg, quaternion_to_matrix, yaw_rotation

    if quat is None and yaw_deg is None:
        raise ValueError("a prior needs yaw_deg or quat")
    y = min(max(float(y), solver.bounds["y"][0]), solver.bounds["y"][1])
    v = None if velocity is None else np.asarray(velocity, dtype=np.float64)
    v = v if v is not None and v.shape == (3,) and np.all(np.isfinite(v)) else None
    if solver.yaw_only:
        yaw = float(yaw_deg) if yaw_deg is not None else nearest_yaw_deg(quaternion_to_matrix(np.asarray(quat, dtype=np.float64)))
        head = np.array([x, z, y, yaw], dtype=np.float64)
        return np.r_[head, v] if (solver.fit_velocity and v is not None) else head
    q = np.asarray(quat, dtype=np.float64) if quat is not None else matrix_to_quaternion(yaw_rotation(float(yaw_deg)))
    head = np.r_[np.array([x, z, y], dtype=np.float64), q / np.linalg.norm(q)]
    return np.r_[head, v] if v is not None else head


def read_prior_csv(path: Path, solver: PoseSolver) -> dict[int, np.ndarray]:
    """Index -> the solver's prior (:func:`solver_prior`) from a CSV; DatasetError naming the file and line.

    Columns: ``index,x,z`` (1e6 km), ``y`` (optional, else the sampled range's centre) and the
    attitude as ``yaw_deg`` or ``qw,qx,qy,qz`` (a full-pose network's predictions), with
    ``vx,vy,vz`` (km/s) optional.
    """
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise DatasetError(f"--prior {path}: cannot read ({exc.strerror})") from None
    head = set(rows[0]) if rows else set()
    quat_cols = ("qw", "qx", "qy", "qz")
    if not ({"index", "x", "z"} <= head and ("yaw_deg" in head or set(quat_cols) <= head)):
        raise DatasetError(f"--prior {path}: needs a header with index,x,z and yaw_deg or qw,qx,qy,qz")
    y0 = 0.5 * sum(solver.bounds["y"])
    out: dict[int, np.ndarray] = {}
    for k, row in enumerate(rows, start=2):
        try:
            x, z = float(row["x"]), float(row["z"])
            y = float(row.get("y") or y0)
            yaw = float(row["yaw_deg"]) if row.get("yaw_deg") else math.nan
            use_yaw = math.isfinite(yaw) or not set(quat_cols) <= head  # a yaw where given, else the quaternion
            att = [yaw] if use_yaw else [float(row[c]) for c in quat_cols]
            v = [float(row[c]) for c in ("vx", "vy", "vz")] if all(row.get(c) for c in ("vx", "vy", "vz")) else None
            if not all(math.isfinite(a) for a in (x, z, y, *att)):
                raise ValueError("not finite")
            if not use_yaw and not math.isclose(math.hypot(*att), 1.0, rel_tol=1e-3):
                raise ValueError("qw,qx,qy,qz is not a unit quaternion")
            out[int(row["index"])] = solver_prior(solver, x, z, y, yaw_deg=att[0] if use_yaw else None,
                                                  quat=None if use_yaw else att, velocity=v)
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"--prior {path}: line {k}: bad value ({exc})") from None
    return out


def _solve_one(job: tuple[Sample, np.ndarray | None]) -> tuple[int, SolveResult]:
    """Solve one sample with the run's solver (:func:`starnav.parallel.shared`); its index and result."""
    sample, prior = job
    work = shared()
    solver: PoseSolver = work["solver"]
    t0 = time.perf_counter()
    try:
        images = {cam: load_linear(path) for cam, path in sample.image_paths.items()}
    except (OSError, ValueError) as exc:
        result = SolveResult(status=f"failed: cannot read image ({' '.join(str(exc).split())})")
        result.seconds = time.perf_counter() - t0
        return sample.index, result
    result = solver.solve(images, prior, sample.epoch_tdb, prior_sigma=work["prior_sigma"])
    result.seconds = time.perf_counter() - t0
    return sample.index, result


def config_of(manifest_config: dict[str, Any], root: Path) -> GenConfig:
    """The generator configuration a dataset's shard manifest records."""
    from starnav.options import resolve

    fields = {k: v for k, v in manifest_config.items() if k in GenConfig.__dataclass_fields__ and k not in GenConfig.RUN_ONLY}
    return resolve({**fields, "n": 1, "out": str(root)})


def solver_for(manifest_config: dict[str, Any], root: Path) -> tuple[GenConfig, PoseSolver]:
    """The configuration and a solver for the dataset whose manifest config is given."""
    from starnav.sky.stars import load_sky

    config = config_of(manifest_config, root)
    return config, PoseSolver(config, load_sky(config))


def _label_prior(s: Sample, solver: PoseSolver) -> np.ndarray:
    """The labels of a sample as the solver's prior (see :meth:`PoseSolver.solve`)."""
    if solver.yaw_only:
        return np.array([s.x, s.z, s.y, s.yaw_deg])
    return np.array([s.x, s.z, s.y, *s.quat, *(s.velocity or (0.0, 0.0, 0.0))])


def solve_samples(solver: PoseSolver, samples: Sequence[Sample], priors: dict[int, np.ndarray | None] | None = None,
                  workers: int = 1, log=None, prior_sigma: tuple[float, float] | None = None) -> dict[int, SolveResult]:
    """Solve every sample (its images read from disk) with an optional prior each; index -> result.

    ``prior_sigma``: the priors' (position per axis in 1e6 km, yaw in deg) 1-sigma, see :meth:`PoseSolver.solve`.
    """
    jobs = [(s, None if priors is None else priors.get(s.index)) for s in samples]
    results: dict[int, SolveResult] = {}
    with fork_map(_solve_one, jobs, workers, chunksize=4, shared={"solver": solver, "prior_sigma": prior_sigma}) as solved:
        last = time.perf_counter()
        for k, (index, result) in enumerate(solved, 1):
            results[index] = result
            if log is not None and time.perf_counter() - last > 10:
                log(f"  {k}/{len(jobs)} solved")
                last = time.perf_counter()
    return results


def _errors(samples: list[Sample], results: dict[int, SolveResult]) -> dict[str, np.ndarray]:
    ok = [s for s in samples if results[s.index].solved]
    dpos = np.array([math.hypot(results[s.index].x - s.x, results[s.index].z - s.z) * UNITS_KM for s in ok])
    if ok and ok[0].quat is not None and results[ok[0].index].sigma_attitude_arcsec is not None:  # any attitude: the rotation angle
        dyaw = np.array([attitude_error_arcsec(results[s.index].quat, s.quat) for s in ok])
        syaw = np.array([math.sqrt(sum(a * a for a in results[s.index].sigma_attitude_arcsec)) for s in ok])
    else:
        dyaw = np.array([((results[s.index].yaw_deg - s.yaw_deg + 180.0) % 360.0 - 180.0) * 3600.0 for s in ok])
        syaw = np.array([results[s.index].sigma_yaw_deg * 3600.0 for s in ok])
    spos = np.array([math.hypot(results[s.index].sigma_x, results[s.index].sigma_z) * UNITS_KM for s in ok])
    dvel = np.array([np.linalg.norm(np.subtract(results[s.index].velocity, s.velocity)) for s in ok
                     if results[s.index].velocity is not None and s.velocity is not None])
    return {"pos": dpos, "yaw": dyaw, "sigma_yaw": syaw, "sigma_pos": spos, "vel": dvel}


def attitude_error_arcsec(q_est, q_true) -> float:
    """The angle of the rotation between two attitudes given as unit quaternions (w, x, y, z), in arcsec."""
    a, b = np.asarray(q_est, dtype=np.float64), np.asarray(q_true, dtype=np.float64)
    dot = min(1.0, abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(2.0 * math.acos(dot)) * 3600.0


def bound_for(config: GenConfig, solver: PoseSolver, samples: list[Sample], sigma_px: float, poses: int) -> dict[str, float]:
    """RMS over the samples' own poses of the `starnav observe` Cramer-Rao bound at ``sigma_px``."""
    from starnav.observe import general_observability, pose_observability
    from starnav.probe.poses import Pose

    if not solver.yaw_only or solver.rig.name != "seed":
        rows = [general_observability(solver.sky, _pose(s), config, sigma_px, rig=solver.rig) for s in samples[:poses]]
        rms = lambda k: float(np.sqrt(np.mean([r[k] ** 2 for r in rows])))  # noqa: E731
        att = [float(np.sqrt(np.mean([r["crb_attitude_arcsec"][k] ** 2 for r in rows]))) for k in range(3)]
        return {"crb_x_km": rms("crb_x_km"), "crb_z_km": rms("crb_z_km"), "crb_y_km": rms("crb_y_km"),
                "crb_position_km": float(math.hypot(rms("crb_x_km"), rms("crb_z_km"))), "crb_attitude_arcsec": att,
                "crb_attitude_total_arcsec": float(math.sqrt(sum(a * a for a in att))),
                "crb_yaw_arcsec": float(att[2]) if solver.yaw_only else float("nan")}

    rows = [pose_observability(solver.sky, Pose(s.index, s.x, s.z, s.y, s.yaw_deg), config, sigma_px) for s in samples[:poses]]
    rms = lambda k: float(np.sqrt(np.mean([getattr(r, k) ** 2 for r in rows]))) if rows else math.nan  # noqa: E731
    return {"crb_x_km": rms("crb_x_km"), "crb_z_km": rms("crb_z_km"), "crb_yaw_arcsec": rms("crb_yaw_arcsec"),
            "crb_position_km": float(math.hypot(rms("crb_x_km"), rms("crb_z_km")))}


def _pose(s: Sample):
    """The label pose of a sample (with its epoch: the bound then has the bodies in view)."""
    from starnav.probe.poses import Pose

    return Pose(s.index, s.x, s.z, s.y, s.yaw_deg, quat=s.quat, velocity=s.velocity, epoch_tdb=s.epoch_tdb)


def body_position_figures(config: GenConfig, solver: PoseSolver, samples: list[Sample], results: dict[int, SolveResult],
                          sigma_px: float, bound: bool = True) -> dict[str, Any]:
    """Position from the bodies: over the samples whose position was fitted, errors against the labels and the bound.

    The bound is `starnav observe`'s for each of those poses at ``sigma_px`` (bodies at the stars' centroid
    noise); ``position_error_over_bound_median`` is the median of error / hypot(crb_x, crb_z) and
    ``position_error_over_sigma_median`` of error / the fit's own hypot(sigma_x, sigma_z).
    """
    from starnav.observe import general_observability

    fused = [s for s in samples if results[s.index].solved and results[s.index].position_fix == "body+prior"]
    fitted = [s for s in samples if results[s.index].solved and results[s.index].position_observable and s not in fused]
    fused_err = np.array([math.hypot(results[s.index].x - s.x, results[s.index].z - s.z) * UNITS_KM for s in fused])
    err = np.array([math.hypot(results[s.index].x - s.x, results[s.index].z - s.z) * UNITS_KM for s in fitted])
    sig = np.array([math.hypot(results[s.index].sigma_x, results[s.index].sigma_z) * UNITS_KM for s in fitted])
    q = lambda a, f: float(f(a)) if a.size else math.nan  # noqa: E731
    out: dict[str, Any] = {
        "position_fitted": len(fitted),
        "position_fitted_rmse_km": q(err, lambda a: np.sqrt(np.mean(a**2))), "position_fitted_median_km": q(err, np.median),
        "position_fitted_sigma_median_km": q(sig, np.median),
        "position_error_over_sigma_median": q(err / np.maximum(sig, 1e-300), np.median) if err.size else math.nan,
        "position_confident_wrong": int(np.sum(err > CONFIDENT_SIGMAS * sig)),
        # one body with the prior (an uncertain prior only): the prior's sigma along the line, not the bound's
        "position_body_and_prior": len(fused),
        "position_body_and_prior_rmse_km": q(fused_err, lambda a: np.sqrt(np.mean(a**2))),
    }
    if bound and fitted and math.isfinite(sigma_px):
        crb = np.array([math.hypot(g["crb_x_km"], g["crb_z_km"]) for g in
                        (general_observability(solver.sky, _pose(s), config, sigma_px, rig=solver.rig) for s in fitted)])
        out.update(position_fitted_crb_rms_km=float(np.sqrt(np.mean(crb**2))), position_fitted_crb_median_km=float(np.median(crb)),
                   position_error_over_bound_median=float(np.median(err / crb)),
                   position_within_2x_bound=float(np.mean(err <= 2.0 * crb)))
    return out


def summarise(config: GenConfig, solver: PoseSolver, samples: list[Sample], results: dict[int, SolveResult],
              prior: str, bound_poses: int, wall: float) -> dict[str, Any]:
    """The summary JSON's content."""
    e = _errors(samples, results)
    solved = [results[s.index] for s in samples if results[s.index].solved]
    sigma_px = float(np.median([r.sigma_px for r in solved])) if solved else math.nan
    q = lambda a, f: float(f(a)) if a.size else math.nan  # noqa: E731
    summary: dict[str, Any] = {
        "n": len(samples), "solved": len(solved), "success_rate": len(solved) / len(samples) if samples else math.nan,
        "position_rmse_km": q(e["pos"], lambda a: np.sqrt(np.mean(a**2))), "position_median_km": q(e["pos"], np.median),
        "yaw_rmse_arcsec": q(e["yaw"], lambda a: np.sqrt(np.mean(a**2))) if solver.yaw_only else math.nan,
        "yaw_median_arcsec": q(np.abs(e["yaw"]), np.median) if solver.yaw_only else math.nan,
        "attitude_rmse_arcsec": q(e["yaw"], lambda a: np.sqrt(np.mean(a**2))),
        "attitude_median_arcsec": q(np.abs(e["yaw"]), np.median), "attitude_model": "yaw" if solver.yaw_only else "any",
        "velocity_rmse_kms": q(e["vel"], lambda a: np.sqrt(np.mean(a**2))), "velocity_fitted": bool(solver.fit_velocity),
        "position_sigma_median_km": q(e["sigma_pos"], np.median), "yaw_sigma_median_arcsec": q(e["sigma_yaw"], np.median),
        **sigma_figures(samples, results, solver.yaw_only),
        "seconds_per_pair": float(np.mean([results[s.index].seconds for s in samples])) if samples else math.nan,
        "wall_seconds": wall, "centroid_sigma_px": sigma_px, "prior": prior,
        "position_observable": bool(solver.position_free),
        "distance_model": config.distance_model, "radius": config.radius if config.distance_model == "sphere" else None,
        "statuses": _status_counts(results.values()),
    }
    if solved and math.isfinite(sigma_px):
        summary.update(bound_for(config, solver, samples, sigma_px, bound_poses))
    if solver.use_bodies:
        summary.update(body_position_figures(config, solver, samples, results, sigma_px))
    return summary


def _status_counts(results) -> dict[str, int]:
    counts: dict[str, int] = {}
    for r in results:
        key = r.status if r.solved else r.status.split(":")[0] + ": " + r.status.split(": ", 1)[1].split(" (")[0][:60]
        counts[key] = counts.get(key, 0) + 1
    return counts


def format_summary(s: dict[str, Any]) -> str:
    """Human-readable lines of a summary."""
    model = f"sphere of radius {s['radius']:g} x 1e6 km" if s["distance_model"] == "sphere" else "Hipparcos distances"
    lines = [f"solved {s['solved']}/{s['n']} ({100 * s['success_rate']:.1f}%), prior {s['prior']}, star distance model: {model}"]
    if s["solved"]:
        pos = "unobservable (held at the range centre)" if not s["position_observable"] else \
            f"RMSE {s['position_rmse_km']:,.0f} km, median {s['position_median_km']:,.0f} km"
        if "position_fitted" in s and not s["position_observable"]:
            pos = "from the stars alone unobservable (held where fewer than two bodies are usable)"
        lines.append(f"  position {pos}; fit 1-sigma median {s['position_sigma_median_km']:.4g} km")
        lines.append(f"  {'yaw' if s['attitude_model'] == 'yaw' else 'attitude'} RMSE {s['attitude_rmse_arcsec']:.3f} arcsec, "
                     f"median {s['attitude_median_arcsec']:.3f} arcsec; 1-sigma median {s['yaw_sigma_median_arcsec']:.4g} arcsec")
        pos_rms = s["normalised_position_rms"]
        lines.append(f"  sigmas: normalised error RMS {s['normalised_rms']:.2f} (position "
                     + (f"{pos_rms:.2f}" if math.isfinite(pos_rms) else "not fitted") + f", attitude {s['normalised_attitude_rms']:.2f}); "
                     f"confidently wrong (beyond {CONFIDENT_SIGMAS:g} sigma): "
                     f"{s['confident_wrong']} ({100 * s['confident_wrong_fraction']:.1f}% of solved)"
                     + (f", indices {' '.join(map(str, s['confident_wrong_indices']))}" if s["confident_wrong"] else ""))
        if "crb_x_km" in s:
            lines.append(f"  bound at the measured centroid noise {s['centroid_sigma_px']:.4f} px: x {s['crb_x_km']:.4g} km, "
                         f"z {s['crb_z_km']:.4g} km, " + (f"yaw {s['crb_yaw_arcsec']:.4g} arcsec" if s["attitude_model"] == "yaw" and
                                                           "crb_attitude_arcsec" not in s else
                                                           "attitude " + ", ".join(f"{a:.3g}" for a in s.get("crb_attitude_arcsec",
                                                                                                            [s.get("crb_yaw_arcsec")]))
                                                           + " arcsec"))
    if "position_fitted" in s and s["solved"]:
        line = (f"  position from the bodies: fitted for {s['position_fitted']}/{s['solved']} "
                f"(the rest held: fewer than 2 usable bodies in view)")
        if s["position_fitted"]:
            line += (f"; RMSE {s['position_fitted_rmse_km']:.4g} km, median {s['position_fitted_median_km']:.4g} km, "
                     f"median error / own 1-sigma {s['position_error_over_sigma_median']:.2f}, "
                     f"beyond {CONFIDENT_SIGMAS:g} sigma: {s['position_confident_wrong']}")
            if "position_error_over_bound_median" in s:
                line += (f"; bound median {s['position_fitted_crb_median_km']:.4g} km, median error / bound "
                         f"{s['position_error_over_bound_median']:.2f}, within 2x the bound {100 * s['position_within_2x_bound']:.0f}%")
        lines.append(line)
        if s.get("position_body_and_prior"):
            lines.append(f"  position from one body and the prior (across its line of sight): {s['position_body_and_prior']} "
                         f"more; RMSE {s['position_body_and_prior_rmse_km']:.4g} km (along the line, the prior's)")
    if s.get("velocity_fitted") and s["solved"]:
        lines.append(f"  velocity (from aberration) RMSE {s['velocity_rmse_kms']:.3g} km/s")
    if "prior_sigma_km" in s:
        lines.append(f"  prior window: 3 x ({s['prior_sigma_km']:.3g} km, {s['prior_sigma_yaw_deg']:.3g} deg) 1-sigma; "
                     f"{s['lost_in_space_fallbacks']} fell back to lost in space")
    lines.append(f"  {s['seconds_per_pair'] * 1e3:.1f} ms per pair (one process)")
    return "\n".join(lines)


def run(options: SolveOptions | Mapping[str, Any], log=print) -> dict[str, Any]:
    """Solve the chosen samples and write the CSV and JSON; returns the summary.  Raises ConfigError/DatasetError.

    ``options``: a :class:`SolveOptions`, or a mapping of its field names (the rest at their defaults).
    """
    o = SolveOptions.of(options)
    root = Path(o.data_dir)
    if o.split not in SOLVE_SPLITS:
        raise ConfigError(f"--split must be one of {', '.join(SOLVE_SPLITS)}, got {o.split!r}")
    if o.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {o.workers}")
    if o.limit is not None and o.limit < 1:
        raise ConfigError(f"--limit must be >= 1, got {o.limit}")
    if o.bound_poses < 1:
        raise ConfigError(f"--bound-poses must be >= 1, got {o.bound_poses}")
    fractions = parse_fractions(o.fractions)
    prior_sigma = parse_prior_sigma(o.prior_sigma)
    out = o.out or root / f"solve_{o.split}.csv"
    json_path = o.json_path or root / f"solve_{o.split}.json"
    check = check_dataset(root, decode=False)
    if check.changed_inputs:  # the solver would read the edited rig, sensor or catalogue, not the one the images show
        raise DatasetError(check.changed_inputs[0])
    check_writable(Path(out), "--out" if o.out else "")  # before the solve, not after it
    check_writable(Path(json_path), "--json" if o.json_path else "")
    if check.problems:
        log(f"note: {check.bad_rows} of {check.total_rows} label rows skipped (missing files or bad labels; see starnav data check)")
    config, solver = solver_for(check.config, root)
    samples = check.samples
    if o.split != "all":
        keep = set(assign([s.index for s in samples], fractions)[o.split])
        samples = [s for s in samples if s.index in keep]
    if o.limit:
        samples = samples[: o.limit]
    if not samples:
        raise DatasetError(f"{root}: no samples in split {o.split}")
    prior_name = str(o.prior)
    priors: dict[int, np.ndarray | None]
    if prior_name == "none":
        priors = {s.index: None for s in samples}
    elif prior_name == "labels":
        priors = {s.index: _label_prior(s, solver) for s in samples}
    else:
        table = read_prior_csv(Path(prior_name), solver)
        missing = [s.index for s in samples if s.index not in table]
        if missing:
            raise DatasetError(f"--prior {prior_name}: no prior for {len(missing)} sample(s), e.g. index {missing[0]}")
        priors = {s.index: table[s.index] for s in samples}
    t0 = time.perf_counter()
    results = solve_samples(solver, samples, priors, o.workers, None if o.quiet else log,
                            None if prior_name == "none" else prior_sigma)
    wall = time.perf_counter() - t0
    header = ["index", *results[samples[0].index].row(solver.cameras).keys()]
    lines = [",".join(header)]
    for s in samples:
        row = results[s.index].row(solver.cameras)
        lines.append(",".join([str(s.index)] + [_csv(row[k]) for k in header[1:]]))
    summary = summarise(config, solver, samples, results, prior_name, o.bound_poses, wall)
    if prior_sigma is not None and prior_name != "none":
        summary.update(prior_sigma_km=prior_sigma[0] * UNITS_KM, prior_sigma_yaw_deg=prior_sigma[1],
                       lost_in_space_fallbacks=sum(results[s.index].mode == "lost-in-space after prior" for s in samples))
    try:
        write_text_atomic(Path(out), "\n".join(lines) + "\n")
        write_text_atomic(Path(json_path), json.dumps(_finite(summary), indent=2) + "\n")
    except OSError as exc:
        raise DatasetError(f"{exc.filename}: cannot write ({exc.strerror})") from None
    log(format_summary(summary))
    log(f"wrote {out} and {json_path}")
    return summary


def _csv(v: Any) -> str:
    text = repr(v) if isinstance(v, float) else str(v)
    return '"' + text.replace('"', "'") + '"' if ("," in text or '"' in text) else text


def _finite(d: dict[str, Any]) -> dict[str, Any]:
    """NaN and inf as null, for strict JSON readers."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}
