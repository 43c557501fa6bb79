"""Separable Gaussian smoothing, the robust detector's matched filter: kernel, filter and white-noise gain.

:func:`gaussian_filter` smooths a whole image (float32, edges replicated) and
:func:`kernel_noise_gain` is the factor by which it scales white noise;
:func:`_gauss_kernel` and :func:`_gauss_folded` are the kernel for any truncation and a
filter with the symmetric kernel's taps folded, for the 2x2-binned screen.  Pure numpy.
"""

from __future__ import annotations

import math

import numpy as np


def gaussian_filter(img: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian smoothing (kernel sum 1, radius ceil(3 sigma), edges replicated)."""
    radius = max(1, int(math.ceil(3.0 * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k = (k / k.sum()).astype(np.float32)
    out = img
    for axis in (0, 1):
        p = np.pad(out, [(radius, radius) if a == axis else (0, 0) for a in (0, 1)], mode="edge")
        n = out.shape[axis]
        acc = np.zeros_like(out, dtype=np.float32)
        for i, ki in enumerate(k):
            sl = p[i:i + n] if axis == 0 else p[:, i:i + n]
            acc += ki * sl
        out = acc
    return out


def kernel_noise_gain(sigma: float) -> float:
    """Standard deviation of white unit-variance noise after :func:`gaussian_filter` (sqrt of sum k^2)."""
    radius = max(1, int(math.ceil(3.0 * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k /= k.sum()
    return float((k * k).sum())  # 2-D: (sum k^2)^2 variance -> sqrt gives sum k^2


def _gauss_kernel(sigma: float, truncate: float = 3.0) -> tuple[np.ndarray, int]:
    """The float32 kernel of :func:`gaussian_filter` (radius ``ceil(truncate * sigma)``) and its radius."""
    radius = max(1, int(math.ceil(truncate * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return (k / k.sum()).astype(np.float32), radius


def _gauss_folded(img: np.ndarray, k: np.ndarray, rad: int) -> np.ndarray:
    """:func:`gaussian_filter` by the symmetric kernel ``k`` of radius ``rad`` (edges replicated), taps folded, float32 in place."""
    a = np.asarray(img, dtype=np.float32)
    n, m = a.shape
    p = np.empty((n + 2 * rad, m), dtype=np.float32)
    p[rad:rad + n] = a
    p[:rad] = a[0]
    p[rad + n:] = a[-1]
    tmp = np.empty((n, m), dtype=np.float32)
    q = np.empty((n, m + 2 * rad), dtype=np.float32)
    mid = q[:, rad:rad + m]
    np.multiply(p[rad:rad + n], k[rad], out=mid)
    for j in range(1, rad + 1):
        np.add(p[rad - j:rad - j + n], p[rad + j:rad + j + n], out=tmp)
        tmp *= k[rad + j]
        mid += tmp
    q[:, :rad] = mid[:, :1]
    q[:, rad + m:] = mid[:, -1:]
    out = q[:, rad:rad + m] * k[rad]
    for j in range(1, rad + 1):
        np.add(q[:, rad - j:rad - j + m], q[:, rad + j:rad + j + m], out=tmp)
        tmp *= k[rad + j]
        out += tmp
    return out
