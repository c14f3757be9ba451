"""Sweep summaries: mean ± spread over seeds, a markdown report and metric-against-axis plots.

The report layer of a sweep (the only sweep module that plots). For every combination of the
varied keys, each method's metrics are averaged over the seeds that succeeded; the spread is
the sample standard deviation over seeds. A plot per varied axis shows each metric against
that axis, one line per method, with one panel column per combination of the other axes (up
to :data:`MAX_PANELS`; beyond that the other axes are averaged over, and the title says so).
"""

from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path

import numpy as np

from .._io import write_atomic

__all__ = ["aggregate", "write_summary", "PLOT_METRICS", "SUMMARY_METRICS", "MAX_PANELS"]

#: metrics plotted against each axis (row order of each figure)
PLOT_METRICS = ("nmse_db", "nmse_truth_db", "entropy", "tbr_db", "pd", "false_alarms", "runtime_s")
#: metrics averaged in summary.csv and summary.md: the plotted ones and the point targets'
#: impulse-response means (NaN, and left out of summary.md, where no scatterer is isolated)
SUMMARY_METRICS = PLOT_METRICS + ("irw_range_m", "irw_cross_range_m", "pslr_db", "islr_db")
MAX_PANELS = 4
_LABELS = {"nmse_db": "NMSE vs full aperture (dB)", "nmse_truth_db": "NMSE vs truth (dB)", "entropy": "entropy",
           "tbr_db": "TBR (dB)", "runtime_s": "run time (s)", "contrast": "contrast", "iterations": "iterations",
           "pd": "Pd (CFAR)", "false_alarms": "false alarms (CFAR)"}


def _key(v):
    return tuple(v) if isinstance(v, list) else v


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "+".join(str(x) for x in v)
    return str(v)


def aggregate(rows: list, varied_keys: list, methods: list, metrics=SUMMARY_METRICS) -> list:
    """One dict per (combination of varied keys, method): the key values, ``method``, ``n``
    (seeds that succeeded), ``<metric>_mean`` and ``<metric>_std`` (NaN where undefined)."""
    groups: dict = {}
    for row in rows:
        if row["status"] != "ok":
            continue
        groups.setdefault(tuple(_key(row[k]) for k in varied_keys), []).append(row)
    out = []
    for combo, members in groups.items():
        for m in methods:
            ran = [r for r in members if np.isfinite(json_number(r.get(f"{m}.runtime_s")))]
            if not ran:
                continue  # the method did not run in this combination
            entry = dict(zip(varied_keys, combo)) | {"method": m, "n": len(ran)}
            for metric in metrics:
                vals = np.array([json_number(r.get(f"{m}.{metric}")) for r in ran], float)
                vals = vals[~np.isnan(vals)]  # ±inf stays (an exact reconstruction has NMSE -inf dB)
                with np.errstate(invalid="ignore"):
                    mean = float(vals.mean()) if vals.size else math.nan
                    std = float(vals.std(ddof=1)) if vals.size > 1 else (0.0 if vals.size else math.nan)
                entry[f"{metric}_mean"], entry[f"{metric}_std"] = mean, (std if np.isfinite(mean) else math.nan)
            out.append(entry)
    return out


def _mean(values) -> float:
    a = np.array(values, float)
    a = a[~np.isnan(a)]
    with np.errstate(invalid="ignore"):
        return float(a.mean()) if a.size else math.nan


def json_number(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def write_summary(result, out=None) -> list:
    """summary.csv, summary.md and plots/*.png for a :class:`~clisar.sweeps.runner.SweepResult`.

    Returns the paths written (into ``out``, default the result's folder)."""
    if out is None and result.out is None:
        from ..errors import ClisarValueError

        raise ClisarValueError("out: the sweep ran without a results folder; pass out= here or to clisar.sweep")
    out = Path(out if out is not None else result.out)
    rows = result.rows()
    keys = result.spec.varied_keys
    methods = result.spec.methods
    table = aggregate(rows, keys, methods)
    files = [_write_csv(out / "summary.csv", table)]
    from .. import plotting

    plots = plot_axes(table, keys, methods, out / "plots") if plotting.available() else []
    files += plots
    write_atomic(out / "summary.md", markdown(result, table, keys, methods, plots, out).encode())
    files.append(out / "summary.md")
    return files


def _write_csv(path: Path, table: list) -> Path:
    buf = io.StringIO()
    if table:
        w = csv.DictWriter(buf, fieldnames=list(table[0]), lineterminator="\n")
        w.writeheader()
        for row in table:
            w.writerow({k: (_fmt(v) if isinstance(v, (list, tuple)) else ("" if isinstance(v, float) and math.isnan(v)
                                                                          else v)) for k, v in row.items()})
    write_atomic(path, buf.getvalue().encode())
    return path


def _numeric(values) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text)


def plot_axes(table: list, keys: list, methods: list, folder: Path, metrics=PLOT_METRICS) -> list:
    """One PNG per varied axis with at least two values: ``<axis>.png``; returns the paths."""
    if not table or not keys:
        return []
    from ..plotting import png_bytes, pyplot

    plt = pyplot()
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for axis in keys:
        xs = sorted({_key(e[axis]) for e in table}, key=lambda v: (str(type(v)), v))
        if len(xs) < 2:
            continue
        others = [k for k in keys if k != axis]
        combos = sorted({tuple(_key(e[k]) for k in others) for e in table}, key=str)
        averaged = len(combos) > MAX_PANELS
        panels = [None] if averaged else combos
        numeric = _numeric(xs)
        pos = {x: (x if numeric else i) for i, x in enumerate(xs)}
        shown = [m for m in metrics if any(np.isfinite(e.get(f"{m}_mean", math.nan)) for e in table)]
        fig, axs = plt.subplots(len(shown), len(panels), figsize=(3.6 * len(panels) + 0.6, 2.3 * len(shown) + 0.6),
                                squeeze=False, sharex=True)
        for j, combo in enumerate(panels):
            for i, metric in enumerate(shown):
                ax = axs[i][j]
                for method in methods:
                    pts = [e for e in table if e["method"] == method and
                           (combo is None or tuple(_key(e[k]) for k in others) == combo)]
                    if not pts:
                        continue
                    by_x = {}
                    for e in pts:
                        by_x.setdefault(_key(e[axis]), []).append(e)
                    xv = [x for x in xs if x in by_x]
                    # averaged panels: the mean of the combinations' means, spread = their mean spread
                    mean = [_mean([e[f"{metric}_mean"] for e in by_x[x]]) for x in xv]
                    std = [_mean([e[f"{metric}_std"] for e in by_x[x]]) for x in xv]
                    # one colour per method in every panel (a method may be missing from some)
                    ax.errorbar([pos[x] for x in xv], mean, yerr=std, marker="o", ms=3, capsize=2,
                                color=f"C{methods.index(method) % 10}", label=method)
                ax.grid(alpha=0.3)
                if j == 0:
                    ax.set_ylabel(_LABELS.get(metric, metric), fontsize=8)
                if i == 0:
                    title = ("mean over " + ", ".join(others)) if combo is None else \
                        ", ".join(f"{k.rsplit('.', 1)[-1]}={_fmt(v)}" for k, v in zip(others, combo))
                    ax.set_title(title or "", fontsize=8)
                if i == len(shown) - 1:
                    ax.set_xlabel(axis, fontsize=8)
                    if not numeric:
                        ax.set_xticks(range(len(xs)), [_fmt(x) for x in xs], fontsize=7, rotation=20)
                ax.tick_params(labelsize=7)
        handles = [plt.Line2D([], [], color=f"C{i % 10}", marker="o", ms=3, label=m) for i, m in enumerate(methods)]
        fig.legend(handles=handles, loc="upper right", fontsize=7, ncol=min(len(methods), 5))
        fig.suptitle(f"metrics against {axis} (mean ± std over seeds)", fontsize=9)
        path = folder / f"{_slug(axis)}.png"
        write_atomic(path, png_bytes(fig))
        paths.append(path)
    return paths


def markdown(result, table, keys, methods, plots, out: Path) -> str:
    spec = result.spec
    n_ok, n_err = len(result.ok), len(result.failed)
    pending = len(result.cases) - n_ok - n_err
    per_min = 60.0 * result.ran / result.wall_s if result.ran and result.wall_s > 0 else math.nan
    lines = [f"# Sweep {spec.name!r}", "",
             f"{len(result.cases)} cases ({' × '.join(f'{len(v)} {k}' for k, v in spec.axes.items()) or 'no axes'}"
             f"{f' × {len(spec.cases)} explicit cases' if spec.cases != [{}] else ''} × {len(spec.seeds)} seeds): "
             f"{n_ok} ok, {n_err} failed{f', {pending} pending' if pending else ''}. This run: {result.ran} ran, "
             f"{result.skipped} already finished, {result.wall_s:.1f} s ({per_min:.1f} cases/min), scheduler "
             f"{result.scheduler}.", "",
             "Files: `results.csv` (one row per case), `summary.csv` (mean and std over seeds), `cases/<id>.json` "
             "(each case's record), `sweep.toml` (the resolved sweep)" +
             (", `data/<id>.npz` (arrays, listed in results.csv's `data_file`)" if len(spec.save) > 1 else "") + ".", ""]
    devices = sorted({r.get("device", "") for r in result.records.values() if r.get("device")})
    if devices:
        lines += ["Devices: " + "; ".join(devices), ""]
    if result.failed:
        lines += ["## Failed cases", "", "| case | parameters | error |", "|---|---|---|"]
        for c in result.failed:
            err = result.records[c.case_id].get("error", {})
            msg = f"{err.get('type', '')}: {err.get('message', '')}".replace("|", "\\|").replace("\n", " ")
            lines.append(f"| `{c.case_id}` | {c.label} | {msg[:300]} |")
        lines.append("")
    if table:
        shown = [m for m in SUMMARY_METRICS
                 if any(np.isfinite(e.get(f"{m}_mean", math.nan)) for e in table)]
        lines += ["## Mean ± std over seeds", "",
                  "| " + " | ".join(list(keys) + ["method", "n"] + shown) + " |",
                  "|" + "---|" * (len(keys) + 2 + len(shown))]
        for e in table:
            cells = [_fmt(e[k]) for k in keys] + [e["method"], str(e["n"])]
            cells += [f"{e[f'{m}_mean']:.3g} ± {e[f'{m}_std']:.2g}" if np.isfinite(e[f"{m}_mean"]) else "–" for m in shown]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if plots:
        lines += ["## Plots", ""] + [f"![{p.stem}]({p.relative_to(out).as_posix()})" for p in plots] + [""]
    else:
        from .. import plotting

        if not plotting.available():
            lines += [f"(No plots: matplotlib is not installed; {plotting.INSTALL_HINT}.)", ""]
    return "\n".join(lines)

