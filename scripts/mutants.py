"""Mutation check: does the suite notice when a feature breaks?

    python scripts/mutants.py [--only NAME[,NAME...]] [--list] [--timeout S] [--out DIR]

Each mutant below is one deliberate break of the source (an exact text replaced by another: a
sign, a factor, a transpose, a deleted update) and the test files that should notice it. For
each mutant the script copies the working tree (tracked and untracked, not ignored files) to a
temporary folder, applies the one edit there, and runs those test files with ``pytest -x``
against the copy (``PYTHONPATH`` puts the copy's package first; the repository itself is never
modified). A test failure is **caught**; every test passing is **survived**; a pytest that
cannot run (a collection error, a timeout) is **error**. Before the mutants, the same test files
run on the unmodified copy, so that a mutant's failure is its own.

It writes ``bench/results/mutants-<machine>.md`` and ``.json`` (caught / survived per mutant, the
test that caught it, seconds) and exits 1 if any mutant survived or errored. A mutant whose
original text no longer occurs exactly once is reported as stale: the list follows the code.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class Mutant:
    """``path`` (relative to the repository) with ``old`` (occurring exactly once) replaced by
    ``new``; ``tests``: the test files (or node ids) that must fail; ``what``: the break."""

    name: str
    path: str
    old: str
    new: str
    tests: tuple
    what: str


M = Mutant
AFJ = "clisar/imaging/autofocus/joint.py"
AFA = "clisar/imaging/autofocus/align.py"
AFC = "clisar/imaging/autofocus/common.py"
IM = "clisar/imaging/calls.py"
EST = "clisar/imaging/estimation.py"
METHODS_PY = "clisar/imaging/methods.py"
BUILTIN_PY = "clisar/imaging/builtin.py"
LIN = "clisar/imaging/linear.py"
PIPE = "clisar/pipeline.py"
DET = "clisar/detection.py"

MUTANTS = (
    # -- the integration paths that once passed the whole suite when broken ----------------------
    M("joint-no-phase-update", AFJ, "        phi = new\n        if change < tol_rad:", "        if change < tol_rad:",
      ("tests/test_autofocus_paths.py",), "joint sparse estimation never updates its phase"),
    M("model-data-no-ifftshift", AFJ, "np.fft.fft2(np.fft.ifftshift(np.asarray(image, np.complex128)), norm=\"ortho\")",
      "np.fft.fft2(np.asarray(image, np.complex128), norm=\"ortho\")",
      ("tests/test_autofocus_paths.py",), "the joint fit's model data without its ifftshift"),
    M("range-correction-sign", AFA, "return (a * _ramp(a.shape[0], s)).astype(a.dtype)",
      "return (a * _ramp(a.shape[0], -s)).astype(a.dtype)",
      ("tests/test_autofocus_paths.py",), "the range correction applied with the opposite shift"),
    M("backprojection-autofocus-on-rd", EST, "(\"polar\" if formation in (\"polar\", \"backprojection\") else \"rd\")",
      "(\"polar\" if formation in (\"polar\",) else \"rd\")",
      ("tests/test_autofocus_paths.py",), "autofocus with formation=\"backprojection\" searched on the range-Doppler image"),
    M("polar-search-no-zero-start", EST, "start = _autofocus.pga_starts(start, obs)", "start = np.nan_to_num(start)",
      ("tests/test_autofocus_paths.py",), "the polar search without its zero start where pulses are missing"),
    # the table's "adds the range estimate instead of subtracting it": the estimate had no place in
    # the phase truth (the alignment's envelope ramp is zero at f_0), so the break is putting it back
    M("alignment-score-uses-estimate", PIPE, "    dr = sim.motion.residual_range_m\n",
      "    dr = sim.motion.residual_range_m\n    if res.range_estimate_m is not None:\n"
      "        dr = dr - np.nan_to_num(res.range_estimate_m)\n",
      ("tests/test_pipeline_paths.py",), "the phase truth of an aligned run takes the range estimate off the carrier"),
    M("optics-los-not-transposed", PIPE, "np.einsum(\"nji,nj->ni\", geom.rotations, geom.los_m)",
      "np.einsum(\"nij,nj->ni\", geom.rotations, geom.los_m)",
      ("tests/test_pipeline_paths.py",), "physical-optics facets in a scene fed R·l instead of Rᵀ·l"),
    M("orbit-error-axes-swapped", "clisar/motion.py",
      "np.array([errors.along_track_error_m, errors.radial_error_m, errors.cross_track_error_m])",
      "np.array([errors.along_track_error_m, errors.cross_track_error_m, errors.radial_error_m])",
      ("tests/test_pipeline_paths.py",), "radial and cross-track orbit errors swapped"),
    M("model-objective-cross-term-halved", LIN, "- 2 * float(np.vdot(x, aty).real) + y2)",
      "- float(np.vdot(x, aty).real) + y2)",
      ("tests/test_model_solvers.py",), "the polar/exact objective's cross term halved"),
    M("model-auto-lambda-ln2", LIN, "sigma = float(np.median(np.abs(aty))) / math.sqrt(math.log(2.0))",
      "sigma = float(np.median(np.abs(aty))) / math.sqrt(math.log(2.0)) * math.log(2.0)",
      ("tests/test_model_solvers.py",), "λ = \"auto\" on the polar/exact models scaled by ln 2"),
    M("manifest-hashes-the-name", "clisar/outputs.py", "\"sha256\": hashlib.sha256(data).hexdigest()",
      "\"sha256\": hashlib.sha256(name.encode()).hexdigest()",
      ("tests/test_pipeline_paths.py",), "the outputs manifest's SHA-256 over the file name, not the bytes"),
    # -- more of the same kind, across the data path ----------------------------------------------
    M("orbit-velocity-error-sign", "clisar/motion.py", "           + t[:, None] * np.asarray(errors.velocity_error_m_s",
      "           - t[:, None] * np.asarray(errors.velocity_error_m_s",
      ("tests/test_pipeline_paths.py", "tests/test_motion.py"), "the orbit's velocity error applied backwards in time"),
    M("orbit-along-track-reversed", "clisar/motion.py", "np.stack([np.cross(c, r), r, c], axis=-2)",
      "np.stack([np.cross(r, c), r, c], axis=-2)",
      ("tests/test_pipeline_paths.py", "tests/test_motion.py"), "the along-track axis points backwards (r × c for c × r)"),
    M("motion-range-error-sign", "clisar/motion.py", "    cyc = -2.0 * np.multiply.outer(f,", "    cyc = 2.0 * np.multiply.outer(f,",
      ("tests/test_motion.py", "tests/test_pipeline_paths.py", "tests/test_autofocus_paths.py"),
      "a residual range error applied with the wrong sign of its carrier phase"),
    M("link-wavelength-not-squared", "clisar/link.py", "+ 2 * g + 20 * math.log10(lam) -", "+ 2 * g + 10 * math.log10(lam) -",
      ("tests/test_link_optics.py",), "the radar equation with λ for λ²"),
    M("link-range-cubed", "clisar/link.py", "+ 10 * np.log10(s) - 40 * np.log10(r)", "+ 10 * np.log10(s) - 30 * np.log10(r)",
      ("tests/test_link_optics.py",), "the radar equation with R³ for R⁴"),
    M("link-gain-not-squared", "clisar/link.py", "eta * (math.pi * d / lam) ** 2)", "eta * (math.pi * d / lam))",
      ("tests/test_link_optics.py",), "a circular aperture's gain with πD/λ for (πD/λ)²"),
    M("optics-device-amplitude-factor", "clisar/optics.py", "real(math.sqrt(4 * math.pi) / lam)",
      "real(math.sqrt(2 * math.pi) / lam)", ("tests/test_link_optics.py",),
      "the device's physical-optics amplitude with √(2π)/λ for √(4π)/λ"),
    M("optics-rcs-one-way-phase", "clisar/optics.py", "phase = np.exp(-1j * (4 * math.pi / lam) * (l_hat @ geo",
      "phase = np.exp(-1j * (2 * math.pi / lam) * (l_hat @ geo", ("tests/test_link_optics.py",),
      "the facets' interference in physical_optics_rcs with the one-way phase"),
    M("metrics-entropy-in-bits", "clisar/metrics.py", "return float(-(nz * np.log(nz)).sum())",
      "return float(-(nz * np.log2(nz)).sum())", ("tests/test_metrics.py",), "entropy in bits, not nats"),
    M("metrics-contrast-of-magnitudes", "clisar/metrics.py", "    return float(i.std() / mean)\n",
      "    return float(np.sqrt(i).std() / np.sqrt(i).mean())\n", ("tests/test_metrics.py",),
      "contrast of |X| instead of |X|²"),
    M("soft-threshold-halved", LIN, "return np.where(mag > thr, v * (1 - thr / mag), 0)",
      "return np.where(mag > thr, v * (1 - 0.5 * thr / mag), 0)", ("tests/test_model_solvers.py",),
      "the model solvers' soft threshold at half of λ·step"),
    M("pipeline-mask-not-applied", PIPE, "    observed = np.where(mask, received, 0)\n", "    observed = received\n",
      ("tests/test_pipeline.py", "tests/test_pipeline_paths.py"), "the missing pulses keep their echo"),
    M("alignment-subbin-sign", AFC, "return float(k + (0.5 * (a - d) / den", "return float(k - (0.5 * (a - d) / den",
      ("tests/test_autofocus_paths.py",), "the alignment's sub-bin refinement with the wrong sign (host code both engines share)"),
    M("detrend-slope-sign", AFC, "out[idx] = y - y.mean() - t * (", "out[idx] = y - y.mean() + t * (",
      ("tests/test_autofocus_paths.py",), "detrend_phase adds the fitted slope instead of removing it"),
    M("mean-slope-sign", AFC, "return 2 * np.pi * peak_lag(c, int(np.argmax(c))) / big",
      "return -2 * np.pi * peak_lag(c, int(np.argmax(c))) / big", ("tests/test_autofocus_paths.py",), "the phasors' mean slope with the wrong sign"),
    M("without-shift-ramp-sign", AFC, "ramp = np.exp(-1j * b * np.arange(v.size))", "ramp = np.exp(1j * b * np.arange(v.size))",
      ("tests/test_autofocus_paths.py",), "the estimate's linear phase added instead of dropped"),
    M("phase-difference-slope-sign", AFC, "e = e * np.exp(-1j * _mean_slope(e) * np.arange(e.size))",
      "e = e * np.exp(1j * _mean_slope(e) * np.arange(e.size))", ("tests/test_autofocus_paths.py",), "the phase metric's slope removal with the wrong sign"),
    M("phase-update-conjugate", AFJ, "z = (np.conj(model) * y).sum(axis=0)", "z = (model * np.conj(y)).sum(axis=0)",
      ("tests/test_autofocus_paths.py",), "the joint phase update with the conjugate on the data"),
    M("phase-update-axis", AFJ, "z = (np.conj(model) * y).sum(axis=0)", "z = (np.conj(model) * y).sum(axis=1)",
      ("tests/test_autofocus_paths.py",), "the joint phase update summed over pulses instead of frequencies"),
    M("model-data-unnormalised", AFJ, "np.fft.ifftshift(np.asarray(image, np.complex128)), norm=\"ortho\")",
      "np.fft.ifftshift(np.asarray(image, np.complex128)), norm=\"backward\")", ("tests/test_autofocus_paths.py",),
      "the joint fit's model data without the unitary scaling"),
    M("range-ramp-sign", AFA, "return np.exp(2j * np.pi * np.multiply.outer(np.arange(m), shifts_bins) / m)",
      "return np.exp(-2j * np.pi * np.multiply.outer(np.arange(m), shifts_bins) / m)", ("tests/test_autofocus_paths.py",),
      "the range ramp moves profiles toward higher range"),
    M("orbit-frame-rows-swapped", "clisar/motion.py", "np.stack([np.cross(c, r), r, c], axis=-2)",
      "np.stack([np.cross(c, r), c, r], axis=-2)", ("tests/test_pipeline_paths.py",), "the orbit frame's radial and cross-track rows swapped"),
    M("orbit-prediction-from-first-pulse", "clisar/motion.py", "pred = d - d[int(np.argmin(np.abs(t)))]", "pred = d - d[0]",
      ("tests/test_pipeline_paths.py",), "the prediction error counted from the first pulse, not the CPI centre"),
    M("uncorrected-not-registered", PIPE, "raw = _scores(unc, ref, truth, _scored_image(unc, ref, True))",
      "raw = _scores(unc, ref, truth, _scored_image(unc, ref, False))",
      ("tests/test_pipeline_paths.py",), "the uncorrected image scored unregistered beside a registered estimate"),
    M("estimate-never-registered", PIPE, "img = _scored_image(res, ref, estimating)",
      "img = _scored_image(res, ref, False)", ("tests/test_pipeline_paths.py",), "the estimated image scored unregistered"),
    M("everything-registered", PIPE, "img = _scored_image(res, ref, estimating)",
      "img = _scored_image(res, ref, True)", ("tests/test_pipeline_paths.py",), "images of runs without estimation registered too"),
    M("registration-only-with-phase", PIPE, "img = _scored_image(res, ref, estimating)",
      "img = _scored_image(res, ref, res.phase_estimate_rad is not None)", ("tests/test_pipeline_paths.py",),
      "the old rule: only images with a phase estimate registered"),
    M("score-ignores-registered", PIPE, "    if registered and reference is not None and np.any(reference):",
      "    if False:", ("tests/test_pipeline_paths.py",), "score(registered=True) does not register"),
    M("optics-at-lowest-frequency", PIPE, "amps = optics.facet_amplitudes(body, scat.face_index, los_body, C_M_S / r.carrier_hz,",
      "amps = optics.facet_amplitudes(body, scat.face_index, los_body, C_M_S / (r.carrier_hz - 0.5 * r.bandwidth_hz),",
      ("tests/test_pipeline_paths.py",), "a scene's physical-optics amplitudes at the lowest frequency, not the band centre"),
    M("phase-truth-at-highest-frequency", PIPE, "- 4 * np.pi * sim.freqs_hz[0] * np.nan_to_num(dr) / C_M_S",
      "- 4 * np.pi * sim.freqs_hz[-1] * np.nan_to_num(dr) / C_M_S", ("tests/test_pipeline_paths.py",), "the phase truth's carrier at the highest frequency"),
    M("manifest-size-of-the-name", "clisar/outputs.py", "entries.append({\"name\": name, \"bytes\": len(data),",
      "entries.append({\"name\": name, \"bytes\": len(name),", ("tests/test_pipeline_paths.py",), "the manifest's sizes of the names, not the files"),
    M("polar-carrier-conjugated", "clisar/imaging/polar.py",
      "c = np.asarray(s)[self.d].astype(np.complex128) * self.carrier * self.scale",
      "c = np.asarray(s)[self.d].astype(np.complex128) * np.conj(self.carrier) * self.scale", ("tests/test_model_solvers.py",),
      "the polar model's carrier conjugated in one direction"),
    M("polar-normal-doubled", "clisar/imaging/polar.py", "np.full(self.count, self.scale ** 2)",
      "np.full(self.count, 2 * self.scale ** 2)", ("tests/test_model_solvers.py",), "the polar normal operator's weights doubled"),
    M("polar-k-axes-swapped", "clisar/imaging/polar.py",
      "return np.outer(k2, np.einsum(\"ni,ni->n\", lhat, a)), np.outer(k2, np.einsum(\"ni,ni->n\", lhat, b))",
      "return np.outer(k2, np.einsum(\"ni,ni->n\", lhat, b)), np.outer(k2, np.einsum(\"ni,ni->n\", lhat, a))", ("tests/test_model_solvers.py",),
      "the polar k-space axes swapped"),
    M("exact-adjoint-conjugated", "clisar/imaging/exact.py", "return self.scale * self.count * img",
      "return self.scale * self.count * np.conj(img)", ("tests/test_model_solvers.py",), "the exact model's adjoint conjugated"),
    M("exact-scale", "clisar/imaging/exact.py", "self.scale = 1.0 / math.sqrt(m * n)", "self.scale = 1.0 / math.sqrt(m * n * 2)",
      ("tests/test_model_solvers.py",), "the exact model's normalisation off by √2"),
    M("model-admm-threshold", LIN, "z_new = _soft(v, lam / rho)", "z_new = _soft(v, lam * rho)", ("tests/test_model_solvers.py",),
      "the model ADMM's threshold λ·ρ for λ/ρ"),
    M("model-fista-threshold", LIN, "x_new = _soft(v - step * (tv - aty), step * lam)", "x_new = _soft(v - step * (tv - aty), lam)",
      ("tests/test_model_solvers.py",), "the model FISTA's threshold without the step"),
    M("model-auto-lambda-pixels", LIN, "_rules.auto_lam(sigma, aty.size,", "_rules.auto_lam(sigma, aty.shape[0],", ("tests/test_model_solvers.py",),
      "the model λ rule counting rows, not pixels"),
    M("model-cg-residual-sign", LIN, "r = rhs - ax - rho * x", "r = rhs - ax + rho * x", ("tests/test_model_solvers.py",),
      "the model ADMM's CG residual with the wrong sign of ρ·x"),
    M("fista-momentum", LIN, "v = x_new + ((t - 1) / t_new) * (x_new - x)", "v = x_new + (t / t_new) * (x_new - x)", ("tests/test_model_solvers.py",),
      "FISTA's momentum t/t' for (t − 1)/t'"),
    M("model-power-margin", LIN, "return 1.1 * max(lam, 1e-30)", "return 0.9 * max(lam, 1e-30)", ("tests/test_model_solvers.py",),
      "the step's Lipschitz estimate below ‖A‖² (no 10 % margin)"),
    M("auto-lambda-log-not-rooted", "clisar/imaging/rules.py",
      "return factor * math.sqrt(math.log(max(n, 2))) * scale_psi", "return factor * math.log(max(n, 2)) * scale_psi",
      ("tests/test_model_solvers.py", "tests/test_robust.py", "tests/test_imaging.py"), "the λ rule with ln N for √(ln N)"),
    M("model-noise-scale-dropped", IM, "noise_scale=sigma, penalty=call.rule,", "penalty=call.rule,", ("tests/test_model_solvers.py",),
      "the model solvers' result without the noise scale their λ rule used"),
    # the method registry, the plug-in problem, sparse Bayesian learning and the estimation stage
    M("registry-loss-unchecked", IM, "    if loss in spec.losses:\n        return\n", "    return\n",
      ("tests/test_robust.py", "tests/test_plugins.py"), "a loss the method does not declare let through"),
    M("plugin-forward-unmasked", METHODS_PY, 'return np.where(d, np.fft.fft2(np.asarray(x, np.complex128), norm="ortho"), 0)',
      'return np.fft.fft2(np.asarray(x, np.complex128), norm="ortho")', ("tests/test_plugins.py",),
      "a plug-in's forward operator without the mask"),
    M("plugin-never-converges", METHODS_PY, "            self.converged = True\n            return True\n",
      "            self.converged = True\n            return False\n", ("tests/test_plugins.py",),
      "a plug-in's record() not stopping at its tolerance"),
    M("plugin-device-adjoint-unmasked", METHODS_PY, "        w = r * mask\n", "        w = r.copy(queue=ops.queue)\n",
      ("tests/test_registry.py",), "a device plug-in's adjoint without the mask"),
    M("sbl-alpha-without-variance", "clisar/imaging/sbl.py", "gamma = np.abs(mu) ** 2 + sigma + b",
      "gamma = np.abs(mu) ** 2 + b", ("tests/test_sbl.py",), "SBL's α update without the posterior variance"),
    M("sbl-noise-rule-unscaled", BUILTIN_PY, "return max(sigma * sigma * prob.d.size / max(n_obs, 1),",
      "return max(sigma * sigma,", ("tests/test_registry.py",), "SBL's noise variance without the N/n_obs of the back-projection"),
    M("estimate-range-in-bins", IM, "range_estimate_m=est.range_estimate_m * cell)", "range_estimate_m=est.range_estimate_m)",
      ("tests/test_autofocus_paths.py",), "the range estimate left in bins where the axes are metres"),
    # radar-equation defaults and stepped-frequency timing
    M("duty-cycle-ignored", "clisar/link.py", "else 1.0 / (radar.prf_hz * radar.n_freqs) * radar.duty_cycle",
      "else 1.0 / (radar.prf_hz * radar.n_freqs)", ("tests/test_radar_defaults.py",),
      "the default pulse as the whole frequency step (a 100 % duty cycle)"),
    M("stepped-interval-doubled", "clisar/pipeline.py", "step = r.step_interval_s or 1.0 / (r.prf_hz * r.n_freqs)",
      "step = r.step_interval_s or 2.0 / (r.prf_hz * r.n_freqs)", ("tests/test_stepped.py",),
      "the scene's default step interval twice 1/(PRF·M)"),
    # impulse-response measures
    M("irw-at-quarter-power", "clisar/metrics.py", "    half = 0.5 * power[i]\n", "    half = 0.25 * power[i]\n",
      ("tests/test_impulse_response.py",), "the impulse-response width at −6 dB instead of −3 dB"),
    M("irw-band-wrapped", "clisar/metrics.py", "er = np.exp(2j * np.pi * np.outer(p, np.arange(r)) / r)",
      "er = np.exp(2j * np.pi * np.outer(p, np.fft.fftfreq(r) * r) / r)", ("tests/test_impulse_response.py",),
      "the range interpolation reading the echo's band as symmetric (its upper half wrapped)"),
    M("admm-dual-not-rescaled", "clisar/imaging/admm.py", "            u = u * (rho / new)\n", "            u = u * (new / rho)\n",
      ("tests/test_imaging.py", "tests/test_robust.py"), "the scaled dual not rescaled when the penalty changes"),
    M("admm-penalty-rule-inverted", "clisar/imaging/admm.py", "            return min(rho * self.tau, self.rho_max)",
      "            return min(rho / self.tau, self.rho_max)", ("tests/test_imaging.py", "tests/test_robust.py"),
      "the residual-balancing rule lowers the penalty where it should raise it"),
    M("rd-window-along-one-axis", "clisar/imaging/rd.py", "w[:m, :n] = np.outer(window(name, m), window(name, n))",
      "w[:m, :n] = np.outer(window(name, m), np.ones(n))", ("tests/test_imaging.py",),
      "range-Doppler's window applied over frequencies only"),
    M("link-4pi-squared", "clisar/link.py", "- 30 * math.log10(4 * math.pi)\n", "- 20 * math.log10(4 * math.pi)\n",
      ("tests/test_link_optics.py",), "the radar equation with (4π)² for (4π)³"),
    M("link-pulse-width-per-burst", "clisar/link.py", "else 1.0 / (radar.prf_hz * radar.n_freqs)", "else 1.0 / radar.prf_hz",
      ("tests/test_link_optics.py",), "the default pulse width one burst, not one step"),
    M("optics-los-sign", "clisar/optics.py", "l_hat = -d / np.linalg.norm(d, axis=1, keepdims=True)",
      "l_hat = d / np.linalg.norm(d, axis=1, keepdims=True)", ("tests/test_link_optics.py", "tests/test_pipeline_paths.py"),
      "physical_optics_rcs looks from behind (target → radar)"),
    # detection: the CFAR, its scores against the truth, and the point targets' measures in a run
    M("cfar-alpha-asymptotic", DET, "        alpha = n * np.expm1(-math.log(pfa) / n)\n",
      "        alpha = -math.log(pfa) + 0 * n\n", ("tests/test_detection.py",),
      "the CA-CFAR factor −ln pfa of a known noise level, not n·(pfa^(−1/n) − 1)"),
    M("cfar-alpha-swapped", DET, "        alpha = n * np.expm1(-math.log(pfa) / n)\n",
      "        alpha = np.expm1(-math.log(pfa) * n) / n\n", ("tests/test_detection.py",),
      "the CA-CFAR factor with n and 1/n swapped, (pfa^(−n) − 1)/n"),
    M("cfar-no-guard-cells", DET, "    ring = _ring_sum(p, guard, train, mode)\n"
      "    n = np.rint(_ring_sum(np.ones(p.shape), guard, train, mode)).astype(np.int64)\n",
      "    ring = _ring_sum(p, 0, guard + train, mode)\n"
      "    n = np.rint(_ring_sum(np.ones(p.shape), 0, guard + train, mode)).astype(np.int64)\n",
      ("tests/test_detection.py",), "the guard cells in the training ring (only the cell under test left out)"),
    M("cfar-edges-full-count", DET, "    n = np.rint(_ring_sum(np.ones(p.shape), guard, train, mode)).astype(np.int64)\n",
      "    n = np.full(p.shape, outer * outer - (2 * guard + 1) ** 2)\n", ("tests/test_detection.py",),
      "the ring cut by an edge averaged over the whole ring's count (zeros outside the image)"),
    M("association-off-by-one", DET, "        found = (d <= radius).any(axis=1)\n", "        found = (d < radius).any(axis=1)\n",
      ("tests/test_detection.py",), "a truth scatterer found only by a peak closer than the association radius"),
    M("false-alarm-radius-off-by-one", DET, "size=2 * radius + 1, mode=\"constant\"",
      "size=2 * radius + 3, mode=\"constant\"", ("tests/test_detection.py",),
      "a detection two cells off the target not counted as a false alarm"),
    M("impulse-report-axes-swapped", PIPE, "\"irw_range_m\": ir.irw_range_m, \"irw_cross_range_m\": ir.irw_cross_range_m,",
      "\"irw_range_m\": ir.irw_cross_range_m, \"irw_cross_range_m\": ir.irw_range_m,",
      ("tests/test_pipeline.py::test_turntable_point_targets_land_on_predicted_cells",),
      "a run's point targets reported with range and cross-range IRW swapped"),
    M("impulse-position-swapped", PIPE, "(t.range_m, t.cross_range_m), extent_cells=IMPULSE_EXTENT_CELLS)",
      "(t.cross_range_m, t.range_m), extent_cells=IMPULSE_EXTENT_CELLS)",
      ("tests/test_pipeline.py::test_turntable_point_targets_land_on_predicted_cells",),
      "each point target measured at (cross-range, range) instead of (range, cross-range)"),
    M("sweep-without-pd", "clisar/sweeps/store.py", "\"lam\", \"lam_rel\", \"pd\", \"false_alarms\",",
      "\"lam\", \"lam_rel\", \"false_alarms\",",
      ("tests/test_sweep.py::test_two_workers_finish_every_case_into_one_table",), "results.csv without the pd column"),
    M("fastbp-lagrange-weight", "clisar/imaging/fastbp.py", "(f + 1) * (f - 1) * (f - 2) / 2,",
      "(f + 1) * (f - 1) * (f - 2) / 3,", ("tests/test_fastbp.py",), "a weight of the twin's Lagrange cubic off"),
    M("fastbp-twin-carrier-bin", "clisar/imaging/fastbp.py", "    k2c = k2[k2.size // 2]\n", "    k2c = k2[k2.size // 2 + 1]\n",
      ("tests/test_fastbp.py",), "the twin's carrier phase at the frequency next to the profile's baseband centre"),
    M("fastbp-device-carrier-bin", "clisar/imaging/fastbp.py", "float(k2[k2.size // 2]), out.data)",
      "float(k2[k2.size // 2 - 1]), out.data)", ("tests/test_fastbp.py",),
      "the kernel's carrier phase at the frequency next to the profile's baseband centre"),
    M("fastbp-kernel-no-curvature", "kernels/fastbp.cl", "half_curv = (real)(0.5 * (1.0 - gx_ * gx_) / e_)",
      "half_curv = (real)(0.0 * (1.0 - gx_ * gx_) / e_)", ("tests/test_fastbp.py",),
      "the kernel's Taylor form along a block without its curvature term"),
    M("fastbp-kernel-sinc-sign", "kernels/fastbp.cl", "((j & 1) ? (realv)(-1) : (realv)(1))",
      "((j & 1) ? (realv)(1) : (realv)(-1))", ("tests/test_fastbp.py",), "the kernel's sinc taps with alternate signs flipped"),
    M("fastbp-projection-carrier-unconjugated", "clisar/imaging/fastbp.py", "c = x[sl][None, :] * np.conj(carrier)",
      "c = x[sl][None, :] * carrier", ("tests/test_fastbp.py",),
      "the twin's projection with the back-projection's carrier instead of its conjugate"),
    M("fastbp-kernel-projection-sign", "kernels/fastbp.cl", "ci = xi * c - xr * sn", "ci = xi * c + xr * sn",
      ("tests/test_fastbp.py",), "the projection kernel's carrier applied with the wrong sign on one part"),
    M("ffbp-kernel-leaf-phase-sign", "kernels/ffbp.cl", "phasor4(k2c * (dr - rho), &c, &sn);",
      "phasor4(k2c * (rho - dr), &c, &sn);", ("tests/test_ffbp.py",),
      "the leaf kernel's carrier removed with the wrong sign"),
    M("ffbp-kernel-merge-remodulation", "kernels/ffbp.cl", "phasor4(k2c * (rc - ref), &c, &sn);",
      "phasor4(k2c * (ref - rc), &c, &sn);", ("tests/test_ffbp.py",),
      "a child re-modulated to its parent's frame with the wrong sign"),
    M("ffbp-twin-inverse-frame", "clisar/imaging/ffbp.py", "return alpha * dr - xi * dx, alpha * dx + xi * dr",
      "return alpha * dr + xi * dx, alpha * dx + xi * dr", ("tests/test_ffbp.py",),
      "the twin's inverse of the node coordinates with ê mirrored"),
    M("ffbp-sampling-below-nyquist", "clisar/imaging/ffbp.py", "d_rho = 1.0 / (2.0 * upsample * f_rho)",
      "d_rho = 1.0 / (upsample * f_rho)", ("tests/test_ffbp.py",),
      "the sub-images sampled along ρ at half the rate their spectrum needs"),
    M("ffbp-scene-solver-accepted", "clisar/scene/validation.py",
      'if form == "backprojection" and im.backprojection == "factorized":\n                raise',
      'if form == "backprojection" and im.backprojection == "factorised":\n                raise',
      ("tests/test_ffbp.py",), "a scene asking a sparse solver for the factorized adjoint accepted"),
    M("cphd-antenna-mirrored", "clisar/formats/_nga.py", "arp = srp - body_los @ m_rot.T",
      "arp = srp + body_los @ m_rot.T", ("tests/test_sarpy_io.py",),
      "the CPHD antenna positions on the wrong side of the scene reference point"),
    M("cphd-read-half-step", "clisar/formats/cphd.py", "freqs = sc0[0] + np.arange(m) * float(pvp[\"SCSS\"][0])",
      "freqs = sc0[0] + (np.arange(m) + 0.5) * float(pvp[\"SCSS\"][0])", ("tests/test_sarpy_io.py",),
      "a CPHD file's frequencies read half a step off"),
    M("labelled-image-axes-swapped", "clisar/formats/labelled.py",
      '_ECHO, _IMAGE, _VEC = ("frequency", "pulse"), ("range", "cross_range")',
      '_ECHO, _IMAGE, _VEC = ("frequency", "pulse"), ("cross_range", "range")', ("tests/test_labelled.py",),
      "the labelled images with range and cross-range swapped"),
    M("sbr-kernel-mirror-factor", "kernels/sbr.cl",
      "inline real3 mirror(real3 x, real3 n) { return x - 2 * dot(x, n) * n; }",
      "inline real3 mirror(real3 x, real3 n) { return x - 1 * dot(x, n) * n; }", ("tests/test_sbr.py",),
      "the device tracer's mirror reflection off by a factor (a direction and field not reflected)"),
    M("sbr-kernel-tube-no-obliquity", "kernels/sbr.cl", "    const real area = dx * dy / fabs(kn);",
      "    const real area = dx * dy;", ("tests/test_sbr.py",),
      "the exit footprint of a ray tube without its 1/cos of the incidence"),
    M("sbr-twin-field-sign", "clisar/sbr.py", "e_h[alive], e_v[alive] = -mirror(e_h[alive]), -mirror(e_v[alive])",
      "e_h[alive], e_v[alive] = mirror(e_h[alive]), -mirror(e_v[alive])", ("tests/test_sbr.py",),
      "the twin's PEC reflection of the H field without its sign flip"),
    M("bpforms-auto-inverted", "clisar/imaging/bpforms.py", "kernel) <= _fast.AUTO_MAX_ERROR",
      "kernel) >= _fast.AUTO_MAX_ERROR",
      ("tests/test_fastbp.py",), "backprojection=\"auto\" taking the exact form where the fast one is within its bound"),
    # -- imaging plans and batched solves ------------------------------------------------------------
    M("batch-no-freeze", "kernels/imaging.cl", "    if (state[p * NSTATE + ST_ACTIVE] == 0)",
      "    if (state[p * NSTATE + ST_ACTIVE] < 0)", ("tests/test_plan.py",),
      "batched kernels that keep updating a problem after it stopped"),
    M("batch-shared-first-mask", "kernels/imaging.cl", "    D += (size_t)dstride * p;\n    const real a = kp[KP_A]",
      "    const real a = kp[KP_A]", ("tests/test_plan.py",), "the ADMM x-update of every problem with the first problem's mask"),
    M("batch-dual-test-no-rho", "kernels/imaging.cl", "s <= tol * rho * nu + fl;", "s <= tol * nu + fl;",
      ("tests/test_plan.py",), "the batched ADMM's dual stopping test without its penalty factor"),
    M("batch-rescale-sign", "kernels/imaging.cl", "        W[e] += ((real)1 - kappa) * u;", "        W[e] += (kappa - (real)1) * u;",
      ("tests/test_plan.py",), "the x-update input not following a rescaled dual (W = Z - kappa U)"),
    M("batch-fista-momentum", "kernels/imaging.cl", "    q[KP_BETA] = (real)((t - (acc)1) / t_next);",
      "    q[KP_BETA] = (real)(t / t_next);", ("tests/test_plan.py",), "FISTA's momentum (t - 1)/t' off by one in batches"),
    M("batch-host-fft-last-run", "clisar/imaging/batch.py", "    stops = np.concatenate([idx[cuts], [idx[-1]]]) + 1",
      "    stops = np.concatenate([idx[cuts], [idx[-1]]])", ("tests/test_plan.py",),
      "the host FFT skipping the last problem of each run of active problems"),
    M("plan-truth-of-first-problem", "clisar/imaging/plan.py", "truth=call.truth if truths[i] is None else truths[i], callback=None)",
      "truth=call.truth if truths[0] is None else truths[0], callback=None)", ("tests/test_plan.py",),
      "every problem of a batch scored against the first problem's truth"),
    M("plan-pulse-masks-shared", "clisar/imaging/plan.py", "        return [mk[i] for i in range(b)]",
      "        return [mk[0] for i in range(b)]", ("tests/test_plan.py",), "(B, N) per-problem pulse masks read as one"),
)


# ---------------------------------------------------------------------------------------------
def _copy_tree(dst: Path) -> None:
    """The working tree as git sees it (tracked, and untracked but not ignored) into ``dst``."""
    files = subprocess.run(["git", "ls-files", "-z", "-co", "--exclude-standard"], cwd=ROOT, check=True,
                           capture_output=True).stdout.split(b"\0")
    for raw in files:
        if not raw:
            continue
        rel = raw.decode()
        src = ROOT / rel
        if not src.is_file():  # deleted but still tracked
            continue
        out = dst / rel
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, out)


def _pytest(copy: Path, tests: tuple, timeout_s: float) -> tuple[str, str, float]:
    """Run ``tests`` in ``copy``; (outcome "passed" / "failed" / "error", first failing test, s).
    The child runs in its own process group, killed whole on a timeout."""
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-m", "not large", *tests]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=copy, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return "error", f"timed out after {timeout_s:.0f} s", time.perf_counter() - t0
    dt = time.perf_counter() - t0
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", out, re.M)
    if proc.returncode == 0:
        return "passed", "", dt
    if proc.returncode == 1 and failed:
        return "failed", failed[0], dt
    tail = " | ".join(out.strip().splitlines()[-3:])
    return "error", f"pytest exit {proc.returncode}: {tail}", dt


def _check_imports_package_from(copy: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(copy))
    where = subprocess.run([sys.executable, "-c", "import clisar; print(clisar.__file__)"], cwd=copy, env=env,
                           capture_output=True, text=True, check=True).stdout.strip()
    if not Path(where).resolve().is_relative_to(copy.resolve()):
        raise SystemExit(f"mutants: the copy's package is not the one imported ({where}); is clisar installed "
                         "other than in editable mode?")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated mutant names (default: all)")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per pytest run (default 900)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"), help="folder for the report")
    args = ap.parse_args(argv)
    chosen = list(MUTANTS)
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = sorted(set(names) - {m.name for m in MUTANTS})
        if unknown:
            ap.error(f"--only: unknown mutant(s) {', '.join(unknown)}; see --list")
        chosen = [m for m in MUTANTS if m.name in names]
    if args.list:
        for m in chosen:
            print(f"{m.name:<40} {m.path:<32} {m.what}")
        return 0
    stale = [m for m in chosen if (ROOT / m.path).read_text().count(m.old) != 1]
    rows = []
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="clisar-mutants-") as tmp:
        copy = Path(tmp) / "tree"
        _copy_tree(copy)
        _check_imports_package_from(copy)
        baseline = sorted({t for m in chosen if m not in stale for t in m.tests})
        outcome, first, dt = _pytest(copy, tuple(baseline), args.timeout)
        print(f"baseline ({len(baseline)} test files): {outcome} in {dt:.0f} s {first}", flush=True)
        if outcome != "passed":
            print("mutants: the unmodified tree does not pass its tests; fix that first", file=sys.stderr)
            return 2
        for m in chosen:
            if m in stale:
                rows.append({"name": m.name, "path": m.path, "what": m.what, "result": "stale", "by": "", "s": 0.0})
                print(f"{m.name:<40} STALE (its text no longer occurs exactly once in {m.path})", flush=True)
                continue
            target = copy / m.path
            original = target.read_text()
            target.write_text(original.replace(m.old, m.new, 1))
            try:
                outcome, first, dt = _pytest(copy, m.tests, args.timeout)
            finally:
                target.write_text(original)
            result = {"failed": "caught", "passed": "survived"}.get(outcome, "error")
            rows.append({"name": m.name, "path": m.path, "what": m.what, "result": result, "by": first, "s": round(dt, 1)})
            print(f"{m.name:<40} {result.upper():<9} {dt:6.0f} s  {first}", flush=True)
    total = time.perf_counter() - t_start
    counts = {k: sum(r["result"] == k for r in rows) for k in ("caught", "survived", "error", "stale")}
    _write(Path(args.out), rows, counts, total)
    print(f"{counts['caught']} caught, {counts['survived']} survived, {counts['error']} errors, "
          f"{counts['stale']} stale, {total:.0f} s")
    return 0 if counts["caught"] == len(rows) else 1


def _write(out: Path, rows: list, counts: dict, total_s: float) -> None:
    """bench/results/mutants-<machine>.{json,md}, with the benchmarks' provenance and writer (the
    suite ran on the default device, which names the machine as in every results file)."""
    sys.path.insert(0, str(ROOT / "bench"))
    import _common

    import clisar

    dev = clisar.get_device(None)
    meta = {**_common.provenance(dev), "total_s": round(total_s, 1), **counts}
    md = ["# Mutation check (`python scripts/mutants.py`)\n", *_common.provenance_lines(meta),
          f"- {counts['caught']} caught, {counts['survived']} survived, {counts['error']} errors, {counts['stale']} stale "
          f"of {len(rows)} mutants, {total_s:.0f} s. Each mutant is one edit of the source; caught: a test of the "
          "files it names failed (the first one shown).\n",
          "| mutant | file | break | result | caught by | s |", "|---|---|---|---|---|---:|"]
    for r in rows:
        md.append(f"| {r['name']} | `{r['path']}` | {r['what']} | {r['result']} | `{r['by']}` | {r['s']:.0f} |")
    _common.RESULTS = out
    json_path, md_path = _common.write("mutants", dev, _common.jsonable(meta), rows, "\n".join(md) + "\n")
    print(f"wrote {md_path} and {json_path.name}")


if __name__ == "__main__":
    sys.exit(main())
