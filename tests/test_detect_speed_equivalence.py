"""The sparse star detector (``detect_stars``) against the dense pipeline it replaced, on real renders.

``_detect_stars_dense`` is the former ``detect_stars`` kept verbatim as the reference: full-image
labelling, :func:`deblend`, :func:`grow_labels` and per-label sums over every pixel.  The sparse
detector works on the pixels above threshold and their neighbours only; its detections must be
the same, bit for bit and in the same order, on reference renders (crowded 512 px fields, as the
solver's benchmark sees them) and on harder frames (background and noise, saturation, a blend of
many peaks), for every option.
"""

from __future__ import annotations

import numpy as np
import pytest

from starnav.io.imaging import linear_from_png_pixels
from starnav.options import resolve
from starnav.probe.poses import sample_pose
from starnav.render.reference import ReferenceRenderer
from starnav.sky.stars import load_sky
from starnav.solve.background import background_level
from starnav.solve.components import _label_sparse, deblend, grow_labels, label_components
from starnav.solve.detect import DEFAULT_THRESHOLD, SATURATION, Detections, detect_stars, luminance


def _detect_stars_dense(image, threshold=None, nsigma=5.0, min_pixels=1, grow=1, connectivity=8, split=True) -> Detections:
    """The former ``detect_stars`` (dense, whole-image passes), kept as the reference implementation."""
    img = np.asarray(image, dtype=np.float64)
    lum = luminance(img)
    bg, sigma = background_level(lum)
    thr = max(DEFAULT_THRESHOLD, nsigma * sigma) if threshold is None else float(threshold)
    labels, count = label_components(lum - bg > thr, connectivity)
    if split and count:
        labels, count = deblend(labels, lum - bg, thr)
    empty = np.zeros(0)
    if count == 0:
        return Detections(empty, empty, empty, empty, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
    labelled = labels[labels > 0]
    npix = np.bincount(labelled, minlength=count + 1)[1:]
    chan_max = np.maximum(np.maximum(img[..., 0], img[..., 1]), img[..., 2]) if img.ndim == 3 else img
    sat = np.zeros(count + 1, dtype=bool)
    sat[labels[chan_max >= SATURATION]] = True
    sat[0] = False
    grown = grow_labels(labels, grow) if grow > 0 else labels
    flat = grown.ravel()
    sel = flat > 0
    lab = flat[sel]
    w = np.clip(lum.ravel()[sel] - bg, 0.0, None)
    rr, cc = np.divmod(np.flatnonzero(sel), lum.shape[1])
    flux = np.bincount(lab, weights=w, minlength=count + 1)[1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        col = np.bincount(lab, weights=w * (cc + 0.5), minlength=count + 1)[1:] / flux
        row = np.bincount(lab, weights=w * (rr + 0.5), minlength=count + 1)[1:] / flux
    peak = np.zeros(count + 1)
    value = lum.ravel()[sel] - bg
    order = np.lexsort((value, lab))
    last = np.r_[lab[order][1:] != lab[order][:-1], True]
    peak[lab[order][last]] = np.maximum(value[order][last], 0.0)
    keep = (npix >= min_pixels) & (flux > 0)
    return Detections(col=col[keep], row=row[keep], flux=flux[keep], peak=peak[1:][keep],
                      npix=npix[keep].astype(np.int64), saturated=sat[1:][keep])


def _background_level_ref(lum: np.ndarray) -> tuple[float, float]:
    """The former ``background_level`` (always the medians), kept as the reference."""
    if lum.ndim == 2 and lum.size > 1 << 16:
        lum = lum[::2, ::2]
    med = float(np.median(lum))
    return med, float(1.4826 * np.median(np.abs(lum - med)))


FIELDS = ("col", "row", "flux", "peak", "npix", "saturated")


def assert_identical(new: Detections, old: Detections) -> None:
    """Same detections, same order, bit for bit (NaN-free: every kept flux is positive)."""
    assert len(new) == len(old)
    for name in FIELDS:
        a, b = getattr(new, name), getattr(old, name)
        assert a.dtype == b.dtype, name
        assert np.array_equal(a, b), (name, np.flatnonzero(a != b)[:5])


@pytest.fixture(scope="module")
def renders() -> list[np.ndarray]:
    """Both cameras of three default-preset poses at 512 px (8-bit PNG pixels, decoded to linear light)."""
    config = resolve({"n": 1, "out": "unused", "resolution": 512})
    renderer = ReferenceRenderer(config, load_sky(config))
    out = []
    for i in range(3):
        pose = sample_pose(config.seed, 300 + i, config.sampler, config.position_range)
        for cam in ("top", "bottom"):
            out.append(linear_from_png_pixels(renderer.encode(renderer.render_planes(pose, cam))))
    return out


def test_sparse_detector_equals_dense_on_renders(renders) -> None:
    blended = 0
    for img in renders:
        new, old = detect_stars(img), _detect_stars_dense(img)
        assert len(new) > 300  # crowded 60 deg fields: hundreds of stars, many of them blends
        assert_identical(new, old)
        blended += len(old) - len(_detect_stars_dense(img, split=False))
    assert blended > 20  # deblending was exercised


@pytest.mark.parametrize("kwargs", [
    {"split": False}, {"grow": 0}, {"grow": 2}, {"grow": 3, "split": False}, {"connectivity": 4},
    {"min_pixels": 3}, {"threshold": 0.02}, {"threshold": 0.0005, "grow": 2},
])
def test_sparse_detector_equals_dense_for_every_option(renders, kwargs) -> None:
    img = renders[0]
    new, old = detect_stars(img, **kwargs), _detect_stars_dense(img, **kwargs)
    assert len(new) > 50
    assert_identical(new, old)


def test_sparse_detector_equals_dense_with_background_noise_and_saturation(renders) -> None:
    rng = np.random.default_rng(7)
    img = np.minimum(renders[1] * 40.0, 1.0) + 0.02 + rng.normal(0.0, 0.001, renders[1].shape)  # bright stars clip
    new, old = detect_stars(img), _detect_stars_dense(img)
    assert background_level(luminance(img))[0] > 0.01 and old.saturated.sum() > 10
    assert_identical(new, old)
    grey = luminance(renders[2])  # an (H, W) frame
    assert_identical(detect_stars(grey), _detect_stars_dense(grey))


def test_sparse_detector_equals_dense_on_many_peak_blends_and_edges() -> None:
    rng = np.random.default_rng(11)
    img = np.zeros((64, 80))
    img[5:30, 10:40] = 0.01 + rng.uniform(0.0, 0.01, (25, 30))  # one component with dozens of local maxima
    img[40:50, 50:56] = 0.01 + rng.uniform(0.0, 0.01, (10, 6))  # a smaller one (few peaks)
    img[0, :] = img[-1, :] = 0.02  # components along the border: growth and peaks clipped by the edge
    img[:, 0] = rng.uniform(0.0, 0.03, 64)
    img[60:, 75:] = 1.0  # a saturated corner
    img[20, 60] = img[20, 62] = 0.5  # two single pixels sharing a grown neighbour
    dense_unsplit = _detect_stars_dense(img, split=False)
    for kwargs in ({}, {"grow": 2}, {"connectivity": 4}):
        new, old = detect_stars(img, **kwargs), _detect_stars_dense(img, **kwargs)
        assert len(old) > len(dense_unsplit) + 20
        assert_identical(new, old)


def test_black_sky_background_shortcut_equals_the_medians(renders) -> None:
    rng = np.random.default_rng(4)
    half = np.zeros((10, 10))
    half.flat[:50] = 1.0  # exactly half zeros: the median is 0.5, no shortcut
    one_more = half.copy()
    one_more.flat[49] = 0.0  # 51 zeros: the median is 0
    neg_zero = one_more.copy()
    neg_zero.flat[60:] = -0.0
    odd = np.zeros(101)
    odd[:50] = 2.0
    cases = [luminance(r) for r in renders] + [half, one_more, neg_zero, odd, odd[:-1], -one_more,
                                               np.where(one_more > 0, np.nan, 0.0), rng.normal(0.0, 1e-3, (300, 300)),
                                               np.zeros((600, 600)), np.zeros(0 + 1)]
    shortcut = 0
    for lum in cases:
        got, ref = background_level(lum), _background_level_ref(lum)
        assert np.array_equal(got, ref, equal_nan=True) and np.array_equal(np.signbit(got), np.signbit(ref)), (got, ref)
        shortcut += got == (0.0, 0.0)
    assert shortcut >= 8


@pytest.mark.parametrize("connectivity", [8, 4])
def test_run_labelling_numbers_components_as_scipy(connectivity) -> None:
    """Labels of the sparse run labelling equal label_components' (same numbers) on masks from sparse to mazes."""
    rng = np.random.default_rng(5)
    snake = np.zeros((9, 9), dtype=bool)
    snake[::2, :] = True
    for r in range(1, 9, 2):
        snake[r, 8 if r % 4 == 1 else 0] = True  # one component that winds through every row
    masks = [rng.random((70, 90)) < p for p in (0.02, 0.1, 0.3, 0.45, 0.6)] + [snake, np.ones((5, 7), dtype=bool)]
    masks.append(np.zeros((4, 4), dtype=bool))
    solved = 0
    for m in masks:
        pix = np.flatnonzero(m)
        out = _label_sparse(pix, pix % m.shape[1], m.shape[1], connectivity)
        ref, count = label_components(m, connectivity)
        if out is None:  # more rounds than allowed: detect_stars labels that frame densely
            continue
        solved += 1
        assert out[1] == count and np.array_equal(out[0], ref.reshape(-1)[pix])
    assert solved >= 6


def test_frame_beyond_the_label_rounds_falls_back_to_dense_labelling(renders, monkeypatch) -> None:
    import starnav.solve.components as components

    img = renders[3]
    pix = np.flatnonzero(luminance(img) > DEFAULT_THRESHOLD)
    assert _label_sparse(pix, pix % 512, 512, 8) is not None  # renders need only a few rounds
    monkeypatch.setattr(components, "_MAX_LABEL_ROUNDS", 1)
    assert _label_sparse(pix, pix % 512, 512, 8) is None  # multi-run stars need more than one
    assert_identical(detect_stars(img), _detect_stars_dense(img))


def test_sparse_detector_equals_dense_on_views_float32_and_rgba(renders) -> None:
    img = renders[4]
    rgba = np.concatenate([img, np.ones(img.shape[:2] + (1,))], axis=2)
    for frame in (img.astype(np.float32), img.transpose(1, 0, 2), img[::-1, 10:], rgba, luminance(img)[:, ::-1]):
        new, old = detect_stars(frame), _detect_stars_dense(frame)
        assert len(new) > 200
        assert_identical(new, old)


def test_blank_frames() -> None:
    for img in (np.zeros((32, 32, 3)), np.zeros((16, 24))):
        assert len(detect_stars(img)) == 0 and len(_detect_stars_dense(img)) == 0
