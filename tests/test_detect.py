"""The star detector and the catalogue matcher, on synthetic images from the reference PSF (pure numpy)."""

from __future__ import annotations

import numpy as np
import pytest

from starnav.render.psf import splat
from starnav.solve.compare import isolated, match, rankdata, spearman, triangle_orientation
from starnav.solve.components import grow_labels, label_components
from starnav.solve.detect import detect_stars


def image_of(col, row, flux, w=96, sigma=0.8):
    col, row, flux = (np.asarray(a, dtype=np.float64) for a in (col, row, flux))
    planes = splat(col, row, flux, np.ones((col.size, 3)), w, sigma)
    return planes.T.reshape(w, w, 3) if planes.shape[0] == 3 else planes


def test_label_components_4_and_8_connectivity() -> None:
    m = np.zeros((6, 7), dtype=bool)
    m[0, 0] = m[1, 1] = True          # diagonal pair: one component with 8-connectivity, two with 4
    m[3:5, 3:6] = True                # a block
    m[0, 6] = True                    # a lone pixel
    lab8, n8 = label_components(m, 8)
    lab4, n4 = label_components(m, 4)
    assert (n8, n4) == (3, 4)
    assert lab8[0, 0] == lab8[1, 1] != 0 and lab4[0, 0] != lab4[1, 1]
    assert len(np.unique(lab8[3:5, 3:6])) == 1 and (lab8[~m] == 0).all()
    assert label_components(np.zeros((4, 4), bool))[1] == 0


def test_label_components_snake_needs_many_passes() -> None:
    m = np.zeros((9, 9), dtype=bool)
    m[::2, :] = True
    for r in range(1, 9, 2):
        m[r, 8 if r % 4 == 1 else 0] = True
    lab, n = label_components(m)
    assert n == 1 and (lab[m] == 1).all()


def test_grow_labels_does_not_steal_pixels() -> None:
    lab = np.zeros((5, 7), dtype=np.int64)
    lab[2, 1], lab[2, 3] = 1, 2      # neighbours: the pixel between them is contested
    g = grow_labels(lab, 1)
    assert g[2, 1] == 1 and g[2, 3] == 2          # seeds keep their labels
    assert (g[1:4, 0] == 1).all() and (g[1:4, 4] == 2).all()
    assert set(np.unique(g[1:4, 2])) <= {1, 2} and (g[0] == 0).all() and (g[:, 5:] == 0).all()


@pytest.mark.parametrize("dx,dy", [(0.0, 0.0), (0.31, 0.77), (0.5, 0.5), (0.93, 0.12)])
def test_centroid_and_flux_of_isolated_stars(dx: float, dy: float) -> None:
    col = np.array([20.0, 60.0, 30.0, 75.0]) + dx
    row = np.array([25.0, 30.0, 70.0, 72.0]) + dy
    flux = np.array([1.0, 0.3, 0.08, 2.0])
    det = detect_stars(image_of(col, row, flux))
    assert len(det) == 4
    m = match(det.col, det.row, col, row, 1.0)
    assert len(m) == 4
    assert np.max(m.distance) < 0.03
    np.testing.assert_allclose(det.flux[m.det], flux[m.ref], rtol=0.03)
    assert not det.saturated.any()


def test_touching_stars_are_split() -> None:
    col, row, flux = np.array([40.2, 44.1]), np.array([40.7, 41.3]), np.array([1.0, 0.4])
    det = detect_stars(image_of(col, row, flux))
    assert len(det) == 2
    assert len(detect_stars(image_of(col, row, flux), split=False)) == 1
    m = match(det.col, det.row, col, row, 1.0)
    assert len(m) == 2 and np.max(m.distance) < 0.15


def test_saturated_star_is_flagged_and_centred() -> None:
    img = np.minimum(image_of([40.3], [50.6], [30.0]), 1.0)
    det = detect_stars(img)
    assert len(det) == 1 and det.saturated[0]
    assert abs(det.col[0] - 40.3) < 0.05 and abs(det.row[0] - 50.6) < 0.05


def test_threshold_and_background() -> None:
    rng = np.random.default_rng(3)
    img = image_of([30.0], [40.0], [0.5]) + rng.normal(0.0, 0.0005, (96, 96, 3)) + 0.01
    det = detect_stars(img)
    assert len(det) == 1
    assert abs(det.flux[0] - 0.5) < 0.05
    assert len(detect_stars(img, threshold=10.0)) == 0


def test_match_is_mutual_and_bounded() -> None:
    m = match([10.0, 10.4, 50.0], [10.0, 10.0, 50.0], [10.1, 80.0], [10.0, 80.0], max_dist=1.5)
    assert list(m.det) == [0] and list(m.ref) == [0]
    assert m.dcol[0] == pytest.approx(-0.1)
    assert len(match([], [], [1.0], [1.0])) == 0


def test_isolated() -> None:
    iso = isolated([10.0, 12.0, 50.0, 52.0], [10.0, 10.0, 50.0, 50.0], [1.0, 1.0, 1.0, 0.01], min_sep=4.0)
    assert list(iso) == [False, False, True, False]


def test_rank_and_spearman() -> None:
    np.testing.assert_allclose(rankdata([3.0, 1.0, 2.0, 2.0]), [4.0, 1.0, 2.5, 2.5])
    x = np.arange(20.0)
    assert spearman(x, x ** 3) == pytest.approx(1.0)
    assert spearman(x, -x) == pytest.approx(-1.0)


def test_triangle_orientation_sign() -> None:
    # In (col, row) with row pointing down, going right then down is positive.
    assert triangle_orientation([0.0, 1.0, 0.0], [0.0, 0.0, 1.0]) == pytest.approx(0.5)
    assert triangle_orientation([0.0, 0.0, 1.0], [0.0, 1.0, 0.0]) == pytest.approx(-0.5)


def test_detect_stars_robust_rejects_hot_pixels_and_follows_the_background() -> None:
    """12-bit data on a steep gradient: Gaussian stars are found to 0.15 px, single hot pixels are not stars.

    The faintest star has a matched-filter SNR of ~45, so its centroid scatter is ~0.04 px per axis."""
    from starnav.solve.detect import detect_stars_robust

    rng = np.random.default_rng(3)
    w = 256
    cols = np.array([40.3, 120.7, 200.2, 77.9, 180.5])
    rows = np.array([50.6, 140.1, 60.8, 210.4, 190.0])
    flux = np.array([3000.0, 1500.0, 800.0, 2000.0, 600.0])
    stars = image_of(cols, rows, flux, w=w, sigma=1.2)[..., 0]
    yy, xx = np.mgrid[0:w, 0:w]
    level = 100.0 + 0.4 * xx + 0.2 * yy + stars  # a sky gradient of 150 codes across the frame
    img = rng.normal(level, 3.0)
    hot = [(10, 200), (100, 30), (230, 230), (128, 64)]
    for r, c in hot:
        img[r, c] = 4095.0  # clipped hot pixels
    pixels = np.clip(np.rint(img), 0, 4095).astype(np.uint16)
    det = detect_stars_robust(pixels, max_code=4095)
    assert len(det) == 5
    d = np.hypot(det.col[:, None] - cols[None, :], det.row[:, None] - rows[None, :]).min(axis=1)
    assert d.max() < 0.15
    assert not det.saturated.any()


def test_detect_stars_robust_blank_and_tiny_frames() -> None:
    from starnav.solve.detect import detect_stars_robust

    assert len(detect_stars_robust(np.zeros((100, 120), dtype=np.uint8))) == 0
    assert len(detect_stars_robust(np.full((64, 64, 3), 200, dtype=np.uint16))) == 0
    assert len(detect_stars_robust(np.zeros((4, 4)))) == 0
