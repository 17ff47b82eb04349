"""The browser pilot: held keys -> a capped command, a person's command drives the study's controller,
every step is recorded, and a trace replays bit for bit."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from saps_mjx import pilot
from saps_mjx.experiments import get_study
from saps_mjx.sim.study import MethodSpec, Study

STUDY = get_study("libero-distance")
TOKEN = "a-test-token"  # the session token the page tests use


def test_held_keys_map_to_the_paper_speed_capped_command():
    assert pilot.speed_cap() == pytest.approx(0.2)  # the paper's teleoperation cap
    np.testing.assert_array_equal(pilot.keys_to_command({"KeyW"}), np.float32([0.2, 0, 0, 0, 0, 0, 0]))
    np.testing.assert_array_equal(pilot.keys_to_command(["KeyD", "KeyE"])[:3] / np.float32(0.2 / 2**0.5),
                                  np.float32([0, -1, -1]))
    both = pilot.keys_to_command({"KeyW", "KeyA", "KeyQ"})
    assert np.linalg.norm(both[:3]) == pytest.approx(0.2, rel=1e-6)  # three axes are no faster than one
    assert not pilot.keys_to_command({"KeyW", "KeyS"}).any()  # opposite keys cancel
    assert pilot.keys_to_command({"Space", "ShiftLeft"}).tolist() == [0, 0, 0, 0, 0, 0, 1]  # unknown ignored
    assert pilot.keys_to_command(set()).dtype == np.float32 and not pilot.keys_to_command(set()).any()


def test_the_gamepad_maps_through_a_dead_zone_to_the_same_speed_cap():
    from operators.composable import ComposableParams

    assert pilot.DEAD_ZONE == ComposableParams().dead_zone  # the synthetic gamepad user's dead zone
    np.testing.assert_array_equal(pilot.gamepad_to_command([0.0, -1.0], []), np.float32([0.2, 0, 0, 0, 0, 0, 0]))
    assert not pilot.gamepad_to_command([0.09, 0.1, 0.0, -0.1], [0.0]).any()  # within the dead zone: nothing
    half = pilot.gamepad_to_command([0.55, 0.0], [])  # halfway out of the dead zone: half speed to the right
    np.testing.assert_allclose(half[:3], [0.0, -0.1, 0.0], atol=1e-7)
    np.testing.assert_allclose(pilot.gamepad_to_command([0, 0, 0, -1.0], [])[:3], [0, 0, 0.2])  # right stick up
    np.testing.assert_allclose(pilot.gamepad_to_command([], [0, 0, 0, 0, 0, 0, 1.0, 0])[:3], [0, 0, -0.2])  # LT down
    diagonal = pilot.gamepad_to_command([1.0, -1.0, 0.0, -1.0], [1.0])
    assert np.linalg.norm(diagonal[:3]) == pytest.approx(0.2, rel=1e-6) and diagonal[6] == 1.0  # capped; A grips
    assert pilot.gamepad_to_command([], [0.4])[6] == 0.0  # a button less than half pressed is not held
    keys, pad = pilot.keys_to_command({"KeyW"}), pilot.gamepad_to_command([1.0, 0.0], [])
    both = pilot.combined_command(keys, pad)
    assert np.linalg.norm(both[:3]) == pytest.approx(0.2, rel=1e-6) and both[0] > 0 and both[1] < 0
    with pytest.raises(pilot.BadMessage, match=r"^pad.axes.1: Input should be a finite number, got nan$"):
        pilot.page_message('{"pad": {"axes": [2.0, NaN], "buttons": []}}')
    assert pilot.pad_of(pilot.PadState(axes=[2.0, -3.0], buttons=[1.5])) == ((1.0, -1.0), (1.0,))  # clipped
    assert pilot.pad_of(None) == ((), ())


def williams_properties(square):
    """(each row a permutation, columns of each block of n rows Latin, ordered adjacent-pair counts)."""
    from collections import Counter

    n = len(square[0])
    rows_ok = all(sorted(r) == list(range(n)) for r in square)
    latin = all(sorted(square[b + i][c] for i in range(n)) == list(range(n))
                for b in range(0, len(square), n) for c in range(n))
    pairs = Counter((r[i], r[i + 1]) for r in square for i in range(n - 1))
    return rows_ok, latin, pairs


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_the_balanced_latin_square_balances_position_and_carryover(n):
    square = pilot.balanced_latin_square(n)
    rows_ok, latin, pairs = williams_properties(square)
    assert len(square) == (2 * n if n % 2 and n > 1 else n) and rows_ok and latin
    if n > 1:  # every ordered pair of distinct methods follows one another equally often
        assert set(pairs) == {(a, b) for a in range(n) for b in range(n) if a != b}
        assert len(set(pairs.values())) == 1


def test_a_session_plan_is_counterbalanced_complete_and_seeded():
    from collections import Counter

    methods, variants = ["teleop", "takeover", "blending", "cosine"], ["v1", "v2", "v3"]
    plan = pilot.session_plan(methods, variants, 4, 2, 11, "teleop")
    practice, measured = plan[:2], plan[2:]
    assert [e.index for e in plan] == list(range(len(plan)))
    assert all(e.practice and e.method == "teleop" and e.variant == "v1" and e.round == -1 for e in practice)
    assert not any(e.practice for e in measured)
    assert {e.episode for e in practice} == {4, 5}  # past the measured episodes 0..3
    cells = Counter((e.method, e.variant) for e in measured)
    assert set(cells) == {(m, v) for m in methods for v in variants} and set(cells.values()) == {4}
    assert Counter((e.method, e.variant, e.episode) for e in measured).most_common(1)[0][1] == 1
    orders = [list(dict.fromkeys(e.method for e in measured if e.round == r)) for r in range(4)]
    for position in range(4):  # each method once in each position over the 4 rounds
        assert sorted(order[position] for order in orders) == sorted(methods)
    for r in range(4):  # a method's variants run together, in a shuffled order
        block = [e for e in measured if e.round == r]
        assert all({e.variant for e in block[i:i + 3]} == set(variants) for i in range(0, 12, 3))
    assert pilot.session_plan(methods, variants, 4, 2, 11, "teleop") == plan
    assert any(pilot.session_plan(methods, variants, 4, 2, s, "teleop") != plan for s in range(12, 16))
    one = pilot.session_plan(["cosine"], ["v1"], 2, 0, 0, "teleop", first_episode=3)
    assert [(e.method, e.variant, e.episode) for e in one] == [("cosine", "v1", 3), ("cosine", "v1", 4)]
    with pytest.raises(ValueError, match=r"^repeats: must be an integer >= 1, got 0$"):
        pilot.session_plan(methods, variants, 0, 0, 0, "teleop")
    with pytest.raises(ValueError, match=r"^methods: need at least one, each once, got cosine, cosine$"):
        pilot.session_plan(["cosine", "cosine"], variants, 1, 0, 0, "teleop")
    assert pilot.practice_method_of(["cosine", "teleop"]) == "teleop" and pilot.practice_method_of(["cosine"]) == "cosine"


def test_the_session_resumes_at_the_first_entry_without_a_finished_trace(teleop_run, tmp_path):
    episode = teleop_run[0]
    plan = pilot.session_plan(["teleop"], ["nominal"], 3, 0, 0, "teleop")
    assert pilot.next_entry(plan, tmp_path) == plan[0]
    pilot.write_episode(tmp_path, episode, entry=plan[0], outcome="ended")
    assert pilot.next_entry(plan, tmp_path) == plan[1]
    pilot.write_episode(tmp_path, episode, entry=pilot.PlanEntry(1, "teleop", "nominal", 0, False, 1),
                        outcome="interrupted")  # the page went away mid-episode: it is driven again
    assert pilot.next_entry(plan, tmp_path) == plan[1]


def test_the_keys_follow_the_camera():
    from saps_mjx.scenes import get_scene

    view = pilot.view_key_map(get_scene("pick").model)  # agentview looks along -x, +y on its right
    np.testing.assert_allclose(view.forward, (-1, 0, 0), atol=1e-12)
    np.testing.assert_allclose(view.right, (0, 1, 0), atol=1e-12)
    np.testing.assert_allclose(pilot.keys_to_command({"KeyW", "KeyA"}, view)[:3],
                               np.float32([-1, -1, 0]) * np.float32(0.2 / 2**0.5), rtol=1e-6)


def test_an_idle_pilot_under_policy_is_the_batched_run_of_that_episode():
    """The same programs, slots and keys as a batched run: with the human ignored, the physics of a
    pilot episode is the study's episode bit for bit."""
    from saps_mjx.traces import render

    study = Study(name="pilot-check", scene="pick", methods=(MethodSpec("policy"),), episodes=2)  # a light operator
    _, trace = render.record(study, "nominal", 1)
    with pilot.PilotEpisode(study, "policy", "nominal", 1) as episode:
        steps = [episode.step(pilot.keys_to_command({"KeyW"})) for _ in range(10)]  # ignored under policy
    assert not any(s.active for s in steps) and all(s.alpha == 1.0 for s in steps)
    for t, s in enumerate(steps):
        assert np.array_equal(s.action, trace[t]["action"][0])
        assert np.array_equal(s.physics, trace[t + 1]["physics"][0])  # the trace holds what each step acted on


@pytest.fixture(scope="module")
def teleop_run():
    """A short teleop episode pushing along +y, with the keys that produced each step."""
    with pilot.PilotEpisode(STUDY, "teleop", "nominal", 0) as episode:
        start = episode.tcp_pos
        held = [["KeyA"]] * 12 + [["KeyA", "Space"]] * 4
        events = [[{"code": "KeyA", "down": True, "time_s": 0.0}]] + [[]] * 11 + \
                 [[{"code": "Space", "down": True, "time_s": 0.6}]] + [[]] * 3
        for keys in held:
            episode.step(pilot.keys_to_command(keys))
        yield episode, start, episode.tcp_pos, held, events


def test_a_command_steers_the_end_effector_under_teleop(teleop_run):
    episode, start, end, _, _ = teleop_run
    moved = end - start
    assert moved[1] > 0.02 and abs(moved[0]) < 0.3 * moved[1] and abs(moved[2]) < 0.3 * moved[1]
    s = episode.steps[0]
    assert s.alpha == 0.0 and s.active and np.array_equal(s.action, s.command)  # teleop: the human alone
    assert episode.steps[-1].action[6] == 1.0  # Space closes the gripper
    assert [s.step for s in episode.steps] == list(range(16)) and not episode.finished
    assert episode.steps[1].time_s == pytest.approx(episode.scene.ctrl_dt)


def test_alpha_is_one_while_the_human_is_idle():
    with pilot.PilotEpisode(STUDY, "cosine", "nominal", 0) as episode:
        idle = [episode.step(np.zeros(7)) for _ in range(3)]
        push = episode.step(pilot.keys_to_command({"KeyS"}))
    assert all(s.alpha == 1.0 and not s.active for s in idle)
    assert all(np.array_equal(s.action, s.policy_action) for s in idle)  # the policy alone is executed
    assert push.active and 0.0 < push.alpha < 1.0
    assert not np.array_equal(push.action, push.policy_action)


def test_a_trace_round_trips_and_replays_bit_for_bit(teleop_run, tmp_path):
    episode, _, _, held, events = teleop_run
    path = pilot.write_episode(tmp_path, episode, held, events)
    assert path.name == "episode-0000.parquet"
    manifest, entry, columns = pilot.read_trace(path)
    assert (manifest["scene"], manifest["study"], entry["method"], entry["variant"]) == \
        ("pick", "libero-distance", "teleop", "nominal")
    assert manifest["format"] == "saps-mjx pilot trace 2" and manifest["config"] == pilot.json_ready(STUDY.to_dict())
    assert manifest["versions"]["mujoco"] and entry["steps"] == 16 and entry["episode"] == 0
    assert (entry["outcome"], entry["practice"], entry["entry"]) == ("ended", False, 0)
    assert columns["gamepad_axes"] == [[]] * 16 and columns["gamepad_buttons"] == [[]] * 16
    assert json.loads((tmp_path / "manifest.json").read_text())["episodes"][0]["file"] == path.name
    assert columns["held_keys"][12] == ["KeyA", "Space"] and columns["key_events"][12][0]["code"] == "Space"
    assert np.array_equal(columns["physics"], np.stack([s.physics for s in episode.steps]))
    assert np.array_equal(columns["action"], np.stack([s.action for s in episode.steps]))
    assert columns["alpha"].tolist() == [0.0] * 16 and columns["active"].all()

    assert pilot.replay(path) == pilot.ReplayResult(True, 16, None, "")

    # a trace whose recorded physics was altered at step 5 no longer matches there
    table = pq.read_table(path)
    physics = table.column("physics").to_pylist()
    physics[5][0] += 1e-12
    i = table.schema.get_field_index("physics")
    pq.write_table(table.set_column(i, "physics", [physics]), path)
    assert pilot.replay(path) == pilot.ReplayResult(False, 6, 5, "physics")


def test_a_folder_of_another_session_or_cell_is_refused(teleop_run, tmp_path):
    episode = teleop_run[0]
    pilot.write_episode(tmp_path, episode)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    # a session folder holds several cells: another method's episode goes in beside it
    other = pilot.PlanEntry(1, "cosine", "nominal", 0, False, 0)
    assert pilot.write_episode(tmp_path, episode, entry=pilot.PlanEntry(1, "teleop", "nominal", 0, False, 0)).name \
        == "episode-0001.parquet"
    # ... but an entry is not rewritten as another cell
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    manifest["episodes"][1]["method"] = other.method
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"^--out: .*episode-0001.parquet is episode 0 of cosine on nominal; choose"):
        pilot.write_episode(tmp_path, episode, entry=pilot.PlanEntry(1, "teleop", "nominal", 0, False, 0))
    manifest["seed"] = 7
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"^--out: .* holds traces of another seed \(7\); choose another folder$"):
        pilot.write_episode(tmp_path, episode)


def test_a_trace_of_format_1_is_refused_in_one_line(teleop_run, tmp_path):
    path = pilot.write_episode(tmp_path, teleop_run[0])
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    manifest["format"] = "saps-mjx pilot trace 1"
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"^--replay: .* is a pilot trace of format 1 .*reads 'saps-mjx pilot trace 2'") \
            as err:
        pilot.replay(path)
    assert "\n" not in str(err.value)


def test_bad_driver_input_is_a_one_line_error():
    with pytest.raises(ValueError, match=r"^method: unknown method 'nope' .* choose from policy, teleop"):
        pilot.pilot_study(STUDY, "nope", "nominal", 0)
    with pytest.raises(ValueError, match=r"^variant: scene 'pick' has no variant 'far'"):
        pilot.pilot_study(STUDY, "teleop", "far", 0)


def pilot_command(argv):
    """``saps-mjx pilot ARGS`` parsed as the command line does (the command registered beside the others)."""
    from saps_mjx.cli import pilot as command
    from saps_mjx.cli.common import Parser

    parser = Parser(prog="saps-mjx")
    command.add_parser(parser.add_subparsers(dest="command", parser_class=Parser))
    return command, parser.parse_args(["pilot", *argv])


@pytest.mark.parametrize("argv, message", [
    (["--variant", "nominal"], r"^--methods: required \(or --method\); study 'libero-distance' has policy, teleop"),
    (["--methods", "cosine,nope"], r"^--methods: unknown method 'nope' .* choose from policy, teleop"),
    (["--methods", "cosine", "--method", "cosine"], r"^--method/--methods: give one of them$"),
    (["--methods", "cosine,cosine"], r"^--methods: each at most once, got cosine, cosine$"),
    (["--methods", "cosine", "--variants", "nominal,far"], r"^--variants: scene 'pick' has no variant 'far'"),
    (["--summary", "x", "--method", "cosine"], r"^--summary: the traces name their methods; drop --method, --out$"),
    (["--method", "cosin"], r"^--method: unknown method 'cosin' .* choose from policy, teleop"),
    (["--method", "cosine", "--variant", "far"], r"^--variant: scene 'pick' has no variant 'far'; choose from nominal"),
    (["--method", "cosine", "--camera", "top"], r"^--camera: unknown camera 'top'; scene 'pick' has agentview"),
    (["--method", "cosine", "--width", "1280"], r"^--width/--height: at most 640x480"),
    (["--replay", "x.parquet", "--method", "cosine"], r"^--replay: .* drop --method"),
    (["--replay", "missing.parquet"], r"^--replay: no such trace file 'missing.parquet'"),
])
def test_a_bad_option_is_a_one_line_error_before_any_work(argv, message, tmp_path):
    from saps_mjx.cli.common import CLIError

    command, args = pilot_command([*argv, "--out", str(tmp_path / "out")] if "--replay" not in argv else argv)
    with pytest.raises(CLIError, match=message) as err:
        command.run(args, argv)
    assert "\n" not in str(err.value) and not (tmp_path / "out").exists()


def test_an_empty_name_in_a_list_is_refused_while_parsing():
    from saps_mjx.cli.common import CLIError

    with pytest.raises(CLIError, match=r"--methods: a comma-separated list of names, got 'cosine,'$"):
        pilot_command(["--methods", "cosine,"])


def test_a_session_folder_keeps_its_plan_and_refuses_another(tmp_path):
    from saps_mjx.cli.common import CLIError

    argv = ["--methods", "teleop,cosine,takeover", "--repeats", "2", "--practice", "1", "--out", str(tmp_path / "s")]
    command, args = pilot_command(argv)
    study, plan, out = command.pilot_set_up(args)
    record = json.loads((out / "session.json").read_text())
    assert record["format"] == "saps-mjx-pilot-session/1" and record["practice_method"] == "teleop"
    assert len(plan) == 1 + 3 * 2 and plan[0].practice and [pilot.PlanEntry(**e) for e in record["plan"]] == list(plan)
    assert command.pilot_set_up(pilot_command(argv)[1])[1] == plan  # the same command resumes the same plan
    with pytest.raises(CLIError, match=r"^--out: .* holds another session \(its repeats differs\); rerun with its"):
        command.pilot_set_up(pilot_command([*argv[:3], "3", *argv[4:]])[1])
    assert json.loads((out / "session.json").read_text()) == record  # left as it was
    with pytest.raises(CLIError, match=r"^--out: .* holds another session \(its config differs\)"):
        command.pilot_set_up(pilot_command([*argv, "--seed", "9", "--session-seed", "0"])[1])


def test_a_bad_or_busy_port_is_refused(tmp_path):
    import socket

    from saps_mjx.cli.common import CLIError

    with pytest.raises(CLIError, match=r"--port"):
        pilot_command(["--method", "cosine", "--port", "70000"])
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]
        command, args = pilot_command(["--method", "cosine", "--port", str(port), "--out", str(tmp_path / "out")])
        with pytest.raises(CLIError, match=rf"^--port: cannot serve on 127.0.0.1:{port} \(.*\); choose another port$"):
            command.run(args, [])
    assert not (tmp_path / "out").exists()


def test_the_replay_command_says_it_matched(teleop_run, tmp_path, capsys):
    episode, _, _, held, events = teleop_run
    path = pilot.write_episode(tmp_path, episode, held, events)
    command, args = pilot_command(["--replay", str(path)])
    assert command.run(args, []) == 0
    assert capsys.readouterr().out.strip() == f"{path}: replay matched bit for bit (16 steps)"


def test_the_page_streams_frames_and_records_what_the_keys_did(tmp_path):
    import asyncio
    import dataclasses

    from aiohttp.test_utils import TestClient, TestServer

    from saps_mjx.scenes import get_scene

    async def drive():
        plan = pilot.session_plan(["takeover"], ["nominal"], 1, 0, 0, "teleop", first_episode=2)
        app = pilot.make_app(lambda e: pilot.PilotEpisode(STUDY, e.method, e.variant, e.episode), plan, tmp_path,
                             token=TOKEN, view="jpeg", width=64, height=48, realtime=False)
        async with TestClient(TestServer(app)) as client:
            page = await client.get(f"/?token={TOKEN}")
            assert page.status == 200 and "/page/pilot.js" in await page.text()
            script = await client.get("/page/pilot.js")
            assert script.status == 200 and "new WebSocket" in await script.text()
            ws = await client.ws_connect(f"/ws?token={TOKEN}")
            ready = json.loads((await ws.receive()).data)  # the start screen, before any step
            assert ready["type"] == "ready" and ready["position"] == 1 and ready["countdown_s"] == 3
            await ws.send_json({"held": ["KeyW", "Bogus"], "events": [{"code": "KeyW", "down": True}],
                                "pad": {"axes": [0.05, -0.5, 0.0, 0.0], "buttons": [1.0]}, "start": True})
            statuses, frames = [], []
            while len(frames) < 5:
                msg = await ws.receive()
                if msg.type.name == "TEXT":
                    statuses.append(json.loads(msg.data))
                else:
                    frames.append(msg.data)
            await ws.send_json({"held": [], "stop": True})
            end = {}
            while end.get("type") != "end":  # frames of the steps before the stop may still be on the way
                msg = await ws.receive()
                end = json.loads(msg.data) if msg.type.name == "TEXT" else {}
            await ws.close()
            return statuses, frames, end

    statuses, frames, end = asyncio.run(drive())
    assert all(f[:2] == b"\xff\xd8" for f in frames)  # JPEG
    first = statuses[0]
    assert (first["method"], first["episode"], first["alpha"], first["active"]) == ("takeover", 2, 0.0, True)
    assert (first["position"], first["of"], first["practice"]) == (1, 1, False)
    assert first["instruction"] and 0 < first["time_left_s"] <= 24.0
    assert end["episode"] == 2 and end["steps"] >= 5 and end["outcome"] == "stopped"
    manifest, entry, columns = pilot.read_trace(tmp_path / end["trace"])
    assert entry["steps"] == end["steps"] and columns["held_keys"][0] == ["KeyW"]  # the unknown key was dropped
    assert columns["key_events"][0][0]["code"] == "KeyW" and columns["key_events"][0][0]["down"]
    view = pilot.view_key_map(get_scene("pick").model)
    assert manifest["key_map"] == {k: list(v) for k, v in dataclasses.asdict(view).items()}
    np.testing.assert_allclose(columns["gamepad_axes"][0], [0.05, -0.5, 0, 0], rtol=1e-6)  # stored as float32
    assert columns["gamepad_buttons"][0] == [1.0]
    keys, pad = pilot.keys_to_command({"KeyW"}, view), pilot.gamepad_to_command([0.05, -0.5, 0, 0], [1.0], view)
    np.testing.assert_array_equal(columns["command"][0], pilot.combined_command(keys, pad))
    assert columns["command"][0][6] == 1.0  # A closes the gripper
    plan = pilot.session_plan(["takeover"], ["nominal"], 1, 0, 0, "teleop", first_episode=2)
    assert pilot.next_entry(plan, tmp_path) is None  # a stopped episode is done: the session is complete
    assert columns["command"][0][0] < 0  # W and the stick pushed forward are away from the camera, towards -x
    assert pilot.replay(tmp_path / end["trace"]).matched



def test_a_real_trace_summarizes_to_the_study_s_own_metrics(teleop_run, tmp_path):
    """The trace statistics agree with what the controller measured of the same episode."""
    from saps_mjx.traces import pilot_traces

    episode = teleop_run[0]
    pilot.write_episode(tmp_path, episode)
    (row,) = pilot_traces.summarize(tmp_path)
    result = episode.result()
    assert (row["method"], row["variant"], row["n"]) == ("teleop", "nominal", 1)
    assert row["intervention_rate"] == pytest.approx(result["intervention_rate"])
    assert row["completion_time_s"] == pytest.approx(result["completion_time_s"])  # not done: the time limit
    assert row["success_rate"] == float(result["success"]) == 0.0
    assert row["active_speed_mean_m_s"] == pytest.approx(0.2, rel=1e-6) and row["releases_mean"] == 0.0


def test_a_session_on_the_page_runs_practice_first_and_resumes_after_the_page_goes_away(tmp_path):
    import asyncio

    from aiohttp.test_utils import TestClient, TestServer

    plan = pilot.session_plan(["takeover", "teleop"], ["nominal"], 1, 1, 3, "teleop")
    new = lambda e: pilot.PilotEpisode(STUDY, e.method, e.variant, e.episode)

    async def first_status(ws):
        while (message := await next_text(ws))["type"] != "step":
            pass
        return message

    async def drive():
        app = pilot.make_app(new, plan, tmp_path, token=TOKEN, width=32, height=24, realtime=False)
        async with TestClient(TestServer(app)) as client:
            ws = await client.ws_connect(f"/ws?token={TOKEN}")
            practice = await first_status(ws)
            await ws.send_json({"held": ["KeyW"], "stop": True})
            while (await next_text(ws))["type"] != "end":
                pass
            await ws.send_json({"next": True})
            second = await first_status(ws)
            await ws.close()  # the page goes away mid-episode: that episode is interrupted
            for _ in range(100):  # the server writes it as it sees the socket close
                if len(json.loads((tmp_path / "manifest.json").read_text())["episodes"]) == 2:
                    break
                await asyncio.sleep(0.05)
        app = pilot.make_app(new, plan, tmp_path, token=TOKEN, width=32, height=24, realtime=False)
        async with TestClient(TestServer(app)) as client:
            ws = await client.ws_connect(f"/ws?token={TOKEN}")
            resumed = await first_status(ws)
            await ws.close()
        return practice, second, resumed

    practice, second, resumed = asyncio.run(drive())
    assert (practice["position"], practice["of"], practice["practice"], practice["method"]) == (1, 3, True, "teleop")
    assert (second["position"], second["practice"], second["method"]) == (2, False, plan[1].method)
    assert (resumed["position"], resumed["method"]) == (2, plan[1].method)  # driven again from its start
    assert resumed["step"] == 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    outcomes = {e["entry"]: e["outcome"] for e in manifest["episodes"]}
    assert outcomes[0] == "stopped" and outcomes[1] == "interrupted"
    assert pilot.next_entry(plan, tmp_path) == plan[1]


def test_a_complete_session_says_so_and_serves_nothing(teleop_run, tmp_path, capsys):
    import socket

    with socket.socket() as probe:  # a port free now, so the check before any work passes
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    argv = ["--method", "teleop", "--variant", "nominal", "--out", str(tmp_path), "--port", str(port)]
    command, args = pilot_command(argv)
    _, plan, _ = command.pilot_set_up(args)
    pilot.write_episode(tmp_path, teleop_run[0], entry=plan[0])
    command, args = pilot_command(argv)
    assert command.run(args, argv) == 0
    assert capsys.readouterr().out.strip() == f"pilot: the session in {tmp_path} is complete (1 episodes)"


async def next_text(ws, timeout=60):
    """The page's next JSON message (frames skipped); None once the server has closed the socket. A
    start screen is answered at once, as a person pressing Start (and skipped, as the scene is)."""
    while True:
        msg = await ws.receive(timeout=timeout)
        if msg.type.name == "TEXT":
            message = json.loads(msg.data)
            if message["type"] == "ready":
                await ws.send_json({"start": True})
            if message["type"] not in ("ready", "scene"):
                return message
        if msg.type.name in ("CLOSE", "CLOSED", "CLOSING"):
            return None


def test_a_bad_message_is_dropped_with_a_log_line_and_the_person_still_drives(tmp_path, caplog):
    """Each bad message is dropped on its own: the keys sent after them still act and a stop still
    stops, so the episode is the person's, not one run out by itself."""
    import asyncio

    from aiohttp.test_utils import TestClient, TestServer

    plan = pilot.session_plan(["takeover"], ["nominal"], 1, 0, 0, "teleop")
    bad = ["not json", b"\x00\x01", '{"held": []' + " " * 70000 + "}", "[" * 5000 + "]" * 5000,
           json.dumps({"events": 5}), json.dumps({"held": ["KeyW"], "stop": "yes"})]

    async def drive():
        app = pilot.make_app(lambda e: pilot.PilotEpisode(STUDY, e.method, e.variant, e.episode), plan, tmp_path,
                             token=TOKEN, width=32, height=24)
        async with TestClient(TestServer(app)) as client:
            ws = await client.ws_connect(f"/ws?token={TOKEN}")
            first = await next_text(ws)
            for message in bad:
                await (ws.send_bytes(message) if isinstance(message, bytes) else ws.send_str(message))
            await ws.send_json({"held": ["KeyW"]})
            status = first
            while status is not None and status["type"] == "step" and not status["active"]:
                status = await next_text(ws)  # until the held key takes: the person drives
            driven = status
            await ws.send_json({"held": [], "stop": True})
            while status is not None and status["type"] != "end":
                status = await next_text(ws)
            await ws.close()
            return first, driven, status

    first, driven, end = asyncio.run(drive())
    assert first["type"] == "step" and not first["active"]
    assert driven["type"] == "step" and driven["active"]  # the keys after the bad messages still act
    assert end is not None and end["outcome"] == "stopped"  # ... and so does the stop
    entry = json.loads((tmp_path / "manifest.json").read_text())["episodes"][0]
    assert entry["outcome"] == "stopped" and not entry["ended"]
    dropped = [r.getMessage() for r in caplog.records if r.name == "saps_mjx.pilot"]
    assert dropped == [
        "pilot: dropped a message of the page: message: Invalid JSON: expected ident at line 1 column 2",
        "pilot: dropped a message of the page: message: a binary frame; the page sends JSON text",
        f"pilot: dropped a message of the page: message: {len(bad[2])} bytes; at most 65536",
        "pilot: dropped a message of the page: message: nested 5000 deep; at most 8",
        "pilot: dropped a message of the page: events: Input should be a valid array, got 5",
        "pilot: dropped a message of the page: stop: Input should be a valid boolean, got 'yes'"]


def test_a_failed_reader_closes_the_connection_and_pauses_the_episode(tmp_path, caplog, monkeypatch):
    """A reader that fails for a reason nobody foresaw ends its connection: the episode takes no
    further step, is kept as interrupted (driven again on resume) and never as ended."""
    import asyncio

    from aiohttp.test_utils import TestClient, TestServer

    update = pilot.HeldKeys.update

    def failing(self, message, now_s):
        if "KeyQ" in message.held:
            raise RuntimeError("an unforeseen failure")
        update(self, message, now_s)

    monkeypatch.setattr(pilot.HeldKeys, "update", failing)
    plan = pilot.session_plan(["takeover"], ["nominal"], 1, 0, 0, "teleop")

    async def drive():
        app = pilot.make_app(lambda e: pilot.PilotEpisode(STUDY, e.method, e.variant, e.episode), plan, tmp_path,
                             token=TOKEN, width=32, height=24)
        async with TestClient(TestServer(app)) as client:
            ws = await client.ws_connect(f"/ws?token={TOKEN}")
            seen = [await next_text(ws)]
            await ws.send_json({"held": ["KeyQ"]})
            while seen[-1] is not None:  # the server closes the socket
                seen.append(await next_text(ws))
            return seen[:-1]

    seen = asyncio.run(drive())
    steps = [m for m in seen if m["type"] == "step"]
    assert seen[-1]["type"] == "error" and "paused" in seen[-1]["message"]
    assert not any(m["type"] == "end" for m in seen)
    entry = json.loads((tmp_path / "manifest.json").read_text())["episodes"][0]
    assert entry["outcome"] == "interrupted" and not entry["ended"] and entry["steps"] == len(steps)
    assert pilot.next_entry(plan, tmp_path) == plan[0]  # driven again from its start
    (failure,) = [r for r in caplog.records if r.name == "saps_mjx.pilot"]
    assert failure.getMessage().startswith("pilot: the reader of the page's messages failed (RuntimeError: an "
                                           "unforeseen failure); closing its connection")


def test_the_code_version_is_read_once_per_server(tmp_path, monkeypatch):
    """Reading the code version runs git in the checkout: the server reads it once, not per episode."""
    import asyncio

    from aiohttp.test_utils import TestClient, TestServer

    calls = []
    monkeypatch.setattr("saps_mjx.io.run_metadata.code_version",
                        lambda: calls.append(1) or {"version": "0", "commit": "c0ffee", "dirty": False})
    plan = pilot.session_plan(["takeover"], ["nominal"], 2, 0, 0, "teleop")

    async def drive():
        app = pilot.make_app(lambda e: pilot.PilotEpisode(STUDY, e.method, e.variant, e.episode), plan, tmp_path,
                             token=TOKEN, width=32, height=24, realtime=False)
        async with TestClient(TestServer(app)) as client:
            ws = await client.ws_connect(f"/ws?token={TOKEN}")
            for _ in plan:
                await next_text(ws)
                await ws.send_json({"stop": True})
                while (await next_text(ws))["type"] != "end":
                    pass
                await ws.send_json({"next": True})
            assert (await next_text(ws))["type"] == "done"
            await ws.close()

    asyncio.run(drive())
    entries = json.loads((tmp_path / "manifest.json").read_text())["episodes"]
    assert [e["outcome"] for e in entries] == ["stopped", "stopped"]
    assert all(e["code"]["commit"] == "c0ffee" for e in entries) and len(calls) == 1
