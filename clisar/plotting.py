"""Figures for the report, the sweep summaries and the benchmarks: matplotlib (the optional
extra ``clisar[plot]``) on its file-only backend, imported on first use."""

from __future__ import annotations

import importlib.util
import io

from .errors import ClisarError

#: what to install for figures
INSTALL_HINT = "pip install 'clisar[plot]' (matplotlib)"


def available() -> bool:
    """True when matplotlib is installed."""
    return importlib.util.find_spec("matplotlib") is not None


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display needed)."""
    if not available():
        raise ClisarError(f"figures need matplotlib: {INSTALL_HINT}")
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
