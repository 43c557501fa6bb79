"""The Blender generator (blender_gen) checked against the reference geometry, with real bpy renders.

Small images and few samples keep the whole file to well under a minute of
render time: the star emitters are smooth Gaussian profiles, so even 8 samples
give centroids within a few hundredths of a pixel.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import bpy  # noqa: F401,E402  (the render extra: missing bpy is a failure, not a skip)
import numpy as np
import pytest

from starnav.data.layout import LABEL_COLUMNS, read_label_rows  # noqa: E402
from starnav.geometry.frames import camera_axes, focal_length_px, unproject  # noqa: E402
from starnav.io.imaging import linear_from_png_pixels, read_exr  # noqa: E402
from starnav.io.png import read_png  # noqa: E402
from starnav.options import resolve  # noqa: E402
from starnav.probe.poses import Pose, sample_pose  # noqa: E402
from starnav.render.reference import ReferenceRenderer  # noqa: E402
from starnav.sky.stars import Sky, load_sky  # noqa: E402
from starnav.solve.compare import compare_to_reference, match, triangle_orientation  # noqa: E402
from starnav.solve.detect import detect_stars  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MAKE = REPO / "blender_gen" / "make.py"
RES, SAMPLES = 192, 8


def make(*args: str, check: bool = True, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run `python blender_gen/make.py ARGS` in a subprocess."""
    proc = subprocess.run([sys.executable, str(MAKE), *args], capture_output=True, text=True, cwd=REPO, timeout=timeout)
    if check:
        assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


def linear_png(path: Path) -> np.ndarray:
    return linear_from_png_pixels(read_png(path))


def paths_for(folder: Path, index: int, exts=("png", "exr")) -> dict[tuple[str, str], Path]:
    return {(cam, ext): folder / f"{index}_{cam}.{ext}" for cam in ("top", "bottom") for ext in exts}


@pytest.fixture(scope="module")
def cycles_renders(tmp_path_factory):
    """Two poses rendered in-process by Cycles (PNG + EXR), with the config and sky used."""
    from blender_gen.scene import BlenderRenderer

    out = tmp_path_factory.mktemp("cycles")
    config = resolve({"engine": "cycles", "resolution": RES, "samples": SAMPLES, "exr": True})
    sky = load_sky(config)
    renderer = BlenderRenderer(config, sky)
    assert renderer.name == "cycles" and renderer.version.startswith("blender ")
    poses = [sample_pose(config.seed, i) for i in (0, 1)]
    for pose in poses:
        renderer.render_pair(pose, paths_for(out, pose.index))
    return config, sky, poses, out


def test_centroids_and_brightness_match_reference(cycles_renders) -> None:
    config, sky, poses, out = cycles_renders
    for pose, cam in itertools.product(poses, ("top", "bottom")):
        png = read_png(out / f"{pose.index}_{cam}.png")
        assert png.shape == (RES, RES, 3) and png.dtype == np.uint8
        s = compare_to_reference(linear_from_png_pixels(png), sky, pose, cam, RES, config.fov_deg)
        assert s["scored"] >= 100, s
        assert s["median_offset"] <= 0.25, s
        assert abs(s["mean_dcol"]) < 0.05 and abs(s["mean_drow"]) < 0.05, s  # no shift, no half-pixel slip
        assert s["spearman"] > 0.9, s
        exr = compare_to_reference(read_exr(out / f"{pose.index}_{cam}.exr"), sky, pose, cam, RES, config.fov_deg)
        assert 0.95 < exr["flux_ratio"] < 1.05, exr  # total signal per star = sky.flux at the reference exposure


def test_pixels_agree_with_reference_renderer(cycles_renders) -> None:
    config, sky, poses, out = cycles_renders
    ref = ReferenceRenderer(config, sky)
    for pose, cam in itertools.product(poses, ("top", "bottom")):
        mine = read_exr(out / f"{pose.index}_{cam}.exr").astype(np.float64)
        theirs = ref.render_linear(pose, cam)
        clipped = np.minimum(mine, 1.0)
        assert abs(clipped.sum() / theirs.sum() - 1.0) < 0.03
        assert np.corrcoef(clipped.ravel(), theirs.ravel())[0, 1] > 0.98
        png = linear_png(out / f"{pose.index}_{cam}.png")
        assert np.abs(png - clipped).max() < 0.01  # the PNG is the sRGB encoding of the linear image


def test_triangle_of_bright_stars_keeps_its_handedness(cycles_renders) -> None:
    """Identify a bright-star triangle by its side lengths alone (mirror-blind), then compare orientations.

    Seen from inside the sphere by a proper camera, three directions u1, u2, u3
    appear with signed image area (col right, row down) of the sign of det[u1 u2 u3].
    """
    config, sky, poses, out = cycles_renders
    f = focal_length_px(RES, config.fov_deg)
    checked = 0
    for pose, cam in itertools.product(poses, ("top", "bottom")):
        fwd = camera_axes(pose.yaw_deg, cam)[2]
        dirs = sky.directions_from(pose.position)
        central = np.flatnonzero(dirs @ fwd > np.cos(np.radians(config.fov_deg * 0.4)))
        near = dirs[central] @ dirs.T > np.cos(5.0 / f)  # neighbours within 5 px (itself included)
        lonely = (near & (sky.flux[None, :] > 0.1 * sky.flux[central][:, None])).sum(axis=1) == 1
        central = central[lonely]
        tri = central[np.argsort(-sky.flux[central])[:3]]
        u = dirs[tri]
        sides = np.degrees([np.arccos(u[1] @ u[2]), np.arccos(u[2] @ u[0]), np.arccos(u[0] @ u[1])])
        if sides.min() < 2.0 or np.diff(np.sort(sides)).min() < 0.5:
            continue  # too small or too symmetric to identify vertices by side lengths
        det = detect_stars(linear_png(out / f"{pose.index}_{cam}.png"))
        top = det.order()[:15]
        v = unproject(det.col[top], det.row[top], 0.0, "top", RES, config.fov_deg)  # any camera: angles only
        found = None
        for a, b, c in itertools.permutations(range(len(top)), 3):
            s = np.degrees([np.arccos(np.clip(v[b] @ v[c], -1, 1)), np.arccos(np.clip(v[c] @ v[a], -1, 1)),
                            np.arccos(np.clip(v[a] @ v[b], -1, 1))])
            if np.abs(s - sides).max() < 2.0 * np.degrees(1.0 / f):
                found = top[[a, b, c]]
                break
        assert found is not None, "the bright-star triangle was not found in the render"
        image_area = triangle_orientation(det.col[found], det.row[found])
        assert np.sign(image_area) == np.sign(np.linalg.det(u)), (pose, cam)
        checked += 1
    assert checked >= 2


def test_off_axis_stars_keep_their_flux_and_position(tmp_path: Path) -> None:
    """Equal stars from the centre to the corners: same total signal, centroids on the projection."""
    from blender_gen.scene import BlenderRenderer

    res = 128
    config = resolve({"engine": "cycles", "resolution": res, "samples": SAMPLES, "exr": True})
    grid = np.linspace(8.3, res - 7.6, 5)
    cols, rows = (a.ravel() for a in np.meshgrid(grid, grid))
    unit = unproject(cols, rows, 0.0, "top", res, config.fov_deg)
    n = len(unit)
    sky = Sky(unit=unit, distance=np.full(n, config.radius), flux=np.full(n, 0.5), rgb=np.ones((n, 3)),
              mag=np.full(n, 3.75), ident=np.arange(n), catalog_name="grid", distance_model="sphere")
    pose = Pose(index=0, x=0.0, z=0.0, y=0.0, yaw_deg=0.0)
    BlenderRenderer(config, sky).render_pair(pose, paths_for(tmp_path, 0, ("exr",)))
    det = detect_stars(read_exr(tmp_path / "0_top.exr"))
    m = match(det.col, det.row, cols, rows, 1.0)
    assert len(m) == n
    assert np.max(m.distance) < 0.1
    np.testing.assert_allclose(det.flux[m.det], 0.5, rtol=0.05)
    off_axis = np.hypot(cols - res / 2, rows - res / 2)[m.ref]
    corner, centre = det.flux[m.det][off_axis > 70], det.flux[m.det][off_axis < 1]
    assert abs(corner.mean() / centre.mean() - 1.0) < 0.03


def test_physical_preset_hipparcos_distances(tmp_path: Path) -> None:
    """Stars at 1e12-unit distances render from the same float32-safe geometry."""
    from blender_gen.scene import BlenderRenderer

    config = resolve({"engine": "cycles", "preset": "physical", "resolution": 128, "samples": 4, "mag_limit": 5.0})
    sky = load_sky(config)
    assert sky.distance.max() > 1e10
    pose = sample_pose(config.seed, 5, config.sampler, config.position_range)
    BlenderRenderer(config, sky).render_pair(pose, paths_for(tmp_path, 5, ("png",)))
    for cam in ("top", "bottom"):
        s = compare_to_reference(linear_png(tmp_path / f"5_{cam}.png"), sky, pose, cam, 128, config.fov_deg)
        assert s["scored"] >= 10 and s["median_offset"] <= 0.25, s


def test_literal_make_command(tmp_path: Path) -> None:
    """The README's command, verbatim: 512 px, default samples."""
    out = tmp_path / "DIR"
    proc = subprocess.run([sys.executable, "blender_gen/make.py", "--", "--n", "2", "--offset", "2000", "--out", str(out)],
                          capture_output=True, text=True, cwd=REPO, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = read_label_rows(out / "labels" / "0002000.csv")
    assert [int(r["index"]) for r in rows] == [2000, 2001]
    assert tuple(rows[0]) == LABEL_COLUMNS
    for r in rows:
        for cam in ("top", "bottom"):
            img = read_png(out / r[cam])
            assert img.shape == (512, 512, 3) and img.max() == 255  # bright stars saturate
    assert "Fra:" not in proc.stdout  # Blender's per-render chatter is silenced


def test_shards_give_identical_pixels(tmp_path: Path) -> None:
    common = ["--resolution", "96", "--samples", "4"]
    make("--n", "4", "--offset", "0", "--out", str(tmp_path / "a"), "--quiet", *common)
    make("--n", "2", "--offset", "2", "--out", str(tmp_path / "b"), "--quiet", *common)
    for i, cam in itertools.product((2, 3), ("top", "bottom")):
        a = read_png(tmp_path / "a" / "images" / f"{i:07d}_{cam}.png")
        b = read_png(tmp_path / "b" / "images" / f"{i:07d}_{cam}.png")
        assert np.array_equal(a, b), (i, cam)


def test_kill_mid_shard_then_resume(tmp_path: Path) -> None:
    out = tmp_path / "d"
    args = [sys.executable, str(MAKE), "--n", "12", "--out", str(out), "--resolution", "128", "--samples", "8", "--quiet"]
    proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "images" / "0000000_bottom.png"
    deadline = time.monotonic() + 90
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert first.exists(), "the first pair never landed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(list((out / "images").glob("*.png")))
    assert done_before < 24, "the shard finished before the kill; the test proves nothing"
    rerun = make("--n", "12", "--out", str(out), "--resolution", "128", "--samples", "8")
    rows = read_label_rows(out / "labels" / "0000000.csv")
    assert [int(r["index"]) for r in rows] == list(range(12))
    pngs = sorted((out / "images").iterdir())
    assert [p.name for p in pngs] == sorted(f"{i:07d}_{c}.png" for i in range(12) for c in ("top", "bottom"))
    for p in pngs:
        assert read_png(p).shape == (128, 128, 3)  # no truncated file
    assert "done before" in rerun.stdout


def test_eevee_renders_headless(tmp_path: Path) -> None:
    out = tmp_path / "e"
    make("--engine", "eevee", "--n", "1", "--offset", "3", "--out", str(out), "--resolution", "128", "--samples", "4",
         timeout=240)
    config = resolve({"resolution": 128})
    sky = load_sky(config)
    pose = sample_pose(0, 3)
    for cam in ("top", "bottom"):
        s = compare_to_reference(linear_png(out / "images" / f"0000003_{cam}.png"), sky, pose, cam, 128, config.fov_deg)
        assert s["scored"] >= 30 and s["median_offset"] <= 0.25 and s["spearman"] > 0.9, s


@pytest.mark.parametrize("args", [["--n", "0"], ["--bogus", "1"], ["--resolution", "8"], ["--engine", "povray"],
                                  ["--samples", "-3"], ["--device", "tpu"]])
def test_bad_arguments_one_line_error(args: list[str], tmp_path: Path) -> None:
    proc = make(*args, "--out", str(tmp_path / "x"), check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("make.py: error:"), proc.stderr


def test_unwritable_output_folder(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = make("--n", "1", "--resolution", "32", "--samples", "1", "--out", str(blocker / "data"), check=False)
    assert proc.returncode == 2
    errors = [ln for ln in proc.stderr.splitlines() if "error" in ln]
    assert len(errors) == 1 and errors[0].startswith("make.py: error:") and str(blocker) in errors[0], proc.stderr


def test_gpu_request_renders_on_a_gpu_or_is_a_clear_error(tmp_path: Path) -> None:
    proc = make("--device", "gpu", "--n", "1", "--resolution", "32", "--samples", "1", "--out", str(tmp_path / "g"),
                check=False)
    if proc.returncode == 0:  # a machine with a GPU Cycles can use: the render must be real
        assert read_png(tmp_path / "g" / "images" / "0000000_top.png").shape == (32, 32, 3)
        return
    assert proc.returncode == 2
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("make.py: error:")]
    assert len(errors) == 1 and "--device gpu" in errors[0], proc.stderr


def test_script_args_under_python_and_blender() -> None:
    sys.path.insert(0, str(MAKE.parent))
    try:
        import make as make_module
    finally:
        sys.path.remove(str(MAKE.parent))
    script = str(MAKE)
    assert make_module.script_args([script, "--n", "2"]) == ["--n", "2"]
    assert make_module.script_args([script, "--", "--n", "2"]) == ["--n", "2"]
    assert make_module.script_args(["blender", "-b", "-P", script, "--", "--n", "2"]) == ["--n", "2"]
    assert make_module.script_args(["blender", "-b", "-P", script]) == []
