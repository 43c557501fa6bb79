"""The fast reference path (sparse splat, lit-pixel scanlines, optional isal / zlib-ng deflate) against the plain one.

The plain path is written out here as it was before the speed work: a dense
``bincount`` splat over all W * W pixels, the LUT encode of the whole image and
the stdlib's run-length zlib.  Every PNG the generator writes must decode to
exactly those pixels, for 8 and 16 bits and for every deflate backend installed
(``STARNAV_DEFLATE`` / :func:`starnav.io.png.set_deflate` forces one).
"""

from __future__ import annotations

import csv
import io
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from starnav.data.layout import LABEL_COLUMNS, ShardWriter, label_row, labels_path
from starnav.geometry.frames import apparent_directions, project
from starnav.io import png as pngio
from starnav.options import resolve
from starnav.probe.poses import sample_pose
from starnav.render.psf import erf, pixel_weights, splat_with_support, stamp_radius
from starnav.render.reference import LUT_LEVELS, ReferenceRenderer
from starnav.sky.stars import load_sky

REPO = Path(__file__).resolve().parents[1]


def installed_backends() -> list[str]:
    out = []
    for name in pngio.DEFLATE_BACKENDS:
        try:
            pngio.set_deflate(name)
        except ImportError:
            continue
        out.append(name)
    pngio.set_deflate("auto")
    return out


BACKENDS = installed_backends()


def test_declared_deflate_backends_are_installed() -> None:
    """zlib (stdlib) and isal (the `fast` extra, in `all`) must be there; zlib-ng is tested when present."""
    assert {"zlib", "isal"} <= set(BACKENDS), BACKENDS


@pytest.fixture
def backend(request):
    """Switch the PNG deflate backend for one test, and back to auto afterwards."""
    name = request.param
    pngio.set_deflate(name)
    yield name
    pngio.set_deflate("auto")


def test_in_place_erf_is_bit_identical_to_the_textbook_expression() -> None:
    from starnav.render.psf import _ERF_A, _ERF_P

    x = np.random.default_rng(1).normal(0.0, 3.0, 200_000)
    x[:6] = [0.0, -0.0, 1e-300, -5.0, 40.0, -40.0]
    s, a = np.sign(x), np.abs(x)
    t = 1.0 / (1.0 + _ERF_P * a)
    poly = t * (_ERF_A[0] + t * (_ERF_A[1] + t * (_ERF_A[2] + t * (_ERF_A[3] + t * _ERF_A[4]))))
    assert np.array_equal(erf(x), s * (1.0 - poly * np.exp(-a * a)))
    assert erf(x.reshape(400, 500)).shape == (400, 500) and float(erf(0.5)) == pytest.approx(0.5204999, abs=2e-7)


def dense_splat(col, row, flux, rgb, resolution, sigma):
    """The splat as it was: a bincount over every pixel for each channel."""
    radius = stamp_radius(sigma)
    size = 2 * radius + 1
    c0, wc = pixel_weights(col, sigma, radius)
    r0, wr = pixel_weights(row, sigma, radius)
    cc = c0[:, None] + np.arange(size)[None, :]
    rr = r0[:, None] + np.arange(size)[None, :]
    wc = np.where((cc >= 0) & (cc < resolution), wc, 0.0)
    wr = np.where((rr >= 0) & (rr < resolution), wr, 0.0) * flux[:, None]
    np.clip(cc, 0, resolution - 1, out=cc)
    np.clip(rr, 0, resolution - 1, out=rr)
    flat = (rr[:, :, None] * resolution + cc[:, None, :]).ravel()
    weight = wr[:, :, None] * wc[:, None, :]
    planes = np.empty((3, resolution * resolution))
    for ch in range(3):
        planes[ch] = np.bincount(flat, weights=(weight * rgb[:, ch, None, None]).ravel(), minlength=resolution * resolution)
    return planes


def plain_planes(renderer: ReferenceRenderer, pose, camera: str) -> np.ndarray:
    """(3, W * W) linear planes by the straightforward path: the seed's projection, the dense splat."""
    c, sky = renderer.config, renderer.sky
    near = renderer.candidates[camera]
    dirs = apparent_directions(sky.unit[near], sky.distance[near], pose.position)
    col, row, inside = project(dirs, pose.yaw_deg, camera, c.resolution, c.fov_deg, margin=renderer.margin)
    lit = near[inside]
    return dense_splat(col[inside], row[inside], sky.flux[lit], sky.rgb[lit], c.resolution, c.psf_sigma)


def plain_pixels(renderer: ReferenceRenderer, pose, camera: str) -> np.ndarray:
    """(W, W, 3) PNG pixels by the straightforward path: dense splat, clip, LUT encode of every pixel."""
    c = renderer.config
    planes = plain_planes(renderer, pose, camera)
    assert np.array_equal(renderer.render_planes(pose, camera), planes)  # bit-identical sums, not just close
    idx = (np.minimum(planes, 1.0) * (LUT_LEVELS - 1)).astype(np.int32)
    return renderer.lut[idx].T.reshape(c.resolution, c.resolution, 3)


CASES = [
    ({"resolution": 512}, range(0, 4)),  # the default configuration
    ({"resolution": 64, "psf_sigma": 1.5}, range(10, 16)),  # empty rows, stamps clipped at the borders
    ({"resolution": 200, "mag_limit": 4.0}, range(20, 23)),  # few stars, non-power-of-two width
]


@pytest.mark.parametrize("backend", BACKENDS, indirect=True)  # every installed backend, nothing skipped
@pytest.mark.parametrize("png16", [False, True], ids=["8bit", "16bit"])
@pytest.mark.parametrize("overrides,indices", CASES, ids=["512px", "64px", "200px"])
def test_written_pngs_decode_to_the_plain_paths_pixels(tmp_path: Path, backend: str, png16: bool, overrides, indices) -> None:
    config = resolve({**overrides, "png16": png16})
    renderer = ReferenceRenderer(config, load_sky(config))
    for i in indices:
        pose = sample_pose(config.seed, i, config.sampler, config.position_range)
        paths = {(cam, "png"): tmp_path / f"{i}_{cam}.png" for cam in ("top", "bottom")}
        renderer.render_pair(pose, paths)
        for cam in ("top", "bottom"):
            want = plain_pixels(renderer, pose, cam)
            got = pngio.read_png(paths[(cam, "png")])
            assert got.dtype == want.dtype and np.array_equal(got, want), (backend, png16, i, cam)
            # the same image through png_bytes of the dense planes, and an independent decoder
            assert np.array_equal(pngio.decode_png(renderer.png_bytes(renderer.render_planes(pose, cam))), want)
            if not png16:
                assert np.array_equal(np.asarray(Image.open(paths[(cam, "png")])), want)


def test_the_stdlib_backend_writes_the_files_it_always_wrote() -> None:
    """STARNAV_DEFLATE=zlib: byte-identical to the former encoder (level 1, Z_RLE), so old datasets compare equal."""
    config = resolve({"resolution": 128})
    renderer = ReferenceRenderer(config, load_sky(config))
    pixels = plain_pixels(renderer, sample_pose(0, 5), "top")
    scan = np.concatenate([np.zeros((128, 1), np.uint8), pixels.reshape(128, -1)], axis=1)
    packer = zlib.compressobj(1, zlib.DEFLATED, 15, 9, zlib.Z_RLE)
    idat = packer.compress(scan.tobytes()) + packer.flush()
    pngio.set_deflate("zlib")
    try:
        blob = renderer.png_from_lit(*renderer.render_lit(sample_pose(0, 5), "top"))
    finally:
        pngio.set_deflate("auto")
    (length,) = struct.unpack(">I", blob[33:37])
    assert blob[37:41] == b"IDAT" and blob[41:41 + length] == idat


@pytest.mark.parametrize("backend", BACKENDS, indirect=True)
def test_both_deflate_strategies_decode_to_the_same_pixels(backend: str) -> None:
    """A noisy grey frame (8 and 16 bit) and a mostly black RGB one round-trip under rle and huffman; Pillow agrees."""
    rng = np.random.default_rng(3)
    noisy8 = (33 + rng.poisson(1.0, (96, 130))).astype(np.uint8)
    noisy16 = rng.integers(0, 65536, (64, 70), dtype=np.uint16)
    sparse = np.zeros((80, 90, 3), np.uint8)
    sparse[rng.integers(0, 80, 40), rng.integers(0, 90, 40)] = rng.integers(1, 256, (40, 3), dtype=np.uint8)
    for image in (noisy8, noisy16, sparse):
        h, w = image.shape[:2]
        rows = (image.astype(">u2") if image.dtype == np.uint16 else image).reshape(h, -1).view(np.uint8).reshape(h, -1)
        scan = np.ascontiguousarray(np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1))
        depth, colour = (16 if image.dtype == np.uint16 else 8), (2 if image.ndim == 3 else 0)
        for strategy in pngio.STRATEGIES:
            blob = pngio.png_from_scanlines(scan, w, depth, colour, strategy=strategy)
            got = pngio.decode_png(blob)
            assert np.array_equal(got.reshape(image.shape), image), (strategy, image.dtype, image.shape)
            with Image.open(io.BytesIO(blob)) as im:
                assert np.array_equal(np.asarray(im).astype(image.dtype).reshape(image.shape), image), strategy


def test_the_stdlib_huffman_strategy_is_zlibs_huffman_only_stream() -> None:
    """strategy='huffman' on the stdlib backend is zlib's Z_HUFFMAN_ONLY at level 1; an unknown strategy is refused."""
    data = np.random.default_rng(4).integers(30, 40, 5000, dtype=np.uint8).tobytes()
    packer = zlib.compressobj(1, zlib.DEFLATED, 15, 9, zlib.Z_HUFFMAN_ONLY)
    pngio.set_deflate("zlib")
    try:
        assert pngio.deflate(data, 1, "huffman") == packer.compress(data) + packer.flush()
        with pytest.raises(ValueError, match="strategy 'lz'"):
            pngio.deflate(data, 1, "lz")
    finally:
        pngio.set_deflate("auto")


def test_generated_sensor_frames_are_deflated_with_huffman_codes_only(tmp_path: Path) -> None:
    """starnav gen --sensor startracker on the stdlib backend: each frame's IDAT is zlib's Z_HUFFMAN_ONLY stream of its rows."""
    pngio.set_deflate("zlib")
    try:
        from starnav.generate import run

        run(resolve({"n": 1, "out": str(tmp_path), "resolution": 64, "quiet": True, "sensor": "startracker"}),
            log=lambda *_: None)
    finally:
        pngio.set_deflate("auto")
    files = sorted(tmp_path.glob("images/**/*.png"))
    assert files
    for path in files:
        blob = path.read_bytes()
        pixels = pngio.decode_png(blob)
        h = pixels.shape[0]
        scan = np.concatenate([np.zeros((h, 1), np.uint8), pixels.reshape(h, -1)], axis=1)
        packer = zlib.compressobj(1, zlib.DEFLATED, 15, 9, zlib.Z_HUFFMAN_ONLY)
        (length,) = struct.unpack(">I", blob[33:37])
        assert blob[37:41] == b"IDAT" and blob[41:41 + length] == packer.compress(scan.tobytes()) + packer.flush(), path


REC709 = np.array([0.2126, 0.7152, 0.0722])  # ITU-R BT.709's luminance weights, written out here


@pytest.mark.parametrize("overrides,indices", CASES)
def test_luminance_rendering_is_the_luminance_of_the_plain_rgb_planes(overrides, indices) -> None:
    """render_lit(luminance=True), the sensor path's one plane: the RGB render's lit pixels, Rec.709 of the dense splat there."""
    config = resolve({"n": 1, **overrides})
    renderer = ReferenceRenderer(config, load_sky(config))
    for index in indices:
        pose = sample_pose(config.seed, index)
        for camera in renderer.cameras:
            lit, lum = renderer.render_lit(pose, camera, luminance=True)
            rgb_lit, rgb = renderer.render_lit(pose, camera)
            assert lum.shape == (1, lit.size) and np.array_equal(lit, rgb_lit) and lit.size > 0
            expected = REC709 @ plain_planes(renderer, pose, camera)
            np.testing.assert_allclose(lum[0], expected[lit], rtol=1e-12, atol=0.0)  # float64 rounding only
            assert not np.delete(expected, lit).any()  # nothing lit elsewhere
            assert np.array_equal(lum[0].astype(np.float32) != 0, (REC709 @ rgb).astype(np.float32) != 0)


def test_splat_with_support_still_lists_the_covered_pixels_sorted() -> None:
    col, row = np.array([1.2, 30.5, 30.9]), np.array([0.4, 20.0, 21.5])
    rgb = np.ones((3, 3))
    planes, lit = splat_with_support(col, row, np.ones(3), rgb, 32, 0.8)
    assert np.all(np.diff(lit) > 0)
    assert np.array_equal(planes, dense_splat(col, row, np.ones(3), rgb, 32, 0.8))
    outside = np.setdiff1d(np.arange(32 * 32), lit)
    assert not planes[:, outside].any()


def _import_pngio(env: dict[str, str], block: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    code = (
        "import sys\n"
        f"blocked = {block!r}\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in blocked: raise ImportError(name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import numpy as np\n"
        "from starnav.io import png as pngio\n"
        "img = np.arange(300, dtype=np.uint8).reshape(10, 10, 3)\n"
        "assert np.array_equal(pngio.decode_png(pngio.encode_png(img)), img)\n"
        "print(pngio.DEFLATE)\n"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                          env={**os.environ, **env})


def test_environment_variable_and_fallback_pick_the_backend() -> None:
    assert _import_pngio({"STARNAV_DEFLATE": "zlib"}).stdout.strip() == "zlib"
    # the optional packages absent: auto falls back to the stdlib, silently
    proc = _import_pngio({"STARNAV_DEFLATE": "auto"}, block=("isal", "zlib_ng"))
    assert proc.returncode == 0 and proc.stdout.strip() == "zlib" and "Warning" not in proc.stderr
    # asked for a backend that is not there: a warning, and the best one present
    proc = _import_pngio({"STARNAV_DEFLATE": "isal"}, block=("isal",))
    assert proc.returncode == 0 and proc.stdout.strip() in ("zlib-ng", "zlib") and "STARNAV_DEFLATE" in proc.stderr
    if "isal" in BACKENDS:
        assert _import_pngio({"STARNAV_DEFLATE": ""}).stdout.strip() == "isal"
    with pytest.raises(ValueError, match="unknown deflate backend"):
        pngio.set_deflate("lzma")
    assert pngio.DEFLATE == pngio.set_deflate("auto")


def test_label_csv_keeps_its_format_across_commits_and_resume(tmp_path: Path) -> None:
    """The writer caches each row's CSV line; the file must read exactly as a DictWriter of all rows."""
    config = resolve({"n": 6, "out": str(tmp_path), "resolution": 16})

    def fake_images(writer: ShardWriter, index: int) -> None:  # whole PNGs of the shard's size: a resume checks headers
        for cam in ("top", "bottom"):
            pngio.write_png(writer.image_path(index, cam), np.zeros((16, 16, 3), dtype=np.uint8))

    writer = ShardWriter(config, {})
    assert writer.open() == list(range(6))
    poses = [sample_pose(config.seed, i, config.sampler, config.position_range) for i in range(6)]
    for i in (0, 2, 1):
        fake_images(writer, i)
        writer.commit(poses[i])
    writer._write_csv()  # an interrupted run: the CSV as the last flush left it
    writer = ShardWriter(config, {})
    assert writer.open() == [3, 4, 5]
    for i in (5, 3, 4):
        fake_images(writer, i)
        writer.commit(poses[i])
    writer.close()
    buf = io.StringIO()
    expected = csv.DictWriter(buf, fieldnames=LABEL_COLUMNS, lineterminator="\n")
    expected.writeheader()
    for p in poses:
        expected.writerow(label_row(p))
    assert labels_path(tmp_path, 0).read_text(encoding="utf-8") == buf.getvalue()
