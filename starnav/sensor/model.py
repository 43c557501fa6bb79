"""Sensor realism: photometry in physical units, detector noise, optics, motion smear and defects.

One implementation for every engine: :func:`apply_sensor` takes the *linear* luminance
image a renderer produced (the reference renderer's float planes, or Blender's linear
EXR), in the renderers' unit where a star of magnitude ``zero_point_mag`` deposits a
total signal of 1.0, and returns the frame a real camera would read out, in ADU.

Photometry.  A star of magnitude m delivers ``F0 * band * 10^(-0.4 m)`` photons per s
per cm^2 at the entrance pupil, with ``F0 = zero_point_photons`` photons s^-1 cm^-2 A^-1
for m = 0 and ``band`` the pass band in Angstrom.  Default: F0 = 1000, band = 880 A,
i.e. 8.8e5 photons s^-1 cm^-2 for V = 0 over the Johnson V band (Bessell, Castelli &
Plez 1998, A&A 333, 231, Table A2: f_lambda(V=0) = 3.63e-9 erg cm^-2 s^-1 A^-1 at 5500 A,
i.e. 1005 photons s^-1 cm^-2 A^-1).  Photo-electrons per unit of linear signal::

    e_per_unit = F0 * band * 10^(-0.4 zero_point_mag) * pi (D/2)^2 * transmission * QE * t

Catalogue magnitudes (Hipparcos Hp) are taken as V; a wider band at the same
photon density per Angstrom (a flat spectrum) is the stated approximation.

Detector (Janesick, *Photon Transfer*, SPIE 2007, ch. 2-5, for the model's terms):
signal x vignetting + stray light, times PRNU (1 + prnu N(0,1), a fixed map); plus
dark current (``dark_e_s`` x (1 + dsnu N(0,1)), a fixed map, with a fixed hot-pixel map
at ``hot_dark_e_s``); Poisson shot noise of the sum; cosmic-ray tracks; full well with
blooming along columns; Gaussian read noise; gain (e-/ADU), bias and fixed per-column
offsets; dead pixels and columns (no photo-response); rounding and clipping to
``bits``.  Fixed-pattern maps depend on (dataset seed, camera) only; the per-frame
noise on (dataset seed, index, camera): a sample renders the same on any machine or shard.

Approximations (each with a test in tests/test_sensor.py or tests/test_sensor_speed_equivalence.py):

* Shot noise of the background (dark current, stray light) and read noise are one
  Gaussian of their summed variance, one draw per pixel (the dark-frame mean and
  variance match theory within 3%).
* The scene's shot noise joins that Gaussian (same mean and variance) where this drops a
  skewness of at most SKEW_MAX = 1/sqrt(50), that of a Poisson of mean 50: the rounded
  Gaussian's CDF is then within 0.0094 of the exact pixel's.  Elsewhere it is an exact
  Poisson count; a sensor with read^2 >= 7.41 e^2 (both built-in ones) never needs one.
* The standard normal draw on frames of >= 65,536 pixels: 16 random bits a pixel pick
  one of 65,536 equal-probability bins, whose mean is the value (within 0.0034 sigma of
  an exact draw at 3 sigma); the two outer bins (|z| > 4.17) are drawn exactly.
Everything else (stray light as separable x and y terms, the sparse convolution, the
cached maps) is the same arithmetic as before, equal up to float32 rounding.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import statistics
import threading
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from starnav import jit
from starnav.sensor import kernels
from starnav.errors import ConfigError

SENSOR_STREAM = 0x53454E53  # "SENS": per-frame noise, keyed (seed, index, camera)
PATTERN_STREAM = 0x46504E53  # "FPNS": fixed-pattern maps, keyed (seed, camera)
RANDOM_STREAM = 0x52414E44  # "RAND": domain-randomisation draws, keyed (seed, index)
MISSING_STREAM = 0x4D495353  # "MISS": which catalogue stars the sensor never sees, keyed (seed)

PSFS = ("none", "gaussian", "airy", "defocus")
VIGNETTING = ("none", "cos4", "poly")
AIRY_FIRST_ZERO = 3.8317059702075125
"""First zero of the Bessel function J1: the Airy disc's first dark ring is at x = 3.8317."""
MIP_ELECTRONS_PER_UM = 80.0
"""Electron-hole pairs a minimum-ionising particle frees per um of silicon (PDG, Passage of particles through matter)."""


@dataclass(frozen=True)
class Sensor:
    """A camera's sensor and optics.  ``ideal`` (the paper's) means no sensor model at all."""

    name: str = "custom"
    description: str = ""
    source: str = ""
    ideal: bool = False
    # photometry
    exposure_s: float = 0.1
    aperture_mm: float = 25.0
    transmission: float = 0.8
    qe: float = 0.6
    zero_point_photons: float = 1000.0
    band_A: float = 880.0
    pixel_um: float = 10.0
    # detector
    gain_e_per_adu: float = 1.0
    bits: int = 12
    bias_adu: float = 100.0
    read_noise_e: float = 5.0
    dark_e_s: float = 10.0
    dsnu: float = 0.0
    prnu: float = 0.0
    column_offset_adu: float = 0.0
    hot_fraction: float = 0.0
    hot_dark_e_s: float = 2000.0
    full_well_e: float = 20000.0
    blooming: bool = True
    # optics
    psf: str = "none"
    psf_sigma_px: float = 0.0
    airy_radius_px: float = 1.5
    defocus_radius_px: float = 1.5
    vignetting: str = "none"
    vignetting_poly: tuple[float, ...] = ()
    stray_gradient_e_s: float = 0.0
    stray_glow_e_s: float = 0.0
    stray_glow_scale: float = 0.3
    # motion over the exposure: rate about the camera axes (image right, image down, boresight) in deg/s
    rate_deg_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # defects
    dead_pixel_fraction: float = 0.0
    dead_columns: int = 0
    cosmic_rate_cm2_s: float = 0.0
    cosmic_length_px: float = 3.0
    cosmic_e: float = 800.0
    false_stars: float = 0.0
    false_star_mag: tuple[float, float] = (4.0, 6.5)
    missing_star_fraction: float = 0.0

    @property
    def adc_max(self) -> int:
        """The largest ADU code, 2^bits - 1."""
        return (1 << int(self.bits)) - 1

    def electrons_per_unit(self, zero_point_mag: float) -> float:
        """Photo-electrons per unit of the renderers' linear signal (a star of ``zero_point_mag`` gives 1.0)."""
        area_cm2 = math.pi * (0.05 * self.aperture_mm) ** 2  # D/2 in cm = 0.05 D[mm]
        return (self.zero_point_photons * self.band_A * 10.0 ** (-0.4 * zero_point_mag) * area_cm2
                * self.transmission * self.qe * self.exposure_s)

    def star_electrons(self, mag: float | np.ndarray) -> float | np.ndarray:
        """Expected photo-electrons of a star of magnitude ``mag`` (before vignetting and PRNU)."""
        return self.electrons_per_unit(0.0) * 10.0 ** (-0.4 * np.asarray(mag, dtype=np.float64))

    def background_variance_e(self) -> float:
        """Per-pixel noise variance of an empty sky pixel in e^2: dark shot noise, read noise, ADC rounding."""
        return self.dark_e_s * self.exposure_s + self.read_noise_e ** 2 + self.gain_e_per_adu ** 2 / 12.0

    def params(self) -> dict[str, Any]:
        """All parameters as a JSON-ready dict (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


# (lower bound, lower inclusive, upper bound) of each numeric parameter; None = unbounded
_BOUNDS: dict[str, tuple[float | None, bool, float | None]] = {
    "exposure_s": (0.0, False, None), "aperture_mm": (0.0, False, None), "transmission": (0.0, False, 1.0),
    "qe": (0.0, False, 1.0), "zero_point_photons": (0.0, False, None), "band_A": (0.0, False, None),
    "pixel_um": (0.0, False, None), "gain_e_per_adu": (0.0, False, None), "bits": (1, True, 16),
    "bias_adu": (0.0, True, None), "read_noise_e": (0.0, True, None), "dark_e_s": (0.0, True, None),
    "dsnu": (0.0, True, None), "prnu": (0.0, True, None), "column_offset_adu": (0.0, True, None),
    "hot_fraction": (0.0, True, 1.0), "hot_dark_e_s": (0.0, True, None), "full_well_e": (0.0, False, None),
    "psf_sigma_px": (0.0, True, 20.0), "airy_radius_px": (0.0, False, 20.0), "defocus_radius_px": (0.0, False, 20.0),
    "stray_gradient_e_s": (0.0, True, None), "stray_glow_e_s": (0.0, True, None), "stray_glow_scale": (0.0, False, None),
    "dead_pixel_fraction": (0.0, True, 1.0), "dead_columns": (0, True, None), "cosmic_rate_cm2_s": (0.0, True, None),
    "cosmic_length_px": (0.0, True, 1000.0), "cosmic_e": (0.0, True, None), "false_stars": (0.0, True, 1000.0),
    "missing_star_fraction": (0.0, True, 1.0),
}
_CHOICES = {"psf": PSFS, "vignetting": VIGNETTING}
_FIELDS = {f.name: f for f in dataclasses.fields(Sensor)}
_INT_KEYS = ("bits", "dead_columns")


def _check_value(key: str, value: Any, where: str) -> Any:
    """The validated value of one sensor key (converted to its type); ConfigError naming the key."""
    if key not in _FIELDS:
        raise ConfigError(f"{where}: unknown key {key!r}; known keys: {', '.join(sorted(_FIELDS))}")
    default = _FIELDS[key].default
    if key in _CHOICES:
        if value not in _CHOICES[key]:
            raise ConfigError(f"{where}: key {key!r}: {value!r} is not one of {', '.join(_CHOICES[key])}")
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: key {key!r} must be true or false, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: key {key!r} must be a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ConfigError(f"{where}: key {key!r} must be a list of numbers, got {value!r}")
        vals = tuple(float(v) for v in value)
        if key == "rate_deg_s" and len(vals) != 3:
            raise ConfigError(f"{where}: key 'rate_deg_s' needs 3 numbers (right, down, boresight axes), got {len(vals)}")
        if key == "false_star_mag" and (len(vals) != 2 or vals[0] > vals[1]):
            raise ConfigError(f"{where}: key 'false_star_mag' needs [brightest, faintest], got {list(vals)}")
        if not all(math.isfinite(v) for v in vals):
            raise ConfigError(f"{where}: key {key!r} must be finite, got {list(vals)}")
        return vals
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}: key {key!r} must be a finite number, got {value!r}")
    if key in _INT_KEYS:
        if int(value) != value:
            raise ConfigError(f"{where}: key {key!r} must be an integer, got {value!r}")
        value = int(value)
    else:
        value = float(value)
    lo, lo_incl, hi = _BOUNDS[key]
    if lo is not None and (value < lo or (value == lo and not lo_incl)):
        rel = ">=" if lo_incl else ">"
        what = "negative noise is impossible" if key in ("read_noise_e", "dark_e_s", "dsnu", "prnu", "column_offset_adu") else f"must be {rel} {lo:g}"
        raise ConfigError(f"{where}: key {key!r} = {value:g}: {what}")
    if hi is not None and value > hi:
        raise ConfigError(f"{where}: key {key!r} = {value:g}: must be <= {hi:g}")
    return value


def make_sensor(values: dict[str, Any], where: str = "sensor", base: Sensor | None = None) -> Sensor:
    """A validated Sensor from ``values`` over ``base`` (default: the plain defaults); ConfigError naming a bad key."""
    checked = {k: _check_value(k, v, where) for k, v in values.items()}
    return dataclasses.replace(base or Sensor(), **checked)


# ---------------------------------------------------------------- built-in sensors

BUILTIN: dict[str, Sensor] = {
    "ideal": Sensor(
        name="ideal", ideal=True,
        description="the paper's: no sensor model, the renderer's linear image as is (pixel for pixel today's images)",
        source="N. Madhani 2023 (the seed code renders noiseless images)",
    ),
    "startracker": Sensor(
        name="startracker",
        description="modern CMOS star tracker: 1024x1024 APS, 18 um pixels, 47.7 mm f/1.4 lens, 12-bit, 100 ms",
        source=("optics, format and pixel pitch: SSTL RIGEL-L star tracker FAQ (1024x1024 18 um APS, 47.7 mm f/1.4 custom lens, "
                "66 ms exposure; sstl.co.uk star-trackers-faqs), exposure set to 100 ms (issue 13's goal); "
                "read noise, dark current, full well, PRNU/DSNU, hot pixels: assumed typical space-APS values, not from a datasheet; "
                "cosmic rays: ~5 /cm^2/s galactic flux outside the magnetosphere, 80 e-/um MIP deposit over ~10 um"),
        exposure_s=0.1, aperture_mm=47.7 / 1.4, transmission=0.8, qe=0.5, band_A=3000.0, pixel_um=18.0,
        gain_e_per_adu=20.0, bits=12, bias_adu=64.0, read_noise_e=30.0, dark_e_s=200.0, dsnu=0.3, prnu=0.01,
        column_offset_adu=0.5, hot_fraction=1e-4, hot_dark_e_s=2e4, full_well_e=80000.0, blooming=True,
        psf="none", vignetting="cos4", cosmic_rate_cm2_s=5.0, cosmic_length_px=3.0, cosmic_e=800.0,
    ),
    "cheap": Sensor(
        name="cheap",
        description="amateur star-tracker camera: Raspberry Pi HQ camera (Sony IMX477, 1.55 um pixels, 12-bit) with a 16 mm f/1.4 lens",
        source=("IMX477 black level 256 DN, white level 4095, read noise 3 e-, full well 8180 e-, system gain 0.47 DN/e- "
                "(strollswithmydog.com, 'Pi HQ Cam Sensor Performance'); 16 mm f/1.4 kit lens (Raspberry Pi); "
                "QE, dark current, hot pixels, PRNU, defocus, stray light: assumed for an uncooled consumer BSI sensor"),
        exposure_s=0.2, aperture_mm=16.0 / 1.4, transmission=0.7, qe=0.5, band_A=2000.0, pixel_um=1.55,
        gain_e_per_adu=1.0 / 0.47, bits=12, bias_adu=256.0, read_noise_e=3.0, dark_e_s=20.0, dsnu=0.5, prnu=0.015,
        column_offset_adu=1.0, hot_fraction=1e-3, hot_dark_e_s=500.0, full_well_e=8180.0, blooming=True,
        psf="defocus", defocus_radius_px=1.2, vignetting="cos4", stray_gradient_e_s=200.0, stray_glow_e_s=500.0,
        cosmic_rate_cm2_s=5.0, cosmic_length_px=3.0, cosmic_e=200.0, dead_pixel_fraction=1e-4, false_stars=1.0,
        missing_star_fraction=0.02,
    ),
}


def list_sensors() -> list[str]:
    """One line per built-in sensor, name first."""
    return [f"{name}  {s.description}" for name, s in BUILTIN.items()]


_FILE_CACHE: dict[str, Sensor] = {}


def load_sensor(spec: str) -> Sensor:
    """The sensor named ``spec`` (built-in) or read from a TOML file; ConfigError in one line.

    A file may set ``base = "NAME"`` (a built-in to start from, default the plain
    defaults) and any Sensor key.  Unknown keys, negative noise, ``bits`` outside 1-16
    or an exposure <= 0 are refused, naming the key.
    """
    if spec in BUILTIN:
        return BUILTIN[spec]
    if spec in _FILE_CACHE:
        return _FILE_CACHE[spec]
    path = Path(spec)
    if path.suffix.lower() != ".toml" and not path.exists():
        raise ConfigError(f"--sensor: {spec!r} is neither a built-in sensor ({', '.join(BUILTIN)}) nor a .toml file")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"--sensor {spec}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"--sensor {spec}: not valid TOML ({exc})") from None
    base_name = data.pop("base", None)
    if base_name is not None and base_name not in BUILTIN:
        raise ConfigError(f"--sensor {spec}: key 'base': {base_name!r} is not a built-in sensor ({', '.join(BUILTIN)})")
    base = BUILTIN[base_name] if base_name else Sensor()
    data.setdefault("name", path.stem)
    sensor = make_sensor(data, f"--sensor {spec}", dataclasses.replace(base, ideal=False))
    _FILE_CACHE[spec] = sensor
    return sensor


# ---------------------------------------------------------------- domain randomisation

DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice")


@dataclass(frozen=True)
class Randomization:
    """Per-parameter distributions, drawn per sample: {key: (kind, args)}."""

    path: str
    ranges: dict[str, tuple[str, tuple[Any, ...]]] = field(default_factory=dict)

    def table(self) -> dict[str, Any]:
        """JSON-ready {key: {kind: args}}."""
        return {k: {kind: list(args)} for k, (kind, args) in self.ranges.items()}


def load_randomization(path: str, base: Sensor) -> Randomization:
    """Read a TOML file of ``key = {uniform = [lo, hi]}`` (or loguniform, normal = [mean, sd], choice = [...]) entries.

    Every key must be a Sensor key, every end of a range a valid value of it; ConfigError in one line.
    """
    where = f"--randomize {path}"
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc})") from None
    ranges: dict[str, tuple[str, tuple[Any, ...]]] = {}
    for key, spec in data.items():
        if key not in _FIELDS or key in ("name", "description", "source", "ideal"):
            raise ConfigError(f"{where}: unknown key {key!r}")
        if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
            raise ConfigError(f"{where}: key {key!r}: give one of {', '.join(d + ' = [...]' for d in DISTRIBUTIONS)}")
        kind, args = next(iter(spec.items()))
        if not isinstance(args, list) or not args:
            raise ConfigError(f"{where}: key {key!r}: {kind} needs a list")
        if kind == "choice":
            for v in args:
                _check_value(key, v, where)
        else:
            if len(args) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args):
                raise ConfigError(f"{where}: key {key!r}: {kind} needs two numbers")
            if isinstance(_FIELDS[key].default, (tuple, str, bool)):
                raise ConfigError(f"{where}: key {key!r}: only 'choice' fits a non-numeric key")
            if kind in ("uniform", "loguniform"):
                if args[0] > args[1]:
                    raise ConfigError(f"{where}: key {key!r}: {kind} [{args[0]}, {args[1]}] has low > high")
                for a in args:
                    _check_value(key, a, where)
                if kind == "loguniform" and args[0] <= 0:
                    raise ConfigError(f"{where}: key {key!r}: loguniform needs positive ends")
            elif args[1] < 0:
                raise ConfigError(f"{where}: key {key!r}: normal sd must be >= 0")
        ranges[key] = (kind, tuple(args))
    return Randomization(path=str(path), ranges=ranges)


def _clip_to_bounds(key: str, value: float) -> float:
    lo, incl, hi = _BOUNDS[key]
    if lo is not None:
        value = max(value, lo if incl else math.nextafter(lo, math.inf))
    if hi is not None:
        value = min(value, hi)
    return value


def draw_sensor(base: Sensor, randomization: Randomization | None, seed: int, index: int) -> tuple[Sensor, dict[str, Any]]:
    """The sensor of sample ``index``: ``base`` with each randomised key drawn from its distribution; also the drawn values."""
    if randomization is None or not randomization.ranges:
        return base, {}
    rng = np.random.default_rng([RANDOM_STREAM, int(seed), int(index)])
    drawn: dict[str, Any] = {}
    for key in sorted(randomization.ranges):
        kind, args = randomization.ranges[key]
        if kind == "choice":
            value = args[int(rng.integers(len(args)))]
        elif kind == "uniform":
            value = float(rng.uniform(args[0], args[1]))
        elif kind == "loguniform":
            value = float(math.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
        else:
            value = _clip_to_bounds(key, float(rng.normal(args[0], args[1])))
        if key in _INT_KEYS and not isinstance(value, (list, tuple)):
            value = int(round(value))
        drawn[key] = value
    checked = {k: _check_value(k, v, f"--randomize {randomization.path}") for k, v in drawn.items()}
    return dataclasses.replace(base, **checked), drawn


# ---------------------------------------------------------------- the image model

def camera_code(camera: str) -> int:
    """A stable integer for a camera name (seeds its noise streams; any rig camera name works)."""
    return zlib.crc32(camera.encode("utf-8"))


_MASK64 = (1 << 64) - 1


def _mix64(z: int) -> int:
    """SplitMix64's output function on a 64-bit integer (Python ints)."""
    z = ((z ^ (z >> 30)) * SPLITMIX_MIX[0]) & _MASK64
    z = ((z ^ (z >> 27)) * SPLITMIX_MIX[1]) & _MASK64
    return z ^ (z >> 31)


def key_words(*values: int, count: int = 4) -> list[int]:
    """``count`` 64-bit words of a key of integers: each value folded in by SplitMix64, then its words 1 .. count."""
    h = 0
    for v in values:
        h = _mix64(((h ^ (int(v) & _MASK64)) + SPLITMIX_GAMMA) & _MASK64)
    return [_mix64((h + (k + 1) * SPLITMIX_GAMMA) & _MASK64) for k in range(count)]


class _Words(np.random.bit_generator.ISeedSequence):
    """A seed of fixed 64-bit words for a bit generator (what a SeedSequence would hash them into, without the hashing)."""

    __slots__ = ("words",)

    def __init__(self, words: list[int]) -> None:
        self.words = words

    def generate_state(self, n_words: int, dtype: Any = np.uint32) -> np.ndarray:
        """The words as ``n_words`` of ``dtype`` (PCG64 asks for 4 uint64: its 128-bit state and increment)."""
        words = np.array(self.words, dtype=np.uint64)
        if np.dtype(dtype) == np.uint32:
            words = words.view(np.uint32)
        if n_words > words.size:
            raise ValueError(f"{n_words} words asked of a {words.size}-word seed")
        return words[:n_words].astype(dtype, copy=False)


def frame_rng(seed: int, index: int, camera: str) -> np.random.Generator:
    """The per-frame noise generator of (dataset seed, sample index, camera).

    PCG64 seeded with four SplitMix64 words of the key (:func:`key_words`): a tenth of the
    cost of hashing it through a SeedSequence (it is made for every frame).
    """
    return np.random.Generator(np.random.PCG64(_Words(key_words(SENSOR_STREAM, seed, index, camera_code(camera)))))


_PATTERNS: dict[tuple[int, str, int], dict[str, np.ndarray]] = {}


def fixed_patterns(seed: int, camera: str, width: int, height: int | None = None) -> dict[str, np.ndarray]:
    """Unit fixed-pattern maps of one camera (cached): normal PRNU/DSNU maps, uniform hot/dead maps, column maps.

    The sensor's amplitudes scale them, so randomised amplitudes keep one physical sensor's pattern.
    """
    height = width if height is None else height
    key = (int(seed), camera, int(width), int(height))
    maps = _PATTERNS.get(key)
    if maps is None:
        rng = np.random.default_rng([PATTERN_STREAM, int(seed), camera_code(camera), int(width), int(height)])
        shape = (height, width)
        maps = {
            "prnu": rng.standard_normal(shape, dtype=np.float32),
            "dsnu": rng.standard_normal(shape, dtype=np.float32),
            "hot": rng.random(shape, dtype=np.float32),
            "dead": rng.random(shape, dtype=np.float32),
            "column": rng.standard_normal(width).astype(np.float32),
            "dead_order": rng.permutation(width),
        }
        if len(_PATTERNS) > 16:
            _PATTERNS.clear()
        _PATTERNS[key] = maps
    return maps


def focal_px(width: int, fov_deg: float) -> float:
    """Pinhole focal length in px (as starnav.geometry.frames.focal_length_px)."""
    return (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)


_VIGNETTE: dict[tuple, np.ndarray] = {}


def vignetting_map(sensor: Sensor, width: int, fov_deg: float) -> np.ndarray | None:
    """Relative illumination (W, W) float32: cos^4 of the off-axis angle, or 1 + sum a_k rho^(2k) (rho = r / half-diagonal)."""
    if sensor.vignetting == "none":
        return None
    key = (sensor.vignetting, sensor.vignetting_poly, width, fov_deg)
    if key not in _VIGNETTE:
        c = np.arange(width, dtype=np.float64) + 0.5 - width / 2.0
        x, y = np.meshgrid(c, c)
        r2 = x * x + y * y
        if sensor.vignetting == "cos4":
            f = focal_px(width, fov_deg)
            v = (1.0 / (1.0 + r2 / (f * f))) ** 2  # cos^2 = f^2 / (f^2 + r^2)
        else:
            v = _poly_vignetting(sensor, r2 / (2.0 * (width / 2.0) ** 2))
        _remember_vignetting(key, v)
    return _VIGNETTE[key]


def _poly_vignetting(sensor: Sensor, rho2: np.ndarray) -> np.ndarray:
    """1 + sum a_k rho^(2k), clipped at 0, for squared distances over the half-diagonal ``rho2``."""
    v = np.ones_like(rho2)
    for k, a in enumerate(sensor.vignetting_poly, start=1):
        v += a * rho2 ** k
    return np.clip(v, 0.0, None)


def _remember_vignetting(key: tuple, v: np.ndarray) -> None:
    """Cache a vignetting map as float32 (at most 17 kept)."""
    if len(_VIGNETTE) > 16:
        _VIGNETTE.clear()
    _VIGNETTE[key] = v.astype(np.float32)


def simple_camera(camera: Any) -> bool:
    """True for a camera the square-image functions describe exactly: square, undistorted, hfov = vfov (or no camera)."""
    return camera is None or (camera.width == camera.height and camera.hfov_deg == camera.vfov_deg and not camera.distorted)


def camera_grid(camera: Any) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates (x right, y down), each (H, W), of every pixel centre of a CameraModel."""
    xd = (np.arange(camera.width, dtype=np.float64) + 0.5 - camera.width / 2.0) / camera.fx
    yd = (np.arange(camera.height, dtype=np.float64) + 0.5 - camera.height / 2.0) / camera.fy
    gx, gy = np.meshgrid(xd, yd)
    return camera.undistort(gx, gy)


def vignetting_for(sensor: Sensor, camera: Any) -> np.ndarray | None:
    """Relative illumination (H, W) float32 of one rig camera (a :class:`starnav.geometry.frames.CameraModel`).

    cos^4 of each pixel's true off-axis angle (through the lens model: undistorted
    normalised coordinates x, y, cos^2 = 1 / (1 + x^2 + y^2)), or 1 + sum a_k rho^(2k) with
    rho the distance from the image centre over the half-diagonal.  A square, undistorted
    camera is :func:`vignetting_map` of its width and field of view, value for value.
    """
    if sensor.vignetting == "none":
        return None
    if simple_camera(camera):
        return vignetting_map(sensor, camera.width, camera.hfov_deg)
    key = ("camera", sensor.vignetting, sensor.vignetting_poly, camera.width, camera.height, camera.fx, camera.fy,
           camera.k1, camera.k2, camera.p1, camera.p2)
    if key not in _VIGNETTE:
        if sensor.vignetting == "cos4":
            x, y = camera_grid(camera)
            v = (1.0 / (1.0 + x * x + y * y)) ** 2
        else:
            c = np.arange(camera.width, dtype=np.float64) + 0.5 - camera.width / 2.0
            r = np.arange(camera.height, dtype=np.float64) + 0.5 - camera.height / 2.0
            gx, gy = np.meshgrid(c, r)
            v = _poly_vignetting(sensor, (gx * gx + gy * gy) / ((camera.width / 2.0) ** 2 + (camera.height / 2.0) ** 2))
        _remember_vignetting(key, v)
    return _VIGNETTE[key]


def _bessel_j1(x: np.ndarray) -> np.ndarray:
    """J1(x) by Bessel's integral (1/pi) int_0^pi cos(t - x sin t) dt, 96-point midpoint rule (|error| < 1e-9 for x < 40)."""
    t = (np.arange(96) + 0.5) * (math.pi / 96)
    return np.cos(t[None, :] - np.asarray(x).reshape(-1, 1) * np.sin(t)[None, :]).mean(axis=1).reshape(np.shape(x))


_KERNELS: dict[tuple, np.ndarray | None] = {}


def psf_kernel(sensor: Sensor) -> np.ndarray | None:
    """The optics' extra PSF as a normalised 2-D kernel (odd size), supersampled 5x over each pixel; None for 'none'.

    Cached per PSF (read-only).
    """
    key = (sensor.psf, sensor.psf_sigma_px, sensor.airy_radius_px, sensor.defocus_radius_px)
    if key not in _KERNELS:
        k = _psf_kernel(sensor)
        if k is not None:
            k.setflags(write=False)
        if len(_KERNELS) > 64:
            _KERNELS.clear()
        _KERNELS[key] = k
    return _KERNELS[key]


def _psf_kernel(sensor: Sensor) -> np.ndarray | None:
    """:func:`psf_kernel`, computed."""
    if sensor.psf == "none" or (sensor.psf == "gaussian" and sensor.psf_sigma_px <= 0):
        return None
    if sensor.psf == "gaussian":
        radius = int(math.ceil(3.5 * sensor.psf_sigma_px))
    elif sensor.psf == "airy":
        radius = int(math.ceil(3.0 * sensor.airy_radius_px))  # out to the third dark ring
    else:
        radius = int(math.ceil(sensor.defocus_radius_px + 0.5))
    radius = max(radius, 1)
    ss = 5
    g = (np.arange((2 * radius + 1) * ss) + 0.5) / ss - (radius + 0.5)
    x, y = np.meshgrid(g, g)
    r = np.hypot(x, y)
    if sensor.psf == "gaussian":
        k = np.exp(-0.5 * (r / sensor.psf_sigma_px) ** 2)
    elif sensor.psf == "airy":
        u = AIRY_FIRST_ZERO * r / sensor.airy_radius_px
        u = np.where(u == 0, 1e-12, u)
        k = (2.0 * _bessel_j1(u) / u) ** 2
    else:
        k = (r <= sensor.defocus_radius_px).astype(np.float64)
    k = k.reshape(2 * radius + 1, ss, 2 * radius + 1, ss).sum(axis=(1, 3))
    return k / k.sum()


DIRECT_CONVOLVE_TAPS = 49
"""Kernels with at most this many non-zero taps are convolved directly (shifted adds), larger ones by FFT."""


def convolve(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Linear (zero-padded) 2-D convolution, same size as ``img``; flux leaving the image is lost.

    A small kernel (at most DIRECT_CONVOLVE_TAPS non-zero taps) by shifted float32 adds,
    which keep a sparse star field's zeros exact; a larger one by FFT.
    """
    h, w = img.shape
    kh, kw = kernel.shape
    if np.count_nonzero(kernel) <= DIRECT_CONVOLVE_TAPS:
        src = np.asarray(img, dtype=np.float32)
        out = np.zeros((h, w), dtype=np.float32)
        tmp = np.empty((h, w), dtype=np.float32)
        for i, j in zip(*np.nonzero(kernel)):
            dy, dx = kh // 2 - int(i), kw // 2 - int(j)  # out[y, x] += k[i, j] img[y + dy, x + dx]
            ys, ye, xs, xe = max(0, -dy), min(h, h - dy), max(0, -dx), min(w, w - dx)
            if ys >= ye or xs >= xe:
                continue
            t = tmp[ys:ye, xs:xe]
            np.multiply(src[ys + dy:ye + dy, xs + dx:xe + dx], np.float32(kernel[i, j]), out=t)
            out[ys:ye, xs:xe] += t
        return out
    sh, sw = h + kh - 1, w + kw - 1
    f = np.fft.rfft2(img, s=(sh, sw)) * np.fft.rfft2(kernel, s=(sh, sw))
    out = np.fft.irfft2(f, s=(sh, sw))
    return out[kh // 2:kh // 2 + h, kw // 2:kw // 2 + w].astype(np.float32)


_TAPS: dict[tuple, tuple[list[tuple[int, int, np.float32]], tuple[int, int, int, int], bool]] = {}


def _kernel_taps(kernel: np.ndarray) -> tuple[list[tuple[int, int, np.float32]], tuple[int, int, int, int], bool]:
    """A kernel's non-zero taps [(dy, dx, weight)] in :func:`convolve`'s order (out[y, x] += weight img[y + dy, x + dx]),
    their (dy min, dy max, dx min, dx max) and whether they fill that rectangle (cached)."""
    key = (kernel.shape, kernel.tobytes())
    if key not in _TAPS:
        kh, kw = kernel.shape
        taps = [(kh // 2 - int(i), kw // 2 - int(j), np.float32(kernel[i, j])) for i, j in zip(*np.nonzero(kernel))]
        dys, dxs = [t[0] for t in taps], [t[1] for t in taps]
        box = (min(dys), max(dys), min(dxs), max(dxs))
        if len(_TAPS) > 64:
            _TAPS.clear()
        _TAPS[key] = (taps, box, len(taps) == (box[1] - box[0] + 1) * (box[3] - box[2] + 1))
    return _TAPS[key]


_TAP_ARRAYS: dict[tuple[tuple[int, ...], bytes], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def tap_arrays(kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_kernel_taps`' taps as the compiled kernels read them: (dys int64, dxs int64, weights float32), cached."""
    key = (kernel.shape, kernel.tobytes())
    arrays = _TAP_ARRAYS.get(key)
    if arrays is None:
        taps = _kernel_taps(kernel)[0]
        arrays = (np.array([t[0] for t in taps], dtype=np.int64), np.array([t[1] for t in taps], dtype=np.int64),
                  np.array([t[2] for t in taps], dtype=np.float32))
        if len(_TAP_ARRAYS) > 64:
            _TAP_ARRAYS.clear()
        _TAP_ARRAYS[key] = arrays
    return arrays


def convolve_lit(img: "np.ndarray | SparseImage", kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`convolve_sparse` of a dense (H, W) image or a :class:`SparseImage`, by the compiled kernel where the kernels run
    (the same indices and values, bit for bit; the sparse image's lists read as they are, no dense image)."""
    if not jit.enabled():
        return convolve_sparse(img.dense() if isinstance(img, SparseImage) else img, kernel)
    q, v, _ = _convolve_compiled(img, kernel, _NO_STRAY, np.float32(0.0))
    return q, v


def convolve_electrons(img: "np.ndarray | SparseImage", kernel: np.ndarray, resp: np.ndarray,
                       threshold: np.float32, views: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`convolve_lit` and the scene's electrons at once (compiled kernels only): the output pixels, max(sum x resp, 0)
    there in float32 (``resp``: flat electrons per unit), and the pixels whose electrons exceed ``threshold``, in order.

    ``views``: the three arrays are views of this thread's scratch buffers, valid until its next convolution (no copies).
    """
    return _convolve_compiled(img, kernel, resp, threshold, views)


def _convolve_compiled(img: "np.ndarray | SparseImage", kernel: np.ndarray, resp: np.ndarray,
                       threshold: np.float32, views: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`starnav.sensor.kernels._convolve_lit` on an image's lists: (output pixels, values, pixels over ``threshold``); copies,
    or with ``views`` views of this thread's scratch buffers (overwritten by its next call)."""
    h, w = img.shape
    if isinstance(img, SparseImage):
        index, values = np.asarray(img.index, dtype=np.int64), np.asarray(img.values, dtype=np.float32)
        (removed, removed_values), (added, added_values) = img.removed, img.added
    else:
        flat = np.ascontiguousarray(img, dtype=np.float32).reshape(-1)
        index = np.flatnonzero(flat)
        values = flat[index]
        (removed, removed_values), (added, added_values) = NO_PIXELS, NO_PIXELS
    dys, dxs, kvs = tap_arrays(kernel)
    n, words = h * w, (h * w + 63) // 64
    maps = _SCRATCH.__dict__
    if maps.get("convolve_q") is None or maps["convolve_q"].size < n:  # the bitmap all zero between calls (the kernel clears it)
        maps["convolve_bits"] = np.zeros(words, dtype=np.uint64)
        maps["convolve_q"], maps["convolve_v"] = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.float32)
        maps["convolve_over"] = np.empty(n, dtype=np.int64)
    out_q, out_v, over = maps["convolve_q"], maps["convolve_v"], maps["convolve_over"]
    count, n_over = kernels.kernel("convolve_lit")(
        index, values, removed, removed_values, added, added_values, h, w, dys, dxs, kvs, tap_column_masks(h, w, dxs),
        _scratch(IMAGE_SCRATCH, n), maps["convolve_bits"][:words], _marks(n)[:words], out_q, out_v, resp, np.float32(threshold), over)
    if views:
        return out_q[:count], out_v[:count], over[:n_over]
    return out_q[:count].copy(), out_v[:count].copy(), over[:n_over].copy()


_COLUMN_MASKS: dict[tuple[int, int, tuple[int, ...]], np.ndarray] = {}


def tap_column_masks(h: int, w: int, dxs: np.ndarray) -> np.ndarray:
    """Bitmaps (taps, H x W / 64) uint64 of the pixels (x, y) whose column x - dx is inside the width, one per tap's dx (cached).

    Pixel p is bit p % 64 of word p // 64 (as :func:`starnav.sensor.kernels._convolve_lit`'s bitmaps).
    """
    key = (int(h), int(w), tuple(int(d) for d in dxs))
    masks = _COLUMN_MASKS.get(key)
    if masks is None:
        words = (h * w + 63) // 64
        x = np.arange(h * w, dtype=np.int64) % w
        masks = np.zeros((len(dxs), words), dtype=np.uint64)
        bits = np.zeros(words * 64, dtype=bool)
        for k, dx in enumerate(key[2]):
            bits[:h * w] = (x - dx >= 0) & (x - dx < w)
            masks[k] = np.packbits(bits.reshape(-1, 8), axis=1, bitorder="little").reshape(-1).view("<u8")
        if len(_COLUMN_MASKS) > 16:
            _COLUMN_MASKS.clear()
        _COLUMN_MASKS[key] = masks
    return masks


def convolve_sparse(img: np.ndarray, kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`convolve` (direct) of a sparse (H, W) image, on its support only.

    Returns (the sorted flat indices the kernel spreads the image's non-zero pixels to,
    the convolved values there): the same float32 products, added in the same tap order
    from 0, as :func:`convolve`'s shifted adds, value for value; flux leaving the image is
    lost likewise.  The support is the non-zero mask dilated by the taps (bool shifted ORs),
    the values gathered from a zero-bordered copy of the image.
    """
    h, w = img.shape
    taps, (dy0, dy1, dx0, dx1), rect = _kernel_taps(kernel)
    ry, rx = max(-dy0, dy1, 0), max(-dx0, dx1, 0)  # the zero border the copy needs
    src = img != 0
    if rect:  # a full rectangle of taps: the dilation row-wise, then column-wise
        rows_mark = np.zeros((h, w), dtype=bool)
        for dx in range(dx0, dx1 + 1):
            if dx >= 0:
                rows_mark[:, :w - dx] |= src[:, dx:]
            else:
                rows_mark[:, -dx:] |= src[:, :w + dx]
        mark = np.zeros((h, w), dtype=bool)
        for dy in range(dy0, dy1 + 1):
            if dy >= 0:
                mark[:h - dy] |= rows_mark[dy:]
            else:
                mark[-dy:] |= rows_mark[:h + dy]
    else:
        mark = np.zeros((h, w), dtype=bool)
        for dy, dx, _ in taps:  # out[y, x] += k img[y + dy, x + dx]: where any tap reaches a lit pixel
            ys, ye, xs, xe = max(0, -dy), min(h, h - dy), max(0, -dx), min(w, w - dx)
            if ys < ye and xs < xe:
                mark[ys:ye, xs:xe] |= src[ys + dy:ye + dy, xs + dx:xe + dx]
    out_q = np.flatnonzero(mark)
    starts = np.searchsorted(out_q, np.arange(h + 1, dtype=np.int64) * w)
    pw = w + 2 * rx
    padded = np.zeros((h + 2 * ry, pw), dtype=np.float32)
    padded[ry:ry + h, rx:rx + w] = img
    padded = padded.ravel()
    # each output pixel's place in the bordered copy, less the most negative tap offset (every tap is then a view's start)
    lowest = min(dy * pw + dx for dy, dx, _ in taps)
    at = out_q + np.repeat(np.arange(h, dtype=np.int64) * (2 * rx) + (ry * pw + rx + lowest), np.diff(starts))
    values = np.zeros(out_q.size, dtype=np.float32)
    for dy, dx, kv in taps:
        buf = np.take(padded[dy * pw + dx - lowest:], at)
        buf *= kv
        values += buf
    return out_q, values


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` at continuous pixel coordinates (x = col, y = row of pixel centres - 0.5); 0 outside."""
    h, w = img.shape
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx, fy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    out = np.zeros(x.shape, dtype=np.float32)
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            xi, yi = x0 + dx, y0 + dy
            ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
            out += np.where(ok, img[np.clip(yi, 0, h - 1), np.clip(xi, 0, w - 1)], 0.0) * wx * wy
    return out


def smear_displacements(rate_deg_s: tuple[float, float, float], exposure_s: float, width: int, fov_deg: float,
                        fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Image motion (d col, d row) in px of a fixed star at every pixel after ``fraction`` of the exposure's rotation.

    The camera turns by ``fraction * rate * exposure`` about its axes (x = image right,
    y = image down, z = boresight: right-handed); a star's camera-frame direction d
    becomes R^T d and lands by the pinhole model of starnav.geometry.frames
    (col = W/2 + f x/z, row = W/2 + f y/z).  Exact for any angle (Rodrigues).
    """
    theta = np.radians(np.asarray(rate_deg_s, dtype=np.float64)) * exposure_s * fraction
    f = focal_px(width, fov_deg)
    c = (np.arange(width, dtype=np.float64) + 0.5 - width / 2.0) / f
    x, y = np.meshgrid(c, c)
    d = np.stack([x, y, np.ones_like(x)], axis=-1)
    angle = float(np.linalg.norm(theta))
    if angle == 0.0:
        return np.zeros_like(x), np.zeros_like(x)
    k = -theta / angle  # a fixed star turns the other way in the camera frame
    cos, sin = math.cos(angle), math.sin(angle)
    rot = d * cos + np.cross(k, d) * sin + k * (d @ k)[..., None] * (1.0 - cos)
    z = np.where(rot[..., 2] > 1e-9, rot[..., 2], np.nan)
    return f * (rot[..., 0] / z - x), f * (rot[..., 1] / z - y)


def camera_smear_displacements(rate_deg_s: tuple[float, float, float], exposure_s: float, camera: Any,
                               fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`smear_displacements` through a rig camera's own model (H, W each): fx, fy and its Brown-Conrady lens.

    Each pixel centre is taken back to its undistorted camera-frame direction (x right,
    y down, z boresight), turned as in :func:`smear_displacements` and projected again
    through the distortion; a square, undistorted camera gives :func:`smear_displacements`.
    """
    if simple_camera(camera):
        return smear_displacements(rate_deg_s, exposure_s, camera.width, camera.hfov_deg, fraction)
    theta = np.radians(np.asarray(rate_deg_s, dtype=np.float64)) * exposure_s * fraction
    x, y = camera_grid(camera)
    angle = float(np.linalg.norm(theta))
    if angle == 0.0:
        return np.zeros_like(x), np.zeros_like(x)
    d = np.stack([x, y, np.ones_like(x)], axis=-1)
    k = -theta / angle  # a fixed star turns the other way in the camera frame
    cos, sin = math.cos(angle), math.sin(angle)
    rot = d * cos + np.cross(k, d) * sin + k * (d @ k)[..., None] * (1.0 - cos)
    z = np.where(rot[..., 2] > 1e-9, rot[..., 2], np.nan)
    xd1, yd1 = camera.distort(rot[..., 0] / z, rot[..., 1] / z)
    xd0, yd0 = camera.distort(x, y)
    return camera.fx * (xd1 - xd0), camera.fy * (yd1 - yd0)


def motion_smear(img: np.ndarray, rate_deg_s: tuple[float, float, float], exposure_s: float, fov_deg: float,
                 camera: Any = None) -> np.ndarray:
    """The image integrated over the exposure while the camera turns at ``rate_deg_s``: streaks along the stars' motion.

    The exposure is split into K equal steps (K = twice the largest motion in px, 2..128);
    each step samples the image where a star now at p was at that instant.  ``camera``: a
    rig camera (:class:`starnav.geometry.frames.CameraModel`) whose own size, focal lengths and lens
    give the motion (default: a square pinhole image of ``fov_deg``).
    """
    h, w = img.shape
    if simple_camera(camera):
        def disp(frac: float) -> tuple[np.ndarray, np.ndarray]:
            return smear_displacements(rate_deg_s, exposure_s, w, fov_deg if camera is None else camera.hfov_deg, frac)
    else:
        def disp(frac: float) -> tuple[np.ndarray, np.ndarray]:
            return camera_smear_displacements(rate_deg_s, exposure_s, camera, frac)
    end_c, end_r = disp(0.5)
    longest = float(np.nanmax(np.hypot(end_c, end_r))) * 2.0 if np.isfinite(end_c).any() else 0.0
    if longest < 0.05:
        return img
    steps = int(min(128, max(2, math.ceil(2.0 * longest))))
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    out = np.zeros_like(img, dtype=np.float32)
    for s in range(steps):
        frac = (s + 0.5) / steps - 0.5
        dc, dr = disp(frac)
        out += _bilinear(img, np.nan_to_num(gx - dc, nan=-10.0), np.nan_to_num(gy - dr, nan=-10.0))
    return out / steps


@functools.lru_cache(maxsize=8)
def _centred_grid(width: int) -> np.ndarray:
    """Pixel centres across an image of ``width`` px in image widths from its centre, -0.5 .. 0.5 (float64, read-only; cached)."""
    c = (np.arange(width, dtype=np.float64) + 0.5) / width - 0.5
    c.setflags(write=False)
    return c


def stray_factors(sensor: Sensor, width: int, sun_image_dir: tuple[float, float] | None, sun_offaxis_deg: float,
                  fov_deg: float) -> "SeparableStray | None":
    """Stray light in e- per pixel over the exposure (its separable factors): a linear gradient and an exponential glow rising
    toward the Sun's side.

    ``sun_image_dir``: unit (d col, d row) toward the Sun's projection; the glow is
    ``stray_glow_e_s`` at the Sun-side edge when the Sun is at the field's edge and falls
    as (half-FOV / off-axis angle)^2 beyond it (a point-source transmittance of the
    baffle's simplest form); ``stray_glow_scale`` is its e-folding length in image widths.
    """
    if (sensor.stray_gradient_e_s <= 0 and sensor.stray_glow_e_s <= 0) or sun_image_dir is None:
        return None
    ux, uy = sun_image_dir
    c = _centred_grid(width)
    # t = c_x ux + c_y uy: -0.5..0.5 across the image toward the Sun (edge at 0.5); both terms separate in x and y
    half = fov_deg / 2.0
    falloff = min(1.0, (half / max(sun_offaxis_deg, 1e-6)) ** 2)
    g, b = sensor.stray_gradient_e_s * sensor.exposure_s, sensor.stray_glow_e_s * falloff * sensor.exposure_s
    return SeparableStray.of(g * c * ux, g * (c * uy + 0.5), b * np.exp((c * ux - 0.5) / sensor.stray_glow_scale),
                            np.exp(c * uy / sensor.stray_glow_scale))


def stray_light(sensor: Sensor, width: int, sun_image_dir: tuple[float, float] | None, sun_offaxis_deg: float,
                fov_deg: float) -> np.ndarray | None:
    """:func:`stray_factors`' map (W, W) float32, e- per pixel over the exposure, or None."""
    factors = stray_factors(sensor, width, sun_image_dir, sun_offaxis_deg, fov_deg)
    return None if factors is None else factors.dense()


@dataclass(frozen=True)
class SeparableStray:
    """Stray light (H, W) in e-, max(glow_y[y] glow_x[x] + grad_x[x] + grad_y[y], 0) in float32 (in that order), as its factors.

    Floored at 0: light is not negative, and the seed rig's gradient (:func:`stray_factors`,
    ``t + 0.5``) falls below 0 in the far corner when the Sun is off the image's axes.

    What :func:`stray_factors` gives; :func:`apply_sensor`'s compiled pass makes the map and
    the frame's background maps from it in one pass, :meth:`dense` the map alone.
    """

    grad_x: np.ndarray
    grad_y: np.ndarray
    glow_x: np.ndarray
    glow_y: np.ndarray

    @classmethod
    def of(cls, grad_x: np.ndarray, grad_y: np.ndarray, glow_x: np.ndarray, glow_y: np.ndarray) -> "SeparableStray":
        """The factors in float32."""
        return cls(*(np.ascontiguousarray(f, dtype=np.float32) for f in (grad_x, grad_y, glow_x, glow_y)))

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W)."""
        return self.glow_y.size, self.glow_x.size

    def dense(self) -> np.ndarray:
        """The (H, W) float32 map."""
        return _separable_stray(self.grad_x, self.grad_y, self.glow_x, self.glow_y)

    def at(self, idx: np.ndarray) -> np.ndarray:
        """The map's float32 values at flat indices (the same operations as :meth:`dense`'s)."""
        y, x = np.divmod(np.asarray(idx, dtype=np.int64), self.glow_x.size)
        v = self.glow_y[y] * self.glow_x[x]
        v += self.grad_x[x]
        v += self.grad_y[y]
        return np.maximum(v, np.float32(0.0), out=v)

    def bound(self) -> float:
        """An upper bound of the map, from the factors: max glow_y x max glow_x + max grad_x + max grad_y, and a margin.

        The glow factors are not negative (exponentials), so this is at least the exact map's
        maximum; the margin, 1e-6 of the terms' magnitudes, covers the float32 rounding of the
        map's three operations (each at most 2^-24 of those magnitudes).  Not below 0, as the map.
        """
        glow = float(self.glow_y.max()) * float(self.glow_x.max())
        top = glow + float(self.grad_x.max()) + float(self.grad_y.max())
        return max(top + 1e-6 * (glow + float(np.abs(self.grad_x).max()) + float(np.abs(self.grad_y).max())), 0.0)


def _separable_stray(grad_x: np.ndarray, grad_y: np.ndarray, glow_x: np.ndarray, glow_y: np.ndarray) -> np.ndarray:
    """float32 (H, W) map max(grad_y[y] + grad_x[x] + glow_y[y] glow_x[x], 0) (stray light: a linear gradient plus an exponential
    glow, not negative).

    In float32, (glow_y glow_x + grad_x) + grad_y: one compiled pass where the kernels run, the same values.
    """
    if jit.enabled():
        out = np.empty((glow_y.size, glow_x.size), dtype=np.float32)
        kernels.kernel("separable_stray")(grad_x.astype(np.float32), grad_y.astype(np.float32), glow_x.astype(np.float32),
                                          glow_y.astype(np.float32), out)
        return out
    out = np.multiply.outer(glow_y.astype(np.float32), glow_x.astype(np.float32))
    out += grad_x.astype(np.float32)[None, :]
    out += grad_y.astype(np.float32)[:, None]
    return np.maximum(out, np.float32(0.0), out=out)


def stray_factors_for(sensor: Sensor, camera: Any, sun_image_dir: tuple[float, float] | None,
                      sun_offaxis_deg: float) -> SeparableStray | None:
    """Stray light (H, W) in e- per pixel over the exposure of one rig camera (its separable factors): a gradient and a glow
    toward the Sun's side.

    ``t`` = (pixel centre's offset from the image centre . Sun direction) / W.  The gradient
    rises linearly from 0 at the far edge to ``stray_gradient_e_s`` at the Sun-side edge (the
    extreme values of t over the image, so a diagonal Sun never drives it negative); the glow
    is ``stray_glow_e_s`` x falloff x exp((t - t_max) / ``stray_glow_scale``), the scale in
    image widths, the falloff (half-field toward the Sun / off-axis angle)^2 capped at 1 with
    the half-field atan(hypot(u_x tan(hfov/2), u_y tan(vfov/2))).  (The seed rig's
    :func:`stray_light` is kept as it was: its gradient ``t + 0.5`` agrees for a Sun along an
    image axis.)
    """
    if (sensor.stray_gradient_e_s <= 0 and sensor.stray_glow_e_s <= 0) or sun_image_dir is None:
        return None
    ux, uy = sun_image_dir
    w, h = camera.width, camera.height
    tx = ((np.arange(w, dtype=np.float64) + 0.5) - w / 2.0) / w * ux  # t = tx[x] + ty[y]
    ty = ((np.arange(h, dtype=np.float64) + 0.5) - h / 2.0) / w * uy
    lo_x, lo_y, hi_x, hi_y = float(tx.min()), float(ty.min()), float(tx.max()), float(ty.max())
    span = max((hi_x + hi_y) - (lo_x + lo_y), 1e-12)
    half = math.degrees(math.atan(math.hypot(ux * math.tan(math.radians(camera.hfov_deg) / 2.0),
                                             uy * math.tan(math.radians(camera.vfov_deg) / 2.0))))
    falloff = min(1.0, (half / max(sun_offaxis_deg, 1e-6)) ** 2)
    g, b = sensor.stray_gradient_e_s * sensor.exposure_s, sensor.stray_glow_e_s * falloff * sensor.exposure_s
    return SeparableStray.of(g * (tx - lo_x) / span, g * (ty - lo_y) / span, b * np.exp((tx - hi_x) / sensor.stray_glow_scale),
                            np.exp((ty - hi_y) / sensor.stray_glow_scale))


def stray_light_for(sensor: Sensor, camera: Any, sun_image_dir: tuple[float, float] | None,
                    sun_offaxis_deg: float) -> np.ndarray | None:
    """:func:`stray_factors_for`' map (H, W) float32, e- per pixel over the exposure, or None."""
    factors = stray_factors_for(sensor, camera, sun_image_dir, sun_offaxis_deg)
    return None if factors is None else factors.dense()


def cosmic_tracks(rng: np.random.Generator, sensor: Sensor, width: int, height: int | None = None) -> list[tuple[np.ndarray, float]]:
    """The cosmic-ray hits of one exposure as (flat pixel indices of the track's samples, e- per sample), one per track.

    Hits ~ Poisson(rate x sensor area x t); each a straight track from a random point in
    a random direction, length exponential with mean ``cosmic_length_px`` (at least
    one pixel), depositing ``cosmic_e`` electrons per pixel of path.  ``height``: rows of a
    non-square sensor (H, W); default square.  The draws are those of :func:`cosmic_rays`.
    """
    if sensor.cosmic_rate_cm2_s <= 0 or sensor.cosmic_e <= 0:
        return []
    square = height is None or height == width
    height = width if height is None else int(height)
    if square:
        area_cm2 = (width * sensor.pixel_um * 1e-4) ** 2
    else:
        area_cm2 = (width * sensor.pixel_um * 1e-4) * (height * sensor.pixel_um * 1e-4)
    n = int(rng.poisson(sensor.cosmic_rate_cm2_s * area_cm2 * sensor.exposure_s))
    tracks = []
    for _ in range(n):
        if square:
            x0, y0 = rng.uniform(0, width, size=2)
        else:
            x0, y0 = rng.uniform(0, 1, size=2) * np.array([width, height])
        ang = rng.uniform(0, 2 * math.pi)
        length = max(1.0, float(rng.exponential(sensor.cosmic_length_px)))
        k = max(2, int(math.ceil(length * 4)))
        s = (np.arange(k) + 0.5) / k * length
        xs, ys = x0 + s * math.cos(ang), y0 + s * math.sin(ang)
        ok = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
        tracks.append((ys[ok].astype(np.int64) * width + xs[ok].astype(np.int64), sensor.cosmic_e * length / k))
    return tracks


def cosmic_rays(rng: np.random.Generator, sensor: Sensor, width: int, height: int | None = None) -> np.ndarray | None:
    """Electrons (W, W) of the cosmic-ray hits of one exposure, or None (:func:`cosmic_tracks` on an image).

    Hits ~ Poisson(rate x sensor area x t); each a straight track from a random point in
    a random direction, length exponential with mean ``cosmic_length_px`` (at least
    one pixel), depositing ``cosmic_e`` electrons per pixel of path.  ``height``: rows of a
    non-square sensor (H, W); default square.
    """
    tracks = cosmic_tracks(rng, sensor, width, height)
    if not tracks:
        return None
    height = width if height is None else int(height)
    img = np.zeros(height * width, dtype=np.float32)
    for idx, value in tracks:
        np.add.at(img, idx, value)
    return img.reshape(height, width)


def sorted_distinct(parts: list[np.ndarray]) -> np.ndarray:
    """np.unique of the concatenated integer arrays ``parts`` (int64, sorted, distinct); a few dozen values by a Python set
    (a frame's exact pixels: np.unique's fixed cost is most of the work there)."""
    if sum(p.size for p in parts) > 256:
        return np.unique(np.concatenate(parts)).astype(np.int64, copy=False)
    values: set[int] = set()
    for p in parts:
        values.update(p.tolist())
    return np.array(sorted(values), dtype=np.int64)


def bloom_windows(idx: np.ndarray, e: np.ndarray, var: np.ndarray, charge: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                  h: int, w: int, full_well: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blooming on windows of rows: the exact pixels ``idx`` (flat, distinct; charge ``e``, variance ``var``, float32) with
    every column holding an over-full one bloomed, as (pixels, charge, variance).

    Each such column is taken from BLOOM_WINDOW_MARGIN rows above its first over-full pixel
    to as many below its last (``charge`` gives the charge and variance at sorted flat
    pixels), bloomed (:func:`bloom`), and taken again with the margin x 4 while a window's
    end row (not the image's) is left at the full well, where the spill may have gone on:
    so the spill stays inside, and the window's values are those of the whole column
    bloomed, the rows beyond it unchanged.  The exact pixels inside a window are replaced by
    its rows; the others are kept as they are (none is over-full: every over-full pixel is in
    a window).  :func:`starnav.sensor.kernels._exact_codes` computes the same windows.
    """
    over = e > np.float32(full_well)
    rows, cols_of = np.divmod(idx[over], w)
    cols = np.unique(cols_of)
    first = np.full(w, h, dtype=np.int64)
    last = np.full(w, -1, dtype=np.int64)
    np.minimum.at(first, cols_of, rows)
    np.maximum.at(last, cols_of, rows)
    margin = np.full(cols.size, kernels.BLOOM_WINDOW_MARGIN, dtype=np.int64)
    lo, hi = np.empty(cols.size, dtype=np.int64), np.empty(cols.size, dtype=np.int64)
    windows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    pending = list(range(cols.size))
    while pending:
        for j in pending:
            lo[j] = max(first[cols[j]] - margin[j], 0)
            hi[j] = min(last[cols[j]] + 1 + margin[j], h)
        window_idx = np.concatenate([np.arange(lo[j], hi[j], dtype=np.int64) * w + cols[j] for j in pending])
        order = np.argsort(window_idx)
        be, bv = np.empty(window_idx.size, dtype=np.float32), np.empty(window_idx.size, dtype=np.float32)
        be[order], bv[order] = charge(window_idx[order])
        at, still = 0, []
        for j in pending:
            n_rows = int(hi[j] - lo[j])
            column = bloom(be[at:at + n_rows].reshape(n_rows, 1).copy(), full_well)[:, 0]
            if (lo[j] == 0 or float(column[0]) < full_well) and (hi[j] == h or float(column[-1]) < full_well):
                windows.append((window_idx[at:at + n_rows], column, bv[at:at + n_rows]))
            else:
                margin[j] *= 4
                still.append(j)
            at += n_rows
        pending = still
    slot = np.full(w, -1, dtype=np.int64)
    slot[cols] = np.arange(cols.size)
    r, c = np.divmod(idx, w)
    s = slot[c]
    inside = (s >= 0) & (lo[np.maximum(s, 0)] <= r) & (r < hi[np.maximum(s, 0)])
    keep = ~inside
    return (np.concatenate([idx[keep]] + [x[0] for x in windows]), np.concatenate([e[keep]] + [x[1] for x in windows]),
            np.concatenate([var[keep]] + [x[2] for x in windows]))


def bloom(e: np.ndarray, full_well: float) -> np.ndarray:
    """Charge above the full well spills along its column, half up and half down, filling the nearest pixels with room.

    Each run of over-full pixels in a column gives its excess to the pixels beyond its two
    ends, each filled to the full well in turn; charge reaching the array's ends is lost.
    """
    over_cols = np.flatnonzero((e > full_well).any(axis=0))
    if over_cols.size == 0:
        return e
    cols, rows = np.nonzero((e[:, over_cols] > full_well).T)  # column by column, top to bottom
    rows, cols = rows.tolist(), over_cols[cols].tolist()
    fw = float(full_well)
    n = e.shape[0]
    k = 0
    while k < len(rows):  # one column at a time, in double precision (Python floats), touching only the pixels it changes
        c = cols[k]
        col = e[:, c]
        v: dict[int, float] = {}
        end = k
        while end < len(rows) and cols[end] == c:
            end += 1
        idx = rows[k:end]
        k = end
        start = 0
        while start < len(idx):  # each run of over-full pixels, top to bottom
            stop = start + 1
            while stop < len(idx) and idx[stop] == idx[stop - 1] + 1:
                stop += 1
            a, b = idx[start], idx[stop - 1]
            start = stop
            excess = 0.0
            for i in range(a, b + 1):
                excess += v.get(i, float(col[i])) - fw
                v[i] = fw
            for step, i in ((-1, a - 1), (1, b + 1)):
                left = 0.5 * excess
                while left > 0 and 0 <= i < n:
                    x = v.get(i, float(col[i]))
                    take = min(max(fw - x, 0.0), left)
                    v[i] = x + take
                    left -= take
                    i += step
        at = list(v)
        col[at] = [v[i] for i in at]
    return e


SKEW_MAX = 1.0 / math.sqrt(50.0)
"""A pixel's scene shot noise is drawn as one Gaussian with its other noise where that drops a skewness of at most this.

The exact pixel is Poisson(lam) + N(bg, bg + read^2) (the background's shot noise and the
read noise are a Gaussian already); its skewness is lam / (lam + bg + read^2)^1.5.  Where
that is at most SKEW_MAX = 1/sqrt(50) = 0.141, the skewness of a Poisson of mean 50, the
pixel is drawn as N(bg + lam, bg + lam + read^2): the same mean and variance, the third
cumulant dropped.  With no other noise this is exact Poisson below 50 e- and the Gaussian
from 50 e- on; with read^2 + bg >= 7.41 e^2 (the built-in sensors: 900 and 9) no pixel is
skewed more than SKEW_MAX (the maximum of lam / (lam + c)^1.5, at lam = 2c, is 0.385 / sqrt(c))
and no Poisson draw is made.  Error: at the threshold the rounded Gaussian's CDF is within
0.0094 of the exact pixel's (Poisson(50) alone; 0.0094 too at read noise 1 or 2 e-, on
either side of its exact range), 0.0066 at lam = 100, less as the skewness falls (about
gamma phi(0) / 6); mean and variance exact (tests/test_sensor_speed_equivalence.py).
"""
SHOT_EXACT_MIN_VAR = (2.0 / (3.0 * math.sqrt(3.0)) / SKEW_MAX) ** 2
"""read^2 (e^2) from which no pixel's shot noise can be skewed by more than SKEW_MAX (7.41 e^2): no Poisson draw at all."""


def shot_exact(lam: np.ndarray, gauss_var: np.ndarray, read2: float) -> np.ndarray:
    """Indices of the pixels whose scene shot noise (``lam`` e-) is drawn as an exact Poisson count (:data:`SKEW_MAX`).

    ``gauss_var``: each pixel's other noise variance (background shot noise + read^2, e^2).
    Skewness lam / (lam + c)^1.5 > SKEW_MAX, as lam^2 > SKEW_MAX^2 (lam + c)^3.  Empty
    when ``read2`` >= SHOT_EXACT_MIN_VAR (no pixel can be that skewed).
    """
    if read2 >= SHOT_EXACT_MIN_VAR or lam.size == 0:
        return np.zeros(0, dtype=np.int64)
    t = lam + gauss_var
    return np.flatnonzero(lam * lam > np.float32(SKEW_MAX ** 2) * (t * t * t))

NORMAL_BINS = 65536
"""Equal-probability bins of the table-driven standard normal draw (:func:`normal_field`): 16 random bits per pixel."""
NORMAL_TABLE_MIN = 1 << 16
"""Frames of at least this many pixels draw their read noise through the table (:func:`normal_field`); smaller ones exactly."""
_NORMAL: dict[str, np.ndarray] = {}
_STD_NORMAL = statistics.NormalDist()


def normal_table() -> np.ndarray:
    """float32 (NORMAL_BINS,): the mean of a standard normal within each of NORMAL_BINS equal-probability bins.

    Bin k spans the quantiles k / NORMAL_BINS .. (k + 1) / NORMAL_BINS; its mean is
    NORMAL_BINS (phi(a_k) - phi(a_k+1)) for the edges a_k.  Symmetric (z_k = -z_(N-1-k)).
    """
    if "table" not in _NORMAL:
        inv = _STD_NORMAL.inv_cdf  # Wichura's AS241, double precision (the stdlib's; no scipy import on the generator's path)
        a = np.array([inv(k / NORMAL_BINS) for k in range(1, NORMAL_BINS)], dtype=np.float64)
        phi = np.concatenate([[0.0], np.exp(-0.5 * a * a) / math.sqrt(2.0 * math.pi), [0.0]])  # at the edges -inf .. inf
        m = NORMAL_BINS * (phi[:-1] - phi[1:])
        _NORMAL["table"] = (0.5 * (m - m[::-1])).astype(np.float32)
        _NORMAL["body_max"] = np.float32(np.abs(_NORMAL["table"][1:-1]).max())
    return _NORMAL["table"]


def normal_bits(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The random draws of :func:`normal_field` (n >= NORMAL_TABLE_MIN) before the table: bin indices, outer-bin pixels, their values.

    ``raw`` (n,) uint16: each pixel's bin (its value is ``normal_table()[raw]``); ``tail``:
    the sorted flat indices of the pixels in the two outermost bins; ``values`` (float32):
    their exact draws, which replace the table's there.  The same draws in the same order
    as :func:`normal_field`, which is ``normal_table()[raw]`` with ``values`` at ``tail``.
    """
    raw = normal_bins(rng, n)
    tail = np.flatnonzero((raw + np.uint16(1)) <= np.uint16(1))  # raw in {0, N - 1}: uint16 wraps
    return raw, tail, outer_bin_values(rng, raw, tail)


SPLITMIX_GAMMA, SPLITMIX_MIX = kernels.SPLITMIX_GAMMA, kernels.SPLITMIX_MIX  # SplitMix64's constants (one copy)


def splitmix_words(key: int, count: int) -> np.ndarray:
    """(count,) uint64: SplitMix64's output words 0 .. count - 1 of a 64-bit ``key`` (numpy; :mod:`starnav.sensor.kernels` has the compiled twin)."""
    z = np.arange(1, count + 1, dtype=np.uint64)
    z *= np.uint64(SPLITMIX_GAMMA)  # modulo 2^64, as every uint64 operation here
    z += np.uint64(key)
    z ^= z >> np.uint64(30)
    z *= np.uint64(SPLITMIX_MIX[0])
    z ^= z >> np.uint64(27)
    z *= np.uint64(SPLITMIX_MIX[1])
    z ^= z >> np.uint64(31)
    return z


def normal_key(rng: np.random.Generator) -> int:
    """The 64-bit key of a frame's normal bins: one raw draw of the frame's generator."""
    return int(rng.bit_generator.random_raw())


def normal_bins(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n,) uint16: each pixel's normal bin, 16 bits each of a counter-based stream keyed by one 64-bit draw of ``rng``.

    The stream is SplitMix64 (:func:`splitmix_words`), pixel 4k + j taking bits 16j .. 16j + 15
    of word k: what one draw of the frame's generator keys, computed by the compiled kernel
    where there is one (several times faster than the generator's own words) or by numpy,
    the same bits either way.  SplitMix64 passes BigCrush on counters like these.
    """
    key = normal_key(rng)
    count = (n + 3) // 4
    if jit.enabled():
        words = np.empty(count, dtype=np.uint64)
        kernels.kernel("splitmix_words")(np.uint64(key), words)
    else:
        words = splitmix_words(key, count)
    return words.astype("<u8", copy=False).view("<u2")[:n]


def outer_bin_values(rng: np.random.Generator, raw: np.ndarray, tail: np.ndarray) -> np.ndarray:
    """float32: the exact normal draws of the pixels ``tail`` (sorted flat indices) whose bin ``raw`` is an outer one."""
    if not tail.size:
        return np.zeros(0, dtype=np.float32)
    values = []  # a handful a frame: Python floats, no numpy pass per step
    for b, v in zip(raw[tail].tolist(), rng.random(tail.size).tolist()):
        z = _STD_NORMAL.inv_cdf((1.0 - v) / NORMAL_BINS)  # the lowest bin's exact draw: u in (0, 1/N]
        values.append(z if b == 0 else -z)
    return np.array(values, dtype=np.float32)


def normal_at(raw: np.ndarray, tail: np.ndarray, values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """float32: :func:`normal_field`'s values at flat indices ``idx``, from :func:`normal_bits`' draws (no dense table pass)."""
    bins = raw.take(idx)
    z = normal_table().take(bins)
    if tail.size:
        hit = np.flatnonzero((bins + np.uint16(1)) <= np.uint16(1))  # an outer bin (0 or N - 1: uint16 wraps)
        if hit.size:
            z[hit] = values[np.searchsorted(tail, idx[hit])]
    return z


def normal_field(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n standard normal draws (float32) and the indices of those from the two outermost bins.

    16 random bits per value (:func:`normal_bins`: SplitMix64 words keyed by one draw of the
    generator) pick one of NORMAL_BINS equal-probability bins, whose mean (:func:`normal_table`) is the value:
    every bin has its exact probability and mean, and within the inner bins (|z| < 4.17)
    the value is within a bin's width of the exact draw (3e-5 sigma at the centre, 0.0034
    sigma at 3 sigma).  The two outermost bins (|z| > 4.17, 1 in 32768) are drawn exactly
    by inverse transform from one more uniform each.  About 5x faster than
    ``Generator.standard_normal`` at 512 x 512.  Below NORMAL_TABLE_MIN values (where the
    draw costs little) it is ``Generator.standard_normal`` itself, exact, as before.
    """
    if n < NORMAL_TABLE_MIN:
        return rng.standard_normal(n, dtype=np.float32), np.zeros(0, dtype=np.int64)
    raw, tail, values = normal_bits(rng, n)
    z = np.take(normal_table(), raw, mode="wrap")  # every uint16 is an index of the table (wrap: no bounds work)
    z[tail] = values
    return z, tail


_PLANS: dict[tuple, dict[str, Any]] = {}


def dead_mask(sensor: Sensor, patterns: dict[str, np.ndarray] | None, h: int, w: int) -> np.ndarray | None:
    """(h, w) bool: the dead pixels and dead columns of this sensor and camera; None where it has none."""
    if patterns is None or (sensor.dead_pixel_fraction <= 0 and sensor.dead_columns <= 0):
        return None
    mask = np.zeros((h, w), dtype=bool)
    if sensor.dead_pixel_fraction > 0:
        mask |= patterns["dead"] < sensor.dead_pixel_fraction
    if sensor.dead_columns > 0:
        mask[:, patterns["dead_order"][:sensor.dead_columns]] = True
    return mask


def _background_plan(sensor: Sensor, patterns: dict[str, np.ndarray] | None, h: int, w: int) -> dict[str, Any]:
    """The frame-independent part of :func:`apply_sensor` of one sensor and camera (cached): maps in e- and in ADU.

    ``bg``: the dark signal (DSNU, hot pixels; 0 at dead pixels), flat; ``mean``: the ADU of
    a pixel with no scene light before read noise, plus 0.5 (rounding by truncation);
    ``sd``: its noise in ADU (dark shot noise and read noise); ``safe``: no such pixel can
    leave 0..adc_max within the normal table's inner bins.
    """
    key = (sensor, None if patterns is None else id(patterns), h, w)
    plan = _PLANS.get(key)
    if plan is not None and plan["patterns"] is patterns:
        return plan
    gain_map = None
    if sensor.prnu > 0 and patterns is not None:
        gain_map = np.maximum(1.0 + np.float32(sensor.prnu) * patterns["prnu"], 0.0).ravel()
    dark = np.float32(sensor.dark_e_s * sensor.exposure_s)
    if patterns is not None and sensor.dsnu > 0:
        bg = np.maximum(dark * (1.0 + np.float32(sensor.dsnu) * patterns["dsnu"]), 0.0).ravel()
    else:
        bg = np.full(h * w, dark, dtype=np.float32)
    if patterns is not None and sensor.hot_fraction > 0:
        bg[np.flatnonzero(patterns["hot"] < sensor.hot_fraction)] += np.float32(sensor.hot_dark_e_s * sensor.exposure_s)
    bg_max = float(bg.max()) if bg.size else 0.0
    mask = dead_mask(sensor, patterns, h, w)
    dead = None if mask is None else np.flatnonzero(mask)
    if dead is not None:
        bg[dead] = 0.0  # a dead pixel collects nothing: read noise only
    read2 = np.float32(sensor.read_noise_e) ** 2
    inv_gain = np.float32(1.0 / sensor.gain_e_per_adu)
    offset = np.full(w, np.float32(sensor.bias_adu) + np.float32(0.5), dtype=np.float32)
    if patterns is not None and sensor.column_offset_adu > 0:
        offset += np.float32(sensor.column_offset_adu) * patterns["column"]
    mean = (bg.reshape(h, w) * inv_gain + offset[None, :]).ravel()
    sd = np.sqrt(bg + read2) * inv_gain
    zb = normal_table() is not None and _NORMAL["body_max"]
    safe = bool(mean.size == 0 or (float((mean - sd * zb).min()) >= 0.0 and float((mean + sd * zb).max()) < sensor.adc_max + 1.0))
    flat_dead = None if mask is None else mask.ravel()
    stray_gain = gain_map  # what stray light is multiplied by: the PRNU, 0 on dead pixels (None: 1 everywhere)
    if dead is not None:
        stray_gain = np.ones(h * w, dtype=np.float32) if gain_map is None else gain_map.copy()
        stray_gain[dead] = 0.0
    plan = {"patterns": patterns, "gain_map": gain_map, "gain_max": 1.0 if gain_map is None else float(gain_map.max()),
            "bg": bg, "bg_max": bg_max, "dead": dead, "dead_mask": flat_dead,
            "stray_gain": stray_gain, "stray_adu": None if stray_gain is None else stray_gain * inv_gain,
            "var_adu": sd * sd, "var_adu_max": float((sd * sd).max()) if sd.size else 0.0,
            "mean_min": float(mean.min()) if mean.size else 0.0, "mean_max": float(mean.max()) if mean.size else 0.0,
            "read2": read2, "inv_gain": inv_gain, "offset": offset, "offset_map": np.tile(offset, h), "mean": mean, "sd": sd,
            "safe": safe, "noisy": bool(sd.max() > 0)}
    if len(_PLANS) > 8:
        _PLANS.clear()
    _PLANS[key] = plan
    return plan


CODE_STEPS_MAX = 8
"""A camera whose background can step over more output codes than this within the normal table's inner bins is developed after the frame."""


def _background_adu(z: np.ndarray, sd: np.ndarray, mean: np.ndarray, safe: bool, adc_max: int) -> np.ndarray:
    """uint16 ADU of background pixels: mean + sd x z, truncated (``mean`` holds the + 0.5 of rounding); clipped unless ``safe``.

    The one copy of the dense pass's arithmetic, which :func:`_code_steps` bisects against
    (the developed frames are bit for bit the ADU's only if both run these very operations).
    ``z`` is overwritten.
    """
    np.multiply(z, sd, out=z)
    if safe:  # no pixel can leave 0..adc_max: truncated as by astype, in the same pass
        adu = np.empty(z.size, dtype=np.uint16)
        np.add(z, mean, out=adu, casting="unsafe")
        return adu
    z += mean
    np.maximum(z, 0.0, out=z)
    np.minimum(z, np.float32(adc_max), out=z)
    return z.astype(np.uint16)


def _background_codes(plan: dict[str, Any], sensor: Sensor, develop: np.ndarray, z: np.ndarray,
                      idx: np.ndarray | None = None) -> np.ndarray:
    """The output codes of background pixels (all, or flat indices ``idx``) for normal values ``z``, as the dense pass computes them.

    The same float32 operations as :func:`apply_sensor`'s dense pass with no stray light
    (mean + sd x z, truncated; clipped where the plan is not ``safe``), then
    ``develop``'s code of the ADU.  ``z`` is overwritten.
    """
    sd, mean = (plan["sd"], plan["mean"]) if idx is None else (plan["sd"][idx], plan["mean"][idx])
    return develop.take(_background_adu(z, sd, mean, plan["safe"], sensor.adc_max), mode="wrap")


def _code_steps(plan: dict[str, Any], sensor: Sensor, develop: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], np.ndarray] | None:
    """Each background pixel's output code as a step function of its normal bin (cached in the plan), or None.

    The dense pass maps a pixel's bin k (1 .. NORMAL_BINS - 2; the two outer bins are
    drawn exactly and computed with the exact pixels) through mean + sd x table[k],
    truncation and the development table ``develop``: a non-decreasing function of k,
    since the table is increasing.  So it is ``base + sum_j (k >= step_j)``, with
    ``base`` the code at k = 1 and ``step_j`` the first bin that reaches ``base + j``
    (NORMAL_BINS - 1 where it never does), found by bisection against that very
    arithmetic: the frame's background codes come out bit for bit as developing its ADU,
    from one comparison per step instead of three passes and two table look-ups.
    Returns (base, steps, wide): ``wide``, the pixels that span more than CODE_STEPS_MAX
    codes (hot pixels near a steep part of the curve), which each frame computes by the
    dense pass's arithmetic instead.  Built on a plan's second request (a randomised
    sensor, whose plan is new every sample, never pays the bisection); None before that,
    for small frames, and where more than 1/64 of the pixels are wide.
    """
    cache = plan.setdefault("code_steps", {})
    key = id(develop)
    if key in cache and cache[key][0] is develop:
        return cache[key][1]
    n = plan["mean"].size
    plan["code_requests"] = plan.get("code_requests", 0) + 1
    if n < NORMAL_TABLE_MIN or plan["code_requests"] < 2:
        return None
    table = normal_table()

    def code_at(bins: np.ndarray) -> np.ndarray:
        return _background_codes(plan, sensor, develop, table.take(bins))

    first = np.ones(n, dtype=np.uint16)
    base = code_at(first)
    span = code_at(np.full(n, NORMAL_BINS - 2, dtype=np.uint16)).astype(np.int32) - base
    wide = np.flatnonzero(span > CODE_STEPS_MAX)
    result = None
    if wide.size <= n // 64:
        steps = []
        for j in range(1, min(int(span.max(initial=0)), CODE_STEPS_MAX) + 1):
            target = base.astype(np.int32) + j
            lo = first.astype(np.int32)  # below the step (the code at lo < target)
            hi = np.full(n, NORMAL_BINS - 1, dtype=np.int32)  # at or past it (NORMAL_BINS - 1: never within the inner bins)
            while int((hi - lo).max()) > 1:
                mid = (lo + hi) >> 1
                reached = code_at(mid.astype(np.uint16)) >= target
                hi = np.where(reached, mid, hi)
                lo = np.where(reached, lo, mid)
            steps.append(hi.astype(np.uint16))
        result = (base, steps, wide)
    cache[key] = (develop, result)
    return result


def _developed_background(steps: tuple[np.ndarray, list[np.ndarray], np.ndarray], raw: np.ndarray) -> np.ndarray:
    """(n,) uint8: the background codes of a frame whose normal bins are ``raw``, from :func:`_code_steps` (wide pixels not yet set)."""
    base, thresholds, _ = steps
    out = base.copy()
    reached = np.empty(raw.size, dtype=bool)
    for step in thresholds:
        np.greater_equal(raw, step, out=reached)
        out += reached.view(np.uint8)
    return out


PixelValues = tuple[np.ndarray, np.ndarray]
"""Distinct flat pixel indices (int64) and float32 values there."""

NO_PIXELS: PixelValues = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32))


def apply_pixel_changes(flat: np.ndarray, removed: PixelValues, added: PixelValues) -> np.ndarray:
    """A flat float32 image with light removed (floored at 0) at ``removed``'s pixels, then added at ``added``'s; in place."""
    lit, values = removed
    if lit.size:
        flat[lit] = np.maximum(flat[lit] - values, np.float32(0.0))
    lit, values = added
    if lit.size:
        flat[lit] += values
    return flat


@dataclass(frozen=True)
class SparseImage:
    """A linear image of ``shape`` (H, W) that is zero except at the distinct flat indices ``index``, float32 ``values`` there.

    What the reference renderer's lit pixels give; :func:`apply_sensor` takes it as it is with
    the compiled kernels (no dense megabyte a frame) and densifies it otherwise.  ``removed``
    and ``added``: light taken away (floored at 0) and then added on other lists of pixels
    (the sensor's missing and false stars, :func:`starnav.sensor.render.sky_changes`), part
    of the image (:func:`apply_pixel_changes`), read by the compiled passes as lists too.
    """

    shape: tuple[int, int]
    index: np.ndarray
    values: np.ndarray
    removed: PixelValues = NO_PIXELS
    added: PixelValues = NO_PIXELS

    def changed(self) -> bool:
        """Whether light is removed or added on top of ``index``'s values."""
        return bool(self.removed[0].size or self.added[0].size)

    def dense(self) -> np.ndarray:
        """The (H, W) float32 image."""
        img = np.zeros(self.shape[0] * self.shape[1], dtype=np.float32)
        img[self.index] = self.values
        return apply_pixel_changes(img, self.removed, self.added).reshape(self.shape)

    def lit(self) -> PixelValues:
        """The image's non-zero pixels (distinct flat indices; sorted where light was removed or added) and their values."""
        if not self.changed():
            return np.asarray(self.index, dtype=np.int64), np.asarray(self.values, dtype=np.float32)
        if jit.enabled():
            return convolve_lit(self, _IDENTITY_TAP)
        flat = self.dense().reshape(-1)
        q = np.flatnonzero(flat)
        return q, flat[q]


_IDENTITY_TAP = np.ones((1, 1), dtype=np.float32)


_NO_STRAY = np.zeros(0, dtype=np.float32)
_NO_DEAD = np.zeros(0, dtype=bool)
_NO_LIT = np.zeros(0, dtype=np.int64)
_NO_FACTORS = (_NO_STRAY,) * 4
_NO_PSF = (_NO_STRAY, _NO_LIT, _NO_LIT, _NO_STRAY, _NO_STRAY)
"""No image for the exact pass's optics-PSF look-up (:func:`starnav.sensor.kernels._scene_lookup`): the lit pixels' list serves."""
_IDENTITY_ADU = np.arange(65536, dtype=np.uint16)
TAIL_SLOTS = 256
"""Outer-bin pixels the compiled background pass lists itself (8 expected at 512 x 512); more are found again by numpy."""


def compiled_table(develop: np.ndarray | None) -> np.ndarray:
    """The table the compiled kernels map ADU through: the 8-bit development table, or the identity (ADU out)."""
    return _IDENTITY_ADU if develop is None else develop


def clamped_normal_table() -> np.ndarray:
    """:func:`normal_table` with the outer bins' values replaced by their inner neighbours' (the compiled background pass's)."""
    if "clamped" not in _NORMAL:
        table = normal_table().copy()
        table[0], table[-1] = table[1], table[-2]
        _NORMAL["clamped"] = table
    return _NORMAL["clamped"]


def _compiled_background(rng: np.random.Generator, h: int, w: int, mean: np.ndarray | None, sd: np.ndarray | None, safe: bool,
                         adc_max: int, develop: np.ndarray | None,
                         stray: "tuple[SeparableStray, np.ndarray, np.ndarray, np.float32, np.ndarray, np.ndarray, np.ndarray] | None" = None,
                         lit: tuple[np.ndarray, np.ndarray, np.float32] | None = None,
                         psf: "tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.float32, np.float32] | None" = None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(bins, frame, outer-bin pixels, PSF pixels over the threshold): :func:`normal_bins`' draw and every pixel's background code
    (or ADU) by the compiled kernel.

    The frame holds, at each pixel, what the dense pass (:func:`_background_adu`, then
    ``develop``) gives for its bin; the outer-bin pixels (``tail``, sorted) are left for the
    exact pass.  With ``develop``: uint8 codes laid out as PNG scanlines (H, 1 + W), each
    row after its filter byte 0 (what :func:`starnav.sensor.render.png_from_codes` writes
    as it is); else uint16 ADU (H, W).  ``stray``: (its factors, ADU per e- of stray light
    (empty: 1 / gain), 1 / gain, the plan's ``var_adu`` and ``mean``, the flat map to fill)
    instead of ``mean`` and ``sd``: the background's maps with the stray light made row by
    row in the same pass (:func:`starnav.sensor.kernels._stray_background_codes`), the map filled.
    ``lit``: (flat indices in increasing order, their scene e-, 1 / gain): the lit pixels,
    coded in the same pass after their row, as :func:`starnav.sensor.kernels._scene_codes` would
    (``mean`` and ``sd`` then the background's maps without stray light).  ``psf``: (the
    linear image, flat; the optics PSF's dys, dxs, weights; the electrons per unit; the
    threshold; 1 / gain): the scene convolved and coded in the same pass
    (:func:`starnav.sensor.kernels._psf_background_codes`), its pixels above the threshold returned
    (else none).
    """
    n = h * w
    raw = normal_bins(rng, n)
    table_out = compiled_table(develop)
    stride = w + 1 if develop is not None else w
    frame = np.empty((h, stride), dtype=table_out.dtype)
    if develop is not None:
        frame[:, 0] = 0  # filter type None
    slots = np.empty(TAIL_SLOTS, dtype=np.int64)
    q, lam = (_NO_LIT, _NO_STRAY) if lit is None else lit[:2]
    over = _NO_LIT
    if psf is not None:
        image, dys, dxs, kvs, resp, threshold, lit_gain = psf
        over = _buffer("psf_over", n, np.int64)
        if stray is None:
            count, n_over = kernels.kernel("psf_background_codes")(
                raw, clamped_normal_table(), mean, sd, _NO_STRAY, _NO_STRAY, _NO_STRAY, _NO_STRAY, _NO_STRAY, _NO_STRAY, _NO_STRAY,
                np.float32(lit_gain), int(adc_max), table_out, w, stride, frame.reshape(-1), slots, image, dys, dxs, kvs, resp,
                np.float32(threshold), over)
        else:
            factors, stray_adu, inv_gain, var_adu, base_mean, _ = stray
            count, n_over = kernels.kernel("psf_background_codes")(
                raw, clamped_normal_table(), _NO_STRAY, _NO_STRAY, factors.grad_x, factors.grad_y, factors.glow_x, factors.glow_y,
                stray_adu, var_adu, base_mean, inv_gain, int(adc_max), table_out, w, stride, frame.reshape(-1), slots, image, dys,
                dxs, kvs, resp, np.float32(threshold), over)
        over = over[:n_over]
    elif stray is None:
        count = kernels.kernel("background_codes")(raw, clamped_normal_table(), mean, sd, bool(safe), int(adc_max), table_out,
                                                   w, stride, frame.reshape(-1), slots, q, lam,
                                                   np.float32(1.0) if lit is None else lit[2])
    else:
        factors, stray_adu, inv_gain, var_adu, base_mean, light = stray
        count = kernels.kernel("stray_background_codes")(
            raw, clamped_normal_table(), factors.grad_x, factors.grad_y, factors.glow_x, factors.glow_y, stray_adu, inv_gain,
            var_adu, base_mean, bool(safe), int(adc_max), table_out, stride, frame.reshape(-1), slots, light, q, lam)
    tail = slots[:count] if count <= TAIL_SLOTS else np.flatnonzero((raw + np.uint16(1)) <= np.uint16(1))
    return raw, frame, tail, over


def apply_sensor(signal: np.ndarray, sensor: Sensor, zero_point_mag: float, fov_deg: float, rng: np.random.Generator,
                 patterns: dict[str, np.ndarray] | None = None, stray: "np.ndarray | SeparableStray | None" = None,
                 cosmic: np.ndarray | None = None, camera: Any = None, support: np.ndarray | None = None,
                 develop: np.ndarray | None = None) -> np.ndarray:
    """ADU frame (H, W) uint16 of a linear luminance image (H, W) in the renderers' unit (zero-point star = 1.0 total).

    ``develop``: an 8-bit development table (uint8, one code per uint16 ADU value); the
    frame is then returned as its codes (H, W) uint8, ``develop[adu]`` bit for bit (the
    background's codes straight from the normal draw's bins where the camera allows,
    :func:`_code_steps`; with the compiled kernels, a view of PNG scanlines whose filter
    bytes are 0, :func:`starnav.sensor.render.png_from_codes`' input as it is).

    ``camera``: the rig camera (:class:`starnav.geometry.frames.CameraModel`) the image is from; its
    size, focal lengths and lens give the vignetting and the motion smear (default: a
    square pinhole image of ``fov_deg``, as the seed's cameras).  ``support``: flat indices
    outside which ``signal`` is zero, or (those indices, ``signal``'s float32 values there)
    (a hint; default found from the image).  ``signal`` may be a :class:`SparseImage` (the
    generator's lit pixels, with the sensor's missing and false stars as lists), read as
    it is by the compiled passes; ``stray`` the stray light's map (H, W) in e- or its
    :class:`SeparableStray` factors, which the compiled background pass reads row by row.

    Order: optics PSF, motion smear, vignetting, stray light, PRNU, dark current
    (DSNU, hot pixels), Poisson shot noise, cosmic rays, full well and blooming, dead
    pixels/columns, read noise, gain, bias and column offsets, rounding and clipping.
    The background's shot noise (dark, stray light) is drawn together with the read
    noise as one Gaussian of the same mean and variance (:func:`normal_field`), after the
    full well (a background pixel is far below it): the same first two moments, a
    fraction of the cost.  The scene's shot noise joins that Gaussian where it would
    skew the pixel by at most SKEW_MAX (0.141, a Poisson of mean 50's; every pixel of
    a sensor with read^2 >= 7.41 e^2) and is an exact Poisson count elsewhere.

    The model is computed where it differs from pixel to pixel within a frame: the
    background's mean and noise in ADU are fixed maps of the sensor and camera (cached;
    stray light, separable in x and y, joins them row by row), so a frame is one dense pass
    (mean + sd x normal draw, truncated), the scene's pixels by the same Gaussian with
    their light added (a small optics PSF convolved on them alone,
    :func:`convolve_sparse`, :func:`convolve_electrons`), and the exact model (cosmic rays, Poisson counts, the full
    well, blooming along the columns (on windows of rows its spill reaches), dead pixels, clipping) on the pixels that may
    need it: those whose light may reach the full well, cosmic-ray samples, the normal
    draw's outer bins, Poisson-drawn pixels.  With a small optics PSF, where no pixel needs
    an exact Poisson count and every pixel goes through the background pass (a noisy sensor,
    or stray light from its factors), the compiled kernels convolve the scene inside that
    pass, row by row (:func:`starnav.sensor.kernels._psf_background_codes`: no list of lit pixels;
    the same codes), and such a frame stays on this path however many pixels are lit.
    Otherwise a scene lit on more than half of the pixels, and always motion smear, an
    optics PSF of more than DIRECT_CONVOLVE_TAPS taps (FFT) or a background above the full
    well, takes :func:`apply_sensor_dense`, the same model pass by pass (the same random
    draws in the same order: equal up to float rounding).
    """
    h, w = signal.shape
    if camera is not None and (camera.width, camera.height) != (w, h):
        raise ValueError(f"camera {camera.name} is {camera.width}x{camera.height} px, the image {w}x{h}")
    kernel = psf_kernel(sensor)
    dense_scene = any(sensor.rate_deg_s) or (kernel is not None and np.count_nonzero(kernel) > DIRECT_CONVOLVE_TAPS)
    n = h * w
    sparse = isinstance(signal, SparseImage)
    if sparse:  # kept sparse only where the compiled passes read the lit pixels from their list
        if dense_scene or n < NORMAL_TABLE_MIN or not jit.enabled():
            support = None if signal.changed() else (signal.index, signal.values)
            signal, sparse = signal.dense(), False
        elif kernel is None:
            support = signal.lit()
    img = None if sparse else np.asarray(signal, dtype=np.float32)
    plan = _background_plan(sensor, patterns, h, w)
    if stray is None:
        stray_max = 0.0
    elif isinstance(stray, SeparableStray):  # its bound, from the factors
        if stray.shape != (h, w):
            raise ValueError(f"stray light is {stray.shape[1]}x{stray.shape[0]} px, the image {w}x{h}")
        stray_max = stray.bound() * plan["gain_max"]
    else:
        stray_max = float(stray.max()) * plan["gain_max"]
    # the scene, on its support: expected photo-electrons (through the vignetting and the PRNU; none on dead pixels)
    packed = _response(plan, sensor, zero_point_mag, fov_deg, camera, h, w)
    full = np.float32(sensor.full_well_e)
    may_fill = full - np.float32(plan["bg_max"] + stray_max)  # scene e- above which a pixel may reach the full well
    compiled_lit = jit.enabled() and n >= NORMAL_TABLE_MIN  # the kernels read the scene pixels' electrons
    # a frame whose scene needs no list of its lit pixels (no exact Poisson counts, a background pass that codes every pixel):
    # compiled, its optics PSF is convolved inside the background pass; any path then codes it without the dense model's switch
    psf_in_pass = (kernel is not None and not dense_scene and n >= NORMAL_TABLE_MIN and plan["read2"] >= SHOT_EXACT_MIN_VAR
                   and (plan["noisy"] or stray is not None) and (stray is None or isinstance(stray, SeparableStray)))
    psf_compiled = psf_in_pass and compiled_lit
    q = lam = None
    lit_sorted = False  # the lit pixels q in increasing order (the convolution's), coded by the background pass then
    if not dense_scene and not psf_compiled:
        if kernel is not None and compiled_lit:  # a small optics PSF on the scene's support, with the electrons there
            # views of the scratch buffers: no other convolution runs before this frame is done
            q, lam, over = convolve_electrons(signal if sparse else img, kernel, _response_map(packed), may_fill, views=True)
            lit_sorted = True
        elif kernel is not None:  # the same sums as convolve()'s
            q, sig = convolve_lit(signal if sparse else img, kernel)
        else:
            flat = None if sparse else img.ravel()
            if isinstance(support, tuple):  # the indices and the values there
                q, sig = np.asarray(support[0], dtype=np.int64), np.asarray(support[1], dtype=np.float32)
            else:
                q = np.flatnonzero(flat != 0) if support is None else np.asarray(support, dtype=np.int64)
                sig = flat[q]
        dense_scene = q.size > n // 2 and not psf_in_pass
    if dense_scene or plan["bg_max"] + stray_max > sensor.full_well_e:
        adu = apply_sensor_dense(signal.dense() if sparse else np.asarray(signal, dtype=np.float32), sensor, zero_point_mag, fov_deg, rng, patterns, stray,
                                 cosmic, camera)
        return adu if develop is None else develop.take(adu, mode="wrap")
    factors = None  # the stray light's factors, where the compiled background pass makes its map and maps with it
    if isinstance(stray, SeparableStray):
        if compiled_lit:
            factors, stray = stray, _buffer("stray", n)  # the map: filled by the background pass
        else:
            stray = stray.dense()
    inv_gain, read2, dead = plan["inv_gain"], plan["read2"], plan["dead"]
    if stray is None:
        bg_at = plan["bg"].take  # the background's e- at flat indices
        mean, sd, safe = plan["mean"], plan["sd"], plan["safe"]
    else:  # the stray light (through the PRNU, none on dead pixels) joins the background: its ADU mean and sd this frame
        stray_flat = np.asarray(stray, dtype=np.float32).ravel()
        stray_gain, plan_bg = plan["stray_gain"], plan["bg"]
        stray_at = stray_flat.take if factors is None else factors.at  # the map is made after the first look-ups

        def bg_at(idx: np.ndarray) -> np.ndarray:
            v = stray_at(idx)
            if stray_gain is not None:
                v *= stray_gain[idx]
            v += plan_bg[idx]
            return v

        if factors is not None:  # made in the background pass
            mean = sd = None
        elif jit.enabled():  # the passes below in one
            mean, sd = np.empty(n, dtype=np.float32), np.empty(n, dtype=np.float32)
            kernels.kernel("stray_background")(stray_flat, _NO_STRAY if stray_gain is None else plan["stray_adu"], inv_gain,
                                               plan["var_adu"], plan["mean"], mean, sd)
        else:
            mean = stray_flat * (inv_gain if stray_gain is None else plan["stray_adu"])  # the stray light in ADU
            sd = mean * inv_gain
            sd += plan["var_adu"]
            np.sqrt(sd, out=sd)
            mean += plan["mean"]
        stray_adu = stray_max * float(inv_gain)
        sd_max = math.sqrt(plan["var_adu_max"] + stray_adu * float(inv_gain))
        zb = float(_NORMAL["body_max"])
        safe = plan["mean_min"] - zb * sd_max >= 0.0 and plan["mean_max"] + stray_adu + zb * sd_max < sensor.adc_max + 1.0
    rows = None
    if psf_compiled:  # those that may reach the full well come from the background pass
        exact_parts = []
    elif lam is not None:  # from the convolution
        exact_parts = [over]
    elif compiled_lit:  # per scene pixel: its electrons
        lam, over = np.empty(q.size, dtype=np.float32), np.empty(q.size, dtype=np.int64)
        exact_parts = [over[:kernels.kernel("lit_electrons")(q, sig, _response_map(packed), may_fill, lam, over)]]
    else:  # electrons per unit, the background's ADU mean and variance, the stray gain: one gather
        rows = _gather_rows(packed, q)
        lam = sig * rows[:, 0]
        np.maximum(lam, 0.0, out=lam)
        exact_parts = [q[np.flatnonzero(lam > may_fill)]]
    bright = shot_exact(lam, bg_at(q) + read2, float(read2)) if read2 < SHOT_EXACT_MIN_VAR else _NO_LIT
    # the scene's e- (mean, or the Poisson count) and its share of the Gaussian variance at any pixel: from the image
    # (no optics PSF, no count drawn), looked up in the sorted support (an optics PSF's) or from scratch maps (counts
    # drawn; zeroed again below)
    signal_e = var_e = None
    if bright.size:
        signal_e = _scratch("signal", n)
        var_e = signal_e
    cosmic_e = None
    cos_idx = np.zeros(0, dtype=np.int64)
    psf_on_scratch = False  # the sparse image put on the image scratch (cleared below)
    try:
        if signal_e is not None:
            signal_e[q] = lam
        if bright.size:  # exact Poisson counts where the Gaussian would drop a skewness above SKEW_MAX
            var_e = _scratch("variance", n)
            var_e[q] = lam
            qb = q[bright]
            signal_e[qb] = rng.poisson(lam[bright]).astype(np.float32)
            var_e[qb] = 0.0
            exact_parts.append(qb)
        if signal_e is None and kernel is None and sparse:  # lam where idx is lit, 0 elsewhere (the values below)

            def scene_at(idx: np.ndarray) -> np.ndarray:
                v = np.empty(idx.size, dtype=np.float32)
                kernels.kernel("sparse_lookup")(q, lam, idx, _marks(n), v)
                return v

            var_at = scene_at
        elif signal_e is None and kernel is None:
            resp = packed[:, 0]

            def scene_at(idx: np.ndarray) -> np.ndarray:
                v = flat[idx] * resp[idx]
                return np.maximum(v, 0.0, out=v)

            var_at = scene_at
        elif signal_e is None:  # q: convolve_sparse's sorted indices

            def scene_at(idx: np.ndarray) -> np.ndarray:
                pos = np.minimum(np.searchsorted(q, idx), max(q.size - 1, 0))
                return np.where(q[pos] == idx, lam[pos], np.float32(0.0)) if q.size else np.zeros(idx.size, np.float32)

            var_at = scene_at
        else:
            scene_at, var_at = signal_e.take, var_e.take
        # the cosmic-ray samples and the normal draw's outer bins also take the exact model
        if cosmic is None:  # ``cosmic``: a given hit map (e-) instead of a draw
            tracks = cosmic_tracks(rng, sensor, w, h)
        else:
            cidx = np.flatnonzero(np.asarray(cosmic).ravel())
            tracks = [(cidx, np.asarray(cosmic, dtype=np.float32).ravel()[cidx])]
        if tracks:
            cosmic_e = _scratch("cosmic", n)
            for cidx, value in tracks:
                np.add.at(cosmic_e, cidx, value)  # as cosmic_rays() sums them
            cos_idx = np.concatenate([t[0] for t in tracks]).astype(np.int64, copy=False)
            exact_parts.append(cos_idx)
        gauss_lam = np.delete(lam, bright) if bright.size else lam  # the scene's shot noise in the Gaussian
        steps = None
        compiled = None  # the frame, background pixels done, from the compiled kernel
        lit_in_pass = False  # the lit pixels coded by that kernel too
        if plan["noisy"] or stray is not None or bool(gauss_lam.max(initial=0.0) > 0):
            if n >= NORMAL_TABLE_MIN and jit.enabled():  # the same bins and values, the background's codes in one pass
                lit_in_pass = lit_sorted and (stray is None or factors is not None)  # else the scene pass below codes them
                # the stray light's map is kept where the scene pass reads it; else the exact pass computes it from the factors
                with_stray = None if factors is None else (factors, _NO_STRAY if stray_gain is None else plan["stray_adu"], inv_gain,
                                                           plan["var_adu"], plan["mean"],
                                                           _NO_STRAY if lit_in_pass or psf_compiled else stray_flat)
                psf = None
                if psf_compiled:  # the linear image, flat, for the pass's convolution and the exact pass's look-ups
                    if sparse:
                        image = _scratch(IMAGE_SCRATCH, n)
                        psf_on_scratch = True
                        kernels.kernel("scatter_image")(np.asarray(signal.index, dtype=np.int64),
                                                        np.asarray(signal.values, dtype=np.float32), *signal.removed, *signal.added,
                                                        image)
                    else:
                        image = np.ascontiguousarray(img).reshape(-1)
                    psf = (image, *tap_arrays(kernel), _response_map(packed), may_fill, inv_gain)
                raw, compiled, tail, psf_over = _compiled_background(rng, h, w, mean, sd, safe, sensor.adc_max, develop, with_stray,
                                                                     (q, lam, inv_gain) if lit_in_pass else None, psf)
                if psf_compiled:
                    exact_parts.append(psf_over)
                tail_values = outer_bin_values(rng, raw, tail)
            elif develop is not None and stray is None:
                steps = _code_steps(plan, sensor, develop)
            if compiled is None and steps is None:
                z, tail = normal_field(rng, n)
                z_at = z.take
            else:  # the normal values only where needed, from the bins (the background is coded from them)
                if compiled is None:
                    raw, tail, tail_values = normal_bits(rng, n)

                def z_at(idx: np.ndarray) -> np.ndarray:
                    return normal_at(raw, tail, tail_values, idx)
            exact_parts.append(tail)
        else:
            z = np.zeros(n, dtype=np.float32)
            z_at = z.take
        # the exact model: charge, the full well and blooming, dead pixels
        def charge(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """Mean charge (e-) and its Gaussian variance (with the read noise) at flat pixel indices."""
            b = bg_at(idx)
            scene = scene_at(idx)
            mean = b + scene
            if cosmic_e is not None:
                mean += cosmic_e[idx]
            v = b + (scene if var_at is scene_at else var_at(idx))
            v += read2
            return mean, v

        uq = sorted_distinct(exact_parts)
        if compiled is not None and (sparse or psf_compiled) and signal_e is None:  # the lit pixels, then the exact ones, compiled
            table_out = compiled_table(develop)
            flat_out = compiled.reshape(-1)
            if not lit_in_pass and not psf_compiled:
                kernels.kernel("scene_codes")(q, lam, plan["mean"], plan["sd"], _NO_STRAY if stray is None else stray_flat,
                                              _NO_STRAY if plan["stray_adu"] is None else plan["stray_adu"], inv_gain,
                                              sensor.adc_max, raw, clamped_normal_table(), table_out, w, compiled.shape[1], flat_out)
            from_factors = factors is not None and (lit_in_pass or psf_compiled)  # no map was made
            kernels.kernel("exact_codes")(
                uq, plan["bg"], _NO_STRAY if stray is None or from_factors else stray_flat,
                _NO_STRAY if stray is None or stray_gain is None else stray_gain,
                (factors.grad_x, factors.grad_y, factors.glow_x, factors.glow_y) if from_factors else _NO_FACTORS,
                _NO_LIT if psf_compiled else q, _NO_STRAY if psf_compiled else lam, _marks(n), psf[:5] if psf_compiled else _NO_PSF,
                _NO_STRAY if cosmic_e is None else cosmic_e, read2, full, float(sensor.full_well_e), bool(sensor.blooming), h, w,
                _NO_DEAD if plan["dead_mask"] is None else plan["dead_mask"], raw, clamped_normal_table(), tail, tail_values, inv_gain,
                plan["offset_map"], sensor.adc_max, table_out, compiled.shape[1], flat_out)
            return compiled[:, compiled.shape[1] - w:]
        e, var = charge(uq)
        over = e > full
        if sensor.blooming and over.any():  # the over-full columns' rows that their spill reaches, bloomed, join the exact pixels
            uq, e, var = bloom_windows(uq, e, var, charge, h, w, float(sensor.full_well_e))
        else:
            np.minimum(e, full, out=e)
    finally:  # the scratch maps go back all zero
        if psf_on_scratch:
            kernels.kernel("clear_image")(np.asarray(signal.index, dtype=np.int64), signal.removed[0], signal.added[0],
                                          _scratch(IMAGE_SCRATCH, n))
        if signal_e is not None:
            signal_e[q] = 0.0
        if var_e is not signal_e:
            var_e[q] = 0.0
        if cosmic_e is not None:
            cosmic_e[cos_idx] = 0.0
    if dead is not None:
        is_dead = plan["dead_mask"][uq]
        e[is_dead] = 0.0
        var[is_dead] = read2
    exact = np.sqrt(var)
    exact *= z_at(uq)
    exact += e
    exact *= inv_gain
    exact += plan["offset_map"][uq]
    np.clip(exact, 0.0, np.float32(sensor.adc_max), out=exact)
    if compiled is not None:  # the scene's pixels by the compiled kernel (the arithmetic below), then the exact ones
        table_out = compiled_table(develop)
        if not lit_in_pass:
            kernels.kernel("scene_codes")(q, lam, plan["mean"], plan["sd"], _NO_STRAY if stray is None else stray_flat,
                                          _NO_STRAY if plan["stray_adu"] is None else plan["stray_adu"], inv_gain,
                                          sensor.adc_max, raw, clamped_normal_table(), table_out, w, compiled.shape[1],
                                          compiled.reshape(-1))
        pad = compiled.shape[1] - w  # 1 for scanlines, 0 for ADU
        compiled.reshape(-1)[uq + (uq // w + 1) * pad] = table_out.take(exact.astype(np.uint16), mode="wrap")
        return compiled[:, pad:]
    # the scene's other pixels: the background's ADU mean and variance with the scene's mean and shot noise (one Gaussian)
    if rows is None:
        rows = _gather_rows(packed, q)
    mq, vq = rows[:, 1], rows[:, 2]
    if stray is not None:  # this frame's mean and variance maps at q, as computed for every pixel above
        sa = stray_flat[q]
        if stray_gain is None:
            sa *= inv_gain
        else:
            sa *= rows[:, 3]
        vq = sa * inv_gain
        vq += rows[:, 2]
        mq = sa
        mq += rows[:, 1]
    sq = lam * np.float32(inv_gain * inv_gain)
    sq += vq
    np.sqrt(sq, out=sq)
    sq *= z_at(q)
    sq += lam * inv_gain
    sq += mq
    np.clip(sq, 0.0, np.float32(sensor.adc_max), out=sq)
    if steps is not None:  # developed: the background's codes from the bins, then the scene's and the exact pixels'
        codes = _developed_background(steps, raw)
        wide = steps[2]
        if wide.size:
            codes[wide] = _background_codes(plan, sensor, develop, z_at(wide), wide)
        codes[q] = develop.take(sq.astype(np.uint16), mode="wrap")
        codes[uq] = develop.take(exact.astype(np.uint16), mode="wrap")
        return codes.reshape(h, w)
    # every pixel: its background's mean + sd x the normal draw, + 0.5, truncated (= rounded); then the scene's, the exact ones
    adu = _background_adu(z, sd, mean, safe, sensor.adc_max)
    adu[q] = sq.astype(np.uint16)
    adu[uq] = exact.astype(np.uint16)
    return adu.reshape(h, w) if develop is None else develop.take(adu, mode="wrap").reshape(h, w)


_SCRATCH = threading.local()
IMAGE_SCRATCH = "image"
"""The :func:`_scratch` map that the compiled convolutions put a sparse image on (all zero again after each frame)."""


def _marks(n: int) -> np.ndarray:
    """A reused all-zero bitmap of at least ``n`` pixels (uint64 words; one per thread; :func:`starnav.sensor.kernels._sparse_lookup` leaves it so)."""
    maps = _SCRATCH.__dict__
    marks = maps.get("marks")
    if marks is None or marks.size * 64 < n:
        marks = maps["marks"] = np.zeros((n + 63) // 64, dtype=np.uint64)
    return marks


def _buffer(name: str, n: int, dtype: Any = np.float32) -> np.ndarray:
    """A reused buffer (float32, or ``dtype``) of at least ``n`` pixels (its first ``n``; one per thread), contents left from its last use."""
    maps = _SCRATCH.__dict__
    buf = maps.get("buffer_" + name)
    if buf is None or buf.size < n or buf.dtype != dtype:
        buf = maps["buffer_" + name] = np.empty(n, dtype=dtype)
    return buf[:n]


def _scratch(name: str, n: int) -> np.ndarray:
    """A reused all-zero float32 map of at least ``n`` pixels (its first ``n``; one per thread); the caller zeroes what it wrote."""
    maps = _SCRATCH.__dict__
    buf = maps.get(name)
    if buf is None or buf.size < n:
        buf = maps[name] = np.zeros(n, dtype=np.float32)
    return buf[:n]


def _response(plan: dict[str, Any], sensor: Sensor, zero_point_mag: float, fov_deg: float, camera: Any, h: int,
              w: int) -> np.ndarray:
    """Per-pixel maps (H x W, 4) float32, cached in the plan: electrons per unit of signal, background ADU mean and variance, stray gain.

    Column 0: electrons per unit x vignetting x PRNU (0 on dead pixels: no photo-response);
    columns 1 and 2: the plan's ``mean`` and ``var_adu``; column 3 its ``stray_adu`` (ADU per
    e- of stray light: PRNU over gain, 0 on dead pixels) or 0.  Side by side, one gather of
    a pixel's 16 bytes brings all four (:func:`apply_sensor`'s scene pixels).
    """
    key = (float(zero_point_mag), float(fov_deg), None if camera is None else id(camera))
    cache = plan.setdefault("response", {})
    hit = cache.get(key)
    if hit is not None and hit[0] is camera:
        return hit[1]
    packed = np.zeros((h * w, 4), dtype=np.float32)
    resp = packed[:, 0]
    resp[:] = np.float32(sensor.electrons_per_unit(zero_point_mag))
    vig = vignetting_map(sensor, w, fov_deg) if camera is None else vignetting_for(sensor, camera)
    if vig is not None:
        resp *= vig.ravel()
    if plan["gain_map"] is not None:
        resp *= plan["gain_map"]
    if plan["dead"] is not None:
        resp[plan["dead"]] = 0.0  # a dead pixel has no photo-response
    packed[:, 1] = plan["mean"]
    packed[:, 2] = plan["var_adu"]
    if plan["stray_adu"] is not None:
        packed[:, 3] = plan["stray_adu"]
    if len(cache) > 8:
        cache.clear()
    cache[key] = (camera, packed)
    return packed


def _response_map(packed: np.ndarray) -> np.ndarray:
    """Column 0 of :func:`_response`'s maps (electrons per unit at each pixel), contiguous (cached with them)."""
    cache = _RESPONSE_MAPS.get(id(packed))
    if cache is None or cache[0] is not packed:
        if len(_RESPONSE_MAPS) > 8:
            _RESPONSE_MAPS.clear()
        cache = _RESPONSE_MAPS[id(packed)] = (packed, np.ascontiguousarray(packed[:, 0]))
    return cache[1]


_RESPONSE_MAPS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _gather_rows(packed: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``packed[idx]`` for an (N, 4) float32 array, by one gather of 16-byte items (numpy's row gather is far slower)."""
    return packed.view(np.complex128).reshape(-1).take(idx).view(np.float32).reshape(-1, 4)


def apply_sensor_dense(signal: np.ndarray, sensor: Sensor, zero_point_mag: float, fov_deg: float, rng: np.random.Generator,
                       patterns: dict[str, np.ndarray] | None = None, stray: "np.ndarray | SeparableStray | None" = None,
                       cosmic: np.ndarray | None = None, camera: Any = None) -> np.ndarray:
    """:func:`apply_sensor` pass by pass over the whole image (for dense scenes and backgrounds above the full well)."""
    if isinstance(stray, SeparableStray):
        stray = stray.dense()
    h, w = signal.shape
    if camera is not None and (camera.width, camera.height) != (w, h):
        raise ValueError(f"camera {camera.name} is {camera.width}x{camera.height} px, the image {w}x{h}")
    img = np.asarray(signal, dtype=np.float32)
    kernel = psf_kernel(sensor)
    if kernel is not None:
        img = convolve(img, kernel)
    if any(sensor.rate_deg_s):
        img = motion_smear(img, sensor.rate_deg_s, sensor.exposure_s, fov_deg, camera)
    lam = img * np.float32(sensor.electrons_per_unit(zero_point_mag))  # expected photo-electrons of the scene
    vig = vignetting_map(sensor, w, fov_deg) if camera is None else vignetting_for(sensor, camera)
    if vig is not None:
        lam *= vig
    gain_map = None
    if sensor.prnu > 0 and patterns is not None:
        gain_map = np.maximum(1.0 + np.float32(sensor.prnu) * patterns["prnu"], 0.0)
        lam *= gain_map
    # the smooth background: stray light (through the PRNU), dark current (DSNU, hot pixels)
    dark = np.float32(sensor.dark_e_s * sensor.exposure_s)
    if patterns is not None and sensor.dsnu > 0:
        bg = np.maximum(dark * (1.0 + np.float32(sensor.dsnu) * patterns["dsnu"]), 0.0)
    else:
        bg = np.full((h, w), dark, dtype=np.float32)
    if stray is not None:
        bg += stray * gain_map if gain_map is not None else stray
    if patterns is not None and sensor.hot_fraction > 0:
        hot = patterns["hot"] < sensor.hot_fraction
        bg[hot] += np.float32(sensor.hot_dark_e_s * sensor.exposure_s)
    np.clip(lam, 0.0, None, out=lam)
    dead = dead_mask(sensor, patterns, h, w)
    read2 = np.float32(sensor.read_noise_e) ** 2
    # shot noise: exact Poisson where a Gaussian would drop a skewness above SKEW_MAX (:func:`shot_exact`); elsewhere
    # the scene's shot noise is drawn with the background's and the read noise as one Gaussian of the same mean and
    # variance (Poisson(a + b) = Poisson(a) + Poisson(b))
    if dead is not None:  # a dead pixel collects nothing
        lam[dead] = 0.0
        bg[dead] = 0.0
    lit = shot_exact(lam.ravel(), (bg + read2).ravel(), float(read2))
    faint = lam.copy()
    faint.flat[lit] = 0.0
    bg += faint
    e = bg.copy()
    if lit.size:
        e.flat[lit] += rng.poisson(lam.flat[lit]).astype(np.float32)
    cr = cosmic_rays(rng, sensor, w, h) if cosmic is None else cosmic  # ``cosmic``: a given hit map (e-) instead of a draw
    if cr is not None:
        e += cr
    if sensor.blooming:
        e = bloom(e, sensor.full_well_e)
    else:
        np.minimum(e, np.float32(sensor.full_well_e), out=e)
    var = bg
    if sensor.read_noise_e > 0:
        var += read2
    if dead is not None:
        e[dead] = 0.0
        var[dead] = read2  # a dead pixel collects nothing: read noise only
    if sensor.read_noise_e > 0 or np.any(var > 0):
        e += normal_field(rng, h * w)[0].reshape(h, w) * np.sqrt(var)
    adu = e * np.float32(1.0 / sensor.gain_e_per_adu)
    adu += np.float32(sensor.bias_adu)
    if patterns is not None and sensor.column_offset_adu > 0:
        adu += np.float32(sensor.column_offset_adu) * patterns["column"][None, :]
    np.rint(adu, out=adu)
    np.clip(adu, 0, sensor.adc_max, out=adu)
    return adu.astype(np.uint16)


def calibrated_linear(adu: np.ndarray, sensor: Sensor, zero_point_mag: float, fov_deg: float, camera: Any = None) -> np.ndarray:
    """ADU back to the renderers' linear unit: bias off, times gain, over electrons per unit, flat-fielded by the vignetting.

    ``camera``: the rig camera of the frame (its own vignetting); default a square image of ``fov_deg``.
    """
    lin = (np.asarray(adu, dtype=np.float32) - np.float32(sensor.bias_adu)) * np.float32(
        sensor.gain_e_per_adu / sensor.electrons_per_unit(zero_point_mag))
    vig = vignetting_map(sensor, lin.shape[0], fov_deg) if camera is None else vignetting_for(sensor, camera)
    if vig is not None:
        lin /= np.maximum(vig, 1e-3)
    return lin


def effective_psf_sigma(sensor: Sensor, render_sigma: float) -> float:
    """Gaussian-equivalent PSF sigma in px of the renderer's PSF convolved with the optics' (second moments add)."""
    k = psf_kernel(sensor)
    if k is None:
        return float(render_sigma)
    r = k.shape[0] // 2
    g = np.arange(-r, r + 1, dtype=np.float64)
    var = float((k.sum(axis=0) * g * g).sum())  # per axis; pixel sampling adds 1/12
    return math.sqrt(render_sigma ** 2 + max(var - 1.0 / 12.0, 0.0))


def saturation_e(sensor: Sensor) -> float:
    """Electrons at which a pixel stops responding: the full well or the ADC's top code, whichever comes first."""
    return float(min(sensor.full_well_e, (sensor.adc_max - 0.5 - sensor.bias_adu) * sensor.gain_e_per_adu))


def fixed_pattern_variance_e(sensor: Sensor) -> float:
    """Per-pixel variance (e^2) of the dark signal's fixed pattern (DSNU), which no solver subtracts."""
    return (sensor.dsnu * sensor.dark_e_s * sensor.exposure_s) ** 2


_CRB_TABLES: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
CRB_PHASES = 4
"""Sub-pixel phases per axis the centroid bound is averaged over (the star's position in its pixel is uniform)."""


def centroid_crb_table(sensor: Sensor, psf_sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(log10 electrons, per-axis centroid CRB in px, SNR) on a grid of star signals, cached per sensor and PSF.

    The Cramer-Rao bound of a star's (col, row) fitted with its flux and a constant
    background: the Fisher information of a pixel-integrated Gaussian of sigma
    ``psf_sigma`` under Poisson shot noise of the star plus a background variance
    ``b^2`` (dark shot noise, read noise, ADC rounding, DSNU) per pixel; pixels the star
    drives past the saturation level (:func:`saturation_e`) carry no information, nor does
    the rest of their column (blooming).  The per-axis variance is averaged over
    CRB_PHASES^2 sub-pixel phases.  SNR: the matched filter's, sqrt(sum mu^2 / (mu + b^2)).
    Exact where Thompson, Larson & Webb (2002) eq. 17 is an approximation for a
    least-squares fit (Mortensen et al. 2010, Nat. Methods 7, 377).
    """
    key = (sensor, round(float(psf_sigma), 6))
    if key in _CRB_TABLES:
        return _CRB_TABLES[key]
    from scipy.special import erf

    s = max(float(psf_sigma), 0.05)
    b2 = sensor.background_variance_e() + fixed_pattern_variance_e(sensor)
    dark = sensor.dark_e_s * sensor.exposure_s
    sat = saturation_e(sensor)
    logn = np.linspace(0.0, 9.0, 181)
    n = 10.0 ** logn
    k = int(math.ceil(4.0 * s)) + 8  # wide enough for a saturated core's wings
    edges = np.arange(-k, k + 2, dtype=np.float64)
    var = np.zeros(n.size)
    snr2 = np.zeros(n.size)
    phases = (np.arange(CRB_PHASES) + 0.5) / CRB_PHASES
    for fy in phases:
        for fx in phases:
            ty, tx = (edges - fy) / s, (edges - fx) / s
            py = np.diff(0.5 * erf(ty / math.sqrt(2.0)))
            px = np.diff(0.5 * erf(tx / math.sqrt(2.0)))
            gy = np.exp(-0.5 * ty * ty) / (s * math.sqrt(2.0 * math.pi))
            gx = np.exp(-0.5 * tx * tx) / (s * math.sqrt(2.0 * math.pi))
            dpy, dpx = gy[:-1] - gy[1:], gx[:-1] - gx[1:]
            prof = np.outer(py, px)
            mu = n[:, None, None] * prof  # (N, rows, cols)
            lost = (mu + dark) >= sat
            cols_lost = lost.any(axis=1, keepdims=True)
            use = ~(lost | cols_lost)
            wgt = np.where(use, 1.0 / (mu + b2), 0.0)
            d = np.stack([n[:, None, None] * np.outer(py, dpx), n[:, None, None] * np.outer(dpy, px),
                          np.broadcast_to(prof, mu.shape), np.ones_like(mu)], axis=-1)
            fisher = np.einsum("nrci,nrc,nrcj->nij", d, wgt, d)
            fisher += np.eye(4) * 1e-30
            with np.errstate(all="ignore"):
                cov = np.linalg.pinv(fisher)
            var += 0.5 * (cov[:, 0, 0] + cov[:, 1, 1])
            snr2 += np.sum(np.where(use, mu * mu, 0.0) * wgt, axis=(1, 2))
    m = CRB_PHASES * CRB_PHASES
    out = (logn, np.sqrt(var / m), np.sqrt(snr2 / m))
    _CRB_TABLES[key] = out
    return out


def centroid_crb_px(sensor: Sensor, electrons: np.ndarray, psf_sigma: float, min_snr: float = 5.0) -> np.ndarray:
    """Per-axis centroid Cramer-Rao bound (px) of stars of ``electrons`` signal e- (:func:`centroid_crb_table`); inf below ``min_snr``."""
    logn, sig, snr = centroid_crb_table(sensor, psf_sigma)
    x = np.log10(np.clip(np.asarray(electrons, dtype=np.float64), 1.0, 10.0 ** logn[-1]))
    out = 10.0 ** np.interp(x, logn, np.log10(sig))
    return np.where(np.interp(x, logn, snr) >= min_snr, out, np.inf)


def centroid_sigma_px(sensor: Sensor, mag: np.ndarray, psf_sigma: float, zero_point_mag: float = 3.0,
                      min_snr: float = 5.0) -> np.ndarray:
    """Per-axis centroid noise (px) of stars of magnitude ``mag``; inf below ``min_snr`` (not detected).

    Thompson, Larson & Webb (2002), Biophys. J. 82, 2775, eq. 17, for a Gaussian PSF of
    sigma s on pixels of size a = 1 with N signal electrons and background noise b per
    pixel: sigma^2 = (s^2 + a^2/12) / N + 8 pi s^4 b^2 / (a^2 N^2).  b^2 holds the dark
    shot noise, read noise and ADC rounding; SNR = N / sqrt(N + 4 pi s^2 b^2).
    """
    del zero_point_mag  # photo-electrons follow from the magnitude alone
    n = np.asarray(sensor.star_electrons(mag), dtype=np.float64)
    b2 = sensor.background_variance_e()
    s = float(psf_sigma)
    var = (s * s + 1.0 / 12.0) / n + 8.0 * math.pi * s ** 4 * b2 / (n * n)
    snr = n / np.sqrt(n + 4.0 * math.pi * s * s * b2)
    return np.where(snr >= min_snr, np.sqrt(var), np.inf)
