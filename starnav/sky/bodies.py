"""The Sun, the Moon and the planets as the probe's cameras see them.

For a sample (its epoch and pose) each body gets, from :mod:`starnav.sky.ephemeris`:

* its **apparent direction** from the probe: light-time corrected (seen where it was
  ``d/c`` ago), then, with ``--aberration`` and a velocity, the same relativistic
  aberration as the stars (:func:`starnav.geometry.frames.aberrate`);
* its **apparent magnitude** from its distances to the Sun (r) and the probe (delta) and the
  phase angle (Sun-body-probe): Mallama & Hilton 2018 (the Astronomical Almanac's
  formulae, as ``skyfield.magnitudelib`` implements them) for the planets, Allen's
  ``V = 0.21 + 5 log10(r delta) + 0.026 a + 4e-9 a^4`` for the Moon, ``V = -26.74 + 5 log10(delta)``
  for the Sun (delta in au).  **Fallback** outside a formula's validity: the magnitude at the
  nearest valid phase angle, dimmed by ``FALLBACK_MAG_PER_DEG`` per degree beyond the upper
  limit (Saturn beyond 6.5 deg: the ring formula at 6.5 deg plus the globe-alone phase curve's
  change; ring tilt beyond 27 deg: taken at 27 deg; Neptune before 2000: the post-2000 phase
  term).  Never NaN.
* its **angular radius** ``asin(R / delta)`` (IAU mean radii; Saturn without its rings).  A body
  whose radius is at least ``RESOLVED_RADIUS_PX`` px (a disc of at least a pixel across) is a
  *resolved* disc: a Lambert sphere lit from ``to_sun`` (:mod:`starnav.sky.phase`; its total is the
  magnitude's flux, which holds the phase), blurred by the camera's PSF.  Smaller ones are point
  sources with the stars' PSF at their centre of light, over a stamp grown with their flux
  (:mod:`starnav.render.bodies`).
* **the Sun** is a resolved disc always saturated at any distance inside the planets' orbits,
  plus a **glare** halo: a fraction ``SUN_GLARE_FRACTION`` of its signal spread as
  ``S(theta) = eta F rho / (2 pi theta^3)`` per steradian beyond the limb (``rho`` its angular radius,
  ``theta`` the angle from its centre; the far wing of a diffraction/scatter PSF, which
  integrates to ``eta F``), drawn over the whole image whenever it reaches 1e-6 of full scale,
  also from a Sun just outside the field.  A camera whose boresight lies within
  ``--sun-exclusion`` degrees of the Sun's limb is flagged ``sun_in_view`` in the labels; only
  flagged cameras get glare (beyond the exclusion angle the baffle is taken to reject the Sun).

Pure numpy (no bpy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from starnav.geometry.frames import UNITS_KM, CameraModel, aberrate, radec_to_equatorial

AU_KM = 149597870.7
PLANETS = ("mercury", "venus", "earth", "mars", "jupiter", "saturn", "uranus", "neptune")
BODY_SETS: dict[str, tuple[str, ...]] = {"none": (), "planets": PLANETS, "all": ("sun", "moon") + PLANETS}
"""``--bodies``: none, the eight planets, or the planets with the Sun and the Moon."""

RADIUS_KM = {"sun": 695700.0, "moon": 1737.4, "mercury": 2439.7, "venus": 6051.8, "earth": 6371.0, "mars": 3389.5,
             "jupiter": 69911.0, "saturn": 58232.0, "uranus": 25362.0, "neptune": 24622.0}
"""Mean radii (IAU WG on Cartographic Coordinates 2015)."""
BV = {"sun": 0.65, "moon": 0.92, "mercury": 0.93, "venus": 0.82, "earth": 0.20, "mars": 1.43, "jupiter": 0.87,
      "saturn": 1.09, "uranus": 0.56, "neptune": 0.41}
"""B-V colours for the renders' tint (Mallama 2017; the Sun's 0.65)."""

SUN_V_1AU = -26.74
MOON_V_1 = 0.21
FALLBACK_MAG_PER_DEG = 0.05
"""Dimming per degree of phase angle beyond a formula's upper validity limit (the fallback)."""
PHASE_VALIDITY_DEG = {"moon": (0.0, 150.0), "mercury": (2.0, 170.0), "venus": (0.0, 179.0), "earth": (0.0, 170.0),
                      "mars": (0.0, 120.0), "jupiter": (0.0, 130.0), "saturn": (0.0, 150.0), "uranus": (0.0, 154.0),
                      "neptune": (0.0, 133.0), "sun": (0.0, 180.0)}
"""Phase-angle range in which each magnitude formula is used as published (Mallama & Hilton 2018, Allen for the Moon)."""
RESOLVED_RADIUS_PX = 0.5
"""A body of at least this angular radius in pixels (a disc at least a pixel across) is drawn as a disc."""
SUN_GLARE_FRACTION = 1e-4
"""Fraction of the Sun's signal spread as the glare halo (a well-baffled camera's scatter, order of magnitude)."""
DEFAULT_SUN_EXCLUSION_DEG = 45.0
"""Default ``--sun-exclusion``: a camera whose boresight is within this angle of the Sun's limb is flagged."""

_SATURN_POLE_RADEC = (40.589, 83.537)
_URANUS_POLE_RADEC = (257.311, -15.175)


def body_names(bodies: str) -> tuple[str, ...]:
    """The bodies a ``--bodies`` value draws."""
    return BODY_SETS[bodies]


def _pole(radec: tuple[float, float], frame: str) -> np.ndarray:
    from starnav.sky.ephemeris import world_matrix

    eq = radec_to_equatorial(np.radians(radec[0]), np.radians(radec[1]))
    return world_matrix(frame) @ eq


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    norm = float(np.linalg.norm(a)) * float(np.linalg.norm(b))
    if norm == 0.0:
        return 0.0
    c = float(a @ b) / norm
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _sub_lats(pole: np.ndarray, sun_to_body: np.ndarray, probe_to_body: np.ndarray) -> tuple[float, float]:
    """Planetocentric sub-solar and sub-observer latitudes (deg), skyfield's convention."""
    return _angle_deg(pole, sun_to_body) - 90.0, _angle_deg(pole, probe_to_body) - 90.0


def _saturn_rings(ph: float, sun_lat: float, obs_lat: float) -> float:
    product = sun_lat * obs_lat
    lat = math.sqrt(product) if product >= 0 else 0.0
    lat = min(lat, 27.0)  # fallback: ring tilt beyond the formula's 27 deg taken at 27 deg
    s = math.sin(math.radians(lat))

    def eq10(a: float) -> float:
        return -8.914 - 1.825 * s + 0.026 * a - 0.378 * s * math.exp(-2.25 * a)

    def eq12(a: float) -> float:
        return -8.94 + 2.446e-4 * a + 2.672e-4 * a**2 - 1.506e-6 * a**3 + 4.767e-9 * a**4

    if ph <= 6.5:
        return eq10(ph)
    return eq10(6.5) + eq12(ph) - eq12(6.5)  # fallback: the globe-alone phase curve beyond 6.5 deg


def unit_magnitude(body: str, ph: float, year: float = 2030.0, sun_lat: float = 0.0, obs_lat: float = 0.0) -> float:
    """The magnitude at r = delta = 1 au and phase angle ``ph`` (deg), within the formula's validity (no fallback)."""
    if body == "sun":
        return SUN_V_1AU
    if body == "moon":
        return MOON_V_1 + 0.026 * ph + 4.0e-9 * ph**4
    if body == "mercury":
        return -0.613 + (6.3280e-02 * ph - 1.6336e-03 * ph**2 + 3.3644e-05 * ph**3 - 3.4265e-07 * ph**4
                         + 1.6893e-09 * ph**5 - 3.0334e-12 * ph**6)
    if body == "venus":
        if ph < 163.7:
            return -4.384 + (((8.938e-09 * ph - 2.814e-06) * ph + 3.687e-04) * ph - 1.044e-03) * ph
        return 236.05828 + (8.39034e-03 * ph - 2.81914) * ph
    if body == "earth":
        return -3.99 - 1.060e-03 * ph + 2.054e-04 * ph**2
    if body == "mars":
        if ph <= 50.0:
            return -1.601 + 2.267e-02 * ph - 1.302e-04 * ph**2
        return -0.367 - 0.02573 * ph + 0.0003445 * ph**2
    if body == "jupiter":
        if ph <= 12.0:
            return -9.395 + (6.16e-04 * ph - 3.7e-04) * ph
        p = ph / 180.0
        return -9.428 - 2.5 * math.log10(((((-1.876 * p + 2.809) * p - 0.062) * p - 0.363) * p - 1.507) * p + 1.0)
    if body == "saturn":
        return _saturn_rings(ph, sun_lat, obs_lat)
    if body == "uranus":
        m = -7.110 - 0.00084 * (abs(sun_lat) + abs(obs_lat)) / 2.0
        return m + ((1.045e-4 * ph + 6.587e-3) * ph if ph > 3.1 else 0.0)
    if body == "neptune":
        m = min(max(-6.89 - 0.0054 * (year - 1980.0), -7.00), -6.89)
        return m + (7.944e-3 * ph + 9.617e-5 * ph**2 if ph > 1.9 else 0.0)  # before 2000: the same term (fallback)
    raise KeyError(body)


def magnitude(body: str, r_au: float, delta_au: float, ph: float, year: float = 2030.0,
              sun_lat: float = 0.0, obs_lat: float = 0.0) -> float:
    """Apparent V magnitude of a body (the module's formulae and fallbacks); always finite."""
    r_au = max(r_au, 1e-9)
    delta_au = max(delta_au, 1e-9)
    if body == "sun":
        return SUN_V_1AU + 5.0 * math.log10(delta_au)
    lo, hi = PHASE_VALIDITY_DEG[body]
    a = min(max(ph, lo), hi)
    m = unit_magnitude(body, a, year, sun_lat, obs_lat) + 5.0 * math.log10(r_au * delta_au)
    if ph > hi:
        m += FALLBACK_MAG_PER_DEG * (ph - hi)
    return float(m)


@dataclass(frozen=True)
class BodyView:
    """The bodies of one sample as its cameras see them (world frame)."""

    names: tuple[str, ...]
    unit: np.ndarray
    """(n, 3) apparent unit directions (light time, and aberration when on)."""
    distance: np.ndarray
    """(n,) light-time distances in 1e6 km."""
    angular_radius: np.ndarray
    """(n,) in radians."""
    mag: np.ndarray
    phase_deg: np.ndarray
    flux: np.ndarray
    """(n,) total linear signal ``10 ** (-0.4 (mag - zero_point_mag))``."""
    rgb: np.ndarray
    """(n, 3) linear colour at unit luminance."""
    to_sun: np.ndarray | None = None
    """(n, 3) unit vectors from each body (where it was when its light left) to the Sun: the phase's direction."""

    def index(self, name: str) -> int:
        """Position of body ``name`` (ValueError when it is not drawn)."""
        return self.names.index(name)


def body_view(config: Any, pose: Any, names: tuple[str, ...] | None = None, aberration: bool | None = None) -> BodyView:
    """The bodies of ``config.bodies`` (or ``names``) seen from ``pose`` at its epoch (``pose.epoch_tdb``)."""
    from catalogs.colour import bv_to_linear_rgb
    from starnav.sky.ephemeris import apparent_body_vectors, julian_year, load_ephemeris, parse_epoch

    names = body_names(config.bodies) if names is None else tuple(names)
    eph = load_ephemeris()
    jd = parse_epoch(pose.epoch_tdb, "epoch_tdb")
    eph.check(jd, "epoch_tdb")
    vec, helio, _ = apparent_body_vectors(eph, names, jd, pose.position, config.frame)
    dist = np.linalg.norm(vec, axis=1)
    unit = vec / np.maximum(dist, 1e-300)[:, None]
    on = config.aberration if aberration is None else aberration
    if on and pose.velocity is not None:
        unit = aberrate(unit, pose.velocity_kms)
    year = julian_year(jd)
    mags, phases = [], []
    for k, name in enumerate(names):
        r_au = float(np.linalg.norm(helio[k])) * UNITS_KM / AU_KM
        d_au = float(dist[k]) * UNITS_KM / AU_KM
        ph = _angle_deg(helio[k], vec[k]) if name != "sun" else 0.0
        sun_lat = obs_lat = 0.0
        if name in ("saturn", "uranus"):
            pole = _pole(_SATURN_POLE_RADEC if name == "saturn" else _URANUS_POLE_RADEC, config.frame)
            sun_lat, obs_lat = _sub_lats(pole, helio[k], vec[k])
        mags.append(magnitude(name, r_au, d_au, ph, year, sun_lat, obs_lat))
        phases.append(ph)
    radius = np.array([math.asin(min(1.0, RADIUS_KM[n] / max(float(d) * UNITS_KM, 1e-9))) for n, d in zip(names, dist)])
    mag = np.array(mags, dtype=np.float64)
    rgb = np.asarray(bv_to_linear_rgb(np.array([BV[n] for n in names], dtype=np.float64)), dtype=np.float64).reshape(-1, 3)
    return BodyView(names=names, unit=unit.reshape(-1, 3), distance=dist, angular_radius=radius, mag=mag,
                    phase_deg=np.array(phases), flux=10.0 ** (-0.4 * (mag - config.zero_point_mag)), rgb=rgb,
                    to_sun=-helio.reshape(-1, 3) / np.maximum(np.linalg.norm(helio.reshape(-1, 3), axis=1), 1e-300)[:, None])


def sun_in_view(config: Any, pose: Any, cameras: tuple[CameraModel, ...]) -> list[bool]:
    """Per camera: is its boresight within ``config.sun_exclusion_deg`` of the Sun's limb?"""
    view = body_view(config, pose, ("sun",))
    sun = view.unit[0]
    limb = math.degrees(float(view.angular_radius[0]))
    out = []
    for cam in cameras:
        fwd = cam.axes(pose.attitude)[2]
        out.append(_angle_deg(fwd, sun) - limb < config.sun_exclusion_deg)
    return out


# ---------------------------------------------------------------------------------------------------
# Rendering helpers (the reference renderer's): discs as dense point clouds, the Sun's glare.


def epoch_bounds(config: Any) -> tuple[float, float] | None:
    """(start, end) Julian dates (TDB) of the configuration's epochs (equal for a fixed --epoch), or None."""
    from starnav.sky.ephemeris import parse_epoch

    if config.epoch is not None:
        jd = parse_epoch(config.epoch, "--epoch")
        return jd, jd
    if config.epoch_range is not None:
        parts = str(config.epoch_range).split("/")
        if len(parts) != 2:
            from starnav.errors import ConfigError

            raise ConfigError(f"--epoch-range: {config.epoch_range!r} is not START END (two ISO 8601 dates)")
        return parse_epoch(parts[0], "--epoch-range"), parse_epoch(parts[1], "--epoch-range")
    return None


def manifest_entry(config: Any) -> dict[str, Any] | None:
    """What a shard manifest records of the solar system: kernel, bodies, epochs (None without them)."""
    if config.bodies == "none" and config.epoch is None and config.epoch_range is None:
        return None
    from importlib.metadata import PackageNotFoundError, version

    from starnav.sky.ephemeris import load_ephemeris

    eph = load_ephemeris()
    try:
        data_version = version("skyfield-data")
    except PackageNotFoundError:  # pragma: no cover - the kernel was found, so the package is there
        data_version = None
    return {"ephemeris": "JPL DE421", "kernel": eph.path.name, "skyfield_data": data_version,
            "kernel_span_tdb": list(eph.span()), "bodies": list(body_names(config.bodies)),
            "epoch_tdb": config.epoch, "epoch_range_tdb": config.epoch_range.split("/") if config.epoch_range else None,
            "sun_exclusion_deg": config.sun_exclusion_deg, "glare_fraction": SUN_GLARE_FRACTION,
            "resolved_radius_px": RESOLVED_RADIUS_PX}


@dataclass(frozen=True)
class BodyBeacons:
    """The bodies as beacons for the Cramer-Rao bound of one pose (``starnav observe``)."""

    names: tuple[str, ...]
    vectors: np.ndarray
    """(n, 3) light-time vectors from the probe in 1e6 km (before aberration)."""
    masks: list[np.ndarray]
    """Per camera: which bodies are measured there (in the image, not the Sun, not fainter than --mag-limit, camera not blinded)."""
    blinded: list[bool]
    """Per camera: sun_in_view (its stars and bodies are not measured)."""

    def directions(self, dp: np.ndarray, velocity_kms: np.ndarray | None) -> np.ndarray:
        """Apparent directions from a probe displaced by ``dp`` (1e6 km), aberrated by ``velocity_kms``."""
        v = self.vectors - dp[None, :]
        u = v / np.linalg.norm(v, axis=1, keepdims=True)
        return aberrate(u, velocity_kms) if velocity_kms is not None else u

    def seen(self, cameras: tuple[CameraModel, ...]) -> list[str]:
        """'camera:body' of every measured body."""
        return [f"{cam.name}:{self.names[k]}" for cam, m in zip(cameras, self.masks) for k in np.flatnonzero(m)]


def beacons(config: Any, pose: Any, cameras: tuple[CameraModel, ...], velocity_kms: np.ndarray | None) -> BodyBeacons:
    """The measurable bodies of a pose, per camera, for the bound (the Sun is never a beacon: it is a saturated disc)."""
    view = body_view(config, pose, aberration=False)
    vectors = view.unit * view.distance[:, None]
    blinded = sun_in_view(config, pose, cameras) if "sun" in view.names else [False] * len(cameras)
    b = BodyBeacons(names=view.names, vectors=vectors, masks=[], blinded=blinded)
    dirs = b.directions(np.zeros(3), velocity_kms)
    usable = np.array([n != "sun" for n in view.names]) & (view.mag <= config.mag_limit)
    for cam, off in zip(cameras, blinded):
        inside = cam.project(dirs, pose.attitude)[2]
        b.masks.append(inside & usable & (not off))
    return b


# ---------------------------------------------------------------------------------------------------
# For the pose solver (starnav/solve/solver.py): the bodies from a trial position, with no pose or attitude.


@dataclass(frozen=True)
class _ProbeAt:
    """The few fields of a pose that :func:`body_view` reads (a trial position of the solver)."""

    position: np.ndarray
    epoch_tdb: str
    velocity: None = None


def body_view_at(config: Any, epoch_tdb: str, position: np.ndarray, names: tuple[str, ...] | None = None) -> BodyView:
    """The bodies of ``config.bodies`` (or ``names``) from a probe at world ``position`` (1e6 km), unaberrated."""
    return body_view(config, _ProbeAt(np.asarray(position, dtype=np.float64), epoch_tdb), names, aberration=False)


def heliocentric_positions(config: Any, epoch_tdb: str, names: tuple[str, ...]) -> np.ndarray:
    """(n, 3) world positions (1e6 km) of the bodies relative to the Sun, seen from the Sun (its light time)."""
    view = body_view_at(config, epoch_tdb, np.zeros(3), names)
    return view.unit * view.distance[:, None]


# ---------------------------------------------------------------------------------------------------
# For the Blender engines (blender_gen/scene.py): which bodies a camera draws and how, computed here so
# that the Blender side only places objects.  The classification is render_bodies' own.


