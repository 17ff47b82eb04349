"""The report's section that links each recorded episode's video (``run --videos N``) with its outcomes."""

from __future__ import annotations

from saps_mjx.reports.tables import collapsed, md_table, unique

OPEN_ROWS = 12  # videos listed open before the table folds (a choice: one variant set of a default run)


def _outcome(succeeded) -> str:
    return "n/a" if succeeded is None else ("success" if succeeded else "failure")


def videos_markdown(videos: list[dict]) -> list[str]:
    """A heading and a table, one row per video: variant, episode, each method's outcome, the link.
    ``videos``: :func:`saps_mjx.traces.render.write_videos`; nothing when there are none."""
    if not videos:
        return []
    methods = unique(m for v in videos for m in v["outcomes"])
    rows = [[v["variant"], v["episode"], *(_outcome(v["outcomes"].get(m)) for m in methods),
             f"[{v['file']}]({v['file']})"] for v in videos]
    table = md_table(["variant", "episode", *methods, "video (methods side by side)"], rows)
    intro = (f"{len(videos)} episode(s) as MP4, every method side by side from the same initial state and "
             "operator noise as in episodes.csv; each tile says success or failure when its episode ends.")
    return ["## Videos", intro, table if len(videos) <= OPEN_ROWS else collapsed(f"All {len(videos)} videos", table)]
