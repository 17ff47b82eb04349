"""report.html: the markdown subset the reports use, as one self-contained page."""

from __future__ import annotations

import base64

from saps_mjx.reports.html import markdown_to_html, write_html_beside

PNG = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8BQDwAEhQGAhKmMIQAAAABJRU5ErkJggg==")

REPORT = """# Report: `demo`

Study **demo** with p < 0.05 and _a note_ on `swap_mugs.policy_pull`.

| method | success |
|---|---|
| cosine | 90.0% [80.0, 95.0] |
| policy_only | 50.0% |

- first item
  continued
- second [link](other.md)

![success vs distance](plot.png)
"""


def test_tables_lists_and_inline_marks_become_html():
    page = markdown_to_html(REPORT)
    assert "<title>Report: demo</title>" in page and "<h1>Report: <code>demo</code></h1>" in page
    assert "<strong>demo</strong>" in page and "<em>a note</em>" in page and "p &lt; 0.05" in page
    assert "<code>swap_mugs.policy_pull</code>" in page  # no italics inside identifiers
    assert "<th>method</th><th>success</th>" in page and "<td>policy_only</td>" in page
    assert "<li>first item continued</li>" in page and '<a href="other.md">link</a>' in page
    assert page.count("<table>") == 1 and "---" not in page


def test_write_html_beside_inlines_the_folders_pngs(tmp_path):
    (tmp_path / "plot.png").write_bytes(PNG)
    (tmp_path / "report.md").write_text(REPORT)
    page = write_html_beside(tmp_path / "report.md").read_text()
    assert "data:image/png;base64," + base64.b64encode(PNG).decode() in page
    assert 'src="plot.png"' not in page  # nothing left to fetch beside it
