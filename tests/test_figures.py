"""Figure helpers: rounded tick labels, colours that never repeat, legends and titles that fit.

The layout checks here (:func:`drawn_texts`, :func:`overlapping_texts`, :func:`outside_figure`)
look at a figure as matplotlib lays it out, before it is saved; the report tests use them too.
"""

from __future__ import annotations

from unittest import mock

from matplotlib.text import Text

from saps_mjx.reports import figures

SLACK_PX = 1.0  # extents touching by a pixel do not count as overlapping (anti-aliasing, rounding)


def drawn_texts(fig) -> list[tuple[Text, object]]:
    """(text, window extent) of every non-empty text the figure draws, in drawing order.

    Recorded while drawing, so tick labels matplotlib made but does not draw are left out.
    """
    drawn = []
    original = Text.draw

    def record(self, renderer):
        original(self, renderer)
        if self.get_visible() and self.get_text().strip():
            drawn.append((self, self.get_window_extent(renderer)))

    with mock.patch.object(Text, "draw", record):
        fig.canvas.draw()
    return drawn


def _overlap(a, b) -> bool:
    return (min(a.x1, b.x1) - max(a.x0, b.x0) > SLACK_PX) and (min(a.y1, b.y1) - max(a.y0, b.y0) > SLACK_PX)


def overlapping_texts(fig) -> list[tuple[str, str]]:
    """Pairs of drawn texts whose extents overlap."""
    texts = drawn_texts(fig)
    return [(a.get_text(), b.get_text()) for i, (a, box_a) in enumerate(texts) for b, box_b in texts[i + 1:]
            if _overlap(box_a, box_b)]


def outside_figure(fig, boxes) -> list:
    """The extents among ``boxes`` that stick out of the figure."""
    frame = fig.bbox
    return [b for b in boxes if b.x0 < frame.x0 - SLACK_PX or b.y0 < frame.y0 - SLACK_PX
            or b.x1 > frame.x1 + SLACK_PX or b.y1 > frame.y1 + SLACK_PX]


def texts_outside(fig) -> list[str]:
    """The drawn texts (titles, labels, legend entries) that stick out of the figure."""
    texts = drawn_texts(fig)
    out = outside_figure(fig, [box for _, box in texts])
    return [t.get_text() for t, box in texts if box in out]


def legend_clear_of_axes(fig) -> bool:
    """Whether the figure's legend lies inside the figure and covers none of its axes."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    (legend,) = fig.legends
    box = legend.get_window_extent(renderer)
    return not outside_figure(fig, [box]) and not any(_overlap(box, ax.get_window_extent(renderer))
                                                       for ax in fig.axes)


def _legend_figure(n: int):
    fig, axes = figures.new_figure(6, 3, ncols=2)
    names = [f"arm_{i}_with_a_long_label" for i in range(n)]
    for ax in axes:
        for name, colour in figures.colours(names).items():
            ax.plot([0, 1], [0, 1], color=colour, label=name)
    figures.outside_legend(fig, *figures.legend_entries(axes), title="method")
    return fig


def test_tick_labels_round_to_three_digits_unless_values_would_merge():
    assert figures.tick_labels([1.31607, 13.1607, 0.00131607]) == ["1.32", "13.2", "0.00132"]
    assert figures.tick_labels([1.0001, 1.0002]) == ["1.0001", "1.0002"]
    assert figures.tick_labels([1000, 12000.0, 2.5]) == ["1000", "12000", "2.5"]
    assert figures.tick_labels(["fast", 3]) == ["fast", "3"]


def test_colours_never_repeat():
    for n in (2, 10, 11, 30):
        names = [f"m{i}" for i in range(n)]
        assert len(set(figures.colours(names).values())) == n


def test_outside_legend_fits_for_two_and_thirty_entries():
    for n in (2, 30):  # thirty entries are taller than the 3-inch figure in one column
        fig = _legend_figure(n)
        assert legend_clear_of_axes(fig), n
        assert not overlapping_texts(fig), n
    assert fig.get_figwidth() > 6  # widened for the legend rather than squeezing the axes


def test_long_titles_wrap_inside_the_figure():
    fig, (ax,) = figures.new_figure(4, 3)
    figures.set_suptitle(fig, "a figure title far longer than four inches of text can hold on one line " * 2)
    figures.set_title(ax, "a panel title that would run past the panel's edges without wrapping")
    assert not texts_outside(fig)
    assert not overlapping_texts(fig)


def test_hide_overlapping_keeps_the_first_label_of_a_crowd():
    fig, (ax,) = figures.new_figure(4, 3)
    labels = [ax.annotate(f"arm {i}", (0.5, 0.5 + 0.001 * i)) for i in range(3)]
    ax.annotate("elsewhere", (0.05, 0.05))
    assert figures.hide_overlapping(fig, labels) == 2
    assert [t.get_visible() for t in labels] == [True, False, False]
    assert not overlapping_texts(fig)
