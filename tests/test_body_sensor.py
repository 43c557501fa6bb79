"""A bright planet through the sensor model: drawn down to 1 DN, saturated, bloomed along its column, wings kept
(issue 29, item 2).

Jupiter (DE421, 2030-01-01) seen from 0.5 au at a 40 deg phase, near the centre of the physical preset's top camera
(256 px, 60 deg), through the ``startracker`` sensor (full well 80,000 e-, 20 e-/ADU, blooming on): some 1e9
photo-electrons.  The generator's own route (``_luminance_and_support`` with the sensor, then ``sensor_frame``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from starnav.config import ZERO_POINT_MAG
from starnav.geometry.frames import matrix_to_quaternion
from starnav.options import resolve
from starnav.probe.poses import Pose
from starnav.render.bodies import camera_bodies
from starnav.render.psf import stamp_radius
from starnav.render.reference import ReferenceRenderer
from starnav.sensor.model import load_sensor
from starnav.sensor.render import _luminance_and_support, sensor_frame
from starnav.sky.bodies import AU_KM, body_view, heliocentric_positions
from starnav.sky.ephemeris import format_epoch, parse_epoch
from starnav.sky.stars import load_sky


def _pointing(direction: np.ndarray) -> tuple[float, ...]:
    """A body-to-world quaternion whose +b3 (the top camera's boresight) looks along ``direction``."""
    d = direction / np.linalg.norm(direction)
    a = np.cross(d, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    return tuple(float(v) for v in matrix_to_quaternion(np.stack([a, np.cross(d, a), d], axis=1)))


@pytest.fixture(scope="module")
def jupiter_frame() -> dict:
    config = resolve({"preset": "physical", "bodies": "planets", "epoch": "2030-01-01", "attitude": "uniform", "resolution": 256,
                      "sensor": "startracker", "mag_limit": 2.0, "n": 1})
    sensor = load_sensor("startracker")
    epoch = format_epoch(parse_epoch("2030-01-01"))
    jupiter = heliocentric_positions(config, epoch, ("jupiter",))[0]
    out = -jupiter / np.linalg.norm(jupiter)  # towards the Sun, turned 40 deg about the ecliptic pole: a 40 deg phase
    c, s = math.cos(math.radians(40.0)), math.sin(math.radians(40.0))
    out = np.array([c * out[0] - s * out[1], s * out[0] + c * out[1], out[2]])
    probe = jupiter + 0.5 * AU_KM / 1e6 * out
    x, z, y = (float(v) for v in probe)  # label (x, z, y) is world (X, Y, Z)
    pose = Pose(index=0, x=x, z=z, y=y, yaw_deg=math.nan, quat=(1.0, 0.0, 0.0, 0.0), epoch_tdb=epoch)
    view = body_view(config, pose, ("jupiter",))
    pose = Pose(index=0, x=x, z=z, y=y, yaw_deg=math.nan, quat=_pointing(view.unit[0] + np.array([0.013, -0.021, 0.008])),
                epoch_tdb=epoch)
    renderer = ReferenceRenderer(config, load_sky(config))
    lum, (lit, values) = _luminance_and_support(renderer, pose, "top", config, sensor=sensor)
    stars, _ = _luminance_and_support(ReferenceRenderer(resolve({**config.to_dict(), "bodies": "none", "epoch": None, "extra": {}}),
                                                        renderer.sky), pose, "top", config, sensor=sensor)
    planet = lum - stars
    frame = sensor_frame(lum, config, sensor, pose, "top", None, (lit, values), None).astype(np.float64)
    cam = renderer.rig.camera("top")
    [drawn] = camera_bodies(body_view(config, pose, ("jupiter",)), cam, pose.attitude, renderer.sigma("top"),
                            sensor.dn_signal(config.zero_point_mag))
    col, row, inside = cam.project(drawn.light[None, :], pose.attitude)
    assert inside[0] and not drawn.resolved
    return {"config": config, "sensor": sensor, "view": view, "planet": planet, "frame": frame, "col": col[0], "row": row[0],
            "drawn": drawn}


def test_the_planets_electrons_before_the_full_well_sum_to_its_magnitude(jupiter_frame: dict):
    f = jupiter_frame
    sensor, view = f["sensor"], f["view"]
    assert 30.0 < view.phase_deg[0] < 50.0 and abs(float(view.distance[0]) * 1e6 / AU_KM - 0.5) < 0.01
    electrons = f["planet"].astype(np.float64) * sensor.electrons_per_unit(ZERO_POINT_MAG)
    want = float(sensor.star_electrons(view.mag[0]))
    assert want > 1e3 * sensor.full_well_e  # far beyond the full well: a saturated, blooming planet
    assert electrons.sum() == pytest.approx(want, rel=0.01)
    assert f["drawn"].stamp > stamp_radius(0.8)  # its stamp grown to the sensor's 1 DN


def test_the_saturated_planet_blooms_along_its_column_and_keeps_unsaturated_wings(jupiter_frame: dict):
    f = jupiter_frame
    sensor, frame = f["sensor"], f["frame"]
    c0, r0 = int(f["col"]), int(f["row"])
    h, w = frame.shape
    assert 16 < c0 < w - 16 and 16 < r0 < h - 16
    full = sensor.bias_adu + sensor.full_well_e / sensor.gain_e_per_adu  # the full well's code (below the ADC's top)
    expected = f["planet"].astype(np.float64) * sensor.electrons_per_unit(ZERO_POINT_MAG)  # e- before the full well
    core = expected > sensor.full_well_e
    assert 9 <= core.sum() <= 80
    # blooming: the core's columns filled to the full well far above and below it (its charge is ~1e4 full wells), its rows not
    bloomed = np.abs(frame - full) < 5.0 * sensor.read_noise_e / sensor.gain_e_per_adu
    assert bloomed[:, c0].sum() > 0.5 * h and bloomed[r0, :].sum() <= core[r0].sum() + 2
    near = bloomed[:, c0 - 16:c0 + 17]  # (a cosmic ray or a hot pixel may fill a pixel elsewhere)
    cols = np.flatnonzero(near.sum(axis=0) > 3) + c0 - 16
    assert set(cols) <= set(np.flatnonzero(core.any(axis=0)))  # only the core's own columns bloom
    # the wings: next to the core's outermost (bloomed) columns, the pixels beside a core pixel are unsaturated, far above
    # the noise, at their signal
    noise = math.sqrt(sensor.background_variance_e()) / sensor.gain_e_per_adu
    span = np.flatnonzero(core.any(axis=0))
    ring = ([(r, span.min() - 1) for r in np.flatnonzero(core[:, span.min()])]
            + [(r, span.max() + 1) for r in np.flatnonzero(core[:, span.max()])])
    assert len(ring) >= 2
    for r, c in ring:
            e = expected[r, c]
            assert e < sensor.full_well_e and not bloomed[r, c]
            assert frame[r, c] - sensor.bias_adu > 20.0 * noise, (r, c, frame[r, c])
            sd = math.sqrt(sensor.background_variance_e() + e) / sensor.gain_e_per_adu
            assert abs(frame[r, c] - (sensor.bias_adu + e / sensor.gain_e_per_adu)) < 5.0 * sd + 0.03 * e / sensor.gain_e_per_adu + 2.0


def test_a_saturated_core_reads_the_full_well_with_the_read_noise_only(jupiter_frame: dict):
    """A pixel at the full well holds the full well: its shot noise went into the spill, so only the read noise is left
    (before the fix the unclipped charge's shot noise was added after the cap: the core read 3437-4095 ADU)."""
    f = jupiter_frame
    sensor, frame = f["sensor"], f["frame"]
    expected = f["planet"].astype(np.float64) * sensor.electrons_per_unit(ZERO_POINT_MAG)
    core = expected > 2.0 * sensor.full_well_e  # certainly full, whatever its noise
    assert core.sum() >= 9
    full = sensor.bias_adu + sensor.full_well_e / sensor.gain_e_per_adu
    read = sensor.read_noise_e / sensor.gain_e_per_adu
    assert np.all(np.abs(frame[core] - full) < 5.0 * read + 1.0), (frame[core].min(), frame[core].max(), full)
