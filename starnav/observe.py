"""What a star camera can tell: pixel motion per unit of pose and the Cramer-Rao bound.

For a configuration and sampled poses, the Jacobian of every visible star's pixel
position (both cameras) with respect to (x, z, yaw) is taken by central
differences of :func:`starnav.geometry.frames.project` (the renderers' own geometry).
With centroid noise sigma px on each coordinate, the Fisher information is
``J^T J / sigma^2`` and the bound on each parameter's standard deviation is the
square root of the diagonal of its inverse.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from starnav.config import GenConfig
from starnav.errors import ConfigError
from starnav.geometry.frames import CAMERAS, UNITS_KM, project
from starnav.geometry.rigs import Rig, load_rig
from starnav.probe.poses import Pose, pose_of
from starnav.sky.stars import Sky

POSITION_STEP = 0.5
"""Finite-difference half-step for x and z in 1e6 km (motion is linear over far larger steps)."""
YAW_STEP_DEG = 0.01


@dataclass(frozen=True)
class PoseObservability:
    """Observability figures of one pose."""

    stars_per_camera: float
    px_per_mkm_x: float
    px_per_mkm_z: float
    px_per_deg_yaw: float
    crb_x_km: float
    crb_z_km: float
    crb_yaw_arcsec: float


def _pixels(sky: Sky, pose: Pose, config: GenConfig, dx: float = 0.0, dz: float = 0.0, dyaw: float = 0.0) -> list[np.ndarray]:
    position = pose.position + np.array([dx, dz, 0.0])
    dirs = sky.directions_from(position)
    out = []
    for camera in CAMERAS:
        col, row, inside = project(dirs, pose.yaw_deg + dyaw, camera, config.resolution, config.fov_deg)
        out.append((np.stack([col, row], axis=1), inside))
    return out


def pose_observability(sky: Sky, pose: Pose, config: GenConfig, sigma_px: float,
                       star_sigma: np.ndarray | None = None) -> PoseObservability:
    """Visible stars, mean pixel motion and the Cramer-Rao bound for one pose.

    ``star_sigma``: optional per-catalogue-star centroid sigma in px (inf: not detected), e.g.
    from a sensor's SNR (:func:`starnav.sensor.render.star_sigma_for`); it replaces ``sigma_px``.
    """
    base = _pixels(sky, pose, config)
    masks = [inside for _, inside in base]
    steps = {"x": (POSITION_STEP, 0.0, 0.0), "z": (0.0, POSITION_STEP, 0.0), "yaw": (0.0, 0.0, YAW_STEP_DEG)}
    columns, motion = [], {}
    for name, (dx, dz, dyaw) in steps.items():
        plus = _pixels(sky, pose, config, dx, dz, dyaw)
        minus = _pixels(sky, pose, config, -dx, -dz, -dyaw)
        step = dx or dz or dyaw
        derivs = [((p[0] - m[0]) / (2 * step))[mask] for p, m, mask in zip(plus, minus, masks)]
        d = np.concatenate(derivs) if derivs else np.zeros((0, 2))
        motion[name] = float(np.mean(np.linalg.norm(d, axis=1))) if len(d) else 0.0
        columns.append(d.reshape(-1))
    jac = np.stack(columns, axis=1)  # rows: (col, row) of each visible star; columns: x [px/1e6 km], z, yaw [px/deg]
    if star_sigma is not None:  # per-star sigma: rows weighted sigma_px / sigma_i, so cov = inv(sum J^T J / sigma_i^2)
        at = getattr(star_sigma, "at", None)  # a sensor's bound also depends on the star's place (vignetting)
        per = [at(px[m], m) if at is not None else star_sigma[m] for (px, _), m in zip(base, masks)]
        jac = jac * (sigma_px / np.repeat(np.concatenate(per), 2))[:, None]
    fisher = jac.T @ jac
    try:
        cov = np.linalg.inv(fisher) * sigma_px**2 if len(jac) >= 3 else None
    except np.linalg.LinAlgError:
        cov = None
    std = np.sqrt(np.clip(np.diag(cov), 0, None)) if cov is not None else np.full(3, math.inf)
    return PoseObservability(
        stars_per_camera=float(np.mean([m.sum() for m in masks])),
        px_per_mkm_x=motion["x"], px_per_mkm_z=motion["z"], px_per_deg_yaw=motion["yaw"],
        crb_x_km=float(std[0] * UNITS_KM), crb_z_km=float(std[1] * UNITS_KM), crb_yaw_arcsec=float(std[2] * 3600.0),
    )


ANGLE_STEP_RAD = 1e-5
"""Finite-difference half-step of the attitude angles (small rotations about the body axes)."""
VELOCITY_STEP_KMS = 0.5


def general_observability(sky: Sky, pose: Pose, config: GenConfig, sigma_px: float,
                          star_sigma: np.ndarray | None = None, rig: Rig | None = None) -> dict[str, Any]:
    """The bound for the full pose of any rig: position (x, z, y), attitude (rotations about b1, b2, b3) and velocity.

    Velocity enters through stellar aberration, so it is part of the model only when the
    configuration has aberration on and the pose a velocity.  Attitude perturbations are
    ``R = R0 exp([d]x)`` with ``d`` in the body frame; the bounds come back in km, arcsec
    and km/s.  ``star_sigma``: optional per-catalogue-star centroid sigma in px (a sensor's,
    :func:`starnav.sensor.render.star_sigma_for`: each camera's own PSF and vignetting at the
    star's pixel); it replaces ``sigma_px`` for the stars (inf: not detected, no information).
    ``rig``: the configuration's rig, built once by the caller (default: built here).
    """
    from starnav.geometry.frames import aberrate, apparent_directions, rotation_vector_matrix

    if rig is None:
        rig = load_rig(config.rig, config.resolution, config.fov_deg)
    with_velocity = bool(config.aberration and pose.velocity is not None)
    v0 = pose.velocity_kms if with_velocity else None
    r0, p0 = pose.attitude, pose.position

    def pixels(dp=np.zeros(3), dang=np.zeros(3), dv=np.zeros(3)) -> list[np.ndarray]:
        dirs = apparent_directions(sky.unit, sky.distance, p0 + dp)
        if v0 is not None:
            dirs = aberrate(dirs, v0 + dv)
        att = r0 @ rotation_vector_matrix(dang)
        return [np.stack(cam.project(dirs, att)[:2], axis=1) for cam in rig.cameras]

    masks = [cam.project(sky.directions_from(p0, v0), r0)[2] for cam in rig.cameras]
    bodies = None
    if config.bodies != "none" and pose.epoch_tdb is not None:  # the Sun, Moon and planets as beacons
        from starnav.sky.bodies import beacons

        bodies = beacons(config, pose, rig.cameras, v0)
        masks = [m & (not off) for m, off in zip(masks, bodies.blinded)]  # a camera that sees the Sun is blinded

    def body_pixels(dp=np.zeros(3), dang=np.zeros(3), dv=np.zeros(3)) -> list[np.ndarray]:
        dirs = bodies.directions(p0 + dp - p0, None if v0 is None else v0 + dv)
        att = r0 @ rotation_vector_matrix(dang)
        return [np.stack(cam.project(dirs, att)[:2], axis=1) for cam in rig.cameras]

    steps: list[tuple[str, dict[str, np.ndarray], float]] = []
    for k, name in enumerate(("x", "z", "y")):  # label (x, z, y) = world (X, Y, Z)
        e = np.zeros(3)
        e[k] = POSITION_STEP
        steps.append((name, {"dp": e}, POSITION_STEP))
    for k in range(3):
        e = np.zeros(3)
        e[k] = ANGLE_STEP_RAD
        steps.append((f"att{k + 1}", {"dang": e}, ANGLE_STEP_RAD))
    if with_velocity:
        for k in range(3):
            e = np.zeros(3)
            e[k] = VELOCITY_STEP_KMS
            steps.append((f"v{k + 1}", {"dv": e}, VELOCITY_STEP_KMS))
    cols, body_cols = [], []
    for _, kw, h in steps:
        plus = pixels(**kw)
        minus = pixels(**{k: -v for k, v in kw.items()})
        cols.append(np.concatenate([((pl - mi) / (2 * h))[m].reshape(-1) for pl, mi, m in zip(plus, minus, masks)]))
        if bodies is not None:
            plus, minus = body_pixels(**kw), body_pixels(**{k: -v for k, v in kw.items()})
            body_cols.append(np.concatenate([((pl - mi) / (2 * h))[m].reshape(-1)
                                             for pl, mi, m in zip(plus, minus, bodies.masks)]))
    jac = np.stack(cols, axis=1)
    n = int(sum(m.sum() for m in masks))
    if star_sigma is not None:  # per-star sigma: rows weighted sigma_px / sigma_i, so cov = inv(sum J^T J / sigma_i^2)
        at = getattr(star_sigma, "at", None)
        per = []
        for cam, px, m in zip(rig.cameras, pixels(), masks):
            per.append(at(px[m], m, cam.name) if at is not None else np.asarray(star_sigma)[m])
        per = np.concatenate(per) if per else np.zeros(0)
        jac = jac * (sigma_px / np.repeat(per, 2))[:, None]
        n = int(np.isfinite(per).sum())

    def bound(jac: np.ndarray, n: int) -> np.ndarray:
        std = np.full(len(steps), math.inf)
        if n >= len(steps):
            fisher = jac.T @ jac
            d = np.sqrt(np.clip(np.diag(fisher), 1e-300, None))
            try:
                cov = np.linalg.inv(fisher / np.outer(d, d)) / np.outer(d, d) * sigma_px**2
                std = np.sqrt(np.clip(np.diag(cov), 0, None))
            except np.linalg.LinAlgError:
                pass
        return std

    std = bound(jac, n)
    stars_only = std
    if bodies is not None:
        stars_only = std
        std = bound(np.concatenate([jac, np.stack(body_cols, axis=1)]), n + int(sum(m.sum() for m in bodies.masks)))
    out: dict[str, Any] = {
        "crb_x_km": float(std[0] * UNITS_KM), "crb_z_km": float(std[1] * UNITS_KM), "crb_y_km": float(std[2] * UNITS_KM),
        "crb_attitude_arcsec": [float(a * 206264.80624709636) for a in std[3:6]],
        "visible_stars": [int(m.sum()) for m in masks],
    }
    out["crb_velocity_kms"] = [float(v) for v in std[6:9]] if with_velocity else None
    if bodies is not None:  # with the bodies above; the stars alone here
        out.update(crb_x_km_stars_only=float(stars_only[0] * UNITS_KM), crb_z_km_stars_only=float(stars_only[1] * UNITS_KM),
                   crb_y_km_stars_only=float(stars_only[2] * UNITS_KM), bodies_in_view=bodies.seen(rig.cameras),
                   sun_in_view=[bool(b) for b in bodies.blinded])
    return out


FIGURES = ("stars_per_camera", "px_per_mkm_x", "px_per_mkm_z", "px_per_deg_yaw", "crb_x_km", "crb_z_km", "crb_yaw_arcsec")


def observability(sky: Sky, config: GenConfig, sigma_px: float = 0.05, poses: int = 200,
                  star_sigma: np.ndarray | None = None) -> dict[str, Any]:
    """Means over ``poses`` sampled poses of every figure in FIGURES, with the configuration."""
    drawn = [pose_of(config, i) for i in range(poses)]
    rig = load_rig(config.rig, config.resolution, config.fov_deg)
    general = [general_observability(sky, pose, config, sigma_px, star_sigma, rig=rig) for pose in drawn]
    seed_like = config.seed_geometry
    result: dict[str, Any] = {}
    if seed_like:  # the seed's (x, z, yaw) figures
        rows = [pose_observability(sky, pose, config, sigma_px, star_sigma) for pose in drawn]
        result = {k: float(np.mean([getattr(r, k) for r in rows])) for k in FIGURES}
    result["crb_y_km"] = float(np.mean([g["crb_y_km"] for g in general]))
    result["crb_attitude_arcsec"] = [float(np.mean([g["crb_attitude_arcsec"][k] for g in general])) for k in range(3)]
    vel = [g["crb_velocity_kms"] for g in general if g["crb_velocity_kms"] is not None]
    result["crb_velocity_kms"] = [float(np.mean([v[k] for v in vel])) for k in range(3)] if vel else None
    result["full_pose_crb_x_km"] = float(np.mean([g["crb_x_km"] for g in general]))
    result["full_pose_crb_z_km"] = float(np.mean([g["crb_z_km"] for g in general]))
    result["visible_stars_per_camera"] = [float(np.mean([g["visible_stars"][k] for g in general]))
                                          for k in range(len(general[0]["visible_stars"]))] if general else []
    if general and "crb_x_km_stars_only" in general[0]:  # the solar system: medians over poses (a pose that sees
        result["full_pose_crb_y_km"] = result["crb_y_km"]  # fewer than two bodies leaves position unobservable)
        for axis in ("x", "z", "y"):
            result[f"crb_{axis}_km"] = float(np.median([g[f"crb_{axis}_km"] for g in general]))
            result[f"crb_{axis}_km_stars_only"] = float(np.median([g[f"crb_{axis}_km_stars_only"] for g in general]))
            result[f"crb_{axis}_km_p10"] = float(np.percentile([g[f"crb_{axis}_km"] for g in general], 10))
        result["bodies_in_view_mean"] = float(np.mean([len(g["bodies_in_view"]) for g in general]))
        result["sun_in_view_fraction"] = [float(np.mean([g["sun_in_view"][k] for g in general]))
                                          for k in range(len(general[0]["sun_in_view"]))]
        result["per_pose"] = [{"index": p.index, "epoch_tdb": p.epoch_tdb, "bodies_in_view": g["bodies_in_view"],
                               "sun_in_view": g["sun_in_view"], "crb_x_km": g["crb_x_km"], "crb_z_km": g["crb_z_km"],
                               "crb_y_km": g["crb_y_km"]} for p, g in zip(drawn, general)]
    result.update(
        sigma_px=sigma_px, poses=poses, stars=len(sky), catalog=sky.catalog_name,
        distance_model=config.distance_model, radius=config.radius if config.distance_model == "sphere" else None,
        config=config.identity(),
    )
    return result


def _general_lines(result: dict[str, Any]) -> list[str]:
    """The full-pose figures (any rig) as text lines."""
    att = result["crb_attitude_arcsec"]
    lines = [
        f"  full pose (x, z, y, attitude{', velocity' if result.get('crb_velocity_kms') else ''}):",
        f"    visible stars per camera      {', '.join(f'{v:.0f}' for v in result['visible_stars_per_camera'])}",
        f"    Cramer-Rao bound on x, z, y   {result['full_pose_crb_x_km']:.4g}, {result['full_pose_crb_z_km']:.4g}, "
        f"{result.get('full_pose_crb_y_km', result['crb_y_km']):.4g} km",
        f"    ... on attitude (b1, b2, b3)  {att[0]:.4g}, {att[1]:.4g}, {att[2]:.4g} arcsec",
    ]
    if result.get("crb_velocity_kms"):
        v = result["crb_velocity_kms"]
        lines.append(f"    ... on velocity (X, Y, Z)     {v[0]:.4g}, {v[1]:.4g}, {v[2]:.4g} km/s (from aberration)")
    if "bodies_in_view_mean" in result:
        lines += [
            "  the solar system as beacons (medians over poses; cameras that see the Sun are blinded):",
            f"    bodies in view per pose       {result['bodies_in_view_mean']:.2f} (mean)",
            f"    cameras with the Sun in view  {', '.join(f'{100 * f:.0f}%' for f in result['sun_in_view_fraction'])}",
            f"    bound on x, z, y with bodies  {result['crb_x_km']:.4g}, {result['crb_z_km']:.4g}, {result['crb_y_km']:.4g} km "
            f"(best decile {result['crb_x_km_p10']:.4g}, {result['crb_z_km_p10']:.4g}, {result['crb_y_km_p10']:.4g})",
            f"    ... with the stars alone      {result['crb_x_km_stars_only']:.4g}, {result['crb_z_km_stars_only']:.4g}, "
            f"{result['crb_y_km_stars_only']:.4g} km",
            "    per pose: index, epoch (TDB), bodies in view, bound on x, z, y (km)",
        ]
        for p in result["per_pose"]:
            seen = " ".join(p["bodies_in_view"]) or "-"
            lines.append(f"      {p['index']:5d} {p['epoch_tdb'][:16]}  {seen:40s} {p['crb_x_km']:.3g}, {p['crb_z_km']:.3g}, "
                         f"{p['crb_y_km']:.3g}")
    return lines


def format_table(result: dict[str, Any]) -> str:
    """A short human-readable table of an observability result."""
    model = f"sphere of radius {result['radius']:g} x 1e6 km" if result["distance_model"] == "sphere" else "Hipparcos distances"
    c = result["config"]
    head = (f"star distance model: {model}; rig {c.get('rig', 'seed')}, attitude {c.get('attitude', 'yaw')}, "
            f"velocity {c.get('velocity', 'none')}, aberration {'on' if c.get('aberration') else 'off'}; "
            f"{c['resolution']} px, FOV {c['fov_deg']:g} deg, mag <= {c['mag_limit']:g}, "
            f"{result['stars']} stars; means over {result['poses']} poses; centroid noise {result['sigma_px']:g} px")
    if "crb_yaw_arcsec" not in result:
        return "\n".join([head] + _general_lines(result))
    lines = [
        head,
        f"  visible stars per camera        {result['stars_per_camera']:12.1f}",
        f"  pixel motion per 1e6 km of x    {result['px_per_mkm_x']:12.4g} px",
        f"  pixel motion per 1e6 km of z    {result['px_per_mkm_z']:12.4g} px",
        f"  pixel motion per degree of yaw  {result['px_per_deg_yaw']:12.4g} px",
        f"  Cramer-Rao bound on x           {result['crb_x_km']:12.4g} km",
        f"  Cramer-Rao bound on z           {result['crb_z_km']:12.4g} km",
        f"  Cramer-Rao bound on yaw         {result['crb_yaw_arcsec']:12.4g} arcsec",
    ]
    return "\n".join(lines + _general_lines(result))


def _trajectory_bound(config, name: str, every: str, span: str, sigma: float, json_path: str | None) -> int:
    """``observe --trajectory``: the bound along a built-in arc (:mod:`starnav.observe_arc`), printed and written to JSON."""
    from starnav.geometry.rigs import load_rig
    from starnav.observe_arc import arc_bound, format_bound, parse_duration_days
    from starnav.sky.trajectories import builtin

    every_days, span_days = parse_duration_days(every, "--every"), parse_duration_days(span, "--span")
    focal = max(max(cam.fx, cam.fy) for cam in load_rig(config.rig, config.resolution, config.fov_deg).cameras)
    bound = arc_bound(builtin(name), every_days, span_days, sigma, focal, config.sun_exclusion_deg)
    print(format_bound(name, bound, sigma, focal))
    if json_path:
        out = {"trajectory": name, "every_days": every_days, "span_days": span_days, "sigma_px": sigma, "focal_px": focal,
               "final_position_rss_km": bound.final_position_rss_km, "final_velocity_rss_ms": bound.final_velocity_rss_ms,
               "jd_tdb": bound.jd_tdb.tolist(), "position_sigma_km": bound.position_sigma_km.tolist(),
               "velocity_sigma_kms": bound.velocity_sigma_kms.tolist(), "sightings": bound.sightings.tolist()}
        try:
            Path(json_path).write_text(json.dumps(out, indent=1) + "\n")
        except OSError as exc:
            raise ConfigError(f"--json {json_path}: cannot write ({exc.strerror})") from exc
    return 0


def main(argv: Sequence[str] | None = None, prog: str = "starnav observe") -> int:
    """Command line: the generator's options plus --sigma, --poses, --json."""
    from catalogs import CatalogError
    from starnav.options import UsageError, build_parser, resolve
    from starnav.sky.stars import load_sky

    parser = build_parser(prog)
    parser.description = "Observability of the probe pose from star images: pixel motion and the Cramer-Rao bound."
    parser.add_argument("--sigma", type=float, default=0.05, help="centroid noise per coordinate in px (default 0.05)")
    parser.add_argument("--poses", type=int, default=200, help="poses to average over (default 200)")
    parser.add_argument("--json", dest="json_path", default=None, help="also write the figures to this JSON file")
    parser.add_argument("--trajectory", default=None, help="the covariance bound along an arc instead: a built-in trajectory "
                        "(earth-mars-2026, cruise-1au, jupiter-cruise); frames every --every for --span, seeing the Moon "
                        "and planets clear of --sun-exclusion as lines of sight of --sigma px at the rig's focal length")
    parser.add_argument("--every", default="6h", help="with --trajectory: time between frames (default 6h)")
    parser.add_argument("--span", default="30d", help="with --trajectory: the arc's length (default 30d)")
    try:
        args = vars(parser.parse_args(list(sys.argv[1:] if argv is None else argv)))
        sigma, poses, json_path = args.pop("sigma"), args.pop("poses"), args.pop("json_path")
        trajectory, every, span = args.pop("trajectory"), args.pop("every"), args.pop("span")
        if not (math.isfinite(sigma) and sigma > 0):
            raise ConfigError(f"--sigma must be a positive number of px, got {sigma}")
        if poses <= 0:
            raise ConfigError(f"--poses must be positive, got {poses}")
        config = resolve(args)
        if trajectory is not None:
            return _trajectory_bound(config, trajectory, every, span, sigma, json_path)
        from starnav.sensor.render import star_sigma_for

        sky = load_sky(config)
        star_sigma = star_sigma_for(config, sky)  # --sensor: each star's centroid sigma from its SNR
        result = observability(sky, config, sigma, poses, star_sigma)
        print(format_table(result))
        if star_sigma is not None:
            seen = star_sigma[np.isfinite(star_sigma)]
            result["sensor_sigma_px_median"] = float(np.median(seen)) if seen.size else math.inf
            print(f"  (sensor {config.sensor}: per-star centroid noise from SNR, median {result['sensor_sigma_px_median']:.4g} px "
                  f"over {seen.size} detectable catalogue stars, each camera's own PSF and vignetting; --sigma unused for the stars)")
        if json_path:
            try:
                Path(json_path).write_text(json.dumps(result, indent=2) + "\n")
            except OSError as exc:
                raise ConfigError(f"--json {json_path}: cannot write ({exc.strerror})") from exc
    except (UsageError, ConfigError, CatalogError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0
