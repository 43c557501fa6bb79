"""Cycles and EEVEE render the Sun, the Moon and the planets as the reference renderer does (issue 12, item 3).

Real pip-bpy renders of a 48 x 40, 6 degree camera (fx = 458 px), 8 samples, at 2030-01-01 TDB, with the
attitude chosen from the core's own body directions (``starnav.sky.bodies.body_view``, light time included):

* Jupiter from 3.6e6 km beyond the Earth: an unresolved point (0.036 px radius) about 6 px right and 4 px
  down of the centre, drawn over the core's grown stamp (4 px half-width here): the centroid of each engine's
  EXR within the stamp must lie within 0.25 px of the reference's, its total within 5 % of the reference's,
  and the reference's total within 1 % of the planet's flux;
* the Moon from 161,000 km: a resolved Lambert disc of 4.58 px radius near the centre, with its phase (the
  core's image on Blender's screen): its second-moment radius and half-maximum radius within 0.5 px of the
  reference's, the centroid within 0.25 px, and the reference's light centroid where the Lambert law (the
  test's own integral) puts it towards the projected Sun;
* the Sun, 5 px off the boresight: a saturated disc in a camera flagged ``sun_in_view`` and so blinded by
  the glare: the glare (the core's ``glare``) within 3 % of the reference's pixel by pixel, and the
  saturated region's radius within 0.5 px.

The zero point is lowered to -9 mag so that the Moon's disc is unsaturated (its radius is then a
property of the disc, not of saturation) and only the stars brighter than mag 1 are kept (at 1e-4 of full scale and less:
at most 5 % of Jupiter, the faintest body, and rarely near it): the measurements are of the bodies.  Last, a small
``solar`` dataset generated with Cycles has byte-identical labels (epochs,
attitudes, ``sun_in_view_<camera>`` flags) to the reference engine's, with both flag values present.

(The single-camera measurements resolve a config for the reference engine and give it the Blender engine;
the ``solar`` dataset check runs ``starnav gen --engine cycles`` as a user would.)
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import bpy  # noqa: F401  (the render extra: missing bpy is a failure, not a skip)
import numpy as np
import pytest

from starnav.generate import run
from starnav.geometry.frames import matrix_to_quaternion
from starnav.io.imaging import linear_from_png_pixels, read_exr
from starnav.io.png import read_png
from starnav.options import resolve
from starnav.probe.poses import Pose
from starnav.render.bodies import camera_bodies, camera_glare, ideal_body_floor
from starnav.render.psf import stamp_radius
from starnav.render.reference import ReferenceRenderer
from starnav.sky.bodies import body_view, heliocentric_positions, sun_in_view
from starnav.sky.stars import load_sky
from tests.body_images import numeric_light_offset

EPOCH = "2030-01-01T00:00:00.000000"
RIG = """name = "narrow"
[[camera]]
name = "nav"
forward = [0, 0, 1]
up = [1, 0, 0]
width = 48
height = 40
hfov_deg = 6.0
[[camera]]
name = "wide"
forward = [0.1736, 0, 0.9848]
up = [0.9848, 0, -0.1736]
width = 64
height = 48
hfov_deg = 40.0
k1 = -0.05
"""
ZERO_POINT = -9.0
SAMPLES = 8
CASES = {"jupiter": (1, "earth", (3.0, -2.0, 0.5), (0.013, -0.009)),
         "moon": (2, "moon", (0.12, 0.09, 0.06), (0.004, 0.003)),
         "sun": (3, "earth", (3.0, -2.0, 0.5), (0.010, 0.005))}
"""body: (index, near which body the probe is, its offset from there in 1e6 km, the boresight's tilt off the body in rad)."""


def body_config(tmp: Path, engine: str):
    """The narrow camera with all bodies at EPOCH; resolved for the reference engine, then given ``engine``."""
    path = tmp / "narrow.toml"
    path.write_text(RIG)
    config = resolve({"rig": str(path), "attitude": "uniform", "bodies": "all", "epoch": EPOCH, "samples": SAMPLES,
                      "exr": True, "zero_point_mag": ZERO_POINT, "mag_limit": 1.0})
    return dataclasses.replace(config, engine=engine)


def pose_towards(config, index: int, position: np.ndarray, body: str, tilt: tuple[float, float]) -> Pose:
    """A pose at world ``position`` whose camera (body +Z) looks at ``body`` (its apparent direction) tilted by ``tilt``."""
    probe = Pose(index=index, x=float(position[0]), z=float(position[1]), y=float(position[2]), yaw_deg=0.0, epoch_tdb=EPOCH)
    view = body_view(config, probe)
    b3 = view.unit[view.index(body)]
    e1 = np.cross(np.array([0.0, 0.0, 1.0]), b3)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(b3, e1)
    b3 = b3 + tilt[0] * e1 + tilt[1] * e2
    b3 /= np.linalg.norm(b3)
    b1 = np.cross(np.array([0.0, 0.0, 1.0]), b3)
    b1 /= np.linalg.norm(b1)
    q = matrix_to_quaternion(np.stack([b1, np.cross(b3, b1), b3], axis=1))
    return dataclasses.replace(probe, yaw_deg=float("nan"), quat=tuple(float(v) for v in q))


@pytest.fixture(scope="module", params=["cycles", "eevee"])
def renders(request, tmp_path_factory):
    """Per engine: {(case, camera): (pose, Blender EXR (H, W, 3), reference unclipped planes (H, W, 3), PNG)}, plus the config."""
    from blender_gen.scene import BlenderRenderer

    engine = request.param
    out = tmp_path_factory.mktemp(f"bodies_{engine}")
    config = body_config(out, engine)
    sky = load_sky(config)
    ref = ReferenceRenderer(dataclasses.replace(config, engine="reference"), sky)
    blender = BlenderRenderer(config, sky)
    centres = dict(zip(("earth", "moon"), heliocentric_positions(config, EPOCH, ("earth", "moon"))))
    result = {}
    for body, (index, near, offset, tilt) in CASES.items():
        pose = pose_towards(config, index, centres[near] + np.array(offset), body, tilt)
        cameras = ("nav",) if body == "sun" else ("nav", "wide")
        blender.render_pair(pose, {(c, ext): out / f"{body}_{c}.{ext}" for c in cameras for ext in ("exr", "png")})
        for c in cameras:
            cam = ref.rig.camera(c)
            theirs = ref.render_planes(pose, c).T.reshape(cam.height, cam.width, 3)
            result[(body, c)] = (pose, read_exr(out / f"{body}_{c}.exr").astype(np.float64), theirs,
                                 read_png(out / f"{body}_{c}.png"))
    return engine, config, ref, result


def _sun_side(cam, pose: Pose, view, k: int) -> tuple[float, float]:
    """The unit image-plane direction of a small step from body ``k`` towards the Sun (the camera's own projection)."""
    u = view.unit[k]
    s = view.to_sun[k] - (view.to_sun[k] @ u) * u
    step = u + 1e-6 * s / np.linalg.norm(s)
    col, row, _ = cam.project(np.stack([u, step / np.linalg.norm(step)]), pose.attitude)
    d = np.array([col[1] - col[0], row[1] - row[0]])
    d /= np.linalg.norm(d)
    return float(d[0]), float(d[1])


def moments(image: np.ndarray, centre: tuple[float, float], half: float) -> tuple[float, float, float, float]:
    """(total, col, row, <r^2>) of the luminance within ``half`` px of ``centre`` (pixel centres at +0.5)."""
    lum = image.sum(axis=2)
    rows, cols = np.mgrid[: lum.shape[0], : lum.shape[1]] + 0.5
    near = (np.abs(cols - centre[0]) <= half) & (np.abs(rows - centre[1]) <= half)
    w = np.where(near, lum, 0.0)
    total = w.sum()
    col, row = (w * cols).sum() / total, (w * rows).sum() / total
    return total, col, row, (w * ((cols - col) ** 2 + (rows - row) ** 2)).sum() / total


def without_glare(image: np.ndarray, config, pose: Pose, cam) -> np.ndarray:
    """The image less the core's glare (a camera flagged sun_in_view has it everywhere: a gradient under the bodies)."""
    halo = camera_glare(body_view(config, pose), cam, pose.attitude, config.sun_exclusion_deg)
    return image if halo is None else image - halo


def projected(ref: ReferenceRenderer, config, pose: Pose, body: str, camera: str = "nav") -> tuple[float, float, float]:
    """(col, row, radius px) of a body in a camera, from the core."""
    view = body_view(config, pose)
    k = view.index(body)
    cam = ref.rig.camera(camera)
    col, row, _ = cam.project(view.unit[k:k + 1], pose.attitude)
    return float(col[0]), float(row[0]), float(view.angular_radius[k]) * cam.fx


@pytest.mark.parametrize("camera", ["nav", "wide"])
def test_unresolved_planet_centroid_within_a_quarter_pixel(renders, camera) -> None:
    engine, config, ref, result = renders
    pose, mine, theirs, _ = result[("jupiter", camera)]
    cam = ref.rig.camera(camera)
    mine, theirs = without_glare(mine, config, pose, cam), without_glare(theirs, config, pose, cam)
    view = body_view(config, pose)
    drawn = {b.name: b for b in camera_bodies(view, cam, pose.attitude, config.psf_sigma, ideal_body_floor(config.png16, config.exr))}
    assert "jupiter" in drawn and not drawn["jupiter"].resolved
    stamp = drawn["jupiter"].stamp
    assert stamp > stamp_radius(config.psf_sigma)  # bright (zero point -9 mag): the stamp grown beyond the stars' 7x7
    col, row, radius = projected(ref, config, pose, "jupiter", camera)
    assert radius < 0.1 and math.hypot(col - cam.width / 2, row - cam.height / 2) > 5  # a point, well off axis
    half = stamp + 1.0  # the whole grown stamp
    t_mine, c_mine, r_mine, _ = moments(mine, (col, row), half)
    t_ref, c_ref, r_ref, _ = moments(theirs, (col, row), half)
    offset = math.hypot(c_mine - c_ref, r_mine - r_ref)
    k = view.index("jupiter")
    flux = float(view.flux[k]) * float(view.rgb[k].sum())  # moments() sums R + G + B; rgb is the colour at unit luminance
    print(f"{engine} {camera} jupiter: stamp {stamp} px, centroid offset to the reference {offset:.4f} px, flux ratio "
          f"{t_mine / t_ref:.4f}, reference / flux {t_ref / flux:.5f}")
    assert offset <= 0.25, (engine, offset)
    assert math.hypot(c_ref - col, r_ref - row) < 0.05  # the reference is on the projection (a check of the measure)
    assert abs(t_ref / flux - 1) < 0.01  # the reference's grown stamp holds the planet's whole flux
    assert abs(t_mine / t_ref - 1) < 0.05, (engine, t_mine, t_ref)  # drawn at its flux, not just somewhere


@pytest.mark.parametrize("camera", ["nav", "wide"])
def test_resolved_disc_radius_within_half_a_pixel(renders, camera) -> None:
    """nav: a 4.6 px disc near the centre; wide: a 0.95 px disc 10 degrees off axis through a distorted lens."""
    engine, config, ref, result = renders
    pose, mine, theirs, _ = result[("moon", camera)]
    cam = ref.rig.camera(camera)
    mine, theirs = without_glare(mine, config, pose, cam), without_glare(theirs, config, pose, cam)
    drawn = camera_bodies(body_view(config, pose), cam, pose.attitude, config.psf_sigma)
    assert ("moon", True) in [(b.name, b.resolved) for b in drawn]
    col, row, radius = projected(ref, config, pose, "moon", camera)
    assert radius > (4.0 if camera == "nav" else 0.5)
    if camera == "nav":
        assert theirs.sum(axis=2).max() < 1.0  # unsaturated even in the PNG (the measures use the unclipped EXR)
    s2 = 2.0 * config.psf_sigma ** 2
    half = radius + 6.0
    t_mine, c_mine, r_mine, m_mine = moments(mine, (col, row), half)
    t_ref, c_ref, r_ref, m_ref = moments(theirs, (col, row), half)
    radius_mine, radius_ref = math.sqrt(2 * (m_mine - s2)), math.sqrt(2 * (m_ref - s2))
    offset = math.hypot(c_mine - c_ref, r_mine - r_ref)
    print(f"{engine} {camera} moon: disc radius {radius_mine:.3f} px against the reference's {radius_ref:.3f} "
          f"(core {radius:.3f}), centroid offset {offset:.4f} px, flux ratio {t_mine / t_ref:.4f}")
    if camera == "nav":  # on axis: the reference's light centroid lies towards the Sun by the Lambert law (the test's own)
        view = body_view(config, pose)
        k = view.index("moon")
        side = np.array(_sun_side(cam, pose, view, k))
        shift = np.array([c_ref - col, r_ref - row])
        law = numeric_light_offset(math.radians(float(view.phase_deg[k]))) * radius
        assert abs(shift @ side - law) < 0.05 * radius and abs(shift @ np.array([-side[1], side[0]])) < 0.05 * radius
    assert abs(radius_mine - radius_ref) <= 0.5, (engine, radius_mine, radius_ref)
    assert offset <= 0.25, (engine, offset)
    assert abs(t_mine / t_ref - 1) < 0.03, (engine, t_mine, t_ref)
    # Half-maximum radius as a second, independent measure.
    lum_m, lum_r = mine.sum(axis=2), theirs.sum(axis=2)
    r_half_m = math.sqrt((lum_m >= 0.5 * lum_r.max()).sum() / math.pi)
    r_half_r = math.sqrt((lum_r >= 0.5 * lum_r.max()).sum() / math.pi)
    assert abs(r_half_m - r_half_r) <= 0.5, (engine, r_half_m, r_half_r)


def test_the_sun_is_a_saturated_disc_with_the_reference_glare(renders) -> None:
    engine, config, ref, result = renders
    pose, mine, theirs, png = result[("sun", "nav")]
    cam = ref.rig.camera("nav")
    assert sun_in_view(config, pose, (cam,)) == [True]
    col, row, radius = projected(ref, config, pose, "sun")
    lum_m, lum_r = np.minimum(mine, 1.0).sum(axis=2), np.minimum(theirs, 1.0).sum(axis=2)
    sat_m, sat_r = lum_m >= 2.999, lum_r >= 2.999
    assert sat_r.any() and not sat_r.all()  # the disc and the glare near it saturate; the rest of the image does not
    rows, cols = np.mgrid[: lum_r.shape[0], : lum_r.shape[1]] + 0.5
    assert sat_r[np.hypot(cols - col, rows - row) <= radius].all()  # the whole disc
    r_sat_m, r_sat_r = math.sqrt(sat_m.sum() / math.pi), math.sqrt(sat_r.sum() / math.pi)
    faint = theirs.sum(axis=2) < 0.5
    ratio = mine.sum(axis=2)[faint] / theirs.sum(axis=2)[faint]
    print(f"{engine} sun: saturated radius {r_sat_m:.3f} px against {r_sat_r:.3f}, glare ratio median "
          f"{np.median(ratio):.4f}, range {ratio.min():.4f}..{ratio.max():.4f} over {faint.sum()} px")
    assert abs(r_sat_m - r_sat_r) <= 0.5, (engine, r_sat_m, r_sat_r)
    assert faint.sum() > 500 and np.abs(ratio - 1).max() < 0.03, (engine, ratio.min(), ratio.max())
    assert np.abs(linear_from_png_pixels(png) - np.minimum(mine, 1.0)).max() < 0.01  # the PNG is the EXR, clipped


def test_solar_dataset_labels_identical_to_the_reference(tmp_path, engine: str = "cycles") -> None:
    """`solar` at 32 px, 1 sample: the Cycles dataset's labels (with sun_in_view_<camera>) equal the reference's byte for byte.

    (The labels come from the generator's shard writer, whichever engine renders; EEVEE, at ~3 s a
    32 px image on two shared cores, would add a minute for the same check.)
    """
    base = resolve({"preset": "solar", "resolution": 32, "samples": 1, "n": 4, "quiet": True, "out": str(tmp_path / "ref")})
    run(base, log=lambda *a: None)
    from starnav.generate import main as generate  # the command line, as a user runs it

    assert generate(["--engine", engine, "--preset", "solar", "--resolution", "32", "--samples", "1", "--n", "4",
                     "--quiet", "--out", str(tmp_path / "blender")]) == 0
    ref_csv = (tmp_path / "ref" / "labels" / "0000000.csv").read_text()
    assert (tmp_path / "blender" / "labels" / "0000000.csv").read_text() == ref_csv
    header = ref_csv.splitlines()[0].split(",")
    flags = [header.index(c) for c in header if c.startswith("sun_in_view_")]
    values = {line.split(",")[k] for line in ref_csv.splitlines()[1:] for k in flags}
    cams = [header[k][len("sun_in_view_"):] for k in flags]
    assert len(flags) == 6 and values == {"0", "1"}, (flags, values)  # the solar preset's ecliptic6 rig
    # The images are the same sky: every lit camera correlates with the reference's.
    lit = 0
    for line in ref_csv.splitlines()[1:]:
        row = dict(zip(header, line.split(",")))
        for cam in cams:
            a = linear_from_png_pixels(read_png(tmp_path / "ref" / row[cam]))
            b = linear_from_png_pixels(read_png(tmp_path / "blender" / row[cam]))
            if a.sum() > 0.5:
                if a.std() > 1e-3:
                    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.9, (row["index"], cam)
                else:  # blinded: uniformly saturated by the glare
                    assert a.min() == 1.0 and b.min() == 1.0, (row["index"], cam, b.min())
                lit += 1
    assert lit >= 4


def test_without_bodies_the_scene_has_no_body_objects() -> None:
    """Datasets without bodies build the scene they always did: no body points, discs or glare screen."""
    from blender_gen.scene import BlenderRenderer

    config = resolve({"engine": "cycles", "rig": "ecliptic4", "resolution": 16, "samples": 1})
    renderer = BlenderRenderer(config, load_sky(config))
    assert not renderer.has_bodies
    names = sorted(o.name for o in bpy.data.objects)
    assert names == sorted(["starnav_stars"] + [f"starnav_{c}" for c in renderer.camera_names]), names
    assert not bpy.data.images.get("starnav_glare") and len(bpy.data.materials) == 1


@pytest.mark.parametrize("engine", ["cycles", "eevee"])
def test_a_bright_planets_quad_reaches_as_far_as_the_reference_stamp(tmp_path, engine: str) -> None:
    """Jupiter at a zero point of +4 mag (flux ~500, stamp 6 px at the PNG's floor): its wings beyond the stars' 4-sigma quad
    (3.2 px) are drawn by the grown quad, as much light there as the reference's (within 10 %), and the total within 5 %."""
    from blender_gen.scene import BlenderRenderer

    config = dataclasses.replace(body_config(tmp_path, engine), zero_point_mag=4.0, exr=True, png16=False)
    sky = load_sky(config)
    ref = ReferenceRenderer(dataclasses.replace(config, engine="reference"), sky)
    centre = heliocentric_positions(config, EPOCH, ("earth",))[0]
    index, _, offset, tilt = CASES["jupiter"]
    pose = pose_towards(config, index, centre + np.array(offset), "jupiter", tilt)
    BlenderRenderer(config, sky).render_pair(pose, {("nav", ext): tmp_path / f"bright.{ext}" for ext in ("exr", "png")})
    cam = ref.rig.camera("nav")
    mine = read_exr(tmp_path / "bright.exr").astype(np.float64)
    theirs = ref.render_planes(pose, "nav").T.reshape(cam.height, cam.width, 3)
    view = body_view(config, pose)
    [jupiter] = [b for b in camera_bodies(view, cam, pose.attitude, config.psf_sigma, ideal_body_floor(config.png16, config.exr))
                 if b.name == "jupiter"]
    assert jupiter.stamp >= 6
    col, row, _ = projected(ref, config, pose, "jupiter")
    lum_m, lum_r = mine.sum(axis=2), theirs.sum(axis=2)
    rows, cols = np.mgrid[: lum_r.shape[0], : lum_r.shape[1]] + 0.5
    d = np.hypot(cols - col, rows - row)
    wing = (d > 3.7) & (d < jupiter.stamp)  # beyond the stars' quad (4 sigma = 3.2 px) and its pixel's reach
    whole = d < jupiter.stamp + 1.0
    assert lum_r[wing].max() > 100 * ideal_body_floor(config.png16, config.exr)  # the reference has light there, far above its floor
    print(f"{engine} bright jupiter: stamp {jupiter.stamp} px, wing ratio {lum_m[wing].sum() / lum_r[wing].sum():.4f}, "
          f"total ratio {lum_m[whole].sum() / lum_r[whole].sum():.4f}")
    assert abs(lum_m[wing].sum() / lum_r[wing].sum() - 1) < 0.10, (engine, lum_m[wing].sum(), lum_r[wing].sum())
    assert abs(lum_m[whole].sum() / lum_r[whole].sum() - 1) < 0.05
