"""Huffman-only deflate (RFC 1951) of noisy frames, compiled with numba where :func:`starnav.jit.enabled`.

What zlib's Z_HUFFMAN_ONLY strategy makes, from one pass of byte counts and one of codes:
noise in every pixel of a sensor frame leaves no runs for LZ77 to match.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from starnav.jit import KernelSet

_STATE: dict[str, Any] = {}

CL_ORDER = np.array([16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15], dtype=np.int64)
"""The order in which deflate sends the code-length code's lengths (RFC 1951, 3.2.7)."""


def _code_lengths(freq: np.ndarray, max_len: int) -> np.ndarray:
    """Huffman code lengths of symbol counts ``freq`` (0: the symbol is absent), none longer than ``max_len``.

    A Huffman tree by the two-queue method (leaves in ascending count, then the internal
    nodes as made), its depths clamped to ``max_len`` and the Kraft sum brought back to
    exactly 1 by lengthening the longest shorter codes (miniz's method); the most frequent
    symbols get the shortest codes.  Always a complete code of at least two symbols (a
    second, unused symbol joins a lone one: zlib refuses incomplete code-length codes).
    """
    n = freq.size
    lengths = np.zeros(n, dtype=np.int64)
    m = 0
    for s in range(n):
        if freq[s] > 0:
            m += 1
    if m < 2:
        lengths[0] = 1
        lengths[1] = 1
        if m == 1:
            for s in range(n):
                if freq[s] > 0 and s > 1:
                    lengths[1] = 0
                    lengths[s] = 1
        return lengths
    syms = np.empty(m, dtype=np.int64)
    k = 0
    for s in range(n):
        if freq[s] > 0:
            syms[k] = s
            k += 1
    order = syms[np.argsort(freq[syms], kind="mergesort")]  # ascending count
    weight = np.empty(2 * m, dtype=np.int64)
    parent = np.zeros(2 * m, dtype=np.int64)
    for k in range(m):
        weight[k] = freq[order[k]]
    leaf = 0
    node = m
    made = m
    for _ in range(m - 1):
        pair = np.empty(2, dtype=np.int64)
        for t in range(2):
            if leaf < m and (node >= made or weight[leaf] <= weight[node]):
                pair[t] = leaf
                leaf += 1
            else:
                pair[t] = node
                node += 1
        weight[made] = weight[pair[0]] + weight[pair[1]]
        parent[pair[0]] = made
        parent[pair[1]] = made
        made += 1
    depth = np.zeros(2 * m, dtype=np.int64)
    for k in range(made - 2, -1, -1):
        depth[k] = depth[parent[k]] + 1
    count = np.zeros(max_len + 2, dtype=np.int64)
    for k in range(m):
        count[min(depth[k], max_len)] += 1
    total = 0
    for length in range(1, max_len + 1):
        total += count[length] << (max_len - length)
    while total > (1 << max_len):
        count[max_len] -= 1
        for length in range(max_len - 1, 0, -1):
            if count[length] > 0:
                count[length] -= 1
                count[length + 1] += 2
                break
        total -= 1
    k = m - 1
    for length in range(1, max_len + 1):
        for _ in range(count[length]):
            lengths[order[k]] = length
            k -= 1
    return lengths


def _reversed_codes(lengths: np.ndarray, max_len: int) -> np.ndarray:
    """The canonical Huffman codes of ``lengths`` (RFC 1951, 3.2.2), bit-reversed for deflate's LSB-first packing."""
    per_length = np.zeros(max_len + 2, dtype=np.int64)
    for length in lengths:
        if length > 0:
            per_length[length] += 1
    next_code = np.zeros(max_len + 2, dtype=np.int64)
    code = 0
    for length in range(1, max_len + 1):
        code = (code + per_length[length - 1]) << 1
        next_code[length] = code
    out = np.zeros(lengths.size, dtype=np.uint64)
    for s in range(lengths.size):
        length = lengths[s]
        if length > 0:
            c = next_code[length]
            next_code[length] += 1
            r = 0
            for _ in range(length):
                r = (r << 1) | (c & 1)
                c >>= 1
            out[s] = r
    return out


def _write_pairs(data: np.ndarray, pair_code: np.ndarray, pair_len: np.ndarray, out: np.ndarray, start: int,
                 acc: np.uint64, nacc: np.uint64) -> tuple[int, np.uint64, np.uint64]:
    """Append the codes of ``data``'s byte pairs to the bit stream (``out`` from byte ``start``, ``nacc`` < 8 bits pending in ``acc``).

    No branch: 4 bytes are stored each time and the whole bytes kept; fewer than 8 bits stay
    behind.  The byte index is unsigned (a signed one costs a negative-index check a store:
    twice the time).
    """
    pos = np.uint64(start)
    for k in range(data.size // 2):
        p = np.int64(data[2 * k]) | (np.int64(data[2 * k + 1]) << 8)
        acc |= np.uint64(pair_code[p]) << nacc
        nacc += np.uint64(pair_len[p])
        for j in range(4):
            out[pos + np.uint64(j)] = np.uint8((acc >> np.uint64(8 * j)) & np.uint64(0xFF))
        whole = nacc >> np.uint64(3)
        pos += whole
        acc = acc >> (whole << np.uint64(3))
        nacc &= np.uint64(7)
    return np.int64(pos), acc, nacc


HISTOGRAM_STRIDE = 8
"""The Huffman codes are fitted to every 8th byte's counts (where there are at least 4096 x 8): the code is still
complete and covers every byte value, and on noisy frames it is within 0.2% of the size from exact counts."""


def _huffman_deflate(data: np.ndarray, cl_order: np.ndarray, out: np.ndarray) -> int:
    """One final dynamic-Huffman deflate block of ``data`` (uint8) with literals only, into ``out``; returns its length in bytes.

    The block of zlib's Z_HUFFMAN_ONLY strategy (RFC 1951): a literal/length code of the
    data's byte counts (:data:`HISTOGRAM_STRIDE`; 15 bits at most; every value has a code), two unused one-bit distance codes, the code
    lengths run-length coded (16, 17, 18) under a code of at most 7 bits.  ``out`` must
    hold 2 x data.size + 1024 bytes (a literal takes at most 15 bits; 4 bytes are stored
    past the end as the bits are written).
    """
    n = data.size
    freq = np.ones(257, dtype=np.int64)  # every byte value and the end of block get a code: a sampled count can miss some
    hist = np.zeros((4, 256), dtype=np.int64)  # four histograms: no store-to-load chain between neighbours
    step = HISTOGRAM_STRIDE if n >= HISTOGRAM_STRIDE * 4096 else 1
    span = 4 * step
    for i in range(0, n - n % span, span):
        hist[0, data[i]] += 1
        hist[1, data[i + step]] += 1
        hist[2, data[i + 2 * step]] += 1
        hist[3, data[i + 3 * step]] += 1
    for s in range(256):
        freq[s] += hist[0, s] + hist[1, s] + hist[2, s] + hist[3, s]
    lit_len = _code_lengths(freq, 15)
    lit_code = _reversed_codes(lit_len, 15)
    seq = np.zeros(259, dtype=np.int64)  # the literal/length code's 257 lengths, then the two distance codes'
    seq[:257] = lit_len
    seq[257] = 1
    seq[258] = 1
    rl_sym = np.empty(259, dtype=np.int64)
    rl_extra = np.empty(259, dtype=np.int64)
    nr = 0
    i = 0
    while i < 259:
        length = seq[i]
        run = 1
        while i + run < 259 and seq[i + run] == length:
            run += 1
        if length == 0 and run >= 3:
            r = min(run, 138)
            rl_sym[nr] = 18 if r >= 11 else 17
            rl_extra[nr] = r - 11 if r >= 11 else r - 3
            nr += 1
            i += r
        elif length != 0 and run >= 4:
            r = min(run - 1, 6)
            rl_sym[nr] = length
            rl_extra[nr] = 0
            rl_sym[nr + 1] = 16
            rl_extra[nr + 1] = r - 3
            nr += 2
            i += 1 + r
        else:
            rl_sym[nr] = length
            rl_extra[nr] = 0
            nr += 1
            i += 1
    cl_freq = np.zeros(19, dtype=np.int64)
    for k in range(nr):
        cl_freq[rl_sym[k]] += 1
    cl_len = _code_lengths(cl_freq, 7)
    cl_code = _reversed_codes(cl_len, 7)
    hclen = 19
    while hclen > 4 and cl_len[cl_order[hclen - 1]] == 0:
        hclen -= 1
    # the header's fields, one (value, bits) at a time
    fields = np.empty((4 + 19 + 2 * nr, 2), dtype=np.int64)
    nf = 0
    for value, bits in ((1 | (2 << 1), 3), (0, 5), (1, 5), (hclen - 4, 4)):  # BFINAL + BTYPE 2, HLIT 257, HDIST 2, HCLEN
        fields[nf, 0] = value
        fields[nf, 1] = bits
        nf += 1
    for k in range(hclen):
        fields[nf, 0] = cl_len[cl_order[k]]
        fields[nf, 1] = 3
        nf += 1
    for k in range(nr):
        s = rl_sym[k]
        fields[nf, 0] = cl_code[s]
        fields[nf, 1] = cl_len[s]
        nf += 1
        if s >= 16:
            fields[nf, 0] = rl_extra[k]
            fields[nf, 1] = 2 if s == 16 else (3 if s == 17 else 7)
            nf += 1
    pos = 0
    acc = np.uint64(0)
    nacc = np.uint64(0)
    for k in range(nf):
        acc |= np.uint64(fields[k, 0]) << nacc
        nacc += np.uint64(fields[k, 1])
        while nacc >= 8:
            out[pos] = np.uint8(acc & np.uint64(0xFF))
            pos += 1
            acc >>= np.uint64(8)
            nacc -= np.uint64(8)
    # the literals two at a time: a table of each byte pair's codes (at most 30 bits)
    code32 = np.empty(256, dtype=np.uint32)  # 32-bit lanes: the table's loop vectorises
    len32 = np.empty(256, dtype=np.uint32)
    for s in range(256):
        code32[s] = np.uint32(lit_code[s])
        len32[s] = np.uint32(lit_len[s])
    pair_code = np.empty(65536, dtype=np.uint32)
    pair_len = np.empty(65536, dtype=np.uint8)
    for second in range(256):
        c2 = code32[second]
        l2 = len32[second]
        row = second << 8
        for first in range(256):
            pair_code[row + first] = code32[first] | (c2 << len32[first])
            pair_len[row + first] = np.uint8(len32[first] + l2)
    pos, acc, nacc = _write_pairs(data, pair_code, pair_len, out, pos, acc, nacc)
    tail_syms = np.empty(2, dtype=np.int64)
    nt = 0
    if n % 2:
        tail_syms[nt] = data[n - 1]
        nt += 1
    tail_syms[nt] = 256
    nt += 1
    for k in range(nt):
        s = tail_syms[k]
        acc |= lit_code[s] << nacc
        nacc += np.uint64(lit_len[s])
    while nacc > 0:
        out[pos] = np.uint8(acc & np.uint64(0xFF))
        pos += 1
        acc >>= np.uint64(8)
        nacc = nacc - np.uint64(8) if nacc >= 8 else np.uint64(0)
    return pos


_HELPERS = ("_code_lengths", "_reversed_codes", "_write_pairs")
_KERNELS = {"huffman_deflate": _huffman_deflate}
kernel = KernelSet(globals(), _HELPERS, _KERNELS)
"""The compiled deflate kernel of a name (only when :func:`starnav.jit.enabled`)."""


def huffman_zlib(data: bytes | memoryview | np.ndarray) -> bytes:
    """A zlib stream (RFC 1950) of ``data`` in one Huffman-only deflate block (compiled; only when :func:`enabled`).

    What zlib's Z_HUFFMAN_ONLY strategy makes, from one pass of byte counts and one of
    codes: about 1.5x faster than ISA-L's level 1 on a noisy 8-bit frame and 0.7x its size.
    """
    arr = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
    out = np.empty(2 * arr.size + 1024, dtype=np.uint8)
    size = kernel("huffman_deflate")(arr, CL_ORDER, out)
    return b"\x78\x01" + out[:size].tobytes() + (_adler32()(arr) & 0xFFFFFFFF).to_bytes(4, "big")


def _adler32() -> Callable:
    """ISA-L's adler32 where python-isal is installed (6x the stdlib's), else zlib's: the same checksum."""
    if "adler32" not in _STATE:
        try:
            from isal import isal_zlib

            _STATE["adler32"] = isal_zlib.adler32
        except ImportError:
            import zlib

            _STATE["adler32"] = zlib.adler32
    return _STATE["adler32"]
