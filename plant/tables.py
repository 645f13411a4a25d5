"""Table lookups for the kernels: linear in 1-D and bilinear in 2-D, clamped.

Tables are never extrapolated: outside the axis the edge value holds (the thesis's
maps are clamped at their edges). Axes must be strictly increasing (the parameter
loader checks that).

Several tables over one axis at one point (the engine's maps over speed) share one
bracket search: :func:`bracket` once, then :func:`lookup1` / :func:`lookup2` per
table, with the same arithmetic as :func:`interp1_clamped` / :func:`interp2_clamped`.
"""

from __future__ import annotations

import numpy as np

from plant.jit import kernel


@kernel
def bracket(xa: np.ndarray, x: float) -> tuple[int, float]:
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


@kernel
def interp2_clamped(xa: np.ndarray, ya: np.ndarray, z: np.ndarray,
                    x: float, y: float) -> float:
    """Bilinear interpolation of z[x, y], clamped at the table edges (no extrapolation)."""
    i, fx = bracket(xa, x)
    j, fy = bracket(ya, y)
    return lookup2(z, i, fx, j, fy)


@kernel
def interp1_clamped(xa: np.ndarray, ya: np.ndarray, x: float) -> float:
    """Linear interpolation in a strictly increasing table, held at the ends."""
    i, f = bracket(xa, x)
    return lookup1(ya, i, f)


@kernel
def lookup1(ya: np.ndarray, i: int, f: float) -> float:
    """ya at the point bracket(xa, x) = (i, f) found on ya's axis."""
    return ya[i] + f * (ya[i + 1] - ya[i])


@kernel
def lookup2(z: np.ndarray, i: int, fx: float, j: int, fy: float) -> float:
    """z at the point (i, fx), (j, fy) bracketed on z's two axes."""
    z0 = z[i, j] + fy * (z[i, j + 1] - z[i, j])
    z1 = z[i + 1, j] + fy * (z[i + 1, j + 1] - z[i + 1, j])
    return z0 + fx * (z1 - z0)
