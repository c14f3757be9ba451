"""Physical-optics (PO) amplitudes of a faceted target: each lit facet returns what the PO
current on it radiates back to the radar, so a flat panel flashes when it faces the radar, a
cylinder glints along its length and a sphere returns πa².

For a perfectly conducting flat facet T with outward normal n̂, seen along the unit line of sight
l̂ (radar → target) at wavelength λ (k = 2π/λ), the monostatic PO scattering amplitude referred
to the facet's centroid r_c is

    a(l̂, λ) = (√(4π)/λ) · max(0, −n̂·l̂) · ∫_T exp(−j·2k·l̂·(r − r_c)) dS        [m]

so that |Σ a e^{−j2k l̂·r_c}|² is the target's RCS (m²) and a flat plate of area A at normal
incidence gives 4πA²/λ². The triangle integral is exact (no sub-division): with r = v0 +
u·e1 + v·e2 over the unit simplex, dS = 2A du dv, and α = q·e1, β = q·e2, q = −2k·l̂,

    ∫_T e^{j q·(r − r_c)} dS = 2A · e^{j q·(v0 − r_c)} · S(α, β),
    S(α, β) = ∫∫ e^{j(αu + βv)} du dv = j·(φ(α) − φ(β))/(β − α),   φ(x) = (e^{jx} − 1)/(jx),

evaluated with Taylor series where α, β or α − β are small (there the difference quotient
loses digits). The facet is lit when n̂·l̂ < 0: PO's own back-face rule; shadowing by other parts
is the ``occlusion`` visibility model's job. The amplitude is taken at one wavelength, the band
centre's, for every frequency of a burst (a relative bandwidth of a few per cent changes it by
as little as the facets' electrical size allows: stated, not modelled).

:func:`facet_amplitudes` evaluates (N pulses × K facets) on the OpenCL device or with its NumPy
twin; :func:`physical_optics_rcs` is the RCS of a whole target for given directions.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _checks
from .constants import C_M_S
from .errors import ClisarValueError

if TYPE_CHECKING:
    import numpy.typing as npt

    from .target import Target

__all__ = ["facet_amplitudes", "facet_geometry", "physical_optics_rcs", "simplex_integral"]

_SMALL = 1e-3  # |x| below this: Taylor series of φ and φ'
_CLOSE = 1e-2  # |α − β| below this: the midpoint derivative, whose error (α − β)²/24 is absolute


def _phi(x):
    """φ(x) = (e^{jx} − 1)/(jx), 1 at 0."""
    x = np.asarray(x, dtype=np.float64)
    small = np.abs(x) < _SMALL
    xs = np.where(small, 1.0, x)
    exact = np.sin(xs) / xs + 1j * 2 * np.sin(xs / 2) ** 2 / xs
    series = 1 + 1j * x / 2 - x * x / 6 - 1j * x ** 3 / 24
    return np.where(small, series, exact)


def _dphi(x):
    """φ'(x) = (x e^{jx} + j(e^{jx} − 1))/x², j/2 at 0."""
    x = np.asarray(x, dtype=np.float64)
    small = np.abs(x) < 10 * _SMALL
    xs = np.where(small, 1.0, x)
    e = np.exp(1j * xs)
    exact = (xs * e + 1j * (e - 1)) / (xs * xs)
    series = 1j / 2 - x / 3 - 1j * x * x / 8 + x ** 3 / 30
    return np.where(small, series, exact)


def simplex_integral(alpha, beta) -> np.ndarray:
    """S(α, β) = ∫₀¹∫₀^{1−u} e^{j(αu + βv)} dv du (1/2 at α = β = 0), elementwise, complex128."""
    a = np.asarray(alpha, dtype=np.float64)
    b = np.asarray(beta, dtype=np.float64)
    close = np.abs(a - b) < _CLOSE
    d = np.where(close, 1.0, b - a)
    quotient = 1j * (_phi(a) - _phi(b)) / d
    midpoint = -1j * _dphi(0.5 * (a + b))  # the difference quotient's limit, error O((α − β)²)
    return np.where(close, midpoint, quotient)


def facet_geometry(target, face_index=None) -> dict:
    """The facets of ``target`` (all, or ``face_index``): ``v0``, ``e1``, ``e2`` (K, 3) with
    v1 = v0 + e1, v2 = v0 + e2, ``centroid`` (K, 3), ``normal`` (K, 3) outward unit, ``area``
    (K,), body frame, float64."""
    if target.mesh is None:
        raise ClisarValueError("target: physical optics needs a mesh with faces; this target is a point cloud")
    tri = np.asarray(target.mesh.triangles, dtype=np.float64)
    if face_index is not None:
        tri = tri[np.asarray(face_index, dtype=np.int64)]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cross = np.cross(e1, e2)
    area2 = np.linalg.norm(cross, axis=1)
    return {"v0": tri[:, 0], "e1": e1, "e2": e2, "centroid": tri.mean(axis=1),
            "normal": cross / np.maximum(area2, 1e-300)[:, None], "area": 0.5 * area2}


def _amplitudes_numpy(geo: dict, l_hat: np.ndarray, wavelength_m: float) -> np.ndarray:
    k2 = 4 * math.pi / wavelength_m  # 2k
    q = -k2 * l_hat  # (N, 3)
    alpha = q @ geo["e1"].T  # (N, K)
    beta = q @ geo["e2"].T
    shift = q @ (geo["v0"] - geo["centroid"]).T
    lit = np.maximum(0.0, -(l_hat @ geo["normal"].T))
    integral = 2 * geo["area"][None, :] * np.exp(1j * shift) * simplex_integral(alpha, beta)
    return (math.sqrt(4 * math.pi) / wavelength_m) * lit * integral


def facet_amplitudes(target: Target, face_index: npt.ArrayLike | None, los_body: npt.ArrayLike, wavelength_m: float,
                     *, method: str = "device", device: Any = None, precision: str = "single") -> np.ndarray:
    """(N, K) complex PO amplitudes (m) of the facets ``face_index`` of ``target`` for the lines of
    sight ``los_body`` (N, 3, body frame, radar → target; normalised here), referred to each
    facet's centroid (module docstring). ``method``: "device" (the ``po_amplitudes`` kernel) or
    "numpy" (the complex128 twin); ``precision`` of the device kernel."""
    los = _checks.float64_array("los_body", los_body, (None, 3), nonzero_rows=True)
    lam = float(wavelength_m)
    if not (math.isfinite(lam) and lam > 0):
        raise ClisarValueError(f"wavelength_m: expected a finite wavelength > 0, got {wavelength_m!r}")
    method = _checks.choice("method", method, ("device", "numpy"))
    geo = facet_geometry(target, face_index)
    l_hat = los / np.linalg.norm(los, axis=1, keepdims=True)
    if method == "numpy":
        return _amplitudes_numpy(geo, l_hat, lam)
    return _amplitudes_device(geo, l_hat, lam, device, precision)


def _program_variants(dev) -> list[tuple[str, dict]]:
    """(source, defines) of the physical-optics programs ``dev`` builds, for each precision."""
    return [("optics.cl", {"REAL_DOUBLE": int(double)}) for double in ((False, True) if dev.fp64 else (False,))]


def _amplitudes_device(geo: dict, l_hat, lam, device, precision) -> np.ndarray:
    import pyopencl as cl

    from .device import device_for_precision

    double = precision == "double"
    dev = device_for_precision(device, precision, "")
    real = np.float64 if double else np.float32
    n, k = l_hat.shape[0], geo["area"].size
    # per facet, relative to the centroid: v0 − r_c, e1, e2, normal, area (13 reals); the phases
    # are formed in the kernel's precision from these small vectors (no absolute positions)
    facets = np.concatenate([geo["v0"] - geo["centroid"], geo["e1"], geo["e2"], geo["normal"], geo["area"][:, None]],
                            axis=1).astype(real)
    kernel = dev.kernel("optics.cl", "po_amplitudes", {"REAL_DOUBLE": int(double)})
    ctx, queue = dev.context, dev.queue
    mf = cl.mem_flags
    fbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(facets))
    lbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(l_hat.astype(real)))
    out = np.empty((n, k), np.complex128 if double else np.complex64)
    obuf = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    kernel.set_scalar_arg_dtypes([None, None, None, real, real, np.int32, np.int32])
    kernel(queue, (k, n), None, fbuf, lbuf, obuf, real(4 * math.pi / lam), real(math.sqrt(4 * math.pi) / lam),
           np.int32(k), np.int32(n))
    cl.enqueue_copy(queue, out, obuf)
    return out.astype(np.complex128)


def physical_optics_rcs(target: Target, freqs_hz: npt.ArrayLike, directions_body: npt.ArrayLike, *,
                        method: str = "numpy", device: Any = None) -> np.ndarray:
    """RCS in m², (F, D), of ``target`` at ``freqs_hz`` (F,) seen from ``directions_body`` (D, 3):
    body-frame directions from the target towards the radar. Every facet, lit by the PO rule
    (no shadowing by other parts), is summed coherently with its centroid's phase."""
    f = _checks.float64_array("freqs_hz", freqs_hz, (None,), positive=True)
    d = _checks.float64_array("directions_body", directions_body, (None, 3), nonzero_rows=True)
    l_hat = -d / np.linalg.norm(d, axis=1, keepdims=True)  # radar → target
    geo = facet_geometry(target)
    out = np.empty((f.size, d.shape[0]))
    for i, fi in enumerate(f):
        lam = C_M_S / fi
        a = facet_amplitudes(target, None, l_hat, lam, method=method, device=device)
        phase = np.exp(-1j * (4 * math.pi / lam) * (l_hat @ geo["centroid"].T))
        out[i] = np.abs((a * phase).sum(axis=1)) ** 2
    return out
