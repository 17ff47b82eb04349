"""The page's server: who may drive (a session token, Host and Origin, one driving page) and the
websocket loop that runs a session in real time."""

from __future__ import annotations

import json
import pathlib

import numpy as np

from saps_mjx.core.errors import UserError
from saps_mjx.pilot.controls import (
    KeyMap, combined_command, gamepad_to_command, keys_to_command, view_key_map,
)
from saps_mjx.pilot.episode import PilotEpisode
from saps_mjx.pilot.session import PlanEntry, next_entry, write_episode
from saps_mjx.pilot.messages import (
    BadMessage, FrameStream, HeldKeys, PoseReader, flag_held, log, page_message, ready_message, scene_message,
    step_status,
)

# The names this machine answers to on its loopback interface; a Host header naming anything else
# is a page of another site reaching this server through a rebound DNS name, and is refused.
LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})
# Addresses that listen on every interface: the Host a remote browser sends cannot be known, so any
# is taken (the token still guards every page and socket).
EVERY_INTERFACE = frozenset({"0.0.0.0", "::"})
TOKEN_BYTES = 24  # a session token's random bytes (192 bits, more than Jupyter's 24 hex digits)


def new_token() -> str:
    """A fresh session token for the page's address (URL-safe)."""
    import secrets

    return secrets.token_urlsafe(TOKEN_BYTES)


def allowed_hosts(address: str) -> frozenset | None:
    """The host names a request may name when the server listens on ``address`` (None: any)."""
    if address in EVERY_INTERFACE:
        return None
    return LOOPBACK_NAMES | {address.strip("[]").lower()}


def host_name(host: str) -> str:
    """The name in a Host header, without its port: ``[::1]:8765`` -> ``::1``."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1:host.index("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def refusal(host: str, origin: str | None, given_token: str | None, token: str, hosts: frozenset | None,
            needs_token: bool) -> str | None:
    """Why a request may not reach the session (None: it may): its Host is not this server's, it
    comes from a page of another origin, or (where ``needs_token``) it lacks the session's token.
    A request without an Origin is not a browser page's script (a browser sends one with every
    websocket and cross-origin request), so it rests on the token alone."""
    import hmac

    if hosts is not None and host_name(host) not in hosts:
        return f"Host: {ascii(host)} is not this server; open the address the pilot printed"
    if origin is not None and origin.lower() not in (f"http://{host.lower()}", f"https://{host.lower()}"):
        return f"Origin: {ascii(origin)} is another site; only the pilot's own page may drive it"
    if needs_token and not hmac.compare_digest((given_token or "").encode(), token.encode()):
        return "token: missing or wrong; open the address the pilot printed, token included"
    return None


async def send_json(ws, message: dict) -> bool:
    """Send ``message`` unless the page has gone; False once it has (nobody is there to tell)."""
    if ws.closed:
        return False
    try:
        await ws.send_str(json.dumps(message))
    except ConnectionError:
        return False
    return True


PAGE_FILES = pathlib.Path(__file__).resolve().parent / "page"
PAGE_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".txt": "text/plain"}


VIEWS = ("3d", "jpeg")  # drawn in the browser from the poses of each step; frames rendered on the server
# s: the countdown between the start button and the clock (a choice: long enough to find the keys again).
COUNTDOWN_S = 3


def make_app(new_episode, plan, out, *, token: str, address: str = "127.0.0.1", view: str = "3d",
             width: int = 320, height: int = 240, camera: str | None = None, realtime: bool = True,
             countdown_s: int = COUNTDOWN_S):
    """The aiohttp application: ``/`` the page, ``/ws`` the socket that drives the entries of ``plan``
    in order from the first without a finished trace in ``out`` (``new_episode(entry) ->
    PilotEpisode``), one step per control period of the scene (as fast as it goes without
    ``realtime``), each written to ``out`` when it ends, is stopped or the page goes away. A watch
    episode (``PilotEpisode(..., watch=True)``) is stepped with a zero command and the flag the page
    holds (:func:`flag_held`): the person watches the policy alone.

    Each episode opens on a start screen (:func:`ready_message`); its first step is taken once the
    page says ``start`` (after its ``countdown_s`` countdown). ``view`` "3d": the scene is sent once
    (:func:`scene_message`) and each step's status carries the bodies' poses, drawn by the page;
    "jpeg": each step is rendered here (``width`` x ``height``, from ``camera``) and sent as a JPEG
    whenever the renderer is free.

    Every request is checked (:func:`refusal`): its Host must be one this server answers to at
    ``address``, a browser's Origin must be the page's own, and the page and the socket need
    ``?token=`` the session's ``token``. One socket drives at a time: another page (a second tab)
    is told so and closed, and leaves the session as it was.

    A socket lives as long as its reader of the page's messages: once the reader is done -- the page
    went away, or it failed -- no further step is taken, the episode is written as interrupted (driven
    again on resume) and the socket is closed."""
    import asyncio

    from aiohttp import WSMsgType, web

    from saps_mjx.io.run_metadata import code_version

    if view not in VIEWS:
        raise UserError(f"view: one of {', '.join(VIEWS)}, got {view!r}")
    plan = tuple(plan)
    code = code_version()  # once: every episode of this server runs the same code, and git is slow
    hosts = allowed_hosts(address)
    driver = {"reader": None, "gone": None}  # the driving socket's reader, and an event set once it is closed

    @web.middleware
    async def guard(request, handler):
        why = refusal(request.headers.get("Host", ""), request.headers.get("Origin"), request.query.get("token"),
                      token, hosts, needs_token=request.path in ("/", "/ws"))
        if why is not None:
            log.warning("pilot: refused %s %s: %s", request.method, request.path, why)
            return web.Response(status=403, text=why + "\n")
        return await handler(request)

    async def index(request):
        return web.Response(text=(PAGE_FILES / "index.html").read_text(encoding="utf-8"), content_type="text/html",
                            headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer"})

    async def asset(request):
        name = request.match_info["name"]
        path = PAGE_FILES / name
        if "/" in name or path.suffix not in PAGE_TYPES or not path.is_file():
            raise web.HTTPNotFound()
        return web.Response(body=path.read_bytes(), content_type=PAGE_TYPES[path.suffix])

    async def read(ws, keys: HeldKeys, clock) -> None:
        async for msg in ws:
            if msg.type not in (WSMsgType.TEXT, WSMsgType.BINARY):
                continue  # aiohttp's own (an error is followed by the socket closing)
            try:
                message = page_message(msg.data)
            except BadMessage as exc:
                log.warning("pilot: dropped a message of the page: %s", exc)
                continue
            keys.update(message, clock())

    async def send_frame(ws, frame) -> None:
        data = await frame
        if not ws.closed:
            try:
                await ws.send_bytes(data)
            except ConnectionError:  # the page went away while the frame was made: nobody to show it to
                pass

    async def run_episode(ws, episode: PilotEpisode, entry: PlanEntry, keys: HeldKeys, frames: FrameStream | None,
                          poses: PoseReader | None, key_map: KeyMap, reader, written: dict) -> None:
        """Drive the episode; ``written["outcome"]`` says how it was written (None: no step was taken),
        even where the page's going away cancels the drive."""
        loop = asyncio.get_running_loop()
        held_log, event_log, pad_log, sending = [], [], [], None
        tick = loop.time()
        try:
            # a step only while the reader is there to hear a stop: without it the episode would run on
            # with nobody driving, and be recorded as if someone had
            while not episode.finished and not keys.stop and not ws.closed and not reader.done():
                held, events, pad = keys.take()
                if episode.watch:  # the person never drives: the policy alone, and the flag they hold
                    s = episode.step(np.zeros(7, np.float32), flag=flag_held(held, pad))
                else:
                    s = episode.step(combined_command(keys_to_command(held, key_map),
                                                      gamepad_to_command(*pad, key_map)))
                held_log.append(held)
                event_log.append(events)
                pad_log.append(pad)
                if not await send_json(ws, step_status(episode, s, entry, len(plan), poses)):
                    break  # the page went away: the step it never saw is its last
                if frames is not None and frames.free:
                    sending = asyncio.ensure_future(send_frame(ws, frames.start(loop, episode.physics)))
                # one step per control period; a step that ran late pushes the next ones back rather
                # than being caught up in a burst the person could not react to
                tick = max(tick + episode.scene.ctrl_dt, loop.time()) if realtime else loop.time()
                await asyncio.sleep(max(0.0, tick - loop.time()))
        finally:  # a stopped or abandoned episode is kept too, written first: its steps were driven
            path = outcome = None
            if episode.steps:
                outcome = "ended" if episode.finished else "stopped" if keys.stop else "interrupted"
                path = write_episode(out, episode, held_log, event_log, key_map, pad_log, entry, outcome, code)
            written["outcome"] = outcome
            if sending is not None:
                await sending
        if path is not None and outcome != "interrupted":  # an interrupted one has nobody to tell
            await send_json(ws, {"type": "end", "episode": episode.episode, "trace": path.name,
                                 "position": entry.index + 1, "of": len(plan), "steps": len(episode.steps),
                                 "outcome": outcome, "success": bool(episode.result()["success"]),
                                 **({"watch": True} if episode.watch else {})})

    async def close(ws, reader) -> None:
        """End the socket once its reader is done or the session is; a reader that failed is logged
        and the page told (its episode was written as interrupted: it is driven again)."""
        reader.cancel()
        await asyncio.wait([reader])
        failed = None if reader.cancelled() else reader.exception()
        if failed is not None:
            log.error("pilot: the reader of the page's messages failed (%s: %s); closing its connection, the "
                      "episode in progress is kept as interrupted", type(failed).__name__, failed, exc_info=failed)
            await send_json(ws, {"type": "error", "message": "the server stopped hearing this page, so the "
                                 "episode was paused; reload the page to drive it again from its start"})
        await ws.close()

    async def until(event, reader) -> None:
        """Wait until ``event`` is set or the page's reader is done (the page went away); the wait on
        the event is ended either way, even where the page's going away cancels this one."""
        waiting = asyncio.ensure_future(event.wait())
        try:
            await asyncio.wait([waiting, reader], return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiting.cancel()

    async def refuse_second(request):
        """A page that connects while another drives: told so, and closed; the session is untouched."""
        ws = web.WebSocketResponse()
        await ws.prepare(request)
        log.warning("pilot: refused a second page while another drives the session")
        await send_json(ws, {"type": "refused", "message": "another page (or tab) is driving this session; "
                             "close it to drive here"})
        await ws.close()
        return ws

    async def socket(request):
        while driver["gone"] is not None:  # a page holds the session, or is leaving it
            if driver["reader"] is None or not driver["reader"].done():
                return await refuse_second(request)
            await driver["gone"].wait()  # the last page has gone (a reload): its episode is being written
        gone = driver["gone"] = asyncio.Event()  # claimed before any wait: one page drives
        driver["reader"] = None
        ws = web.WebSocketResponse()
        keys, frames, poses, key_map, episode, entry = HeldKeys(), None, None, None, None, None
        written = {"outcome": None}
        keys.next, keys.start = asyncio.Event(), asyncio.Event()
        try:
            await ws.prepare(request)
        except BaseException:
            gone.set()
            driver["reader"] = driver["gone"] = None
            raise
        reader = driver["reader"] = asyncio.ensure_future(read(ws, keys, lambda: episode.n_steps *
                                                               episode.scene.ctrl_dt if episode is not None else 0.0))
        loop = asyncio.get_running_loop()
        try:
            while not ws.closed and not reader.done():
                entry = next_entry(plan, out)  # read afresh: a reconnected page resumes where traces end
                if entry is None:
                    await send_json(ws, {"type": "done", "of": len(plan)})
                    break
                episode = await loop.run_in_executor(None, new_episode, entry)  # compiles: keep the loop free
                if key_map is None:  # the first episode: every one of a session has the same scene
                    key_map = view_key_map(episode.scene.model, camera)
                    if view == "jpeg":
                        frames = await loop.run_in_executor(None, FrameStream, episode.scene.model, width, height,
                                                            camera)
                    else:
                        poses = PoseReader(episode.scene.model)
                        await send_json(ws, scene_message(episode.scene.model, camera))
                keys.stop = False
                keys.next.clear()
                keys.start.clear()
                ready = ready_message(episode, entry, len(plan), countdown_s)
                await send_json(ws, {**ready, **(poses.of(episode.physics) if poses is not None else {})})
                await until(keys.start, reader)

                written["outcome"] = None
                await run_episode(ws, episode, entry, keys, frames, poses, key_map, reader, written)
                episode.close()
                await until(keys.next, reader)
        finally:
            try:
                await close(ws, reader)
            finally:
                if episode is not None:
                    episode.close()
                if frames is not None:
                    frames.close()
                gone.set()
                driver["reader"] = driver["gone"] = None
                if written["outcome"] == "interrupted":
                    log.info("pilot: the page went away during episode %d of %d; its steps are kept as interrupted "
                             "and it is driven again from its start when a page connects", entry.index + 1, len(plan))
                else:
                    log.info("pilot: the page went away")
        return ws

    app = web.Application(middlewares=[guard])
    app.router.add_get("/", index)
    app.router.add_get("/ws", socket)
    app.router.add_get("/page/{name}", asset)
    return app


class BackgroundServer:
    """An aiohttp app served on ``host``:``port`` (0: a free one) from a thread of its own, for a
    script or a notebook that goes on while the page is open; :meth:`stop` (or ``with``) ends it."""

    def __init__(self, app, host: str = "127.0.0.1", port: int = 0):
        import asyncio
        import threading

        from aiohttp import web

        self.loop = asyncio.new_event_loop()
        self.runner = web.AppRunner(app, access_log=None)
        started = threading.Event()

        def serve():
            asyncio.set_event_loop(self.loop)
            self.loop.run_until_complete(self.runner.setup())
            site = web.TCPSite(self.runner, host, port)
            self.loop.run_until_complete(site.start())
            self.port = site._server.sockets[0].getsockname()[1]
            started.set()
            self.loop.run_forever()

        self.thread = threading.Thread(target=serve, name="pilot-server", daemon=True)
        self.thread.start()
        started.wait()
        self.host = host

    def url(self, path: str = "/", token: str | None = None) -> str:
        return f"http://{self.host}:{self.port}{path}" + (f"?token={token}" if token is not None else "")

    def stop(self) -> None:
        import asyncio

        asyncio.run_coroutine_threadsafe(self.runner.cleanup(), self.loop).result()
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join()

    def __enter__(self) -> "BackgroundServer":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
