"""Cheap completeness checks of written images: a header and the file's end, never a decode.

A resumed shard runs these on every image it would skip (:meth:`starnav.data.layout.ShardWriter.open`),
so they read a few dozen bytes of a PNG and the header and offset table of an EXR: enough to
find an empty, truncated or wrong-size file.  Damage inside a file that keeps its length
(flipped bits) is left to ``starnav data check``, which checks CRCs and the zlib stream.
Each returns None for a sound file, else a short phrase (no file name).  The same checks guard every
image writer before a file takes its final name (:func:`incomplete`, used by :func:`starnav.io.atomic.atomic_file`):
a writer that does not report a failed write (Blender's ``save_render`` on a full disk leaves a cut or an
empty file and carries on) is caught there.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

from starnav.io.png import png_header

PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"
"""The 12 bytes every complete PNG ends with (an empty IEND chunk and its CRC)."""
EXR_MAGIC = b"\x76\x2f\x31\x01"
EXR_LINES_PER_CHUNK = {0: 1, 1: 1, 2: 1, 3: 16, 4: 32, 5: 16, 6: 32, 7: 32, 8: 32, 9: 256}
"""Scanlines per chunk of each OpenEXR compression (NONE, RLE, ZIPS, ZIP, PIZ, PXR24, B44, B44A, DWAA, DWAB)."""
_EXR_SINGLE_PART_FLAGS = 0x200 | 0x800 | 0x1000  # tiled, deep, multipart: not what starnav writes


def _size(path: Path) -> int | str:
    """The file's size in bytes, or why there is none to check (missing, unreadable, empty)."""
    try:
        size = os.path.getsize(path)
    except FileNotFoundError:
        return "missing image file"
    except OSError as exc:
        return f"unreadable image file ({exc.strerror})"
    return size if size else "empty file"


def png_complete(path: Path | str, width: int | None = None, height: int | None = None, depth: int | None = None) -> str | None:
    """None if the PNG has the expected IHDR (size and bit depth, where given) and ends with its IEND chunk."""
    size = _size(Path(path))
    if isinstance(size, str):
        return size
    try:
        with open(path, "rb") as fh:
            head = fh.read(33)
            fh.seek(max(0, size - len(PNG_IEND)))
            tail = fh.read()
    except OSError as exc:
        return f"unreadable image file ({exc.strerror})"
    try:
        w, h, d, _ = png_header(head)
    except ValueError as exc:
        return str(exc)
    if width is not None and (w, h) != (width, height):
        return f"{w}x{h} px, not {width}x{height}"
    if depth is not None and d != depth:
        return f"{d}-bit PNG, not {depth}-bit"
    if tail != PNG_IEND or size < 33 + len(PNG_IEND):
        return "truncated PNG (it does not end with its IEND chunk)"
    return None


def exr_complete(path: Path | str, width: int | None = None, height: int | None = None) -> str | None:
    """None if a scanline OpenEXR file has the expected data window (where given) and holds every chunk its offset table names."""
    size = _size(Path(path))
    if isinstance(size, str):
        return size
    try:
        with open(path, "rb") as fh:
            return _exr_problem(fh, size, width, height)
    except OSError as exc:
        return f"unreadable image file ({exc.strerror})"


def _exr_header(head: bytes) -> tuple[int, dict[bytes, bytes]] | None:
    """(offset just past the header, its attributes), or None when ``head`` ends inside the header."""
    pos, attrs = 8, {}
    while True:  # name\0 type\0 int32 size, value; the header ends with an empty name
        end = head.find(b"\0", pos)
        if end < 0:
            return None
        if end == pos:
            return pos + 1, attrs
        tend = head.find(b"\0", end + 1)
        if tend < 0 or tend + 5 > len(head):
            return None
        (n,) = struct.unpack("<i", head[tend + 1:tend + 5])
        if n < 0:
            return None  # a corrupt size: reported as a cut header
        attrs[head[pos:end]] = head[tend + 5:tend + 5 + n]
        pos = tend + 5 + n
        if pos > len(head):
            return None


def _exr_problem(fh, size: int, width: int | None, height: int | None) -> str | None:
    head = fh.read(min(size, 1 << 16))
    if head[:4] != EXR_MAGIC:
        return "not an OpenEXR file"
    (version,) = struct.unpack("<I", head[4:8])
    parsed = _exr_header(head)
    while parsed is None and len(head) < size:  # a header with large metadata: read on to its end
        head += fh.read(len(head))
        parsed = _exr_header(head)
    if parsed is None:
        return "truncated OpenEXR (cut inside the header)"
    pos, attrs = parsed
    if version & _EXR_SINGLE_PART_FLAGS:
        return None  # tiled, deep or multi-part: not ours; the header is whole, the rest is data check's job
    try:
        xmin, ymin, xmax, ymax = struct.unpack("<iiii", attrs[b"dataWindow"])
        lines = EXR_LINES_PER_CHUNK[attrs[b"compression"][0]]
    except (KeyError, struct.error, IndexError):
        return "OpenEXR header lacks a dataWindow or a known compression"
    if width is not None and (xmax - xmin + 1, ymax - ymin + 1) != (width, height):
        return f"{xmax - xmin + 1}x{ymax - ymin + 1} px, not {width}x{height}"
    chunks = -(-(ymax - ymin + 1) // lines)
    if pos + 8 * chunks > size:
        return "truncated OpenEXR (cut inside the offset table)"
    fh.seek(pos)
    offsets = struct.unpack(f"<{chunks}Q", fh.read(8 * chunks))
    if min(offsets) < pos + 8 * chunks:
        return "truncated OpenEXR (its offset table was never filled in)"
    last = max(offsets)
    if last + 8 > size:
        return "truncated OpenEXR (a chunk lies past the end of the file)"
    fh.seek(last)
    _, nbytes = struct.unpack("<ii", fh.read(8))
    if last + 8 + nbytes != size:
        return "truncated OpenEXR (the last chunk does not end the file)"
    return None


def incomplete(path: Path | str) -> str | None:
    """Why the PNG or OpenEXR file at ``path`` is not whole (a short phrase), or None: whole, or another kind of file."""
    suffix = Path(path).suffix.lower()
    if suffix == ".png":
        return png_complete(path)
    if suffix == ".exr":
        return exr_complete(path)
    return None
