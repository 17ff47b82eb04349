"""The section every run and sweep report opens with: the answer, the arms it weighed, why each
other arm lost, the main plot and the caveat that the operators were simulated.

A reader who stops after this section knows what to try (or that these episodes cannot decide),
among which arms, and how close the intervention budget came to changing the answer.
"""

from __future__ import annotations

from saps_mjx.reports.conclusion import conclusion, decided
from saps_mjx.reports.tables import fmt_ci_pct, fmt_pct
from saps_mjx.statistics.rows import ARM, is_finite

SHOWN_ARMS = 8  # arms listed by name in each group before "and N more" (a choice: the section stays a screen)

CAVEAT = ("> **Simulated operators, not people.** These episodes come from synthetic operators steering a "
          "stand-in policy in simulation. They narrow what to test with people; they do not replace that "
          "test, and the method rankings are hypotheses until people confirm them (see docs/trust.md in "
          "the project).")


def straddles_budget(arm: dict, budget: float) -> bool:
    """Whether the arm's intervention interval contains the budget: on these episodes it cannot be
    told whether the arm is within it or over it."""
    low, high = arm.get("intervention_rate_ci_low"), arm.get("intervention_rate_ci_high")
    return is_finite(low) and is_finite(high) and float(low) <= budget <= float(high)


def verdict(rec: dict) -> str:
    """The answer in a few bold words."""
    if rec["best"] is None:
        return "**Answer: nothing to try at this budget.**"
    if len(rec["indistinguishable"]) == 1:
        return f"**Answer: try `{rec['best'][ARM]}`.**"
    return "**Answer: these episodes cannot decide.**"


def _numbers(arm: dict) -> str:
    return (f"success {fmt_ci_pct(arm, 'success_rate')}, intervention "
            f"{fmt_ci_pct(arm, 'intervention_rate')}")


def _capped(items: list[str], noun: str) -> list[str]:
    more = len(items) - SHOWN_ARMS
    return items[:SHOWN_ARMS] + ([f"- … and {more} more {noun} (every arm is in the tables below)"] if more > 0 else [])


def considered_lines(rec: dict, by_arm: dict[str, dict]) -> list[str]:
    """One bullet per within-budget arm: its numbers and where it stands against the best."""
    budget, best = rec["budget"], rec["best"]
    same = {d[ARM] for d in rec["indistinguishable"]}

    def standing(name: str) -> tuple:  # the best, then those tied with it, then the rest; likelier first
        return (best is None or name != best[ARM], name not in same, -float(by_arm[name]["success_rate"]))

    lines = []
    for name in sorted(rec["within_budget"], key=standing):
        arm = by_arm[name]
        if best is not None and name == best[ARM]:
            role = "the best observed"
        elif name in same:
            role = "cannot be told from the best on these episodes"
        else:
            role = f"fewer successes than `{best[ARM]}` on the same episodes (paired test, Holm-adjusted)"
        edge = (f"; its intervention interval reaches past the {fmt_pct(budget)} budget, so it is within it "
                "only on these episodes' mean" if straddles_budget(arm, budget) else "")
        lines.append(f"- `{name}`: {_numbers(arm)}: {role}{edge}.")
    return _capped(lines, "arms within the budget")


def excluded_lines(rec: dict, by_arm: dict[str, dict]) -> list[str]:
    """One bullet per arm over the budget, closest to it first, flagged where that is within noise."""
    budget = rec["budget"]
    over = sorted(rec["over_budget"], key=lambda a: float(by_arm[a]["intervention_rate"]))
    lines = []
    for name in over:
        arm = by_arm[name]
        why = f"intervention {fmt_ci_pct(arm, 'intervention_rate')} is over the {fmt_pct(budget)} budget"
        if straddles_budget(arm, budget):
            why += (" **but within noise of it**: its interval includes the budget, so more episodes may "
                    "find it within")
        lines.append(f"- `{name}` (success {fmt_ci_pct(arm, 'success_rate')}): {why}.")
    return _capped(lines, "arms over the budget")


def answer_sentence(rec: dict) -> str:
    """The bold answer and its reason, as one paragraph."""
    decided_one = rec["best"] is not None and len(rec["indistinguishable"]) == 1
    why = decided(rec) if decided_one else conclusion(rec)
    return f"{verdict(rec)} {why[:1].upper()}{why[1:]}"


def short_answer_markdown(rec: dict, plot: tuple[str, str] | None) -> str:
    """The opening section where only ``rec`` is at hand (no per-arm summary): the answer, the
    plot and the caveat."""
    return "\n\n".join(["## Answer", answer_sentence(rec), *([f"![{plot[1]}]({plot[0]})"] if plot else []), CAVEAT])


def answer_markdown(rec: dict, summary: list[dict], plot: tuple[str, str] | None) -> str:
    """The opening section. ``rec``: :func:`~saps_mjx.statistics.recommendation.recommend`;
    ``summary``: :func:`~saps_mjx.statistics.summaries.summarize_arms` of the same rows (each arm's
    intervals); ``plot``: (file, caption) of the main figure, or None."""
    by_arm = {s[ARM]: s for s in summary}
    budget = fmt_pct(rec["budget"])
    parts = ["## Answer", answer_sentence(rec)]
    if rec["n_arms"]:
        parts += [f"Arms considered, within the {budget} intervention budget "
                  f"({len(rec['within_budget'])} of {rec['n_arms']}):",
                  "\n".join(considered_lines(rec, by_arm)) or "- none"]
        if rec["over_budget"]:
            parts += ["Excluded:", "\n".join(excluded_lines(rec, by_arm))]
    if plot is not None:
        parts.append(f"![{plot[1]}]({plot[0]})")
    parts.append(CAVEAT)
    return "\n\n".join(parts)
