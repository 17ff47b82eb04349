"""Markdown tables and number formatting shared by the run and sweep reports."""

from __future__ import annotations

from typing import Any

from saps_mjx.statistics.rows import is_finite


def unique(values) -> list:
    """The distinct values in first-appearance order."""
    return list(dict.fromkeys(values))


def fmt_p(p: float) -> str:
    """p-value as ``3.9e-02``; ``n/a`` when undefined."""
    return f"{p:.1e}" if is_finite(p) else "n/a"


def fmt_num(x: float, digits: int = 2) -> str:
    return f"{x:.{digits}f}" if is_finite(x) else "n/a"


def fmt_pct(x: float) -> str:
    return f"{100 * x:.1f}%" if is_finite(x) else "n/a"


def fmt_signed_pp(x: float) -> str:
    """A difference of rates in percentage points: ``+23.0 pp``."""
    return f"{100 * x:+.1f} pp" if is_finite(x) else "n/a"


def _ci_keys(field: str) -> tuple[str, str]:
    # Success intervals are stored as success_ci_*, the means' as <field>_ci_*.
    prefix = "success" if field == "success_rate" else field
    return f"{prefix}_ci_low", f"{prefix}_ci_high"


def fmt_ci_pct(s: dict, field: str = "success_rate") -> str:
    """``85.0% [62.1, 96.8]``: a summary's rate with its interval, in percent."""
    lo, hi = (s.get(k) for k in _ci_keys(field))
    ci = f"[{100 * lo:.1f}, {100 * hi:.1f}]" if is_finite(lo) and is_finite(hi) else "[n/a]"
    return f"{fmt_pct(s[field])} {ci}"


def fmt_ci_num(s: dict, field: str, digits: int = 2) -> str:
    """``6.32 [6.01, 6.70]``: a summary's mean with its interval."""
    lo, hi = (s.get(k) for k in _ci_keys(field))
    ci = f"[{fmt_num(lo, digits)}, {fmt_num(hi, digits)}]" if is_finite(lo) and is_finite(hi) else "[n/a]"
    return f"{fmt_num(s[field], digits)} {ci}"


def _md_cell(x: Any) -> str:
    # A "|" in a method or variant name would otherwise split the markdown cell.
    return str(x).replace("|", "\\|")


def md_table(header: list[str], rows: list[list[Any]]) -> str:
    """A GitHub-flavoured markdown table."""
    lines = ["| " + " | ".join(_md_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def collapsed(summary: str, body: str) -> str:
    """``body`` (markdown) folded under a one-line ``summary``: closed in HTML and on GitHub, whole in
    the .md file. The blank lines let the markdown inside render as markdown."""
    return f"<details><summary>{summary}</summary>\n\n{body}\n\n</details>"
