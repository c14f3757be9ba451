"""Factorized (fast) back-projection: the image of :mod:`.backprojection` in
O(pixels · log₂ pulses) instead of O(pixels · pulses · frequencies), for uniformly spaced
frequencies (k2_m = k2_0 + m·dk, k2 = 2f/c).

Stages (Ulander, Hellsten & Stenström, IEEE Trans. AES 39(3), 2003, in the body frame, where
the sensor of pulse n sits at s_n = −R_nᵀ·l_n and ΔR_n(p) = |p − s_n| − |s_n|):

1. Range compression, per observed pulse: Q_n(u) = Σ_m S[m, n]·exp(j2π(m − m_c)·dk·u), at
   baseband about the centre bin m_c = M//2 (carrier k2_c = k2_0 + m_c·dk), sampled at
   u_l = l/(K·dk), l < K = oversample·M, by one zero-padded FFT (periodic in u, period 1/dk).
   Then I(p) = (1/n_obs)·Σ_n exp(j2π·k2_c·ΔR_n(p))·Q_n(ΔR_n(p)) exactly.
2. The pulses are split into 2^D sub-apertures of consecutive pulses (the leaves; boundaries
   round(i·N/2^D)), merged pairwise in D − 1 stages down to two. A node with pulses [a, b) has
   a centre c (the mean of its sensor positions) and coordinates on the image plane:
   ρ(p) = |p − c| − |c| (formed without cancellation) and ξ(p) = p·ê, ê the in-plane unit
   vector perpendicular to the plane's projection d̂ of the line of sight from c. The inverse is
   exact: with A = |c projected|, E = 2ρ|c| + ρ² − ξ², p = E/(√(A² + E) + A)·d̂ + ξ·ê. A node's
   sub-image is stored at baseband, the carrier exp(j2π·k2_c·ρ) removed:
   f(ρ, ξ) = Σ_n exp(j2π·k2_c·(ΔR_n − ρ))·Q_n(ΔR_n), which is smooth: its spectrum along ρ spans
   k2_m·∂ΔR_n/∂ρ − k2_c (about ±M·dk/2), along ξ k2_m·∂ΔR_n/∂ξ (about ±k2_max·Δθ/2 for a node
   spanning Δθ). Sampling rule: each level samples both coordinates at ``upsample`` times the
   Nyquist rate of the widest of its nodes' spectra (evaluated exactly, for every pulse of the
   node, both band edges, at the image's corners and centre); a level's nodes share the sample
   counts and spacings, each node has its own origin: the bounding box, in its coordinates, of
   the image's rectangle grown (a convex polygon, top level first) by the interpolation supports
   of its own and all later stages, plus one sample.
   Leaf size (``leaf`` None): of the levels whose nodes hold at most 32 pulses, the one of least
   modelled work, (leaf samples)·(observed pulses per leaf) + 4.5·(taps/8)²·(samples of all
   later levels) (a leaf term is one range, 4 profile taps and a sincos; a merge sample two
   taps² interpolations: measured on the PoCL CPU device): 16 pulses for the 1024-pulse W-band
   pass and the 128–512-pulse turntables. ``leaf`` = L forces leaves of about L pulses.
3. Leaves: every sample of a leaf sums its pulses' Q_n at ΔR_n(p) (a 1-D interpolation of the
   K-point profile) times exp(j2π·k2_c·(ΔR_n − ρ)). Merges: every sample of a parent at its
   point p interpolates each child at (ρ_A(p), ξ_A(p)) and re-modulates it by
   exp(j2π·k2_c·(ρ_A − ρ_P)); the children are summed. Output: every pixel interpolates the
   last one or two sub-images and multiplies by exp(j2π·k2_c·ρ_A), then 1/n_obs.

Interpolation: separable, ``taps`` (2, 4 or 8) points per axis, with the least-squares
interpolator of the band the sampling rule leaves, |f| ≤ 1/(2·upsample) cycles/sample,
tabulated at 256 fractional offsets and linearly interpolated between them (per interpolation
of a band-filling signal: −57 dB with 8 taps at upsample 1.5, −74 dB at 2; a windowed sinc of
the same width loses 4–13 dB to it, and its passband error adds up coherently over the
stages); samples outside a sub-image are zero. The range profiles, ``oversample``-fold
oversampled, are interpolated by the cubic Lagrange polynomial of their 4 nearest samples
(−80 dB at 8-fold). Every phase (up to ~1e5 cycles at W band) is formed in float64 and reduced
to a fraction of a cycle before the trigonometry; the coordinates of every point are float64
throughout. ``precision`` sets the sub-images' and the trigonometry's type.

Accuracy against the exact sum, NMSE (complex) with the defaults (oversample 8, upsample 1.5,
taps 8): −41.5, −39.4 and −37.8 dB on turntables of 200 points within ±10 m, 9–11 GHz,
0.2 rad, 128, 256 and 512 pulses (the same with 60 % of the pulses); −36.9 dB on the W-band
preset's ISS pass (1024 × 1024, every 16th row and column compared). The error is the
interpolation's and grows slowly with the number of stages: upsample 2 gives −57 to −60 dB
(for ~1.8× the work), 1.25 about −22 dB; 4 taps −12 to −15 dB; leaves of 4 pulses lose
~3 dB to leaves of 16; oversample 4 or 16 and double precision change nothing measurable.
Cost: samples ≈ upsample²·(image area over the resolution cell) per level; the W-band 1024²
image takes 2.2–2.5 s on the 2-core PoCL CPU device (4.0 s of CPU: set-up and plan 0.3 s, range
compression 0.15 s, leaves 0.9 s, five merges 0.9 s, output 0.06 s), against ~15 minutes for
the exact sum (3.4 s for its every 16th row and column).

``factorized_numpy`` is the independent NumPy twin (vectorised over samples), ``factorized_device``
runs the three stages as OpenCL kernels (``kernels/ffbp.cl``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ClisarValueError
from . import backprojection as _bp

if TYPE_CHECKING:
    from ..geometry import CPIGeometry

__all__ = ["factorized_numpy", "factorized_device", "DEFAULT_OVERSAMPLE", "DEFAULT_UPSAMPLE", "DEFAULT_TAPS",
           "STATED_ERROR"]

#: range-profile oversampling K/M of the zero-padded FFT
DEFAULT_OVERSAMPLE = 8
#: sub-image sampling rate over the Nyquist rate of its spectrum, in ρ and in ξ
DEFAULT_UPSAMPLE = 1.5
#: interpolation taps per axis (2, 4 or 8)
DEFAULT_TAPS = 8
#: the relative rms error against the exact sum the defaults are stated to stay within (NMSE −30 dB;
#: measured −37 to −42 dB, module docstring)
STATED_ERROR = 10.0 ** (-30.0 / 20.0)
#: rows of the interpolation weight table (fractional offsets 0, 1/_ROWS, …, 1)
_ROWS = 256
#: pulses per leaf sub-aperture the default rule chooses from
_LEAF_CHOICES = (4, 8, 16, 32)
#: work of one merge sample (8 taps) over one leaf pulse-term (PoCL, 2-core x86-64: 110 ns and 24 ns
#: of CPU time)
_MERGE_COST = 4.5
#: node parameters per row: c_r, c_x, c_z, |c|, A, d_r, d_x, ρ0, ξ0, then padding
_NODE = 12
#: work-items per work-group of the device kernels
_GROUP = 64
#: parent samples per NumPy chunk
_CHUNK = 32768


@dataclass
class _Level:
    """One level of the tree: node parameters (nodes, _NODE) float64, shared sample counts and
    spacings, and each node's pulse range [first, stop) in the geometry's pulse order."""
    nodes: np.ndarray
    n_rho: int
    n_xi: int
    d_rho: float
    d_xi: float
    bounds: np.ndarray  # (nodes, 2) int: pulse ranges

    @property
    def size(self) -> int:
        return self.nodes.shape[0] * self.n_rho * self.n_xi


@dataclass
class _Plan:
    levels: list  # leaves first; the last level (1 or 2 nodes) feeds the output pixels
    k2c: float
    dk: float
    taps: int
    table: np.ndarray


def _uniform_dk(k2: np.ndarray) -> float:
    if k2.size < 2:
        raise ClisarValueError(f"freqs: factorized back-projection needs at least 2 uniformly spaced frequencies, got "
                               f"{k2.size}; use backprojection=\"exact\"")
    dk = np.diff(k2)
    if np.abs(dk - dk.mean()).max() > 1e-9 * np.abs(k2).max() or not dk.mean() > 0:
        raise ClisarValueError("freqs: factorized back-projection needs uniformly spaced, ascending frequencies "
                               "(f_m = f_0 + m·Δf); use backprojection=\"exact\" for any other list")
    return float((k2[-1] - k2[0]) / (k2.size - 1))


def _check_options(oversample, upsample, taps, leaf):
    if not (isinstance(oversample, (int, np.integer)) and oversample >= 2):
        raise ClisarValueError(f"oversample: expected an integer ≥ 2 (range-profile FFT length over M), got "
                               f"{oversample!r}")
    if not (np.isfinite(upsample) and upsample >= 1.0):
        raise ClisarValueError(f"upsample: expected a sampling rate ≥ 1 times Nyquist, got {upsample!r}")
    if taps not in (2, 4, 8) or not isinstance(taps, (int, np.integer)):
        raise ClisarValueError(f"taps: expected 2, 4 or 8 interpolation taps per axis (one vector of samples), got "
                               f"{taps!r}")
    if leaf is not None and not (isinstance(leaf, (int, np.integer)) and leaf >= 1):
        raise ClisarValueError(f"leaf: expected a positive number of pulses per leaf sub-aperture, got {leaf!r}")


def _plane(geometry) -> np.ndarray:
    """Sensor positions (N, 3) −R_nᵀ·l_n in the image plane's basis (û_r, û_x, n̂)."""
    ur = np.asarray(geometry.range_unit_body, np.float64)
    ux = np.asarray(geometry.cross_range_unit_body, np.float64)
    basis = np.stack([ur, ux, np.cross(ur, ux)])
    rot = np.asarray(geometry.rotations, np.float64)
    sens = -np.einsum("nji,nj->ni", rot, np.asarray(geometry.los_m, np.float64))  # −Rᵀ l
    return sens @ basis.T


def _frames(sens: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """(nodes, _NODE) centre (mean sensor position) and frame of each pulse range [a, b)
    (origins left zero)."""
    cum = np.concatenate([np.zeros((1, 3)), np.cumsum(sens, axis=0)])
    c = (cum[bounds[:, 1]] - cum[bounds[:, 0]]) / (bounds[:, 1] - bounds[:, 0])[:, None]
    out = np.zeros((bounds.shape[0], _NODE))
    big_a = np.hypot(c[:, 0], c[:, 1])
    out[:, :3] = c
    out[:, 3] = np.linalg.norm(c, axis=1)
    out[:, 4] = big_a
    out[:, 5], out[:, 6] = -c[:, 0] / big_a, -c[:, 1] / big_a
    return out


def _forward(node: np.ndarray, r: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ρ, ξ) of in-plane points (r, x) in a node's frame (node: one row or rows broadcasting)."""
    cr, cx, cz, cn, dr, dx = (node[..., i] for i in (0, 1, 2, 3, 5, 6))
    er, ex = r - cr, x - cx
    dist = np.sqrt(er * er + ex * ex + cz * cz)
    rho = (r * r + x * x - 2.0 * (cr * r + cx * x)) / (dist + cn)
    return rho, dr * x - dx * r  # ξ = ê·p, ê = (−d_x, d_r)


def _inverse(node: np.ndarray, rho: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane (r, x) of the points with coordinates (ρ, ξ) in a node's frame, exactly."""
    cn, big_a, dr, dx = (node[..., i] for i in (3, 4, 5, 6))
    e = 2.0 * rho * cn + rho * rho - xi * xi
    alpha = e / (np.sqrt(big_a * big_a + e) + big_a)
    return alpha * dr - xi * dx, alpha * dx + xi * dr


def _spectrum(sens, nodes, bounds, corners, k2_lo, k2_hi, k2c) -> tuple[float, float]:
    """Largest |spatial frequency| (cycles/m) of the baseband sub-images of a level's nodes along
    ρ and along ξ, over their pulses, the band's two edges and the in-plane ``corners``."""
    owner = np.repeat(np.arange(nodes.shape[0]), bounds[:, 1] - bounds[:, 0])  # node of each pulse
    s = sens[bounds[0, 0]:bounds[-1, 1]]
    r, x = corners[None, :, 0], corners[None, :, 1]  # (1, P)
    nd = nodes[:, None, :]
    # Jacobian of (ρ, ξ) at the corners: rows ∇ρ and ê; its inverse's columns ∂p/∂ρ|ξ = v, ∂p/∂ξ|ρ = t
    dist = np.sqrt((r - nd[..., 0]) ** 2 + (x - nd[..., 1]) ** 2 + nd[..., 2] ** 2)
    gr, gx = (r - nd[..., 0]) / dist, (x - nd[..., 1]) / dist  # (nodes, P)
    er, ex = -nd[..., 6], nd[..., 5]
    det = gr * ex - gx * er
    v = (ex / det, -er / det)
    t = (-gx / det, gr / det)
    dn = np.sqrt((r - s[:, 0:1]) ** 2 + (x - s[:, 1:2]) ** 2 + s[:, 2:3] ** 2)  # (pulses, P)
    hr, hx = (r - s[:, 0:1]) / dn, (x - s[:, 1:2]) / dn
    drho = hr * v[0][owner] + hx * v[1][owner]
    dxi = hr * t[0][owner] + hx * t[1][owner]
    f_rho = max(np.abs(k2_lo * drho - k2c).max(), np.abs(k2_hi * drho - k2c).max())
    f_xi = max(np.abs(k2_lo * dxi).max(), np.abs(k2_hi * dxi).max())
    return float(f_rho), float(f_xi)


def _plan(geometry, k2: np.ndarray, rax: np.ndarray, xax: np.ndarray, upsample: float, taps: int,
          leaf: int | None, n_obs: int | None = None) -> _Plan:
    """The tree, each level's frames, spacings, sample counts and origins. ``leaf`` None: the
    leaf level of least modelled cost (see :func:`_leaf_level`), ``n_obs`` observed pulses."""
    dk = _uniform_dk(k2)
    m_c = k2.size // 2
    k2c = float(k2[0] + m_c * dk)
    sens = _plane(geometry)
    n = sens.shape[0]
    finest = min(_LEAF_CHOICES) if leaf is None else leaf
    depth = min(max(0, math.ceil(math.log2(n / finest))), int(math.log2(n))) if n > finest else 0  # no empty node
    edges = np.rint(np.arange(2**depth + 1) * (n / 2**depth)).astype(np.int64)
    corners = np.array([[rax[0], xax[0]], [rax[0], xax[-1]], [rax[-1], xax[0]], [rax[-1], xax[-1]],
                        [0.5 * (rax[0] + rax[-1]), 0.5 * (xax[0] + xax[-1])]])
    levels = []
    for j in range(max(depth, 1)):  # levels with 2^depth … 2 nodes (one node when depth is 0)
        step = 2**j
        bounds = np.stack([edges[:-1:step], edges[step::step]], axis=1)
        nodes = _frames(sens, bounds)
        f_rho, f_xi = _spectrum(sens, nodes, bounds, corners, float(k2[0]), float(k2[-1]), k2c)
        d_rho = 1.0 / (2.0 * upsample * f_rho)
        # a single pulse has no ξ-spectrum: any spacing would do, keep it finite (the image width)
        d_xi = 1.0 / (2.0 * upsample * f_xi) if f_xi > 0 else float(max(rax[-1] - rax[0], xax[-1] - xax[0], 1.0))
        levels.append(_Level(nodes, 0, 0, d_rho, d_xi, bounds))
    # each level's region: the points its parent (or the output pixels) interpolates it at, the
    # image's rectangle grown by the later stages' interpolation supports (a convex polygon)
    region = corners[:4]
    for lev in reversed(levels):
        region = _grow(region, lev, taps // 2)
        rho, xi = _forward(lev.nodes[:, None, :], region[None, :, 0], region[None, :, 1])  # (nodes, vertices)
        lo_r, lo_x = rho.min(axis=1) - lev.d_rho, xi.min(axis=1) - lev.d_xi
        lev.nodes[:, 7], lev.nodes[:, 8] = lo_r, lo_x
        lev.n_rho = int(np.ceil(((rho.max(axis=1) - lo_r) / lev.d_rho).max())) + 2
        lev.n_xi = int(np.ceil(((xi.max(axis=1) - lo_x) / lev.d_xi).max())) + 2
    if leaf is None:
        levels = levels[_leaf_level(levels, n if n_obs is None else n_obs, taps):]
    return _Plan(levels, k2c, dk, taps, _table(taps, upsample))


def _leaf_level(levels: list, n_obs: int, taps: int) -> int:
    """The level to start from: of those whose nodes hold at most max(_LEAF_CHOICES) pulses, the
    one of least modelled work, leaves·(observed pulses per leaf) + Σ later merges' samples ·
    _MERGE_COST·(taps/8)² (a leaf term is one range and one phasor per pulse, a merge sample two
    taps² interpolations; the constant measured on the PoCL CPU device)."""
    merge = _MERGE_COST * (taps / 8.0) ** 2
    best, best_cost = 0, math.inf
    for j, lev in enumerate(levels):
        if (lev.bounds[:, 1] - lev.bounds[:, 0]).max() > max(_LEAF_CHOICES) and j > 0:
            break
        cost = lev.size * n_obs / lev.nodes.shape[0] + merge * sum(lv.size for lv in levels[j + 1:])
        if cost < best_cost:
            best, best_cost = j, cost
    return best


def _grow(region: np.ndarray, lev: _Level, half: int) -> np.ndarray:
    """The convex hull of ``region`` (vertices (V, 2), in-plane) grown by ``half`` samples of
    ``lev`` along each node's ρ and ξ directions (a Minkowski sum with the support boxes)."""
    from scipy.spatial import ConvexHull

    d = lev.nodes[:, 5:7]  # d̂ per node; ê = (−d_x, d_r)
    e = np.stack([-d[:, 1], d[:, 0]], axis=1)
    offs = np.concatenate([sr * half * lev.d_rho * d + sx * half * lev.d_xi * e
                           for sr in (-1.0, 1.0) for sx in (-1.0, 1.0)])
    pts = (region[:, None, :] + offs[None, :, :]).reshape(-1, 2)
    return pts[ConvexHull(pts).vertices]


def _profiles(obs: np.ndarray, oversample: int, dtype=np.complex128) -> np.ndarray:
    """Range profiles Q (NP, K) of ``dtype``: Q[n, l] = Σ_m S[n, m]·exp(j2π(m − m_c)l/K)."""
    import scipy.fft

    npulse, m = obs.shape
    k = oversample * m
    buf = np.zeros((npulse, k), dtype)
    buf[:, (np.arange(m) - m // 2) % k] = obs
    return scipy.fft.ifft(buf, axis=1, norm="forward", overwrite_x=True, workers=-1)


def _table(taps: int, upsample: float) -> np.ndarray:
    """(_ROWS + 1, taps) interpolation weights at fractional offsets t = i/_ROWS: for each t the
    least-squares interpolator of the band |f| ≤ 1/(2·upsample) cycles/sample, i.e. the w that
    minimises ∫ |Σ_k w_k·exp(j2πfk) − exp(j2πft)|² df over the band (taps k = −taps/2 + 1 …
    taps/2 from the base sample)."""
    band = 0.5 / upsample
    k = np.arange(-taps // 2 + 1, taps // 2 + 1, dtype=np.float64)
    gram = 2.0 * band * np.sinc(2.0 * band * (k[:, None] - k[None, :]))
    t = np.arange(_ROWS + 1) / _ROWS
    rhs = 2.0 * band * np.sinc(2.0 * band * (k[None, :] - t[:, None]))
    return np.linalg.solve(gram, rhs.T).T


def _weights(t: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(…, taps) weights for fractional offsets t ∈ [0, 1): the table's rows linearly
    interpolated."""
    x = t * _ROWS
    i = np.minimum(np.floor(x).astype(np.int64), _ROWS - 1)
    f = (x - i)[..., None]
    return table[i] * (1.0 - f) + table[i + 1] * f


def _cubic(t: np.ndarray) -> np.ndarray:
    """(…, 4) cubic Lagrange weights of the samples at offsets −1, 0, 1, 2 for t ∈ [0, 1)."""
    tm, tp, t2 = t - 1.0, t + 1.0, t - 2.0
    return np.stack([-t * tm * t2 / 6.0, tp * tm * t2 / 2.0, -tp * t * t2 / 2.0, tp * t * tm / 6.0], axis=-1)


def _phasor(cycles: np.ndarray) -> np.ndarray:
    return np.exp(2j * np.pi * (cycles - np.rint(cycles)))


def _interp_numpy(sub: np.ndarray, lev: _Level, node_idx: np.ndarray, r: np.ndarray, x: np.ndarray,
                  plan: _Plan) -> tuple[np.ndarray, np.ndarray]:
    """(values, ρ) of the sub-images ``sub`` (nodes, n_rho, n_xi) of level ``lev`` interpolated
    at in-plane points (r, x), node ``node_idx`` for each point."""
    node = lev.nodes[node_idx]
    rho, xi = _forward(node, r, x)
    u = np.clip((rho - node[:, 7]) / lev.d_rho, -2.0, lev.n_rho + 1.0)
    v = np.clip((xi - node[:, 8]) / lev.d_xi, -2.0, lev.n_xi + 1.0)
    bu, bv = np.floor(u), np.floor(v)
    wu, wv = _weights(u - bu, plan.table), _weights(v - bv, plan.table)
    k = np.arange(-plan.taps // 2 + 1, plan.taps // 2 + 1)
    iu = bu.astype(np.int64)[:, None] + k
    iv = bv.astype(np.int64)[:, None] + k
    ok_u = (iu >= 0) & (iu < lev.n_rho)
    ok_v = (iv >= 0) & (iv < lev.n_xi)
    inside = (bu >= -1) & (bu < lev.n_rho) & (bv >= -1) & (bv < lev.n_xi)  # else zero, as on the device
    wu, wv = wu * (ok_u & inside[:, None]), wv * ok_v
    flat = sub.reshape(-1)
    base = node_idx[:, None, None] * (lev.n_rho * lev.n_xi)
    idx = base + np.clip(iu, 0, lev.n_rho - 1)[:, :, None] * lev.n_xi + np.clip(iv, 0, lev.n_xi - 1)[:, None, :]
    vals = np.einsum("pi,pij,pj->p", wu, flat[idx], wv)
    return vals, rho


def _grid_points(lev: _Level, start: int, stop: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(node index, ρ, in-plane r, x) of the level's samples start…stop (row-major node, ρ, ξ)."""
    s = np.arange(start, stop)
    per = lev.n_rho * lev.n_xi
    node_idx = s // per
    i, j = (s % per) // lev.n_xi, s % lev.n_xi
    node = lev.nodes[node_idx]
    rho = node[:, 7] + i * lev.d_rho
    xi = node[:, 8] + j * lev.d_xi
    r, x = _inverse(node, rho, xi)
    return node_idx, rho, r, x


def _leaves_numpy(q: np.ndarray, pose: np.ndarray, pulses: np.ndarray, lev: _Level, plan: _Plan) -> np.ndarray:
    k = q.shape[1]
    out = np.zeros(lev.size, np.complex128)
    owner = np.searchsorted(lev.bounds[:, 1], pulses, side="right")  # leaf of each observed pulse
    kr = np.arange(-1, 3)
    for s0 in range(0, lev.size, _CHUNK):
        node_idx, rho, r, x = _grid_points(lev, s0, min(s0 + _CHUNK, lev.size))
        acc = np.zeros(rho.size, np.complex128)
        for leaf in np.unique(node_idx):
            sel = node_idx == leaf
            for p in np.flatnonzero(owner == leaf):
                l, a, b, ln = pose[p, 0:3], pose[p, 3:6], pose[p, 6:9], pose[p, 9]
                qv = r[sel, None] * a + x[sel, None] * b
                dr = (2.0 * qv @ l + np.einsum("pi,pi->p", qv, qv)) / (np.linalg.norm(l + qv, axis=1) + ln)
                u = dr * (k * plan.dk)
                bu = np.floor(u)
                w = _cubic(u - bu)
                idx = (bu.astype(np.int64)[:, None] + kr) % k
                val = np.einsum("pi,pi->p", w, q[p][idx])
                acc[sel] += val * _phasor(plan.k2c * (dr - rho[sel]))
        out[s0:s0 + rho.size] = acc
    return out.reshape(-1, lev.n_rho, lev.n_xi)


def _merge_numpy(child: np.ndarray, lc: _Level, lp: _Level, plan: _Plan) -> np.ndarray:
    out = np.zeros(lp.size, np.complex128)
    for s0 in range(0, lp.size, _CHUNK):
        node_idx, rho, r, x = _grid_points(lp, s0, min(s0 + _CHUNK, lp.size))
        acc = np.zeros(rho.size, np.complex128)
        for c in (0, 1):
            vals, rho_c = _interp_numpy(child, lc, 2 * node_idx + c, r, x, plan)
            acc += vals * _phasor(plan.k2c * (rho_c - rho))
        out[s0:s0 + rho.size] = acc
    return out.reshape(-1, lp.n_rho, lp.n_xi)


def _output_numpy(sub: np.ndarray, lev: _Level, rax: np.ndarray, xax: np.ndarray, plan: _Plan) -> np.ndarray:
    rr, xx = np.meshgrid(rax, xax, indexing="ij")
    rr, xx = rr.ravel(), xx.ravel()
    out = np.zeros(rr.size, np.complex128)
    for s0 in range(0, rr.size, _CHUNK):
        r, x = rr[s0:s0 + _CHUNK], xx[s0:s0 + _CHUNK]
        for c in range(lev.nodes.shape[0]):
            vals, rho = _interp_numpy(sub, lev, np.full(r.size, c), r, x, plan)
            out[s0:s0 + r.size] += vals * _phasor(plan.k2c * rho)
    return out.reshape(rax.size, xax.size)


def _setup(data, mask, geometry, grid_m, weights, oversample, upsample, taps, leaf):
    _check_options(oversample, upsample, taps, leaf)
    rax, xax = _bp.image_grid(geometry, grid_m)
    obs, pulses, pose, k2, count = _bp.pulse_inputs(data, mask, geometry, weights)
    plan = _plan(geometry, k2, rax, xax, float(upsample), int(taps), leaf, pulses.size)
    return rax, xax, obs, pulses, pose, count, plan


def factorized_numpy(data: np.ndarray, mask: Any, geometry: CPIGeometry, grid_m: tuple | None = None, *,
                     weights: np.ndarray | None = None, oversample: int = DEFAULT_OVERSAMPLE,
                     upsample: float = DEFAULT_UPSAMPLE, taps: int = DEFAULT_TAPS,
                     leaf: int | None = None) -> np.ndarray:
    """The NumPy twin of :func:`factorized_device`: (R, C) complex128 on :func:`image_grid`,
    every stage in float64."""
    rax, xax, obs, pulses, pose, count, plan = _setup(data, mask, geometry, grid_m, weights, oversample, upsample,
                                                      taps, leaf)
    if count == 0:
        return np.zeros((rax.size, xax.size), np.complex128)
    q = _profiles(obs, oversample)
    sub = _leaves_numpy(q, pose, pulses, plan.levels[0], plan)
    for lc, lp in zip(plan.levels[:-1], plan.levels[1:]):
        sub = _merge_numpy(sub, lc, lp, plan)
    return _output_numpy(sub, plan.levels[-1], rax, xax, plan) / count


# ---------------------------------------------------------------------------------------------
# device
# ---------------------------------------------------------------------------------------------
def _defines(dev, double: bool, taps: int) -> dict:
    defines = {"REAL_DOUBLE": int(double), "TAPS": int(taps), "ROWS": _ROWS, "NODE": _NODE,
               "LW": dev.vector_lanes("double" if double else "float", choices=(4, 8))}
    if dev.info.platform == "Oclgrind":  # its uninitialised-value check aborts on sincos into private memory
        defines["SPLIT_SINCOS"] = 1
    return defines


def _program_variants(dev) -> list[tuple[str, dict]]:
    """(source, defines) of the factorized back-projection programs ``dev`` builds (it needs
    fp64 for the coordinates): each precision at the default taps."""
    if not dev.fp64:
        return []
    return [("ffbp.cl", _defines(dev, double, DEFAULT_TAPS)) for double in (False, True)]


def _stored_size(lev: _Level, taps: int) -> int:
    """Elements of a level's sub-images on the device: each node's block with a zero border of
    taps/2 samples on every side (``kernels/ffbp.cl``)."""
    return lev.nodes.shape[0] * (lev.n_rho + taps) * (lev.n_xi + taps)


def _items(lev: _Level) -> int:
    """Work-items of a leaf or merge launch: four consecutive ξ-samples each."""
    return lev.nodes.shape[0] * lev.n_rho * -(-lev.n_xi // 4)


def _launch(n: int, local: int) -> tuple[int]:
    """A 1-D global size: ``n`` work-items rounded up to whole work-groups (the kernels skip the
    rest), one work-group size whatever the size, so that drivers compiling per launch geometry
    (PoCL) compile once."""
    return (-(-n // local) * local,)


def factorized_device(data: np.ndarray, mask: Any, geometry: CPIGeometry, grid_m: tuple | None = None, *,
                      device: Any = None, precision: str = "single", weights: np.ndarray | None = None,
                      oversample: int = DEFAULT_OVERSAMPLE, upsample: float = DEFAULT_UPSAMPLE,
                      taps: int = DEFAULT_TAPS, leaf: int | None = None) -> np.ndarray:
    """Factorized back-projection on the OpenCL device: (R, C) complex128 on :func:`image_grid`,
    normalised like :func:`backproject_device` (a unit scatterer on a pixel images to ≈ 1).

    ``precision``: "single" (sub-images, interpolation and trigonometry in float32, coordinates
    and phases in float64 reduced to a fraction of a cycle) or "double". Needs cl_khr_fp64.
    ``oversample``: range-profile FFT length over M; ``upsample``: sub-image sampling over
    Nyquist; ``taps``: interpolation taps per axis; ``leaf``: pulses per leaf sub-aperture
    (None: the module's rule). Frequencies must be uniformly spaced."""
    import pyopencl.array as cla

    dev = _bp.fp64_device(device, precision, "factorized back-projection: the coordinates of each sample")
    rax, xax, obs, pulses, pose, count, plan = _setup(data, mask, geometry, grid_m, weights, oversample, upsample,
                                                      taps, leaf)
    nr, nc = rax.size, xax.size
    if count == 0:
        return np.zeros((nr, nc), np.complex128)
    double = precision == "double"
    cplx, real = (np.complex128, np.float64) if double else (np.complex64, np.float32)
    q = dev.queue
    defines = _defines(dev, double, plan.taps)
    prof = _profiles(obs, oversample, cplx)
    k = prof.shape[1]
    lev = plan.levels[0]
    owner = np.searchsorted(lev.bounds[:, 1], pulses, side="right")
    first = np.searchsorted(owner, np.arange(lev.nodes.shape[0] + 1)).astype(np.int32)  # leaf → observed pulses
    q_dev = cla.to_device(q, np.ascontiguousarray(np.concatenate([prof[:, -1:], prof, prof[:, :2]], axis=1)))
    sp = _plane(geometry)[pulses]  # the observed pulses' sensor positions and ranges
    sens_dev = cla.to_device(q, np.ascontiguousarray(np.concatenate([sp, np.linalg.norm(sp, axis=1)[:, None]], axis=1)))
    first_dev = cla.to_device(q, first)
    tab = cla.to_device(q, np.ascontiguousarray(plan.table.astype(real)))
    tab2 = cla.to_device(q, np.ascontiguousarray(np.repeat(plan.table, 2, axis=1).astype(real)))
    nodes_dev = [cla.to_device(q, np.ascontiguousarray(lv.nodes)) for lv in plan.levels]
    i32, f64 = np.int32, np.float64
    sub = cla.zeros(q, _stored_size(lev, plan.taps), cplx)
    kern = dev.kernel("ffbp.cl", "ffbp_leaves", defines)
    kern.set_scalar_arg_dtypes([None, None, None, i32, f64, f64, None, i32, i32, f64, f64, i32, None])
    local = int(min(_GROUP, dev.cl_device.max_work_group_size))
    kern(q, _launch(_items(lev), local), (local,), q_dev.data, sens_dev.data, first_dev.data, k,
         k * plan.dk, plan.k2c, nodes_dev[0].data, lev.n_rho, lev.n_xi, lev.d_rho, lev.d_xi, _items(lev), sub.data)
    merge = dev.kernel("ffbp.cl", "ffbp_merge", defines)
    merge.set_scalar_arg_dtypes([None, None, i32, i32, f64, f64, None, i32, i32, f64, f64, f64, None, None, i32, None])
    for j in range(1, len(plan.levels)):
        lc, lp = plan.levels[j - 1], plan.levels[j]
        parent = cla.zeros(q, _stored_size(lp, plan.taps), cplx)
        merge(q, _launch(_items(lp), local), (local,), sub.data, nodes_dev[j - 1].data, lc.n_rho, lc.n_xi,
              lc.d_rho, lc.d_xi, nodes_dev[j].data, lp.n_rho, lp.n_xi, lp.d_rho, lp.d_xi, plan.k2c, tab.data,
              tab2.data, _items(lp), parent.data)
        sub = parent
    top = plan.levels[-1]
    out = cla.empty(q, nr * nc, np.complex128)
    final = dev.kernel("ffbp.cl", "ffbp_output", defines)
    final.set_scalar_arg_dtypes([None, None, i32, i32, i32, f64, f64, None, None, None, None, i32, i32, f64, f64, i32,
                                 None])
    ax_r, ax_x = cla.to_device(q, np.ascontiguousarray(rax)), cla.to_device(q, np.ascontiguousarray(xax))
    items = nr * -(-nc // 4)  # four pixels of a row per work-item
    final(q, _launch(items, local), (local,), sub.data, nodes_dev[-1].data, top.nodes.shape[0], top.n_rho, top.n_xi,
          top.d_rho, top.d_xi, tab.data, tab2.data, ax_r.data, ax_x.data, nr, nc, plan.k2c, 1.0 / count, items,
          out.data)
    return out.get(queue=q).reshape(nr, nc)
