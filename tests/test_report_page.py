"""report.html: each report's markdown through markdown-it-py, as one self-contained page."""

from __future__ import annotations

import base64

from saps_mjx.reports.page import markdown_to_html, write_html_beside
from saps_mjx.reports.tables import collapsed, md_table

PNG = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8BQDwAEhQGAhKmMIQAAAABJRU5ErkJggg==")

REPORT = """# Report: `demo`

Study **demo** with p < 0.05 and _a note_ on `swap_mugs.policy_pull`.

| method | success |
|---|---|
| cosine | 90.0% [80.0, 95.0] |
| policy_only | 50.0% |

**Recommended: `takeover`** (takeover): success 82.5%.

Statistically indistinguishable from it:
- `policy`: success 80.0%
- **cosine**: k 2 to 12

Notes:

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
    assert "<th>method</th>" in page and "<td>policy_only</td>" in page and page.count("<table>") == 1
    assert "<strong>Recommended: <code>takeover</code></strong>" in page
    # A list right after a paragraph line is a list, not more of the paragraph.
    assert "<li><code>policy</code>: success 80.0%</li>" in page and "<li><strong>cosine</strong>: k 2 to 12</li>" in page
    assert "<li>first item\ncontinued</li>" in page and '<a href="other.md">link</a>' in page
    assert "**" not in page and "|---" not in page


def test_collapsed_table_is_a_details_block_with_a_real_table():
    md = collapsed("All 3 arms", md_table(["arm", "success"], [["a", "1"], ["b|c", "2"], ["d", "3"]]))
    page = markdown_to_html(md)
    assert "<details>" in page and "<summary>All 3 arms</summary>" in page
    assert page.count("<tr>") == 4 and "<td>b|c</td>" in page and "|---" not in page


def test_write_html_beside_inlines_the_folders_pngs(tmp_path):
    (tmp_path / "plot.png").write_bytes(PNG)
    (tmp_path / "report.md").write_text(REPORT)
    page = write_html_beside(tmp_path / "report.md").read_text()
    assert "data:image/png;base64," + base64.b64encode(PNG).decode() in page
    assert 'src="plot.png"' not in page  # nothing left to fetch beside it
