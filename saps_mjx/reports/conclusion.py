"""The one sentence every run and sweep report ends with: what the episodes decide, and what not.

It says the arm to try under the budget only when that arm is told apart from every other arm
within it; otherwise it names how many arms cannot be told apart at this many episodes, and how many
episodes per arm would separate the best from the runner-up and from the policy alone at the rates
observed (:mod:`saps_mjx.statistics.power`).
"""

from __future__ import annotations

from saps_mjx.reports.tables import fmt_pct
from saps_mjx.statistics.power import POWER
from saps_mjx.statistics.rows import ARM

SHOWN = 4  # arms named before "and N more" (a choice: one line stays readable)


def _needed(gap: dict, best: dict) -> str:
    n = gap["episodes_needed"]
    if n is None:
        return f"no number of episodes separates the best from `{gap[ARM]}` (both {fmt_pct(best['success_rate'])} here)"
    return f"about {n:,} episodes per arm would separate it from `{gap[ARM]}` ({fmt_pct(gap['success_rate'])})"


def decided(rec: dict) -> str:
    """Why a single best arm is the one to try (call only when it is): its success within the budget,
    told apart from every other arm within it."""
    best = rec["best"]
    return (f"within the {fmt_pct(rec['budget'])} intervention budget it succeeds {fmt_pct(best['success_rate'])}, "
            f"better than every other arm within it at {best['episodes']} episodes per arm.")


def conclusion(rec: dict) -> str:
    """The conclusion of :func:`~saps_mjx.statistics.recommendation.recommend`'s ``rec``, in words."""
    budget = fmt_pct(rec["budget"])
    best = rec["best"]
    if best is None:
        return f"No arm stays within the {budget} intervention budget, so these episodes recommend nothing at it."
    n = best["episodes"]
    same = rec["indistinguishable"]
    if len(same) == 1:
        return f"Try `{best[ARM]}`: {decided(rec)}"
    names = ", ".join(f"`{d[ARM]}`" for d in same[:SHOWN]) + (f" and {len(same) - SHOWN} more" if len(same) > SHOWN else "")
    text = (f"These {len(same)} arms cannot be told apart at {n} episodes per arm within the {budget} intervention "
            f"budget: {names}; the best observed is `{best[ARM]}` ({fmt_pct(best['success_rate'])}).")
    sep = rec.get("separation") or {}
    gaps = [g for g in (sep.get("policy"), sep.get("runner_up")) if g is not None and not g["distinguishable"]]
    if sep.get("policy") is not None and not sep["policy"]["distinguishable"]:
        text += " It cannot be told from the policy alone."
    if gaps:
        text += (f" At the observed rates (a two-sided test at level {sep['alpha']:.2g}, the Bonferroni level of "
                 f"{sep['comparisons']} comparisons, {POWER:.0%} power), " + "; ".join(_needed(g, best) for g in dict((g[ARM], g) for g in gaps).values())
                 + ".")
    return text
