"""The scores docs/trust.md and README quote come from the shipped validation folders: the doc's
table is exactly what scoring those files again gives, and README's figures are that table's."""

import importlib.util
import json
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("trust_table", ROOT / "scripts" / "trust_table.py")
trust_table = importlib.util.module_from_spec(spec)
spec.loader.exec_module(trust_table)


def test_the_trust_docs_table_is_the_shipped_files_scored_again():
    text = trust_table.DOC.read_text(encoding="utf-8")
    assert trust_table.with_table(text, trust_table.table()) == text, "run python scripts/trust_table.py"


def test_readme_quotes_the_skill_of_the_shipped_files():
    from saps_mjx.analyses.claims_check import rescore as scored
    from saps_mjx.experiments import get_study
    from saps_mjx.experiments.claims import study_cells_of

    rescore = lambda folder: scored(folder, study_cells_of(folder))
    readme = " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())  # one space for every line break
    quoted = trust_table.FITTED / "libero-pro-human-goal-choice-5-n100"  # what `libero-pro` runs, at 100 per cell
    plan = json.loads((quoted / "preregistration.json").read_text())
    default = get_study("libero-pro")
    assert plan["study"] == "libero-pro-human-goal-choice-5" and plan["episodes_per_cell"] == 100
    calibrated = ("variant_params", "operator_scale", "calibration", "calibrated")  # G3's inputs, applied
    assert get_study(plan["study"]).replace(name=default.name, description=default.description,
                                            **{f: getattr(default, f) for f in calibrated}) == default
    acc = rescore(quoted)["accuracy"]
    success, intervention = acc["skill"]["success_rate"], acc["skill"]["intervention_rate"]
    mae, perfect = success["mae"], success["perfect_simulator"]
    assert (f"misses success by {100 * mae['model']:.1f} points against {100 * mae['nulls'][mae['best_null']]:.1f} "
            "for the rule of thumb") in readme
    assert f"(skill {mae['skill']:+.2f} by mean error, {success['log_score']['skill']:.2f} by log score)" in readme
    assert f"would miss by {100 * perfect['mae']:.1f}" in readme
    at_25 = rescore(trust_table.FITTED / "libero-pro-human-goal-choice-5")["accuracy"]["skill"]["success_rate"]
    assert 0.3 < at_25["perfect_simulator"]["beats_null_mae"] < 0.7  # "only about half the time"
    assert f"ahead of \"no intervention\" by mean error ({intervention['mae']['skill']:+.2f})" in readme
    assert intervention["log_score"]["skill"] < 0  # "but not by log score"
    claims = (quoted / "validation.md").read_text(encoding="utf-8")
    for method, share in (("takeover", "15.0%"), ("blending", "17.4%"), ("cosine", "28.7%")):
        assert f"{method} {share} vs teleop" in claims
    assert "(Takeover 15.0% < Blending 17.4% < Cosine 28.7%;" in readme


def test_readme_quotes_the_default_chains_of_the_shipped_files():
    from saps_mjx.experiments.calvin import STUDIES as CHAIN_STUDIES

    readme = " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())
    c6, c5 = "calvin-chains-trouble-once-off", "calvin-chains-offset-while-steering"
    default, quoted = CHAIN_STUDIES["calvin-chains"], CHAIN_STUDIES[c6]
    assert default.replace(name=quoted.name, description=quoted.description) == quoted  # the files are the default's
    chains = ROOT / "experiments" / "chains"
    runs = {name: json.loads((chains / name / "chains.json").read_text())
            for name in (c6, c5, f"{c5}-replication")}
    assert all(run["preregistration"]["held"] for run in runs.values())
    skill = lambda run, study: runs[run]["scores"][study]["skill"]["success"]["mae"]["skill"]
    share = lambda run, study: runs[run]["scores"][study]["table"][-1]["human_pct"]
    assert all(runs[r]["scores"][s]["table"][-1]["method"] == "cosine" for r, s in
               ((c6, c6), (c5, c5), (f"{c5}-replication", c5)))
    assert (f"(skill {skill(c6, c6):+.2f} with the default operator, which counts renewed trouble only once its "
            f"hand is off the robot; {skill(c5, c5):+.2f} and {skill(f'{c5}-replication', c5):+.2f} with the one "
            "before it)") in readme
    before = sorted(share(r, c5) for r in (c5, f"{c5}-replication"))
    assert (f"steers on {share(c6, c6):.0f}% of the steps against people's 14% (the one before: "
            f"{before[0]:.0f}-{before[1]:.0f}%)") in readme
