"""The browser pilot: held keys -> a capped command, a person's command drives the study's controller,
every step is recorded, and a trace replays bit for bit."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from saps_mjx import pilot
from saps_mjx.experiments import get_study
from saps_mjx.study import MethodSpec, Study

STUDY = get_study("libero-distance")


def test_held_keys_map_to_the_paper_speed_capped_command():
    assert pilot.SPEED_CAP == pytest.approx(0.2)  # the paper's teleoperation cap
    np.testing.assert_array_equal(pilot.keys_to_command({"KeyW"}), np.float32([0.2, 0, 0, 0, 0, 0, 0]))
    np.testing.assert_array_equal(pilot.keys_to_command(["KeyD", "KeyE"])[:3] / np.float32(0.2 / 2**0.5),
                                  np.float32([0, -1, -1]))
    both = pilot.keys_to_command({"KeyW", "KeyA", "KeyQ"})
    assert np.linalg.norm(both[:3]) == pytest.approx(0.2, rel=1e-6)  # three axes are no faster than one
    assert not pilot.keys_to_command({"KeyW", "KeyS"}).any()  # opposite keys cancel
    assert pilot.keys_to_command({"Space", "ShiftLeft"}).tolist() == [0, 0, 0, 0, 0, 0, 1]  # unknown ignored
    assert pilot.keys_to_command(set()).dtype == np.float32 and not pilot.keys_to_command(set()).any()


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
    from saps_mjx import render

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
    assert (manifest["scene"], manifest["study"], manifest["method"], manifest["variant"]) == \
        ("pick", "libero-distance", "teleop", "nominal")
    assert manifest["versions"]["mujoco"] and entry["steps"] == 16 and entry["episode"] == 0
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


def test_a_folder_of_another_method_is_refused(teleop_run, tmp_path):
    episode = teleop_run[0]
    pilot.write_episode(tmp_path, episode)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    manifest["method"] = "cosine"
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"^--out: .* holds traces of another method \('cosine'\); choose another folder$"):
        pilot.write_episode(tmp_path, episode)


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
    (["--variant", "nominal"], r"^--method: required; study 'libero-distance' has policy, teleop"),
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
        app = pilot.make_app(lambda i: pilot.PilotEpisode(STUDY, "takeover", "nominal", i), 2, tmp_path,
                             width=64, height=48, realtime=False)
        async with TestClient(TestServer(app)) as client:
            page = await client.get("/")
            assert page.status == 200 and "new WebSocket" in await page.text()
            ws = await client.ws_connect("/ws")
            await ws.send_json({"held": ["KeyW", "Bogus"], "events": [{"code": "KeyW", "down": True}]})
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
    assert first["instruction"] and 0 < first["time_left_s"] <= 24.0
    assert end["episode"] == 2 and end["steps"] >= 5
    manifest, entry, columns = pilot.read_trace(end["trace"])
    assert entry["steps"] == end["steps"] and columns["held_keys"][0] == ["KeyW"]  # the unknown key was dropped
    assert columns["key_events"][0][0]["code"] == "KeyW" and columns["key_events"][0][0]["down"]
    view = pilot.view_key_map(get_scene("pick").model)
    assert manifest["key_map"] == {k: list(v) for k, v in dataclasses.asdict(view).items()}
    np.testing.assert_array_equal(columns["command"][0], pilot.keys_to_command({"KeyW"}, view))
    assert columns["command"][0][0] < 0  # W is away from the camera, towards -x
    assert pilot.replay(end["trace"]).matched
