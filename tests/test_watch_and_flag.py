"""The watch-and-flag pilot: a person watches the policy alone and holds a key while they would step in;
the traces record the flag beside what the operator judges, and a fit turns them into the releasing
operator's onset and release thresholds."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx import pilot

from saps_mjx.traces import pilot_traces
from saps_mjx.traces import watch_traces as W
from saps_mjx.experiments import get_study
from saps_mjx.operators import operator_params

STUDY = get_study("libero-distance")
TOKEN = "a-test-token"  # the session token the page tests use
DT = 0.05


# ------------------------------------------------------------------------ synthetic people

def synthetic_watch(seed: int, steps: int = 600) -> dict:
    """A watch trace's columns without physics: the gripper moves with the executed action; the
    subgoal (the object) is fixed per episode, and the robot alternates between heading for it at
    0.08-0.15 m/s and heading off in a direction 60-180 degrees away, for 0.5-3 s at a time."""
    rng = np.random.default_rng(seed)
    subgoal = np.array([0.45, 0.0, 0.12]) + rng.uniform(-0.15, 0.15, 3) * [1, 1, 0.3]
    tcp = np.array([0.40, 0.0, 0.30])
    rows = {k: [] for k in ("tcp", "subgoal", "objects", "grip", "action", "policy_action", "done", "flag")}
    right, left = True, 0
    for _ in range(steps):
        if left <= 0:
            right, left = not right, int(rng.integers(10, 60))
        to = subgoal - tcp
        gap = np.linalg.norm(to)
        if gap < 0.03:  # it got there: a new subgoal
            subgoal = np.array([0.45, 0.0, 0.12]) + rng.uniform(-0.15, 0.15, 3) * [1, 1, 0.3]
            to, gap = subgoal - tcp, np.linalg.norm(subgoal - tcp)
        u = to / gap
        if right:
            v = u * rng.uniform(0.08, 0.15)
        else:  # a direction 60-180 degrees off the subgoal's
            w = rng.normal(size=3)
            w -= w.dot(u) * u
            w /= np.linalg.norm(w)
            angle = rng.uniform(np.pi / 3, np.pi)
            v = (np.cos(angle) * u + np.sin(angle) * w) * rng.uniform(0.08, 0.15)
        action = np.concatenate([v, np.zeros(3), [0.0]]).astype(np.float32)
        for k, x in (("tcp", tcp), ("subgoal", subgoal), ("objects", subgoal - [0, 0, 0.1]), ("grip", 0.0),
                     ("action", action), ("policy_action", action), ("done", False), ("flag", False)):
            rows[k].append(np.asarray(x, np.float32))
        tcp = tcp + v * DT
        left -= 1
    return {k: np.stack(v) for k, v in rows.items()}


def flag_as(columns: dict, params, on_threshold, release_speed, jitter=0.0, seed=0) -> np.ndarray:
    """The flag a person with these thresholds holds (a threshold crosser one reaction delay late): down
    when the operator's evidence first exceeds ``on_threshold``, up when the gripper first closes on the
    subgoal faster than ``release_speed`` or is in the hand-off region; each event's thresholds jittered
    by ``jitter`` times their scale (the person is not a machine)."""
    rng = np.random.default_rng(seed)
    s = W.watch_series(columns, params, DT)
    delay, region = int(params.delay_steps), float(params.release_region_m)
    flag, held = np.zeros(len(s["evidence"]), bool), False
    on, off = on_threshold, release_speed
    for t in range(len(flag) - delay):
        if not held and s["evidence"][t] > on:
            held, off = True, release_speed * (1 + jitter * rng.normal())
        elif held and (s["closing"][t] > off or s["gap"][t] <= region + s["tolerance"][t]):
            held, on = False, on_threshold * (1 + jitter * rng.normal())
        flag[t + delay] = held
    return flag


@pytest.fixture(scope="module")
def human():
    return operator_params("human")


@pytest.fixture(scope="module")
def traces():
    return [synthetic_watch(seed) for seed in range(8)]


@pytest.mark.parametrize("on_threshold, release_speed", [(0.45, 0.03), (0.7, 0.08)])
def test_thresholds_fitted_from_synthetic_watch_traces_are_recovered(human, traces, on_threshold, release_speed):
    episodes = [{**c, "flag": flag_as(c, human, on_threshold, release_speed)} for c in traces]
    fit = W.fit_watch_thresholds(episodes, human, DT)
    assert fit["on_threshold"]["n"] >= 30 and fit["release_speed"]["n"] >= 20
    assert fit["on_threshold"]["value"] == pytest.approx(on_threshold, abs=0.02)
    assert fit["release_speed"]["value"] == pytest.approx(release_speed, abs=0.005)
    # a fixed threshold lies in every event's bracket
    assert fit["on_threshold"]["low"] <= on_threshold < fit["on_threshold"]["high"]
    assert fit["release_speed"]["low"] <= release_speed < fit["release_speed"]["high"]


def test_a_person_whose_thresholds_vary_is_recovered_within_their_spread(human, traces):
    episodes = [{**c, "flag": flag_as(c, human, 0.55, 0.05, jitter=0.1, seed=i)} for i, c in enumerate(traces)]
    fit = W.fit_watch_thresholds(episodes, human, DT)
    assert fit["on_threshold"]["value"] == pytest.approx(0.55, abs=0.05)
    assert fit["release_speed"]["value"] == pytest.approx(0.05, abs=0.01)
    assert fit["on_threshold"]["low"] > fit["on_threshold"]["high"]  # no single threshold explains them all


def test_the_fit_reads_the_reaction_delay_it_is_given(human, traces):
    """A fit that assumes no reaction delay attributes each flag to later, higher evidence."""
    episodes = [{**c, "flag": flag_as(c, human, 0.5, 0.04)} for c in traces]
    right = W.fit_watch_thresholds(episodes, human, DT)["on_threshold"]["value"]
    wrong = W.fit_watch_thresholds(episodes, operator_params("human", delay_steps=0), DT)["on_threshold"]["value"]
    assert right == pytest.approx(0.5, abs=0.02) and wrong > right + 0.05


def test_flag_changes_and_unattributed_events():
    onsets, releases = W.flag_changes([True, True, False, False, True, False, True])
    assert onsets.tolist() == [0, 4, 6] and releases.tolist() == [2, 5]
    columns = synthetic_watch(0, steps=40)
    columns["flag"] = np.zeros(40, bool)
    columns["flag"][:8] = True  # held from the start: no evidence before it to attribute it to
    samples = W.flag_samples(columns, operator_params("human"), DT)
    assert samples["onsets"] == [] and samples["unattributed"] == 2  # the onset and its release at step 8


# ------------------------------------------------------------------------ the operator's own quantity

def test_the_trace_evidence_is_the_operator_s_own(human):
    """The evidence the fit reads off a trace is the one the composable operator computes while it
    watches without pushing (human blocks, true perception so that its subgoal is the trace's)."""
    from saps_mjx.operators.composable import HUMAN_CHOICES, ComposableOperator, canonical
    from saps_mjx.scenes import get_scene
    from saps_mjx.scenes.base import Obs
    from tests.test_release import BELIEF, BOX, START

    scene = get_scene("pick")
    op = ComposableOperator(scene, {**HUMAN_CHOICES, "perception": "true"}, lag=False)
    watcher = pilot.WatchOperator(scene)
    params = canonical(operator_params("composable", **{**HUMAN_CHOICES, "perception": "true"}, interface="gamepad",
                                       on_threshold=1.0, off_threshold=1.0, delay_steps=5))
    variant = jax.tree.map(jnp.asarray, scene.variants[0].params)
    box, belief = jnp.asarray(BOX), jnp.asarray(BELIEF)

    def obs_of(tcp):
        return Obs(tcp_pos=tcp, tcp_quat=jnp.asarray(scene.down_quat, jnp.float32), fingers=jnp.full(2, 0.04),
                   objects=box[None], object_vels=jnp.zeros((1, 3)), joints=jnp.zeros(0), finite=jnp.bool_(True))

    # the policy alone (the operator never steps in: on_threshold 1), heading for its belief
    state = op.init(params, jax.random.PRNGKey(0), obs_of(jnp.asarray(START)))
    tcp, last, rows, evidence = jnp.asarray(START, jnp.float32), jnp.zeros(7), [], []
    act, watch = jax.jit(op.act), jax.jit(watcher.act)
    wstate = watcher.init(None, None, obs_of(tcp), variant)
    for t in range(120):
        obs = obs_of(tcp)
        target = belief + jnp.asarray([0.0, 0.0, 0.1]) if t < 60 else box + jnp.asarray([0.0, 0.0, 0.1])
        a_p = jnp.concatenate([jnp.clip(5.0 * (target - tcp), -0.1, 0.1), jnp.zeros(4)])
        state, a_h = act(params, state, obs, a_p, jax.random.PRNGKey(t), variant, 0, last)
        wstate, _ = watch(None, wstate, obs, a_p, None, variant, 0, last)
        assert not np.abs(np.asarray(a_h)).any()
        rows.append({"tcp": wstate.tcp, "subgoal": wstate.subgoal, "objects": wstate.objects, "grip": wstate.grip,
                     "action": a_p, "policy_action": a_p, "done": False})
        evidence.append(float(state.trigger.evidence))
        tcp, last = tcp + a_p[:3] * DT, a_p
    columns = {k: np.stack([np.asarray(r[k]) for r in rows]) for k in rows[0]}
    series = W.watch_series(columns, params, DT)
    np.testing.assert_allclose(series["evidence"], evidence, atol=1e-5)
    assert max(evidence) > 0.5 and evidence[-1] < 0.1  # it saw trouble, then none once the policy headed right


# ------------------------------------------------------------------------ the pilot, headless

def test_a_watch_episode_never_lets_the_person_drive():
    with pytest.raises(ValueError, match=r"^method: a watch-and-flag episode shows the policy alone; 'cosine' is"):
        pilot.PilotEpisode(STUDY, "cosine", "nominal", 0, watch=True)
    with pilot.PilotEpisode(STUDY, "policy", "nominal", 0, watch=True) as episode:
        with pytest.raises(ValueError, match=r"^flag: a watch-and-flag episode takes a flag"):
            episode.step(np.zeros(7))
        s = episode.step(pilot.keys_to_command({"KeyW"}), flag=True)  # a command, if any, is ignored
    assert s.alpha == 1.0 and not s.active and np.array_equal(s.action, s.policy_action) and s.flag


def test_the_watch_page_records_the_flag_and_fits_the_thresholds(tmp_path, capsys):
    import asyncio

    from aiohttp.test_utils import TestClient, TestServer

    from tests.test_pilot import pilot_command

    plan = pilot.session_plan(["policy"], ["d0.29_dx-0.08_dy-0.28"], 1, 0, 0, "policy")
    new = lambda e: pilot.PilotEpisode(STUDY, e.method, e.variant, e.episode, watch=True)

    async def drive():
        app = pilot.make_app(new, plan, tmp_path, token=TOKEN, width=32, height=24, realtime=False)
        async with TestClient(TestServer(app)) as client:
            ws = await client.ws_connect(f"/ws?token={TOKEN}")
            statuses, said, end = [], [], {}
            while end.get("type") != "end":  # every step's status until the episode's end
                msg = await ws.receive()
                if msg.type.name != "TEXT":
                    continue
                s = json.loads(msg.data)
                if s["type"] == "ready":  # the start screen: the person presses Start
                    await ws.send_json({"start": True})
                if s["type"] != "step" and s["type"] != "end":
                    continue
                if s["type"] == "end":
                    end = s
                    continue
                statuses.append(s)
                for at, message in ((20, {"held": ["Space"]}),  # "I would step in now"
                                    (70, {"held": [], "pad": {"axes": [], "buttons": [0.0]}}), (110, {"stop": True})):
                    if len(statuses) >= at and len(said) == [20, 70, 110].index(at):
                        await ws.send_json(message)
                        said.append(at)
            await ws.close()
            return statuses, end

    statuses, end = asyncio.run(drive())
    assert all(s["watch"] for s in statuses) and end["watch"] and end["outcome"] == "stopped"
    manifest, entry, columns = pilot.read_trace(tmp_path / end["trace"])
    assert manifest["mode"] == entry["mode"] == "watch" and entry["method"] == "policy"
    assert "intervention_rate" not in entry and "success" not in entry and "policy_success" in entry
    flags = pq_column(tmp_path / end["trace"], "flag")
    assert flags.tolist() == [s["flag"] for s in statuses]  # what the page showed is what was recorded
    onsets, releases = W.flag_changes(flags)
    assert len(onsets) == 1 and len(releases) == 1 and 20 <= onsets[0] < releases[0] and entry["flag_onsets"] == 1
    assert not columns["command"].any() and not columns["active"].any() and (columns["alpha"] == 1).all()
    assert np.array_equal(columns["action"], columns["policy_action"])  # the robot was the policy's alone
    assert pilot.replay(tmp_path / end["trace"]).matched
    assert pilot_traces.summarize(tmp_path) == []  # no shared-autonomy outcome

    fit = pilot_traces.watch_thresholds(tmp_path)
    assert fit["episodes"] == 1 and fit["on_threshold"]["n"] + fit["unattributed"] >= 1
    assert fit["operator"] == "human" and fit["scene"] == "pick"
    command, args = pilot_command(["--summary", str(tmp_path)])
    assert command.run(args, []) == 0
    out = capsys.readouterr().out
    assert out.startswith("watch and flag: 1 episodes of pick (d0.29_dx-0.08_dy-0.28), operator human")
    written = json.loads((tmp_path / "watch_thresholds.json").read_text())
    assert written["on_threshold"] == json.loads(json.dumps(fit["on_threshold"]))


def pq_column(path, name):
    import pyarrow.parquet as pq

    return pq.read_table(path, columns=[name]).column(name).to_numpy()


def test_the_watch_session_is_planned_on_the_policy_alone(tmp_path):
    from saps_mjx.cli.common import CLIError
    from tests.test_pilot import pilot_command

    command, args = pilot_command(["--watch", "--variants", "nominal,d0.29_dx-0.08_dy-0.28", "--repeats", "2",
                                   "--out", str(tmp_path / "w")])
    study, plan, out = command.pilot_set_up(args)
    record = json.loads((out / "session.json").read_text())
    assert record["mode"] == "watch" and {e.method for e in plan} == {"policy"} and len(plan) == 4
    with pytest.raises(CLIError, match=r"^--watch: a watch session shows the policy alone; drop --method$"):
        command.pilot_set_up(pilot_command(["--watch", "--method", "cosine", "--out", str(tmp_path / "x")])[1])
    with pytest.raises(CLIError, match=r"^--out: .* holds another session \(its mode differs\)"):
        command.pilot_set_up(pilot_command(["--methods", "policy", "--variants", "nominal,d0.29_dx-0.08_dy-0.28",
                                            "--repeats", "2", "--out", str(tmp_path / "w")])[1])
    with pytest.raises(CLIError, match=r"^--summary: the traces name their methods; drop --watch$"):
        command.run(pilot_command(["--summary", str(out), "--watch"])[1], [])
