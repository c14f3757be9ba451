"""Shooting and bouncing rays (SBR): multiple reflections and polarisation from a target's mesh,
every facet a perfect electric conductor (PEC).

Frames and conventions (body frame, metres; time dependence e^{jωt}, so a delay τ is e^{−jωτ},
the sign of the echo engine's exp(−j4πfR/c)):

* ``d̂``: the unit direction from the target towards the radar (``directions_body``, as in
  :func:`clisar.physical_optics_rcs`); the incident wave travels along k̂_i = −d̂, the return
  (monostatic) along ŝ = d̂.
* H and V (backscatter alignment: the same two vectors for transmit and receive). With
  d̂ = (sin θ cos φ, sin θ sin φ, cos θ) in body axes, θ from +z, φ = atan2(d_y, d_x) (φ = 0 where
  d̂ = ±ẑ): ĥ = φ̂ = (−sin φ, cos φ, 0), v̂ = θ̂ = (cos θ cos φ, cos θ sin φ, −sin θ). So H is
  parallel to the body's x–y plane and V lies in the plane of d̂ and ẑ; (d̂, v̂, ĥ) is
  right-handed. A channel "XY" transmits X and receives Y (the naming of SAR products:
  "HV" = transmit H, receive V); ``"full"`` is the 2 × 2 matrix S[receive, transmit], index 0 = H,
  1 = V, so that the received Jones vector is S @ (transmitted Jones vector).
* The amplitude S (√m², complex) is normalised as :mod:`clisar.optics`'s: |S|² is the RCS, the
  phase is referred to the body origin, and the factor −j of the far-field integral is dropped,
  so a plate of area A at normal incidence returns +√(4π)·A/λ in HH and VV.

Rays. A grid over the target's silhouette: the mesh's vertices are projected on the plane ⟂ d̂
spanned by (ĥ, v̂), their bounding rectangle is covered by square cells of side
δ = λ_c/``rays_per_wavelength`` (λ_c at the band centre, (f_min + f_max)/2), and one ray leaves
each cell's centre from a plane in front of the target (d̂·o = R, R = max d̂·vertex + δ). The
cells are shrunk to δ_h × δ_v (δ_h, δ_v ≤ δ) so that n_h·δ_h and n_v·δ_v are the rectangle's sides
exactly, n = ceil(side/δ). Each ray stands for a tube of cross-section δ_h·δ_v (vectors u = δ_hĥ,
w = δ_vv̂ across it); mirror reflections off flat facets keep the cross-section, so the tube's
area is δ_h·δ_v all along its path.

Reflection at a facet of unit normal n̂ (turned to face the ray, so both sides of an open sheet
reflect), with the mirror M x = x − 2(x·n̂)n̂:

    k̂' = M k̂                       (specular direction)
    E' = −M E = −E + 2(E·n̂)n̂         (PEC: the tangential field flips, the normal one stays)
    u' = M u,  w' = M w              (the tube's cross-section vectors)

A ray carries two real field vectors, those of an H and of a V transmission (E_H = ĥ, E_V = v̂ at
launch), and its path length s from the plane through the origin ⟂ k̂_i: s = k̂_i·o at the
launch point, plus every segment's length. Up to ``max_bounces`` hits are followed; the last hit
p (where the ray leaves the target, or the ``max_bounces``-th) is its exit aperture.

The exit-aperture integral (Ling, Chou & Lee, IEEE Trans. AP 37(2), 1989): at p the tube
arriving along k̂ with field E e^{−jks} induces the PO current J = 2n̂ × H_inc =
(2/η) n̂ × (k̂ × E) e^{−jk(s + k̂·(r − p))} over its footprint, the parallelogram that the tube's
cross-section cuts from the facet's plane: edges u_f = u − ((u·n̂)/(k̂·n̂)) k̂ and w_f (the same
for w), area ΔS = δ_h·δ_v/|k̂·n̂|. Its far field towards ŝ, E_s = (jkη e^{−jkr}/4πr) ŝ×(ŝ×∫J e^{jkŝ·r}dS),
received with polarisation ê_r ⟂ ŝ and scaled to S = j√(4π)·r·e^{jkr}·(ê_r·E_s)/E_0, gives, per
ray and per channel,

    S_rt = (√(4π)/λ) · P_rt · ΔS · F · e^{−jkL}
    P_rt = ê_r·(n̂ × (k̂ × E_t)) = (ê_r·k̂)(n̂·E_t) − (ê_r·E_t)(n̂·k̂)
    L    = s − ŝ·p                                  (the path's total length, origin-referred)
    F    = sinc(k g_u) · sinc(k g_w),  g_u = (ŝ − k̂)·u_f/2,  g_w = (ŝ − k̂)·w_f/2,  sinc x = sin x/x

F is the exact integral of the linear phase over the parallelogram divided by its area, so a
uniform grid of tubes on a flat facet sums to that facet's exact PO integral (less the tubes cut
by its edges). ``sbr_rcs`` sums S_rt over the rays, at each frequency (λ = c/f, the tubes stay
those of the band centre). Single bounce, k̂ = −d̂: P_rt = (n̂·d̂)(ê_r·ê_t), so HH = VV, no
cross-polarisation, and P·ΔS = δ_h·δ_v: a facet's tubes add up to (√(4π)/λ)·cos θ·∫e^{j2k d̂·r}dS,
:mod:`clisar.optics`'s amplitude, wherever nothing shadows the facet. With a reflector's reference
point at the origin (every path L = 0) image theory fixes the signs: a plate returns +, a trihedral
(E → +E after three reflections) −, a dihedral + for the field across its seam and − along it.

Limits (stated, not modelled): the currents of the first hits of a multiple-bounce path are
not radiated (only the exit aperture's, as in SBR); edge diffraction, creeping waves and
dielectrics are absent; the exit point's own visibility from the radar is not tested; a tube is
assigned wholly to the facet its centre hits (errors of order δ along edges); the footprint
grows as 1/|k̂·n̂| at grazing exits. Cost: (extent/δ)² rays per aspect, each a BVH traversal per
bounce: a 13.6 m satellite at 10 GHz and 10 rays per wavelength is 2·10⁷ rays.

Engines. ``method="device"`` runs ``kernels/sbr.cl`` (one work-item per ray, a stack-based
traversal of a bounding-volume hierarchy built here once per target, :func:`build_bvh`) and
returns each ray's exit data (L, the four P·ΔS, g_u, g_w, bounces, first and last hit), which
the host sums per frequency in float64 (phases kL reduced there). ``method="numpy"`` is the
independent twin: the same rays against every triangle (vectorised Möller–Trumbore, no BVH).
"""

from __future__ import annotations

import dataclasses
import math
import weakref
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _checks
from .constants import C_M_S
from .errors import ClisarValueError

if TYPE_CHECKING:
    import numpy.typing as npt

    from .target import Target

__all__ = ["CHANNELS", "POLARIZATIONS", "Bvh", "RayGrid", "RayPaths", "ScatteringCentres", "build_bvh", "hv_basis",
           "ray_grid", "sbr_rcs", "sbr_scattering_centres", "trace_grid", "trace_rays"]

#: accepted ``polarization`` values
POLARIZATIONS = ("HH", "VV", "HV", "VH", "full")
#: each single channel's (receive, transmit) indices into the [receive, transmit] matrix
CHANNELS = {"HH": (0, 0), "HV": (1, 0), "VH": (0, 1), "VV": (1, 1)}
_CHANNEL = CHANNELS
_EDGE = 1e-9  # barycentric tolerance: a ray along an edge shared by two triangles hits one of them
_RECORD = 14  # reals per ray written by the kernel (kernels/sbr.cl)
_CHUNK = 1 << 19  # rays per kernel launch
_BVHS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_BUFFERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # target → {(context, double): buffers}


# ---------------------------------------------------------------------------------------------
# geometry: the H/V basis and the ray grid
# ---------------------------------------------------------------------------------------------
def hv_basis(directions_body: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """(ĥ, v̂), each (D, 3), for unit directions (D, 3) towards the radar (module docstring):
    ĥ = φ̂, v̂ = θ̂ of the body's spherical coordinates, φ = 0 on the z axis."""
    d = np.asarray(directions_body, dtype=np.float64)
    rho = np.hypot(d[:, 0], d[:, 1])
    phi = np.where(rho > 1e-12, np.arctan2(d[:, 1], d[:, 0]), 0.0)
    theta = np.arctan2(rho, d[:, 2])
    cp, sp, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    h = np.stack([-sp, cp, np.zeros_like(cp)], axis=1)
    v = np.stack([ct * cp, ct * sp, -st], axis=1)
    return h, v


@dataclasses.dataclass(frozen=True)
class RayGrid:
    """The rays of one aspect: ray (i, j), i < nx along ĥ, j < ny along v̂, index j·nx + i, leaves
    o = (x0 + (i + ½)δ_h)ĥ + (y0 + (j + ½)δ_v)v̂ + R·d̂ along −d̂; its tube is δ_h × δ_v."""

    direction: np.ndarray  # d̂ (3,), towards the radar
    h: np.ndarray
    v: np.ndarray
    launch_m: float  # R
    x0_m: float
    y0_m: float
    dx_m: float  # δ_h
    dy_m: float  # δ_v
    nx: int
    ny: int

    @property
    def tube_m2(self) -> float:
        """A tube's cross-section δ_h·δ_v."""
        return self.dx_m * self.dy_m

    @property
    def n_rays(self) -> int:
        return self.nx * self.ny

    def origins(self, index: np.ndarray | None = None) -> np.ndarray:
        """Launch points (R, 3) of the rays ``index`` (all by default)."""
        idx = np.arange(self.n_rays) if index is None else np.asarray(index)
        x = self.x0_m + (idx % self.nx + 0.5) * self.dx_m
        y = self.y0_m + (idx // self.nx + 0.5) * self.dy_m
        return x[:, None] * self.h + y[:, None] * self.v + self.launch_m * self.direction


def ray_grid(vertices_m: npt.ArrayLike, direction_body: npt.ArrayLike, spacing_m: float) -> RayGrid:
    """The :class:`RayGrid` of spacing at most ``spacing_m`` over the silhouette of ``vertices_m``
    (V, 3) seen from ``direction_body`` (3,): the bounding rectangle of the vertices projected on
    (ĥ, v̂), cut into n = ceil(side/δ) cells (at least one) per axis that fill it exactly."""
    verts = np.asarray(vertices_m, dtype=np.float64)
    d = np.asarray(direction_body, dtype=np.float64)
    d = d / np.linalg.norm(d)
    h, v = (b[0] for b in hv_basis(d[None, :]))
    x, y = verts @ h, verts @ v
    sides = (float(np.ptp(x)), float(np.ptp(y)))
    nx, ny = (max(1, math.ceil(side / spacing_m - 1e-9)) for side in sides)
    dx, dy = (side / n if side > 0 else spacing_m for side, n in zip(sides, (nx, ny)))
    launch = float((verts @ d).max()) + spacing_m
    x0 = float(x.min()) - (0 if sides[0] > 0 else 0.5 * dx)  # a silhouette of no width: one ray on it
    y0 = float(y.min()) - (0 if sides[1] > 0 else 0.5 * dy)
    return RayGrid(d, h, v, launch, x0, y0, float(dx), float(dy), int(nx), int(ny))


# ---------------------------------------------------------------------------------------------
# the bounding-volume hierarchy
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Bvh:
    """A flattened bounding-volume hierarchy over T triangles, N nodes in depth-first order.

    Node i has the box ``lo[i]``..``hi[i]``. An inner node (``count[i] == 0``) has its first child
    at i + 1 and its second at ``child[i]``, split along ``axis[i]``; a leaf holds the
    ``count[i]`` triangles ``order[child[i]:child[i] + count[i]]`` (indices into the mesh's
    faces). ``depth``: the longest root-to-leaf path (the device's traversal stack holds 64)."""

    lo: np.ndarray  # (N, 3) float64
    hi: np.ndarray
    child: np.ndarray  # (N,) int32
    count: np.ndarray  # (N,) int32
    axis: np.ndarray  # (N,) int32
    order: np.ndarray  # (T,) int32
    depth: int

    @property
    def n_nodes(self) -> int:
        return int(self.lo.shape[0])


def _area(lo, hi):
    e = np.maximum(hi - lo, 0.0)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


def _best_split(cen, tlo, thi, bins):
    """(cost, axis, threshold) of the cheapest binned SAH split of the triangles, or None."""
    best = None
    cmin, cmax = cen.min(axis=0), cen.max(axis=0)
    n = cen.shape[0]
    for ax in range(3):
        ext = cmax[ax] - cmin[ax]
        if not ext > 0:
            continue
        b = np.minimum((bins * (cen[:, ax] - cmin[ax]) / ext).astype(np.int64), bins - 1)
        cnt = np.bincount(b, minlength=bins)
        blo = np.full((bins, 3), np.inf)
        bhi = np.full((bins, 3), -np.inf)
        np.minimum.at(blo, b, tlo)
        np.maximum.at(bhi, b, thi)
        left_lo, left_hi = np.minimum.accumulate(blo, axis=0), np.maximum.accumulate(bhi, axis=0)
        right_lo = np.minimum.accumulate(blo[::-1], axis=0)[::-1]
        right_hi = np.maximum.accumulate(bhi[::-1], axis=0)[::-1]
        nl = np.cumsum(cnt)[:-1]
        cost = _area(left_lo[:-1], left_hi[:-1]) * nl + _area(right_lo[1:], right_hi[1:]) * (n - nl)
        cost = np.where((nl > 0) & (nl < n), cost, np.inf)
        k = int(np.argmin(cost))
        if np.isfinite(cost[k]) and (best is None or cost[k] < best[0]):
            best = (float(cost[k]), ax, cmin[ax] + ext * (k + 1) / bins)
    return best


def build_bvh(triangles_m: npt.ArrayLike, *, leaf_size: int = 4, bins: int = 16) -> Bvh:
    """A binned surface-area-heuristic BVH over ``triangles_m`` (T, 3, 3), built on the host.

    Each node's triangles are binned by centroid into ``bins`` slabs per axis; the split with the
    least (area × count) of its two sides is taken when it beats keeping a leaf (area × count of
    the node); nodes of more than ``leaf_size`` triangles that the heuristic would keep, or whose
    centroids coincide, are split at the median of their longest centroid extent."""
    tri = np.asarray(triangles_m, dtype=np.float64)
    leaf_size = _checks.positive_int("leaf_size", leaf_size)
    bins = _checks.positive_int("bins", bins)
    tlo, thi, cen = tri.min(axis=1), tri.max(axis=1), tri.mean(axis=1)
    lo, hi, child, count, axis, order = [], [], [], [], [], []
    depth = 0
    stack = [(np.arange(tri.shape[0]), 0, -1)]  # (triangles, depth, parent waiting for its second child)
    while stack:
        idx, lev, parent = stack.pop()
        node = len(lo)
        if parent >= 0:
            child[parent] = node
        depth = max(depth, lev)
        lo.append(tlo[idx].min(axis=0))
        hi.append(thi[idx].max(axis=0))
        split = None
        if idx.size > leaf_size:
            best = _best_split(cen[idx], tlo[idx], thi[idx], bins)
            if best is not None and best[0] < _area(lo[-1], hi[-1]) * idx.size:
                left = cen[idx, best[1]] < best[2]
                split = (best[1], idx[left], idx[~left])
            else:
                ext = np.ptp(cen[idx], axis=0)
                if ext.max() > 0 and idx.size > 4 * leaf_size:
                    ax = int(np.argmax(ext))
                    srt = idx[np.argsort(cen[idx, ax], kind="stable")]
                    split = (ax, srt[: idx.size // 2], srt[idx.size // 2:])
        if split is None:
            child.append(len(order))
            count.append(idx.size)
            axis.append(0)
            order.extend(idx.tolist())
        else:
            child.append(-1)
            count.append(0)
            axis.append(split[0])
            stack.append((split[2], lev + 1, node))  # second child: popped after the first's subtree
            stack.append((split[1], lev + 1, -1))
    return Bvh(np.array(lo), np.array(hi), np.array(child, np.int32), np.array(count, np.int32),
               np.array(axis, np.int32), np.array(order, np.int32), depth)


def _bvh_for(target: Target) -> Bvh:
    bvh = _BVHS.get(target)
    if bvh is None:
        bvh = build_bvh(np.asarray(target.mesh.triangles, dtype=np.float64))
        if bvh.depth >= 60:
            raise ClisarValueError(f"target: its BVH is {bvh.depth} levels deep; the device tracer holds 60")
        _BVHS[target] = bvh
    return bvh


# ---------------------------------------------------------------------------------------------
# tracing: the NumPy twin and the device
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RayPaths:
    """The exit data of the rays of one aspect that hit the target (R of ``grid.n_rays``).

    ``ray`` (R,) their grid indices; ``bounces`` (R,) hits followed (1..max_bounces);
    ``path_m`` (R,) L; ``weights_m2`` (R, 2, 2) P·ΔS [receive, transmit]; ``shape_m`` (R, 2)
    (g_u, g_w); ``first_hit_m`` and ``last_hit_m`` (R, 3) (module docstring)."""

    grid: RayGrid
    ray: np.ndarray
    bounces: np.ndarray
    path_m: np.ndarray
    weights_m2: np.ndarray
    shape_m: np.ndarray
    first_hit_m: np.ndarray
    last_hit_m: np.ndarray

    def amplitudes(self, freqs_hz: np.ndarray) -> np.ndarray:
        """(R, F, 2, 2) complex: each ray's S_rt at each frequency."""
        k = 2 * math.pi * np.asarray(freqs_hz, dtype=np.float64) / C_M_S
        f = np.sinc(np.outer(self.shape_m[:, 0], k) / math.pi) * np.sinc(np.outer(self.shape_m[:, 1], k) / math.pi)
        cycles = np.outer(self.path_m, np.asarray(freqs_hz, dtype=np.float64) / C_M_S)
        ph = np.exp(-2j * math.pi * (cycles - np.rint(cycles)))  # kL reduced to a fraction of a cycle
        scale = (math.sqrt(4 * math.pi) * k / (2 * math.pi))[None, :] * f * ph
        return scale[:, :, None, None] * self.weights_m2[:, None, :, :]

    def total(self, freqs_hz: np.ndarray) -> np.ndarray:
        """(F, 2, 2): the sum over rays, without forming (R, F, 2, 2)."""
        out = np.zeros((np.size(freqs_hz), 2, 2), np.complex128)
        for a in range(0, self.ray.size, 1 << 16):
            out += RayPaths(self.grid, *(x[a:a + (1 << 16)] for x in (
                self.ray, self.bounces, self.path_m, self.weights_m2, self.shape_m, self.first_hit_m,
                self.last_hit_m))).amplitudes(freqs_hz).sum(axis=0)
        return out


def _exit_data(grid, k, n, e_h, e_v, s, u, w, p):
    """(weights (R, 2, 2), L (R,), shape (R, 2)) of rays arriving along k at p on normal n."""
    d = grid.direction
    kn = np.einsum("ri,ri->r", k, n)  # < 0: n faces the ray
    area = grid.tube_m2 / np.abs(kn)
    rx = (grid.h, grid.v)
    weights = np.empty((k.shape[0], 2, 2))
    for t, e in enumerate((e_h, e_v)):
        ne = np.einsum("ri,ri->r", n, e)
        for r, er in enumerate(rx):
            weights[:, r, t] = ((k @ er) * ne - (e @ er) * kn) * area
    q = d[None, :] - k
    shape = np.empty((k.shape[0], 2))
    for c, x in enumerate((u, w)):
        xf = x - (np.einsum("ri,ri->r", x, n) / kn)[:, None] * k
        shape[:, c] = 0.5 * np.einsum("ri,ri->r", q, xf)
    return weights, s - p @ d, shape


def _nearest_numpy(o, k, v0, e1, e2, skip, eps):
    """(t, triangle) of each ray's nearest hit beyond eps, triangle ``skip`` excluded (−1: none)."""
    best_t = np.full(o.shape[0], np.inf)
    best = np.full(o.shape[0], -1)
    step = max(1, (1 << 22) // max(1, v0.shape[0]))
    for a in range(0, o.shape[0], step):
        oo, kk = o[a:a + step, None, :], k[a:a + step, None, :]
        pv = np.cross(kk, e2[None])
        det = np.einsum("rti,rti->rt", pv, e1[None])
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = oo - v0[None]
            uu = np.einsum("rti,rti->rt", tv, pv) * inv
            qv = np.cross(tv, e1[None])
            vv = np.einsum("rti,rti->rt", kk, qv) * inv
            t = np.einsum("ti,rti->rt", e2, qv) * inv
        ok = (det != 0) & (uu >= -_EDGE) & (uu <= 1 + _EDGE) & (vv >= -_EDGE) & (uu + vv <= 1 + _EDGE) & (t > eps)
        ok &= np.arange(v0.shape[0])[None, :] != skip[a:a + step, None]
        t = np.where(ok, t, np.inf)
        j = np.argmin(t, axis=1)
        tj = t[np.arange(t.shape[0]), j]
        best_t[a:a + step] = tj
        best[a:a + step] = np.where(np.isfinite(tj), j, -1)
    return best_t, best


def _trace_numpy(tri, grid, max_bounces, eps, ray_index=None):
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    nrm = np.cross(e1, e2)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    idx = np.arange(grid.n_rays) if ray_index is None else np.asarray(ray_index)
    m = idx.size
    o = grid.origins(idx)
    k = np.tile(-grid.direction, (m, 1))
    e_h, e_v = np.tile(grid.h, (m, 1)), np.tile(grid.v, (m, 1))
    u, w = np.tile(grid.dx_m * grid.h, (m, 1)), np.tile(grid.dy_m * grid.v, (m, 1))
    s = -np.full(m, grid.launch_m)
    skip = np.full(m, -1)
    bounces = np.zeros(m, np.int64)
    last = dict(k=np.zeros((m, 3)), n=np.zeros((m, 3)), e_h=np.zeros((m, 3)), e_v=np.zeros((m, 3)),
                s=np.zeros(m), u=np.zeros((m, 3)), w=np.zeros((m, 3)), p=np.zeros((m, 3)))
    first = np.zeros((m, 3))
    alive = np.arange(m)
    for b in range(max_bounces):
        t, j = _nearest_numpy(o[alive], k[alive], v0, e1, e2, skip[alive], eps)
        hit = j >= 0
        alive, t, j = alive[hit], t[hit], j[hit]
        if alive.size == 0:
            break
        kk = k[alive]
        p = o[alive] + t[:, None] * kk
        n = nrm[j]
        n = np.where((np.einsum("ri,ri->r", kk, n) > 0)[:, None], -n, n)
        s[alive] += t
        if b == 0:
            first[alive] = p
        bounces[alive] = b + 1
        for key, val in dict(k=kk, n=n, e_h=e_h[alive], e_v=e_v[alive], s=s[alive], u=u[alive], w=w[alive],
                             p=p).items():
            last[key][alive] = val

        def mirror(x, n=n):
            return x - 2 * np.einsum("ri,ri->r", x, n)[:, None] * n

        k[alive] = mirror(kk)
        e_h[alive], e_v[alive] = -mirror(e_h[alive]), -mirror(e_v[alive])
        u[alive], w[alive] = mirror(u[alive]), mirror(w[alive])
        o[alive] = p
        skip[alive] = j
    got = bounces > 0
    sel = {key: val[got] for key, val in last.items()}
    weights, path, shape = _exit_data(grid, **sel)
    return RayPaths(grid, idx[got], bounces[got], path, weights, shape, first[got], sel["p"])


def _program_variants(dev) -> list[tuple[str, dict]]:
    """(source, defines) of the SBR programs ``dev`` builds, for each precision."""
    return [("sbr.cl", {"REAL_DOUBLE": int(double)}) for double in ((False, True) if dev.fp64 else (False,))]


def _device_scene(target, dev, double):
    """The BVH and the triangles in leaf order as device buffers, cached per (target, context)."""
    import pyopencl as cl

    bvh = _bvh_for(target)
    store = _BUFFERS.setdefault(target, {})
    key = (id(dev.context), double)
    if key not in store:
        real = np.float64 if double else np.float32
        tri = np.asarray(target.mesh.triangles, dtype=np.float64)[bvh.order]
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        nrm = np.cross(e1, e2)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        tris = np.concatenate([tri[:, 0], e1, e2, nrm], axis=1).astype(real)
        boxes = np.concatenate([bvh.lo, bvh.hi], axis=1).astype(real)
        links = np.stack([bvh.child, bvh.count, bvh.axis, np.zeros_like(bvh.axis)], axis=1).astype(np.int32)
        mf = cl.mem_flags
        bufs = [cl.Buffer(dev.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
                for a in (tris, boxes, links)]
        store[key] = bufs
    return store[key], bvh


def _trace_device(target, grid, max_bounces, eps, dev, double):
    import pyopencl as cl

    (tbuf, bbuf, lbuf), bvh = _device_scene(target, dev, double)
    real = np.float64 if double else np.float32
    kernel = dev.kernel("sbr.cl", "sbr_trace", {"REAL_DOUBLE": int(double)})
    kernel.set_scalar_arg_dtypes([None, None, None, None, None, np.int32, np.int32, np.int32, np.int32, real])
    frame = np.concatenate([grid.direction, grid.h, grid.v,
                            [grid.launch_m, grid.x0_m, grid.y0_m, grid.dx_m, grid.dy_m]]).astype(real)
    fbuf = cl.Buffer(dev.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=frame)
    chunk = min(_CHUNK, grid.n_rays)
    out = np.empty((chunk, _RECORD), real)
    obuf = cl.Buffer(dev.context, cl.mem_flags.WRITE_ONLY, out.nbytes)
    parts = []
    for a in range(0, grid.n_rays, chunk):
        m = min(chunk, grid.n_rays - a)
        kernel(dev.queue, (m,), None, tbuf, bbuf, lbuf, fbuf, obuf, np.int32(grid.nx), np.int32(a), np.int32(m),
               np.int32(max_bounces), real(eps))
        cl.enqueue_copy(dev.queue, out, obuf)
        rec = out[:m].astype(np.float64)
        got = np.flatnonzero(rec[:, 7] > 0)
        parts.append((a + got, rec[got]))
    idx = np.concatenate([p[0] for p in parts])
    rec = np.concatenate([p[1] for p in parts])
    return RayPaths(grid, idx, rec[:, 7].astype(np.int64), rec[:, 0], rec[:, 1:5].reshape(-1, 2, 2), rec[:, 5:7],
                    rec[:, 8:11], rec[:, 11:14])


def trace_rays(target: Target, direction_body: npt.ArrayLike, spacing_m: float, *, max_bounces: int = 3,
               method: str = "device", device: Any = None, precision: str = "double") -> RayPaths:
    """Shoot the rays of spacing ``spacing_m`` at ``target`` from ``direction_body`` (3,), towards
    the radar, and bounce them up to ``max_bounces`` times: the :class:`RayPaths` of those that
    hit. ``method``: "device" (``kernels/sbr.cl``, ``precision`` "double" or "single") or "numpy"
    (the brute-force twin)."""
    if getattr(target, "mesh", None) is None:
        raise ClisarValueError("target: SBR needs a mesh with faces; this target is a point cloud")
    d = _checks.float64_array("direction_body", direction_body, (3,))
    if not np.any(d != 0):
        raise ClisarValueError("direction_body: expected a non-zero direction, got the zero vector")
    spacing = _checks.finite("spacing_m", spacing_m, positive=True)
    max_bounces = _checks.positive_int("max_bounces", max_bounces)
    method = _checks.choice("method", method, ("device", "numpy"))
    precision = _checks.choice("precision", precision, ("single", "double"))
    verts = np.asarray(target.mesh.vertices, dtype=np.float64)
    grid = ray_grid(verts, d, spacing)
    if grid.n_rays > 2 ** 31 - 1:
        raise ClisarValueError(f"spacing_m: {grid.n_rays} rays per aspect; expected fewer than 2**31 (coarser rays)")
    return trace_grid(target, grid, max_bounces=max_bounces, method=method, device=device, precision=precision)


def trace_grid(target: Target, grid: RayGrid, *, max_bounces: int = 3, method: str = "device", device: Any = None,
               precision: str = "double") -> RayPaths:
    """:func:`trace_rays` for a given :class:`RayGrid`, such as a band of rows of an aspect's
    grid (``dataclasses.replace(grid, y0_m=..., ny=...)``), so that a caller bounds the rays
    traced at once."""
    method = _checks.choice("method", method, ("device", "numpy"))
    verts = np.asarray(target.mesh.vertices, dtype=np.float64)
    eps = 1e-9 * max(1.0, float(np.ptp(verts, axis=0).max()))
    if method == "numpy":
        return _trace_numpy(np.asarray(target.mesh.triangles, dtype=np.float64), grid, max_bounces, eps)
    from .device import device_for_precision

    dev = device_for_precision(device, precision, " or method='numpy'")
    if precision == "single":
        eps = 1e-5 * max(1.0, float(np.ptp(verts, axis=0).max()))
    return _trace_device(target, grid, max_bounces, eps, dev, precision == "double")


# ---------------------------------------------------------------------------------------------
# the public entry points
# ---------------------------------------------------------------------------------------------
def _check_common(target, directions_body, polarization, max_bounces, rays_per_wavelength, method):
    if getattr(target, "mesh", None) is None:
        raise ClisarValueError("target: SBR needs a mesh with faces; this target is a point cloud")
    d = _checks.float64_array("directions_body", directions_body, (None, 3), nonzero_rows=True)
    polarization = _checks.choice("polarization", polarization, POLARIZATIONS)
    max_bounces = _checks.positive_int("max_bounces", max_bounces)
    rpw = _checks.finite("rays_per_wavelength", rays_per_wavelength, positive=True)
    method = _checks.choice("method", method, ("device", "numpy"))
    return d / np.linalg.norm(d, axis=1, keepdims=True), polarization, max_bounces, rpw, method


def _select(s: np.ndarray, polarization: str) -> np.ndarray:
    if polarization == "full":
        return s
    r, t = _CHANNEL[polarization]
    return s[..., r, t]


def sbr_rcs(target: Target, freqs_hz: npt.ArrayLike, directions_body: npt.ArrayLike, *, polarization: str = "HH",
            max_bounces: int = 3, rays_per_wavelength: float = 10, device: Any = None, method: str = "device",
            precision: str = "double") -> np.ndarray:
    """Complex scattering amplitude (√m², phase referred to the body origin) of ``target`` by
    shooting and bouncing rays (module docstring): |S|² is the RCS in m².

    Parameters
    ----------
    freqs_hz : (F,) float64 > 0
        The tubes are sized at the band centre (f_min + f_max)/2, the sum formed per frequency.
    directions_body : (D, 3) float64
        Directions from the target towards the radar, body frame (normalised here).
    polarization : "HH" | "VV" | "HV" | "VH" | "full"
        "XY" transmits X and receives Y (H = φ̂, V = θ̂ of the body frame, module docstring).
    max_bounces : int >= 1
        Hits followed per ray; 1 is physical optics with shadowing.
    rays_per_wavelength : float > 0
        Rays per band-centre wavelength along each axis of the silhouette (tube side λ_c/this).
    method, precision, device
        "device" (OpenCL, ``precision`` "double" or "single") or "numpy" (the twin).

    Returns
    -------
    (D, F) complex128, or (D, F, 2, 2) for "full" with the last two axes [receive, transmit].
    """
    f = _checks.float64_array("freqs_hz", freqs_hz, (None,), positive=True)
    d, polarization, max_bounces, rpw, method = _check_common(target, directions_body, polarization, max_bounces,
                                                              rays_per_wavelength, method)
    lam_c = C_M_S / (0.5 * (f.min() + f.max()))
    out = np.empty((d.shape[0], f.size, 2, 2), np.complex128)
    for i in range(d.shape[0]):
        paths = trace_rays(target, d[i], lam_c / rpw, max_bounces=max_bounces, method=method, device=device,
                           precision=precision)
        out[i] = paths.total(f)
    return _select(out, polarization)


@dataclasses.dataclass(frozen=True)
class ScatteringCentres:
    """Equivalent point scatterers of one aspect's ray paths at one frequency.

    ``amplitude`` (K,) or (K, 2, 2) [receive, transmit] complex √m², referred to ``position_m``:
    the aspect's return is Σ amplitude·e^{j2k d̂·position_m}. ``position_m`` (K, 3) body frame:
    along d̂ the path's half length (d̂·r = −L/2), across d̂ the midpoint of the rays' first and
    last hits (for a single bounce, the hit itself). ``path_m`` (K,) L = −2 d̂·position_m;
    ``bounces`` (K,) the hits of the rays merged into each centre; ``rays`` (K,) how many."""

    direction: np.ndarray
    amplitude: np.ndarray
    position_m: np.ndarray
    path_m: np.ndarray
    bounces: np.ndarray
    rays: np.ndarray


def sbr_scattering_centres(target: Target, freq_hz: float, directions_body: npt.ArrayLike, *,
                           polarization: str = "HH", max_bounces: int = 3, rays_per_wavelength: float = 10,
                           cell_m: float | None = None, device: Any = None, method: str = "device",
                           precision: str = "double") -> list[ScatteringCentres]:
    """Per aspect, the ray paths of :func:`sbr_rcs` at ``freq_hz`` as equivalent scattering centres
    (:class:`ScatteringCentres`): the rays of equal bounce count whose equivalent positions fall
    in one cube of side ``cell_m`` (default: the wavelength) are merged, their amplitudes summed
    coherently about their mean position, so that Σ amplitude·e^{j2k d̂·position} is exactly
    :func:`sbr_rcs`'s amplitude at ``freq_hz``; a scene can move these centres with the target."""
    fr = _checks.finite("freq_hz", freq_hz, positive=True)
    d, polarization, max_bounces, rpw, method = _check_common(target, directions_body, polarization, max_bounces,
                                                              rays_per_wavelength, method)
    lam = C_M_S / fr
    cell = _checks.finite("cell_m", cell_m, positive=True, allow_none=True) or lam
    k2 = 4 * math.pi / lam
    out = []
    for i in range(d.shape[0]):
        paths = trace_rays(target, d[i], lam / rpw, max_bounces=max_bounces, method=method, device=device,
                           precision=precision)
        mid = 0.5 * (paths.first_hit_m + paths.last_hit_m)
        pos = mid - (mid @ d[i] + 0.5 * paths.path_m)[:, None] * d[i]
        key = np.concatenate([np.floor(pos / cell).astype(np.int64), paths.bounces[:, None]], axis=1)
        _, group, rays = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        group = group.ravel()
        centre = np.zeros((rays.size, 3))
        np.add.at(centre, group, pos)
        centre /= rays[:, None]
        # a ray's amplitude carries e^{−jkL} = e^{j2k d̂·pos}: re-referred to its centre
        amp = paths.amplitudes(np.array([fr]))[:, 0] * np.exp(-1j * k2 * (centre[group] @ d[i]))[:, None, None]
        total = np.zeros((rays.size, 2, 2), np.complex128)
        np.add.at(total, group, amp)
        bounces = np.zeros(rays.size, np.int64)
        bounces[group] = paths.bounces
        out.append(ScatteringCentres(d[i], _select(total, polarization), centre, -2 * centre @ d[i], bounces, rays))
    return out
