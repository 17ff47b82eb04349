"""The pilot's page is safe by default: only a request naming this server, from its own page and with
the session's token reaches the session; one page drives at a time; a trace is never replaced; and a
page that goes away is one log line, its episode kept. Each refusal leaves the traces as they were."""

import asyncio
import json

import aiohttp
import pytest

from saps_mjx import pilot
from saps_mjx.experiments import get_study

STUDY = get_study("libero-distance")
TOKEN = "a-test-token"  # the session token these tests serve with
PLAN = pilot.session_plan(["takeover"], ["nominal"], 1, 0, 0, "teleop")


def new_episode(entry):
    return pilot.PilotEpisode(STUDY, entry.method, entry.variant, entry.episode)


def test_a_request_is_refused_unless_it_names_this_server_comes_from_its_page_and_has_the_token():
    local = pilot.allowed_hosts("127.0.0.1")
    ok = lambda host, origin=None, token=TOKEN: pilot.refusal(host, origin, token, TOKEN, local, True)
    assert ok("127.0.0.1:8765") is None and ok("localhost:8765") is None and ok("[::1]:8765") is None
    assert ok("127.0.0.1:8765", "http://127.0.0.1:8765") is None  # the page's own script
    assert ok("evil.example:8765").startswith("Host: 'evil.example:8765' is not this server")  # a rebound name
    assert ok("127.0.0.1:8765", "http://evil.example").startswith("Origin: 'http://evil.example' is another site")
    assert ok("127.0.0.1:8765", "http://127.0.0.1:9999").startswith("Origin:")  # another server of this machine
    assert ok("127.0.0.1:8765", "null").startswith("Origin:")  # a sandboxed frame or a file
    assert ok("127.0.0.1:8765", token=None).startswith("token: missing or wrong")
    assert ok("127.0.0.1:8765", token=TOKEN + "x").startswith("token: missing or wrong")
    assert pilot.refusal("127.0.0.1:1", None, None, TOKEN, local, needs_token=False) is None  # the page's scripts
    remote = pilot.allowed_hosts("10.0.0.5")
    assert pilot.refusal("10.0.0.5:8765", None, TOKEN, TOKEN, remote, True) is None
    assert pilot.allowed_hosts("0.0.0.0") is None  # every interface: any name, the token still asked
    assert pilot.refusal("anything:1", None, None, TOKEN, None, True).startswith("token:")
    assert pilot.host_name("[::1]:8765") == "::1" and pilot.host_name("LocalHost") == "localhost"
    assert len(pilot.new_token()) >= 32 and pilot.new_token() != pilot.new_token()


async def first_of(ws, kind, timeout=60):
    """The page's next JSON message of type ``kind`` (others and frames skipped; a start screen is
    answered with Start, as a person would); None once closed."""
    while True:
        msg = await ws.receive(timeout=timeout)
        if msg.type.name in ("CLOSE", "CLOSED", "CLOSING"):
            return None
        message = json.loads(msg.data) if msg.type.name == "TEXT" else {}
        if message.get("type") == "ready" and kind != "ready":
            await ws.send_json({"start": True})
        if message.get("type") == kind:
            return message


def traces(folder) -> dict:
    """Every file of a trace folder and its bytes."""
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A session driven through its whole life on one server: an episode stopped by the person, then
    refused requests of every kind, a second tab, a page closed mid-episode and its episode resumed.
    What each part saw, the traces after each, and the server's log."""
    import logging

    from aiohttp.test_utils import TestClient, TestServer

    out = tmp_path_factory.mktemp("safe")
    plan = pilot.session_plan(["takeover"], ["nominal"], 2, 0, 0, "teleop")
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logging.getLogger().addHandler(handler)
    server_log = logging.getLogger("saps_mjx.pilot")
    level = server_log.level
    server_log.setLevel(logging.INFO)  # as the command shows it
    seen = {}

    async def drive():
        app = pilot.make_app(new_episode, plan, out, token=TOKEN, width=32, height=24, realtime=False)
        async with TestClient(TestServer(app)) as client:
            ws = await client.ws_connect(f"/ws?token={TOKEN}")
            await first_of(ws, "step")
            await ws.send_json({"held": ["KeyW"], "stop": True})
            seen["end"] = await first_of(ws, "end")
            seen["after_first"] = traces(out)
            statuses = {}
            for name, path, headers in (("no token", "/ws", {}), ("wrong token", "/ws?token=nope", {}),
                                        ("other site", f"/ws?token={TOKEN}", {"Origin": "http://evil.example"}),
                                        ("rebound name", f"/ws?token={TOKEN}", {"Host": "evil.example:80"})):
                try:
                    await client.ws_connect(path, headers=headers)
                    statuses[name] = 101
                except aiohttp.WSServerHandshakeError as exc:
                    statuses[name] = exc.status
            for name, path in (("page without token", "/"), ("page, wrong token", "/?token=x")):
                statuses[name] = (await client.get(path)).status
            statuses["page"] = (await client.get(f"/?token={TOKEN}")).status
            statuses["page script"] = (await client.get("/page/index.html")).status
            statuses["page script, other site"] = (await client.get("/page/index.html",
                                                                    headers={"Host": "evil.example"})).status
            seen["statuses"] = statuses
            seen["after_refusals"] = traces(out)
            await ws.send_json({"next": True})
            seen["second_driving"] = await first_of(ws, "step")
            second = await client.ws_connect(f"/ws?token={TOKEN}")  # a second tab, while the first drives
            seen["second_tab"] = await first_of(second, "refused")
            seen["second_tab_closed"] = await first_of(second, "step", timeout=10) is None
            records.clear()
            await ws.close()  # the page goes away mid-episode
            again = await client.ws_connect(f"/ws?token={TOKEN}")  # a reload: waits for the trace, resumes
            seen["resumed"] = await first_of(again, "step")
            seen["close_log"] = list(records)
            await again.send_json({"stop": True})
            seen["resumed_end"] = await first_of(again, "end")
            await again.close()

    try:
        asyncio.run(drive())
    finally:
        logging.getLogger().removeHandler(handler)
        server_log.setLevel(level)
    return out, plan, seen


def test_a_missing_or_wrong_token_or_another_site_is_refused_and_the_traces_are_untouched(session):
    out, _, seen = session
    assert seen["statuses"] == {"no token": 403, "wrong token": 403, "other site": 403, "rebound name": 403,
                                "page without token": 403, "page, wrong token": 403, "page": 200,
                                "page script": 200, "page script, other site": 403}
    assert seen["after_refusals"] == seen["after_first"]  # not a byte changed
    assert seen["end"]["trace"] == "episode-0000.parquet"  # a name in the folder, never a path on this machine
    assert "/" not in json.dumps(seen["end"]).replace("/ws", "")


def test_a_second_tab_is_told_another_page_drives_and_the_first_drives_on(session):
    out, plan, seen = session
    assert "another page (or tab) is driving this session" in seen["second_tab"]["message"]
    assert seen["second_tab_closed"]
    assert seen["second_driving"]["position"] == 2  # the first tab's episode, untouched by the second


def test_a_closed_page_is_one_log_line_and_its_episode_is_driven_again_into_a_file_of_its_own(session):
    out, plan, seen = session
    lines = [r.getMessage() for r in seen["close_log"] if r.levelno >= 20]
    assert lines == ["pilot: the page went away during episode 2 of 2; its steps are kept as interrupted and "
                     "it is driven again from its start when a page connects"]
    assert not any(r.exc_info for r in seen["close_log"])  # no traceback
    assert (seen["resumed"]["position"], seen["resumed"]["step"]) == (2, 0)
    assert seen["resumed_end"]["trace"] == "episode-0001-2.parquet"
    manifest = json.loads((out / "manifest.json").read_text())
    assert [(e["file"], e["outcome"]) for e in manifest["episodes"]] == [
        ("episode-0000.parquet", "stopped"), ("episode-0001.parquet", "interrupted"),
        ("episode-0001-2.parquet", "stopped")]
    assert traces(out)["episode-0000.parquet"] == seen["after_first"]["episode-0000.parquet"]
    for e in manifest["episodes"]:
        assert pilot.replay(out / e["file"]).matched
    assert pilot.next_entry(plan, out) is None


def test_a_trace_is_never_replaced(session, tmp_path):
    import shutil

    out, plan, _ = session
    folder = tmp_path / "copy"
    shutil.copytree(out, folder)
    before = traces(folder)
    from saps_mjx.scenes import get_scene

    key_map = pilot.view_key_map(get_scene("pick").model)  # as the page's traces were written
    with pilot.PilotEpisode(STUDY, "takeover", "nominal", 0) as episode:
        episode.step(pilot.keys_to_command({"KeyW"}))
        with pytest.raises(ValueError, match=r"^--out: .*episode-0000.parquet holds entry 0 of the session, "
                                             r"stopped; a trace is never replaced$"):
            pilot.write_episode(folder, episode, key_map=key_map, entry=plan[0], outcome="stopped")
        (folder / "episode-0002.parquet").write_bytes(b"someone else's")
        entry = pilot.PlanEntry(2, "takeover", "nominal", 0, False, 0)
        with pytest.raises(ValueError, match=r"^--out: .*episode-0002.parquet exists already; a trace is never"):
            pilot.write_episode(folder, episode, key_map=key_map, entry=entry, outcome="stopped")
    assert traces(folder) == {**before, "episode-0002.parquet": b"someone else's"}  # no temporary file left


def test_the_command_prints_the_page_s_address_with_a_fresh_token_and_serves_where_told(tmp_path, monkeypatch, capsys):
    import socket

    from aiohttp import web

    from tests.test_pilot import pilot_command

    served = []
    monkeypatch.setattr(web, "run_app", lambda app, **kw: served.append(kw))
    with socket.socket() as probe:  # a port free now
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    command, args = pilot_command(["--method", "teleop", "--out", str(tmp_path / "a"), "--port", str(port)])
    assert command.run(args, []) == 0
    first = capsys.readouterr().out.splitlines()[-1]
    command, args = pilot_command(["--method", "teleop", "--out", str(tmp_path / "b"), "--port", str(port),
                                   "--host", "localhost"])
    assert command.run(args, []) == 0
    second = capsys.readouterr().out.splitlines()[-1]
    assert first.startswith(f"pilot: open http://127.0.0.1:{port}/?token=") and len(first.split("token=")[1]) >= 32
    assert second.startswith(f"pilot: open http://localhost:{port}/?token=")
    assert first.split("token=")[1] != second.split("token=")[1]  # a token per session
    assert [(kw["host"], kw["port"]) for kw in served] == [("127.0.0.1", port), ("localhost", port)]
    command, args = pilot_command(["--method", "teleop", "--out", str(tmp_path / "c"), "--host", "203.0.113.9"])
    from saps_mjx.cli.common import CLIError

    with pytest.raises(CLIError, match=r"^--host: cannot serve on 203.0.113.9:8765 \(.*\); choose another address$"):
        command.run(args, [])
    assert not (tmp_path / "c").exists()
