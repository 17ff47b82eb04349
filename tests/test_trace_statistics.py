"""A person's distributions as calibration inputs: the statistics of a hand-made trace, one
extraction for a pilot trace and a simulated record, a fit that recovers a synthetic person's known
reaction delay, its held-out report, and distribution targets refused with one-line errors.

The "person" is the synthetic operator itself with a known delay, recorded into a pilot trace
folder; one C-engine rollout program (24 slots) serves the recording, the fit and the held-out check."""

import json
import textwrap

import numpy as np
import pytest

from saps_mjx.traces import pilot_traces

from saps_mjx.traces import step_records
from saps_mjx.core import trace_statistics as T
from saps_mjx.sim.study import MethodSpec, Study

DT = 0.05  # the pick scene's 20 Hz control period
# The human preset's teleoperation on the nominal box, on episodes cut to a fifth of the time limit
# (4.8 s): long enough for the reaction and the first submovements, short enough for a quick test.
BASE = Study(name="pilotfit-test", scene="pick", methods=(MethodSpec("teleop"), MethodSpec("policy"),
                                                          MethodSpec("cosine")),
             operator="human", episodes=6, seed=3, variants=("nominal",), time_limit_scale=0.2)
KNOWN_DELAY = 7  # control steps: the person's first command comes a step later, 0.4 s into the episode
SLOTS = 24       # episodes per rollout: the person's 12 and each fit generation's 4 candidates x 6


def studies(name):
    return BASE


@pytest.fixture(scope="module")
def person(tmp_path_factory):
    """A pilot folder of 12 teleoperation episodes by the human preset with a 7-step delay."""
    folder = tmp_path_factory.mktemp("person")
    known = BASE.replace(operator_params={"delay_steps": KNOWN_DELAY})
    rows = step_records.write_pilot_folder(folder, known, "teleop", "nominal", range(12), size=SLOTS)
    return folder, rows


def config(folder, **target):
    return {"study": "pilotfit-test", "episodes": 6, "seed": 11, "generations": 4, "population_size": 4,
            "targets": [{"pilot": str(folder), "method": "teleop", "distribution": "reaction_time", **target}],
            "parameters": [{"name": "operator_scale", "fields": ["delay_steps"], "low": 0.4, "high": 3.0}]}


def test_a_hand_made_episode_s_statistics():
    command = np.zeros((10, 7))
    command[2:5, 0] = [0.1, 0.2, 0.15]   # a submovement of 3 steps, peak 0.2 m/s
    command[7:9, 1] = [0.05, 0.05]      # a 2-step one after a 2-step pause
    command[9, 0] = 0.3                 # the step that saw the end: the controller ignores it
    columns = {"time_s": np.arange(10) * DT, "command": command, "active": command[:, :6].any(1),
               "done": np.arange(10) >= 9}
    s = T.episode_samples(columns, DT)
    assert s["reaction_time"] == [pytest.approx(0.10)] and s["onset"] == [pytest.approx(0.10)]
    assert s["active_share"] == [pytest.approx(5 / 9)]
    assert s["submovement_duration"] == [pytest.approx(0.15), pytest.approx(0.10)]
    assert s["submovement_peak_speed"] == [pytest.approx(0.2), pytest.approx(0.05)]
    assert s["pause"] == [pytest.approx(0.10)]
    np.testing.assert_allclose(s["jitter"], [0.1, 0.05, 0.0])
    assert len(s["speed"]) == 5 and max(s["speed"]) == pytest.approx(0.2)
    quiet = {**columns, "command": np.zeros((10, 7)), "active": np.zeros(10, bool)}
    assert T.episode_samples(quiet, DT)["reaction_time"] == [] and T.episode_samples(quiet, DT)["pause"] == []
    assert T.split(list("abcde")) == (["a", "c", "e"], ["b", "d"])


def test_a_pilot_trace_and_a_simulated_record_give_the_same_statistics(person):
    folder, rows = person
    read = pilot_traces.distribution_episodes(folder, "teleop")
    assert [e["episode"] for e, _ in read] == list(range(12))
    assert [s for _, s in read] == [r["samples"] for r in rows]  # every statistic, sample for sample
    assert [s["reaction_time"] for _, s in read] == [[pytest.approx((KNOWN_DELAY + 1) * DT)]] * 12
    assert sum(len(s["submovement_duration"]) for _, s in read) >= 12
    # practice is not measured: it drops out of what a target reads
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["episodes"][0]["practice"] = True
    (folder / "practice").mkdir()
    for e in manifest["episodes"]:
        (folder / "practice" / e["file"]).write_bytes((folder / e["file"]).read_bytes())
    (folder / "practice" / "manifest.json").write_text(json.dumps(manifest))
    assert [e["episode"] for e, _ in pilot_traces.distribution_episodes(folder / "practice", "teleop")] == \
        list(range(1, 12))


def test_a_fit_to_the_person_s_reaction_time_recovers_the_known_delay(person, tmp_path):
    from saps_mjx.analyses import calibration as C
    from saps_mjx.sim import calibration_file as F

    folder, _ = person
    parsed = C.parse_config(config(folder), studies)
    (target,) = parsed.targets
    assert (target.role, target.distribution, target.n, len(dict(target.held_out)["reaction_time"])) == \
        ("input-teleop-pilot", "reaction_time", 6, 6)
    record = C.calibrate(parsed)
    (p,) = record["parameters"]
    # the preset's 5-step delay times the factor, rounded to whole steps, is the person's 7 steps
    assert round(5 * p["fitted"]) == KNOWN_DELAY and round(5 * p["start"]) != KNOWN_DELAY
    assert record["loss_curve"][-1]["best_loss"] == 0.0
    held = {h["distribution"]: h for h in record["held_out"]}
    assert set(held) == set(T.DISTRIBUTIONS) and [d for d, h in held.items() if h["fitted"]] == ["reaction_time"]
    reaction = held["reaction_time"]
    assert reaction["reproduced"] and reaction["w1"] == pytest.approx(0.0) and reaction["person_n"] == 6
    assert reaction["operator_quantiles"][2] == pytest.approx(0.40)
    paths = C.write(tmp_path, record)
    report = paths["report"].read_text()
    assert "## Held out: the person against the fitted operator" in report
    assert "teleop reaction_time on nominal | yes | person (held out) | 6 | 0.400 s" in report
    assert paths["held_out_plot"].read_bytes()[:4] == b"\x89PNG"
    fitted = F.apply_calibration(BASE, F.read_calibration(paths["file"]))
    assert fitted.operator_scale == {"delay_steps": pytest.approx(p["fitted"])}
    assert "operator_scale.delay_steps" in fitted.calibrated


def test_the_held_out_report_names_what_the_operator_does_not_reproduce():
    from saps_mjx.reports.calibration_report import held_out_markdown

    far = T.compare("pause", np.full(30, 0.4), np.full(30, 0.1))
    near = T.compare("speed", np.linspace(0.1, 0.2, 40), np.linspace(0.1, 0.2, 41))
    assert not far["reproduced"] and far["w1"] == pytest.approx(0.3) and far["ks_p"] < 1e-6 and near["reproduced"]
    jitter = T.compare("jitter", np.full(30, 0.02), np.full(30, 0.01))
    text = "\n".join(held_out_markdown({"episodes_per_cell": 6, "held_out": [
        {"label": "teleop pause on nominal", "fitted": True, **far},
        {"label": "teleop speed on nominal", "fitted": True, **near},
        {"label": "teleop jitter on nominal", "fitted": False, **jitter}]}))
    assert "it was fitted to, the fitted operator does **not** reproduce: teleop pause on nominal (KS p" in text
    assert "not fitted to (no target), the fitted operator does **not** reproduce: teleop jitter on nominal" in text
    assert "speed on nominal (KS" not in text and "speed on nominal," not in text


def test_distribution_targets_outside_teleoperation_are_refused(person):
    from saps_mjx.analyses.calibration import parse_config

    folder, _ = person

    def refused(cfg):
        with pytest.raises(ValueError) as err:
            parse_config(cfg, studies)
        assert "\n" not in str(err.value)
        return str(err.value)

    assert refused(config(folder, method="cosine")).startswith("targets.0.method: 'cosine' is a shared-autonomy")
    assert "is a teleoperation cell" in refused({**config(folder, method="cosine"), "allow_outcome_targets": True})
    assert "is a teleoperation cell" in refused(config(folder, method="policy"))
    assert refused(config(folder, value=0.3)).startswith("targets.0.value: a distribution target's value")
    assert refused(config(folder, statistic="success_rate")).startswith("targets.0.statistic:")
    cfg = config(folder)
    del cfg["targets"][0]["pilot"]
    assert refused(cfg) == "targets.0.distribution: a distribution is read from a pilot trace folder; give pilot"


def test_an_unknown_distribution_is_refused_in_one_line_and_nothing_written(tmp_path, capsys):
    from saps_mjx.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(textwrap.dedent(f"""
        study = "libero-distance-human"
        [[targets]]
        pilot = "{tmp_path / 'traces'}"
        method = "teleop"
        distribution = "blink_rate"
        [[parameters]]
        name = "operator_scale"
        fields = ["delay_steps"]
        low = 0.5
        high = 2.0
    """))
    out = tmp_path / "out"
    assert main(["calibrate", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("saps-mjx: error: targets.0.distribution: must be one of ")
    assert all(name in err[0] for name in T.DISTRIBUTIONS) and "'blink_rate'" in err[0]
    assert not out.exists()


def test_operator_scale_takes_counts_rounded_to_whole_steps_but_no_block_code():
    import jax.numpy as jnp

    from saps_mjx.rollout.grid import scale_operators
    from saps_mjx.operators import operator_params
    from saps_mjx.sim.study import check_operator_scale

    ops = operator_params("human")
    scaled = scale_operators(ops.replace(delay_steps=jnp.array([5, 6])), {"delay_steps": jnp.float32(1.3)})
    assert scaled.delay_steps.dtype == jnp.int32 and scaled.delay_steps.tolist() == [6, 8]
    check_operator_scale(ops, {"delay_steps": 1.4, "pause_steps": 0.5})
    with pytest.raises(ValueError, match=r"^operator_scale\.interface: not a real-valued or count"):
        check_operator_scale(ops, {"interface": 2.0})
    with pytest.raises(ValueError, match=r"^operator_scale\.always_active:"):
        check_operator_scale(ops, {"always_active": 2.0})
