"""Is a written PNG or OpenEXR file whole?  Cheap checks of its frame, not a decode.

A writer that does not report a failed write (Blender's ``save_render`` on a full disk leaves a cut or an empty
file and carries on) is caught here before the file takes its final name (:func:`starnav.io.atomic.atomic_file`).
A PNG is whole when it starts with the signature and ends with the IEND chunk; a single-part scanline OpenEXR
when its header parses, every entry of its offset table points inside the file and its last chunk ends the file.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"
EXR_MAGIC = b"\x76\x2f\x31\x01"
EXR_LINES_PER_CHUNK = {0: 1, 1: 1, 2: 1, 3: 16, 4: 32, 5: 16, 6: 32, 7: 32, 8: 32, 9: 256}
"""Scanlines per chunk by compression (NONE, RLE, ZIPS, ZIP, PIZ, PXR24, B44, B44A, DWAA, DWAB): OpenEXR's file layout."""
_EXR_NOT_SCANLINE = 0x200 | 0x800 | 0x1000  # tiled, deep, multi-part: their frame is not checked here


def incomplete(path: Path) -> str | None:
    """Why the PNG or OpenEXR file at ``path`` is not whole (a short phrase), or None (whole, or another kind of file)."""
    path = Path(path)
    suffix = path.suffix.lower()
    with open(path, "rb") as fh:
        if suffix == ".png":
            return _png_problem(fh)
        if suffix == ".exr":
            return _exr_problem(fh)
    return None


def _png_problem(fh) -> str | None:
    if fh.read(8) != PNG_SIGNATURE:
        return "no PNG signature"
    fh.seek(0, 2)
    if fh.tell() < 8 + len(PNG_IEND):
        return "cut short"
    fh.seek(-len(PNG_IEND), 2)
    return None if fh.read() == PNG_IEND else "cut short (no IEND chunk at the end)"


def _exr_problem(fh) -> str | None:
    fh.seek(0, 2)
    size = fh.tell()
    fh.seek(0)
    head = fh.read(8)
    if len(head) < 8 or head[:4] != EXR_MAGIC:
        return "no OpenEXR magic number"
    if struct.unpack("<I", head[4:])[0] & _EXR_NOT_SCANLINE:
        return None
    attrs: dict[bytes, bytes] = {}
    header = fh.read(min(size, 1 << 20))  # a header is a few hundred bytes
    pos = 0
    try:
        while True:
            end = header.index(b"\0", pos)
            if end == pos:
                pos += 1
                break
            kind_end = header.index(b"\0", end + 1)
            (length,) = struct.unpack("<i", header[kind_end + 1:kind_end + 5])
            value = header[kind_end + 5:kind_end + 5 + length]
            if len(value) < length:
                return "header cut short"
            attrs[header[pos:end]] = value
            pos = kind_end + 5 + length
        _, ymin, _, ymax = struct.unpack("<4i", attrs[b"dataWindow"])
        lines = EXR_LINES_PER_CHUNK[attrs[b"compression"][0]]
    except (ValueError, KeyError, IndexError, struct.error):
        return "header cut short"
    chunks = math.ceil((ymax - ymin + 1) / lines)
    table_start = 8 + pos
    fh.seek(table_start)
    table = fh.read(8 * chunks)
    if len(table) < 8 * chunks:
        return "offset table cut short"
    offsets = struct.unpack(f"<{chunks}Q", table)
    if min(offsets) < table_start + 8 * chunks or max(offsets) + 8 > size:
        return "cut short (an offset points past the end)"
    last = max(offsets)
    fh.seek(last + 4)
    (data_size,) = struct.unpack("<i", fh.read(4))
    return None if last + 8 + data_size == size else "cut short (the last chunk does not end the file)"
