"""Real star-camera frames (issue 32): the synthetic camera has their properties, the detector finds their stars,
its non-maximum suppression is the sequential greedy one, and ``starnav solve-image`` imports nothing heavy.

Truth comes from the renderer (star positions, magnitudes, the camera's noise); expected star SNRs and the
greedy suppression are computed here, independently of the detector.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from starnav.render.synthframe import FrameSpec, render_frame, star_camera
from starnav.solve.detect import detect_stars_robust
from starnav.solve.suppress import close_pairs, suppress


@pytest.fixture(scope="module")
def stars():
    from catalogs import load_catalog

    return load_catalog()


def camera_frame(stars, seed: int, ra: float, dec: float, **over):
    spec = FrameSpec(ra_deg=ra, dec_deg=dec, roll_deg=25.0, k1=0.005, seed=seed,
                     **{**star_camera(np.random.default_rng(seed)), "faint_per_deg2": 0.0, **over})
    return render_frame(spec, stars)


def test_star_camera_frames_have_the_real_frames_properties(stars) -> None:
    """16-bit values in steps of 16 from a 12-bit ADC, a sky of 3,000-6,400 counts with 400-1,000 of noise,
    a gradient, clipped stars at 65535, 1024 x 768 px over 11.4 deg, thousands of noise peaks."""
    for seed in range(4):
        frame = camera_frame(stars, seed, 88.8, 7.4)  # Betelgeuse (Hp 0.6) in the field
        px = frame.pixels
        assert px.dtype == np.uint16 and px.shape == (768, 1024) and frame.max_code == 65535
        assert frame.spec.fov_deg == 11.4
        levels = np.unique(px)
        assert np.diff(levels).min() >= 16 and len(levels) <= 4096  # 12-bit codes, no finer step
        assert np.count_nonzero(px == 65535) >= 3  # the bright star clipped
        sky = np.median(px)
        assert 3000 <= sky <= 6400, sky
        step = np.diff(px.astype(np.float64), axis=1)  # neighbours' differences: the noise without the gradient
        noise = 1.4826 * float(np.median(np.abs(step - np.median(step)))) / math.sqrt(2.0)
        assert 400 <= noise <= 1000, noise
        left, right = np.median(px[:, :200]), np.median(px[:, -200:])
        assert right - left > 0.2 * sky  # the sky gradient (and vignetting is symmetric)
        local_max = np.ones(px.shape, dtype=bool)[1:-1, 1:-1]
        mid = px[1:-1, 1:-1].astype(np.int32)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr or dc:
                    local_max &= mid > px[1 + dr:px.shape[0] - 1 + dr, 1 + dc:px.shape[1] - 1 + dc]
        peaks = np.count_nonzero(local_max & (mid > sky + 4 * noise))
        assert peaks > 1000, peaks  # the warm pixels: noise peaks by the thousand


@pytest.mark.parametrize("seed,ra,dec", [(0, 83.8, -1.2), (1, 305.0, 40.0), (2, 265.0, -30.0)])
def test_detector_finds_the_rendered_stars_on_a_noisy_frame(stars, seed, ra, dec) -> None:
    """Every isolated star predicted above 12 sigma is found (within 1.5 px; median error < 0.15 px), and of the
    brightest detections, as many as there are stars above 12 sigma, at most one is away from a star: hot and warm
    pixels (thousands, some in clusters that pass as faint stars) rank below them."""
    frame = camera_frame(stars, seed, ra, dec, mag_zero=5.5)  # the bundled Hp <= 6.5 stars from ~10 sigma up
    spec = frame.spec
    det = detect_stars_robust(frame.pixels, max_code=frame.max_code)
    # predicted matched-filter SNR of each star from its magnitude and the camera's noise (codes), ignoring vignetting
    flux = spec.full_well * 10.0 ** (-0.4 * (frame.star_mag - spec.mag_zero)) * 4095 / spec.full_well
    noise = math.sqrt(spec.sky_e + spec.read_noise_e ** 2) * 4095 / spec.full_well
    snr = flux / (noise * math.sqrt(4 * math.pi * spec.psf_sigma ** 2))
    col, row = frame.star_col, frame.star_row
    d = np.hypot(col[:, None] - col[None], row[:, None] - row[None])
    np.fill_diagonal(d, np.inf)
    want = (col > 5) & (col < spec.width - 5) & (row > 5) & (row < spec.height - 5) & (d.min(axis=1) > 6) & (snr > 12)
    assert want.sum() >= 10
    dd = np.hypot(col[:, None] - det.col[None], row[:, None] - det.row[None])
    err = dd.min(axis=1)[want]
    assert (err < 0.5).all(), np.sort(err)[-5:]
    assert np.median(err) < 0.15 and np.percentile(err, 90) < 0.5
    away = dd.min(axis=0) > 2.0  # detections (brightest first) away from every star: warm-pixel clusters
    k = int(((col > 0) & (col < spec.width) & (row > 0) & (row < spec.height) & (snr > 12)).sum())
    assert away[:k].sum() <= 1, (k, np.flatnonzero(away[:k]))  # as many detections as bright stars: the stars


def greedy(r0, c0, radius) -> np.ndarray:
    """The definition: visit the peaks brightest first; a kept one drops every later one within its radius."""
    keep = np.ones(r0.size, dtype=bool)
    for i in range(r0.size):
        if keep[i]:
            far = (r0[i + 1:] - r0[i]) ** 2 + (c0[i + 1:] - c0[i]) ** 2 > radius[i] ** 2
            keep[i + 1:] &= far
    return keep


def test_suppress_is_the_sequential_greedy() -> None:
    """On scattered, clustered and tied peaks (a saturated plateau) with mixed radii, and on a long chain."""
    rng = np.random.default_rng(3)
    for t in range(400):
        n = int(rng.integers(0, 300))
        size = int(rng.integers(4, 400))
        r0, c0 = rng.integers(0, size, n), rng.integers(0, size, n)
        if t % 3 == 0:  # a plateau: many peaks on a few pixels
            r0[: n // 2], c0[: n // 2] = rng.integers(100, 104, n // 2), rng.integers(100, 104, n // 2)
        radius = np.where(rng.uniform(size=n) < 0.1, rng.uniform(2.5, 20.0, n), 2.5)
        assert np.array_equal(suppress(r0, c0, radius), greedy(r0, c0, radius)), t
    c0 = np.arange(200) * 2  # a chain 2 px apart, radius 2.5: every other peak, past the vectorised rounds
    r0 = np.zeros(200, dtype=np.int64)
    assert np.array_equal(suppress(r0, c0, np.full(200, 2.5)), greedy(r0, c0, np.full(200, 2.5)))


def test_close_pairs_are_all_pairs_within_reach() -> None:
    rng = np.random.default_rng(4)
    r0, c0 = rng.uniform(-50, 50, 500), rng.uniform(0, 300, 500)
    i, j = close_pairs(r0, c0, 7.5)
    got = set(zip(i.tolist(), j.tolist()))
    d2 = (r0[:, None] - r0[None]) ** 2 + (c0[:, None] - c0[None]) ** 2
    want = {(a, b) for a, b in zip(*np.nonzero(d2 <= 7.5 ** 2)) if a < b}
    assert got == want and len(i) == len(got) and len(want) > 100


RUN_AND_LIST_MODULES = """
import json, sys
from starnav.cli.main import main
sys.argv = ["starnav", "solve-image", sys.argv[1], "--fov", "11.4", "--json", sys.argv[2]]
try:
    main()
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)))
"""


def test_solve_image_imports_no_scipy_torch_or_trainer(stars, tmp_path) -> None:
    """A whole ``starnav solve-image`` run on a TIFF in a fresh process: solved, and none of scipy (0.25 s of import
    alone), torch, the trainer or numba was loaded."""
    from PIL import Image

    frame = camera_frame(stars, 5, 213.9, 19.2, faint_per_deg2=1.0)
    tif, out = tmp_path / "frame.tif", tmp_path / "frame.json"
    Image.fromarray(frame.pixels).save(tif)
    done = subprocess.run([sys.executable, "-c", RUN_AND_LIST_MODULES, str(tif), str(out)], capture_output=True,
                          text=True, check=True)
    modules = json.loads(done.stdout.strip().splitlines()[-1])
    assert json.loads(out.read_text())["status"] == "solved"
    heavy = [m for m in modules if m.split(".")[0] in ("scipy", "torch", "trainer", "numba")]
    assert heavy == []


def test_non_finite_pixels_are_sky(stars, tmp_path) -> None:
    """A float FITS frame with a NaN, a +inf and a -inf pixel: the same detections as the clean frame away from
    them (none lost to a poisoned background cell), no warning, and ``solve_file`` solves it as it does the clean one."""
    import warnings

    from astropy.io import fits

    from starnav.solve.image import read_image, solve_file

    frame = render_frame(FrameSpec(ra_deg=83.8, dec_deg=-1.2, roll_deg=10.0, fov_deg=20.0, bits=16, seed=3), stars)
    clean = frame.pixels.astype(np.float64) / 65535.0
    bad = clean.copy()
    spots = [(100, 200), (400, 700), (650, 90)]
    for (r, c), v in zip(spots, (np.inf, np.nan, -np.inf)):
        bad[r, c] = v
    ref = detect_stars_robust(clean)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = detect_stars_robust(bad)
    def away(d):
        far = np.ones(len(d), dtype=bool)
        for r, c in spots:
            far &= np.hypot(d.col - (c + 0.5), d.row - (r + 0.5)) > 8
        return np.stack([d.col[far], d.row[far]], axis=1)
    assert len(ref) > 100
    np.testing.assert_allclose(away(got), away(ref), atol=1e-9)
    paths = []
    for name, data in (("clean", clean), ("bad", bad)):
        path = tmp_path / f"{name}.fits"
        fits.PrimaryHDU(data).writeto(path)
        paths.append(path)
    pixels, code = read_image(paths[1])
    assert math.isfinite(code) and code < 2.0
    sols = [solve_file(p, 20.0, log=lambda _line: None) for p in paths]
    assert [s.status for s in sols] == ["solved", "solved"]
    assert sols[1].detected >= sols[0].detected - 3 and abs(sols[1].ra_deg - sols[0].ra_deg) < 1e-3


def test_a_narrow_field_matches_the_deep_committed_table_by_default(tmp_path) -> None:
    """An 11.4 deg frame of the real sky to Hp 8 (what issue 32's camera sees): ``solve_file``'s default depth is the
    committed Hp 8 table, which matches at least 1.5x the stars of the Hp 6.5 one, within 5" of the truth; a field
    wider than ~16.6 deg keeps the Hp 6.5 table."""
    from PIL import Image

    from catalogs import load_catalog
    from starnav.solve.image import field_mag_limit, solve_file

    assert field_mag_limit(11.4) == 8.0 and field_mag_limit(20.0) == 6.5 and field_mag_limit(16.0) == 8.0
    # the threshold the help and docs quote (~16.6 deg): 40 stars of the 7,982 in an average 4:3 field
    threshold = math.degrees(math.sqrt(40 / 7982 * 4 * math.pi / 0.75))
    assert 16.55 < threshold < 16.65 and field_mag_limit(threshold - 0.05) == 8.0 and field_mag_limit(threshold + 0.05) == 6.5
    sky = load_catalog(None, 8.0)
    for seed, (ra, dec) in enumerate([(213.9, 19.2), (30.0, -40.0)]):
        frame = camera_frame(sky, seed, ra, dec)
        tif = tmp_path / f"f{seed}.tif"
        Image.fromarray(frame.pixels).save(tif)
        deep = solve_file(tif, 11.4, log=lambda _line: None)
        shallow = solve_file(tif, 11.4, mag_limit=6.5, log=lambda _line: None)
        assert deep.solved and shallow.solved
        assert deep.matched >= 1.5 * shallow.matched, (deep.matched, shallow.matched)
        truth = np.array([np.cos(np.radians(dec)) * np.cos(np.radians(ra)),
                          np.cos(np.radians(dec)) * np.sin(np.radians(ra)), np.sin(np.radians(dec))])
        got = np.array([np.cos(np.radians(deep.dec_deg)) * np.cos(np.radians(deep.ra_deg)),
                        np.cos(np.radians(deep.dec_deg)) * np.sin(np.radians(deep.ra_deg)), np.sin(np.radians(deep.dec_deg))])
        assert np.degrees(np.arccos(np.clip(truth @ got, -1, 1))) * 3600 < 5.0


def test_a_camera_that_sees_only_the_shallow_table_still_solves_by_default(stars, tmp_path, capfd) -> None:
    """A narrow frame showing only Hp <= 6.5 stars plus uncatalogued ones fails the deep table's verification; the
    default falls back to the Hp 6.5 table and says so on stderr."""
    from PIL import Image

    from catalogs import load_catalog
    from starnav.solve.image import solve_file, solve_pixels

    frame = camera_frame(stars, 5, 213.9, 19.2, faint_per_deg2=1.0)
    alone, _ = solve_pixels(frame.pixels, 11.4, frame.max_code, load_catalog(None, 8.0))
    assert not alone.solved  # the case the fallback exists for
    tif = tmp_path / "frame.tif"
    Image.fromarray(frame.pixels).save(tif)
    sol = solve_file(tif, 11.4, log=lambda _line: None)
    assert sol.solved
    assert "solved with the Hp 6.5 table" in capfd.readouterr().err
