"""The SAPS paper's qualitative claims about shared-autonomy outcomes, per study, for ``saps-mjx validate``.

Each :class:`~saps_mjx.core.paper_data.Claim` quotes what the paper reports (its numbers come from
``saps_mjx/data/saps_paper_results.toml``, never typed twice) and names the methods of the study
that mirrors it. Only shared-autonomy outcomes (and the policy's trend, which no target fits) are
claims: the calibration inputs are checked separately, as a calibration check.
"""

from __future__ import annotations

import pathlib

from saps_mjx.core.paper_data import Claim, StudyCell, paper_values
from saps_mjx.core.errors import UserError

SA = ("takeover", "blending", "cosine")
CALIBRATIONS = pathlib.Path(__file__).resolve().parent / "calibrations"  # STUDY.toml: what validate calibrates


def paper(study: str, block: str, method: str, row="mean") -> float:
    """One number of the paper's data file; rates as fractions."""
    for v in paper_values():
        if (v.study, v.block, v.method) == (study, block, method) and v.row == row:
            return v.value / 100 if v.unit == "percent" else v.value
    raise KeyError(f"{study}.{block}.{method}[{row}]")


def libero_pro_claims() -> tuple[Claim, ...]:
    pp = lambda block, m: paper("libero_pro", block, m)
    t = lambda m: paper("libero_pro", "completion_time", m, None)
    out = [Claim(f"success-{m}-vs-policy", f"{m} succeeds more often than pi0.5 alone (Table A3)", "success_rate",
                 "greater", m, "policy", pp("success", m), pp("success", "policy"), "tab:libero-pro-success")
           for m in SA]
    out += [Claim(f"time-{m}-vs-{base}", f"{m} completes faster than {base} (Fig. 5: p < 0.0001 on all tasks)",
                  "completion_time_s", "less", m, base, t(m), t(base), "fig:libero-pro_completion_time")
            for base in ("teleop", "policy") for m in SA]
    out += [Claim(f"intervention-{m}-vs-teleop", f"{m} needs far less human input than teleoperation (100%, p < 0.0001)",
                  "intervention_rate", "less", m, "teleop", pp("intervention", m), 1.0,
                  "tab:libero_pro_human_intervention") for m in SA]
    out += [Claim(f"intervention-{m}-vs-cosine", f"{m} needs less human input than cosine (Table A4 means)",
                  "intervention_rate", "less", m, "cosine", pp("intervention", m), pp("intervention", "cosine"),
                  "tab:libero_pro_human_intervention") for m in ("blending", "takeover")]
    out += [Claim(f"success-cosine-vs-{m}", f"cosine succeeds more often than {m} (Table A3 means)", "success_rate",
                  "greater", "cosine", m, pp("success", "cosine"), pp("success", m), "tab:libero-pro-success")
            for m in ("blending", "takeover")]
    out += [Claim("success-cosine-like-teleop", "cosine reaches teleoperation's success (within 10 points, a "
                  "margin chosen here) for a fraction of the input (Fig. A-intervention vs success)", "success_rate",
                  "similar", "cosine", "teleop", pp("success", "cosine"), pp("success", "teleop"),
                  "fig:libero_pro_intervention_vs_sr", margin=0.10)]
    return tuple(out)


def libero_distance_claims() -> tuple[Claim, ...]:
    far = lambda m: paper("libero_distance", "success_far", m, None)
    return (
        Claim("policy-falls-with-distance", "pi0.5's success falls as the offset grows (Pearson r = -0.800, p = 0.005)",
              "success_rate", "falls_with_distance", "policy",
              paper_a=paper("libero_distance", "policy_trend_r", "policy", None), source="fig:perturb-success"),
        *(Claim(f"far-success-{m}-vs-policy", f"at offsets >= 0.15 m, {m} succeeds more often than pi0.5 alone",
                "success_rate", "greater", m, "policy", far(m), far("policy"), "fig:perturb-success",
                min_distance_m=0.15) for m in ("blending", "cosine")),
        Claim("far-success-cosine-like-blending", "at offsets >= 0.15 m cosine and blending succeed alike "
              "(90.0% vs 87.9%; within 10 points, a margin chosen here)", "success_rate", "similar", "cosine",
              "blending", far("cosine"), far("blending"), "fig:perturb-success", min_distance_m=0.15, margin=0.10),
    )


# study name -> its claims (a study named here has a calibration config in experiments/calibrations/)
CLAIMS = {"libero-pro-human": libero_pro_claims, "libero-distance-human": libero_distance_claims,
          "libero-pro-human-goal-choice": libero_pro_claims, "libero-pro-human-goal-choice-3": libero_pro_claims,
          "libero-pro-human-goal-choice-4": libero_pro_claims, "libero-pro-human-goal-choice-5": libero_pro_claims}


# ---- the human studies' cells, for the input gate and the accuracy a reviewer asks for ------------
def libero_pro_cells() -> tuple[StudyCell, ...]:
    """Table A3's success per task (policy and teleoperation: inputs; the three SA methods: outcomes)
    and Table A4's intervention per task (outcomes, with their standard deviations)."""
    out = []
    for v in paper_values():
        if v.study != "libero_pro" or v.row in (None, "mean") or v.block not in ("success", "intervention"):
            continue
        metric = "success_rate" if v.block == "success" else "intervention_rate"
        out.append(StudyCell(v.row, (v.row,), v.method, metric, v.value / 100, v.n, v.role,
                             f"{v.source} [{v.label}]", None if v.sd is None else v.sd / 100))
    return tuple(out)


def libero_distance_cells(far_variants: tuple[str, ...]) -> tuple[StudyCell, ...]:
    """The distance study's success at offsets >= 0.15 m, pooled over those setups (n = 20 each)."""
    return tuple(StudyCell("offsets >= 0.15 m", far_variants, v.method, "success_rate", v.value / 100,
                           v.n * len(far_variants), v.role, f"{v.source} [{v.label}]")
                 for v in paper_values() if v.study == "libero_distance" and v.block == "success_far")


# study name -> the paper's episodes per cell (Table A3's n = 25; Figure 3's n = 20 per setup)
PAPER_EPISODES = {"libero-pro-human": 25, "libero-distance-human": 20, "libero-pro-human-goal-choice": 25,
                  "libero-pro-human-goal-choice-3": 25, "libero-pro-human-goal-choice-4": 25,
                  "libero-pro-human-goal-choice-5": 25}
# study name -> its cells (given the variants at least 0.15 m away, for the distance study)
CELLS = {"libero-pro-human": lambda far: libero_pro_cells(), "libero-distance-human": libero_distance_cells,
         "libero-pro-human-goal-choice": lambda far: libero_pro_cells(),
         "libero-pro-human-goal-choice-3": lambda far: libero_pro_cells(),
         "libero-pro-human-goal-choice-4": lambda far: libero_pro_cells(),
         "libero-pro-human-goal-choice-5": lambda far: libero_pro_cells()}


# The paper's far offsets (its Figure 3: success for offsets >= 0.15 m)
FAR_M = 0.15


def far_variants(study) -> tuple[str, ...]:
    """The variants of ``study``'s scene at least :data:`FAR_M` away."""
    from saps_mjx.scenes import get_scene

    return tuple(v.name for v in get_scene(study.scene).select_variants(study.variants) if v.distance_m >= FAR_M)


def study_cells_of(folder) -> tuple:
    """The paper's cells of the human study a shipped validation folder predicted (its
    preregistration.json's study, or the human study on the same scene)."""
    import json

    from saps_mjx.experiments import get_study

    prereg = pathlib.Path(folder) / "preregistration.json"
    if not prereg.exists():
        raise UserError(f"{prereg}: missing (the study the folder predicted)")
    name = json.loads(prereg.read_text(encoding="utf-8"))["study"]
    scene_of = lambda s: get_study(s).scene
    human = name if name in CELLS else next((s for s in CELLS if scene_of(s) == scene_of(name)), None)
    if human is None:
        raise UserError(f"{prereg}: study {name!r} has no human study's cells")
    return CELLS[human](far_variants(get_study(human)))
