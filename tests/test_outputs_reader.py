"""An independent reader's check of docs/outputs.md: run `clisar run` on a small scene, then rebuild
what the document promises from data.mat alone, with NumPy and the document's formulas (no
clisar code is used after the run)."""

import json

import numpy as np
import pytest
import scipy.io

from clisar import cli

C = 299_792_458.0  # m/s, as in docs/outputs.md

SCENE = """\
[radar]
n_freqs = 48
n_pulses = 48
bandwidth_hz = 0.2e9
prf_hz = 25.0

[imaging]
methods = ["rd"]
"""
M = N = 48
BANDWIDTH = 0.2e9
PRF = 25.0


def _text(value):
    """A text variable as loadmat (char array, possibly several rows) or np.load gives it."""
    arr = np.asarray(value)
    if arr.dtype.kind in "US":
        return "".join(str(s) for s in arr.ravel()).strip()
    raise AssertionError(f"not text: dtype {arr.dtype}")


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory, device):
    root = tmp_path_factory.mktemp("reader")
    scene_path = root / "scene.toml"
    scene_path.write_text(SCENE)
    out = root / "out"
    code = cli.main(["run", str(scene_path), "--out", str(out), "--quiet", "--device", device.info.index])
    assert code == 0
    return out


@pytest.fixture(scope="module")
def mat(out_dir):
    return scipy.io.loadmat(out_dir / "data.mat")


def _vec(mat, name):
    return np.asarray(mat[name]).squeeze()


def test_shapes(mat):
    k = mat["scatterer_offsets_m"].shape[0]
    assert k > 0
    for name, shape in [("echo_clean", (M, N)), ("echo_noisy", (M, N)), ("mask", (M, N)), ("truth", (M, N)),
                        ("image_rd", (M, N)), ("reference_rd", (M, N)), ("los_m", (N, 3)),
                        ("rotations", (N, 3, 3)), ("scatterer_offsets_m", (k, 3)),
                        ("visible_amplitudes", (N, k)), ("omega_eff_rad_s", (N, 3))]:
        assert mat[name].shape == shape, name
    for name, n in [("freqs_hz", M), ("slow_time_s", N), ("range_axis_m", M), ("cross_range_axis_m", N),
                    ("doppler_axis_hz", N), ("range_unit", 3), ("cross_range_unit", 3),
                    ("range_unit_body", 3), ("cross_range_unit_body", 3), ("omega_eff_ref_rad_s", 3),
                    ("scatterer_range_m", k), ("scatterer_cross_range_m", k)]:
        assert _vec(mat, name).shape == (n,), name
    for name in ("echo_clean", "echo_noisy", "image_rd", "reference_rd"):
        assert np.iscomplexobj(mat[name]), name


def test_frequencies_and_slow_time(mat):
    f = _vec(mat, "freqs_hz").astype(np.float64)
    df = np.diff(f)
    assert np.all(df > 0)
    np.testing.assert_allclose(df, df[0], rtol=1e-9)
    b = M * df[0]
    np.testing.assert_allclose(b, BANDWIDTH, rtol=1e-9)
    # f_m = f_c - B/2 + m B/M
    fc = f[0] + b / 2
    np.testing.assert_allclose(f, fc - b / 2 + np.arange(M) * b / M, rtol=1e-12)
    t = _vec(mat, "slow_time_s").astype(np.float64)
    assert np.all(np.diff(t) > 0)
    # seconds from the CPI midpoint
    assert abs(t.min() + t.max()) <= 1.0 / PRF + 1e-9


def test_echo_clean_rebuilt_from_geometry(mat):
    f = _vec(mat, "freqs_hz").astype(np.float64)
    los = np.asarray(mat["los_m"], dtype=np.float64)  # (N, 3)
    rot = np.asarray(mat["rotations"], dtype=np.float64)  # (N, 3, 3)
    off = np.asarray(mat["scatterer_offsets_m"], dtype=np.float64)  # (K, 3)
    amp = np.asarray(mat["visible_amplitudes"])  # (N, K)
    clean = np.asarray(mat["echo_clean"])
    assert np.linalg.norm(los, axis=1).min() > 1e5  # an orbit: hundreds of km
    b = np.einsum("nij,kj->nki", rot, off)  # rotations[n] @ offsets[k], (N, K, 3)
    a = los[:, None, :]
    # |a+b| - |a| without cancellation
    dr = (2 * np.sum(a * b, axis=-1) + np.sum(b * b, axis=-1)) / (
        np.linalg.norm(a + b, axis=-1) + np.linalg.norm(a, axis=-1))  # (N, K)
    phase = -4 * np.pi * f[:, None, None] * dr[None, :, :] / C  # (M, N, K)
    rebuilt = np.einsum("mnk,nk->mn", np.exp(1j * phase), amp.astype(np.complex128))
    err = np.linalg.norm(rebuilt - clean) / np.linalg.norm(clean)
    assert err <= 1e-6, err


def test_culling_by_normals(mat):
    """visible_amplitudes is 0 where the turned normal faces away from the radar."""
    if "scatterer_normals" not in mat:
        pytest.skip("no normals")
    normals = np.asarray(mat["scatterer_normals"], dtype=np.float64)
    rot = np.asarray(mat["rotations"], dtype=np.float64)
    los = np.asarray(mat["los_m"], dtype=np.float64)
    amp = np.asarray(mat["visible_amplitudes"])
    turned = np.einsum("nij,kj->nki", rot, normals)
    # los points radar -> target, so a normal facing the radar has a negative dot product with it
    facing = np.einsum("nki,ni->nk", turned, los / np.linalg.norm(los, axis=1, keepdims=True))
    away = facing > 1e-6
    assert away.any()  # the built-in satellite has back faces
    assert np.all(amp[away] == 0)
    assert np.any(amp[facing < -1e-6] != 0)


def test_mask_and_noisy(mat):
    mask_raw = np.asarray(mat["mask"])
    assert mask_raw.dtype == bool or mask_raw.dtype.kind in "ui"
    assert set(np.unique(mask_raw).tolist()) <= {0, 1}
    mask = mask_raw.astype(bool)
    noisy = np.asarray(mat["echo_noisy"])
    observed = noisy[mask]  # usable for indexing
    assert observed.size == mask.sum() and observed.size > 0
    assert np.all(noisy[~mask] == 0)
    assert np.all(observed != 0)
    # whole pulses for the default aperture; 60 % of pulses missing
    cols = mask.any(axis=0)
    assert np.all(mask[:, cols]) and not np.any(mask[:, ~cols])
    assert cols.sum() == round(0.4 * N)


def test_image_rd_formula(mat):
    mask = np.asarray(mat["mask"]).astype(bool)
    noisy = np.asarray(mat["echo_noisy"]).astype(np.complex128)
    img = np.asarray(mat["image_rd"])
    expected = np.fft.fftshift((M * N / mask.sum()) * np.fft.ifft2(mask * noisy, norm="ortho"))
    err = np.linalg.norm(expected - img) / np.linalg.norm(img)
    assert err <= 1e-5, err
    # an image X maps onto the samples: mask * fft2(ifftshift(X), ortho) ~ y (exactly, scaled, for RD)
    back = mask * np.fft.fft2(np.fft.ifftshift(img.astype(np.complex128)), norm="ortho") * mask.sum() / (M * N)
    assert np.linalg.norm(back - noisy) / np.linalg.norm(noisy) <= 1e-5


def test_reference_rd_is_full_aperture_noise_free(mat):
    clean = np.asarray(mat["echo_clean"]).astype(np.complex128)
    ref = np.asarray(mat["reference_rd"])
    expected = np.fft.fftshift(np.fft.ifft2(clean, norm="ortho"))
    err = np.linalg.norm(expected - ref) / np.linalg.norm(ref)
    assert err <= 1e-5, err


def test_axes(mat):
    f = _vec(mat, "freqs_hz").astype(np.float64)
    r = _vec(mat, "range_axis_m").astype(np.float64)
    x = _vec(mat, "cross_range_axis_m").astype(np.float64)
    fd = _vec(mat, "doppler_axis_hz").astype(np.float64)
    for axis, n in ((r, M), (x, N)):
        d = np.diff(axis)
        assert np.all(d > 0)
        np.testing.assert_allclose(d, d[0], rtol=1e-6)
        assert abs(axis[n // 2]) <= 1e-9 * abs(d[0]) + 1e-12
    b = M * (f[1] - f[0])
    np.testing.assert_allclose(r[1] - r[0], C / (2 * b), rtol=1e-6)
    lam_c = C / f.mean()
    # doppler = -2 Omega x / lambda_c: proportional with a negative constant
    ratio = fd[x != 0] / x[x != 0]
    assert np.all(ratio < 0)
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-6)
    assert fd[N // 2] == pytest.approx(0, abs=1e-9 * abs(ratio[0]))
    omega_bar = -ratio[0] * lam_c / 2
    assert omega_bar > 0
    # cross-range spacing lambda_c PRF / (2 N Omega)  <=>  Doppler spacing PRF / N (in magnitude)
    np.testing.assert_allclose(x[1] - x[0], lam_c * PRF / (2 * N * omega_bar), rtol=1e-6)
    # Omega is "the mean effective rotation rate"
    w = np.asarray(mat["omega_eff_rad_s"], dtype=np.float64)
    rates = np.linalg.norm(w, axis=1)
    assert omega_bar == pytest.approx(rates.mean(), rel=1e-2)
    assert omega_bar == pytest.approx(np.linalg.norm(_vec(mat, "omega_eff_ref_rad_s")), rel=5e-2)


def test_image_plane_units_and_projections(mat):
    ru = _vec(mat, "range_unit").astype(np.float64)
    cu = _vec(mat, "cross_range_unit").astype(np.float64)
    rub = _vec(mat, "range_unit_body").astype(np.float64)
    cub = _vec(mat, "cross_range_unit_body").astype(np.float64)
    for u in (ru, cu, rub, cub):
        assert np.linalg.norm(u) == pytest.approx(1, abs=1e-6)
    assert abs(ru @ cu) <= 1e-6 and abs(rub @ cub) <= 1e-6
    # cross_range_unit is along range_unit x Omega_eff (the receding side)
    w = _vec(mat, "omega_eff_ref_rad_s").astype(np.float64)
    along = np.cross(ru, w)
    assert cu @ along / np.linalg.norm(along) == pytest.approx(1, abs=1e-6)
    # range positive away from the radar: range_unit ~ the line of sight at the midpoint
    los = np.asarray(mat["los_m"], dtype=np.float64)
    mid = los[N // 2] / np.linalg.norm(los[N // 2])
    assert ru @ mid > 0.99
    off = np.asarray(mat["scatterer_offsets_m"], dtype=np.float64)
    np.testing.assert_allclose(_vec(mat, "scatterer_range_m"), off @ rub, atol=1e-4)
    np.testing.assert_allclose(_vec(mat, "scatterer_cross_range_m"), off @ cub, atol=1e-4)


def test_truth_map(mat):
    r_axis = _vec(mat, "range_axis_m").astype(np.float64)
    x_axis = _vec(mat, "cross_range_axis_m").astype(np.float64)
    sr = _vec(mat, "scatterer_range_m").astype(np.float64)
    sx = _vec(mat, "scatterer_cross_range_m").astype(np.float64)
    amp = np.abs(np.asarray(mat["visible_amplitudes"])).mean(axis=0)
    dr, dx = r_axis[1] - r_axis[0], x_axis[1] - x_axis[0]
    i = np.rint(sr / dr).astype(int) + M // 2  # nearest bin, zero at M//2
    j = np.rint(sx / dx).astype(int) + N // 2
    inside = (i >= 0) & (i < M) & (j >= 0) & (j < N)
    expected = np.zeros((M, N))
    np.add.at(expected, (i[inside], j[inside]), amp[inside])
    truth = np.asarray(mat["truth"]).real.astype(np.float64)
    np.testing.assert_allclose(truth, expected, rtol=1e-4, atol=1e-6 * expected.max())


def test_text_variables(mat):
    conventions = _text(mat["conventions"])
    assert len(conventions) > 50
    meta = json.loads(_text(mat["metadata"]))
    for key in ("geometry", "target", "aperture", "noise", "timings_s", "warnings", "conventions", "methods"):
        assert key in meta, key
    assert "rd" in meta["methods"]
    assert isinstance(meta["warnings"], list)
    assert "outside_window" in meta["target"]


def test_npz_matches_mat(out_dir, mat):
    with np.load(out_dir / "data.npz", allow_pickle=False) as data:
        names = set(data.files)
        clean = data["echo_clean"]
        assert clean.shape == (M, N)
        np.testing.assert_array_equal(clean, mat["echo_clean"])
        assert data["mask"].dtype == bool
        np.testing.assert_array_equal(data["mask"], np.asarray(mat["mask"]).astype(bool))
        meta = json.loads(_text(data["metadata"]))
        assert "geometry" in meta and "methods" in meta and "warnings" in meta
        assert len(_text(data["conventions"])) > 50
        assert data["freqs_hz"].shape == (M,)
    for name in ("echo_noisy", "image_rd", "los_m", "rotations", "visible_amplitudes", "truth"):
        assert name in names, name
    assert (out_dir / "report.json").is_file()
