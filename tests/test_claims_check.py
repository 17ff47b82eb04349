"""saps-mjx validate's claims check on synthetic episodes: each verdict where it must be, the
paper's numbers read from the data file, and every study with claims having a calibration config."""

import math

import numpy as np
import pytest

from saps_mjx.experiments import get_study

from saps_mjx.experiments.claims import CALIBRATIONS, CLAIMS, paper
from saps_mjx.analyses.calibration import load_config
from saps_mjx.analyses.claims_check import ALPHA, calibration_check, check_claim, flat
from saps_mjx.core.paper_data import Claim
from saps_mjx.reports.claims_report import claims_markdown

DISTANCE = {"near": 0.0, "mid": 0.1, "far": 0.2}


def episodes(method: str, success, *, time=5.0, intervention=0.0, variant="near") -> list[dict]:
    return [{"method": method, "variant": variant, "episode": i, "success": bool(s),
             "completion_time_s": time if np.isscalar(time) else time[i],
             "intervention_rate": intervention if np.isscalar(intervention) else intervention[i]}
            for i, s in enumerate(success)]


def verdict(claim: Claim, rows) -> str:
    return check_claim(claim, rows, DISTANCE)["verdict"]


def test_success_claims_hold_fail_or_stay_unshown():
    better = Claim("c", "a beats b", "success_rate", "greater", "a", "b")
    strong = episodes("a", [1] * 30) + episodes("b", [0] * 30)
    assert verdict(better, strong) == "holds"
    assert verdict(better, episodes("a", [0] * 30) + episodes("b", [1] * 30)) == "contradicted"
    assert verdict(better, episodes("a", [1, 0] * 3) + episodes("b", [0, 1] * 3)) == "not shown"


def test_time_and_intervention_claims_use_paired_differences():
    rng = np.random.default_rng(0)
    t = rng.uniform(5, 10, 40)
    faster = Claim("t", "a is faster", "completion_time_s", "less", "a", "b")
    rows = episodes("a", [1] * 40, time=t - 1.0) + episodes("b", [1] * 40, time=t)
    result = check_claim(faster, rows, DISTANCE)
    assert result["verdict"] == "holds" and result["difference"] == pytest.approx(-1.0)
    assert verdict(faster, episodes("a", [1] * 40, time=t + 1.0) + episodes("b", [1] * 40, time=t)) == "contradicted"


def test_similar_claims_need_the_interval_inside_the_margin():
    alike = Claim("s", "a and b alike", "success_rate", "similar", "a", "b", margin=0.1)
    assert verdict(alike, episodes("a", [1] * 200) + episodes("b", [1] * 200)) == "holds"
    assert verdict(alike, episodes("a", [1] * 200) + episodes("b", [0] * 200)) == "contradicted"
    assert verdict(alike, episodes("a", [1, 0] * 5) + episodes("b", [0, 1] * 5)) == "not shown"


def test_distance_filter_and_trend():
    rows = []
    for v, rate in (("near", 1.0), ("mid", 0.5), ("far", 0.0)):
        rows += episodes("p", [1] * int(20 * rate) + [0] * int(20 * (1 - rate)), variant=v)
    falls = Claim("f", "p falls with distance", "success_rate", "falls_with_distance", "p")
    result = check_claim(falls, rows, DISTANCE)
    assert result["predicted_a"] == pytest.approx(-1.0) and result["n"] == 3
    far = Claim("g", "far only", "success_rate", "greater", "p", "q", min_distance_m=0.15)
    result = check_claim(far, rows + episodes("q", [0] * 20, variant="far"), DISTANCE)
    assert result["n"] == 20  # the near and mid episodes are left out


def test_report_and_rows_carry_every_claim():
    claims = CLAIMS["libero-distance-human"]()
    rows = []
    for m in ("policy", "blending", "cosine", "takeover", "teleop"):
        for v in DISTANCE:
            rows += episodes(m, [1, 0, 1, 1], variant=v)
    results = [check_claim(c, rows, DISTANCE) for c in claims]
    text = claims_markdown(results, ALPHA)
    assert all(c.id in text for c in claims)
    tally = text.rsplit("\n", 1)[-1]  # the count agrees in number: "1 is", "2 are"
    for verdict_name in ("not shown", "contradicted"):
        count = sum(r["verdict"] == verdict_name for r in results)
        assert f"{count} {'is' if count == 1 else 'are'} {verdict_name}" in tally, tally
    assert all(isinstance(v, (str, int, float, bool)) for r in results for v in flat(r).values())


def test_paper_numbers_come_from_the_data_file():
    assert paper("libero_pro", "success", "cosine") == pytest.approx(0.974)
    assert paper("libero_pro", "completion_time", "teleop", None) == pytest.approx(46.0)
    with pytest.raises(KeyError):
        paper("libero_pro", "success", "nobody")


@pytest.mark.parametrize("study", sorted(CLAIMS))
def test_each_study_with_claims_has_a_calibration_on_inputs_only(study):
    config = load_config(CALIBRATIONS / f"{study}.toml", get_study)
    assert config.study.name == study
    assert all(t.role.startswith("input-") for t in config.targets)
    for c in CLAIMS[study]():
        labels = {m.display for m in config.study.methods}
        assert c.a in labels and (not c.b or c.b in labels)
        assert not math.isnan(c.paper_a)


def test_calibration_check_remeasures_each_target():
    record = {"targets": [{"label": "policy on near", "method": "p", "variants": ["near"], "statistic": "success_rate",
                           "target": 0.5, "target_se": 0.1}]}
    check = calibration_check(record, episodes("p", [1, 1, 1, 0]))
    assert check[0]["predicted"] == pytest.approx(0.75) and check[0]["n"] == 4


def test_the_validation_report_leads_with_skill_and_names_what_fails_the_gate():
    from saps_mjx.experiments.claims import libero_pro_cells
    from saps_mjx.reports.claims_report import accuracy_markdown, gate_markdown, skill_markdown
    from saps_mjx.statistics.accuracy import Cell

    study = libero_pro_cells()
    cells = [Cell(s.task, s.method, s.metric, min(1.0, s.value + 0.2), 25, s.value, s.n, 0.1, s.sd or math.nan)
             for s in study if s.role == "outcome"]
    from saps_mjx.analyses.claims_check import gate_verdict, score_cells, teleop_inputs

    acc = score_cells(cells, [], teleop_inputs(study), 0.3)
    text = skill_markdown(acc)
    assert "teleop_task" in text and "as_policy" in text and "equivalent" in text and "n = 50" in text
    assert "**predictions**" not in accuracy_markdown(acc, False)
    gate = gate_verdict([{"task": "t", "method": "policy", "metric": "success_rate", "simulated": 1.0, "n": 25,
                          "study": 0.2, "n_study": 25}])
    assert "past the margin" in gate_markdown(gate) and "**simulated outcomes, not predictions**" in gate_markdown(gate)
