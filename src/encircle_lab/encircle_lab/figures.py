"""The figures of the experiments and the safety sweep: one size rule, drawn off-screen."""

from __future__ import annotations

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 100


def new_figure(width_px: int, height_px: int) -> Figure:
    """Return an off-screen figure of ``width_px`` × ``height_px`` pixels at ``DPI``."""
    fig = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig
