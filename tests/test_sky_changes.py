"""The sensor's missing and false stars (sensor_render.sky_changes) and the sparse image that carries them as lists.

The missing stars are checked against the reference renderer run on the catalogue without
them, the false stars (debris glints) against their own draws (count, flux, position), and
a :class:`starnav.sensor.sparse.SparseImage` with light removed and added against its dense image,
through the compiled optics PSF and without it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from starnav import jit
from starnav.options import resolve
from starnav.probe.poses import pose_of
from starnav.render.reference import ReferenceRenderer
from starnav.sensor.model import BUILTIN
from starnav.sensor.optics import convolve, psf_kernel
from starnav.sensor.render import missing_stars, sky_changes
from starnav.sensor.rng import frame_rng
from starnav.sensor.sparse import NO_PIXELS, SparseImage, apply_pixel_changes, convolve_electrons, convolve_lit, convolve_sparse
from starnav.sky.stars import load_sky
from tests.test_sensor_rig import RIG  # three cameras: two lensed 160 x 96, one pinhole 96 x 128


def _config(tmp_path, rig: bool):
    opts = {"n": 8, "resolution": 256, "sensor": "cheap", "out": str(tmp_path)}
    if rig:
        path = tmp_path / "trio.toml"
        path.write_text(RIG)
        opts.update({"rig": str(path), "attitude": "uniform", "preset": "physical"})
    return resolve(opts)


def _without(sky, drop: np.ndarray):
    keep = np.ones(len(sky), dtype=bool)
    keep[drop] = False
    return dataclasses.replace(sky, unit=sky.unit[keep], distance=sky.distance[keep], flux=sky.flux[keep], rgb=sky.rgb[keep],
                               mag=sky.mag[keep], ident=sky.ident[keep])


def _dense(shape: tuple[int, int], lit: np.ndarray, values: np.ndarray) -> np.ndarray:
    img = np.zeros(shape[0] * shape[1], dtype=np.float64)
    img[np.asarray(lit)] = values
    return img.reshape(shape)


@pytest.mark.parametrize("rig", [False, True], ids=["seed rig", "any rig, uniform attitude"])
def test_missing_stars_leave_the_frame_rendered_without_them(tmp_path, rig):
    """The frame less the missing stars' light is the reference renderer's frame of the catalogue without those stars."""
    config = _config(tmp_path, rig)
    sky = load_sky(config)
    sensor = dataclasses.replace(BUILTIN["cheap"], false_stars=0.0, missing_star_fraction=0.05)
    missing = missing_stars(sky, config.seed, sensor.missing_star_fraction)
    assert 0 < missing.size < len(sky)
    full, without = ReferenceRenderer(config, sky), ReferenceRenderer(config, _without(sky, missing))
    removed_light = 0.0
    for index in range(4):
        pose = pose_of(config, index)
        for camera in full.cameras:
            w, h = full.size(camera)
            removed, added = sky_changes(sensor, config, sky, pose, camera, h, w, frame_rng(config.seed, index, camera))
            assert added[0].size == 0
            lit, values = full.render_lit(pose, camera, luminance=True)
            image = SparseImage((h, w), np.asarray(lit, dtype=np.int64), values[0].astype(np.float32), removed, NO_PIXELS)
            lit0, values0 = without.render_lit(pose, camera, luminance=True)
            expected = _dense((h, w), lit0, values0[0])
            got = image.dense()
            scale = max(float(values[0].max(initial=0.0)), 1e-3)
            assert np.abs(got - expected).max() <= 2e-6 * scale, (index, camera)
            removed_light += float(values[0].sum() - got.sum())
    assert removed_light > 0  # some missing stars were in view, and their light went


@pytest.mark.parametrize("rig", [False, True], ids=["seed rig", "any rig, uniform attitude"])
def test_false_stars_are_their_draws_as_point_sources(tmp_path, rig):
    """The glints: a Poisson count of the sensor's mean, each the flux of its drawn magnitude centred on its drawn position."""
    config = _config(tmp_path, rig)
    sensor = dataclasses.replace(BUILTIN["cheap"], false_stars=4.0, missing_star_fraction=0.0)
    renderer = ReferenceRenderer(config, load_sky(config))
    counts, checked = [], 0
    for index in range(60):
        pose = pose_of(config, index)
        camera = list(renderer.cameras)[index % 2]
        w, h = renderer.size(camera)
        removed, (lit, values) = sky_changes(sensor, config, None, pose, camera, h, w, frame_rng(config.seed, index, camera))
        assert removed[0].size == 0
        rng = frame_rng(config.seed, index, camera)  # the documented draws: count, columns, rows, magnitudes
        n = int(rng.poisson(sensor.false_stars))
        col, row = rng.uniform(0, w, n), rng.uniform(0, h, n)
        mag = rng.uniform(sensor.false_star_mag[0], sensor.false_star_mag[1], n)
        flux = 10.0 ** (-0.4 * (mag - config.zero_point_mag))
        counts.append(n)
        img = _dense((h, w), lit, values)
        if n == 0:
            assert lit.size == 0
            continue
        sigma = renderer.sigma(camera)  # the renderer's PSF for this camera
        box = int(np.ceil(5 * sigma)) + 1
        for k in range(n):
            others = np.hypot(col - col[k], row - row[k])
            inside = box <= col[k] < w - box and box <= row[k] < h - box
            if not inside or np.sort(others)[1:2].min(initial=1e9) < 4 * box:
                continue  # whole, and alone
            x0, y0 = int(col[k]) - box, int(row[k]) - box
            cut = img[y0:y0 + 2 * box + 1, x0:x0 + 2 * box + 1]
            ys, xs = np.mgrid[y0:y0 + 2 * box + 1, x0:x0 + 2 * box + 1] + 0.5  # pixel centres
            assert abs(cut.sum() / flux[k] - 1.0) < 1e-3
            assert abs((cut * xs).sum() / cut.sum() - col[k]) < 0.02 and abs((cut * ys).sum() / cut.sum() - row[k]) < 0.02
            checked += 1
        whole = (col >= box) & (col < w - box) & (row >= box) & (row < h - box)
        assert flux[whole].sum() * (1 - 1e-3) <= img.sum() <= flux.sum() * (1 + 1e-3)  # no light but theirs (some leaves at edges)
    assert checked >= 60
    assert abs(np.mean(counts) - sensor.false_stars) < 4 * np.sqrt(sensor.false_stars / len(counts))


def _changed_images() -> list[SparseImage]:
    """Sparse images with light removed (some below zero: floored) and added, on lit pixels and others; odd sizes and corners."""
    rng = np.random.default_rng(3)
    images = []
    for h, w in ((64, 64), (37, 70), (96, 160)):
        n = h * w
        index = rng.choice(n, n // 6, replace=False)
        index = np.concatenate([index, [0, w - 1, n - w, n - 1]])
        index = np.unique(index)
        rng.shuffle(index)
        values = (rng.random(index.size) * 2).astype(np.float32)
        removed = rng.choice(n, n // 10, replace=False)
        removed_values = (rng.random(removed.size) * 1.5).astype(np.float32)  # larger than the pixel's light, often
        added = rng.choice(n, n // 20, replace=False)
        added_values = (rng.random(added.size) * 0.5).astype(np.float32)
        images.append(SparseImage((h, w), index.astype(np.int64), values, (removed.astype(np.int64), removed_values),
                                  (added.astype(np.int64), added_values)))
    return images


def test_sparse_image_with_changes_is_its_dense_image():
    """dense(): the lit values, light removed (floored at 0) then added; lit(): its non-zero pixels, with and without numba."""
    for image in _changed_images():
        h, w = image.shape
        expected = np.zeros(h * w, dtype=np.float32)
        expected[image.index] = image.values
        for i, v in zip(*image.removed):  # one pixel at a time, as the docstring says
            expected[i] = max(np.float32(expected[i] - v), np.float32(0.0))
        for i, v in zip(*image.added):
            expected[i] = np.float32(expected[i] + v)
        assert np.array_equal(image.dense().reshape(-1), expected)
        assert np.count_nonzero(expected) < image.index.size + image.added[0].size  # some pixels were floored to 0
        for on in (False, True):
            assert jit.set_enabled(on) is on
            try:
                q, v = image.lit()
            finally:
                jit.set_enabled(None)
            order = np.argsort(q)
            assert np.array_equal(q[order], np.flatnonzero(expected)) and np.array_equal(v[order], expected[q[order]])


def test_sparse_image_with_changes_convolves_as_its_dense_image():
    """The compiled optics PSF on the lists (light removed and added) gives convolve_sparse's and convolve's sums bit for bit;
    with the electrons fused in (convolve_electrons), numpy's max(sum x response, 0) and the pixels above the threshold."""
    psfs = [psf_kernel(dataclasses.replace(BUILTIN["cheap"], psf=psf, psf_sigma_px=0.7)) for psf in ("defocus", "gaussian")]
    for image in _changed_images():
        dense = image.dense()
        for kernel in psfs:
            assert jit.set_enabled(True)
            try:
                q, v = convolve_lit(image, kernel)
            finally:
                jit.set_enabled(None)
            q0, v0 = convolve_sparse(dense, kernel)
            assert np.array_equal(q, q0) and np.array_equal(v, v0)
            full = convolve(dense, kernel).reshape(-1)
            assert np.array_equal(v, full[q]) and not np.delete(full, q).any()
            resp = np.random.default_rng(q.size).normal(1.0, 1.0, dense.size).astype(np.float32)  # some negative: floored
            threshold = np.float32(np.median(v))
            assert jit.set_enabled(True)
            try:
                q1, lam, over = convolve_electrons(image, kernel, resp, threshold)
            finally:
                jit.set_enabled(None)
            expected = np.maximum(v * resp[q], np.float32(0.0))
            assert np.array_equal(q1, q) and np.array_equal(lam, expected) and np.array_equal(over, q[expected > threshold])
            assert 0 < over.size < q.size and (lam == 0).any()


def test_apply_pixel_changes_is_in_place_and_floors_at_zero():
    """The removal floors each pixel at 0 before the additions (a pixel emptied and then lit holds the added light)."""
    flat = np.array([1.0, 2.0, 0.0, 5.0], dtype=np.float32)
    out = apply_pixel_changes(flat, (np.array([0, 1, 3]), np.array([3.0, 0.5, 5.0], np.float32)),
                              (np.array([0, 2]), np.array([0.25, 1.0], np.float32)))
    assert out is flat
    assert flat.tolist() == [0.25, 1.5, 1.0, 0.0]


def test_generator_leaves_the_missing_stars_out_as_removing_them_would(tmp_path):
    """The generator renders without the missing stars (render_lit's leave_out): the frame the removal path gives from the
    full render, up to float rounding where a pixel's code sits on a boundary (the same draws)."""
    from starnav.sensor.render import _luminance_and_support, develop_table, sensor_frame

    config = _config(tmp_path, False)
    sky = load_sky(config)
    sensor = BUILTIN["cheap"]
    renderer = ReferenceRenderer(config, sky)
    missing = missing_stars(sky, config.seed, sensor.missing_star_fraction)
    develop = develop_table(sensor, config)
    differing = total = removed_pixels = 0
    for index in range(4):
        pose = pose_of(config, index)
        for camera in renderer.cameras:
            full = _luminance_and_support(renderer, pose, camera, config, sparse=True)[0]
            without = _luminance_and_support(renderer, pose, camera, config, sparse=True, leave_out=missing)[0]
            removed, _ = sky_changes(sensor, config, sky, pose, camera, 256, 256, frame_rng(config.seed, index, camera))
            removed_pixels += removed[0].size
            assert np.abs(without.dense() - SparseImage(full.shape, full.index, full.values, removed).dense()).max() < 1e-6
            a = sensor_frame(full, config, sensor, pose, camera, sky, None, develop)
            b = sensor_frame(without, config, sensor, pose, camera, None, None, develop)
            differing += int(np.count_nonzero(a != b))
            total += a.size
    assert removed_pixels > 0 and differing <= 1e-4 * total
