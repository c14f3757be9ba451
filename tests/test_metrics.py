"""Image metrics against hand-computed values (docs/numerics.md §4)."""

import math

import numpy as np
import pytest

from clisar import metrics
from clisar.errors import ClisarTypeError, ClisarValueError


def test_entropy_hand_values():
    # one bright pixel: p = (1, 0, 0, 0) -> 0 (0·ln 0 counts as 0)
    assert metrics.entropy(np.array([[3 + 4j, 0], [0, 0]])) == 0.0
    # four equal pixels: ln 4
    assert metrics.entropy(np.full((2, 2), 1 - 1j)) == pytest.approx(math.log(4), rel=1e-15)
    # |X|^2 = (1, 1, 2): p = (1/4, 1/4, 1/2) -> 1.5 ln 2
    assert metrics.entropy(np.array([1.0, -1.0, 1j * math.sqrt(2)])) == pytest.approx(1.5 * math.log(2), rel=1e-14)
    # scale-invariant, and finite for amplitudes whose squares would underflow or overflow
    x = np.array([1.0, 2.0, 3.0])
    for s in (1e-200, 1e200):
        assert metrics.entropy(x * s) == pytest.approx(metrics.entropy(x), rel=1e-12)
    assert math.isnan(metrics.entropy(np.zeros((3, 3))))


def test_contrast_hand_values():
    # I = (1, 0, 0, 0): mean 1/4, population std sqrt(3)/4 -> sqrt(3)
    assert metrics.contrast(np.array([1j, 0, 0, 0])) == pytest.approx(math.sqrt(3), rel=1e-14)
    assert metrics.contrast(np.ones((4, 4))) == 0.0
    # I = (1, 9): mean 5, std 4
    assert metrics.contrast(np.array([1.0, 3.0])) == pytest.approx(0.8, rel=1e-14)
    assert math.isnan(metrics.contrast(np.zeros(4)))


def test_nmse_variants():
    ref = np.array([1 + 1j, 2.0, 0, -1j])
    assert metrics.nmse(ref, ref) == 0.0
    assert metrics.nmse(ref, ref, db=True) == -math.inf
    # ‖0.5 ref − ref‖² / ‖ref‖² = 0.25 -> -6.02 dB; gain correction removes it
    assert metrics.nmse(0.5 * ref, ref) == pytest.approx(0.25, rel=1e-15)
    assert metrics.nmse(0.5 * ref, ref, db=True) == pytest.approx(10 * math.log10(0.25), rel=1e-14)
    assert metrics.nmse(0.5 * ref, ref, gain_correct=True) == pytest.approx(0.0, abs=1e-30)
    # a complex gain (phase rotation) is removed by complex gain correction; magnitudes ignore it
    rot = ref * np.exp(1j * 0.7) * 3
    assert metrics.nmse(rot, ref, gain_correct=True) < 1e-28
    assert metrics.nmse(rot / 3, ref, magnitude=True) < 1e-28
    # hand value: est = (1, 0), ref = (1, 1): 1/2
    assert metrics.nmse(np.array([1.0, 0]), np.array([1.0, 1.0])) == 0.5
    # gain-corrected: g = <e, r>/‖e‖² = 1 for e = (1, 0): still 1/2
    assert metrics.nmse(np.array([1.0, 0]), np.array([1.0, 1.0]), gain_correct=True) == 0.5
    assert metrics.nmse(np.zeros(2), np.array([1.0, 1.0])) == 1.0
    assert metrics.nmse(np.zeros(2), np.array([1.0, 1.0]), gain_correct=True) == 1.0


def test_tbr_hand_values():
    img = np.full((5, 5), 0.1)
    img[2, 2] = 10.0
    target = np.zeros((5, 5), bool)
    target[2, 2] = True
    # 20 log10(10 / 0.1) = 40 dB
    assert metrics.tbr(img, target=target) == pytest.approx(40.0, rel=1e-12)
    assert metrics.tbr(img, target=target, mode="peak") == pytest.approx(40.0, rel=1e-12)
    # from a truth map with a 1-cell guard: target = 3x3 block, mean (10 + 8·0.1)/9 over 0.1
    truth = np.zeros((5, 5))
    truth[2, 2] = 1
    want = 20 * math.log10(((10 + 8 * 0.1) / 9) / 0.1)
    assert metrics.tbr(img, truth=truth, guard=1) == pytest.approx(want, rel=1e-12)
    assert metrics.target_mask(truth, guard=1).sum() == 9
    # zeroed background: clipped at floor_rel·peak -> 20 log10(1/1e-6) = 120 dB
    sparse = np.zeros((5, 5))
    sparse[2, 2] = 3.0
    assert metrics.tbr(sparse, target=target) == pytest.approx(120.0, rel=1e-12)
    assert metrics.tbr(sparse, target=target, floor_rel=1e-3) == pytest.approx(60.0, rel=1e-12)
    assert metrics.tbr(np.zeros((5, 5)), target=target) == -math.inf


def test_metric_errors():
    with pytest.raises(ClisarValueError, match="image: expected finite values"):
        metrics.entropy(np.array([1.0, np.nan]))
    with pytest.raises(ClisarTypeError, match="image: expected a numeric"):
        metrics.contrast(np.array([True, False]))
    with pytest.raises(ClisarValueError, match="image: expected a non-empty image"):
        metrics.entropy(np.zeros(0))
    with pytest.raises(ClisarValueError, match=r"estimate: expected the reference's shape \(2,\), got \(3,\)"):
        metrics.nmse(np.zeros(3), np.ones(2))
    with pytest.raises(ClisarValueError, match="reference: all zero"):
        metrics.nmse(np.ones(2), np.zeros(2))
    img = np.ones((3, 3))
    with pytest.raises(ClisarValueError, match="truth, target: pass exactly one"):
        metrics.tbr(img)
    with pytest.raises(ClisarValueError, match="mode: expected 'mean' or 'peak', got 'max'"):
        metrics.tbr(img, target=np.eye(3, dtype=bool), mode="max")
    with pytest.raises(ClisarValueError, match="target: the target region is empty"):
        metrics.tbr(img, target=np.zeros((3, 3), bool))
    with pytest.raises(ClisarValueError, match="no background is left"):
        metrics.tbr(img, target=np.ones((3, 3), bool))
    with pytest.raises(ClisarTypeError, match="target: expected a boolean mask"):
        metrics.tbr(img, target=np.eye(3))
    with pytest.raises(ClisarValueError, match=r"target: expected the image's shape \(3, 3\)"):
        metrics.tbr(img, target=np.eye(2, dtype=bool))
    with pytest.raises(ClisarValueError, match="truth: all zero"):
        metrics.tbr(img, truth=np.zeros((3, 3)))
    with pytest.raises(ClisarValueError, match="guard: expected a non-negative integer"):
        metrics.target_mask(np.eye(3), guard=-1)
