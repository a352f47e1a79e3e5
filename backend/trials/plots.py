"""The paper's Figure 12: box plots of the step times by mode, as SVG or PNG bytes.

One panel per step and one for the total, a conventional and an assisted box in each,
drawn from the same (operator, set) pairs as Table 3 (`stats.select_pairs`) so that the
figure and the table describe the same runs. Each panel's title carries the row's p.

matplotlib is used without pyplot, on its Agg and SVG canvases: no GUI backend, no global
figure registry, nothing left open between requests. Style settings go through
`rc_context`, which changes matplotlib's global rcParams for its duration, so drawing is
serialised by a lock (the API answers requests on a thread pool).
"""

from __future__ import annotations

import io
import threading
from collections.abc import Iterable

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.backends.backend_svg import FigureCanvasSVG
from matplotlib.figure import Figure

from .stats import ROWS, format_p, pair_times, select_pairs, table3
from .store import Trial

COLOURS = {"conventional": "#9aa5b1", "assisted": "#2f7fd1"}
LABELS = ("conventional", "assisted")
SIZE_IN = (11.0, 3.6)
PNG_DPI = 120
# Reproducible SVG: fixed ids, no date; text stays text (searchable, small).
RC = {"svg.hashsalt": "uw3hil-trials", "svg.fonttype": "none", "font.size": 10.0}
_lock = threading.Lock()


def boxplot_figure(trials: Iterable[Trial]) -> Figure:
    """The figure: one box-plot panel per step and the total, both modes side by side."""
    trials = list(trials)
    pairs, _, _ = select_pairs(trials)
    table = table3(trials)
    # Fixed margins rather than a layout engine: measuring every label costs more than the
    # rest of the drawing, and the labels here are known.
    figure = Figure(figsize=SIZE_IN)
    figure.subplots_adjust(left=0.06, right=0.99, bottom=0.1, top=0.78, wspace=0.3)
    axes = figure.subplots(1, len(ROWS), squeeze=False)[0]
    for ax, step in zip(axes, ROWS, strict=True):
        row = table.row(step)
        p = format_p(row.p)
        ax.set_title(f"{step}\n" + ("(no test)" if row.p is None else f"p {_relation(p)}"))
        ax.set_ylabel("time (s)" if ax is axes[0] else "")
        ax.grid(axis="y", color="#dddddd", linewidth=0.6)
        ax.set_axisbelow(True)
        if not pairs:
            ax.text(0.5, 0.5, "no complete pairs", ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks([1, 2], LABELS)
            continue
        data = pair_times(pairs, step)
        boxes = ax.boxplot(
            data,
            tick_labels=LABELS,
            patch_artist=True,
            widths=0.55,
            medianprops={"color": "black"},
            flierprops={"marker": "+", "markeredgecolor": "#444444"},
        )
        for patch, mode in zip(boxes["boxes"], LABELS, strict=True):
            patch.set_facecolor(COLOURS[mode])
    figure.suptitle(
        f"Step times by mode over {len(pairs)} (operator, set) pairs "
        "(cable gripping task, paired t-test)"
    )
    return figure


def boxplot_svg(trials: Iterable[Trial]) -> bytes:
    """The figure as an SVG document (UTF-8)."""
    return _render(trials, "svg")


def boxplot_png(trials: Iterable[Trial]) -> bytes:
    """The figure as a PNG image, `PNG_DPI` dots per inch."""
    return _render(trials, "png")


def _render(trials: Iterable[Trial], kind: str) -> bytes:
    buffer = io.BytesIO()
    with _lock, matplotlib.rc_context(RC):
        figure = boxplot_figure(trials)
        if kind == "svg":
            FigureCanvasSVG(figure)
            figure.savefig(buffer, format="svg", metadata={"Date": None})
        else:
            FigureCanvasAgg(figure)
            figure.savefig(buffer, format="png", dpi=PNG_DPI, metadata={"Software": None})
    return buffer.getvalue()


def _relation(p: str) -> str:
    """'< 0.001' as it is, '0.019' as '= 0.019'."""
    return p if p.startswith("<") else f"= {p}"
