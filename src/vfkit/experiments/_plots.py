"""The experiments' outputs: a figure that draws without a display, the axes of a series
over time, and a text file written whole."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def figure(w: float, h: float) -> Figure:
    """A matplotlib figure of ``w`` × ``h`` inches at 110 dpi on the Agg canvas (no display,
    no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def finish_series(ax: Axes, title: str, ylabel: str) -> None:
    """Title, labels (time in s along x), grid and legend of a panel of series over time."""
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def write_atomic(path, text: str) -> None:
    """Write ``text`` to ``path`` (a pathlib.Path) whole: to ``.partial`` beside it, then
    renamed over it, so an interrupted run leaves the old file or the new, never half."""
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text)
    tmp.replace(path)
