"""The reference renderer's photometry, PSF and presets against independent numbers."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from starnav.errors import ConfigError
from starnav.io.png import PNGError, decode_png, encode_png
from starnav.options import resolve
from starnav.probe.poses import sample_pose
from starnav.render.psf import erf, splat
from starnav.render.reference import ReferenceRenderer
from starnav.sky.stars import load_sky


def test_erf_matches_math_erf() -> None:
    import math

    xs = np.linspace(-4, 4, 81)
    assert np.max(np.abs(erf(xs) - np.array([math.erf(x) for x in xs]))) < 2e-7


@pytest.mark.parametrize("sigma", [0.6, 0.8, 1.5])
def test_splat_conserves_flux_and_centroid(sigma: float) -> None:
    """Total signal equals the star's flux; the intensity-weighted centroid of pixel centres is its position."""
    col, row = np.array([10.3, 40.77]), np.array([20.7, 33.01])
    flux = np.array([2.0, 0.125])
    rgb = np.array([[1.0, 1.0, 1.0], [0.5, 1.0, 2.0]])
    planes = splat(col, row, flux, rgb, 64, sigma).reshape(3, 64, 64)
    rr, cc = np.mgrid[0:64, 0:64] + 0.5
    for k in range(2):
        win = (np.abs(cc - col[k]) < 8) & (np.abs(rr - row[k]) < 8)
        g = planes[1] * win
        assert g.sum() == pytest.approx(flux[k] * rgb[k, 1], rel=1e-3)
        assert (g * cc).sum() / g.sum() == pytest.approx(col[k], abs=1e-3)
        assert (g * rr).sum() / g.sum() == pytest.approx(row[k], abs=1e-3)
        # second moment of a pixel-integrated Gaussian: sigma^2 + 1/12
        var = (g * (cc - col[k]) ** 2).sum() / g.sum()
        assert var == pytest.approx(sigma**2 + 1 / 12, rel=0.02)


def test_rendered_star_flux_follows_pogson() -> None:
    """Isolated unsaturated stars in a render carry 10^(-0.4 (m - zp)) of linear signal."""
    config = resolve({"resolution": 512, "psf_sigma": 1.0})
    sky = load_sky(config)
    renderer = ReferenceRenderer(config, sky)
    pose = sample_pose(0, 3)
    from starnav.geometry.frames import project

    image = renderer.render_linear(pose, "top")
    lum = image @ np.array([0.2126, 0.7152, 0.0722])
    col, row, near = project(sky.directions_from(pose.position), pose.yaw_deg, "top", 512, 60.0, margin=20)
    inside = near & (col >= 8) & (col < 504) & (row >= 8) & (row < 504)
    idx = np.flatnonzero(inside & (sky.mag > 4.0))
    checked = 0
    for i in idx:
        others = np.flatnonzero(near)  # neighbours just off the image still spill light in
        d = np.hypot(col[others] - col[i], row[others] - row[i])
        if np.sort(d)[1] < 12:
            continue
        c, r = int(col[i]), int(row[i])
        total = lum[r - 6:r + 7, c - 6:c + 7].sum()
        assert total == pytest.approx(10 ** (-0.4 * (sky.mag[i] - config.zero_point_mag)), rel=1e-3)
        checked += 1
    assert checked >= 20


def test_bright_stars_saturate_and_faint_stars_show() -> None:
    config = resolve({"resolution": 256})
    renderer = ReferenceRenderer(config, load_sky(config))
    png = renderer.encode(renderer.render_planes(sample_pose(0, 0), "top"))
    assert png.max() == 255
    assert (png.max(axis=2) > 0).sum() > 1000


def test_seed_preset_matches_the_papers_table_1() -> None:
    """The paper's Table 1 (10,000 samples): x, z std 33.27; theta mean 0.635, std 0.309, quartiles .383/.707/.921."""
    config = resolve({"preset": "seed"})
    assert config.frame == "equatorial" and config.radius == 1000.0 and config.fov_deg == 60.0
    poses = [sample_pose(config.seed, i, config.sampler, config.position_range) for i in range(10000)]
    x = np.array([p.x for p in poses])
    z = np.array([p.z for p in poses])
    y = np.array([p.y for p in poses])
    theta = np.array([p.theta for p in poses])
    yaw = np.array([p.yaw_deg for p in poses])
    assert np.std(x) == pytest.approx(33.27, abs=1.0) and np.std(z) == pytest.approx(33.28, abs=1.0)
    assert abs(np.mean(x)) < 1.0 and abs(np.mean(z)) < 1.0
    assert np.all(np.abs(y) <= 0.1) and np.all(yaw == np.round(yaw)) and yaw.min() == 0 and yaw.max() == 179
    assert np.mean(theta) == pytest.approx(0.635, abs=0.01) and np.std(theta) == pytest.approx(0.309, abs=0.01)
    assert np.quantile(theta, [0.25, 0.5, 0.75]) == pytest.approx([0.383, 0.707, 0.921], abs=0.02)
    assert theta.max() == pytest.approx(0.99996, abs=1e-5)


def test_default_poses_are_uniform_and_shard_independent() -> None:
    poses = [sample_pose(7, i) for i in range(4000)]
    x = np.array([p.x for p in poses])
    yaw = np.array([p.yaw_deg for p in poses])
    assert x.min() >= -100 and x.max() <= 100 and np.std(x) == pytest.approx(200 / np.sqrt(12), rel=0.05)
    assert yaw.min() >= 0 and yaw.max() < 360 and np.mean(yaw) == pytest.approx(180, abs=6)
    assert sample_pose(7, 123) == poses[123] and sample_pose(8, 123) != poses[123]


def test_preset_values_yield_to_explicit_options() -> None:
    assert resolve({"preset": "seed", "radius": 1e4}).radius == 1e4
    assert resolve({"preset": "physical"}).distance_model == "catalogue"
    with pytest.raises(ConfigError, match="--radius"):
        resolve({"radius": 100.0})


def test_png_reader_decodes_other_encoders_and_rejects_garbage() -> None:
    """Pillow writes adaptive filters (Sub, Up, Average, Paeth): our reader must agree pixel for pixel."""
    rng = np.random.default_rng(0)
    img = (rng.random((40, 33, 3)) ** 4 * 255).astype(np.uint8)
    img[5:9, 5:30] = 200
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG", optimize=True)
    assert np.array_equal(decode_png(buf.getvalue()), img)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(encode_png(img)))), img)
    img16 = (rng.random((9, 7, 3)) * 65535).astype(np.uint16)
    assert np.array_equal(decode_png(encode_png(img16)), img16)
    blob = encode_png(img)
    with pytest.raises(PNGError, match="truncated"):
        decode_png(blob[: len(blob) // 2], "half.png")
    with pytest.raises(PNGError, match="not a PNG"):
        decode_png(b"GIF89a....", "x.png")
