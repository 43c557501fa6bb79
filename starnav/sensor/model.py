"""The sensor's parameters: the :class:`Sensor` dataclass, its value checks, the built-in sensors and sensor files.

Photometry.  A star of magnitude m delivers ``F0 * band * 10^(-0.4 m)`` photons per s
per cm^2 at the entrance pupil, with ``F0 = zero_point_photons`` photons s^-1 cm^-2 A^-1
for m = 0 and ``band`` the pass band in Angstrom.  Default: F0 = 1000, band = 880 A,
i.e. 8.8e5 photons s^-1 cm^-2 for V = 0 over the Johnson V band (Bessell, Castelli &
Plez 1998, A&A 333, 231, Table A2: f_lambda(V=0) = 3.63e-9 erg cm^-2 s^-1 A^-1 at 5500 A,
i.e. 1005 photons s^-1 cm^-2 A^-1).  Photo-electrons per unit of linear signal::

    e_per_unit = F0 * band * 10^(-0.4 zero_point_mag) * pi (D/2)^2 * transmission * QE * t

Catalogue magnitudes (Hipparcos Hp) are taken as V; a wider band at the same
photon density per Angstrom (a flat spectrum) is the stated approximation.  The detector's
and the optics' parameters are those :func:`starnav.sensor.pipeline.apply_sensor` applies.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from starnav.errors import ConfigError
from starnav.tomlfile import read_toml

PSFS = ("none", "gaussian", "airy", "defocus")
VIGNETTING = ("none", "cos4", "poly")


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

    def dn_signal(self, zero_point_mag: float) -> float:
        """One DN (ADU) as the renderers' linear signal: ``gain_e_per_adu / electrons_per_unit`` (before vignetting and PRNU).

        The floor below which the sensor path may cut a body's PSF wing (:func:`starnav.render.psf.body_stamp_radius`).
        """
        return self.gain_e_per_adu / self.electrons_per_unit(zero_point_mag)

    def star_electrons(self, mag: float | np.ndarray) -> float | np.ndarray:
        """Expected photo-electrons of a star of magnitude ``mag`` (before vignetting and PRNU)."""
        return self.electrons_per_unit(0.0) * 10.0 ** (-0.4 * np.asarray(mag, dtype=np.float64))

    def background_variance_e(self) -> float:
        """Per-pixel noise variance of an empty sky pixel in e^2: dark shot noise, read noise, ADC rounding."""
        return self.dark_e_s * self.exposure_s + self.read_noise_e ** 2 + self.gain_e_per_adu ** 2 / 12.0

    def params(self) -> dict[str, Any]:
        """All parameters as a JSON-ready dict (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


EXPOSURE_MAX_S = 3600.0
"""The longest exposure a sensor file may give: the model is a snapshot from one pose (a fixed pointing or a constant
rate, no tracking); a star camera's frame lasts milliseconds to seconds, and an hour is beyond any of them."""

# (lower bound, lower inclusive, upper bound) of each numeric parameter; None = unbounded
_BOUNDS: dict[str, tuple[float | None, bool, float | None]] = {
    "exposure_s": (0.0, False, EXPOSURE_MAX_S), "aperture_mm": (0.0, False, None), "transmission": (0.0, False, 1.0),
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
        what = ("negative noise is impossible" if key in ("read_noise_e", "dark_e_s", "dsnu", "prnu", "column_offset_adu")
                else f"must be {rel} {lo:g}")
        raise ConfigError(f"{where}: key {key!r} = {value:g}: {what}")
    if hi is not None and value > hi:
        raise ConfigError(f"{where}: key {key!r} = {value:g}: must be <= {hi:g}")
    return value


COSMIC_COVER_MAX = 1.0
"""The most cosmic-ray track pixels a frame may expect per pixel: hits per pixel (``cosmic_rate_cm2_s`` x ``exposure_s``
x the pixel's area) times the mean track length (``cosmic_length_px``, at least 1).  Above 1 the tracks would cover the
whole frame (no star would survive), and drawing them is unbounded work (one track at a time: 1e9 /cm^2/s ran for minutes
on a 64 px pair).  Galactic cosmic rays give ~1e-6 (``startracker``); a solar particle event ~1e-2."""

LIMIT_KEYS = ("cosmic_rate_cm2_s", "exposure_s", "pixel_um", "cosmic_length_px", "dark_e_s", "full_well_e", "bias_adu",
              "gain_e_per_adu", "bits")
"""The keys :func:`physical_problem` reads."""


def physical_problem(s: Sensor) -> str | None:
    """Why every frame of sensor ``s`` would be meaningless (or unbounded work), naming its keys; None when none.

    Refused: cosmic-ray tracks covering the frame more than :data:`COSMIC_COVER_MAX` times; a dark current that alone
    fills every pixel (``dark_e_s`` x ``exposure_s`` at or above the full well, or above the ADC's top code); a bias at
    or above the top code.  Either way every pixel would saturate and no star could be seen.
    """
    if s.ideal:
        return None
    hits = s.cosmic_rate_cm2_s * s.exposure_s * (s.pixel_um * 1e-4) ** 2
    cover = hits * max(1.0, s.cosmic_length_px)
    if cover > COSMIC_COVER_MAX:
        return (f"cosmic_rate_cm2_s = {s.cosmic_rate_cm2_s:g} over exposure_s = {s.exposure_s:g} on {s.pixel_um:g} um pixels is "
                f"{hits:.3g} hits a pixel per frame: tracks of {s.cosmic_length_px:g} px would cover the frame {cover:.3g} times "
                f"(at most {COSMIC_COVER_MAX:g}; galactic cosmic rays: ~5 /cm^2/s)")
    if s.bias_adu >= s.adc_max:
        return f"bias_adu = {s.bias_adu:g} is at or above the ADC's top code {s.adc_max} ({s.bits} bits): every pixel would saturate"
    adc_e = (s.adc_max - s.bias_adu) * s.gain_e_per_adu
    top, what = (s.full_well_e, f"full_well_e = {s.full_well_e:g} e-") if s.full_well_e <= adc_e else (
        adc_e, f"the ADC's top code at {adc_e:g} e-")
    dark = s.dark_e_s * s.exposure_s
    if dark >= top:
        return (f"dark_e_s = {s.dark_e_s:g} over exposure_s = {s.exposure_s:g} is {dark:.3g} e- a pixel, at or above {what}: "
                f"the dark current alone would saturate every pixel (at most {top / max(s.dark_e_s, 1e-300):.3g} s)")
    return None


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
    or an exposure <= 0 are refused, naming the key, and so are frames that
    :func:`physical_problem` finds meaningless.
    """
    if spec in BUILTIN:
        return BUILTIN[spec]
    if spec in _FILE_CACHE:
        return _FILE_CACHE[spec]
    path = Path(spec)
    if path.suffix.lower() != ".toml" and not path.exists():
        raise ConfigError(f"--sensor: {spec!r} is neither a built-in sensor ({', '.join(BUILTIN)}) nor a .toml file")
    data = read_toml(path, f"--sensor {spec}")
    base_name = data.pop("base", None)
    if base_name is not None and (not isinstance(base_name, str) or base_name not in BUILTIN):
        raise ConfigError(f"--sensor {spec}: key 'base': {base_name!r} is not a built-in sensor ({', '.join(BUILTIN)})")
    base = BUILTIN[base_name] if base_name else Sensor()
    data.setdefault("name", path.stem)
    sensor = make_sensor(data, f"--sensor {spec}", dataclasses.replace(base, ideal=False))
    problem = physical_problem(sensor)
    if problem:
        raise ConfigError(f"--sensor {spec}: {problem}")
    _FILE_CACHE[spec] = sensor
    return sensor
