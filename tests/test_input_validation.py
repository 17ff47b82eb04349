"""Every input is validated before work: one-line errors naming the field, exit 2, nothing
written. A property test feeds random type and range violations through the sweep and study validators."""

import json
import math
import textwrap

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from saps_mjx.analyses import sweep
from saps_mjx.sim.arbitration import PARAMS
from saps_mjx.cli import main
from saps_mjx.io.files import write_csv
from saps_mjx.core.parameters import declared
from saps_mjx.policies import ScriptedPolicyParams
from saps_mjx.sim.study import MethodSpec, Study
from sweep_helpers import synthetic_sweep

BASE = {"name": "x", "scene": "pick", "variants": ["nominal"], "episodes": 1, "methods": [{"name": "policy"}]}
NOT_NUMBERS = ["fast", [1.0], {"x": 1}, True, None]


def _refused(config: dict) -> str:
    """The one-line message with which ``config`` is refused."""
    with pytest.raises(ValueError) as err:
        sweep.expand(config)
    message = str(err.value)
    assert "\n" not in message
    return message


def bad_number(low: float, high: float = math.inf, low_open: bool = False, integer: bool = False):
    """Values that are not a finite number (an integer if ``integer``) in [low, high] (or (low, high])."""
    options = [st.sampled_from(NOT_NUMBERS + [math.nan, math.inf, -math.inf]),
               st.floats(max_value=low, exclude_max=not low_open, allow_nan=False, allow_infinity=False)]
    if math.isfinite(high):
        options.append(st.floats(min_value=high, exclude_min=True, allow_nan=False, allow_infinity=False))
    if integer:
        options.append(st.integers(max_value=int(low) - (0 if low_open else 1)))
        options.append(st.floats(low, min(high, 1e6)).filter(lambda x: x != int(x)))
    return st.one_of(options)


POLICY_FIELDS = {name: p.allowed for name, p in declared(ScriptedPolicyParams).items()}


@st.composite
def bad_policy_param(draw):
    field = draw(st.sampled_from(sorted(POLICY_FIELDS)))
    a = POLICY_FIELDS[field]
    return field, draw(bad_number(a.low, a.high, a.low_open, a.integer))


@st.composite
def bad_method_param(draw):
    field = draw(st.sampled_from(sorted(PARAMS.names())))
    p = PARAMS.get(field)
    values = draw(st.lists(bad_number(p.low, p.high, p.allowed.low_open), min_size=1, max_size=3, unique_by=repr))
    return field, values


def _operator_ranges():
    """The goal-directed operator's numeric fields and what each may be (operators/composable.py)."""
    from saps_mjx.operators.composable import GOAL_DIRECTED_FIELDS, ComposableParams

    return {f: p.allowed for f, p in declared(ComposableParams).items()
            if f in GOAL_DIRECTED_FIELDS and not p.allowed.types}


@st.composite
def bad_operator_param(draw):
    ranges = _operator_ranges()
    field = draw(st.sampled_from(sorted(ranges)))
    a = ranges[field]
    lo, hi = a.low, a.high
    options = [st.sampled_from([math.nan, math.inf, -math.inf, "fast", True, None]),
               st.floats(max_value=lo, exclude_max=not a.low_open, allow_nan=False, allow_infinity=False)]
    if math.isfinite(hi):
        options.append(st.floats(min_value=hi, exclude_min=not a.high_open, allow_nan=False, allow_infinity=False))
    if a.integer:
        options.append(st.floats(lo, hi).filter(lambda x: x != int(x)))
    return field, draw(st.one_of(options))


TOP_LEVEL_BAD = {
    "name": [5, "", ["x"]], "scene": [5, "kitchen"], "variants": ["nominal", [5], ["nominal", "nominal"], []],
    "episodes": [0, -1, 1.5, "2", True, 2**31], "seed": [-1, 2**31, 1.5, "0", True],
    "budget": [-0.1, 1.5, math.nan, "0.3", True], "description": [5], "policy": [5, "vla"],
    "policy_params": [5, "x"], "operator": [5, "robot"], "operator_params": [5, [1]], "population": [5, "mixed"],
    "operator_grid": [5, {"delay_steps": []}, {"delay_steps": [2, 2]}],
    "methods": ["x", [], [5], [{"name": "policy", "label": 5}], [{"name": "cosine", "k": {"range": [1, 6, True]}}],
               [{"name": "policy"}, {"name": "policy"}], [{"name": "policy", "interface": 5}],
               [{"name": "cosine", "k": [1, 1]}], [{"name": "cosine", "k": {"log": [1, math.inf, 2]}}]],
}
TOP_LEVEL_CASES = [(f, v) for f, values in TOP_LEVEL_BAD.items() for v in values]


@pytest.mark.parametrize("field, value", TOP_LEVEL_CASES, ids=[f"{f}={v!r}" for f, v in TOP_LEVEL_CASES])
def test_every_bad_top_level_field_is_refused_by_name(field, value):
    message = _refused({**BASE, field: value})
    named = ("population", "operator") if field == "population" else (field,)  # goal-directed takes none
    assert message.startswith(named), message


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(bad_policy_param().map(lambda fv: ("policy", *fv)),
                 bad_operator_param().map(lambda fv: ("operator", *fv)),
                 bad_method_param().map(lambda fv: ("method", *fv))))
def test_random_type_and_range_violations_are_refused_by_name(case):
    """Through the sweep validator (a config) and the study validator (a Study): the same refusal."""
    kind, field, value = case
    if kind == "method":
        taker = "blending" if field == "alpha" else "cosine"
        message = _refused({**BASE, "methods": [{"name": taker, field: value}]})
        assert message.split(":")[0].endswith(field), message
        with pytest.raises(ValueError, match=rf"^{field}: "):
            MethodSpec(taker, **{field: value[0]})
        return
    config = {**BASE, f"{kind}_params": {field: value}}
    assert _refused(config).startswith(f"{kind}.{field}: "), (config, _refused(config))
    study = Study(name="x", scene="pick", methods=(MethodSpec("policy"),), episodes=1,
                  **{f"{kind}_params": {field: value}})
    with pytest.raises(ValueError, match=rf"^{kind}\.{field}: "):
        study.validated()


def test_policy_parameters_declare_type_and_range_beside_the_default():
    for name, allowed in POLICY_FIELDS.items():
        default = getattr(ScriptedPolicyParams(), name)
        assert allowed.admits(default), name
    assert "exec_steps" in _refused({**BASE, "policy_params": {"exec_steps": 11}})  # past chunk_len 10
    assert _refused({**BASE, "policy": "learned", "policy_params": {"chunk_len": 5}}).startswith("policy.chunk_len")


# ---------------------------------------------------------------- duplicates (before any work)


def test_duplicate_variants_are_refused_before_any_work(tmp_path, monkeypatch, capsys):
    import saps_mjx.rollout.run

    out = tmp_path / "res"
    out.mkdir()
    (out / "episodes.csv").write_text("an earlier, good result\n")
    monkeypatch.setattr(saps_mjx.rollout.run, "run_study", lambda *a, **k: pytest.fail("ran before refusing"))
    assert main(["run", "--variants", "nominal,nominal", "--episodes", "1", "--out", str(out), "--quiet"]) == 2
    assert "variants: each variant at most once" in capsys.readouterr().err
    assert (out / "episodes.csv").read_text() == "an earlier, good result\n"


# ---------------------------------------------------------------- results files and the CLI


def _results(tmp_path, text=None, manifest=None):
    folder = tmp_path / "res"
    folder.mkdir()
    if text is None:
        write_csv(folder / "episodes.csv", synthetic_sweep(episodes=2))
    else:
        (folder / "episodes.csv").write_text(text)
    if manifest is not None:
        (folder / "manifest.json").write_text(manifest)
    return folder


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


@pytest.mark.parametrize("damage, needle", [
    (lambda text: text[:len(text) // 2], "a truncated or damaged file"),
    (lambda text: "hello,world\n1,2\n", "not an episodes file (no column scene"),
    (lambda text: text.replace(",1,0,", ",yes,0,", 1), "not a 0/1 flag"),
])
def test_report_refuses_a_damaged_episodes_csv(tmp_path, capsys, damage, needle):
    folder = _results(tmp_path)
    text = (folder / "episodes.csv").read_text()
    (folder / "episodes.csv").write_text(damage(text))
    assert main(["report", str(folder)]) == 2
    _one_line_error(capsys, needle)
    assert not (folder / "per-variant").exists()


def test_report_takes_the_results_budget_and_refuses_a_damaged_manifest(tmp_path, monkeypatch, capsys):
    import saps_mjx.reports.run_report

    budgets = []
    monkeypatch.setattr(saps_mjx.reports.run_report, "write_report", lambda root, rows, record, budget:
                        budgets.append((root, budget)) or {"recommendation": {"budget": budget}})
    folder = _results(tmp_path, manifest=json.dumps({"study": "s", "budget": 0.5}))
    assert main(["report", str(folder)]) == 0 and main(["report", str(folder), "--budget", "0.2"]) == 0
    assert budgets == [(folder / "budget-0.5", 0.5), (folder / "budget-0.2", 0.2)]  # beside the results, never over
    capsys.readouterr()
    (folder / "manifest.json").write_text("{not json")
    assert main(["report", str(folder)]) == 2
    _one_line_error(capsys, "manifest.json: damaged")


def test_report_into_an_unwritable_folder_names_results_and_writes_nothing(tmp_path, monkeypatch, capsys):
    import saps_mjx.io.files

    folder = _results(tmp_path)

    def no_write(*a, **k):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(saps_mjx.io.files.tempfile, "mkstemp", no_write)
    assert main(["report", str(folder)]) == 2
    _one_line_error(capsys, "RESULTS: cannot write to", "Permission denied")
    assert sorted(p.name for p in folder.iterdir()) == ["episodes.csv"]


@pytest.mark.parametrize("argv, needle", [
    (["bench", "--scene", ","], "--scene: give a scene name"),
    (["render", "--camera", "nosuch"], "--camera: unknown camera 'nosuch'"),
    (["render", "--methods", ","], "--methods"),
    (["run", "--methods", ","], "--methods: give at least one name"),
    (["run", "--variants", " , "], "--variants: give at least one name"),
])
def test_bad_options_create_no_output_folder(tmp_path, capsys, argv, needle):
    out = tmp_path / "out"
    assert main(argv + ["--out", str(out)]) == 2
    _one_line_error(capsys, needle)
    assert not out.exists()


def test_train_policy_checks_out_before_training(tmp_path, monkeypatch, capsys):
    from saps_mjx.analyses import training
    from saps_mjx.policies import learned

    monkeypatch.setattr(training, "train", lambda *a, **k: pytest.fail("trained before checking --out"))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out, needle in ((tmp_path, "is a folder"), (blocker / "w.msgpack", "--out: cannot write to")):
        assert main(["train-policy", "--out", str(out), "--steps", "1", "--demos", "1"]) == 2
        _one_line_error(capsys, needle)

    written = []
    monkeypatch.setattr(training, "train", lambda *a, **k: {"final_loss": 0.0})
    monkeypatch.setattr(learned, "save_bundle", lambda path, bundle: written.append(path))
    monkeypatch.chdir(tmp_path)
    assert main(["train-policy", "--out", "bare.msgpack", "--steps", "1", "--demos", "1"]) == 0
    assert written == [str(tmp_path / "bare.msgpack")]  # a bare name is a file in the current folder


def test_an_interrupted_sweep_says_its_chunks_are_kept(tmp_path, monkeypatch, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text(textwrap.dedent("""
        name = "s"
        scene = "pick"
        variants = ["nominal"]
        episodes = 1
        [[methods]]
        name = "policy"
        """))

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(sweep, "run", interrupted)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "store"), "--quiet"]) == 130
    err = capsys.readouterr().err
    assert "finished chunks are kept" in err and "no results were written" not in err
