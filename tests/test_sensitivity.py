"""saps-mjx sensitivity: configs refused with one-line errors, factor values reaching
the study, Morris indices and their noise floor on outputs with a known answer, and the stability of the
recommendation (synthetic rows: no physics)."""

import numpy as np
import pytest

from saps_mjx.analyses import sensitivity as S
from saps_mjx.cli import main
from saps_mjx.experiments import get_study

BASE = {"study": "libero-distance-proxy", "methods": ["policy", "cosine"], "variants": ["nominal"], "episodes": 40,
        "samples": 6, "stability_samples": 4,
        "factors": [{"name": "k", "low": 1.0, "high": 12.0}, {"name": "policy.speed", "low": 0.1, "high": 0.3}]}


def config(**changes) -> S.SensitivityConfig:
    return S.parse_config({**BASE, **changes}, get_study)


def refused(**changes) -> str:
    with pytest.raises(ValueError) as err:
        config(**changes)
    assert "\n" not in str(err.value)
    return str(err.value)


def test_bad_configs_are_refused_with_the_field_named():
    factor = lambda **f: [{"low": 0.0, "high": 1.0, **f}]
    assert "factors.0.name" in refused(factors=factor(name="bogus"))
    assert "factors.0.name" in refused(factors=factor(name="alpha"))               # no blending in the methods
    assert "factors.0.name" in refused(factors=factor(name="policy.replan_spread_per_m"))  # static: one program
    assert "factors.0.name" in refused(factors=factor(name="operator.nothing"))
    assert "factors.0.low/high" in refused(factors=[{"name": "k", "low": 5.0, "high": 1.0}])
    assert "factors.0.fields" in refused(factors=factor(name="operator_scale"))
    assert "samples" in refused(design="sobol", samples=6)                          # Saltelli: a power of 2
    assert "design" in refused(design="fast")
    assert "outputs" in refused(outputs=["fun"])
    assert "methods" in refused(methods=["nobody"])
    assert "stability_samples" in refused(factors=[{"name": "k", "low": 1.0, "high": 12.0}])  # no nuisance factor
    assert "bogus" in refused(bogus=1)


def test_factor_values_reach_the_study_only_where_they_apply():
    c = config(factors=[{"name": "k", "low": 1.0, "high": 12.0}, {"name": "policy.speed", "low": 0.1, "high": 0.3},
                        {"name": "operator.delay_steps", "low": 0, "high": 8},
                        {"name": "operator_scale", "fields": ["speed"], "low": 0.5, "high": 2.0}])
    assert [f.nuisance for f in c.factors] == [False, True, True, True]
    assert [S.nominal(c, f) for f in c.factors] == [6.0, 0.15, 4.0, 1.0]
    study = S.point_study(S.base_study(c), c.factors, [3.0, 0.2, 2.6, 1.5])
    by_label = {m.display: m for m in study.methods}
    assert by_label["cosine"].value("k") == 3.0 and "k" not in by_label["policy"].params
    assert study.policy_params["speed"] == 0.2
    assert study.operator_params["delay_steps"] == 3  # an integer field, rounded
    assert study.operator_scale == {"speed": 1.5}


def synthetic_rows(c: S.SensitivityConfig, x) -> list[dict]:
    """Common random numbers: one uniform per episode; cosine's success rises with k, the policy's with
    speed, and nothing depends on anything else."""
    u = np.random.default_rng(0).uniform(size=c.study.episodes)
    p = {"cosine": 0.2 + 0.06 * x[0], "policy": 0.1 + 2.0 * (x[1] - 0.1)}
    return [{"method": m, "variant": "nominal", "episode": e, "scene": "pick", "seed": 0, "method_name": m,
             "success": bool(u[e] < p[m]), "intervention_rate": 0.0 if m == "policy" else 0.2,
             "completion_time_s": 5.0, "ee_path_m": 1.0, "diverged": False} for m in p for e in range(c.study.episodes)]


def test_morris_finds_the_factor_each_output_depends_on_and_exact_zeros_elsewhere():
    c = config(outputs=["success_rate"])
    X = S.design_points(c)
    assert X.shape == (6 * 3, 2)
    found = {(r["method"], r["factor"]): r for r in S.analyse(c, X, [synthetic_rows(c, x) for x in X])}
    assert found["cosine", "k"]["matters"] and found["cosine", "k"]["mu_star"] == pytest.approx(0.66, abs=0.15)
    assert found["policy", "policy.speed"]["matters"]
    # common random numbers: a factor an arm ignores moves none of its episodes
    for arm, factor in (("cosine", "policy.speed"), ("policy", "k")):
        assert found[arm, factor]["mu_star"] == 0.0 and found[arm, factor]["noise_floor"] == 0.0
        assert not found[arm, factor]["matters"]
    assert 0 < found["cosine", "k"]["noise_floor"] < found["cosine", "k"]["mu_star"]


def test_sobol_indices_put_the_variance_on_the_factor_that_moves_it():
    c = config(design="sobol", samples=64, outputs=["success_rate"])
    X = S.design_points(c)
    found = {(r["method"], r["factor"]): r for r in S.analyse(c, X, [synthetic_rows(c, x) for x in X])}
    assert found["cosine", "k"]["ST"] > 0.8 and found["cosine", "k"]["matters"]
    assert found["cosine", "policy.speed"]["ST"] == 0.0


def test_stability_counts_the_points_whose_indistinguishable_set_holds_the_recommendation():
    c = config(budget=0.5)
    X = S.stability_points(c)
    assert X.shape == (4, 1) and np.all((X >= 0.1) & (X <= 0.3))
    # k = 12 everywhere: cosine (0.92) beats the policy unless the speed makes the policy as good
    rows = [synthetic_rows(c, [12.0, x[0]]) for x in [[0.1], [0.12], [0.6], [0.6]]]
    st = S.stability(c, rows[0], np.array([[0.1], [0.12], [0.6], [0.6]]), rows)
    assert st["recommended"] == "cosine"
    assert st["n"] == 4 and st["held"] == 4 and st["same_best"] == 2  # a fast policy wins, but not clearly
    assert st["share_ci"][0] < 1.0 == st["share"]


def test_cli_refuses_a_bad_config_before_any_work(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('study = "libero-distance-proxy"\n[[factors]]\nname = "k"\nlow = 3\nhigh = 1\n')
    assert main(["sensitivity", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "factors.0.low/high" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


TINY = """
study = "libero-distance-proxy"
methods = ["policy", "cosine"]
variants = ["nominal"]
episodes = 1
samples = 2
stability_samples = 2
backend = "mujoco"
batch_size = 2
[[factors]]
name = "k"
low = 1.0
high = 12.0
[[factors]]
name = "policy.speed"
low = 0.1
high = 0.3
"""


def without_timings(data: bytes) -> bytes:
    """A results file's bytes less the measurements of the run itself (its wall and compile times)."""
    import re

    return re.sub(rb'"(wall_s|compile_s)": [0-9.e+-]+', rb'"\1": 0', data)


@pytest.mark.slow  # 9 points x 2 episodes, run once whole and once in two parts, with the C engine
def test_a_sensitivity_stopped_mid_design_resumes_to_the_same_files(tmp_path, monkeypatch):
    """Stopped after 3 of its 9 chunks of points, the same command runs only the 6 others and writes
    what an unbroken run writes."""
    from saps_mjx.rollout import candidates

    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    chunk_rows, ran = candidates.CandidateRoller.chunk_rows, []

    def stopped_after_three(self, studies, chunks):
        for i, rows in chunk_rows(self, studies, chunks):
            if len(ran) == 3:
                raise KeyboardInterrupt  # as a killed run, three chunks kept and the fourth lost
            ran.append(chunks[i].start)
            yield i, rows

    monkeypatch.setattr(candidates.CandidateRoller, "chunk_rows", stopped_after_three)
    stopped = tmp_path / "stopped"
    assert main(["sensitivity", str(config), "--out", str(stopped)]) == 130
    assert sorted(p.name for p in (stopped / "progress").iterdir()) == [
        "chunk_000000.json", "chunk_000001.json", "chunk_000002.json", "identity.json"]
    ran.clear()
    monkeypatch.setattr(candidates.CandidateRoller, "chunk_rows", lambda self, s, c: (
        ran.append([r.start for r in c]) or chunk_rows(self, s, c)))
    assert main(["sensitivity", str(config), "--out", str(stopped)]) == 0
    assert ran == [[3, 4, 5, 6, 7, 8]]  # only the chunks not kept
    assert main(["sensitivity", str(config), "--out", str(tmp_path / "whole")]) == 0
    for name in ("sensitivity.json", "points.csv"):
        resumed, whole = (stopped / name).read_bytes(), (tmp_path / "whole" / name).read_bytes()
        assert without_timings(resumed) == without_timings(whole), name
    assert not (stopped / "progress").exists() and (stopped / "manifest.json").exists()
