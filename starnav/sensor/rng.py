"""The sensor model's random numbers: its seed streams, the per-frame generator, the fixed patterns, the table-driven normal draw.

Fixed-pattern maps depend on (dataset seed, camera) only; the per-frame noise on (dataset
seed, index, camera): a sample renders the same on any machine or shard.  The standard
normal draw on frames of >= 65,536 pixels: 16 random bits a pixel (SplitMix64 words keyed by
one draw of the frame's generator) pick one of 65,536 equal-probability bins, whose mean is
the value (within 0.0034 sigma of an exact draw at 3 sigma); the two outer bins
(|z| > 4.17) are drawn exactly.
"""

from __future__ import annotations

import math
import statistics
import zlib
from typing import Any

import numpy as np

from starnav import jit
from starnav.sensor import kernels

SENSOR_STREAM = 0x53454E53  # "SENS": per-frame noise, keyed (seed, index, camera)
PATTERN_STREAM = 0x46504E53  # "FPNS": fixed-pattern maps, keyed (seed, camera)
RANDOM_STREAM = 0x52414E44  # "RAND": domain-randomisation draws, keyed (seed, index)
MISSING_STREAM = 0x4D495353  # "MISS": which catalogue stars the sensor never sees, keyed (seed)
SPLITMIX_GAMMA, SPLITMIX_MIX = kernels.SPLITMIX_GAMMA, kernels.SPLITMIX_MIX  # SplitMix64's constants (one copy)


def camera_code(camera: str) -> int:
    """A stable integer for a camera name (seeds its noise streams; any rig camera name works)."""
    return zlib.crc32(camera.encode("utf-8"))


_MASK64 = (1 << 64) - 1


def _mix64(z: int) -> int:
    """SplitMix64's output function on a 64-bit integer (Python ints)."""
    z = ((z ^ (z >> 30)) * SPLITMIX_MIX[0]) & _MASK64
    z = ((z ^ (z >> 27)) * SPLITMIX_MIX[1]) & _MASK64
    return z ^ (z >> 31)


def key_words(*values: int, count: int = 4) -> list[int]:
    """``count`` 64-bit words of a key of integers: each value folded in by SplitMix64, then its words 1 .. count."""
    h = 0
    for v in values:
        h = _mix64(((h ^ (int(v) & _MASK64)) + SPLITMIX_GAMMA) & _MASK64)
    return [_mix64((h + (k + 1) * SPLITMIX_GAMMA) & _MASK64) for k in range(count)]


class _Words(np.random.bit_generator.ISeedSequence):
    """A seed of fixed 64-bit words for a bit generator (what a SeedSequence would hash them into, without the hashing)."""

    __slots__ = ("words",)

    def __init__(self, words: list[int]) -> None:
        self.words = words

    def generate_state(self, n_words: int, dtype: Any = np.uint32) -> np.ndarray:
        """The words as ``n_words`` of ``dtype`` (PCG64 asks for 4 uint64: its 128-bit state and increment)."""
        words = np.array(self.words, dtype=np.uint64)
        if np.dtype(dtype) == np.uint32:
            words = words.view(np.uint32)
        if n_words > words.size:
            raise ValueError(f"{n_words} words asked of a {words.size}-word seed")
        return words[:n_words].astype(dtype, copy=False)


def frame_rng(seed: int, index: int, camera: str) -> np.random.Generator:
    """The per-frame noise generator of (dataset seed, sample index, camera).

    PCG64 seeded with four SplitMix64 words of the key (:func:`key_words`): a tenth of the
    cost of hashing it through a SeedSequence (it is made for every frame).
    """
    return np.random.Generator(np.random.PCG64(_Words(key_words(SENSOR_STREAM, seed, index, camera_code(camera)))))


_PATTERNS: dict[tuple[int, str, int], dict[str, np.ndarray]] = {}


def fixed_patterns(seed: int, camera: str, width: int, height: int | None = None) -> dict[str, np.ndarray]:
    """Unit fixed-pattern maps of one camera (cached): normal PRNU/DSNU maps, uniform hot/dead maps, column maps.

    The sensor's amplitudes scale them, so randomised amplitudes keep one physical sensor's pattern.
    """
    height = width if height is None else height
    key = (int(seed), camera, int(width), int(height))
    maps = _PATTERNS.get(key)
    if maps is None:
        rng = np.random.default_rng([PATTERN_STREAM, int(seed), camera_code(camera), int(width), int(height)])
        shape = (height, width)
        maps = {
            "prnu": rng.standard_normal(shape, dtype=np.float32),
            "dsnu": rng.standard_normal(shape, dtype=np.float32),
            "hot": rng.random(shape, dtype=np.float32),
            "dead": rng.random(shape, dtype=np.float32),
            "column": rng.standard_normal(width).astype(np.float32),
            "dead_order": rng.permutation(width),
        }
        if len(_PATTERNS) > 16:
            _PATTERNS.clear()
        _PATTERNS[key] = maps
    return maps


NORMAL_BINS = 65536
"""Equal-probability bins of the table-driven standard normal draw (:func:`normal_field`): 16 random bits per pixel."""
NORMAL_TABLE_MIN = 1 << 16
"""Frames of at least this many pixels draw their read noise through the table (:func:`normal_field`); smaller ones exactly."""
_NORMAL: dict[str, np.ndarray] = {}
_STD_NORMAL = statistics.NormalDist()


def normal_table() -> np.ndarray:
    """float32 (NORMAL_BINS,): the mean of a standard normal within each of NORMAL_BINS equal-probability bins.

    Bin k spans the quantiles k / NORMAL_BINS .. (k + 1) / NORMAL_BINS; its mean is
    NORMAL_BINS (phi(a_k) - phi(a_k+1)) for the edges a_k.  Symmetric (z_k = -z_(N-1-k)).
    """
    if "table" not in _NORMAL:
        inv = _STD_NORMAL.inv_cdf  # Wichura's AS241, double precision (the stdlib's; no scipy import on the generator's path)
        a = np.array([inv(k / NORMAL_BINS) for k in range(1, NORMAL_BINS)], dtype=np.float64)
        phi = np.concatenate([[0.0], np.exp(-0.5 * a * a) / math.sqrt(2.0 * math.pi), [0.0]])  # at the edges -inf .. inf
        m = NORMAL_BINS * (phi[:-1] - phi[1:])
        _NORMAL["table"] = (0.5 * (m - m[::-1])).astype(np.float32)
        _NORMAL["body_max"] = np.float32(np.abs(_NORMAL["table"][1:-1]).max())
    return _NORMAL["table"]


def normal_body_max() -> np.float32:
    """The largest |value| of :func:`normal_table`'s inner bins (all but the two outer ones), float32."""
    normal_table()
    return _NORMAL["body_max"]


def normal_bits(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The random draws of :func:`normal_field` (n >= NORMAL_TABLE_MIN) before the table: bin indices, outer-bin pixels, their values.

    ``raw`` (n,) uint16: each pixel's bin (its value is ``normal_table()[raw]``); ``tail``:
    the sorted flat indices of the pixels in the two outermost bins; ``values`` (float32):
    their exact draws, which replace the table's there.  The same draws in the same order
    as :func:`normal_field`, which is ``normal_table()[raw]`` with ``values`` at ``tail``.
    """
    raw = normal_bins(rng, n)
    tail = np.flatnonzero((raw + np.uint16(1)) <= np.uint16(1))  # raw in {0, N - 1}: uint16 wraps
    return raw, tail, outer_bin_values(rng, raw, tail)


def splitmix_words(key: int, count: int) -> np.ndarray:
    """(count,) uint64: SplitMix64's output words 0 .. count - 1 of a 64-bit ``key`` (numpy; :mod:`starnav.sensor.kernels` has the
    compiled twin)."""
    z = np.arange(1, count + 1, dtype=np.uint64)
    z *= np.uint64(SPLITMIX_GAMMA)  # modulo 2^64, as every uint64 operation here
    z += np.uint64(key)
    z ^= z >> np.uint64(30)
    z *= np.uint64(SPLITMIX_MIX[0])
    z ^= z >> np.uint64(27)
    z *= np.uint64(SPLITMIX_MIX[1])
    z ^= z >> np.uint64(31)
    return z


def normal_key(rng: np.random.Generator) -> int:
    """The 64-bit key of a frame's normal bins: one raw draw of the frame's generator."""
    return int(rng.bit_generator.random_raw())


def normal_bins(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n,) uint16: each pixel's normal bin, 16 bits each of a counter-based stream keyed by one 64-bit draw of ``rng``.

    The stream is SplitMix64 (:func:`splitmix_words`), pixel 4k + j taking bits 16j .. 16j + 15
    of word k: what one draw of the frame's generator keys, computed by the compiled kernel
    where there is one (several times faster than the generator's own words) or by numpy,
    the same bits either way.  SplitMix64 passes BigCrush on counters like these.
    """
    key = normal_key(rng)
    count = (n + 3) // 4
    if jit.enabled():
        words = np.empty(count, dtype=np.uint64)
        kernels.kernel("splitmix_words")(np.uint64(key), words)
    else:
        words = splitmix_words(key, count)
    return words.astype("<u8", copy=False).view("<u2")[:n]


def outer_bin_values(rng: np.random.Generator, raw: np.ndarray, tail: np.ndarray) -> np.ndarray:
    """float32: the exact normal draws of the pixels ``tail`` (sorted flat indices) whose bin ``raw`` is an outer one."""
    if not tail.size:
        return np.zeros(0, dtype=np.float32)
    values = []  # a handful a frame: Python floats, no numpy pass per step
    for b, v in zip(raw[tail].tolist(), rng.random(tail.size).tolist()):
        z = _STD_NORMAL.inv_cdf((1.0 - v) / NORMAL_BINS)  # the lowest bin's exact draw: u in (0, 1/N]
        values.append(z if b == 0 else -z)
    return np.array(values, dtype=np.float32)


def normal_at(raw: np.ndarray, tail: np.ndarray, values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """float32: :func:`normal_field`'s values at flat indices ``idx``, from :func:`normal_bits`' draws (no dense table pass)."""
    bins = raw.take(idx)
    z = normal_table().take(bins)
    if tail.size:
        hit = np.flatnonzero((bins + np.uint16(1)) <= np.uint16(1))  # an outer bin (0 or N - 1: uint16 wraps)
        if hit.size:
            z[hit] = values[np.searchsorted(tail, idx[hit])]
    return z


def normal_field(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n standard normal draws (float32) and the indices of those from the two outermost bins.

    16 random bits per value (:func:`normal_bins`: SplitMix64 words keyed by one draw of the
    generator) pick one of NORMAL_BINS equal-probability bins, whose mean (:func:`normal_table`) is the value:
    every bin has its exact probability and mean, and within the inner bins (|z| < 4.17)
    the value is within a bin's width of the exact draw (3e-5 sigma at the centre, 0.0034
    sigma at 3 sigma).  The two outermost bins (|z| > 4.17, 1 in 32768) are drawn exactly
    by inverse transform from one more uniform each.  About 5x faster than
    ``Generator.standard_normal`` at 512 x 512.  Below NORMAL_TABLE_MIN values (where the
    draw costs little) it is ``Generator.standard_normal`` itself, exact.
    """
    if n < NORMAL_TABLE_MIN:
        return rng.standard_normal(n, dtype=np.float32), np.zeros(0, dtype=np.int64)
    raw, tail, values = normal_bits(rng, n)
    z = np.take(normal_table(), raw, mode="wrap")  # every uint16 is an index of the table (wrap: no bounds work)
    z[tail] = values
    return z, tail


def clamped_normal_table() -> np.ndarray:
    """:func:`normal_table` with the outer bins' values replaced by their inner neighbours' (the compiled background pass's)."""
    if "clamped" not in _NORMAL:
        table = normal_table().copy()
        table[0], table[-1] = table[1], table[-2]
        _NORMAL["clamped"] = table
    return _NORMAL["clamped"]
