"""The cell-averaging CFAR and its detection measures: the false-alarm rate it promises on complex
Gaussian noise (inside the image and at its edges), point targets found on their cells, an
independent loop over the cells that it equals, the association rule of pd and false alarms, and
its errors."""

import math

import numpy as np
import pytest

import clisar
from clisar.detection import (
    ASSOCIATION_RADIUS_CELLS,
    DEFAULT_GUARD,
    DEFAULT_TRAIN,
    Detections,
    cfar_alpha,
    cfar_detect,
    detection_scores,
    truth_targets,
)


def _noise(shape, seed):
    """Unit-power circular complex Gaussian noise: |X|² is exponential with mean 1."""
    rng = np.random.default_rng(seed)
    return (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / math.sqrt(2)


def _rate(det: Detections) -> float:
    """Detected cells per tested cell."""
    return det.mask.sum() / np.isfinite(det.threshold).sum()


# ---------------------------------------------------------------------------------------------
# the false-alarm rate
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("pfa", [1e-4, 1e-3])
@pytest.mark.parametrize("edges", ["truncate", "wrap"])
def test_the_false_alarm_rate_is_the_pfa_on_complex_gaussian_noise(pfa, edges):
    """10⁶ cells of noise: the rate of detected cells is within a factor 2 of pfa (measured:
    1.04e-4 and 0.96e-3 truncated, 1.05e-4 and 0.96e-3 wrapped; 100 expected cells at 1e-4, σ = 10)."""
    det = cfar_detect(_noise((1000, 1000), seed=7), pfa, edges=edges)
    assert pfa / 2 <= _rate(det) <= 2 * pfa, _rate(det)
    assert det.pfa == pfa and det.guard == DEFAULT_GUARD and det.train == DEFAULT_TRAIN and det.edges == edges


@pytest.mark.parametrize("shape", [(13, 80_000), (80_000, 13)])
def test_the_rate_holds_where_every_ring_is_cut_by_an_edge(shape):
    """Images 13 cells across, every cell within guard + train = 6 cells of an edge: the ring cut
    to the image (40 to 104 training cells) with α from its count keeps the rate (a mean over the
    whole ring, or α from 144 cells, would raise it several-fold). Measured 0.93e-4 and 1.14e-4."""
    det = cfar_detect(_noise(shape, seed=11), 1e-4)
    assert det.n_train.min() == 7 * 7 - 3 * 3 and det.n_train.max() == 13 * 13 - 5 * 5
    assert 0.5e-4 <= _rate(det) <= 2e-4, _rate(det)


def test_the_rate_holds_in_the_corners_of_small_images():
    """2500 images of 20 × 20 cells (84 % of their cells on a cut ring, the corners included) at
    pfa = 1e-3: 1000 expected detected cells, 1010 measured."""
    rng = np.random.default_rng(5)
    hits = tested = 0
    for _ in range(2500):
        x = (rng.standard_normal((20, 20)) + 1j * rng.standard_normal((20, 20))) / math.sqrt(2)
        det = cfar_detect(x, 1e-3)
        hits += int(det.mask.sum())
        tested += det.mask.size
    assert 0.5e-3 <= hits / tested <= 2e-3, hits / tested


def test_alpha_is_the_exact_ca_cfar_factor():
    """For exponential noise a CA-CFAR with n cells has Pfa = (1 + α/n)^(−n): the factor gives
    back pfa for every n, 1/pfa − 1 for one cell, and −ln pfa as n grows."""
    n = np.array([1, 2, 8, 40, 144, 10_000])
    a = cfar_alpha(1e-4, n)
    np.testing.assert_allclose((1 + a / n) ** (-n), 1e-4, rtol=1e-9)
    assert a[0] == pytest.approx(1e4 - 1, rel=1e-12)
    assert cfar_alpha(1e-4, 10**9) == pytest.approx(-math.log(1e-4), rel=1e-6)
    assert np.isnan(cfar_alpha(1e-4, 0))


# ---------------------------------------------------------------------------------------------
# targets
# ---------------------------------------------------------------------------------------------
def test_point_targets_at_20_db_are_found_on_their_cells():
    """Twelve on-grid points at 20 dB above unit noise in 256 × 256 cells: every one is a detection
    whose peak is its own cell, pd = 1, and the false alarms are what 1e-4 of the cells give."""
    x = _noise((256, 256), seed=3)
    cells = [(20 + 40 * (i // 3), 30 + 60 * (i % 3) + (i // 3)) for i in range(12)]
    truth = np.zeros(x.shape)
    for r, c in cells:
        x[r, c] += 10.0 * np.exp(1j * 0.7 * r)  # |s|² = 100: 20 dB
        truth[r, c] = 1.0
    det = cfar_detect(x)
    assert {tuple(p) for p in det.peaks} >= set(cells)
    for r, c in cells:
        assert det.labels[r, c] > 0 and tuple(det.peaks[det.labels[r, c] - 1]) == (r, c)
    scores = clisar.detection_scores(det, truth)
    assert scores.pd == 1.0 and scores.found.all() and scores.n_targets == 12
    assert scores.false_alarms == det.count - 12 and scores.false_alarms <= 20  # 6.5 expected
    np.testing.assert_array_equal(np.sort(det.peak_power)[::-1], det.peak_power)  # brightest first


def test_adjacent_detected_cells_are_one_detection_at_its_brightest_cell():
    """A bright blob of five cells (8-connected, diagonals included) on a zero background is one
    detection placed at its brightest cell; a separate cell is another."""
    x = np.zeros((40, 40))
    blob = {(10, 10): 3.0, (10, 11): 5.0, (11, 12): 2.0, (12, 13): 1.5, (9, 10): 1.0}
    for (r, c), v in blob.items():
        x[r, c] = v
    x[30, 5] = 9.0
    det = cfar_detect(x, guard=3, train=2)  # the guard window holds the whole blob
    assert det.count == 2
    np.testing.assert_array_equal(det.peaks, [[30, 5], [10, 11]])
    assert set(map(tuple, np.argwhere(det.labels == 2))) == set(blob)
    np.testing.assert_array_equal(det.peak_power, [81.0, 25.0])


# ---------------------------------------------------------------------------------------------
# an independent reference: the definition, cell by cell
# ---------------------------------------------------------------------------------------------
def _reference_cfar(image, pfa, guard, train, wrap):
    """The CA-CFAR as written in docs/methods.md, one cell at a time."""
    p = np.abs(np.asarray(image, np.complex128)) ** 2
    rows, cols = p.shape
    w = guard + train
    mask = np.zeros(p.shape, bool)
    threshold = np.full(p.shape, np.inf)
    count = np.zeros(p.shape, int)
    for i in range(rows):
        for j in range(cols):
            ring = []
            for di in range(-w, w + 1):
                for dj in range(-w, w + 1):
                    if abs(di) <= guard and abs(dj) <= guard:
                        continue
                    a, b = i + di, j + dj
                    if wrap:
                        a, b = a % rows, b % cols
                    elif not (0 <= a < rows and 0 <= b < cols):
                        continue
                    ring.append(p[a, b])
            n = len(ring)
            count[i, j] = n
            if n:
                alpha = n * (pfa ** (-1.0 / n) - 1.0)
                threshold[i, j] = alpha * sum(ring) / n
                mask[i, j] = p[i, j] > threshold[i, j]
    return mask, threshold, count


@pytest.mark.parametrize("guard, train, wrap", [(2, 4, False), (1, 3, True), (0, 2, False), (3, 1, False)])
def test_the_vectorised_cfar_equals_a_loop_over_the_cells(guard, train, wrap):
    """On a 23 × 21 image of noise with four bright cells and a dark patch, at pfa = 0.05 (so that
    many cells are detected): the same mask, the same training counts, the same thresholds (to
    rounding)."""
    x = _noise((23, 21), seed=2)
    x[5, 5] = x[0, 20] = x[22, 0] = 6.0
    x[11, 10] = 4.0
    x[15:19, 2:6] = 0.0
    mask, threshold, count = _reference_cfar(x, 0.05, guard, train, wrap)
    det = cfar_detect(x, 0.05, guard=guard, train=train, edges="wrap" if wrap else "truncate")
    np.testing.assert_array_equal(det.n_train, count)
    np.testing.assert_allclose(det.threshold, threshold, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(det.mask, mask)
    assert 5 <= mask.sum() < mask.size // 2


# ---------------------------------------------------------------------------------------------
# pd and false alarms
# ---------------------------------------------------------------------------------------------
def _detections_at(peaks, shape=(30, 30)) -> Detections:
    """Detections of single cells at ``peaks`` (what cfar_detect finds on a zero image with those
    cells lit, brightest first)."""
    x = np.zeros(shape)
    for k, (r, c) in enumerate(peaks):
        x[r, c] = 100.0 - k
    det = cfar_detect(x, guard=0, train=1)
    np.testing.assert_array_equal(det.peaks, np.array(peaks).reshape(-1, 2))
    return det


def test_a_truth_scatterer_is_found_within_one_cell_and_no_further():
    """Scatterers at (10, 10) and (20, 5): a peak one cell away diagonally finds the first; a peak
    two cells from the second finds nothing and, off every truth cell by more than a cell, is a
    false alarm; a peak next to a non-peak truth cell is on the target, not a false alarm."""
    assert ASSOCIATION_RADIUS_CELLS == 1
    truth = np.zeros((30, 30))
    truth[10, 10], truth[20, 5] = 1.0, 1.0
    truth[10, 11], truth[10, 12] = 0.5, 0.4  # the first scatterer's contour: cells, no local maxima
    np.testing.assert_array_equal(truth_targets(truth), [[10, 10], [20, 5]])
    s = detection_scores(_detections_at([(11, 11), (22, 5), (11, 13)]), truth)
    np.testing.assert_array_equal(s.found, [True, False])
    np.testing.assert_array_equal(s.on_target, [True, False, True])
    assert s.pd == 0.5 and s.false_alarms == 1 and s.radius_cells == 1
    # exactly one cell: (12, 12) is two cells from (10, 10) in both axes
    s = detection_scores(_detections_at([(12, 12), (21, 4)]), truth)
    np.testing.assert_array_equal(s.found, [False, True])
    assert s.pd == 0.5 and s.false_alarms == 1  # (12, 12) is two rows from the contour (10, 11..12) too
    s = detection_scores(_detections_at([(12, 9)]), truth)
    assert s.pd == 0.0 and s.false_alarms == 1
    # radius 0: only the cell itself
    s = detection_scores(_detections_at([(10, 10), (21, 5)]), truth, radius_cells=0)
    np.testing.assert_array_equal(s.found, [True, False])
    assert s.false_alarms == 1


def test_scores_without_targets_or_detections():
    empty = np.zeros((30, 30))
    s = detection_scores(_detections_at([(3, 4)]), empty)
    assert math.isnan(s.pd) and s.false_alarms == 1 and s.n_targets == 0
    truth = empty.copy()
    truth[5, 5] = 2.0
    s = detection_scores(cfar_detect(np.zeros((30, 30))), truth)
    assert s.pd == 0.0 and s.false_alarms == 0


# ---------------------------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, exc, words", [
    ({"pfa": 0.0}, clisar.ClisarValueError, r"pfa: expected a false-alarm probability in \(0, 1\), got 0.0"),
    ({"pfa": 1.0}, clisar.ClisarValueError, r"pfa: expected .* in \(0, 1\), got 1.0"),
    ({"pfa": -1e-3}, clisar.ClisarValueError, r"pfa: .* got -0.001"),
    ({"pfa": "1e-4"}, clisar.ClisarTypeError, r"pfa: expected a probability in \(0, 1\), got '1e-4'"),
    ({"guard": -1}, clisar.ClisarValueError, r"guard: expected an integer number of cells >= 0, got -1"),
    ({"train": 0}, clisar.ClisarValueError, r"train: expected an integer number of cells >= 1, got 0"),
    ({"train": 2.5}, clisar.ClisarValueError, r"train: .* got 2.5"),
    ({"edges": "mirror"}, clisar.ClisarValueError, r"edges: expected one of 'truncate', 'wrap', got 'mirror'"),
])
def test_bad_arguments_name_the_argument_and_the_value(kwargs, exc, words):
    with pytest.raises(exc, match=words):
        cfar_detect(np.ones((32, 32)), **kwargs)


@pytest.mark.parametrize("image, exc, words", [
    (np.ones(64), clisar.ClisarValueError, r"image: expected a non-empty 2-D image .* got shape \(64,\)"),
    (np.ones((4, 8, 8)), clisar.ClisarValueError, r"image: expected a non-empty 2-D image .* got shape \(4, 8, 8\)"),
    (np.ones((8, 8), bool), clisar.ClisarTypeError, r"image: expected a numeric .* got dtype bool"),
    (np.full((8, 8), np.nan), clisar.ClisarValueError, r"image: expected finite values"),
])
def test_bad_images_are_refused(image, exc, words):
    with pytest.raises(exc, match=words):
        cfar_detect(image)


def test_wrap_needs_an_image_as_large_as_the_window_and_scores_need_their_shape():
    with pytest.raises(clisar.ClisarValueError, match=r"edges: \"wrap\" needs an image at least the 13 × 13 window"):
        cfar_detect(np.ones((12, 40)), edges="wrap")
    det = cfar_detect(np.ones((20, 20)))
    with pytest.raises(clisar.ClisarValueError, match=r"truth: expected the image's shape \(20, 20\), got \(20, 21\)"):
        detection_scores(det, np.ones((20, 21)))
    with pytest.raises(clisar.ClisarTypeError, match="detections: expected a Detections"):
        detection_scores(np.ones((20, 20)), np.ones((20, 20)))
    with pytest.raises(clisar.ClisarValueError, match="radius_cells: expected an integer number of cells >= 0"):
        detection_scores(det, np.ones((20, 20)), radius_cells=-1)


# ---------------------------------------------------------------------------------------------
# the scene's settings
# ---------------------------------------------------------------------------------------------
def test_the_scene_keys_set_the_cfar_of_a_run_and_are_checked():
    """imaging.cfar_pfa, cfar_guard and cfar_train are what detection_measures applies; values out
    of range are refused by their key."""
    from clisar.pipeline import detection_measures
    from clisar.scene import DEFAULT_SCENE, SceneError

    scene = DEFAULT_SCENE.replace(**{"imaging.cfar_pfa": 1e-2, "imaging.cfar_guard": 1, "imaging.cfar_train": 3})
    x = _noise((64, 64), seed=9)
    truth = np.zeros((64, 64))
    truth[32, 32] = 1.0
    x[32, 32] += 10.0
    want = detection_scores(cfar_detect(x, 1e-2, guard=1, train=3), truth)
    assert detection_measures(x, truth, scene.imaging) == {"pd": want.pd, "false_alarms": want.false_alarms}
    assert want.pd == 1.0 and want.false_alarms > detection_scores(cfar_detect(x), truth).false_alarms
    for key, value, words in (("imaging.cfar_pfa", 0.5, "expected a value <= 0.1"),
                              ("imaging.cfar_pfa", 0.0, "expected a value > 0"),
                              ("imaging.cfar_guard", -1, "expected a value >= 0"),
                              ("imaging.cfar_train", 0, "expected a value >= 1")):
        with pytest.raises(SceneError, match=f"{key}: {words}, got {value!r}"):
            DEFAULT_SCENE.replace(**{key: value})
