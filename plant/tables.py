"""Table lookups for the kernels: linear in 1-D and bilinear in 2-D, clamped.

Tables are never extrapolated: outside the axis the edge value holds (the thesis's
maps are clamped at their edges). Axes must be strictly increasing (the parameter
loader checks that).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _bracket(xa: np.ndarray, x: float) -> tuple[int, float]:
    """Index lo and fraction f with x = xa[lo] + f (xa[lo+1]-xa[lo]), clamped."""
    n = xa.shape[0]
    if x <= xa[0]:
        return 0, 0.0
    if x >= xa[n - 1]:
        return n - 2, 1.0
    lo, hi = 0, n - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if xa[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo, (x - xa[lo]) / (xa[hi] - xa[lo])


@numba.njit(cache=True)
def interp2_clamped(xa: np.ndarray, ya: np.ndarray, z: np.ndarray,
                    x: float, y: float) -> float:
    """Bilinear interpolation of z[x, y], clamped at the table edges (no extrapolation)."""
    i, fx = _bracket(xa, x)
    j, fy = _bracket(ya, y)
    z0 = z[i, j] + fy * (z[i, j + 1] - z[i, j])
    z1 = z[i + 1, j] + fy * (z[i + 1, j + 1] - z[i + 1, j])
    return z0 + fx * (z1 - z0)


@numba.njit(cache=True)
def interp1_clamped(xa: np.ndarray, ya: np.ndarray, x: float) -> float:
    """Linear interpolation in a strictly increasing table, held at the ends."""
    i, f = _bracket(xa, x)
    return ya[i] + f * (ya[i + 1] - ya[i])
