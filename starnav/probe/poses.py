"""Probe poses drawn from an RNG keyed by (dataset seed, global index).

Any split of indices into shards therefore yields the same samples.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from starnav.geometry.frames import (
    OBLIQUITY_J2000_DEG,
    label_to_world,
    matrix_to_quaternion,
    quaternion_to_matrix,
    star_unit_vectors,
    yaw_rotation,
)

POSE_STREAM = 0x5354524E  # "STRN": keeps pose draws apart from any other use of the seed
ATTITUDE_STREAM = 0x41545444  # "ATTD": attitude draws beyond yaw, apart from the seed's pose draws
VELOCITY_STREAM = 0x56454C4F  # "VELO"
Y_STREAM = 0x59524E47  # "YRNG": y draws of the uniform sampler with --y-range
EPOCH_STREAM = 0x45504F43  # "EPOC": epoch draws of --epoch-range
GM_SUN_KM3_S2 = 1.32712440018e11
"""Heliocentric gravitational constant (km^3 s^-2, IAU 2015 nominal)."""
ORBITAL_SCATTER_KMS = 1.0
"""Per-axis standard deviation of the random part added to the circular velocity (--velocity orbital)."""
ATTITUDES = ("yaw", "uniform", "cone:RA,DEC,DEG")
VELOCITIES = ("none", "orbital", "uniform:KMS")


@dataclass(frozen=True)
class Pose:
    """One sample's label: position (x, z, y) in 1e6 km (seed's Y-up naming) and yaw in degrees."""

    index: int
    x: float
    z: float
    y: float
    yaw_deg: float
    quat: tuple[float, float, float, float] | None = None
    """Body-to-world unit quaternion (w, x, y, z) for attitudes beyond yaw (then ``yaw_deg`` is NaN)."""
    velocity: tuple[float, float, float] | None = None
    """The probe's velocity in km/s, world frame (None: at rest, no aberration)."""
    epoch_tdb: str | None = None
    """The sample's time, ISO 8601 TDB to the microsecond (--epoch / --epoch-range; None: timeless)."""

    @property
    def theta(self) -> float:
        """The seed's rotation label: quaternion component sin(yaw / 2)."""
        return math.sin(math.radians(self.yaw_deg) / 2.0)

    @property
    def position(self) -> np.ndarray:
        """World position (X, Y, Z) in 1e6 km."""
        return label_to_world(self.x, self.z, self.y)

    @property
    def yaw_only(self) -> bool:
        """True when the attitude is a yaw about the world Z axis (the seed's)."""
        return self.quat is None

    @property
    def attitude(self) -> np.ndarray:
        """Body-to-world rotation matrix."""
        return yaw_rotation(self.yaw_deg) if self.quat is None else quaternion_to_matrix(np.array(self.quat))

    @property
    def quaternion(self) -> np.ndarray:
        """Body-to-world unit quaternion (w, x, y, z), w >= 0."""
        return matrix_to_quaternion(self.attitude) if self.quat is None else np.array(self.quat)

    @property
    def velocity_kms(self) -> np.ndarray | None:
        """Velocity as an array (km/s, world), or None."""
        return None if self.velocity is None else np.array(self.velocity, dtype=np.float64)


def rng_for(seed: int, index: int) -> np.random.Generator:
    """The generator that draws sample ``index`` of the dataset with ``seed``."""
    return np.random.default_rng([POSE_STREAM, int(seed), int(index)])


def sample_pose(seed: int, index: int, sampler: str = "uniform", position_range: float = 100.0, attitude: str = "yaw",
                velocity: str = "none", y_range: float = 0.0, frame: str = "ecliptic") -> Pose:
    """Draw the pose of sample ``index``.

    ``uniform``: x, z uniform in [-R, R], y = 0 (uniform in [-y_range, y_range] with a
    y range), yaw uniform in [0, 360).
    ``seed``: the seed code's Unity sampling: a random unit vector times U(0.1, R)
    gives x and z, then y = U(-0.1, 0.1); yaw is an integer degree in 0..179.
    ``attitude``: ``yaw`` (the above), ``uniform`` (uniform on SO(3)), or
    ``cone:RA,DEC,DEG`` (body +b3 within DEG of the direction RA, Dec in degrees, ICRS,
    uniform roll).  ``velocity``: ``none``, ``orbital`` (the circular heliocentric
    velocity at the position, prograde in the ecliptic plane, plus N(0, 1 km/s) per
    axis) or ``uniform:KMS`` (that speed in a uniformly random direction).  Draws
    beyond the seed's come from their own streams, so the seed's and the default
    preset's poses do not change.
    """
    pose = _base_pose(seed, index, sampler, position_range)
    if y_range and sampler == "uniform":
        y = float(np.random.default_rng([Y_STREAM, int(seed), int(index)]).uniform(-y_range, y_range))
        pose = dataclasses.replace(pose, y=y)
    if attitude != "yaw":
        q = draw_attitude(np.random.default_rng([ATTITUDE_STREAM, int(seed), int(index)]), attitude, frame)
        pose = dataclasses.replace(pose, yaw_deg=math.nan, quat=tuple(float(v) for v in q))
    if velocity != "none":
        v = draw_velocity(np.random.default_rng([VELOCITY_STREAM, int(seed), int(index)]), velocity, pose.position, frame)
        pose = dataclasses.replace(pose, velocity=tuple(float(c) for c in v))
    return pose


def parse_cone(spec: str) -> tuple[float, float, float]:
    """(RA, Dec, half-angle) in degrees from 'cone:RA,DEC,DEG'; ValueError when malformed."""
    parts = spec.split(":", 1)[1].split(",") if spec.startswith("cone:") else []
    if len(parts) != 3:
        raise ValueError(f"attitude {spec!r} is not cone:RA,DEC,DEG")
    ra, dec, half = (float(p) for p in parts)
    if not (0.0 <= ra < 360.0 and -90.0 <= dec <= 90.0 and 0.0 < half <= 180.0):
        raise ValueError(f"attitude {spec!r}: RA in [0, 360), Dec in [-90, 90], DEG in (0, 180] needed")
    return ra, dec, half


def parse_speed(spec: str) -> float:
    """The speed in km/s of 'uniform:KMS'; ValueError when malformed or not in (0, c)."""
    if not spec.startswith("uniform:"):
        raise ValueError(f"velocity {spec!r} is not none, orbital or uniform:KMS")
    v = float(spec.split(":", 1)[1])
    if not (math.isfinite(v) and 0.0 < v < 299792.458):
        raise ValueError(f"velocity {spec!r}: the speed must be in (0, c) km/s")
    return v


def draw_attitude(rng: np.random.Generator, attitude: str, frame: str = "ecliptic") -> np.ndarray:
    """A body-to-world unit quaternion (w >= 0) drawn as ``attitude`` says (uniform or cone)."""
    if attitude == "uniform":
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        return q if q[0] >= 0 else -q
    ra, dec, half = parse_cone(attitude)
    centre = star_unit_vectors(np.radians([ra]), np.radians([dec]), frame)[0]
    cos_t = rng.uniform(math.cos(math.radians(half)), 1.0)  # uniform over the cap
    phi, roll = rng.uniform(0.0, 2 * math.pi, size=2)
    a = np.cross(centre, [1.0, 0.0, 0.0] if abs(centre[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(centre, a)
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    b3 = cos_t * centre + sin_t * (math.cos(phi) * a + math.sin(phi) * b)
    e1 = np.cross(b3, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(b3, e1)
    b1 = math.cos(roll) * e1 + math.sin(roll) * e2
    m = np.stack([b1, np.cross(b3, b1), b3], axis=1)
    return matrix_to_quaternion(m)


def ecliptic_pole(frame: str) -> np.ndarray:
    """The north ecliptic pole in the world frame."""
    if frame == "ecliptic":
        return np.array([0.0, 0.0, 1.0])
    e = math.radians(OBLIQUITY_J2000_DEG)
    return np.array([0.0, -math.sin(e), math.cos(e)])


def draw_velocity(rng: np.random.Generator, velocity: str, position: np.ndarray, frame: str = "ecliptic") -> np.ndarray:
    """A velocity in km/s (world frame) drawn as ``velocity`` says (orbital or uniform:KMS)."""
    if velocity == "orbital":
        r_km = float(np.linalg.norm(position)) * 1.0e6
        pole = ecliptic_pole(frame)
        along = np.cross(pole, position)
        norm = np.linalg.norm(along)
        circular = (along / norm) * math.sqrt(GM_SUN_KM3_S2 / r_km) if norm > 0 and r_km > 0 else np.zeros(3)
        return circular + rng.normal(0.0, ORBITAL_SCATTER_KMS, size=3)
    speed = parse_speed(velocity)
    d = rng.normal(size=3)
    return speed * d / np.linalg.norm(d)


def _base_pose(seed: int, index: int, sampler: str, position_range: float) -> Pose:
    """The seed's and the default preset's draws (position and yaw), unchanged since version 0.1."""
    rng = rng_for(seed, index)
    if sampler == "uniform":
        x, z = rng.uniform(-position_range, position_range, size=2)
        return Pose(index=index, x=float(x), z=float(z), y=0.0, yaw_deg=float(rng.uniform(0.0, 360.0)))
    if sampler == "seed":
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        r = rng.uniform(0.1, position_range)
        x, z = v[0] * r, v[2] * r
        y = rng.uniform(-0.1, 0.1)
        yaw = int(rng.integers(0, 180))
        return Pose(index=index, x=float(x), z=float(z), y=float(y), yaw_deg=float(yaw))
    raise ValueError(f"unknown sampler {sampler!r}")


def pose_of(config, index: int) -> Pose:
    """The pose of sample ``index`` under a generation config (:class:`starnav.config.GenConfig`)."""
    pose = sample_pose(config.seed, index, config.sampler, config.position_range, config.attitude, config.velocity,
                       config.y_range, config.frame)
    if config.epoch is not None or config.epoch_range is not None:
        pose = dataclasses.replace(pose, epoch_tdb=draw_epoch(config, index))
    return pose


def draw_epoch(config, index: int) -> str:
    """The epoch of sample ``index`` (ISO 8601, TDB, microseconds): --epoch, or uniform over --epoch-range."""
    from starnav.sky.bodies import epoch_bounds
    from starnav.sky.ephemeris import format_epoch

    start, end = epoch_bounds(config)
    u = float(np.random.default_rng([EPOCH_STREAM, int(config.seed), int(index)]).uniform()) if end > start else 0.0
    return format_epoch(start + u * (end - start))


def position_bounds(sampler: str, position_range: float, y_range: float = 0.0) -> dict[str, tuple[float, float]]:
    """The range each label column can take under a sampler (for data checks)."""
    if sampler == "uniform":
        return {"x": (-position_range, position_range), "z": (-position_range, position_range), "y": (-y_range, y_range),
                "yaw_deg": (0.0, 360.0)}
    if sampler == "seed":
        return {"x": (-position_range, position_range), "z": (-position_range, position_range), "y": (-0.1, 0.1), "yaw_deg": (0.0, 179.0)}
    raise ValueError(f"unknown sampler {sampler!r}")
