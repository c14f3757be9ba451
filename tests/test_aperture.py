"""Sparse-aperture masks: exact fractions, requested structure, seeding and errors."""

import numpy as np
import pytest

import clisar
from clisar import aperture
from clisar.aperture import (
    as_mask,
    beam_switching_mask,
    frequency_dropout_mask,
    gap_mask,
    observed_pulses,
    pulse_dropout_mask,
    pulse_mask,
)


def _runs(v):
    """(start, length) of every run of True in a 1-D bool vector."""
    d = np.diff(np.concatenate([[0], v.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return list(zip(starts.tolist(), (ends - starts).tolist()))


def _same_rows(mask):
    return bool((mask == mask[:1]).all())


@pytest.mark.parametrize("n", [100, 128, 250])
@pytest.mark.parametrize("f", [0.6, 0.7, 0.8])
def test_pulse_dropout_exact_fraction(n, f):
    mask = pulse_dropout_mask((16, n), f, seed=3)
    assert mask.shape == (16, n) and mask.dtype == np.bool_ and mask.flags.c_contiguous
    assert _same_rows(mask)
    missing = n - mask[0].sum()
    assert missing == int(np.floor(f * n + 0.5))
    if (f * n) % 1 == 0 or abs(f * n - round(f * n)) < 1e-9:
        assert missing / n == pytest.approx(f, abs=1e-12)


def test_pulse_dropout_seeding_and_uniformity():
    a = pulse_dropout_mask((4, 64), 0.7, seed=11)
    assert np.array_equal(a, pulse_dropout_mask((4, 64), 0.7, seed=11))
    assert not np.array_equal(a, pulse_dropout_mask((4, 64), 0.7, seed=12))
    assert np.array_equal(a, pulse_dropout_mask((4, 64), 0.7, seed=np.random.default_rng(11)))
    # every pulse is equally likely to be missing: hypergeometric marginal p = k/N per pulse
    trials, n, k = 4000, 40, 28
    miss = np.zeros(n)
    rng = np.random.default_rng(5)
    for _ in range(trials):
        miss += ~pulse_dropout_mask((1, n), k / n, seed=rng)[0]
    p = k / n
    sd = np.sqrt(trials * p * (1 - p))
    assert np.abs(miss - trials * p).max() < 5 * sd
    assert miss.sum() == trials * k


def test_zero_fraction_keeps_everything():
    assert pulse_dropout_mask((3, 7), 0.0, seed=1).all()
    assert frequency_dropout_mask((3, 7), 0.0, seed=1).all()
    assert gap_mask((3, 7), 0, 5).all()


@pytest.mark.parametrize("f", [0.25, 0.5, 0.75])
def test_frequency_dropout_rows(f):
    mask = frequency_dropout_mask((64, 10), f, seed=2)
    rows = mask[:, 0]
    assert (mask == rows[:, None]).all()  # each row fully observed or fully missing
    assert 64 - rows.sum() == round(f * 64)
    assert mask.all(axis=0).sum() == 0 and mask.any(axis=0).all()  # every pulse still observed


@pytest.mark.parametrize("n, g, length", [(128, 3, 10), (100, 5, 1), (64, 1, 63), (50, 7, 6)])
def test_gap_mask_structure(n, g, length):
    for seed in range(20):
        mask = gap_mask((8, n), g, length, seed=seed)
        assert _same_rows(mask)
        gaps = _runs(~mask[0])
        assert len(gaps) == g
        assert all(lg == length for _, lg in gaps)
        assert (~mask[0]).sum() == g * length


def test_gap_mask_placement_reaches_both_ends_and_tight_fit_is_unique():
    starts = [_runs(~gap_mask((1, 30), 2, 5, seed=s)[0]) for s in range(300)]
    assert any(r[0][0] == 0 for r in starts)  # a gap may start the aperture
    assert any(r[-1][0] + 5 == 30 for r in starts)  # ... or end it
    assert len({tuple(r) for r in starts}) > 50  # placements vary with the seed
    # n = g·L + g − 1: only the alternating pattern fits
    tight = gap_mask((1, 3 * 4 + 2), 3, 4, seed=9)[0]
    assert np.array_equal(tight, np.array([0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0], bool))


def test_beam_switching_without_jitter_is_exactly_periodic():
    mask = beam_switching_mask((5, 97), 6, 4, phase=3)
    n = np.arange(97)
    assert np.array_equal(mask[0], ((n - 3) % 10) < 6)
    assert _same_rows(mask)


@pytest.mark.parametrize("on, off, jitter", [(8, 8, 3), (5, 3, 1), (1, 5, 2)])
def test_beam_switching_with_jitter(on, off, jitter):
    n, period = 400, on + off
    seen = set()
    for seed in range(10):
        v = beam_switching_mask((2, n), on, off, jitter=jitter, seed=seed)[0]
        runs = _runs(v)
        interior = [r for r in runs if r[0] > 0 and r[0] + r[1] < n]
        assert interior and all(length == on for _, length in interior)
        for s, _ in interior:
            k = round(s / period)
            assert abs(s - k * period) <= jitter  # within jitter of its nominal start
            seen.add(s - k * period)
        gaps = [b[0] - (a[0] + a[1]) for a, b in zip(runs, runs[1:])]
        assert min(gaps) >= off - 2 * jitter
    assert seen == set(range(-jitter, jitter + 1))  # every offset of the jitter range occurs
    a = beam_switching_mask((2, n), on, off, jitter=jitter, seed=4)
    assert np.array_equal(a, beam_switching_mask((2, n), on, off, jitter=jitter, seed=4))


def test_as_mask_pulse_mask_and_observed_pulses():
    v = np.array([1, 0, 1, 1, 0], np.int64)
    mask = as_mask(v, (3, 5))
    assert mask.shape == (3, 5) and mask.dtype == np.bool_ and np.array_equal(mask[2], v.astype(bool))
    full = as_mask(np.eye(4, 5, dtype=bool), (4, 5))
    assert np.array_equal(pulse_mask(full), [True, True, True, True, False])
    combined = pulse_dropout_mask((6, 20), 0.5, seed=1) & frequency_dropout_mask((6, 20), 0.5, seed=2)
    assert np.array_equal(observed_pulses(combined), np.flatnonzero(pulse_dropout_mask((6, 20), 0.5, seed=1)[0]))
    assert observed_pulses(combined).dtype == np.int64
    rows_only = frequency_dropout_mask((6, 20), 0.5, seed=2)
    assert pulse_mask(rows_only).all()  # row dropout never removes a whole pulse


def test_errors_name_the_argument():
    with pytest.raises(clisar.ClisarValueError, match=r"missing_fraction: expected a fraction in \[0, 1\), got 1.0"):
        pulse_dropout_mask((4, 10), 1.0)
    with pytest.raises(clisar.ClisarValueError, match=r"missing_fraction: expected a fraction in \[0, 1\), got -0.1"):
        pulse_dropout_mask((4, 10), -0.1)
    with pytest.raises(clisar.ClisarValueError, match=r"missing_fraction: expected a fraction in \[0, 1\), got nan"):
        frequency_dropout_mask((4, 10), float("nan"))
    with pytest.raises(clisar.ClisarTypeError, match=r"missing_fraction: expected a real number in \[0, 1\), got '0.5'"):
        pulse_dropout_mask((4, 10), "0.5")
    with pytest.raises(clisar.ClisarValueError, match=r"missing_fraction: 0.97 of 10 pulses drops all of them .*at least one observed pulse"):
        pulse_dropout_mask((4, 10), 0.97)
    with pytest.raises(clisar.ClisarValueError, match=r"missing_fraction: 0.9 of 4 frequencies drops all of them"):
        frequency_dropout_mask((4, 10), 0.9)
    with pytest.raises(clisar.ClisarValueError, match=r"shape: expected \(M, N\) = \(frequencies, pulses\), got 10"):
        pulse_dropout_mask(10, 0.5)
    with pytest.raises(clisar.ClisarValueError, match=r"shape\[1\] \(N pulses\): expected an integer >= 1, got 0"):
        pulse_dropout_mask((4, 0), 0.5)
    with pytest.raises(clisar.ClisarTypeError, match=r"shape\[0\] \(M frequencies\): expected an integer >= 1, got 2.5"):
        gap_mask((2.5, 4), 1, 1)
    with pytest.raises(clisar.ClisarValueError, match=r"seed: expected None, an integer >= 0 or a numpy Generator, got -1"):
        pulse_dropout_mask((4, 10), 0.5, seed=-1)
    with pytest.raises(clisar.ClisarValueError, match=r"n_gaps, gap_length: 3 gaps of 4 pulses need 14 pulses .* but N = 13"):
        gap_mask((1, 13), 3, 4)
    with pytest.raises(clisar.ClisarValueError, match=r"n_gaps, gap_length: 1 gaps of 10 pulses need 11 pulses"):
        gap_mask((1, 10), 1, 10)
    with pytest.raises(clisar.ClisarValueError, match=r"gap_length: expected an integer >= 1, got 0"):
        gap_mask((1, 10), 1, 0)
    with pytest.raises(clisar.ClisarTypeError, match=r"n_gaps: expected an integer >= 0, got True"):
        gap_mask((1, 10), True, 2)
    with pytest.raises(clisar.ClisarValueError, match=r"jitter: expected 2·jitter < dwell_off = 4 so that dwells never merge, got jitter = 2"):
        beam_switching_mask((1, 50), 4, 4, jitter=2)
    with pytest.raises(clisar.ClisarValueError, match=r"phase: expected 0 <= phase < dwell_on \+ dwell_off = 8, got 8"):
        beam_switching_mask((1, 50), 4, 4, phase=8)
    with pytest.raises(clisar.ClisarValueError, match=r"dwell_on, dwell_off, phase: no dwell falls inside the N = 3 pulses"):
        beam_switching_mask((1, 3), 2, 10, phase=5)
    with pytest.raises(clisar.ClisarValueError, match=r"dwell_off: expected an integer >= 1, got 0"):
        beam_switching_mask((1, 50), 4, 0)
    with pytest.raises(clisar.ClisarValueError, match=r"mask: expected shape \(M, N\) = \(4, 10\) or \(N,\) = \(10,\) to match the echo, got \(4, 9\)"):
        as_mask(np.ones((4, 9), bool), (4, 10))
    with pytest.raises(clisar.ClisarValueError, match=r"mask: no sample is observed"):
        as_mask(np.zeros(10, bool), (4, 10))
    # 0/1 numbers of any real dtype are a mask (MATLAB logicals and doubles read back from files)
    np.testing.assert_array_equal(as_mask(np.array([1.0, 0.0] * 5), (4, 10)), as_mask(np.array([True, False] * 5), (4, 10)))
    with pytest.raises(clisar.ClisarTypeError, match=r"mask: expected a bool array \(True = observed\) or 0/1 numbers, got the value 2 \(dtype int64\)"):
        as_mask(np.full(10, 2), (4, 10))
    with pytest.raises(clisar.ClisarTypeError, match=r"mask: expected a bool array \(True = observed\) or 0/1 numbers, got the value nan"):
        as_mask(np.full(10, np.nan), (4, 10))
    with pytest.raises(clisar.ClisarTypeError, match=r"mask: expected a 2-D bool array \(M, N\), got shape \(10,\)"):
        pulse_mask(np.ones(10, bool))


def test_module_lists_its_public_names():
    assert set(aperture.__all__) == {
        "pulse_dropout_mask", "frequency_dropout_mask", "gap_mask", "beam_switching_mask",
        "as_mask", "pulse_mask", "observed_pulses",
    }
