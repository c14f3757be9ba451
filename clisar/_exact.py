"""Error-free float64 transformations used on the host to form absolute phases exactly.

An uncompensated phase 2·f·R/c at GEO range and 100 GHz is ~3e10 cycles; float64 keeps only
~4e-6 cycles of it. These helpers carry the product as an unevaluated sum hi + lo (double-double)
so that the fraction of a cycle is exact to ~1e-20 cycles (docs/numerics.md §6).
"""

from __future__ import annotations

import numpy as np

from .constants import C_M_S
_SPLIT = 134217729.0  # 2**27 + 1, Veltkamp splitting constant for float64


def two_sum(a, b):
    """s + e == a + b exactly (Knuth)."""
    s = a + b
    bb = s - a
    e = (a - (s - bb)) + (b - bb)
    return s, e


def _split(a):
    t = _SPLIT * a
    hi = t - (t - a)
    return hi, a - hi


def two_prod(a, b):
    """p + e == a * b exactly (Dekker; NumPy has no fused multiply-add)."""
    p = a * b
    ah, al = _split(a)
    bh, bl = _split(b)
    e = ((ah * bh - p) + ah * bl + al * bh) + al * bl
    return p, e


def _two_over_c():
    hi = 2.0 / C_M_S
    p, e = two_prod(hi, C_M_S)
    lo = ((2.0 - p) - e) / C_M_S
    return hi, lo


TWO_OVER_C_HI, TWO_OVER_C_LO = _two_over_c()


def cycles_frac(freqs_hz, dist_hi, dist_lo=0.0):
    """Fraction of a cycle (in [-0.5, 0.5]) of 2·f·(dist_hi + dist_lo)/c, exact to ~1e-18 cycles.

    freqs_hz and the distances broadcast against each other (metres, float64).
    """
    f = np.asarray(freqs_hz, dtype=np.float64)
    p1, p2 = two_prod(f, dist_hi)
    p2 = p2 + f * dist_lo
    q1, q2 = two_prod(p1, TWO_OVER_C_HI)
    rest = q2 + p1 * TWO_OVER_C_LO + p2 * TWO_OVER_C_HI
    frac = (q1 - np.rint(q1)) + rest  # q1 - rint(q1) is exact
    return frac - np.rint(frac)


def norm3_dd(v):
    """|v| of (..., 3) float64 vectors as (hi, lo) with ~1e-30 relative error."""
    v = np.asarray(v, dtype=np.float64)
    s_hi = np.zeros(v.shape[:-1])
    s_lo = np.zeros(v.shape[:-1])
    for i in range(3):
        p, e = two_prod(v[..., i], v[..., i])
        s_hi, t = two_sum(s_hi, p)
        s_lo = s_lo + t + e
    s_hi, s_lo = two_sum(s_hi, s_lo)
    r = np.sqrt(s_hi)
    with np.errstate(invalid="ignore", divide="ignore"):
        rr, rr_e = two_prod(r, r)
        corr = np.where(r > 0, ((s_hi - rr) - rr_e + s_lo) / (2.0 * r), 0.0)
    return two_sum(r, corr)
