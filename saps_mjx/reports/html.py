"""One self-contained HTML page beside each markdown report: its plots inlined, readable in any browser.

The reports are written in a small subset of markdown (headings, paragraphs, bullet lists, pipe
tables, images, ``**bold**``, ``_italic_``, ``code`` and links); this module turns exactly that
subset into HTML, so no markdown library is needed. Images are embedded as data URIs, so the page
can be mailed or attached to a notebook without its folder.
"""

from __future__ import annotations

import base64
import html
import pathlib
import re

STYLE = """
body { font: 15px/1.5 system-ui, sans-serif; max-width: 72rem; margin: 2rem auto; padding: 0 1rem; color: #222; }
table { border-collapse: collapse; margin: 1rem 0; font-size: 13px; display: block; overflow-x: auto; }
th, td { border: 1px solid #ccc; padding: 0.25rem 0.5rem; text-align: left; vertical-align: top; }
th { background: #f3f3f3; position: sticky; top: 0; }
tr:nth-child(even) td { background: #fafafa; }
img { max-width: 100%; }
code { background: #f3f3f3; padding: 0 0.2rem; border-radius: 3px; }
h1, h2, h3 { line-height: 1.2; }
"""  # a choice: plain, printable, wide tables scroll instead of overflowing

_IMAGE = re.compile(r"!\[([^\]]*)\]\(([^)\s]+)\)")
_LINK = re.compile(r"\[([^\]]+)\]\(([^)\s]+)\)")
_CODE = re.compile(r"`([^`]+)`")
_BOLD = re.compile(r"\*\*(.+?)\*\*")
_ITALIC = re.compile(r"(?<![\w*])_(.+?)_(?![\w*])")
_TABLE_RULE = re.compile(r"^\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?\s*$")


def _image(alt: str, src: str, folder: pathlib.Path | None) -> str:
    path = folder / src if folder is not None else None
    if path is not None and path.suffix.lower() == ".png" and path.is_file():
        src = "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="{html.escape(src)}">'


def inline(text: str, folder: pathlib.Path | None = None) -> str:
    """One line of markdown as HTML: code spans first (their contents are literal), then the rest."""
    parts = _CODE.split(text)
    out = []
    for i, part in enumerate(parts):
        if i % 2:
            out.append(f"<code>{html.escape(part)}</code>")
            continue
        images: list[str] = []

        def keep(m):
            images.append(_image(m.group(1), m.group(2), folder))
            return f"\x00{len(images) - 1}\x00"
        part = html.escape(_IMAGE.sub(keep, part), quote=False)
        part = _LINK.sub(lambda m: f'<a href="{m.group(2)}">{m.group(1)}</a>', part)
        part = _ITALIC.sub(r"<em>\1</em>", _BOLD.sub(r"<strong>\1</strong>", part))
        out.append(re.sub("\x00(\\d+)\x00", lambda m: images[int(m.group(1))], part))
    return "".join(out)


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _table(lines: list[str], folder) -> str:
    head, body = _cells(lines[0]), [_cells(line) for line in lines[2:]]
    rows = ["<tr>" + "".join(f"<th>{inline(c, folder)}</th>" for c in head) + "</tr>"]
    rows += ["<tr>" + "".join(f"<td>{inline(c, folder)}</td>" for c in r) + "</tr>" for r in body]
    return "<table>\n" + "\n".join(rows) + "\n</table>"


def _blocks(md: str) -> list[list[str]]:
    """The markdown's blocks: runs of non-blank lines, a heading always a block of its own."""
    blocks, current = [], []
    for line in md.splitlines():
        if not line.strip() or line.startswith("#"):
            if current:
                blocks.append(current)
            current = [line] if line.startswith("#") else []
            if line.startswith("#"):
                blocks.append(current)
                current = []
            continue
        current.append(line)
    if current:
        blocks.append(current)
    return blocks


def markdown_to_html(md: str, folder: pathlib.Path | None = None, title: str = "") -> str:
    """A whole page; images that name a PNG in ``folder`` are embedded."""
    body = []
    for block in _blocks(md):
        first = block[0]
        if first.startswith("#"):
            level = min(len(first) - len(first.lstrip("#")), 6)
            body.append(f"<h{level}>{inline(first.lstrip('#').strip(), folder)}</h{level}>")
        elif len(block) >= 2 and first.lstrip().startswith("|") and _TABLE_RULE.match(block[1]):
            body.append(_table(block, folder))
        elif all(line.lstrip().startswith(("- ", "* ")) or line.startswith("  ") for line in block):
            items, item = [], []
            for line in block:
                if line.lstrip().startswith(("- ", "* ")) and item:
                    items.append(" ".join(item))
                    item = []
                item.append(line.strip().removeprefix("- ").removeprefix("* "))
            items.append(" ".join(item))
            body.append("<ul>" + "".join(f"<li>{inline(i, folder)}</li>" for i in items) + "</ul>")
        else:
            body.append(f"<p>{inline(' '.join(line.strip() for line in block), folder)}</p>")
    title = title or next((b[0].lstrip("#").strip().replace("`", "") for b in _blocks(md) if b[0].startswith("#")),
                          "report")
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{STYLE}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def write_html_beside(md_path) -> pathlib.Path:
    """``NAME.html`` beside ``NAME.md``, with the folder's PNGs inlined (call it once they are written)."""
    from saps_mjx.files import atomic_write_text

    md_path = pathlib.Path(md_path)
    out = md_path.with_suffix(".html")
    atomic_write_text(out, markdown_to_html(md_path.read_text(encoding="utf-8"), md_path.parent))
    return out
