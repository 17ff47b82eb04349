"""One self-contained HTML page beside each markdown report: its plots inlined, readable in any browser.

The markdown goes through markdown-it-py (CommonMark with GitHub's pipe tables), so the page shows
what any markdown viewer shows. Raw HTML blocks are kept, which is how a report collapses its long
tables (``<details>``) for both GitHub and this page. PNGs beside the report are embedded as data
URIs, so the page can be mailed or attached to a notebook without its folder; other links (videos,
CSVs) stay relative to the folder.
"""

from __future__ import annotations

import base64
import html
import pathlib

from markdown_it import MarkdownIt

STYLE = """
body { font: 15px/1.5 system-ui, sans-serif; max-width: 72rem; margin: 2rem auto; padding: 0 1rem; color: #222; }
table { border-collapse: collapse; margin: 1rem 0; font-size: 13px; display: block; overflow-x: auto; }
th, td { border: 1px solid #ccc; padding: 0.25rem 0.5rem; text-align: left; vertical-align: top; white-space: nowrap; }
th { background: #f3f3f3; position: sticky; top: 0; }
tr:nth-child(even) td { background: #fafafa; }
img, video { max-width: 100%; }
code { background: #f3f3f3; padding: 0 0.2rem; border-radius: 3px; }
h1, h2, h3 { line-height: 1.2; }
details { margin: 1rem 0; }
summary { cursor: pointer; font-weight: 600; }
blockquote { border-left: 4px solid #d0a000; background: #fff8e0; margin: 1rem 0; padding: 0.5rem 1rem; }
"""  # a choice: plain, printable; wide tables scroll instead of wrapping each cell onto several lines


def _parser() -> MarkdownIt:
    # CommonMark keeps raw HTML (the <details> blocks); the table rule adds GitHub's pipe tables.
    return MarkdownIt("commonmark").enable("table")


def _embed_images(tokens, folder: pathlib.Path | None) -> None:
    """Point every image that names a PNG in ``folder`` at its bytes, as a data URI."""
    if folder is None:
        return
    for token in tokens:
        for child in token.children or ():
            if child.type != "image":
                continue
            path = folder / str(child.attrGet("src") or "")
            if path.suffix.lower() == ".png" and path.is_file():
                child.attrSet("src", "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode())


def _title(tokens) -> str:
    """The first heading's text, without its markup."""
    for i, token in enumerate(tokens):
        if token.type == "heading_open" and i + 1 < len(tokens):
            return "".join(c.content for c in tokens[i + 1].children or () if c.type in ("text", "code_inline"))
    return "report"


def markdown_to_html(md: str, folder: pathlib.Path | None = None, title: str = "") -> str:
    """A whole page; images that name a PNG in ``folder`` are embedded."""
    parser = _parser()
    tokens = parser.parse(md)
    _embed_images(tokens, folder)
    body = parser.renderer.render(tokens, parser.options, {})
    title = title or _title(tokens)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{STYLE}</style></head><body>\n{body}</body></html>\n")


def write_html_beside(md_path) -> pathlib.Path:
    """``NAME.html`` beside ``NAME.md``, with the folder's PNGs inlined (call it once they are written)."""
    from saps_mjx.io.files import atomic_write_text

    md_path = pathlib.Path(md_path)
    out = md_path.with_suffix(".html")
    atomic_write_text(out, markdown_to_html(md_path.read_text(encoding="utf-8"), md_path.parent))
    return out
