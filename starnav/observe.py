"""What a star camera can tell: pixel motion per unit of pose and the Cramer-Rao bound.

For a configuration and sampled poses, the Jacobian of every visible star's pixel
position (both cameras) with respect to (x, z, yaw) is taken by central
differences of :func:`starnav.frames.project` (the renderers' own geometry).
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

from starnav.config import ConfigError, GenConfig
from starnav.frames import CAMERAS, UNITS_KM, project
from starnav.poses import Pose, sample_pose
from starnav.sky import Sky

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


def pose_observability(sky: Sky, pose: Pose, config: GenConfig, sigma_px: float) -> PoseObservability:
    """Visible stars, mean pixel motion and the Cramer-Rao bound for one pose."""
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


FIGURES = ("stars_per_camera", "px_per_mkm_x", "px_per_mkm_z", "px_per_deg_yaw", "crb_x_km", "crb_z_km", "crb_yaw_arcsec")


def observability(sky: Sky, config: GenConfig, sigma_px: float = 0.05, poses: int = 200) -> dict[str, Any]:
    """Means over ``poses`` sampled poses of every figure in FIGURES, with the configuration."""
    rows = [pose_observability(sky, sample_pose(config.seed, i, config.sampler, config.position_range), config, sigma_px)
            for i in range(poses)]
    result: dict[str, Any] = {k: float(np.mean([getattr(r, k) for r in rows])) for k in FIGURES}
    result.update(
        sigma_px=sigma_px, poses=poses, stars=len(sky), catalog=sky.catalog_name,
        distance_model=config.distance_model, radius=config.radius if config.distance_model == "sphere" else None,
        config=config.identity(),
    )
    return result


def format_table(result: dict[str, Any]) -> str:
    """A short human-readable table of an observability result."""
    model = f"sphere of radius {result['radius']:g} x 1e6 km" if result["distance_model"] == "sphere" else "Hipparcos distances"
    c = result["config"]
    lines = [
        f"star distance model: {model}; {c['resolution']} px, FOV {c['fov_deg']:g} deg, mag <= {c['mag_limit']:g}, "
        f"{result['stars']} stars; means over {result['poses']} poses; centroid noise {result['sigma_px']:g} px",
        f"  visible stars per camera        {result['stars_per_camera']:12.1f}",
        f"  pixel motion per 1e6 km of x    {result['px_per_mkm_x']:12.4g} px",
        f"  pixel motion per 1e6 km of z    {result['px_per_mkm_z']:12.4g} px",
        f"  pixel motion per degree of yaw  {result['px_per_deg_yaw']:12.4g} px",
        f"  Cramer-Rao bound on x           {result['crb_x_km']:12.4g} km",
        f"  Cramer-Rao bound on z           {result['crb_z_km']:12.4g} km",
        f"  Cramer-Rao bound on yaw         {result['crb_yaw_arcsec']:12.4g} arcsec",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None, prog: str = "starnav observe") -> int:
    """Command line: the generator's options plus --sigma, --poses, --json."""
    from catalogs import CatalogError
    from starnav.config import resolve
    from starnav.generate import UsageError, build_parser
    from starnav.sky import load_sky

    parser = build_parser(prog)
    parser.description = "Observability of the probe pose from star images: pixel motion and the Cramer-Rao bound."
    parser.add_argument("--sigma", type=float, default=0.05, help="centroid noise per coordinate in px (default 0.05)")
    parser.add_argument("--poses", type=int, default=200, help="poses to average over (default 200)")
    parser.add_argument("--json", dest="json_path", default=None, help="also write the figures to this JSON file")
    try:
        args = vars(parser.parse_args(list(sys.argv[1:] if argv is None else argv)))
        sigma, poses, json_path = args.pop("sigma"), args.pop("poses"), args.pop("json_path")
        if not (math.isfinite(sigma) and sigma > 0):
            raise ConfigError(f"--sigma must be a positive number of px, got {sigma}")
        if poses <= 0:
            raise ConfigError(f"--poses must be positive, got {poses}")
        config = resolve(args)
        result = observability(load_sky(config), config, sigma, poses)
        print(format_table(result))
        if json_path:
            try:
                Path(json_path).write_text(json.dumps(result, indent=2) + "\n")
            except OSError as exc:
                raise ConfigError(f"--json {json_path}: cannot write ({exc.strerror})") from exc
    except (UsageError, ConfigError, CatalogError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0
