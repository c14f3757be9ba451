"""Run outputs: data files (.npz, .mat, and the formats of :mod:`clisar.formats`), figures (PNG),
report.json / report.md, resolved scene.

The only layer (with the CLI) that plots. The folder is written as one transaction
(:mod:`clisar.outputs`): an existing non-empty folder is refused unless ``force``, and a failure
or an interrupt leaves the previous outputs.
"""

from __future__ import annotations

import datetime
import io
import json
import math
import platform
from typing import TYPE_CHECKING

import numpy as np

from . import formats, plotting
from ._io import json_number
from .plotting import png_bytes, pyplot, target_limits
from .scene import portable_scene, scene_to_toml

if TYPE_CHECKING:
    import os

    from .outputs import OutputFolder
    from .pipeline import RunResult

__all__ = ["write_outputs", "report_dict", "report_markdown", "DYNAMIC_RANGE_DB"]

#: Dynamic range of every image figure, dB below the image's peak.
DYNAMIC_RANGE_DB = 40.0


def _versions() -> dict:
    import importlib.metadata  # 15 ms: only when a report is written

    out = {}
    for pkg in ("clisar", "numpy", "scipy", "pyopencl", "pyvkfft", "sgp4", "trimesh"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


#: How to read every array of the data files; stored in them as ``conventions``.
CONVENTIONS = (
    "Echo arrays are (M, N): rows frequencies freqs_hz[m] (ascending), columns pulses at slow_time_s[n]. "
    "echo_clean[m, n] = sum_k a[n, k] * exp(-1j*4*pi*freqs_hz[m]*dR[n, k]/c), c = 299792458 m/s, with "
    "a = visible_amplitudes (back faces culled per pulse) and dR[n, k] = |los_m[n] + rotations[n] @ "
    "scatterer_offsets_m[k]| - |los_m[n]| (metres; los_m from the radar to the body origin, rotations body -> frame). "
    "mask[m, n] is true where the sample was observed; echo_noisy holds the observed samples plus noise, 0 elsewhere. "
    "Images, references and truth are (M, N) too: rows range bins (range_axis_m, ascending, positive away from the "
    "radar), columns cross-range bins (cross_range_axis_m, ascending, positive along range_unit x omega_eff_ref, the "
    "receding side; doppler_axis_hz the Doppler of each column), fftshifted (bin 0 at index M//2, N//2). An image is "
    "X with P*fft2(X, norm='ortho') = y: the unitary 2-D DFT of the image gives the samples; rd's image is "
    "(M*N/sum(mask)) * ifft2(mask * echo_noisy, norm='ortho'), so an on-grid point target of unit-modulus samples "
    "shows sqrt(M*N). truth[i, j] sums the mean visible amplitude of the scatterers projected into cell (i, j).")


def report_dict(run, device_description: str = "") -> dict:
    """The content of report.json."""
    sim = run.simulation
    g = sim.geometry
    # reference_s: the full-aperture reference solve behind nmse_db, timed apart from runtime_s
    methods = {name: {k: json_number(v) for k, v in m.metrics.items()} | _rules_of(m.result)
               | {"reference_s": json_number(m.reference.runtime_s), "channel": m.channel,
                  "impulse_response": [{k: json_number(v) for k, v in e.items()} for e in m.impulse_response]}
               for name, m in run.methods.items()}
    return {
        "scene": sim.scene.name,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "device": device_description,
        "versions": _versions() | {"python": platform.python_version()},
        "geometry": {
            "frame": g.frame,
            "reference_time_utc": None if g.reference_time_utc is None else str(g.reference_time_utc) + "Z",
            "n_pulses": int(g.los_m.shape[0]),
            "n_freqs": int(sim.freqs_hz.size),
            "range_resolution_m": json_number(g.range_resolution_m),
            "cross_range_resolution_m": json_number(g.cross_range_resolution_m),
            "range_pixel_m": json_number(g.range_pixel_m),
            "cross_range_pixel_m": json_number(g.cross_range_pixel_m),
            "range_window_m": json_number(g.range_pixel_m * g.range_axis_m.size),
            "cross_range_window_m": json_number(g.cross_range_pixel_m * g.cross_range_axis_m.size),
            "rotation_angle_rad": json_number(g.rotation_angle_rad),
            "reference_range_m": json_number(g.ref_range_m[g.ref_range_m.size // 2]),
            "elevation_deg": None if g.elevation_deg is None else json_number(g.elevation_deg[g.elevation_deg.size // 2]),
            "migration_range_cells": None if g.migration is None else json_number(g.migration.range_cells),
            "migration_cross_range_cells": None if g.migration is None else json_number(g.migration.cross_range_cells),
        },
        "target": {"scatterers": int(sim.echo_inputs.offsets_m.shape[0]), "visibility": sim.echo_inputs.visibility,
                   "outside_window": int(sim.truth_dropped)},
        "aperture": {"observed_pulses": int(sim.mask.any(axis=0).sum()), "missing_fraction": json_number(1 - sim.mask.any(axis=0).mean())},
        "noise": {"model": sim.scene.noise.model, "snr_db": json_number(sim.scene.noise.snr_db), "noise_power": json_number(sim.noise_power)},
        "step_timing": _step_timing(sim),
        "timings_s": {k: json_number(v) for k, v in (sim.timings_s | run.timings_s).items()},
        "warnings": list(sim.warnings),
        "conventions": CONVENTIONS,
        "link": _link(sim),
        "motion": _motion(sim),
        "detection": _detection(sim),
        "point_targets": _point_targets(sim),
        "sbr": _sbr(sim),
        "methods": methods,
    }


#: the multi-bounce returns report.json lists (the strongest) and the figure marks
SBR_LISTED = 20


def _sbr(sim) -> dict | None:
    """target.amplitude = sbr: how the rays were traced and the strongest returns of two or more
    bounces (mean |amplitude| over the CPI, where they image, and the single-bounce truth there)."""
    c = sim.sbr
    if c is None:
        return None
    t, g = sim.scene.target, sim.geometry
    amp = np.abs(c.amplitudes).mean(axis=0)
    multi = np.flatnonzero(c.bounces >= 2)
    multi = multi[np.argsort(-amp[multi], kind="stable")][:SBR_LISTED]
    peak = float(amp.max()) if amp.size else 0.0
    r_axis, x_axis = g.range_axis_m, g.cross_range_axis_m

    def cell(v, axis):
        return int(np.clip(np.rint((v - axis[0]) / (axis[1] - axis[0])), 0, axis.size - 1)) if axis.size > 1 else 0

    top = sim.truth.max() if np.any(sim.truth) else 1.0
    returns = []
    for k in multi:
        rr, xx = float(g.scatterer_range_m[k]), float(g.scatterer_cross_range_m[k])
        single = float(sim.truth_single_bounce[cell(rr, r_axis), cell(xx, x_axis)])
        returns.append({"bounces": int(c.bounces[k]), "range_m": json_number(rr), "cross_range_m": json_number(xx),
                        "offset_m": [json_number(v) for v in c.offsets_m[k]], "amplitude": json_number(amp[k]),
                        "db_below_peak": json_number(20 * math.log10(peak / amp[k]) if amp[k] > 0 else math.inf),
                        "single_bounce_truth_there": json_number(single / top)})
    counts = np.bincount(c.bounces, minlength=t.max_bounces + 1)
    return {"polarization": sim.scene.radar.polarization, "channels": _channels_imaged(sim),
            "rays_per_wavelength": json_number(t.rays_per_wavelength),
            "max_bounces": int(t.max_bounces), "aspects": int(c.nodes.size),
            "aspect_step_deg": json_number(math.degrees(c.step_rad)), "cell_m": json_number(c.cell_m),
            "rays_per_aspect": json_number(float(c.rays.mean())), "hits_per_aspect": json_number(float(c.hits.mean())),
            "bands": int(c.bands), "band_rays": int(c.band_rays), "trace_s": json_number(c.trace_s),
            "centres": int(c.bounces.size),
            "centres_by_bounces": {str(b): int(counts[b]) for b in range(1, counts.size)},
            "multi_bounce_returns": returns}


def _detection(sim) -> dict:
    """How pd and false_alarms were measured: the CFAR's settings and the truth it was scored on."""
    from .detection import ASSOCIATION_RADIUS_CELLS, truth_targets

    im = sim.scene.imaging
    return {"detector": "cell-averaging CFAR on |X|^2 (square law)", "pfa": json_number(im.cfar_pfa),
            "guard_cells": int(im.cfar_guard), "train_cells": int(im.cfar_train), "edges": "truncate",
            "association_radius_cells": ASSOCIATION_RADIUS_CELLS, "truth_targets": int(len(truth_targets(sim.truth)))}


def _point_targets(sim) -> dict:
    """Which truth scatterers the impulse-response measures were read at, and the rule."""
    from .pipeline import IMPULSE_EXTENT_CELLS, ISOLATION_CELLS, MAX_POINT_TARGETS, point_targets

    g = sim.geometry
    return {"isolation_cells": ISOLATION_CELLS, "max_targets": MAX_POINT_TARGETS, "extent_cells": IMPULSE_EXTENT_CELLS,
            "range_resolution_m": json_number(g.range_resolution_m),
            "cross_range_resolution_m": json_number(g.cross_range_resolution_m),
            "targets": [{"scatterer": t.scatterer, "range_m": json_number(t.range_m),
                         "cross_range_m": json_number(t.cross_range_m), "amplitude": json_number(t.amplitude)}
                        for t in point_targets(sim)]}


def _step_timing(sim) -> dict:
    """Which burst model the echo ran: instantaneous bursts, or stepped frequencies with the
    range tracker's compensation (the true motion, or the [motion] table's predicted orbit)."""
    r = sim.scene.radar
    if r.step_timing != "stepped":
        return {"model": "burst", "step_interval_s": None, "compensation": "every step at the pulse time"}
    predicted = sim.motion is not None and (sim.scene.motion.predicted_tle.strip() or sim.scene.motion.predicted_tle_file
                                            or sim.scene.motion.errors().state_perturbed)
    return {"model": "stepped", "step_interval_s": json_number(r.step_interval_s or 1.0 / (r.prf_hz * r.n_freqs)),
            "compensation": "the predicted orbit of [motion]" if predicted else "the true motion (the TLE's)"}


def _motion(sim) -> dict | None:
    """The [motion] table's residual histories in numbers (the arrays are in the data files)."""
    h = sim.motion
    if h is None:
        return None

    def rms(a):
        return json_number(float(np.sqrt(np.mean(np.asarray(a) ** 2))))

    return {"residual_range_ptp_m": json_number(float(np.ptp(h.residual_range_m))),
            "prediction_range_ptp_m": json_number(float(np.ptp(h.prediction_range_m))),
            "jitter_range_rms_m": rms(h.jitter_range_m), "drift_range_ptp_m": json_number(float(np.ptp(h.drift_range_m))),
            "phase_rms_rad": rms(h.phase_rad), "phase_ptp_rad": json_number(float(np.ptp(h.phase_rad)))}


def _link(sim) -> dict | None:
    """The link budget at the CPI midpoint, term by term, and the SNR along the CPI."""
    if sim.link is None:
        return None
    g = sim.geometry
    mid = g.ref_range_m.size // 2
    rcs = np.mean(np.abs(sim.clean.astype(np.complex128)) ** 2, axis=0)  # m² per pulse (the echo is in √m²)
    snr = sim.snr_per_pulse_db
    n_obs = int(sim.mask.sum())
    terms = sim.link.terms(float(g.ref_range_m[mid]), float(max(rcs[mid], 1e-300)))
    timing = sim.link.timing
    nz = sim.scene.noise
    thermal = None if sim.noise_power_per_pulse is None else float(np.mean(sim.noise_power_per_pulse))
    return {"terms": [{"term": t, "value": v, "db": json_number(d)} for t, v, d in terms],
            "pulse_width_s": None if timing is None else json_number(timing.pulse_width_s),
            "step_s": None if timing is None else json_number(timing.step_s),
            "duty_cycle": None if timing is None else json_number(timing.duty_cycle),
            "pulse_width_from": None if timing is None else timing.source,
            "noise_bandwidth_hz": json_number(sim.link.bandwidth_hz),
            "noise_convention": nz.power_convention if nz.model == "class_a" else None,
            "noise_convention_key": nz.convention,
            "thermal_noise_power_mean": None if thermal is None else json_number(thermal),
            "rcs_m2_mid": json_number(rcs[mid]), "range_m": [json_number(g.ref_range_m[0]), json_number(g.ref_range_m[mid]), json_number(g.ref_range_m[-1])],
            "snr_db_per_pulse": [json_number(v) for v in snr], "snr_db_min": json_number(float(np.min(snr))),
            "snr_db_max": json_number(float(np.max(snr))), "observed_samples": n_obs,
            "integration_gain_db": json_number(10 * math.log10(max(n_obs, 1))),
            "image_snr_db_mid": json_number(float(snr[mid]) + 10 * math.log10(max(n_obs, 1))),
            # a linear image sees the total noise, impulses included, not the thermal part alone
            "image_snr_total_noise_db_mid": json_number(
                float(snr[mid]) + 10 * math.log10(max(n_obs, 1))
                - (10 * math.log10(sim.noise_power / thermal) if thermal and sim.noise_power > 0 else 0.0)),
            "noise_power_mean": json_number(sim.noise_power)}


def _rules_of(res) -> dict:
    """How an image was made: method, loss, λ rule, penalty rule, DFT convention, formation."""
    from .imaging.methods import describe

    spec = describe(res.method)
    many_losses = spec is None or len(spec.losses) > 1
    has_lam = spec is None or spec.lam != "none"
    return {"method": res.method, "loss": res.loss if many_losses else "",
            "lam_rule": res.lam_rule if has_lam else "", "penalty": res.penalty, "dft": res.dft,
            "formation": res.formation, "backprojection": res.backprojection, "range_alignment": res.range_alignment,
            "autofocus": res.autofocus,
            "autofocus_s": json_number(res.autofocus_s), "autofocus_iterations": int(res.autofocus_iterations),
            "entropy_order": json_number(res.entropy_order), "autofocus_image": res.autofocus_image}


def _step_line(st: dict | None) -> str:
    if not st or st["model"] == "burst":
        return "- bursts: instantaneous (every frequency step at the pulse time; radar.step_timing = \"burst\")"
    return (f"- bursts: stepped, {_g(st['step_interval_s'] * 1e6, 5)} µs between frequency steps, each step compensated "
            f"by the range tracker from {st['compensation']}")


def _autofocus_cell(m: dict) -> str:
    """The autofocus of a method's row: its name, with the entropy's order when not Shannon's and
    the image it searched on when not the range-Doppler one."""
    notes = []
    if m.get("entropy_order", 1.0) not in (1.0, None):
        notes.append(f"α = {m['entropy_order']:g}")
    if m.get("autofocus_image") == "polar":
        notes.append("on the polar image")
    return m["autofocus"] + (f" ({', '.join(notes)})" if notes else "")


def method_title(name: str, m: dict) -> str:
    """A label that tells a robust-loss variant apart: "iadmm_lad (LAD loss)"."""
    loss = m.get("loss", "")
    how = {"backprojection": " by back-projection", "polar": " in polar format"}.get(m.get("formation"), "")
    if m.get("backprojection"):
        how += f" ({m['backprojection']})"
    if not loss or loss == "l2":
        return name + how
    return f"{name} ({'LAD' if loss == 'lad' else 'Huber'} loss){how}"


def _g(v, digits=3) -> str:
    """A number to ``digits`` significant digits (strings, e.g. "nan", as they are)."""
    if isinstance(v, str) or v is None:
        return str(v)
    return f"{v:.{digits}g}"


def _detection_line(det: dict | None) -> str:
    """The sentence of the method table's text on Pd and false alarms."""
    if not det:
        return ""
    return (f" Pd, false alarms: a cell-averaging CFAR on |image|² (false-alarm probability {_g(det['pfa'])} per cell, "
            f"{det['guard_cells']} guard and {det['train_cells']} training cells on each side, the ring cut at the "
            f"image's edges); Pd is the fraction of the truth map's {det['truth_targets']} scatterers (its local "
            f"maxima) with a detection peak within {det['association_radius_cells']} cell, false alarms the "
            f"detections farther than that from every occupied truth cell.")


def _point_target_lines(report: dict) -> list:
    """The point-target section: which scatterers were measured, and each method's impulse response."""
    pt = report.get("point_targets")
    if not pt:
        return []
    if not pt["targets"]:
        return ["", f"Impulse response: no truth scatterer is isolated (none without another within "
                f"{pt['isolation_cells']} cells), so no IRW, PSLR or ISLR is measured."]
    lines = ["", "## Point targets: impulse response", "",
             f"Measured at the {len(pt['targets'])} strongest isolated truth scatterers (no other within "
             f"{pt['isolation_cells']} cells in range and cross-range; at most {pt['max_targets']}), on ±"
             f"{pt['extent_cells']} cells around each: "
             + "; ".join(f"scatterer {t['scatterer']} at range {_g(t['range_m'], 4)} m, cross-range "
                         f"{_g(t['cross_range_m'], 4)} m" for t in pt["targets"])
             + f". IRW: the 3 dB width, m, and over the nominal resolution (c/2B = {_g(pt['range_resolution_m'])} m "
             f"in range, λ/2Δθ = {_g(pt['cross_range_resolution_m'])} m in cross-range; 0.886 unweighted). PSLR, "
             "ISLR (dB) of the range cut, the cross-range cut and the 2-D patch.", "",
             "| method | scatterer | IRW range m (× c/2B) | IRW cross-range m (× λ/2Δθ) | PSLR range / cross / 2-D dB | "
             "ISLR range / cross / 2-D dB |", "|---|---:|---:|---:|---:|---:|"]
    for name, m in report["methods"].items():
        for e in m.get("impulse_response", []):
            lines.append(f"| {name} | {e['scatterer']} | {_g(e['irw_range_m'])} ({_g(e['irw_range_ratio'])}) | "
                         f"{_g(e['irw_cross_range_m'])} ({_g(e['irw_cross_range_ratio'])}) | "
                         f"{_g(e['pslr_range_db'])} / {_g(e['pslr_cross_range_db'])} / {_g(e['pslr_2d_db'])} | "
                         f"{_g(e['islr_range_db'])} / {_g(e['islr_cross_range_db'])} / {_g(e['islr_2d_db'])} |")
    return lines


def _channels_imaged(sim) -> list:
    """The channels the methods imaged (imaging.channels with polarization "full")."""
    pol = sim.scene.radar.polarization
    return list(sim.scene.imaging.channels) if pol == "full" else [pol.lower()]


def _polarization(pol: str, channels=("hh",)) -> str:
    if pol != "full":
        return pol
    return f"full: the four channels in the data files, the methods image {', '.join(c.upper() for c in channels)}"


def _sbr_lines(sb: dict | None) -> list:
    """The shooting-and-bouncing-rays section of report.md."""
    if not sb:
        return []
    by = ", ".join(f"{n} of {b} bounce{'s' if b != '1' else ''}" for b, n in sb["centres_by_bounces"].items())
    pol = _polarization(sb["polarization"], sb.get("channels", ("hh",)))
    lines = ["", "## Shooting and bouncing rays: returns of multiple bounces", "",
             f"The scatterers are the equivalent scattering centres of the rays' paths (target.amplitude = sbr, "
             f"polarization {pol}): about {_g(sb['rays_per_aspect'])} rays per aspect "
             f"({_g(sb['rays_per_wavelength'])} per wavelength, up to {sb['max_bounces']} bounces) traced at "
             f"{sb['aspects']} aspects at most {_g(sb['aspect_step_deg'])}° apart ({_g(sb['trace_s'])} s), merged in "
             f"{_g(sb['cell_m'])} m cubes into {sb['centres']} centres: {by}. A return of multiple bounces comes from "
             "a ray reflected between parts of the target (a corner between the body and a panel, a dihedral or "
             "trihedral): it images at half its path length along the line of sight and between its first and last "
             "hit across it, so it can lie where the single-bounce truth has nothing (docs/radar.md)."]
    rows = sb["multi_bounce_returns"]
    if not rows:
        return lines + ["", "No ray bounced more than once."]
    lines += ["", f"The strongest returns of multiple bounces (marked × on the SBR truth map; single-bounce truth "
              "there: relative to the truth's peak):", "",
              "| bounces | range m | cross-range m | amplitude √m² | dB below the strongest centre | "
              "single-bounce truth there |",
              "|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {e['bounces']} bounces | {_g(e['range_m'])} | {_g(e['cross_range_m'])} | {_g(e['amplitude'])} | "
              f"{_g(e['db_below_peak'])} | {_g(e['single_bounce_truth_there'])} |" for e in rows[:10]]
    return lines


def report_markdown(report: dict, figures=()) -> str:
    """report.md: the run in words and one table, with the ``figures`` (file names) embedded."""
    g = report["geometry"]
    el = "" if g["elevation_deg"] is None else f", elevation {_g(g['elevation_deg'])}°"
    lines = [f"# clisar run: {report['scene']}", "",
             f"- device: {report['device']}",
             f"- created: {report['created_utc']}; " + ", ".join(f"{k} {v}" for k, v in report["versions"].items() if v),
             f"- geometry: {g['frame']}, reference time {g['reference_time_utc']}, range {_g(g['reference_range_m'] / 1e3, 5)} km"
             f"{el}, rotation Δθ = {_g(g['rotation_angle_rad'])} rad",
             f"- resolution (nominal, c/2B and λ/2Δθ): range {_g(g['range_resolution_m'])} m, cross-range "
             f"{_g(g['cross_range_resolution_m'])} m; pixel spacing {_g(g['range_pixel_m'])} m × {_g(g['cross_range_pixel_m'])} m "
             f"over a {_g(g['range_window_m'])} m × {_g(g['cross_range_window_m'])} m window; migration "
             f"{_g(g['migration_range_cells'], 2)} range / {_g(g['migration_cross_range_cells'], 2)} cross-range cells",
             f"- target: {report['target']['scatterers']} scatterers, visibility {report['target']['visibility']}"
             + (f", {report['target']['outside_window']} outside the image window" if report["target"].get("outside_window") else ""),
             f"- aperture: {report['aperture']['observed_pulses']} of {g['n_pulses']} pulses observed; noise "
             f"{report['noise']['model']} at SNR {_g(report['noise']['snr_db'])} dB",
             _step_line(report.get("step_timing")),
             "- orientation: rows are range (positive away from the radar; up in the figures), columns cross-range "
             "(positive on the receding side; right in the figures); the figures are cropped to the target, the data "
             "files hold the whole window",
             "", "NMSE: gain-corrected magnitudes against the same method on the full-aperture noise-free echo "
             "(nmse_db) and against the truth map (nmse_truth_db). TBR: mean target over mean background "
             "amplitude, target cells from the truth map. Entropy (lower is better focused) and contrast "
             "(higher) of |image|². λ: the sparsity weight (\"auto\": from the noise; for omp the noise "
             "threshold at which it stops). Run time: the reconstruction's wall time, setup included; reference: "
             "the full-aperture reference solve behind the NMSE, timed apart." + _detection_line(report.get("detection")),
             "",
             "| method | loss | λ (rule) | entropy | contrast | NMSE dB | NMSE vs truth dB | TBR dB | Pd | false alarms | iterations | converged | run time s | setup s | reference s |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|"]

    def f(v, fmt):
        return v if isinstance(v, str) else format(v, fmt)

    for name, m in report["methods"].items():
        lam = f"{_g(m['lam'])} ({m['lam_rule']})" if m.get("lam_rule") else "–"
        lines.append(f"| {name} | {m.get('loss') or '–'} | {lam} | {f(m['entropy'], '.2f')} | {f(m['contrast'], '.1f')} | "
                     f"{f(m['nmse_db'], '.2f')} | {f(m['nmse_truth_db'], '.2f')} | {f(m['tbr_db'], '.1f')} | "
                     f"{f(m.get('pd', math.nan), '.2f')} | {m.get('false_alarms', '–')} | {m['iterations']} | "
                     f"{m['converged']} | {f(m['runtime_s'], '.3f')} | {f(m.get('setup_s', math.nan), '.3f')} | "
                     f"{f(m.get('reference_s', math.nan), '.3f')} |")
    lines += _point_target_lines(report)
    link = report.get("link")
    if link:
        lines += ["", "## Link budget (noise.snr_mode = radar_equation)", "",
                  "Single-sample SNR at the CPI midpoint, the monostatic radar equation term by term (dB):", "",
                  "| term | value | dB |", "|---|---|---:|"]
        lines += [f"| {t['term']} | {t['value']} | {f(t['db'], '+.2f')} |" for t in link["terms"]]
        r0, rm, r1 = link["range_m"]
        lines.append("")
        if link.get("pulse_width_s") is not None:
            source = link["pulse_width_from"]
            lines.append(f"- pulse: τ = {_g(link['pulse_width_s'] * 1e6, 5)} µs of each {_g(link['step_s'] * 1e6, 5)} µs "
                         f"frequency step (1/(PRF·M)), duty cycle {_g(link['duty_cycle'], 4)} (from {source}"
                         + (", the default" if source == "radar.duty_cycle" else "") + "), noise bandwidth B_n = 1/τ = "
                         f"{_g(link['noise_bandwidth_hz'] / 1e3, 5)} kHz")
        conv = link.get("noise_convention")
        if conv and link.get("thermal_noise_power_mean") is not None:
            key = link["noise_convention_key"]
            how = f"noise.convention = {key!r}" + (f", so {conv!r}" if key == "auto" else "")
            part = ("the Gaussian (thermal) part of the Class A noise, the impulses adding theirs on top"
                    if conv == "gaussian" else "the total Class A noise power, Gaussian and impulsive together")
            lines.append(f"- noise: k·T·F·B_n (mean {_g(link['thermal_noise_power_mean'])} m² over the CPI) is {part} "
                         f"({how}); total noise power {_g(link['noise_power_mean'])} m² per sample; the SNRs here "
                         "are against k·T·F·B_n")
        lines += [f"- along the CPI: range {_g(r0 / 1e3, 7)} → {_g(r1 / 1e3, 7)} km, single-sample SNR "
                  f"{f(link['snr_db_min'], '.2f')} to {f(link['snr_db_max'], '.2f')} dB (the target's RCS and 1/R⁴)",
                  f"- coherent integration over the {link['observed_samples']} observed samples: "
                  f"+{f(link['integration_gain_db'], '.2f')} dB, so {f(link['image_snr_db_mid'], '.2f')} dB in the image "
                  "for a point scatterer of the midpoint's RCS against k·T·F·B_n"
                  + ("" if link.get("image_snr_total_noise_db_mid") in (None, link["image_snr_db_mid"]) else
                     f", {f(link['image_snr_total_noise_db_mid'], '.2f')} dB against the total noise a linear image "
                     "(range-Doppler) sees")]
    mo = report.get("motion")
    if mo:
        lines += ["", "## Motion errors and their estimation", "",
                  f"- residual range over the CPI: {_g(mo['residual_range_ptp_m'])} m peak to peak (orbit prediction "
                  f"{_g(mo['prediction_range_ptp_m'])} m, drift {_g(mo['drift_range_ptp_m'])} m, jitter "
                  f"{_g(mo['jitter_range_rms_m'])} m RMS); residual phase {_g(mo['phase_rms_rad'])} rad RMS, "
                  f"{_g(mo['phase_ptp_rad'])} rad peak to peak"]
        rows = [(n, m) for n, m in report["methods"].items() if "entropy_uncorrected" in m]
        if rows:
            lines += ["", "With and without the estimation (imaging.range_alignment, imaging.autofocus); phase error: "
                      "RMS of estimate − truth over the observed pulses, constant and linear terms removed (with range "
                      "errors the truth includes the carrier phase of what the alignment left, so it is read to a "
                      "fraction of a wavelength only when the alignment is that good):", "",
                      "| method | alignment | autofocus | entropy | entropy without | NMSE dB | NMSE without | "
                      "NMSE vs truth dB | vs truth without | phase error rad | estimation s |",
                      "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
            lines += [f"| {n} | {m['range_alignment']} | {_autofocus_cell(m)} | {f(m['entropy'], '.3f')} | "
                      f"{f(m['entropy_uncorrected'], '.3f')} | {f(m['nmse_db'], '.2f')} | {f(m['nmse_db_uncorrected'], '.2f')} | "
                      f"{f(m['nmse_truth_db'], '.2f')} | {f(m['nmse_truth_db_uncorrected'], '.2f')} | "
                      f"{f(m['phase_error_rms_rad'], '.3f')} | {f(m['autofocus_s'], '.3f')} |" for n, m in rows]
    lines += _sbr_lines(report.get("sbr"))
    if report["warnings"]:
        lines += ["", "Warnings:", ""] + [f"- {w}" for w in report["warnings"]]
    for name in figures:
        lines += ["", f"![{name[:-4].replace('_', ' ')}]({name})"]
    if not figures and not plotting.available():
        lines += ["", f"(No figures: matplotlib is not installed; {plotting.INSTALL_HINT} and run again.)"]
    lines += ["", "Timings (s): " + ", ".join(f"{k} {v:.3f}" for k, v in report["timings_s"].items() if isinstance(v, float))]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# data files
# ---------------------------------------------------------------------------------------------
def _arrays(run) -> dict:
    """Every array of data.npz / data.mat (see docs/outputs.md)."""
    out = run.simulation.arrays()
    for name, m in run.methods.items():
        out[f"image_{name}"] = m.result.image
        out[f"reference_{name}"] = m.reference.image
        if m.result.phase_estimate_rad is not None:
            out[f"phase_estimate_{name}"] = m.result.phase_estimate_rad
        if m.result.range_estimate_m is not None:
            out[f"range_estimate_{name}"] = m.result.range_estimate_m
    return out


def _npz_bytes(arrays: dict, meta: dict) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays, conventions=np.array(CONVENTIONS), metadata=np.array(json.dumps(meta)))
    return buf.getvalue()


def _mat_bytes(arrays: dict, meta: dict) -> bytes:
    import scipy.io

    buf = io.BytesIO()
    # a logical mask (MATLAB and Octave index with it: echo_noisy(mask)); 1-D arrays as rows of
    # their natural length; the report as JSON text (jsondecode(metadata))
    scipy.io.savemat(buf, {**arrays, "mask": arrays["mask"].astype(bool), "conventions": CONVENTIONS,
                           "metadata": json.dumps(meta)}, do_compression=True, oned_as="column")
    return buf.getvalue()


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------
def _panel(ax, sim, image, title, limits, colorbar=True):
    """One image the way ImagingResult.plot draws it, on the simulation's axes."""
    from .imaging import ImagingResult

    g = sim.geometry
    res = ImagingResult(image=np.asarray(image), range_axis=g.range_axis_m, cross_range_axis=g.cross_range_axis_m,
                        axis_unit="m", method=title, engine="", fft="", lam=0.0, lam_rel=0.0, iterations=0,
                        converged=True, runtime_s=0.0, setup_s=0.0, objective=math.nan, nmse=math.nan, history=None)
    return res.plot(ax, DYNAMIC_RANGE_DB, title=title, colorbar=colorbar, limits=limits)


#: line styles that keep methods apart where their curves coincide (admm and iadmm converge to
#: the same image)
_STYLES = ("-", "--", "-.", ":")


def _style(i: int) -> dict:
    return {"color": f"C{i % 10}", "ls": _STYLES[i % len(_STYLES)]}


def _db(profile: np.ndarray) -> np.ndarray:
    """A magnitude profile in dB below its peak, floored below the figures' dynamic range."""
    p = np.asarray(profile, np.float64)
    return 20 * np.log10(np.maximum(p / max(p.max(), 1e-300), 10 ** (-(DYNAMIC_RANGE_DB + 20) / 20)))


def _image_figures(plt, run, limits, aspect) -> dict:
    """image_<method>.png: one image each, titled with its method, loss and scores."""
    out = {}
    for name, m in run.methods.items():
        fig, ax = plt.subplots(figsize=(5.6, 1.6 + 4.4 * min(max(aspect, 0.25), 1.5)))
        x = m.metrics
        _panel(ax, run.simulation, m.result.image, f"{method_title(name, _rules_of(m.result))}\nentropy "
               f"{x['entropy']:.2f}, NMSE {x['nmse_db']:.1f} dB (vs truth {x['nmse_truth_db']:.1f} dB), "
               f"{x['runtime_s'] * 1e3:.0f} ms", limits)
        fig.tight_layout()
        out[f"image_{name}.png"] = fig
    return out


def _comparison(plt, run, limits, aspect):
    """comparison.png: the truth map and every image side by side, on the same crop."""
    sim = run.simulation
    g = sim.geometry
    panels = [("truth map", sim.truth)] + [(method_title(n, _rules_of(m.result)), m.result.image)
                                           for n, m in run.methods.items()]
    # flat crops (a target wider than deep) get wider panels, so that each image keeps a height
    # that holds its axis labels
    cols = min(len(panels), 3 if aspect >= 0.6 else 2 if aspect >= 0.2 else 1)
    rows = -(-len(panels) // cols)
    width = 13.0 / cols if cols > 1 else 9.0
    img_h = (width - 2.0) * min(max(aspect, 0.15), 1.5)  # less the colour bar and the labels
    fig, axes = plt.subplots(rows, cols, figsize=(cols * width, rows * (img_h + 1.0) + 0.4), squeeze=False)
    for ax, (title, img) in zip(axes.ravel(), panels):
        _panel(ax, sim, img, title, limits)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(f"{sim.scene.name}: {sim.mask.shape[0]} frequencies × {int(sim.mask.any(axis=0).sum())} of "
                 f"{sim.mask.shape[1]} pulses, {sim.scene.noise.model} noise at SNR {sim.scene.noise.snr_db:g} dB\n"
                 f"cells {g.range_pixel_m:.3g} m (range) × {g.cross_range_pixel_m:.3g} m (cross-range); "
                 f"{DYNAMIC_RANGE_DB:g} dB below each image's peak, cropped to the target", fontsize=10)
    fig.tight_layout()
    return fig


def _range_profiles(plt, run, limits):
    """range_profiles.png: each image's peak over cross-range against range, with the truth's."""
    sim = run.simulation
    fig, ax = plt.subplots(figsize=(7.5, 3.8), layout="constrained")
    r = sim.range_axis_m
    ax.plot(r, _db(np.abs(sim.truth).max(axis=1)), color="k", lw=2.5, alpha=0.35, drawstyle="steps-mid",
            label="truth map")
    for i, (name, m) in enumerate(run.methods.items()):
        ax.plot(r, _db(np.abs(m.result.image).max(axis=1)), lw=1.1, drawstyle="steps-mid", label=name, **_style(i))
    ax.set_ylim(-DYNAMIC_RANGE_DB, 3)
    ax.set_xlim(*limits[1])
    _label_line_plot(ax, "range (m), + away from the radar", "peak over cross-range\n(dB below the image's peak)",
                     "range profiles")
    return fig


def _label_line_plot(ax, xlabel: str, ylabel: str, title: str) -> None:
    """Labels, grid, and the legend outside the axes on the right (it never covers a curve)."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.set_title(title, fontsize=10)


def _convergence(plt, run):
    """convergence.png: relative error to the full-aperture image against iteration and against
    time on the clock of the table's runtime_s (both from the start of the call)."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained")
    drawn, low, high = 0, math.inf, 0.0
    for i, (name, m) in enumerate(run.methods.items()):
        h = m.result.history
        if h is None or len(h) == 0:
            continue
        y = np.asarray(h.nmse, float)
        if not np.isfinite(y).any():
            continue
        st = _style(i)
        a1.plot(np.arange(1, y.size + 1), y, lw=1.2, label=name, **st)
        t = np.asarray(h.wall_s, float)
        a2.plot(t, y, lw=1.2, label=name, **st)
        low, high = min(low, float(np.nanmin(y))), max(high, float(np.nanmax(y)))
        # after the last iteration: the image is final, the call still finishing (objective, copies)
        a2.plot([t[-1], m.result.runtime_s], [y[-1], y[-1]], color=st["color"], lw=0.8, ls=":")
        a2.plot([m.result.runtime_s], [y[-1]], "|", color=st["color"], ms=8)
        drawn += 1
    a2.set_xlim(left=0.0)  # from the call's start: setup and λ rule before the first iteration
    a1.set_xlabel("iteration")
    a2.set_xlabel("time since the call started (s); | = its runtime_s in the table")
    a1.set_ylabel("‖X_k − X_ref‖² / ‖X_ref‖²")
    for a in (a1, a2):
        if drawn and low > 0 and high / low > 10:  # a log scale only where the errors span decades
            a.set_yscale("log")
        a.grid(alpha=0.3, which="both")
    if drawn:
        a2.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    fig.suptitle("convergence: relative error to the full-aperture noise-free image X_ref of the same method",
                 fontsize=10)
    return fig


def _phase_history(plt, sim, estimated):
    """phase_history.png: each method's estimated residual phase against the truth."""
    from .imaging.autofocus import phase_difference
    from .pipeline import residual_phase_truth

    fig, ax = plt.subplots(figsize=(7.5, 3.8), layout="constrained")
    t = sim.geometry.slow_time_s
    truth = residual_phase_truth(estimated[0][1].result, sim)
    ax.plot(t, truth, "k-", lw=2.5, alpha=0.5, label="truth")
    for i, (n, m) in enumerate(estimated):  # the estimate on the truth's branch and frame (constant, linear term)
        # markers that stay apart where methods share an estimate (the same data, the same autofocus)
        ax.plot(t, truth + phase_difference(m.result.phase_estimate_rad, truth), ls="none", marker="o+x1"[i % 4],
                ms=4 if i else 3, color=f"C{i % 10}", label=f"{n} ({m.result.autofocus})")
    _label_line_plot(ax, "slow time (s from the CPI midpoint)", "residual phase (rad)\nconstant and linear terms removed",
                     "estimated against true phase history")
    return fig


def _mark_step_s(duration_s: float) -> int:
    """Seconds between the time marks along a track ``duration_s`` long: at most seven marks."""
    for step in (10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600):
        if duration_s / step <= 7:
            return step
    return 7200


def _sky_track(plt, sim):
    """sky_track.png: the pass on the sky (azimuth clockwise from north, elevation inwards from
    the horizon at the rim), with UTC marks along it and the imaging interval."""
    g = sim.geometry
    fig = plt.figure(figsize=(5.6, 6.2))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    ax.set_thetagrids(range(0, 360, 45), ["N", "45°", "E", "135°", "S", "225°", "W", "315°"])
    track, day, az_all = sim.pass_track, "", np.asarray(g.azimuth_deg)
    if track is not None:
        az, el = np.asarray(track[0]), np.asarray(track[1])
        az_all = np.concatenate([az, az_all])
        ax.plot(np.deg2rad(az), 90 - el, "k-", lw=1, label="pass")
        if len(track) > 2 and len(track[2]):
            t_ms = np.asarray(track[2]).astype("datetime64[ms]").astype(np.int64)
            step = _mark_step_s((t_ms[-1] - t_ms[0]) / 1e3)
            # the samples nearest each whole step of UTC (the track is sampled every 5 s from rise)
            whole = np.arange(-(t_ms[0] // -(1000 * step)) * 1000 * step, t_ms[-1] + 1, 1000 * step)
            marks = np.abs(t_ms[:, None] - whole[None, :]).argmin(axis=0)
            ax.plot(np.deg2rad(az[marks]), 90 - el[marks], "ko", ms=3,
                    label=f"every {step // 60} min (UTC)" if step >= 60 else f"every {step} s (UTC)")
            fmt = "%H:%M" if step % 60 == 0 else "%H:%M:%S"
            for k, w in zip(marks, whole):
                ax.annotate(np.datetime64(int(w), "ms").item().strftime(fmt), (np.deg2rad(az[k]), 90 - el[k]),
                            xytext=(5, -3), textcoords="offset points", fontsize=7, color="0.2")
            day = np.datetime64(int(t_ms[0]), "ms").item().strftime("%Y-%m-%d")
    cpi = g.slow_time_s[-1] - g.slow_time_s[0] + (g.slow_time_s[1] - g.slow_time_s[0] if g.slow_time_s.size > 1 else 0.0)
    centre = "" if g.reference_time_utc is None else f", centre {str(g.reference_time_utc)[11:19]} UTC"
    mid = g.azimuth_deg.size // 2  # a CPI of seconds is a short stroke on a pass of minutes: mark its centre too
    ax.plot(np.deg2rad(g.azimuth_deg), 90 - g.elevation_deg, "r-", lw=4, solid_capstyle="butt")
    ax.plot(np.deg2rad(g.azimuth_deg[mid]), 90 - g.elevation_deg[mid], "o", color="r", ms=7, mfc="none", mew=1.5,
            ls="-", lw=4, label=f"imaging interval ({cpi:.3g} s{centre})")
    ax.set_rlim(0, 90)
    ax.set_yticks([0, 30, 60, 90])
    ax.set_yticklabels(["90°", "60°", "30°", "0°"])
    # the elevation labels on the diagonal farthest from the track
    cand = np.arange(22.5, 360, 45)
    gap = [np.min(np.abs((az_all - c + 180) % 360 - 180)) for c in cand]
    ax.set_rlabel_position(float(cand[int(np.argmax(gap))]))
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.07), frameon=False)
    ax.set_title("sky track: azimuth, elevation" + (f" ({day})" if day else ""), fontsize=10, pad=24)
    fig.tight_layout()
    return fig


def figures(run) -> dict:
    """Every figure of ``run`` as {file name: matplotlib Figure} (open: the caller closes them)."""
    plt = pyplot()
    sim = run.simulation
    limits = target_limits(sim.geometry)
    (x0, x1), (r0, r1) = limits
    aspect = (r1 - r0) / max(x1 - x0, 1e-9)  # height / width of the shown window
    out = _image_figures(plt, run, limits, aspect)
    out["comparison.png"] = _comparison(plt, run, limits, aspect)
    out["range_profiles.png"] = _range_profiles(plt, run, limits)
    out["convergence.png"] = _convergence(plt, run)
    estimated = [(n, m) for n, m in run.methods.items() if m.result.phase_estimate_rad is not None]
    if sim.motion is not None and estimated:
        out["phase_history.png"] = _phase_history(plt, sim, estimated)
    if sim.geometry.azimuth_deg is not None:
        out["sky_track.png"] = _sky_track(plt, sim)
    if sim.sbr is not None:
        out["truth_sbr.png"] = _sbr_truths(plt, sim, limits, aspect)
    return out


def _sbr_truths(plt, sim, limits, aspect):
    """truth_sbr.png: the single-bounce truth map and the SBR truth map side by side, the
    strongest returns of multiple bounces marked (× two bounces, + three or more)."""
    g, c = sim.geometry, sim.sbr
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 1.4 + 5.0 * min(max(aspect, 0.25), 1.5)), squeeze=False)
    _panel(axes[0, 0], sim, sim.truth_single_bounce, "single-bounce truth (the centres of one bounce)", limits)
    _panel(axes[0, 1], sim, sim.truth, f"SBR truth (up to {sim.scene.target.max_bounces} bounces), multiple "
           "bounces marked", limits)
    amp = np.abs(c.amplitudes).mean(axis=0)
    multi = np.flatnonzero(c.bounces >= 2)
    multi = multi[np.argsort(-amp[multi], kind="stable")][:SBR_LISTED]
    for marker, sel in (("x", c.bounces[multi] == 2), ("+", c.bounces[multi] >= 3)):
        k = multi[sel]
        if k.size:
            axes[0, 1].scatter(g.scatterer_cross_range_m[k], g.scatterer_range_m[k], marker=marker, s=40, c="red",
                               linewidths=1.2, label=f"{'2' if marker == 'x' else '3+'} bounces")
    if multi.size:
        axes[0, 1].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def _figures(run) -> dict:
    """Every figure of ``run`` as {file name: PNG bytes}."""
    return {name: png_bytes(fig) for name, fig in figures(run).items()}


# ---------------------------------------------------------------------------------------------
def output_files(run, *, device_description: str = "", figures: bool = True) -> dict:
    """Every output of ``run`` as {file name: bytes}: the data files in the formats of the scene's
    ``output.formats`` (:mod:`clisar.formats`), the report, the resolved scene and the figures."""
    report = report_dict(run, device_description)
    arrays = _arrays(run)
    scene, beside = portable_scene(run.simulation.scene)  # TLE text and a copy of the mesh: the folder re-runs anywhere
    files = {"scene.toml": scene_to_toml(scene).encode(), **beside}
    for fmt in dict.fromkeys(run.simulation.scene.output.formats):  # output.formats, in order
        if fmt == "npz":
            files["data.npz"] = _npz_bytes(arrays, report)
        elif fmt == "mat":
            files["data.mat"] = _mat_bytes(arrays, report)
        else:
            files.update(formats.run_files(fmt, run, arrays, report))
    files["report.json"] = (json.dumps(report, indent=2) + "\n").encode()
    figs = _figures(run) if figures and plotting.available() else {}
    shown = ("comparison.png", "truth_sbr.png", "range_profiles.png", "sky_track.png", "convergence.png",
             "phase_history.png")
    files["report.md"] = report_markdown(report, [n for n in shown if n in figs]).encode()
    files.update(figs)
    return files


def write_outputs(run: RunResult, out_dir: os.PathLike | str, *, force: bool = False, device_description: str = "",
                  figures: bool = True, folder: OutputFolder | None = None) -> dict:
    """Write every output of ``run`` into ``out_dir`` as one transaction; returns {file name: path}.

    The folder is checked and locked first (a file in the way, a folder that cannot be written, a
    non-empty folder without ``force``, another writer: :class:`~clisar.outputs.OutputError`),
    filled in a hidden sibling and renamed into place, so it holds the previous outputs or all
    the new ones. ``force`` replaces a previous run's outputs (never files clisar did not write).
    ``folder``: an :class:`~clisar.outputs.OutputFolder` already checked (the CLI checks it before
    the run starts)."""
    from .outputs import OutputFolder

    folder = folder if folder is not None else OutputFolder(out_dir, force=force).check()
    try:
        files = output_files(run, device_description=device_description, figures=figures)
        written = folder.write(files)
        folder.commit()
    except BaseException:
        folder.abort()
        raise
    return written
