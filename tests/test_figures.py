"""The report's figures are readable at every radar preset: no two pieces of text (tick labels,
axis labels, titles, legends, colour-bar labels, annotations) overlap, on an X (the demo's), a
Ku and a W run with the preset's window, axes and panels at a fraction of its samples; what the figures and the
report say about time (the convergence clock, the reference solves) agrees with the table; and
ImagingResult.plot titles and crops as documented, or names the extra it needs."""

import dataclasses
import itertools
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from clisar.pipeline import run
from clisar.report import figures, report_dict
from clisar.scene import preset_scene

#: M = N samples of the reduced runs; the bandwidth is cut by the same factor and the PRF kept,
#: so the range and cross-range windows, the cropped view and the panels stay the preset's
SAMPLES = 64


def _reduced(preset: str, **changes):
    scene = preset_scene(preset)
    factor = SAMPLES / scene.radar.n_freqs
    smaller = {"radar.n_freqs": SAMPLES, "radar.n_pulses": SAMPLES, "radar.bandwidth_hz": scene.radar.bandwidth_hz * factor}
    if preset != "x":
        # the preset's migration makes "auto" pick the polar format; at a fraction of the
        # bandwidth and CPI it would pick range-Doppler: name the formation the preset images with
        smaller["imaging.formation"] = "polar"
    return scene.replace(**smaller, **changes)


SCENES = {
    "x": lambda: _reduced("x"),  # the demo's: five methods, six panels
    "ku": lambda: _reduced("ku"),
    # with a quadratic phase error and PGA, so that the phase-history figure is drawn too
    "w": lambda: _reduced("w", **{"motion.quadratic_phase_rad": 3.0, "imaging.autofocus": "pga"}),
}


def _texts(fig) -> list:
    """[(description, window extent in pixels)] of every visible, non-empty text of ``fig``."""
    from matplotlib.text import Text

    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    out = []

    def add(what, artist):
        if artist is None or not artist.get_visible():
            return
        if isinstance(artist, Text) and not artist.get_text().strip():
            return
        box = artist.get_window_extent(renderer)
        if box.width > 0 and box.height > 0:
            out.append((what, box))

    for t in fig.texts:  # the suptitle among them
        add(f"figure text {t.get_text()!r}", t)
    for leg in fig.legends:
        add("figure legend", leg)
    for i, ax in enumerate(fig.axes):
        if not ax.get_visible():
            continue
        name = f"axes {i} ({ax.get_title() or ax.get_ylabel() or ax.get_xlabel()!r})"
        for t in (ax.title, ax._left_title, ax._right_title):
            add(f"{name} title", t)
        for which, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            if not axis.get_visible():
                continue
            add(f"{name} {which} label", axis.label)
            add(f"{name} {which} offset", axis.get_offset_text())
            for tick in axis._update_ticks():  # the ticks drawn: those inside the view
                for label in (tick.label1, tick.label2):
                    add(f"{name} {which} tick {label.get_text()!r}", label)
        if ax.get_legend() is not None:
            add(f"{name} legend", ax.get_legend())
        for t in ax.texts:
            add(f"{name} text {t.get_text()!r}", t)
    return out


def _overlaps(fig, tolerance_px: float = 1.0) -> list:
    """Pairs of texts whose boxes share more than ``tolerance_px`` in both directions."""
    found = []
    for (a, ba), (b, bb) in itertools.combinations(_texts(fig), 2):
        w = min(ba.x1, bb.x1) - max(ba.x0, bb.x0)
        h = min(ba.y1, bb.y1) - max(ba.y0, bb.y0)
        if w > tolerance_px and h > tolerance_px:
            found.append(f"{a} and {b}")
    return found


@pytest.fixture(scope="module", params=sorted(SCENES))
def preset_run(request, device):
    stages = []
    return request.param, run(SCENES[request.param](), device=device, progress=stages.append), stages


@pytest.fixture(scope="module")
def preset_figures(preset_run):
    pytest.importorskip("matplotlib")
    from clisar.plotting import pyplot

    preset, result, _ = preset_run
    figs = figures(result)
    yield preset, result, figs
    for fig in figs.values():
        pyplot().close(fig)


def test_every_figure_is_drawn(preset_figures):
    preset, result, figs = preset_figures
    expected = {"comparison.png", "range_profiles.png", "convergence.png", "sky_track.png"}
    expected |= {f"image_{name}.png" for name in result.methods}
    if preset == "w":
        expected.add("phase_history.png")
    assert expected <= set(figs), sorted(figs)


def test_no_text_overlaps_another(preset_figures):
    preset, _, figs = preset_figures
    bad = {name: _overlaps(fig) for name, fig in figs.items()}
    bad = {name: pairs for name, pairs in bad.items() if pairs}
    assert not bad, f"{preset}: overlapping text in " + "; ".join(f"{n}: {', '.join(p[:4])}" for n, p in bad.items())


def test_the_overlap_check_sees_an_overlap():
    # the check itself: two labels on the same spot are found, tick labels apart are not
    pytest.importorskip("matplotlib")
    from clisar.plotting import pyplot

    plt = pyplot()

    fig, ax = plt.subplots()
    ax.set_xticks([0.0, 0.5, 1.0])
    assert not _overlaps(fig)
    ax.text(0.5, 0.5, "a label", transform=ax.transAxes)
    ax.text(0.5, 0.5, "on another", transform=ax.transAxes)
    assert len(_overlaps(fig)) == 1
    plt.close(fig)


def test_convergence_times_are_the_tables_clock(preset_run):
    # the history counts from the start of the call, as runtime_s does: the curves of the
    # convergence figure end where the table's run time says (autofocus included, on w)
    _, result, _ = preset_run
    timed = [m.result for m in result.methods.values() if m.result.history is not None and len(m.result.history)]
    assert timed
    for res in timed:
        t = res.history.wall_s
        assert res.setup_s < t[0] and np.all(np.diff(t) >= 0) and t[-1] <= res.runtime_s
        if res.autofocus != "none":
            assert t[0] > res.autofocus_s  # the estimation came first


def test_reference_solves_are_timed_and_their_own_stage(preset_run):
    _, result, stages = preset_run
    first_imaging = next(i for i, s in enumerate(stages) if s.startswith("imaging "))
    assert "reference solves" in stages[:first_imaging]
    total = sum(m.reference.runtime_s for m in result.methods.values())
    assert result.timings_s["reference"] == pytest.approx(total)
    assert 0 < result.timings_s["reference"] < result.timings_s["image"]
    report = report_dict(result)
    assert report["timings_s"]["reference"] == pytest.approx(total)
    for name, m in result.methods.items():
        assert report["methods"][name]["reference_s"] == pytest.approx(m.reference.runtime_s)


def test_plot_titles_with_method_and_loss_and_crops_to_the_target(preset_run):
    pytest.importorskip("matplotlib")
    from clisar.plotting import pyplot, target_limits

    _, result, _ = preset_run
    g = result.simulation.geometry
    (x0, x1), (r0, r1) = target_limits(g)
    inside = (g.scatterer_range_m >= g.range_axis_m[0]) & (g.scatterer_range_m <= g.range_axis_m[-1])
    assert x0 < g.scatterer_cross_range_m.min() and g.scatterer_cross_range_m.max() < x1
    assert r0 < g.scatterer_range_m[inside].min() and g.scatterer_range_m[inside].max() < r1
    assert (x1 - x0) < np.ptp(g.cross_range_axis_m) or (r1 - r0) < np.ptp(g.range_axis_m)  # a crop, not the window
    plt = pyplot()
    res = result.methods["iadmm"].result
    for loss, expected in (("l2", "iadmm"), ("lad", "iadmm (LAD loss)"), ("huber", "iadmm (Huber loss)")):
        fig, ax = plt.subplots()
        dataclasses.replace(res, loss=loss, formation="rd").plot(ax, limits=target_limits(g))
        assert ax.get_title() == expected
        assert ax.get_xlim() == pytest.approx((x0, x1)) and ax.get_ylim() == pytest.approx((r0, r1))
        plt.close(fig)


#: a child process in which matplotlib cannot be imported (as without the [plot] extra)
NO_MATPLOTLIB = textwrap.dedent("""
    import importlib.abc, importlib.util, sys

    class Refuse(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] == "matplotlib":
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, Refuse())
    find_spec = importlib.util.find_spec
    importlib.util.find_spec = lambda name, package=None: (
        None if name.split(".")[0] == "matplotlib" else find_spec(name, package))
    import numpy as np
    from clisar.errors import ClisarError
    from clisar.imaging import reconstruct

    y = np.ones((8, 8), np.complex64)
    res = reconstruct(y, np.ones((8, 8), bool), method="rd", engine="numpy")
    try:
        res.plot()
    except ClisarError as exc:
        print("ClisarError:", exc)
""")


def test_plot_without_matplotlib_names_the_extra(tmp_path):
    proc = subprocess.run([sys.executable, "-c", NO_MATPLOTLIB], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "ClisarError:" in proc.stdout and "pip install 'clisar[plot]'" in proc.stdout, proc.stdout
