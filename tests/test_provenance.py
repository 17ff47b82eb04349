"""The provenance section lists every input once, at the value that ran, and says which a calibration set."""

from __future__ import annotations

from saps_mjx.experiments import get_study
from saps_mjx.reports.provenance import CALIBRATED, provenance_markdown


def rows_named(md: str, name: str) -> list[str]:
    return [line for line in md.splitlines() if line.startswith(f"| {name} |")]


def test_a_calibrated_constant_is_listed_once_with_the_hand_set_one_it_replaced():
    study = get_study("libero-pro")  # the shipped calibration applied
    assert "variant.swap_mugs.policy_pull" in study.calibrated
    md = provenance_markdown({"config": study.to_dict()})
    fitted = study.variant_params["swap_mugs"]["policy_pull"]
    (row,) = rows_named(md, "swap_mugs.policy_pull")
    assert f"| {fitted:.4g} | {CALIBRATED} |" in row and "replaces the hand-set 6" in row
    assert not rows_named(md, "libero-pro.swap_mugs.policy_pull")  # the hand-set value did not run


def test_a_calibrated_policy_parameter_says_so():
    study = get_study("libero-distance")
    assert "policy.pull_per_m" in study.calibrated
    md = provenance_markdown({"config": study.to_dict()})
    (row,) = rows_named(md, "policy.scripted.pull_per_m")
    assert CALIBRATED in row and "set by calibration" in row
    (hand_set,) = rows_named(md, "policy.scripted.speed")
    assert CALIBRATED not in hand_set  # not fitted: still a choice


def test_an_uncalibrated_study_lists_the_hand_set_constants():
    md = provenance_markdown({"config": get_study("libero-pro-human").to_dict()})
    assert rows_named(md, "libero-pro.swap_mugs.policy_pull") and CALIBRATED not in md


def test_a_fit_to_another_studys_outcomes_is_never_called_a_fit_to_inputs():
    import pathlib

    from saps_mjx.sim.calibration_file import apply_calibration, for_study, read_calibration

    fit = pathlib.Path(__file__).resolve().parents[1] / "experiments/calibrations/fitted/libero-pro-fit-distance"
    study = get_study("calvin-chains-release")  # the CALVIN chains with the scripted stand-in the fit was made for
    calibrated = apply_calibration(study, for_study(read_calibration(fit / "calibration.json"), study))
    md = provenance_markdown({"config": calibrated.to_dict()})
    (row,) = rows_named(md, "policy.scripted.near_sight_m")
    assert CALIBRATED not in md
    assert "fitted to the shared-autonomy results of blending, cosine on study libero-distance" in row
    (agent,) = rows_named(md, "policy stand-in scripted")
    assert "near_sight_m calibrated" in agent  # not left as "a choice" alone
