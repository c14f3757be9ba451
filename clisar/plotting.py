"""Figures for the report, the sweep summaries and the benchmarks: matplotlib (the optional
extra ``clisar[plot]``) on its file-only backend, imported on first use."""

from __future__ import annotations

import importlib.util
import io

import numpy as np

from .errors import ClisarError

#: what to install for figures
INSTALL_HINT = "pip install 'clisar[plot]' (matplotlib)"


def available() -> bool:
    """True when matplotlib is installed."""
    return importlib.util.find_spec("matplotlib") is not None


def require(what: str = "figures") -> None:
    """Raise :class:`~clisar.errors.ClisarError` naming ``pip install 'clisar[plot]'`` when
    matplotlib is missing; ``what``: the feature that needs it."""
    if not available():
        raise ClisarError(f"matplotlib is needed for {what}: {INSTALL_HINT}")


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display needed)."""
    require("figures")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_bytes(fig, dpi: int = 110) -> bytes:
    """The figure as PNG bytes (tight bounding box); the figure is closed."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    pyplot().close(fig)
    return buf.getvalue()


def target_limits(geometry, margin_cells: float = 4.0) -> tuple:
    """((x0, x1), (r0, r1)) in metres: the target's projected extent on the image plane
    (``geometry.scatterer_cross_range_m``, ``scatterer_range_m``) plus a margin of at least
    ``margin_cells`` cells or 15 % of the extent, inside the image window; the whole window
    along an axis without scatterers in it. For ``ImagingResult.plot(limits=...)``."""
    g = geometry
    lims = []
    for pos, ax, step in ((g.scatterer_cross_range_m, g.cross_range_axis_m, g.cross_range_pixel_m),
                          (g.scatterer_range_m, g.range_axis_m, g.range_pixel_m)):
        lo_w, hi_w = float(ax[0]) - step / 2, float(ax[-1]) + step / 2
        pos = np.zeros(0) if pos is None else np.asarray(pos, np.float64)
        pos = pos[(pos >= lo_w) & (pos < hi_w)]
        if pos.size == 0:
            lims.append((lo_w, hi_w))
            continue
        pad = max(margin_cells * step, 0.15 * float(np.ptp(pos)))
        lims.append((max(lo_w, float(pos.min()) - pad), min(hi_w, float(pos.max()) + pad)))
    return tuple(lims)
