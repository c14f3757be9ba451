"""The NUFFT echo path: error against the requested eps, against the exact reference."""

import numpy as np
import pytest

import clisar
from clisar.reference import echo_from_poses_reference, phase_sum_reference

from test_echo import band, random_ranges, random_rotations, rel_err

EPS_DOUBLE = [1e-3, 1e-5, 1e-7, 1e-9]
EPS_SINGLE = [1e-3, 1e-4, 1e-5, 1e-6]
FACTOR = 3.0  # error <= FACTOR · eps


@pytest.fixture(scope="module")
def poses_case():
    rng = np.random.default_rng(21)
    n, k, m = 6, 400, 48
    offsets = rng.uniform(-7.5, 7.5, (k, 3))
    amps = rng.uniform(0.2, 1.0, k) * np.exp(2j * np.pi * rng.random(k))
    freqs = band(1e10, m)
    los = np.tile([2.0e3, 9.0e5, 1.0e3], (n, 1)) + np.linspace(0, 5e3, n)[:, None]
    rots = random_rotations(rng, n, 0.3)
    return offsets, amps, freqs, los, rots


@pytest.mark.parametrize("eps", EPS_DOUBLE)
def test_double_error_follows_eps(fp64_device, poses_case, eps):
    offsets, amps, freqs, los, rots = poses_case
    exact = echo_from_poses_reference(offsets, amps, freqs, los, rots)
    got = clisar.echo_from_poses(offsets, amps, freqs, los, rots, method="nufft", eps=eps, precision="double", device=fp64_device)
    err = rel_err(got, exact)
    assert err <= FACTOR * eps
    assert err >= 1e-3 * eps  # the knob really trades accuracy: not secretly the direct sum


@pytest.mark.parametrize("eps", EPS_SINGLE)
def test_single_error_follows_eps(device, nofp64_device, poses_case, eps):
    offsets, amps, freqs, los, rots = poses_case
    exact = echo_from_poses_reference(offsets, amps, freqs, los, rots)
    for dev in (device, nofp64_device):
        got = clisar.echo_from_poses(offsets, amps, freqs, los, rots, method="nufft", eps=eps, device=dev)
        assert got.dtype == np.complex64
        assert rel_err(got, exact) <= FACTOR * eps


@pytest.mark.parametrize("m", [1, 2, 17, 64, 99])
@pytest.mark.parametrize("k", [1, 10, 10_000])
def test_sizes_against_the_exact_reference(device, m, k):
    """Odd, even and degenerate sizes at GEO and 100 GHz, single precision at eps 1e-6: within
    the documented 3·eps of the exact (double-double) echo."""
    rng = np.random.default_rng(m * 7 + k)
    n = 5
    ranges = random_ranges(rng, 3.6e7, n, k, spread_m=100)
    amps = rng.normal(size=k)
    freqs = band(1e11, m)
    exact = phase_sum_reference(ranges, amps, freqs)
    got = clisar.phase_sum(ranges, amps, freqs, method="nufft", eps=1e-6, device=device)
    assert rel_err(got, exact) <= FACTOR * 1e-6


@pytest.mark.parametrize("compensated", [True, False], ids=["compensated", "uncompensated"])
def test_compensation_geo_100ghz(device, nofp64_device, compensated):
    rng = np.random.default_rng(3)
    n, k, m = 4, 300, 40
    ranges = random_ranges(rng, 4.2e7, n, k)
    amps = rng.normal(size=(n, k))
    freqs = band(1e11, m)
    ref = ranges.mean(axis=1) if compensated else None
    exact = phase_sum_reference(ranges, amps, freqs, ref)
    for dev in (device, nofp64_device):
        got = clisar.phase_sum(ranges, amps, freqs, ref_range_m=ref, method="nufft", eps=1e-6, device=dev)
        assert rel_err(got, exact) <= FACTOR * 1e-6
    if device.fp64:
        got = clisar.phase_sum(ranges, amps, freqs, ref_range_m=ref, method="nufft", eps=1e-9, precision="double", device=device)
        assert rel_err(got, exact) <= FACTOR * 1e-9


def test_chunk_boundaries_and_culling(device, poses_case):
    offsets, amps, freqs, los, rots = poses_case
    normals = np.random.default_rng(2).normal(size=offsets.shape)
    exact = echo_from_poses_reference(offsets, amps, freqs, los, rots, normals=normals)
    whole = clisar.echo_from_poses(offsets, amps, freqs, los, rots, normals=normals, method="nufft", device=device)
    tiny = clisar.echo_from_poses(offsets, amps, freqs, los, rots, normals=normals, method="nufft", device=device,
                                  memory_limit_bytes=40_000)
    assert rel_err(whole, exact) <= FACTOR * 1e-6
    assert rel_err(tiny, exact) <= FACTOR * 1e-6


def test_unattainable_and_bad_eps(device):
    args = (np.full((2, 3), 1e6), np.ones(3), band(1e10, 8))
    with pytest.raises(clisar.PrecisionError, match="eps: 1.0e-08 is below what single precision reaches with the NUFFT"):
        clisar.phase_sum(*args, method="nufft", eps=1e-8, device=device)
    with pytest.raises(clisar.ClisarValueError, match=r"eps: expected a relative error in \(0, 1\), got 0"):
        clisar.phase_sum(*args, method="nufft", eps=0, device=device)
    if device.fp64:
        with pytest.raises(clisar.PrecisionError, match="eps: 1.0e-13 is below what double precision reaches"):
            clisar.phase_sum(*args, method="nufft", eps=1e-13, precision="double", device=device)


def test_nonuniform_frequencies_are_refused(device):
    freqs = np.array([1e10, 1.01e10, 1.03e10, 1.04e10])
    with pytest.raises(clisar.ClisarValueError, match="method: 'nufft' needs uniformly spaced freqs_hz"):
        clisar.phase_sum(np.array([[1e6, 1e6 + 3.0], [1e6, 1e6 - 2.0]]), np.ones(2), freqs, method="nufft", device=device)


@pytest.mark.parametrize("precision", ["single", "double"])
def test_local_memory_spreading_matches(device, poses_case, monkeypatch, precision):
    """The GPU form (a work-group grid in local memory, atomic adds) gives the same echo; forced
    here so that it is tested on every device, the CPU included."""
    if precision == "double" and not device.fp64:
        pytest.skip("no fp64")
    import clisar.echo as echo

    offsets, amps, freqs, los, rots = poses_case
    normals = np.random.default_rng(5).normal(size=offsets.shape)
    exact = echo_from_poses_reference(offsets, amps, freqs, los, rots, normals=normals)
    monkeypatch.setattr(echo, "_NUFFT_SPREAD", "local")
    monkeypatch.setattr(echo, "_NUFFT_LOCAL_GROUP", 8)
    eps = 1e-6 if precision == "single" else 1e-9
    got = clisar.echo_from_poses(offsets, amps, freqs, los, rots, normals=normals, method="nufft", eps=eps,
                                 precision=precision, device=device, memory_limit_bytes=60_000)
    assert rel_err(got, exact) <= FACTOR * eps
