"""The phase of a sunlit body: its Lambert surface brightness, its terminator and its centre of light.

One source of truth for the renderers (a resolved disc drawn with its lit part only, an unresolved
body drawn at its centre of light) and for the solver's body centres (which correct the offset back).

Model: a Lambertian sphere (radiance proportional to the cosine of the Sun's incidence, so a disc of
brightness ``max(0, n . s)``), seen from infinitely far.  Disc coordinates ``(u, v)`` are in units of
the body's apparent radius, ``u`` towards the Sun's side of the disc (the bright limb), ``v``
completing a right-handed frame with the line of sight; the Sun in the body's frame is
``s = (sin a, 0, cos a)`` for phase angle ``a`` (Sun-body-probe).  The terminator is the ellipse
``u = -cos(a) sqrt(1 - v^2)`` (the lit part is ``u sin a + z cos a >= 0``, ``z = sqrt(1 - u^2 - v^2)``).

Pure numpy.
"""

from __future__ import annotations

import math

import numpy as np


def lambert_brightness(u: np.ndarray, v: np.ndarray, phase_rad: float) -> np.ndarray:
    """Surface brightness ``max(0, n . s)`` of a Lambert sphere at disc coordinates (u, v) (0 off the disc)."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    r2 = u * u + v * v
    z = np.sqrt(np.clip(1.0 - r2, 0.0, None))
    b = u * math.sin(phase_rad) + z * math.cos(phase_rad)
    return np.where(r2 <= 1.0, np.clip(b, 0.0, None), 0.0)


def centre_of_light_offset(phase_rad: float) -> float:
    """How far a Lambert sphere's centre of light lies from its centre, towards the bright limb, in body radii.

    Closed form (the integral of ``u max(0, n . s)`` over the disc, over its integral):
    ``(3 pi / 16) sin a (1 + cos a) / ((pi - a) cos a + sin a)``: 0 at full phase, 0.589 at 90 deg,
    0.848 at 150 deg, 0.884 at 180 deg (the limit).
    """
    a = min(max(float(phase_rad), 0.0), math.pi)
    den = (math.pi - a) * math.cos(a) + math.sin(a)
    if den <= 1e-9:  # within 0.1 deg of 180 deg: the limit, (3 pi / 16) (3 / 2)
        return 9.0 * math.pi / 32.0
    return 3.0 * math.pi / 16.0 * math.sin(a) * (1.0 + math.cos(a)) / den


def lit_fraction(phase_rad: float) -> float:
    """The disc's total Lambert light at phase ``a`` over its light at full phase: ``((pi - a) cos a + sin a) / pi``."""
    a = min(max(float(phase_rad), 0.0), math.pi)
    return ((math.pi - a) * math.cos(a) + math.sin(a)) / math.pi


def bright_limb_direction(line_of_sight: np.ndarray, to_sun: np.ndarray) -> np.ndarray:
    """World unit vector, across the line of sight, from a body's centre towards its bright limb.

    ``line_of_sight``: unit vector from the probe to the body; ``to_sun``: unit vector from the body
    to the Sun.  The Sun's direction with its component along the line of sight removed; at phase 0
    or 180 deg (no preferred side) any vector across the line of sight, chosen deterministically.
    """
    los = np.asarray(line_of_sight, dtype=np.float64)
    s = np.asarray(to_sun, dtype=np.float64)
    across = s - (s @ los) * los
    norm = float(np.linalg.norm(across))
    if norm < 1e-12:
        helper = np.array([1.0, 0.0, 0.0]) if abs(los[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        across = np.cross(los, helper)
        norm = float(np.linalg.norm(across))
    return across / norm


def centre_of_light(line_of_sight: np.ndarray, to_sun: np.ndarray, angular_radius: float, phase_rad: float) -> np.ndarray:
    """Unit direction of a body's centre of light, given the unit direction of its centre (small-angle offset)."""
    los = np.asarray(line_of_sight, dtype=np.float64)
    shift = math.tan(float(angular_radius)) * centre_of_light_offset(phase_rad)
    d = los + shift * bright_limb_direction(los, to_sun)
    return d / np.linalg.norm(d)
