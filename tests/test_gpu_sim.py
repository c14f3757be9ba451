"""The GPU code paths on a simulated GPU: Oclgrind (an OpenCL 1.2 device that registers as a GPU
and checks every memory access, local-memory data races, uninitialised values and API misuse).
On it clisar takes what it takes on a GPU — VkFFT, the NUFFT's local-memory spreading with
atomic adds, the GPU work-group layouts, no fused autofocus row kernels — and each case here,
at a tiny size, must agree with the NumPy twin (or PoCL, for the end-to-end paths) at the
single-precision tolerances of the PoCL tests and print no Oclgrind error report.

Run by ``make test-gpu-sim`` (``scripts/gpu-sim.sh``), which exposes Oclgrind's ICD to the test
process only and turns its checks on; elsewhere every case is skipped. What this proves is
correctness, freedom from races and out-of-bounds accesses on the GPU paths — not speed.
"""

import os
import re

import numpy as np
import pytest

import clisar
import clisar.imaging as im
from clisar import motion as M
from clisar.imaging import autofocus as AF

import oclgrind_harness as H
from synthetic import rel, scene, turntable

_SIM = H.oclgrind_info() if os.environ.get("CLISAR_GPU_SIM") == "1" else None
pytestmark = pytest.mark.gpu_sim

ITER_TOL = 3e-6  # test_imaging.ITER_TOL for complex64: float32 iterates after a fixed count
SINGLE = 3e-6  # the single-precision bound of the polar / back-projection twins' tests

# Oclgrind's compiler (clang, optimising for size) lowers an assignment of a whole vector element,
# `out[i] = (float2)(a, b)` in clisar's kernels or VkFFT's component-wise float2/double2 stores, to
# a store of the constant `undef`/`poison` to the whole element followed at once by the stores of
# each component (seen in the dumped IR, OCLGRIND_DUMP_SPIR=1): the plugin reports the first store
# though nothing can read it before it is overwritten. Only reports of a store of that constant
# are set aside; a store of any computed value that is uninitialised still fails.
_CONSTANT_UNDEF_STORE = re.compile(r"^\s*store <\d+ x \w+> (undef|poison), ", re.M)


def _blocks(stderr):
    """Oclgrind's error reports in ``stderr``, one text block each (header plus indented lines)."""
    out = []
    for block in re.split(r"\n\s*\n", stderr):
        block = block.strip("\n")
        if H.REPORT.search(block.split("\n", 1)[0] if block else ""):
            out.append(block)
    return out


def oclgrind_errors(stderr):
    """The reports that fail a test: all but the compiler's constant-undef element stores."""
    keep = []
    for b in _blocks(stderr):
        if b.startswith("Uninitialized value written to") and _CONSTANT_UNDEF_STORE.search(b):
            continue
        keep.append(b)
    return keep


@pytest.fixture(scope="module")
def sim():
    if _SIM is None:
        pytest.skip("no simulated GPU: `make test-gpu-sim` runs these on Oclgrind (OCL_ICD_VENDORS with its ICD "
                    "and CLISAR_GPU_SIM=1)")
    H.install()
    return clisar.get_device(_SIM.index)


@pytest.fixture(scope="module")
def pocl():
    infos = [i for i in clisar.devices() if i.platform != H.OCLGRIND_PLATFORM and i.type == "CPU"]
    if not infos:
        pytest.skip("no CPU OpenCL device to compare with")
    return clisar.get_device(infos[0].index)


@pytest.fixture
def clean(capfd):
    """Fails the test if Oclgrind printed an error report during it (it writes to fd 2)."""
    yield
    err = capfd.readouterr().err
    bad = oclgrind_errors(err)
    assert not bad, f"{len(bad)} Oclgrind report(s); the first:\n" + "\n\n".join(bad[:3])


def test_harness_reads_oclgrind_reports():
    """The report parser: an out-of-bounds write fails, a constant-poison element store does not."""
    oob = ("\nInvalid write of size 4 at global memory address 0x1000000000040\n\tKernel: k\n"
           "\tEntity: Global(16,0,0) Local(0,0,0) Group(1,0,0)\n")
    poison = ("\nUninitialized value written to local memory address 0x1000000000000\n\tKernel: VkFFT_main\n"
              "\tEntity: Global(0,0,0) Local(0,0,0) Group(0,0,0)\n"
              "\t  store <2 x float> poison, <2 x float> addrspace(3)* %arrayidx76, align 8, !dbg !119\n\n")
    ours = poison.replace("VkFFT_main", "admm_shrink").replace("store <2 x float> poison", "store <2 x float> %mul16")
    race = "\nRead-write data race at local memory address 0x1\n\tKernel: echo_nufft_spread\n\n"
    api = "\nOclgrind - OpenCL runtime error detected\n\tFunction: clGetDeviceInfo\n\tError:    CL_INVALID_VALUE\n\n"
    assert len(oclgrind_errors(oob)) == 1 and oclgrind_errors(poison) == []
    assert len(oclgrind_errors(ours + poison + race + api)) == 3


# ---------------------------------------------------------------------------------------------
# the echo: every method, against the NumPy twin (the direct sum) and PoCL
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("precision", ["single", "double"])
@pytest.mark.parametrize("method", ["nufft", "direct", "recurrence"])
def test_echo(sim, pocl, clean, method, precision):
    rng = np.random.default_rng(1)
    k, m, n = 64, 16, 16
    pos = rng.uniform(-5, 5, (k, 3))
    amp = rng.uniform(0.5, 1, k)
    f = 10e9 + np.arange(m) * 3e6
    th = np.linspace(-0.02, 0.02, n)
    los = np.stack([np.sin(th), np.cos(th), 0 * th], 1) * 1e6
    rot = np.broadcast_to(np.eye(3), (n, 3, 3))
    if precision == "double" and not sim.fp64:
        pytest.skip("no fp64 on the simulator")
    got = clisar.echo_from_poses(pos, amp, f, los, rot, precision=precision, method=method, device=sim)
    cpu = clisar.echo_from_poses(pos, amp, f, los, rot, precision=precision, method=method, device=pocl)
    want = clisar.echo_from_poses(pos, amp, f, los, rot, precision="double", method="numpy")
    bound = 3e-6 if precision == "single" else 1e-9
    assert rel(got, want) < bound and rel(got, cpu) < bound


# ---------------------------------------------------------------------------------------------
# every reconstruct method on the range-Doppler model, against the NumPy twins
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fft", ["vkfft", "host"])
@pytest.mark.parametrize("method, loss", [("rd", "l2"), ("admm", "l2"), ("iadmm", "l2"), ("iadmm", "lad"),
                                          ("fista", "l2"), ("omp", "l2"), ("sbl", "l2")])
def test_reconstruct(sim, clean, method, loss, fft):
    data, mask, truth = scene(16, 16, 4, seed=1, frac=0.6, noise=0.01, dtype=np.complex64)
    if method == "rd":
        kw = dict(method="rd")
    elif method == "omp":
        kw = dict(method="omp", max_iter=4, tol=0.0, lam=0)
    elif method == "sbl":
        kw = dict(method="sbl", max_iter=5, tol=0.0)
    else:
        kw = dict(method=method, loss=loss, lam=0.05, max_iter=5, tol=0.0)
    ref = im.reconstruct(data, mask, engine="numpy", **kw)
    dev = im.reconstruct(data, mask, device=sim, fft=fft, **kw)
    assert dev.fft == fft and dev.iterations == ref.iterations
    assert rel(dev.image, ref.image) < ITER_TOL


# batched solves: the batch_* and control kernels in the GPU layout, VkFFT's batched plans, the
# device-side stopping test read every few iterations, against the NumPy twin and single solves
@pytest.mark.parametrize("method, loss", [("iadmm", "l2"), ("iadmm", "lad"), ("fista", "huber")])
def test_batched_solves(sim, clean, method, loss):
    rows = [scene(16, 16, 4, seed=s, frac=0.6, noise=0.01, dtype=np.complex64) for s in (1, 2, 3)]
    data = np.stack([r[0] for r in rows])
    masks = np.stack([np.broadcast_to(r[1], (16, 16)) for r in rows])
    kw = dict(method=method, loss=loss, lam=0.05, max_iter=12, tol=1e-3, **({"huber_delta": 0.05} if loss == "huber" else {}))
    # the host FFT here, every check on (VkFFT's batched plans draw uninitialised-value reports
    # inside VkFFT_main; the child below runs them, with the stopping state read every 4 iterations)
    ref = clisar.ImagingPlan((16, 16), engine="numpy", **kw).solve(data, masks)
    got = clisar.ImagingPlan((16, 16), device=sim, fft="host", **kw).solve(data, masks)
    singles = [im.reconstruct(data[i], masks[i], device=sim, fft="host", **kw) for i in range(3)]
    for g, r, s in zip(got, ref, singles):
        assert g.iterations == s.iterations and abs(g.iterations - r.iterations) <= 1
        assert rel(g.image, s.image) < ITER_TOL
        assert rel(g.image, r.image) < 1e-4


# ---------------------------------------------------------------------------------------------
# the other formations: polar format and back-projection
# ---------------------------------------------------------------------------------------------
POINTS = np.array([[0.0, 0.0, 0.0], [3.0, 1.5, 0.0], [-2.1, -2.7, 0.0], [4.2, -3.3, 0.5]])


@pytest.fixture(scope="module")
def small():
    return turntable(16, 16, POINTS, f0_hz=10e9, bandwidth_hz=0.4e9, prf_hz=20.0, rate_rad_s=np.deg2rad(4.0))


def test_polar_and_backprojection_twins(sim, small, clean):
    from clisar.imaging.backprojection import backproject_device, backproject_numpy
    from clisar.imaging.polar import polar_device, polar_numpy

    geom, echo = small
    mask = np.random.default_rng(3).random(echo.shape[1]) > 0.4
    assert rel(polar_device(echo, mask, geom, device=sim, precision="single"), polar_numpy(echo, mask, geom)) < SINGLE
    assert rel(backproject_device(echo, mask, geom, device=sim, precision="single"),
               backproject_numpy(echo, mask, geom)) < SINGLE


def test_interpolated_backprojection_twins(sim, small, clean):
    """The interpolated back-projection (cubic and sinc) on the simulated GPU against its NumPy
    twin, every check on. The profiles' FFTs by the host provider here: VkFFT's batched 1-D plan
    draws ~5e4 uninitialised-value reports inside VkFFT_main, not clisar's code (the child below
    runs it)."""
    from clisar.imaging import fastbp

    geom, echo = small
    mask = np.random.default_rng(3).random(echo.shape[1]) > 0.4
    for kernel in ("cubic", "sinc"):
        assert rel(fastbp.backproject_interpolated_device(echo, mask, geom, device=sim, kernel=kernel, fft="host"),
                   fastbp.backproject_interpolated_numpy(echo, mask, geom, kernel=kernel)) < SINGLE


_FAST_BP_CHILD = """
import sys, numpy as np
sys.path.insert(0, "tests")
import clisar, oclgrind_harness as H
from clisar.imaging import fastbp
from clisar.imaging.ffbp import factorized_device, factorized_numpy
from synthetic import rel, turntable
H.install()
dev = clisar.get_device(H.oclgrind_info().index)
pts = np.array([[0.0, 0.0, 0.0], [3.0, 1.5, 0.0], [-2.1, -2.7, 0.0], [4.2, -3.3, 0.5]])
geom, echo = turntable(16, 16, pts, f0_hz=10e9, bandwidth_hz=0.4e9, prf_hz=20.0, rate_rad_s=np.deg2rad(4.0))
mask = np.random.default_rng(3).random(16) > 0.4
x = np.random.default_rng(4).standard_normal((16, 16)) + 0j
out = {"backprojection": rel(fastbp.backproject_interpolated_device(echo, mask, geom, device=dev),
                             fastbp.backproject_interpolated_numpy(echo, mask, geom)),
       "projection": rel(fastbp.project_interpolated_device(x, geom, None, mask, device=dev),
                         fastbp.project_interpolated_numpy(x, geom, None, mask))}
if dev.fp64:
    out["factorized"] = rel(factorized_device(echo, mask, geom, device=dev, leaf=4),
                            factorized_numpy(echo, mask, geom, leaf=4))
# shooting and bouncing rays: a trihedral's triple bounces, the device tracer against its twin
import test_sbr as T
from clisar.sbr import trace_rays
tri, d, f = T.square_trihedral(0.05), np.array([0.8, 1.0, 0.6]), np.array([10e9])
ref = trace_rays(tri, d, T.LAM / 2, method="numpy").total(f)
for precision in ("double", "single") if dev.fp64 else ("single",):
    got = trace_rays(tri, d, T.LAM / 2, device=dev, precision=precision).total(f)
    out["sbr_" + precision] = float(np.linalg.norm(got - ref) / np.linalg.norm(ref))
# batched solves with VkFFT's batched plans, the stopping state read every 4 iterations
from synthetic import scene
rows = [scene(16, 16, 4, seed=s, frac=0.6, noise=0.01, dtype=np.complex64) for s in (1, 2, 3)]
data = np.stack([r[0] for r in rows])
masks = np.stack([np.broadcast_to(r[1], (16, 16)) for r in rows])
kw = dict(method="iadmm", loss="lad", lam=0.05, max_iter=12, tol=1e-3)
got = clisar.ImagingPlan((16, 16), device=dev, fft="vkfft", check_every=4, **kw).solve(data, masks)
one = [clisar.reconstruct(data[i], masks[i], device=dev, fft="vkfft", **kw) for i in range(3)]
out["batched_iterations_differ"] = sum(g.iterations != s.iterations for g, s in zip(got, one))
out["batched"] = max(rel(g.image, s.image) for g, s in zip(got, one))
print("RESULT", repr({k: float(v) for k, v in out.items()}))
"""


def test_fast_backprojection_sbr_and_batches_in_a_child(sim):
    """The interpolated back-projection with VkFFT, its transposed projection, the factorized
    form, the shooting-and-bouncing-rays tracer and batched solves on VkFFT's batched plans (the
    stopping state read every 4 iterations, against single solves) on the simulated GPU, with
    Oclgrind's memory, race and API checks but not its uninitialised-value check: its plugin
    crashes (a segmentation fault inside the simulator) on the factorized merge kernel and the
    tracer, and flags the projection's per-lane stores of
    values built from vector components, as it flags the compiler's stores above. So in a child
    process of its own, with a bounded wait; any Oclgrind report in its output fails."""
    import ast
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OCLGRIND_UNINITIALIZED"}
    r = subprocess.run([sys.executable, "-c", _FAST_BP_CHILD], capture_output=True, text=True, timeout=600, env=env,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert r.returncode == 0, r.stderr[-3000:]
    bad = oclgrind_errors(r.stderr)
    assert not bad, f"{len(bad)} Oclgrind report(s); the first:\n" + "\n\n".join(bad[:3])
    got = ast.literal_eval(r.stdout.split("RESULT", 1)[1].strip())
    want = {"backprojection", "projection", "sbr_single", "batched", "batched_iterations_differ"} | (
        {"factorized", "sbr_double"} if sim.fp64 else set())
    assert set(got) == want
    assert all(v < SINGLE for v in got.values()), got


@pytest.mark.parametrize("formation, method", [("polar", "rd"), ("polar", "iadmm"), ("backprojection", "rd")])
def test_formations(sim, pocl, small, clean, formation, method):
    geom, echo = small
    mask = np.random.default_rng(3).random(echo.shape[1]) > 0.3
    kw = dict(method=method, formation=formation, geometry=geom)
    if formation == "backprojection":  # the direct sum; the fast forms: the child test above
        kw.update(backprojection="exact")
    if method != "rd":
        kw.update(lam=0.05, max_iter=5, tol=0.0)
    got = clisar.reconstruct(echo.astype(np.complex64), mask, device=sim, **kw)
    want = clisar.reconstruct(echo.astype(np.complex64), mask, device=pocl, **kw)
    assert got.formation == formation and rel(got.image, want.image) < 10 * SINGLE


# ---------------------------------------------------------------------------------------------
# autofocus (PGA, minimum entropy, joint) and range alignment
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def blurred():
    m = n = 16
    freqs = 10e9 - 0.2e9 + 0.4e9 * np.arange(m) / m
    geom = clisar.turntable_poses(freqs, prf_hz=20.0, n_pulses=n, rotation_rate_rad_s=np.deg2rad(4.0),
                                  offsets_m=POINTS, warn_migration=False)
    echo = clisar.echo_from_poses(POINTS, np.ones(len(POINTS)), freqs, geom.los_m, geom.rotations, precision="double")
    hist = M.motion_history(geom, M.MotionErrors(phase_noise_rms_rad=0.5, quadratic_phase_rad=np.pi,
                                                 range_drift_m=(1.0,)), seed=5)
    bad = M.apply_motion_errors(echo, freqs, hist.residual_range_m, hist.phase_rad)
    return geom, bad


def test_autofocus_and_range_alignment_twins(sim, blurred, clean):
    """The device searches against their NumPy twins, as tests/test_autofocus.py does on PoCL
    (single precision: PGA's phase to 100·1e-4 rad, the entropy reached to 10·1e-4)."""
    _, bad = blurred
    mask = np.random.default_rng(2).random(bad.shape[1]) > 0.3
    for method in ("correlation", "entropy"):
        a1, s1 = AF.range_align_numpy(bad, mask, method)
        _, s2 = AF.range_align_device(bad, mask, method, device=sim, precision="single")
        ok = np.isfinite(s1)
        assert np.array_equal(ok, np.isfinite(s2)) and np.abs(s1[ok] - s2[ok]).max() < 1e-3, method
    _, p1, k1 = AF.pga_numpy(a1, mask)
    _, p2, k2 = AF.pga_device(a1, mask, device=sim, precision="single")
    ok = np.isfinite(p1)
    assert k1 == k2 and np.abs(np.angle(np.exp(1j * (p1[ok] - p2[ok])))).max() < 1e-2
    _, _, _, h1 = AF.entropy_autofocus_numpy(a1, mask, start=p1, iterations=4, tol_rad=0.0)
    _, _, _, h2 = AF.entropy_autofocus_device(a1, mask, start=p1, iterations=4, tol_rad=0.0, device=sim,
                                              precision="single")
    assert abs(h1[-1] - h2[-1]) <= 1e-3 * h1[-1]


@pytest.mark.parametrize("autofocus, method", [("pga", "rd"), ("entropy", "rd"), ("joint", "iadmm")])
def test_autofocus_in_reconstruct(sim, pocl, blurred, clean, autofocus, method):
    geom, bad = blurred
    full = np.ones(bad.shape[1], bool)
    kw = dict(method=method, geometry=geom, autofocus=autofocus, range_alignment="correlation")
    if method != "rd":
        kw.update(max_iter=5)
    got = clisar.reconstruct(bad.astype(np.complex64), full, device=sim, **kw)
    want = clisar.reconstruct(bad.astype(np.complex64), full, device=pocl, **kw)
    assert got.autofocus == autofocus and got.range_alignment == "correlation"
    assert np.abs(np.angle(np.exp(1j * (got.phase_estimate_rad - want.phase_estimate_rad)))).max() < 1e-2
    assert rel(got.image, want.image) < 1e-3
