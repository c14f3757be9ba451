"""The echo engine against the exact reference, over the regime matrix of ranges, carriers,
compensation, methods and precisions; chunking, amplitude shapes, culling and error messages."""

import numpy as np
import pytest

import clisar
from clisar.reference import echo_from_poses_reference, phase_sum_reference

C = clisar.C_M_S
BOUND = clisar.ACCURACY_BOUNDS
RANGES_M = {"LEO-300km": 3.0e5, "LEO-3000km": 3.0e6, "GEO-36000km": 3.6e7, "GEO-42000km": 4.2e7}
CARRIERS_HZ = {"1GHz": 1.0e9, "10GHz": 1.0e10, "100GHz": 1.0e11}


def rel_err(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def band(fc, m, frac_bw=0.1):
    """m uniformly spaced frequencies over a bandwidth of frac_bw · fc."""
    return fc * (1 - frac_bw / 2) + fc * frac_bw * np.arange(m) / m


def random_ranges(rng, r0, n, k, spread_m=200.0):
    """Ranges of a ±spread_m target drifting by ~1 km over the pulses."""
    return r0 + np.linspace(0, 1000.0, n)[:, None] + rng.uniform(-spread_m, spread_m, (n, k))


def random_rotations(rng, n, max_angle=0.3):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    out = np.empty((n, 3, 3))
    kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    for i, th in enumerate(np.linspace(-max_angle, max_angle, n)):
        out[i] = np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx
    return out


def variants(device, nofp64_device):
    """(label, device, precision) for every way the engine can run here."""
    out = [("single", device, "single"), ("single-nofp64", nofp64_device, "single")]
    if device.fp64:
        out.append(("double", device, "double"))
    return out


# ---------------------------------------------------------------------------- accuracy matrix
@pytest.mark.parametrize("compensated", [True, False], ids=["compensated", "uncompensated"])
@pytest.mark.parametrize("fc", CARRIERS_HZ.values(), ids=CARRIERS_HZ.keys())
@pytest.mark.parametrize("r0", RANGES_M.values(), ids=RANGES_M.keys())
def test_phase_sum_regime_matrix(device, nofp64_device, r0, fc, compensated):
    rng = np.random.default_rng(int(r0 / 1e5) + int(fc / 1e8) + compensated)
    n, k, m = 7, 33, 24
    ranges = random_ranges(rng, r0, n, k)
    amps = rng.normal(size=k) + 1j * rng.normal(size=k)
    freqs = band(fc, m)
    ref = r0 + np.linspace(0, 1000.0, n) + rng.uniform(-5, 5, n) if compensated else None
    exact = phase_sum_reference(ranges, amps, freqs, ref)
    for label, dev, precision in variants(device, nofp64_device):
        for method in ("direct", "recurrence", "nufft", "auto"):
            got = clisar.phase_sum(ranges, amps, freqs, ref_range_m=ref, precision=precision, method=method, device=dev)
            assert got.dtype == (np.complex64 if precision == "single" else np.complex128)
            assert got.shape == (m, n)
            err = rel_err(got, exact)
            assert err <= BOUND[precision], f"{label} {method}: relative error {err:.3g}"


@pytest.mark.parametrize("compensate", [True, False], ids=["compensated", "uncompensated"])
@pytest.mark.parametrize("fc", CARRIERS_HZ.values(), ids=CARRIERS_HZ.keys())
@pytest.mark.parametrize("r0", RANGES_M.values(), ids=RANGES_M.keys())
def test_echo_from_poses_regime_matrix(device, nofp64_device, r0, fc, compensate):
    rng = np.random.default_rng(7 + int(r0 / 1e5) + int(fc / 1e8) + compensate)
    n, k, m = 6, 29, 24
    offsets = rng.uniform(-200, 200, (k, 3))
    amps = rng.uniform(0.1, 1.0, k)
    freqs = band(fc, m)
    los = r0 * np.array([0.3, 0.9, np.sqrt(1 - 0.9)]) + np.linspace(0, 7000.0, n)[:, None] * np.array([1.0, 0.2, -0.1])
    rots = random_rotations(rng, n)
    exact = echo_from_poses_reference(offsets, amps, freqs, los, rots, compensate=compensate)
    for label, dev, precision in variants(device, nofp64_device):
        for method in ("direct", "recurrence", "nufft", "auto"):
            got = clisar.echo_from_poses(offsets, amps, freqs, los, rots, compensate=compensate,
                                         precision=precision, method=method, device=dev)
            err = rel_err(got, exact)
            assert err <= BOUND[precision], f"{label} {method}: relative error {err:.3g}"


def _rational_echo(ranges, amps, freqs):
    """The echo from exact rational arithmetic: every float is an exact fraction, so the number
    of cycles 2·f·R/c is formed without rounding and only its fractional part (in [0, 1)) meets
    float64 — an independent route to the exact value, unlike the double-double reference."""
    import math
    from fractions import Fraction

    c = Fraction(299792458)
    n, k = ranges.shape
    out = np.zeros((freqs.size, n), np.complex128)
    for i in range(n):
        for j in range(k):
            a = amps[i, j] if amps.ndim == 2 else amps[j]
            for m, f in enumerate(freqs):
                cyc = 2 * Fraction(float(f)) * Fraction(float(ranges[i, j])) / c
                ph = 2 * math.pi * float(cyc - math.floor(cyc))
                out[m, i] += a * complex(math.cos(ph), -math.sin(ph))
    return out


def test_numpy_method_and_device_match_exact_rational_values(device, nofp64_device):
    """GEO ranges at 100 GHz (≈ 2.4e10 cycles): the "numpy" method (the double-double reference)
    and the device methods against values computed in exact rational arithmetic."""
    rng = np.random.default_rng(3)
    ranges = random_ranges(rng, 3.6e7, 3, 5)
    amps = rng.normal(size=5)
    freqs = band(1e11, 4)
    expected = _rational_echo(ranges, amps, freqs)
    got = clisar.phase_sum(ranges, amps, freqs, method="numpy", precision="double")
    # the cycle count's fraction is exact in both; what remains is float64 cos/sin and the sum
    assert np.abs(got - expected).max() <= 1e-14 * np.abs(amps).sum()
    for label, dev, precision in variants(device, nofp64_device):
        for method in ("direct", "recurrence"):
            out = clisar.phase_sum(ranges, amps, freqs, method=method, precision=precision, device=dev)
            assert rel_err(out, expected) <= BOUND[precision], f"{label} {method}"


@pytest.mark.parametrize("n,k,m", [(1, 1, 1), (2, 1, 7), (5, 1, 16), (3, 2, 9), (8, 64, 33), (4, 17, 100)])
def test_odd_and_even_sizes(device, nofp64_device, n, k, m):
    rng = np.random.default_rng(n * 100 + k * 10 + m)
    ranges = random_ranges(rng, 1.0e6, n, k, spread_m=20)
    amps = rng.normal(size=(n, k))
    freqs = band(1e10, m)
    exact = phase_sum_reference(ranges, amps, freqs)
    for label, dev, precision in variants(device, nofp64_device):
        for method in ("auto", "direct", "recurrence"):
            got = clisar.phase_sum(ranges, amps, freqs, precision=precision, method=method, device=dev)
            assert rel_err(got, exact) <= BOUND[precision], f"{label} {method}"


def test_million_scatterers_stay_within_the_single_bound(device):
    """K = 1e6: per-chunk accumulation keeps float32 summation error far below 1e-5."""
    rng = np.random.default_rng(11)
    k = 1_000_000
    offsets = rng.uniform(-7.5, 7.5, (k, 3))
    amps = rng.uniform(0.5, 1.0, k)
    freqs = band(1e10, 16)
    los = np.tile([0.0, 8.0e5, 0.0], (2, 1))
    rots = random_rotations(rng, 2, 0.01)
    exact = echo_from_poses_reference(offsets, amps, freqs, los, rots)
    got = clisar.echo_from_poses(offsets, amps, freqs, los, rots, device=device)
    assert rel_err(got, exact) <= BOUND["single"]


# ---------------------------------------------------------------------------- methods
def test_nonuniform_frequencies_use_direct(device):
    rng = np.random.default_rng(5)
    ranges = random_ranges(rng, 3.0e6, 4, 20)
    amps = rng.normal(size=20)
    freqs = np.sort(rng.uniform(9e9, 11e9, 32))  # frequency-agile radar
    exact = phase_sum_reference(ranges, amps, freqs)
    assert rel_err(clisar.phase_sum(ranges, amps, freqs, device=device), exact) <= BOUND["single"]
    with pytest.raises(clisar.ClisarValueError, match="method: 'recurrence' needs uniformly spaced freqs_hz"):
        clisar.phase_sum(ranges, amps, freqs, method="recurrence", device=device)


def test_point_target_lands_on_its_range_bin(device):
    """Sign convention: after an inverse DFT over frequency, a scatterer dR = 5 cells beyond the
    reference peaks at range bin +5 (exp(-j 4 pi f dR / c) is a delay)."""
    m, bw = 64, 1.0e9
    cell = C / (2 * bw)
    freqs = 1e10 + bw * np.arange(m) / m
    ranges = np.array([[1.0e6 + 5 * cell]])
    s = clisar.phase_sum(ranges, np.ones(1), freqs, ref_range_m=np.array([1.0e6]), device=device)
    profile = np.abs(np.fft.ifft(s[:, 0]))
    assert int(np.argmax(profile)) == 5
    assert profile[5] == pytest.approx(1.0, rel=1e-5)


# ---------------------------------------------------------------------------- chunking
@pytest.mark.parametrize("method", ["direct", "recurrence"])
def test_chunking_does_not_change_the_result(device, nofp64_device, method):
    rng = np.random.default_rng(9)
    n, k, m = 13, 2500, 40  # K above one work-item chunk (1024)
    ranges = random_ranges(rng, 4.0e7, n, k, spread_m=50)
    amps = rng.normal(size=(n, k)) + 1j * rng.normal(size=(n, k))
    freqs = band(3e10, m)
    exact = phase_sum_reference(ranges, amps, freqs)
    for label, dev, precision in variants(device, nofp64_device):
        whole = clisar.phase_sum(ranges, amps, freqs, precision=precision, method=method, device=dev)
        tiny = clisar.phase_sum(ranges, amps, freqs, precision=precision, method=method, device=dev,
                                memory_limit_bytes=60_000)  # forces many pulse and scatterer slabs
        assert rel_err(whole, exact) <= BOUND[precision], label
        assert rel_err(tiny, exact) <= BOUND[precision], label


def test_chunked_poses_with_culling(device, nofp64_device):
    rng = np.random.default_rng(12)
    n, k, m = 11, 700, 20
    offsets = rng.uniform(-5, 5, (k, 3))
    normals = rng.normal(size=(k, 3))
    amps = rng.uniform(0.2, 1, k)
    freqs = band(1e10, m)
    los = np.tile([1.0e3, 7.0e5, 2.0e3], (n, 1))
    rots = random_rotations(rng, n, 1.0)
    exact = echo_from_poses_reference(offsets, amps, freqs, los, rots, normals=normals)
    for label, dev, precision in variants(device, nofp64_device):
        got = clisar.echo_from_poses(offsets, amps, freqs, los, rots, normals=normals, precision=precision,
                                     device=dev, memory_limit_bytes=20_000)
        assert rel_err(got, exact) <= BOUND[precision], label


def test_memory_limit_too_small_is_an_error(device):
    with pytest.raises(clisar.ClisarValueError, match="memory_limit_bytes: 10 bytes cannot hold"):
        clisar.phase_sum(np.full((2, 3), 1e6), np.ones(3), band(1e10, 8), device=device, memory_limit_bytes=10)


# ---------------------------------------------------------------------------- amplitudes
@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int64, np.complex64, np.complex128])
@pytest.mark.parametrize("per_pulse", [False, True], ids=["shared", "per-pulse"])
def test_amplitude_shapes_and_dtypes(device, dtype, per_pulse):
    rng = np.random.default_rng(2)
    n, k, m = 5, 9, 16
    ranges = random_ranges(rng, 2.0e6, n, k, spread_m=10)
    shape = (n, k) if per_pulse else (k,)
    amps = (rng.normal(size=shape) * 3).astype(np.float64)
    if np.issubdtype(dtype, np.complexfloating):
        amps = amps + 1j * rng.normal(size=shape)
    amps = amps.astype(dtype)
    exact = phase_sum_reference(ranges, amps.astype(np.complex128), band(1e10, m))
    got = clisar.phase_sum(ranges, amps, band(1e10, m), device=device)
    assert rel_err(got, exact) <= BOUND["single"]


def test_zero_pulses_and_scatterers_cost_nothing_and_give_exact_zeros(device):
    rng = np.random.default_rng(4)
    n, k, m = 6, 8, 16
    ranges = random_ranges(rng, 2.0e6, n, k, spread_m=10)
    amps = rng.normal(size=(n, k))
    amps[[1, 4]] = 0.0  # dropped pulses
    amps[:, 3] = 0.0  # a scatterer never seen
    got = clisar.phase_sum(ranges, amps, band(1e10, m), device=device)
    assert np.all(got[:, [1, 4]] == 0)
    assert rel_err(got, phase_sum_reference(ranges, amps, band(1e10, m))) <= BOUND["single"]
    assert np.all(clisar.phase_sum(ranges, np.zeros(k), band(1e10, m), device=device) == 0)


def test_pulse_mask_skips_pulses(device):
    rng = np.random.default_rng(6)
    n, k, m = 10, 12, 16
    ranges = random_ranges(rng, 2.0e6, n, k, spread_m=10)
    amps = rng.normal(size=k)
    keep = rng.random(n) < 0.4
    keep[0] = True
    full = clisar.phase_sum(ranges, amps, band(1e10, m), device=device)
    sparse = clisar.phase_sum(ranges, amps, band(1e10, m), pulse_mask=keep, device=device)
    assert np.all(sparse[:, ~keep] == 0)
    np.testing.assert_allclose(sparse[:, keep], full[:, keep], rtol=0, atol=1e-5 * np.abs(full).max())
    numpy = clisar.phase_sum(ranges, amps, band(1e10, m), pulse_mask=keep, method="numpy")
    assert np.all(numpy[:, ~keep] == 0)


# ---------------------------------------------------------------------------- culling
def test_backface_culling_hand_computed(device, nofp64_device):
    """Two scatterers at the same place, one facing the radar and one facing away: the echo is
    that of the first alone. The radar sits at -y of the target (los along +y)."""
    offsets = np.array([[1.0, -2.0, 0.5], [1.0, -2.0, 0.5], [3.0, 1.0, 0.0]])
    normals = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # towards, away, sideways
    amps = np.array([1.0, 5.0, 7.0])
    freqs = band(1e10, 16)
    los = np.array([[0.0, 5.0e5, 0.0], [0.0, 5.0e5, 0.0]])
    rots = np.stack([np.eye(3), np.diag([-1.0, -1.0, 1.0])])  # pulse 1: body turned by 180° about z
    # pulse 0: only scatterer 0 faces the radar; pulse 1 (turned): only scatterer 1 does;
    # scatterer 2's normal (±x) is perpendicular to the line of sight up to its tiny offset angle
    sideways_visible = [float(np.dot(rots[i] @ normals[2], los[i] + rots[i] @ offsets[2]) < 0) for i in range(2)]
    expect_amps = np.array([[1.0, 0.0, 7.0 * sideways_visible[0]], [0.0, 5.0, 7.0 * sideways_visible[1]]])
    exact = echo_from_poses_reference(offsets, expect_amps, freqs, los, rots)  # no culling: amplitudes say who counts
    for label, dev, precision in variants(device, nofp64_device):
        for method in ("direct", "recurrence", "nufft"):
            got = clisar.echo_from_poses(offsets, amps, freqs, los, rots, normals=normals, precision=precision,
                                         method=method, device=dev)
            assert rel_err(got, exact) <= BOUND[precision], f"{label} {method}"


def test_specular_lobe_matches_host_gain(device, nofp64_device):
    rng = np.random.default_rng(8)
    n, k, m = 5, 40, 16
    offsets = rng.uniform(-3, 3, (k, 3))
    normals = rng.normal(size=(k, 3))
    amps = rng.uniform(0.2, 1, k)
    freqs = band(1e10, m)
    los = np.tile([0.0, 6.0e5, 0.0], (n, 1))
    rots = random_rotations(rng, n, 0.8)
    gain = clisar.echo.specular_gain(offsets, normals, los, rots, 4.0)
    exact = echo_from_poses_reference(offsets, amps * gain, freqs, los, rots)
    for label, dev, precision in variants(device, nofp64_device):
        for method in ("direct", "recurrence", "nufft"):
            got = clisar.echo_from_poses(offsets, amps, freqs, los, rots, normals=normals, specular_exponent=4.0,
                                         precision=precision, method=method, device=dev)
            assert rel_err(got, exact) <= BOUND[precision], f"{label} {method}"
    # a lobe narrower than the aspect change makes pulses differ in power
    assert np.ptp(np.abs(gain).sum(axis=1)) > 0


# ---------------------------------------------------------------------------- bad input
GOOD = dict(ranges_m=np.full((2, 3), 1e6), amplitudes=np.ones(3), freqs_hz=np.array([1e10, 1.1e10]))


@pytest.mark.parametrize(
    "change,error,match",
    [
        (dict(ranges_m=np.full((2, 3), 1e6, np.float32)), clisar.ClisarTypeError, "ranges_m: expected a float64 array, got dtype float32"),
        (dict(ranges_m=np.full(3, 1e6)), clisar.ClisarValueError, r"ranges_m: expected shape \(any, any\), got shape \(3,\)"),
        (dict(ranges_m=np.zeros((0, 3))), clisar.ClisarValueError, "ranges_m: expected a non-empty array"),
        (dict(ranges_m=np.array([[1e6, np.nan, 1e6], [1e6, 1e6, 1e6]])), clisar.ClisarValueError, r"ranges_m: expected finite values, got nan at index \(0, 1\)"),
        (dict(amplitudes=np.ones(4)), clisar.ClisarValueError, r"amplitudes: expected shape \(3,\) or \(2, 3\)"),
        (dict(amplitudes=np.ones((3, 2))), clisar.ClisarValueError, r"amplitudes: expected shape \(3,\) or \(2, 3\)"),
        (dict(amplitudes=np.array(["a", "b", "c"])), clisar.ClisarTypeError, "amplitudes: expected a real or complex numeric array"),
        (dict(amplitudes=np.array([1, np.inf, 1])), clisar.ClisarValueError, "amplitudes: expected finite values, got inf"),
        (dict(freqs_hz=np.array([1e10, -1.0])), clisar.ClisarValueError, r"freqs_hz: expected values > 0, got -1.0"),
        (dict(freqs_hz=np.array([], float)), clisar.ClisarValueError, "freqs_hz: expected a non-empty array"),
        (dict(freqs_hz=np.array([1e10, 2e10], np.float32)), clisar.ClisarTypeError, "freqs_hz: expected a float64 array"),
        (dict(ref_range_m=np.ones(3)), clisar.ClisarValueError, r"ref_range_m: expected shape \(2,\)"),
        (dict(precision="half"), clisar.ClisarValueError, "precision: expected one of 'single', 'double', got 'half'"),
        (dict(method="fast"), clisar.ClisarValueError, "method: expected one of 'auto', 'direct', 'recurrence', 'nufft', 'numpy', got 'fast'"),
        (dict(pulse_mask=np.ones(3, bool)), clisar.ClisarValueError, r"pulse_mask: expected a boolean array of shape \(2,\)"),
    ],
)
def test_phase_sum_errors(device, change, error, match):
    args = {**GOOD, **change}
    with pytest.raises(error, match=match):
        clisar.phase_sum(args.pop("ranges_m"), args.pop("amplitudes"), args.pop("freqs_hz"), device=device, **args)


POSE = dict(offsets_m=np.zeros((3, 3)), amplitudes=np.ones(3), freqs_hz=np.array([1e10]),
            los_m=np.tile([0.0, 1e6, 0.0], (2, 1)), rotations=np.stack([np.eye(3)] * 2))


@pytest.mark.parametrize(
    "change,match",
    [
        (dict(offsets_m=np.zeros((3, 2))), r"offsets_m: expected shape \(any, 3\)"),
        (dict(los_m=np.zeros((2, 3))), "los_m: row 0 is the zero vector"),
        (dict(rotations=np.stack([np.eye(3)] * 3)), r"rotations: expected shape \(2, 3, 3\)"),
        (dict(rotations=np.stack([np.eye(3), 2 * np.eye(3)])), r"rotations: expected orthonormal matrices, but rotations\[1\]"),
        (dict(normals=np.zeros((3, 3))), "normals: row 0 is the zero vector"),
        (dict(normals=np.ones((2, 3))), r"normals: expected shape \(3, 3\)"),
        (dict(specular_exponent=2.0), "specular_exponent: the specular lobe needs per-scatterer normals"),
        (dict(normals=np.ones((3, 3)), specular_exponent=-1.0), "specular_exponent: expected a finite number >= 0"),
        (dict(compensate="yes"), "compensate: expected True or False"),
    ],
)
def test_echo_from_poses_errors(device, change, match):
    args = {**POSE, **change}
    with pytest.raises(clisar.ClisarValueError, match=match):
        clisar.echo_from_poses(args.pop("offsets_m"), args.pop("amplitudes"), args.pop("freqs_hz"),
                               args.pop("los_m"), args.pop("rotations"), device=device, **args)


def test_double_without_fp64_is_refused(nofp64_device):
    with pytest.raises(clisar.PrecisionError, match="precision: 'double' needs cl_khr_fp64, which .* lacks"):
        clisar.echo_from_poses(**POSE, precision="double", device=nofp64_device)


def test_unreachable_precision_is_refused(device):
    """A 'target' spanning 20 km at 100 GHz in one pulse: rounding alone would exceed the bound."""
    ranges = np.array([[1.0e6, 1.02e6]])
    with pytest.raises(clisar.PrecisionError, match="the double bound cannot be met: range differences within a pulse reach"):
        clisar.phase_sum(ranges, np.ones(2), np.array([1e11]), precision="double", device=device)


# ---------------------------------------------------------------------------- large cases
@pytest.mark.large
def test_large_million_scatterers_512_square(device):
    """K = 1e6, M = N = 512 runs (chunked) and meets the single bound on spot-checked pulses."""
    import time

    rng = np.random.default_rng(1)
    k, n, m = 1_000_000, 512, 512
    offsets = rng.uniform(-7.5, 7.5, (k, 3))
    amps = rng.uniform(0.5, 1.0, k)
    freqs = band(1e10, m)
    los = np.tile([0.0, 8.0e5, 0.0], (n, 1))
    rots = random_rotations(rng, n, 0.02)
    t0 = time.perf_counter()
    got = clisar.echo_from_poses(offsets, amps, freqs, los, rots, device=device)
    elapsed = time.perf_counter() - t0
    pulses = np.array([0, 255, 511])
    exact = echo_from_poses_reference(offsets, amps, freqs, los, rots, pulses=pulses)
    err = rel_err(got[:, pulses], exact)
    print(f"K=1e6 M=N=512 on {device.info.name}: {elapsed:.1f} s ({k * n * m / elapsed:.3g} terms/s), error {err:.2g}")
    assert err <= BOUND["single"]
