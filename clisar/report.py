"""Run outputs: data files (.npz, .mat), figures (PNG), report.json / report.md, resolved scene.

The only layer (with the CLI) that plots. The folder is written as one transaction
(:mod:`clisar.outputs`): an existing non-empty folder is refused unless ``force``, and a failure
or an interrupt leaves the previous outputs.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import io
import json
import math
import platform

import numpy as np

from .scene import scene_to_toml

__all__ = ["write_outputs", "report_dict", "report_markdown", "DYNAMIC_RANGE_DB"]

#: Dynamic range of every image figure, dB below the image's peak.
DYNAMIC_RANGE_DB = 40.0


def _versions() -> dict:
    out = {}
    for pkg in ("clisar", "numpy", "scipy", "pyopencl", "pyvkfft", "sgp4", "trimesh"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _num(x):
    """JSON-safe number (NaN/inf become strings, numpy scalars plain)."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    return x if math.isfinite(x) else str(x)


def report_dict(run, device_description: str = "") -> dict:
    """The content of report.json."""
    sim = run.simulation
    g = sim.geometry
    methods = {name: {k: _num(v) for k, v in m.metrics.items()} | _rules_of(m.result) for name, m in run.methods.items()}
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
            "range_resolution_m": _num(g.range_resolution_m),
            "cross_range_resolution_m": _num(g.cross_range_resolution_m),
            "rotation_angle_rad": _num(g.rotation_angle_rad),
            "reference_range_m": _num(g.ref_range_m[g.ref_range_m.size // 2]),
            "elevation_deg": None if g.elevation_deg is None else _num(g.elevation_deg[g.elevation_deg.size // 2]),
            "migration_range_cells": None if g.migration is None else _num(g.migration.range_cells),
            "migration_cross_range_cells": None if g.migration is None else _num(g.migration.cross_range_cells),
        },
        "target": {"scatterers": int(sim.scatterers.offsets_m.shape[0]), "visibility": sim.echo_inputs.visibility},
        "aperture": {"observed_pulses": int(sim.mask.any(axis=0).sum()), "missing_fraction": _num(1 - sim.mask.any(axis=0).mean())},
        "noise": {"model": sim.scene.noise.model, "snr_db": _num(sim.scene.noise.snr_db), "noise_power": _num(sim.noise_power)},
        "timings_s": {k: _num(v) for k, v in (sim.timings_s | run.timings_s).items()},
        "warnings": list(sim.warnings),
        "methods": methods,
    }


def _rules_of(res) -> dict:
    """How an image was made: method, loss, λ rule, penalty rule, DFT convention."""
    return {"method": res.method, "loss": res.loss if res.method in ("admm", "iadmm", "fista") else "",
            "lam_rule": res.lam_rule if res.method != "rd" else "", "penalty": res.penalty, "dft": res.dft}


def method_title(name: str, m: dict) -> str:
    """A label that tells a robust-loss variant apart: "iadmm_lad (LAD loss)"."""
    loss = m.get("loss", "")
    if not loss or loss == "l2":
        return name
    return f"{name} ({'LAD' if loss == 'lad' else 'Huber'} loss)"


def report_markdown(report: dict) -> str:
    g = report["geometry"]
    lines = [f"# clisar run: {report['scene']}", "",
             f"- device: {report['device']}",
             f"- created: {report['created_utc']}; " + ", ".join(f"{k} {v}" for k, v in report["versions"].items() if v),
             f"- geometry: {g['frame']}, reference time {g['reference_time_utc']}, range {g['reference_range_m']:.4g} m, "
             f"elevation {g['elevation_deg']}°, Δθ = {g['rotation_angle_rad']:.4g} rad",
             f"- resolution: range {g['range_resolution_m']:.3f} m, cross-range {g['cross_range_resolution_m']:.3f} m; "
             f"migration {g['migration_range_cells']} range / {g['migration_cross_range_cells']} cross-range cells",
             f"- target: {report['target']['scatterers']} scatterers, visibility {report['target']['visibility']}",
             f"- aperture: {report['aperture']['observed_pulses']} of {g['n_pulses']} pulses observed; noise "
             f"{report['noise']['model']} at SNR {report['noise']['snr_db']} dB",
             "", "NMSE: gain-corrected magnitudes against the same method on the full-aperture noise-free echo "
             "(nmse_db) and against the truth map (nmse_truth_db). TBR: mean target over mean background "
             "amplitude, target cells from the truth map. Entropy (lower is better focused) and contrast "
             "(higher) of |image|².", "",
             "λ: the sparsity weight (\"auto\": from the noise; for omp the noise threshold at which it stops).", "",
             "| method | loss | λ (rule) | entropy | contrast | NMSE dB | NMSE vs truth dB | TBR dB | iterations | converged | run time s |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---|---:|"]

    def f(v, fmt):
        return v if isinstance(v, str) else format(v, fmt)

    for name, m in report["methods"].items():
        lam = f"{f(m['lam'], '.4g')} ({m['lam_rule']})" if m.get("lam_rule") else "–"
        lines.append(f"| {name} | {m.get('loss') or '–'} | {lam} | {f(m['entropy'], '.3f')} | {f(m['contrast'], '.3f')} | {f(m['nmse_db'], '.2f')} | "
                     f"{f(m['nmse_truth_db'], '.2f')} | {f(m['tbr_db'], '.1f')} | {m['iterations']} | {m['converged']} | "
                     f"{f(m['runtime_s'], '.3f')} |")
    if report["warnings"]:
        lines += ["", "Warnings:", ""] + [f"- {w}" for w in report["warnings"]]
    lines += ["", "Timings (s): " + ", ".join(f"{k} {v:.3f}" for k, v in report["timings_s"].items() if isinstance(v, float))]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# data files
# ---------------------------------------------------------------------------------------------
def _arrays(run) -> dict:
    sim = run.simulation
    out = {
        "freqs_hz": sim.freqs_hz, "echo_clean": sim.clean, "mask": sim.mask, "echo_noisy": sim.noisy,
        "truth": sim.truth, "range_axis_m": sim.range_axis_m, "cross_range_axis_m": sim.cross_range_axis_m,
        "slow_time_s": sim.geometry.slow_time_s, "los_m": sim.geometry.los_m, "rotations": sim.geometry.rotations,
        "scatterer_offsets_m": sim.scatterers.offsets_m,
    }
    for name, m in run.methods.items():
        out[f"image_{name}"] = m.result.image
        out[f"reference_{name}"] = m.reference.image
    return out


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _mat_bytes(arrays: dict, meta: dict) -> bytes:
    import scipy.io

    buf = io.BytesIO()
    scipy.io.savemat(buf, {**arrays, "mask": arrays["mask"].astype(np.uint8), "metadata": json.dumps(meta)},
                     do_compression=True, oned_as="column")
    return buf.getvalue()


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return buf.getvalue()


def _db(image) -> np.ndarray:
    a = np.abs(image)
    peak = a.max()
    if not peak > 0:
        return np.full(a.shape, -DYNAMIC_RANGE_DB)
    return 20 * np.log10(np.maximum(a / peak, 10 ** (-DYNAMIC_RANGE_DB / 20)))


def _extent(sim):
    r, x = sim.range_axis_m, sim.cross_range_axis_m
    dr = (r[1] - r[0]) if r.size > 1 else 1.0
    dx = (x[1] - x[0]) if x.size > 1 else 1.0
    # columns are cross-range (x axis of the figure), rows range (y axis)
    return [x[0] - dx / 2, x[-1] + dx / 2, r[-1] + dr / 2, r[0] - dr / 2]


def _image_axes(ax, sim, image, title):
    im = ax.imshow(_db(image), cmap="gray", vmin=-DYNAMIC_RANGE_DB, vmax=0, extent=_extent(sim), aspect="equal",
                   interpolation="nearest")
    ax.set_xlabel("cross-range (m)")
    ax.set_ylabel("range (m)")
    ax.set_title(title, fontsize=9)
    return im


def _figures(run) -> dict:
    plt = _plt()
    sim = run.simulation
    out = {}
    for name, m in run.methods.items():
        fig, ax = plt.subplots(figsize=(5, 4.6))
        title = method_title(name, _rules_of(m.result))
        im = _image_axes(ax, sim, m.result.image, f"{title}: entropy {m.metrics['entropy']:.2f}, "
                         f"NMSE {m.metrics['nmse_db']:.1f} dB, {m.metrics['runtime_s'] * 1e3:.0f} ms")
        fig.colorbar(im, ax=ax, label="dB")
        out[f"image_{name}.png"] = _png(fig)
    panels = [("truth map", sim.truth)] + [(method_title(n, _rules_of(m.result)), m.result.image) for n, m in run.methods.items()]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.3 * len(panels), 3.6), squeeze=False)
    for ax, (title, img) in zip(axes[0], panels):
        _image_axes(ax, sim, img, title)
    fig.suptitle(f"{sim.scene.name}: {int(sim.mask.any(axis=0).sum())}/{sim.mask.shape[1]} pulses, "
                 f"{sim.scene.noise.model} SNR {sim.scene.noise.snr_db:g} dB ({DYNAMIC_RANGE_DB:g} dB range)", fontsize=10)
    out["comparison.png"] = _png(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    r = sim.range_axis_m
    for name, m in run.methods.items():
        prof = np.abs(m.result.image).max(axis=1).astype(np.float64)
        ax.plot(r, 20 * np.log10(np.maximum(prof / max(prof.max(), 1e-300), 1e-6)), label=name, lw=1)
    ax.set_ylim(-DYNAMIC_RANGE_DB, 3)
    ax.set_xlabel("range (m)")
    ax.set_ylabel("peak over cross-range (dB)")
    ax.legend(fontsize=8)
    ax.set_title("range profiles", fontsize=9)
    out["range_profiles.png"] = _png(fig)

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.5))
    for name, m in run.methods.items():
        h = m.result.history
        if h is None or len(h) == 0:
            continue
        y = np.asarray(h.nmse, float)
        if not np.isfinite(y).any():
            continue
        it = np.arange(1, y.size + 1)
        a1.semilogy(it, y, label=name, lw=1)
        a2.semilogy(np.asarray(h.wall_s), y, label=name, lw=1)
    a1.set_xlabel("iteration")
    a2.set_xlabel("wall time (s)")
    for a in (a1, a2):
        a.set_ylabel("relative error vs full-aperture image")
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
    fig.suptitle("convergence: ‖X_k − X_ref‖² / ‖X_ref‖²", fontsize=10)
    out["convergence.png"] = _png(fig)

    g = sim.geometry
    if g.azimuth_deg is not None:
        fig = plt.figure(figsize=(4.5, 4.5))
        ax = fig.add_subplot(projection="polar")
        ax.set_theta_zero_location("N")
        ax.set_theta_direction(-1)
        ax.plot(np.deg2rad(g.azimuth_deg), 90 - g.elevation_deg, "r-", lw=3, label="imaging interval")
        track = sim.pass_track
        if track is not None:
            ax.plot(np.deg2rad(track[0]), 90 - track[1], "k-", lw=1, label="pass")
        ax.set_rlim(0, 90)
        ax.set_yticks([0, 30, 60, 90])
        ax.set_yticklabels(["90°", "60°", "30°", "0°"])
        ax.legend(fontsize=8, loc="lower left")
        ax.set_title("sky track (azimuth, elevation)", fontsize=9)
        out["sky_track.png"] = _png(fig)
    return out


# ---------------------------------------------------------------------------------------------
def output_files(run, *, device_description: str = "", figures: bool = True) -> dict:
    """Every output of ``run`` as {file name: bytes}."""
    report = report_dict(run, device_description)
    arrays = _arrays(run)
    files = {
        "scene.toml": scene_to_toml(run.simulation.scene).encode(),
        "data.npz": _npz_bytes(arrays),
        "data.mat": _mat_bytes(arrays, report),
        "report.json": (json.dumps(report, indent=2) + "\n").encode(),
        "report.md": report_markdown(report).encode(),
    }
    if figures:
        files.update(_figures(run))
    return files


def write_outputs(run, out_dir, *, force: bool = False, device_description: str = "", figures: bool = True,
                  folder=None) -> dict:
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
