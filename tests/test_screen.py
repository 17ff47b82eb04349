"""saps-mjx screen: the schedule, the drop rules with their multiplicity correction,
and a killed screen resuming without losing or repeating episodes (a fake roller: no physics)."""

import numpy as np
import pytest

from saps_mjx.analyses import screen as S
from saps_mjx.reports.screen_report import race
from saps_mjx.analyses import sweep
from saps_mjx.cli import main

CONFIG = {"name": "tiny", "scene": "pick", "variants": ["nominal", "d0.29_dx-0.08_dy-0.28"], "episodes": 12,
          "budget": 0.5, "screen": {"rounds": [4, 8, 12]},
          "methods": [{"name": "policy"}, {"name": "cosine", "k": [1.0, 6.0]}, {"name": "takeover"}]}


def plan(**screen_table) -> S.ScreenConfig:
    config = {**CONFIG, "screen": {**CONFIG["screen"], **screen_table}}
    return S.parse(config, sweep.expand(config), config["budget"])


def row(arm: str, episode: int, success: bool, intervention: float, variant: str = "nominal") -> dict:
    return {"scene": "pick", "variant": variant, "method": arm, "method_name": arm.split("_")[0], "episode": episode,
            "seed": 0, "operator_type": "goal-directed", "success": success, "diverged": False,
            "intervention_rate": intervention, "completion_time_s": 5.0, "ee_path_m": 1.0, "stages_done": 1,
            "mean_alpha": 1.0}


def test_default_rounds_double_up_to_the_episodes():
    assert S.default_rounds(10) == (2, 4, 8, 10)
    assert S.default_rounds(8) == (2, 4, 8)
    assert S.default_rounds(2) == (2,)


def test_bad_screen_tables_are_refused_with_the_field_named():
    for table, field in (({"rounds": [2, 5]}, "screen.rounds"), ({"rounds": [3, 2, 12]}, "screen.rounds"),
                         ({"confidence": 1.0}, "screen.confidence"), ({"bogus": 1}, "screen.bogus")):
        with pytest.raises(ValueError, match=field):
            plan(**table)
    # a sweep reads the same file and ignores its [screen] table
    assert len(sweep.expand(CONFIG).methods) == 4


def test_a_look_drops_the_clearly_worse_and_the_clearly_over_budget_with_holm():
    n = 30
    rows = [row("best", e, True, 0.1) for e in range(n)]
    rows += [row("worse", e, e % 6 == 0, 0.1) for e in range(n)]          # fails 25 of the best's successes
    rows += [row("greedy", e, True, 0.8 + 0.001 * e) for e in range(n)]    # always far over the 0.5 budget
    rows += [row("close", e, e != 3, 0.1) for e in range(n)]              # one discordant pair: kept
    tests = S.look(rows, ["best", "worse", "greedy", "close"], plan())
    dropped = {(t["arm"], t["kind"]) for t in tests if t["drops"]}
    assert dropped == {("worse", "worse"), ("greedy", "over-budget")}
    assert all(t["p_holm"] >= t["p"] for t in tests)
    # the best is never tested against itself; greedy is over budget, so not the best although it never fails
    assert not any(t["arm"] == "best" and t["kind"] == "worse" for t in tests)
    assert S.current_best(rows, ["greedy", "close", "best"], 0.5) == "best"
    # Bonferroni over looks: with more looks the same evidence may no longer drop
    assert plan(rounds=[2, 4, 6, 8, 10, 12]).alpha_per_look == pytest.approx(0.05 / 5)


class FakeGrid:
    """Rows from (cell, episode) alone, like common random numbers; ``fail_after`` chunks it 'is killed'."""

    def __init__(self, screen: S.Screen, fail_after: int | None = None):
        self.screen, self.fail_after, self.ran = screen, fail_after, []

    def stream(self, ranges):
        arms, variants, episodes = self.screen.arms, self.screen.variants, self.screen.config.study.episodes
        for i, (start, n) in enumerate(ranges):
            if self.fail_after is not None and i == self.fail_after:
                raise KeyboardInterrupt
            self.ran.append((start, n))
            cell = start // episodes
            arm, variant = arms[cell % len(arms)], variants[cell // len(arms)]
            rng = lambda e: np.random.default_rng([cell % len(arms), e]).uniform()
            yield start, [row(arm, e, arm != "policy" and rng(e) < 0.9, 0.2, variant)
                          for e in range(start % episodes, start % episodes + n)]


def run_screen(out, fail_after=None):
    runner = S.Screen(plan(), out)
    grid = FakeGrid(runner, fail_after)
    runner.roller = lambda: grid
    return runner, grid


def test_a_killed_screen_resumes_without_losing_or_repeating_episodes(tmp_path):
    whole, _ = run_screen(tmp_path / "whole")
    expected = whole.run()
    killed, grid = run_screen(tmp_path / "killed", fail_after=3)
    with pytest.raises(KeyboardInterrupt):
        killed.run()
    assert len(grid.ran) == 3
    resumed, grid2 = run_screen(tmp_path / "killed")
    result = resumed.run()
    assert not set(grid.ran) & set(grid2.ran)  # nothing run twice
    assert result["episodes_spent"] == expected["episodes_spent"] == len(resumed.rows)
    assert resumed.rows == whole.rows         # nothing lost: the same episodes, in the same order
    assert result["remaining"] == expected["remaining"] and "policy" not in result["remaining"]
    again, grid3 = run_screen(tmp_path / "killed")
    again.run()
    assert grid3.ran == []                    # a finished screen reruns nothing


def test_a_store_made_with_another_schedule_is_refused(tmp_path):
    runner, _ = run_screen(tmp_path)
    runner.run()
    other = S.Screen(plan(rounds=[6, 12]), tmp_path)
    with pytest.raises(ValueError, match="--out: .* other"):
        other.run()


def test_cli_refuses_a_bad_screen_before_any_work(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\nscene = "pick"\nepisodes = 4\n[screen]\nrounds = [2, 3]\n'
                    '[[methods]]\nname = "policy"\n')
    assert main(["screen", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "screen.rounds" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_the_race_plot_follows_each_arm_until_it_is_dropped(tmp_path):
    runner, _ = run_screen(tmp_path / "s")
    config = runner.config
    record = {"study": "tiny", "scene": "pick", "budget": config.budget, "schedule": list(config.rounds),
              "confidence": config.confidence, **runner.run()}
    course = race(record, runner.rows)
    assert set(course) == set(record["arms"])
    for arm, points in course.items():
        assert [p[0] for p in points] == sorted(p[0] for p in points)  # episodes per cell only grow
        assert all(0 <= k <= n for _, k, n in points)
        finished = arm in record["remaining"]
        assert (points[-1][0] == record["rounds"][-1]["episodes"][1]) == finished or len(record["rounds"]) == 1
    assert "policy" not in record["remaining"] and len(course["policy"]) < len(record["rounds"])
    paths = S.write(tmp_path / "s", record, runner.rows, {"study": "tiny"})
    assert paths["plot"].read_bytes()[:4] == b"\x89PNG"
