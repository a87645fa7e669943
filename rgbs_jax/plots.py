"""The project's PNG figures, drawn with matplotlib's Agg backend.

Learning curves (`metrics.plot_curves`, `metrics.plot_panels`; also `bench.precision`), an
evaluation's success bars with Wilson whiskers (`evaluate.bar_chart_png`) and the tables' grouped
bars (`tables.grouped_bars_png`) all come through here. Figures are built with the object API
(`matplotlib.figure.Figure` on a `FigureCanvasAgg`), never through pyplot: no GUI backend is
chosen, no global figure state is kept, and plotting from a training loop or a thread leaves
nothing open. Files are written to a temp sibling and renamed, so a killed writer never leaves
half a PNG.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

DPI = 100


def figure(width_in: float, height_in: float, nrows: int = 1, ncols: int = 1, **kw):
    """(Figure on an Agg canvas, (nrows, ncols) array of Axes) of width x height inches at `DPI`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # pylint: disable=import-outside-toplevel
    from matplotlib.figure import Figure  # pylint: disable=import-outside-toplevel

    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def save_png(fig, path: str | os.PathLike) -> str:
    """Writes `fig` as a PNG to `path` (atomically: temp sibling, then rename); returns the path."""
    path = os.fspath(path)
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        fig.savefig(tmp, format="png", dpi=DPI, facecolor="white")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def rgb(colour: Sequence[float]) -> tuple[float, float, float]:
    """A (0-255) RGB triple (the project's colour tables) as matplotlib's (0-1) colour."""
    return tuple(float(c) / 255.0 for c in colour)


def percent_axis(ax, label: str = "success rate (%)") -> None:
    """The y axis of a success-rate plot: 0 to 100 %, ticks every 25, light grid."""
    from matplotlib.ticker import PercentFormatter  # pylint: disable=import-outside-toplevel

    ax.set_ylim(0, 105)
    ax.set_yticks([0, 25, 50, 75, 100])
    ax.yaxis.set_major_formatter(PercentFormatter(decimals=0))
    ax.set_ylabel(label)
    ax.grid(axis="y", color="0.88", linewidth=0.8)
    ax.set_axisbelow(True)
