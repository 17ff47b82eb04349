"""Figure helpers shared by the run and sweep reports.

Figures use matplotlib's object API on an Agg canvas (no pyplot), so they never touch the
process-wide backend or need a display, and each is rendered to PNG bytes before anything is
written.
"""

from __future__ import annotations

import io
from typing import Any, Hashable

from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from saps_mjx.statistics.intervals import wilson_interval

# Points with error bars: the look every report's line plots share.
ERRORBAR_STYLE = dict(marker="o", ms=4, capsize=3, lw=1.5)
SUCCESS_LABEL = "success rate (Wilson 95% CI)"


def new_figure(width: float, height: float, ncols: int = 1, dpi: int = 120, sharey: bool = False):
    """A figure on its own Agg canvas and its row of ``ncols`` axes."""
    fig = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, ncols, sharey=sharey, squeeze=False)[0]


def png_bytes(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def colours(names: list[str]) -> dict[str, Any]:
    """One colour per name: tab10 when it suffices, else evenly spaced from a colormap."""
    cmap = colormaps["tab10"] if len(names) <= 10 else colormaps["turbo"]
    n = max(len(names) - 1, 1)
    return {name: cmap(i) if len(names) <= 10 else cmap(i / n) for i, name in enumerate(names)}


def success_points(counts: dict[Hashable, tuple[int, int]]) -> tuple[list, list[float], list[list[float]]]:
    """(xs sorted, success rates, [below, above] Wilson error bars) from x -> (successes, episodes)."""
    xs, ys, below, above = [], [], [], []
    for x in sorted(counts):
        k, n = counts[x]
        low, high = wilson_interval(k, n)
        xs.append(x)
        ys.append(k / n)
        below.append(k / n - low)
        above.append(high - k / n)
    return xs, ys, [below, above]


def tally(counts: dict, x: Hashable, successes: int, episodes: int) -> None:
    """Add a cell's successes and episodes to ``counts[x]`` (pooling cells of equal x)."""
    k, n = counts.get(x, (0, 0))
    counts[x] = (k + successes, n + episodes)
