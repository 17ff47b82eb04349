"""Figure helpers shared by the run and sweep reports.

Figures use matplotlib's object API on an Agg canvas (no pyplot), so they never touch the
process-wide backend or need a display, and each is rendered to PNG bytes before anything is
written.
"""

from __future__ import annotations

import io
import math
import textwrap
from typing import Any, Hashable, Sequence

from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from saps_mjx.statistics.intervals import wilson_interval
from saps_mjx.statistics.rows import is_number

# Points with error bars: the look every report's line plots share.
ERRORBAR_STYLE = dict(marker="o", ms=4, capsize=3, lw=1.5)
# The same points with no line joining them, for x values that are not one ordered series.
POINTS_STYLE = {**ERRORBAR_STYLE, "ls": "none"}
SUCCESS_LABEL = "success rate (Wilson 95% CI)"

TITLE_POINTS = 11  # font size of figure and panel titles (a choice: a little above the labels)
# A character's mean width as a fraction of the font size: a choice that errs wide, so a wrapped title fits.
CHAR_WIDTH_EM = 0.6
LEGEND_HEIGHT_SHARE = 0.9  # an outside legend gets more columns once it is taller than this share of the figure
TICK_DIGITS = 3  # significant digits of a numeric tick label (a choice), more only where values would merge
SAVE_PAD_INCHES = 0.1  # margin kept around what a tight save crops to (a choice)
# Marker shapes cycled beyond tab10, so neighbours on the colormap still look different (a choice).
MARKERS = ("o", "s", "^", "D", "v")


def new_figure(width: float, height: float, ncols: int = 1, dpi: int = 120, sharey: bool = False,
               width_ratios: Sequence[float] | None = None):
    """A figure on its own Agg canvas and its row of ``ncols`` axes."""
    fig = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, ncols, sharey=sharey, squeeze=False, width_ratios=width_ratios)[0]


def png_bytes(fig: Figure) -> bytes:
    """The figure as PNG, cropped (or grown) to what it draws so no legend or title is cut off."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight", pad_inches=SAVE_PAD_INCHES)
    return buf.getvalue()


def colours(names: list[str]) -> dict[str, Any]:
    """One colour per name, never repeated: tab10 when it suffices, else evenly spaced on turbo."""
    if len(names) <= 10:
        return {name: colormaps["tab10"](i) for i, name in enumerate(names)}
    n = len(names) - 1
    return {name: colormaps["turbo"](i / n) for i, name in enumerate(names)}


def markers(names: list[str]) -> dict[str, str]:
    """One marker per name: all circles within tab10, cycled shapes beyond (see :data:`MARKERS`)."""
    return {name: "o" if len(names) <= 10 else MARKERS[i % len(MARKERS)] for i, name in enumerate(names)}


def wrapped(text: str, width_inches: float, points: float = TITLE_POINTS) -> str:
    """``text`` broken into lines that fit ``width_inches`` at ``points`` font size."""
    chars = max(int(width_inches * 72 / (CHAR_WIDTH_EM * points)), 10)
    lines = textwrap.wrap(text, chars, break_on_hyphens=False)
    # As many lines, as even as they go: no last line of one word under a full one.
    for even in range(math.ceil(len(text) / max(len(lines), 1)), chars):
        balanced = textwrap.wrap(text, even, break_on_hyphens=False)
        if len(balanced) == len(lines):
            lines = balanced
            break
    return "\n".join(lines)


def set_suptitle(fig: Figure, *lines: str) -> None:
    """A figure title wrapped to the figure's current width, each of ``lines`` (empty ones left out)
    starting a line of its own: what the figure is about, then what it shows."""
    fig.suptitle("\n".join(wrapped(line, fig.get_figwidth()) for line in lines if line), fontsize=TITLE_POINTS)


def set_title(ax, text: str) -> None:
    """A panel title wrapped to the panel's width (its share of the figure, before any legend)."""
    spec = ax.get_subplotspec()
    grid = spec.get_gridspec()
    ratios = grid.get_width_ratios() or [1] * grid.ncols
    columns = spec.colspan
    width = ax.get_figure().get_figwidth() * sum(ratios[columns.start:columns.stop]) / sum(ratios)
    ax.set_title(wrapped(text, width), fontsize=TITLE_POINTS)


def outside_legend(fig: Figure, handles: list, labels: list[str], title: str | None = None):
    """One legend for the whole figure, right of the axes, in as many columns as its height needs.

    The figure is widened by the legend's width, so the axes keep their size however many
    entries there are; constrained layout keeps the legend clear of them.
    """
    if not handles:
        return None
    renderer = fig.canvas.get_renderer()
    available = LEGEND_HEIGHT_SHARE * fig.get_figheight() * fig.dpi

    def place(ncols: int):
        return fig.legend(handles, labels, loc="outside right upper", title=title, fontsize="small",
                          title_fontsize="small", ncols=ncols)

    legend = place(1)
    ncols = math.ceil(legend.get_window_extent(renderer).height / available)
    if ncols > 1:
        legend.remove()
        legend = place(ncols)
    axes_width = fig.get_figwidth()
    fig.set_figwidth(axes_width + legend.get_window_extent(renderer).width / fig.dpi)
    title = getattr(fig, "_suptitle", None)  # matplotlib keeps no public handle on it
    if title is not None:  # centred over the axes it was wrapped to, not over them and the legend
        title.set_x(0.5 * axes_width / fig.get_figwidth())
    return legend


def legend_entries(axes) -> tuple[list, list[str]]:
    """Each label once over all ``axes`` (a method recurs in every panel), for :func:`outside_legend`."""
    entries: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            entries.setdefault(label, handle)
    return list(entries.values()), list(entries)


def _number_label(v, digits: int) -> str:
    # Whole numbers read as themselves (1200, not 1.2e+03); others at ``digits`` significant digits.
    x = float(v)
    return str(int(x)) if x.is_integer() and abs(x) < 1e6 else f"{x:.{digits}g}"


def tick_labels(values: Sequence) -> list[str]:
    """Short labels for tick values: numbers at :data:`TICK_DIGITS` significant digits, or more
    only where two distinct values would otherwise read the same; other values as text."""
    if not all(is_number(v) for v in values):
        return [str(v) for v in values]
    distinct = len(set(values))
    for digits in range(TICK_DIGITS, 16):
        labels = [_number_label(v, digits) for v in values]
        if len(set(labels)) == distinct:
            break
    return labels


TICK_POINTS = 10.0  # matplotlib's default tick label size, which the reports keep


def label_rotation(labels: Sequence[str], spacing_inches: float, points: float = TICK_POINTS) -> int:
    """0 when the longest label fits the spacing between ticks, else 90 (vertical labels never
    run into their neighbours, as long as the spacing exceeds one line)."""
    longest = max((len(s) for s in labels), default=0) * CHAR_WIDTH_EM * points / 72
    return 0 if longest < spacing_inches else 90


def hide_overlapping(fig: Figure, texts: list) -> int:
    """Hide each of ``texts`` that overlaps one shown before it; how many were hidden.

    For labels placed at data points (which may crowd), drawn in order of importance.
    """
    renderer = fig.canvas.get_renderer()
    fig.draw_without_rendering()  # lays the figure out, so the extents are final
    shown, hidden = [], 0
    for text in texts:
        box = text.get_window_extent(renderer)
        if any(box.overlaps(other) for other in shown):
            text.set_visible(False)
            hidden += 1
        else:
            shown.append(box)
    return hidden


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
