"""PNG writing and reading with numpy and zlib only (Blender's Python has nothing more).

Writes 8- or 16-bit RGB, non-interlaced, filter 0.  Reads grey, RGB and RGBA PNGs
of 8 or 16 bits with any of the five filters (Average and Paeth rows are decoded
pixel by pixel, so files written by other tools read slower than ours).

Deflate: the stdlib's zlib always works; when the optional ``isal`` package
(``pip install 'starnav[fast]'``, python-isal's ``isal.isal_zlib``) or ``zlib-ng``
(``zlib_ng.zlib_ng``) is importable, PNGs are compressed with it instead (about 6x
and 3x faster than zlib on star fields).  Every backend writes a standard zlib
stream, so the files decode to the same pixels; only the compressed bytes differ.
The environment variable ``STARNAV_DEFLATE`` (read at import) or
:func:`set_deflate` picks one: ``auto`` (default: isal, then zlib-ng, then zlib),
``isal``, ``zlib-ng`` or ``zlib`` (the stdlib, byte-identical to older files).

Strategy (zlib and zlib-ng; ISA-L has one): ``rle`` (the default) packs the long black
runs of ideal star fields; ``huffman`` (Huffman codes only, no matching) suits frames
with noise in every pixel (the sensor model's), which have no runs to find: at 512 px
an 8-bit star-tracker frame compresses in about 3/4 of the RLE time and to 0.9 of its size.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}
"""Channels per colour type that :func:`decode_png` reads (no palettes)."""
_ALL_CHANNELS = {**_CHANNELS, 3: 1}
"""Channels per colour type of every PNG, palettes too (:func:`png_integrity`)."""


class PNGError(ValueError):
    """A file that is not a PNG this module can decode; the message names the file."""


DEFLATE_BACKENDS = ("isal", "zlib-ng", "zlib")
DEFLATE_ENV = "STARNAV_DEFLATE"


STRATEGIES = ("rle", "huffman")
"""Deflate strategies of :func:`deflate`: run-length matching (mostly black frames) or Huffman codes only (noisy frames)."""


def _zlib_deflate(module) -> Callable[[memoryview, int, str], bytes]:
    """A zlib-API module's deflate: run-length (star fields are mostly black, and RLE packs them smaller than the
    default at level 1) or Huffman codes only (noisy frames)."""

    def compress(data: memoryview, level: int, strategy: str = "rle") -> bytes:
        packer = module.compressobj(level, module.DEFLATED, 15, 9, module.Z_HUFFMAN_ONLY if strategy == "huffman" else module.Z_RLE)
        return packer.compress(data) + packer.flush()

    return compress


def _load_backend(name: str) -> Callable[[memoryview, int, str], bytes] | None:
    """The compress(data, level, strategy) function of a deflate backend, or None when its package is missing."""
    if name == "zlib":
        return _zlib_deflate(zlib)
    try:
        if name == "isal":
            from isal import isal_zlib
        elif name == "zlib-ng":
            from zlib_ng import zlib_ng
        else:
            raise ValueError(f"unknown deflate backend {name!r}; expected auto or one of {', '.join(DEFLATE_BACKENDS)}")
    except ImportError:
        return None
    if name == "isal":  # ISA-L levels are 0..3 (its 0 still compresses); a zlib level >= 1 maps onto 1..3
        return lambda data, level, strategy="rle": isal_zlib.compress(data, min(level, 3))
    return _zlib_deflate(zlib_ng)


def set_deflate(name: str = "auto") -> str:
    """Choose the deflate backend of every later PNG write; returns the one in use.

    ``auto`` takes the fastest installed; a named backend that is not installed raises ImportError.
    """
    global DEFLATE, _compress
    name = (name or "auto").strip().lower()
    for candidate in DEFLATE_BACKENDS if name == "auto" else (name,):
        fn = _load_backend(candidate)
        if fn is not None:
            DEFLATE, _compress = candidate, fn
            return candidate
    raise ImportError(f"deflate backend {name!r} is not installed (pip install {'isal' if name == 'isal' else 'zlib-ng'})")


DEFLATE = "zlib"
"""The deflate backend PNG writes use now (see :func:`set_deflate`)."""
_compress = _zlib_deflate(zlib)
try:
    set_deflate(os.environ.get(DEFLATE_ENV, "auto"))
except (ImportError, ValueError) as _exc:  # a bad or missing choice must not stop imports: say so, use what is there
    import warnings

    warnings.warn(f"{DEFLATE_ENV}: {_exc}; using {set_deflate('auto')}", RuntimeWarning, stacklevel=1)


def deflate(data: bytes | memoryview, level: int = 1, strategy: str = "rle") -> bytes:
    """A zlib stream of ``data`` from the current backend (level 0, stored, always from the stdlib).

    ``strategy``: one of :data:`STRATEGIES` (``rle`` for mostly black frames, ``huffman`` for
    frames with noise everywhere).  ISA-L has one strategy: on the ``isal`` backend
    ``huffman`` is :func:`starnav.sensor.kernels.huffman_zlib` (the stream zlib's Z_HUFFMAN_ONLY
    makes, compiled) where numba is installed, else ISA-L's own.  Any choice decodes to the
    same bytes.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"deflate strategy {strategy!r}: expected one of {', '.join(STRATEGIES)}")
    if level <= 0:
        return zlib.compress(data, 0)
    if strategy == "huffman" and DEFLATE == "isal":  # ISA-L has no Huffman-only mode: starnav's compiled one, where numba is
        from starnav import jit
        from starnav.io.deflate import huffman_zlib

        if jit.enabled():
            return huffman_zlib(data)
    return _compress(memoryview(data), level, strategy)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png(image: np.ndarray, level: int = 1) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 or uint16 array (or (H, W) grey)."""
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        raise TypeError(f"PNG needs uint8 or uint16 pixels, got {img.dtype}")
    if img.ndim == 2:
        colour_type, channels = 0, 1
    elif img.ndim == 3 and img.shape[2] == 3:
        colour_type, channels = 2, 3
    else:
        raise ValueError(f"PNG needs (H, W) or (H, W, 3) pixels, got {img.shape}")
    h, w = img.shape[:2]
    depth = 8 if img.dtype == np.uint8 else 16
    raw = img.astype(">u2") if depth == 16 else img
    rows = raw.reshape(h, w * channels).view(np.uint8).reshape(h, -1)
    scan = np.empty((h, rows.shape[1] + 1), dtype=np.uint8)
    scan[:, 0] = 0  # filter type None on every row
    scan[:, 1:] = rows
    return png_from_scanlines(scan, w, depth, colour_type, level)


def png_from_scanlines(scan: np.ndarray, width: int, depth: int = 8, colour_type: int = 2, level: int = 1,
                       strategy: str = "rle") -> bytes:
    """PNG bytes from ready scanlines: a C-contiguous (H, 1 + row bytes) uint8 array, filter byte first.

    ``strategy``: :func:`deflate`'s.
    """
    if scan.dtype != np.uint8 or not scan.flags.c_contiguous:
        raise ValueError("scanlines must be a C-contiguous uint8 array")
    header = struct.pack(">IIBBBBB", width, scan.shape[0], depth, colour_type, 0, 0, 0)
    data = deflate(memoryview(scan).cast("B"), level, strategy)
    return _SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", data) + _chunk(b"IEND", b"")


def write_png(path: str | Path, image: np.ndarray, level: int = 1) -> None:
    """Write an (H, W, 3) uint8/uint16 array as a PNG file."""
    Path(path).write_bytes(encode_png(image, level))


def _paeth(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    p = a.astype(np.int16) + b - c
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
    return np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c)).astype(np.uint8)


def _unfilter(data: np.ndarray, h: int, stride: int, bpp: int, name: str) -> np.ndarray:
    out = np.zeros((h, stride), dtype=np.uint8)
    prev = np.zeros(stride, dtype=np.uint8)
    for y in range(h):
        ftype = int(data[y, 0])
        line = data[y, 1:].copy()
        if ftype == 0:
            pass
        elif ftype == 1:
            line = np.cumsum(line.reshape(-1, bpp), axis=0, dtype=np.uint64).astype(np.uint8).reshape(-1) if stride % bpp == 0 else line
        elif ftype == 2:
            line = line + prev
        elif ftype in (3, 4):
            for x in range(0, stride, bpp):
                left = line[x - bpp:x] if x >= bpp else np.zeros(bpp, np.uint8)
                up = prev[x:x + bpp]
                if ftype == 3:
                    pred = ((left.astype(np.uint16) + up) // 2).astype(np.uint8)
                else:
                    ul = prev[x - bpp:x] if x >= bpp else np.zeros(bpp, np.uint8)
                    pred = _paeth(left, up, ul)
                line[x:x + bpp] = line[x:x + bpp] + pred
        else:
            raise PNGError(f"{name}: unknown PNG filter type {ftype} in row {y}")
        out[y] = line
        prev = line
    return out


def _decode_with_pillow(blob: bytes, shape: tuple[int, int, int]) -> np.ndarray | None:
    """8-bit PNG pixels decoded by Pillow (exact, lossless), or None when Pillow is absent or disagrees on the shape."""
    try:
        import io

        from PIL import Image
    except ImportError:
        return None
    with Image.open(io.BytesIO(blob)) as im:
        arr = np.asarray(im)
    if arr.dtype != np.uint8:
        return None
    arr = arr.reshape(shape[0], shape[1], -1)
    return np.ascontiguousarray(arr) if arr.shape == shape else None


def png_chunks(blob: bytes) -> Iterator[tuple[bytes, bytes, bool]]:
    """The chunks of a PNG after its signature, up to and with IEND: (type, data, whether its CRC holds).

    ValueError (a short phrase, no file name) where the file is cut inside a chunk or has no IEND.
    """
    pos, ended = 8, False
    while pos < len(blob):
        if pos + 8 > len(blob):
            raise ValueError("truncated PNG (cut inside a chunk header)")
        (length,) = struct.unpack(">I", blob[pos:pos + 4])
        kind = blob[pos + 4:pos + 8]
        end = pos + 12 + length
        if end > len(blob):
            raise ValueError(f"truncated PNG (cut inside the {kind.decode('latin-1')!r} chunk)")
        data = blob[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", blob[end - 4:end])
        yield kind, data, zlib.crc32(kind + data) & 0xFFFFFFFF == crc
        if kind == b"IEND":
            ended = True
            break
        pos = end
    if not ended:
        raise ValueError("truncated PNG (no IEND chunk)")


def png_header(blob: bytes) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG's IHDR; ValueError if it is not a PNG."""
    if len(blob) < 33 or blob[:8] != _SIGNATURE or blob[12:16] != b"IHDR":
        raise ValueError("not a PNG file")
    width, height, depth, colour = struct.unpack(">IIBB", blob[16:26])
    return width, height, depth, colour


def png_integrity(blob: bytes) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) of a PNG whose every chunk CRC, zlib stream and row filter is intact.

    Cheap (no unfiltering): the dataset check runs it instead of a full decode, because
    torchvision's decode_png can crash the process on a corrupt file.  ValueError naming the defect.
    """
    width, height, depth, colour = png_header(blob)
    idat, interlace = [], 0
    for kind, data, crc_ok in png_chunks(blob):
        if not crc_ok:
            raise ValueError(f"corrupt PNG ({kind.decode('latin-1')!r} chunk CRC mismatch)")
        if kind == b"IHDR":
            interlace = data[12]
        elif kind == b"IDAT":
            idat.append(data)
    if colour not in _ALL_CHANNELS or depth not in (1, 2, 4, 8, 16):
        raise ValueError(f"unsupported PNG colour type {colour} / depth {depth}")
    z = zlib.decompressobj()
    try:
        raw = z.decompress(b"".join(idat))
    except zlib.error as exc:
        raise ValueError(f"corrupt PNG (image data: {exc})") from None
    if not z.eof:
        raise ValueError("truncated PNG (image data stream ends early)")
    if interlace == 0:
        stride = -(-width * _ALL_CHANNELS[colour] * depth // 8)
        if len(raw) != height * (stride + 1):
            raise ValueError(f"corrupt PNG (image data holds {len(raw)} bytes, {height * (stride + 1)} expected)")
        if height and int(np.frombuffer(raw, dtype=np.uint8)[:: stride + 1].max()) > 4:
            raise ValueError("corrupt PNG (bad row filter type)")
    return width, height, depth, colour


def decode_png(blob: bytes, name: str = "<bytes>") -> np.ndarray:
    """Decode PNG bytes to an (H, W, C) uint8 or uint16 array; PNGError on anything else."""
    if not blob.startswith(_SIGNATURE):
        raise PNGError(f"{name}: not a PNG file")
    header, idat = None, []
    try:
        for kind, data, _ in png_chunks(blob):
            if kind == b"IHDR":
                header = struct.unpack(">IIBBBBB", data)
            elif kind == b"IDAT":
                idat.append(data)
    except (ValueError, struct.error) as exc:
        raise PNGError(f"{name}: {exc}") from None
    if header is None:
        raise PNGError(f"{name}: truncated PNG (no IHDR chunk)")
    w, h, depth, colour_type, _, _, interlace = header
    if colour_type not in _CHANNELS or depth not in (8, 16) or interlace != 0:
        raise PNGError(f"{name}: unsupported PNG (colour type {colour_type}, depth {depth}, interlace {interlace})")
    channels = _CHANNELS[colour_type]
    bpp = channels * depth // 8
    stride = w * bpp
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error as exc:
        raise PNGError(f"{name}: corrupt PNG data ({exc})") from exc
    if len(raw) != h * (stride + 1):
        raise PNGError(f"{name}: corrupt PNG data ({len(raw)} bytes, expected {h * (stride + 1)})")
    data = np.frombuffer(raw, dtype=np.uint8).reshape(h, stride + 1)
    if np.all(data[:, 0] == 0):
        pixels = data[:, 1:]
    elif depth == 8 and np.any(data[:, 0] >= 3) and (fast := _decode_with_pillow(blob, (h, w, channels))) is not None:
        return fast  # Average/Paeth rows (Blender's PNGs) decode pixel by pixel in numpy: Pillow's C decoder instead
    else:
        pixels = _unfilter(data, h, stride, bpp, name)
    if depth == 16:
        return pixels.reshape(h, -1).view(">u2").astype(np.uint16).reshape(h, w, channels)
    return np.ascontiguousarray(pixels).reshape(h, w, channels)


def read_png(path: str | Path) -> np.ndarray:
    """Read a PNG file into an (H, W, C) uint8 or uint16 array; PNGError if missing or corrupt."""
    p = Path(path)
    try:
        blob = p.read_bytes()
    except OSError as exc:
        raise PNGError(f"{p}: cannot read ({exc.strerror})") from exc
    return decode_png(blob, str(p))
