"""A command's kept progress (saps_mjx.store.progress): data only, every file checked before use, and
calibrate's optimisers rebuilt by replaying what they asked and were told -- the same candidates
as an uninterrupted fit, with no simulation (the losses here are made up)."""

import json
import math
import pathlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from saps_mjx.analyses import calibration as C
from saps_mjx.experiments import get_study
from saps_mjx.store.progress import Progress

REPO = pathlib.Path(__file__).resolve().parents[1]
# 11 blocks (ten per-task constants and an operator factor): CMA-ES optimisers sharing one random stream
ELEVEN_BLOCKS = REPO / "experiments" / "calibrations" / "libero-pro-human.toml"
ONE_BLOCK = {"study": "libero-distance-human", "episodes": 2, "generations": 4, "population_size": 3,
             "targets": [{"method": "policy", "variants": ["nominal"], "statistic": "completion_time_s",
                          "value": 4.0, "se": 0.3}],
             "parameters": [{"name": "policy.speed", "low": 0.05, "high": 0.5}]}


def one_block():
    return C.parse_config(ONE_BLOCK, get_study)


def made_up_loss(u) -> float:
    return float(np.sum((np.asarray(u) - 0.3) ** 2))


def recorded_fit(config, generations: int) -> tuple[list, dict, list]:
    """A fit of ``config`` on a made-up loss, as calibrate keeps it after ``generations`` generations
    (a NaN loss in the second, which pycma's tell overwrites), and the candidates it asks for next."""
    blocks = C.blocks_of(list(config.parameters), list(config.targets))
    strategies = C.fresh_strategies(blocks, config.study, config)
    history, curve = [], []
    for g in range(generations):
        asked = [es.ask() for es in strategies]
        told = [[made_up_loss(u) for u in xs] for xs in asked]
        if g == 1:
            told[0][0] = math.nan
        history.append({"asked": [[x.tolist() for x in xs] for xs in asked], "told": [list(t) for t in told]})
        for es, xs, t in zip(strategies, asked, told):
            es.tell(xs, t)
        curve.append({"generation": g, "best_loss": 1.5, "generation_min_loss": 1.5, "episodes": 6 * (g + 1)})
    stats = lambda t: {"value": 4.5, "se": 0.2, "n": 6, "ci": [4.1, 4.9],
                       **({"loss": 2.0, "samples": 30} if t.distribution else {})}
    best = [{"loss": 0.5, "values": [p.low for p in b.params], "stats": [stats(t) for t in b.targets],
             "generation": 0} for b in blocks]
    state = json.loads(json.dumps({"generations": history, "best": best, "curve": curve}))
    return blocks, state, [es.ask() for es in strategies]


def resumed(config, blocks, state) -> list:
    """Fresh optimisers brought to ``state``, as calibrate resumes (see calibrate's load_state)."""
    strategies = C.fresh_strategies(blocks, config.study, config)
    C.replayed(C.read_generations(state, blocks, config), strategies)
    return strategies


@pytest.mark.parametrize("which", ["one block", "eleven blocks"])
def test_replayed_optimisers_ask_what_the_uninterrupted_fit_asks(which):
    config = one_block() if which == "one block" else C.load_config(ELEVEN_BLOCKS, get_study)
    for done in (1, 3):
        blocks, state, following = recorded_fit(config, done)
        np.random.seed(7)
        np.random.rand(5)  # what ran before the resume draws from numpy's stream: it must not matter
        strategies = resumed(config, blocks, state)
        for es, xs in zip(strategies, following):
            np.testing.assert_array_equal(np.asarray(es.ask()), np.asarray(xs))


def test_a_changed_candidate_or_loss_is_refused_where_the_replay_parts():
    config = one_block()
    blocks, state, _ = recorded_fit(config, 3)
    moved = json.loads(json.dumps(state))
    moved["generations"][1]["asked"][0][2][0] += 1e-12
    with pytest.raises(ValueError, match=r"generations\[1\]\.asked\[0\] differs"):
        resumed(config, blocks, moved)
    told = json.loads(json.dumps(state))
    losses = told["generations"][0]["told"][0]
    # CMA-ES goes by the losses' ranks: the best candidate made the worst moves the next generation
    losses[int(np.argmin(losses))] = max(losses) + 1.0
    with pytest.raises(ValueError, match=r"generations\[1\]\.asked\[0\] differs"):
        resumed(config, blocks, told)


def change(state: dict, path: tuple, value) -> dict:
    """``state`` with the item at ``path`` (keys and indices) set to ``value``."""
    out = json.loads(json.dumps(state))
    item_at(out, path[:-1])[path[-1]] = value
    return out


@pytest.mark.parametrize("path, value, named", [
    (("generations",), {}, "generations must be a list of 1 to 4"),
    (("generations", 0, "asked", 0), [[0.5], [0.5]], r"generations\[0\]\.asked\[0\] must be a list of 3"),
    (("generations", 0, "asked", 0, 1), [0.5, 0.5], r"generations\[0\]\.asked\[0\]\[1\] must be a list of 1"),
    (("generations", 0, "asked", 0, 1, 0), 1.5, r"asked\[0\]\[1\]\[0\] must be a number in \[0, 1\]"),
    (("generations", 0, "asked", 0, 1, 0), math.nan, r"asked\[0\]\[1\]\[0\] must be a number in"),
    (("generations", 0, "asked", 0, 1, 0), True, r"asked\[0\]\[1\]\[0\] must be a number in"),
    (("generations", 0, "told", 0, 2), "1.0", r"told\[0\]\[2\] must be a number\)"),
    (("generations", 0, "told", 0, 2), 10 ** 400, r"told\[0\]\[2\] must be a number\)"),
    (("generations", 0, "told", 0), [1.0, 2.0], r"told\[0\] must be a list of 3"),
    (("generations", 0, "extra"), 1, r"generations\[0\] must be a mapping of exactly asked, told"),
    (("curve", 0, "generation"), 1, r"curve\[0\]\.generation must be 0"),
    (("curve", 0, "generation"), 0.0, r"curve\[0\]\.generation must be 0"),
    (("curve", 1, "episodes"), -1, r"curve\[1\]\.episodes must be a whole number"),
    (("best", 0, "loss"), math.nan, r"best\[0\]\.loss must be a number in \[0, inf\]"),
    (("best", 0, "values", 0), 0.9, r"best\[0\]\.values \(policy\.speed\) must be a number in \[0\.05, 0\.5\]"),
    (("best", 0, "generation"), 2, r"best\[0\]\.generation must be a whole number from 0 below 2"),
    (("best", 0, "stats", 0, "ci"), [1.0], r"best\[0\]\.stats\[0\]\.ci must be a list of 2"),
    (("best", 0, "stats", 0, "se"), None, r"best\[0\]\.stats\[0\]\.se must be a number"),
    (("best", 0, "stats", 0, "n"), 6.0, r"best\[0\]\.stats\[0\]\.n must be a whole number"),
    (("best", 0, "stats", 0, "loss"), 1.0, r"best\[0\]\.stats\[0\] must be a mapping of exactly value, se, n, ci"),
])
def test_a_state_of_another_shape_is_refused_in_one_line_naming_the_field(tmp_path, path, value, named):
    config = one_block()
    blocks, state, _ = recorded_fit(config, 2)
    progress = Progress(tmp_path, "calibrate", {"a": 1})
    progress.start()
    progress.save_state("generations", change(state, path, value))
    with pytest.raises(ValueError, match=named) as err:
        progress.load_state("generations", lambda data: C.read_generations(data, blocks, config))
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"--out: {tmp_path / 'progress' / 'generations.json'} is "
                                                      f"damaged (")
    assert message.endswith(f"; remove {tmp_path / 'progress'} to start again")


def test_state_round_trips_as_data_and_a_pickle_is_refused_unread(tmp_path):
    progress = Progress(tmp_path, "calibrate", {"a": 1})
    assert progress.load_state("generations", lambda data: data) is None  # no progress yet
    progress.start()
    kept = progress.save_state("generations", {"ci": (1.0, 2.0), "loss": math.nan, "best": math.inf})
    assert kept["ci"] == [1.0, 2.0] and math.isnan(kept["loss"])  # what a resume will read back
    assert (tmp_path / "progress" / "generations.json").is_file()
    assert progress.load_state("generations", lambda data: data)["best"] == math.inf
    (tmp_path / "progress" / "generations.pkl").write_bytes(b"\x80\x04N.")  # a pickle of None
    with pytest.raises(ValueError, match=r"generations\.pkl is damaged \(a pickle, which is never read"):
        progress.load_state("generations", lambda data: data)


JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
                    max_leaves=20)


def item_at(value, path: tuple):
    for key in path:
        value = value[key]
    return value


def paths_into(value, prefix=()):
    """Every path (keys and indices) to an item inside ``value``."""
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        yield prefix + (key,)
        yield from paths_into(item, prefix + (key,))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_the_state_loader_returns_a_fit_state_or_refuses_in_one_line(tmp_path, data):
    """Fed any JSON value -- a whole value, or a kept state with one item replaced, one item
    dropped or one number changed -- the loader calibrate resumes with either returns a state its fit goes on with
    or raises the one-line ValueError; nothing else."""
    config = one_block()
    blocks, state, _ = recorded_fit(config, 2)
    how = data.draw(st.sampled_from(["whole", "replace", "drop", "renumber"]))
    if how == "whole":
        value = data.draw(JSON)
    elif how == "renumber":  # another number in place of one: often a state still, replayed or refused
        path = data.draw(st.sampled_from([p for p in paths_into(state) if isinstance(item_at(state, p), (int, float))]))
        value = change(state, path, data.draw(st.floats() | st.integers() | st.integers(10 ** 308, 10 ** 310)))
    else:
        path = data.draw(st.sampled_from(list(paths_into(state))))
        value = change(state, path, data.draw(JSON))
        if how == "drop":
            del item_at(value, path[:-1])[path[-1]]
    progress = Progress(tmp_path, "calibrate", {"a": 1})
    progress.start()
    progress.save_state("generations", value)
    try:
        kept = progress.load_state("generations", lambda d: C.replayed(C.read_generations(d, blocks, config),
                                                                       C.fresh_strategies(blocks, config.study,
                                                                                          config)))
    except ValueError as err:
        assert "\n" not in str(err) and str(err).startswith("--out: ") and "is damaged (" in str(err)
        return
    # a state calibrate goes on with: its loop's arithmetic and the record's fields work on it
    assert len(kept["curve"]) == len(kept["generations"])
    episodes = kept["curve"][-1]["episodes"] + 1
    for b, block in zip(kept["best"], blocks):
        assert b["loss"] < math.inf or b == {"loss": math.inf}
        if "values" in b:
            fitted = {p.name: v for p, v in zip(block.params, b["values"])}
            assert all(p.low <= fitted[p.name] <= p.high for p in block.params)
            assert all(len(list(s["ci"])) == 2 and s["n"] >= 0 for s in b["stats"])
    assert episodes >= 1
