"""Every Blender engine renders every rig: checked against the reference projection, per camera.

A rig file with a non-square (160 x 96) Brown-Conrady distorted camera at an arbitrary
mount, with its own PSF sigma, and a second camera whose vertical field of view is
not the square-pixel one (``fy != fx``, which a Blender pinhole cannot show either),
seen from uniformly drawn attitudes while moving at 3000 km/s with aberration on:
Cycles and EEVEE centroids must sit within 0.25 px (median) of ``ReferenceRenderer.project``,
each camera must keep the sky's handedness, and the built-in multi-camera rigs must
write every camera's file through ``blender_gen/make.py``.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from pathlib import Path

import bpy  # noqa: F401  (the render extra: missing bpy is a failure, not a skip)
import numpy as np
import pytest

from starnav.data.check import check_dataset
from starnav.errors import ConfigError
from starnav.geometry.rigs import load_rig
from starnav.io.imaging import linear_from_png_pixels, read_exr
from starnav.io.png import read_png
from starnav.options import resolve
from starnav.probe.poses import Pose, pose_of
from starnav.render.reference import ReferenceRenderer
from starnav.sky.stars import Sky, load_sky
from starnav.solve.compare import match, triangle_orientation
from starnav.solve.detect import detect_stars

REPO = Path(__file__).resolve().parents[1]
MAKE = REPO / "blender_gen" / "make.py"
SAMPLES = 8
RIG = """name = "odd"
[[camera]]
name = "nav"
forward = [0.3, -0.4, 0.87]
up = [0, 1, 0.2]
width = 160
height = 96
hfov_deg = 40.0
k1 = -0.05
p1 = 0.002
psf_sigma = 1.1
[[camera]]
name = "side"
forward = [-0.7, 0.2, -0.3]
up = [0, 0, 1]
width = 96
height = 128
hfov_deg = 30.0
vfov_deg = 42.0
"""
PROBE = {"attitude": "uniform", "velocity": "uniform:3000", "aberration": True, "exr": True}
SECONDS: dict[str, float] = {}


def rig_config(tmp: Path, engine: str) -> dict:
    """Generation options for the odd rig with one engine (the rig file is written into ``tmp``)."""
    path = tmp / "odd.toml"
    path.write_text(RIG)
    return {**PROBE, "rig": str(path), "engine": engine, "samples": SAMPLES}


def render_rig(engine: str, out: Path, indices: tuple[int, ...]):
    """Render the odd rig at some poses in-process; (config, sky, poses, renderer) with PNG + EXR files in ``out``."""
    from blender_gen.scene import BlenderRenderer

    config = resolve(rig_config(out, engine))
    sky = load_sky(config)
    renderer = BlenderRenderer(config, sky)
    poses = [pose_of(config, i) for i in indices]
    t = time.perf_counter()
    for pose in poses:
        renderer.render_pair(pose, {(cam, ext): out / f"{pose.index}_{cam}.{ext}"
                                    for cam in renderer.camera_names for ext in ("png", "exr")})
    SECONDS[engine] = (time.perf_counter() - t) / len(poses)
    return config, sky, poses, renderer


@pytest.fixture(scope="module")
def cycles_rig(tmp_path_factory):
    return render_rig("cycles", tmp_path_factory.mktemp("cycles_rig"), (11, 12))


def centroid_offsets(image: np.ndarray, ref: ReferenceRenderer, pose: Pose, camera: str, sky: Sky,
                     aberrated: bool = True, distorted: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detected centroids matched (1 px) to a projection of the sky: distances and mean (dcol, drow) per match.

    ``aberrated=False`` / ``distorted=False`` project without aberration / through the undistorted pinhole,
    to show that each effect is larger than the tolerance the test asks for.
    """
    cam = ref.rig.camera(camera)
    dirs = sky.directions_from(pose.position, pose.velocity_kms if aberrated else None)
    if distorted:
        col, row, inside = cam.project(dirs, pose.attitude)
    else:
        right, up, fwd = cam.axes(pose.attitude)
        with np.errstate(divide="ignore", invalid="ignore"):
            col = cam.width / 2 + cam.fx * (dirs @ right) / (dirs @ fwd)
            row = cam.height / 2 - cam.fy * (dirs @ up) / (dirs @ fwd)
        inside = (dirs @ fwd > 0) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
    det = detect_stars(image)
    m = match(det.col, det.row, col[inside], row[inside], 1.0)
    return m.distance, det.col[m.det] - col[inside][m.ref], det.row[m.det] - row[inside][m.ref]


def test_blender_cameras_match_the_rig(cycles_rig) -> None:
    """One Blender camera per rig camera: its focal length is the model's fx; fy != fx and lenses go through moved stars."""
    from blender_gen.geometry import needs_remap

    config, _, _, renderer = cycles_rig
    assert renderer.camera_names == ("nav", "side")
    for cam in renderer.rig.cameras:
        fx, fy = renderer.focal_px(cam.name)
        assert abs(fx / cam.fx - 1) < 1e-6 and abs(fy / cam.fx - 1) < 1e-6, cam.name
        assert renderer.cameras[cam.name].name == f"starnav_{cam.name}"
    side = renderer.rig.camera("side")
    assert abs(side.fy / side.fx - 1) > 0.05 and needs_remap(side) and needs_remap(renderer.rig.camera("nav"))
    assert renderer.sigma("nav") == 1.1 and renderer.sigma("side") == config.psf_sigma


def test_cycles_centroids_on_the_reference_projection(cycles_rig, tmp_path) -> None:
    config, sky, poses, renderer = cycles_rig
    ref = ReferenceRenderer(config, sky)
    out = Path(renderer.config.rig).parent
    for pose, cam in itertools.product(poses, renderer.camera_names):
        w, h = ref.size(cam)
        exr = read_exr(out / f"{pose.index}_{cam}.exr")
        png = read_png(out / f"{pose.index}_{cam}.png")
        assert exr.shape == (h, w, 3) and png.shape == (h, w, 3)
        dist, dcol, drow = centroid_offsets(exr, ref, pose, cam, sky)
        assert len(dist) >= 30, (pose.index, cam, len(dist))
        assert np.median(dist) <= 0.25, (pose.index, cam, np.median(dist))
        assert abs(dcol.mean()) < 0.08 and abs(drow.mean()) < 0.08, (pose.index, cam, dcol.mean(), drow.mean())
        # Both effects are rendered, not just tolerated: the projection without aberration (3000 km/s: ~2 px)
        # or without the lens (up to ~0.8 px at the corners) fits the render far worse.
        for flags in ({"aberrated": False}, {"distorted": False}):
            if cam == "side" and "distorted" in flags:
                continue  # no lens on this camera
            other = centroid_offsets(exr, ref, pose, cam, sky, **flags)[0]
            assert len(other) < 0.5 * len(dist) or np.median(other) > 2 * np.median(dist), (pose.index, cam, flags)
        theirs = ref.render_linear(pose, cam)
        mine = np.minimum(exr.astype(np.float64), 1.0)
        assert abs(mine.sum() / theirs.sum() - 1) < 0.03, (pose.index, cam)  # total signal, per-camera sigma included
        assert np.corrcoef(mine.ravel(), theirs.ravel())[0, 1] > 0.98, (pose.index, cam)
        assert np.abs(linear_from_png_pixels(png) - mine).max() < 0.01


def handedness_checks(config, sky: Sky, poses: list[Pose], cameras: tuple[str, ...], image_of) -> dict[str, int]:
    """Per camera, how many bright-star triangles were found in the image with the sign of their triple product.

    A triangle of lonely bright stars near the boresight is identified in the
    detections by its three side lengths alone (mirror-blind; the detections are
    unprojected through the camera model, lens included), then its signed image
    area (col right, row down) is compared with det[u1 u2 u3]: a proper camera sees
    them with the same sign.  A mirrored image fails the assertion inside.
    """
    rig = load_rig(config.rig, config.resolution, config.fov_deg)
    checked = {cam: 0 for cam in cameras}
    for pose, name in itertools.product(poses, cameras):
        cam = rig.camera(name)
        dirs = sky.directions_from(pose.position, pose.velocity_kms)
        col, row, inside = cam.project(dirs, pose.attitude)
        margin = 8.0
        central = np.flatnonzero(inside & (col > margin) & (col < cam.width - margin) & (row > margin) & (row < cam.height - margin))
        near = dirs[central] @ dirs.T > np.cos(5.0 / cam.fx)  # neighbours within ~5 px (itself included)
        lonely = (near & (sky.flux[None, :] > 0.1 * sky.flux[central][:, None])).sum(axis=1) == 1
        central = central[lonely]
        tri = central[np.argsort(-sky.flux[central])[:3]]
        if len(tri) < 3:
            continue
        u = dirs[tri]
        sides = np.degrees([np.arccos(u[1] @ u[2]), np.arccos(u[2] @ u[0]), np.arccos(u[0] @ u[1])])
        if sides.min() < 1.5 or np.diff(np.sort(sides)).min() < 0.4:
            continue  # too small or too symmetric to identify vertices by side lengths
        det = detect_stars(image_of(pose, name))
        top = det.order()[:30]
        v = cam.unproject(det.col[top], det.row[top], pose.attitude)
        angle = np.degrees(np.arccos(np.clip(v @ v.T, -1.0, 1.0)))
        tol = 2.0 * np.degrees(1.0 / cam.fx)
        found = None
        for a, b, c in itertools.permutations(range(len(top)), 3):
            if (abs(angle[b, c] - sides[0]) < tol and abs(angle[c, a] - sides[1]) < tol
                    and abs(angle[a, b] - sides[2]) < tol):
                found = top[[a, b, c]]
                break
        assert found is not None, f"pose {pose.index}, camera {name}: the bright-star triangle was not found"
        area = triangle_orientation(det.col[found], det.row[found])
        assert np.sign(area) == np.sign(np.linalg.det(u)), (pose.index, name)
        checked[name] += 1
    return checked


def test_cycles_every_camera_keeps_the_skys_handedness(cycles_rig) -> None:
    config, sky, poses, renderer = cycles_rig
    out = Path(config.rig).parent
    more = [pose_of(config, i) for i in (13, 14, 15)]
    renderer.render_pair(more[0], {})  # nothing asked, nothing rendered
    for pose in more:
        renderer.render_pair(pose, {(cam, "exr"): out / f"{pose.index}_{cam}.exr" for cam in renderer.camera_names})
    checked = handedness_checks(config, sky, poses + more, renderer.camera_names,
                                lambda pose, cam: read_exr(out / f"{pose.index}_{cam}.exr"))
    assert all(n >= 1 for n in checked.values()), checked


def test_unknown_camera_is_a_one_line_error(cycles_rig, tmp_path) -> None:
    _, _, poses, renderer = cycles_rig
    with pytest.raises(ConfigError, match="'top' is not in rig 'odd'"):
        renderer.render_pair(poses[0], {("top", "png"): tmp_path / "x.png"})
    assert not (tmp_path / "x.png").exists()


def test_eevee_renders_the_distorted_rig(tmp_path) -> None:
    config, sky, poses, _ = render_rig("eevee", tmp_path, (11,))
    ref = ReferenceRenderer(config, sky)
    for cam in ("nav", "side"):
        exr = read_exr(tmp_path / f"11_{cam}.exr")
        assert exr.shape == (ref.size(cam)[1], ref.size(cam)[0], 3)
        dist, dcol, drow = centroid_offsets(exr, ref, poses[0], cam, sky)
        assert len(dist) >= 30 and np.median(dist) <= 0.25, (cam, len(dist), np.median(dist))
        assert abs(dcol.mean()) < 0.1 and abs(drow.mean()) < 0.1, (cam, dcol.mean(), drow.mean())
        theirs = ref.render_linear(poses[0], cam)
        assert abs(np.minimum(exr, 1.0).sum() / theirs.sum() - 1) < 0.03, cam


@pytest.mark.parametrize("engine, rig", [("cycles", "ecliptic4"), ("eevee", "ecliptic4")])
def test_make_writes_every_camera_of_a_builtin_rig(tmp_path, engine, rig) -> None:
    """The README's command for a rig: every camera's file, a dataset `starnav data check` calls OK."""
    out = tmp_path / "DIR"
    extra = ["--attitude", "uniform"] if engine == "eevee" else []  # the literal command for Cycles
    proc = subprocess.run([sys.executable, str(MAKE), "--", "--engine", engine, "--rig", rig, "--n", "1", "--resolution", "64",
                           "--samples", "2", *extra, "--out", str(out)], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    check = subprocess.run([sys.executable, "-m", "starnav", "data", "check", str(out)], capture_output=True, text=True,
                           cwd=REPO, timeout=120)
    assert check.returncode == 0 and "OK" in check.stdout, check.stdout + check.stderr
    config = resolve({"rig": rig, "resolution": 64, "attitude": "uniform" if extra else "yaw"})
    rig_model = load_rig(rig, 64, config.fov_deg)
    sample = check_dataset(out).samples[0]
    assert set(sample.image_paths) == set(rig_model.names)
    sky = load_sky(config)
    ref = ReferenceRenderer(config, sky)
    pose = pose_of(config, 0)
    lit = 0
    for cam in rig_model.cameras:
        image = linear_from_png_pixels(read_png(sample.image_paths[cam.name]))
        assert image.shape == (cam.height, cam.width, 3), cam.name
        theirs = np.minimum(ref.render_linear(pose, cam.name), 1.0)
        if theirs.sum() > 0.5:  # a camera with stars in view: the same sky as the reference's
            assert np.corrcoef(image.ravel(), theirs.ravel())[0, 1] > 0.9, cam.name
            lit += 1
    assert lit >= 2


def test_cycles_tracker3_physical_orbital_aberration(tmp_path) -> None:
    """Three 1024 px, 20 deg trackers, Hipparcos distances, orbital velocity (~30 km/s, aberration on by the preset).

    At fx = 2904 px the ~1e-4 rad aberration moves stars by ~0.3 px: rendered, the
    centroids sit on the aberrated projection, and fit the unaberrated one worse.
    """
    from blender_gen.scene import BlenderRenderer

    config = resolve({"engine": "cycles", "rig": "tracker3", "attitude": "uniform", "velocity": "orbital",
                      "preset": "physical", "samples": 2})
    assert config.aberration
    sky = load_sky(config)
    renderer = BlenderRenderer(config, sky)
    ref = ReferenceRenderer(config, sky)
    pose = pose_of(config, 0)
    renderer.render_pair(pose, {(cam, "png"): tmp_path / f"{cam}.png" for cam in renderer.camera_names})
    for cam in renderer.camera_names:
        image = linear_from_png_pixels(read_png(tmp_path / f"{cam}.png"))
        assert image.shape == (1024, 1024, 3)
        dist = centroid_offsets(image, ref, pose, cam, sky)[0]
        still = centroid_offsets(image, ref, pose, cam, sky, aberrated=False)[0]
        assert len(dist) >= 20 and np.median(dist) <= 0.25, (cam, len(dist), np.median(dist))
        assert np.median(still) > 2 * np.median(dist), (cam, np.median(still), np.median(dist))
