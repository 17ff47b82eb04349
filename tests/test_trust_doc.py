"""The scores docs/trust.md and README quote come from the shipped validation folders: the doc's
table is exactly what scoring those files again gives, and README's figures are that table's."""

import importlib.util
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
    from saps_mjx.experiments.claims import study_cells_of

    rescore = lambda folder: scored(folder, study_cells_of(folder))
    readme = " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())  # one space for every line break
    default = rescore(trust_table.FITTED / "libero-pro-human-goal-choice-5")["accuracy"]  # what `libero-pro` runs
    scripted = rescore(trust_table.FITTED / "libero-pro-human")["accuracy"]
    distance = rescore(trust_table.FITTED / "libero-distance-human")["accuracy"]
    success, intervention = default["skill"]["success_rate"], default["skill"]["intervention_rate"]
    mae = success["mae"]
    assert f"({100 * mae['nulls'][mae['best_null']]:.1f} points of mean error)" in readme
    assert f"misses success by {100 * mae['model']:.1f} points (skill {mae['skill']:.2f};" in readme
    assert f"inside the study's 95% interval in {success['inside_study_interval']} of {success['n']} cells" in readme
    assert f"(skill +{intervention['mae']['skill']:.2f}; by log score {intervention['log_score']['skill']:.2f})" in readme
    decision = default["decision"]
    takeover = decision["nulls"]["always takeover"]["expected_tasks_agreeing"]
    assert f"({decision['expected_tasks_agreeing']:.1f} of {decision['tasks']} expected under resampling, " \
           f"against {takeover:.1f})" in readme
    assert f"-{-distance['skill']['success_rate']['mae']['skill']:.2f} on the distance study, " \
           f"{scripted['skill']['success_rate']['mae']['skill']:.2f} on LIBERO-PRO" in readme


def test_readme_quotes_the_carried_fit_and_the_default_chains_of_the_shipped_files():
    import json

    from saps_mjx.analyses.claims_check import rescore
    from saps_mjx.experiments.claims import study_cells_of
    from saps_mjx.experiments.calvin import STUDIES as CHAIN_STUDIES

    readme = " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())
    carried = trust_table.FITTED / "libero-pro-goal-choice-4-fit-distance"
    mae = rescore(carried, study_cells_of(carried))["accuracy"]["skill"]["success_rate"]["mae"]
    assert f"it misses by {100 * mae['model']:.1f} points (skill {mae['skill']:.2f})" in readme
    default, quoted = CHAIN_STUDIES["calvin-chains"], CHAIN_STUDIES["calvin-chains-offset-while-steering"]
    assert default.replace(name=quoted.name, description=quoted.description) == quoted  # the files are the default's
    kept = json.loads((ROOT / "experiments" / "chains" / "calvin-chains-offset-while-steering" / "chains.json").read_text())
    scores = kept["scores"]["calvin-chains-offset-while-steering"]
    table = {row["method"]: row for row in scores["table"]}
    again = json.loads((ROOT / "experiments" / "chains" / "calvin-chains-offset-while-steering-replication"
                        / "chains.json").read_text())
    assert again["preregistration"]["held"] and again["preregistration"]["seed"] != kept["preregistration"]["seed"]
    skill = lambda run, study: run["scores"][study]["skill"]["success"]["mae"]["skill"]
    c5, c4 = "calvin-chains-offset-while-steering", "calvin-chains-offset-in-passing"
    assert (f"success skill {skill(kept, c5):.2f} against the best null (\"Cosine's chains are the policy "
            f"alone's\"), and {skill(again, c5):.2f} on a second pre-registered seed, ahead of the earlier "
            f"operator's {skill(kept, c4):.2f} and {skill(again, c4):.2f} on the same seeds") in readme
    # the replication's rule, entered before its run: the two-seed averages keep the default
    assert (skill(kept, c5) + skill(again, c5)) / 2 > (skill(kept, c4) + skill(again, c4)) / 2 + 0.05
    assert (f"({table['cosine']['mean_completed']:.2f} subtasks against the policy alone's "
            f"{table['policy']['mean_completed']:.2f}," in readme)
    shares = sorted(run["scores"][c5]["table"][-1]["human_pct"] for run in (kept, again))
    assert all(t["method"] == "cosine" for run in (kept, again) for t in run["scores"][c5]["table"][-1:])
    assert f"steers on {shares[0]:.0f}-{shares[1]:.0f}% of the steps" in readme
