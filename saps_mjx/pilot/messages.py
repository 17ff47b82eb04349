"""What the page and the server say to each other: the page's messages checked whole before any of
them acts, the status of each step, the scene once and its poses."""

from __future__ import annotations

import io
import logging
import re
from typing import Annotated
import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from saps_mjx.io.config_schema import key_text
from saps_mjx.pilot.controls import BUTTON_A, BUTTON_HELD, FLAG_KEY, KNOWN_KEYS, MAX_PAD_VALUES
from saps_mjx.pilot.episode import PilotEpisode, Step
from saps_mjx.pilot.session import PlanEntry

# JPEG quality of the streamed frames (a choice: small enough for 20 frames/s on a local socket).
JPEG_QUALITY = 80




log = logging.getLogger("saps_mjx.pilot")  # the pilot's one log, whichever of its modules speaks

# A choice: the page's largest message (its seven keys held, their events, a 32-value pad) is under 2 KiB.
MAX_MESSAGE_BYTES = 64 * 1024
# A choice: the page's messages nest 3 deep (an event in the events list); deeper ones are refused unparsed.
MAX_DEPTH = 8
# A choice: more keys than the page has (7), held or pressed in one message.
MAX_KEYS = 16
# A choice: longer than any KeyboardEvent.code name (the longest standard ones have about 20 characters).
MAX_CODE = 32

Code = Annotated[str, Field(max_length=MAX_CODE)]
PadValue = Annotated[float, Field(allow_inf_nan=False)]


class Shape(BaseModel):
    # strict: JSON's own types only (no "1" for 1, no 1 for true); nothing beyond the named fields
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class KeyEvent(Shape):
    code: Code  # a key the page does not know is dropped later, as a held one is (a browser reports every key)
    down: bool


class PadState(Shape):
    axes: Annotated[list[PadValue], Field(max_length=MAX_PAD_VALUES)]
    buttons: Annotated[list[PadValue], Field(max_length=MAX_PAD_VALUES)]


class PageMessage(Shape):
    """One message of the page, every field optional: one left out is not said (``held`` and ``pad``
    keep what the last message said); ``pad`` null says the pad went away."""

    held: Annotated[list[Code], Field(max_length=MAX_KEYS)] = []
    events: Annotated[list[KeyEvent], Field(max_length=MAX_KEYS)] = []
    pad: PadState | None = None
    stop: bool = False
    next: bool = False
    start: bool = False


class BadMessage(ValueError):
    """A page message that is none of :class:`PageMessage`'s shapes; the text says what was wrong."""


# A bracket, or a JSON string (escapes included) that may run to the end unclosed: every match
# succeeds where it starts, so one pass finds them all (a pattern that must see the closing quote
# would rescan the rest of the text from every quote of an unclosed string).
TOKENS = re.compile(r'[\[\]{}]|"[^"\\]*(?:\\.[^"\\]*)*"?', re.DOTALL)


def nesting_depth(text: str) -> int:
    """How deep ``text``'s arrays and objects nest (brackets inside strings do not count), found by
    one scan, without parsing."""
    depth = deepest = 0
    for token in TOKENS.finditer(text):
        if token.group() in ("[", "{"):
            depth += 1
            deepest = max(deepest, depth)
        elif token.group() in ("]", "}"):
            depth -= 1
    return deepest


def page_message(data) -> PageMessage:
    """A websocket frame's data as a :class:`PageMessage`; anything else is a one-line
    :class:`BadMessage`. Size and depth are checked before parsing, so no message makes the parser
    hold it all or recurse without bound."""
    if not isinstance(data, str):
        raise BadMessage("message: a binary frame; the page sends JSON text")
    size = len(data.encode("utf-8", "surrogatepass"))
    if size > MAX_MESSAGE_BYTES:
        raise BadMessage(f"message: {size} bytes; at most {MAX_MESSAGE_BYTES}")
    depth = nesting_depth(data)
    if depth > MAX_DEPTH:
        raise BadMessage(f"message: nested {depth} deep; at most {MAX_DEPTH}")
    try:
        return PageMessage.model_validate_json(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        where, got = ".".join(map(key_text, error["loc"])), ascii(error["input"])
        if not where:  # the message as a whole: not JSON, or not an object
            raise BadMessage(f"message: {error['msg']}") from None
        if error["type"] == "extra_forbidden":
            shape = {"events": KeyEvent, "pad": PadState}.get(error["loc"][0]) if len(error["loc"]) > 1 else None
            raise BadMessage(f"{where}: no such field; the fields are "
                             f"{', '.join(shape.model_fields if shape else PageMessage.model_fields)}") from None
        raise BadMessage(f"{where}: {error['msg']}, got {got if len(got) <= 40 else got[:37] + '...'}") from None


def pad_of(pad: PadState | None) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A checked pad's ``(axes, button values)`` clipped to [-1, 1] and [0, 1]; no pad: nothing held."""
    if pad is None:
        return (), ()
    return tuple(min(max(x, -1.0), 1.0) for x in pad.axes), tuple(min(max(x, 0.0), 1.0) for x in pad.buttons)


class HeldKeys:
    """What the browser last said: the held keys and gamepad, the presses and releases since the last
    step (stamped with the episode time they arrived at), and whether it asked to stop or go on."""

    def __init__(self):
        self.held: set[str] = set()
        self.pad: tuple[tuple[float, ...], tuple[float, ...]] = ((), ())  # no pad: nothing held
        self.events: list[dict] = []
        self.stop = False
        self.next = None   # asyncio.Events, made inside the running loop: the page asked for the next
        self.start = None  # episode / to start the one it shows

    def update(self, message: PageMessage, now_s: float) -> None:
        """Fold in one checked message; keys the page does not know are ignored."""
        said = message.model_fields_set
        if "held" in said:
            self.held = {k for k in message.held if k in KNOWN_KEYS}
        if "pad" in said:
            self.pad = pad_of(message.pad)
        self.events += [{"code": e.code, "down": e.down, "time_s": now_s}
                        for e in message.events if e.code in KNOWN_KEYS]
        self.stop |= message.stop
        if message.next and self.next is not None:
            self.next.set()
        if message.start and self.start is not None:
            self.start.set()

    def take(self) -> tuple[list[str], list[dict], tuple]:
        """(held keys, events since the last take, the pad's axes and buttons) for the coming step."""
        events, self.events = self.events, []
        return sorted(self.held), events, self.pad


def jpeg(frame: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="JPEG", quality=JPEG_QUALITY)
    return buf.getvalue()


def step_status(episode: PilotEpisode, s: Step, entry: PlanEntry, n_entries: int, poses=None) -> dict:
    """What the page shows beside the view after a step (``position`` counts the session from 1);
    a watch episode's also says so and whether the flag is held; ``poses`` (:class:`PoseReader`), the
    bodies' poses and the gripper's place for a view drawn in the browser."""
    status = {"type": "step", "episode": episode.episode, "position": entry.index + 1, "of": n_entries,
              "practice": entry.practice, "method": episode.method, "step": s.step,
              "alpha": s.alpha, "active": s.active, "stage": s.stage, "time_left_s": episode.time_left_s,
              "instruction": episode.scene.description}
    if poses is not None:
        status.update(poses.of(s.physics))
    return {**status, "watch": True, "flag": bool(s.flag)} if episode.watch else status


def ready_message(episode: PilotEpisode, entry: PlanEntry, n_entries: int, countdown_s: int) -> dict:
    """What the start screen of an episode says: its place in the session, the task, what counts as
    success and how long there is, whether the person drives (and whether anything helps them) or
    watches, and how long the countdown before the clock runs is."""
    limit_s = min(int(episode.slots.specs.variant["time_limit"][0]), episode.horizon) * episode.scene.ctrl_dt
    n_stages = int(episode.slots.specs.variant["n_stages"][0])
    spec = episode.study.methods[0]
    helped = not episode.watch and spec.name != "teleop"
    return {"type": "ready", "episode": episode.episode, "position": entry.index + 1, "of": n_entries,
            "practice": entry.practice, "watch": episode.watch, "helped": helped,
            "instruction": episode.scene.description, "stages": n_stages, "time_limit_s": float(limit_s),
            "success": f"Success is the task done within {limit_s:.3g} s: {episode.scene.description}. "
                       f"The episode ends as soon as it is done.", "countdown_s": countdown_s}


# The geom types a browser draws, by MuJoCo's mjtGeom number (a height field is left out: no scene has one).
GEOM_SHAPES = {0: "plane", 2: "sphere", 3: "capsule", 4: "ellipsoid", 5: "cylinder", 6: "box", 7: "mesh"}
# MuJoCo shows geom groups 0-2 by default (mjvOption.geomgroup); the others hold collision-only shapes.
SHOWN_GROUPS = 3
POSE_DIGITS = 5  # decimals of a sent pose: 10 um and 1e-5 of a quaternion, below a pixel of the view


def scene_message(model, camera: str | None = None) -> dict:
    """The scene a browser draws, sent once: every shown geom with its body, shape, size, colour and
    pose in its body, meshes' vertices and faces, and the camera the key map goes by (its place,
    view direction, up and vertical field of view)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geoms = []
    for g in range(model.ngeom):
        shape = GEOM_SHAPES.get(int(model.geom_type[g]))
        rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
        if shape is None or model.geom_group[g] >= SHOWN_GROUPS or rgba[3] == 0:
            continue
        geom = {"body": int(model.geom_bodyid[g]), "shape": shape, "size": model.geom_size[g].tolist(),
                "pos": model.geom_pos[g].tolist(), "quat": model.geom_quat[g].tolist(), "rgba": rgba.tolist()}
        if shape == "mesh":
            m = int(model.geom_dataid[g])
            vert, face = model.mesh_vertadr[m], model.mesh_faceadr[m]
            geom["vertices"] = model.mesh_vert[vert:vert + model.mesh_vertnum[m]].ravel().tolist()
            geom["faces"] = model.mesh_face[face:face + model.mesh_facenum[m]].ravel().tolist()
        geoms.append(geom)
    if camera is None and not model.ncam:  # a viewer at -x looking along +x and down, as WORLD_KEYS has it
        view = {"pos": [-1.2, 0.0, 1.0], "forward": [1.0, 0.0, -0.6], "up": [0.0, 0.0, 1.0],
                "fovy": float(model.vis.global_.fovy)}
    else:
        c = model.camera(camera if camera is not None else 0).id
        x, y, z = data.cam_xmat[c].reshape(3, 3).T  # a MuJoCo camera looks along its -z, its up is +y
        view = {"pos": data.cam_xpos[c].tolist(), "forward": (-z).tolist(), "up": y.tolist(),
                "fovy": float(model.cam_fovy[c])}
    return {"type": "scene", "nbody": int(model.nbody), "geoms": geoms, "camera": view}


class PoseReader:
    """The bodies' world poses of a physics state, for a view drawn in the browser: positions and
    quaternions (w, x, y, z), and the gripper's place (the model's ``tcp`` site, else its last body)."""

    def __init__(self, model):
        self.model, self.data = model, mujoco.MjData(model)
        self.tcp = model.site("tcp").id if "tcp" in {model.site(i).name for i in range(model.nsite)} else None

    def of(self, physics: np.ndarray) -> dict:
        mujoco.mj_setState(self.model, self.data, np.asarray(physics, np.float64), mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_kinematics(self.model, self.data)
        poses = np.concatenate([self.data.xpos, self.data.xquat], axis=1).round(POSE_DIGITS)
        tcp = self.data.site_xpos[self.tcp] if self.tcp is not None else self.data.xpos[-1]
        return {"poses": poses.ravel().tolist(), "tcp": tcp.round(POSE_DIGITS).tolist()}


def flag_held(held, pad) -> bool:
    """Watch and flag: whether the person holds the flag (:data:`FLAG_KEY`, or the pad's A button)."""
    _, buttons = pad
    return FLAG_KEY in held or (len(buttons) > BUTTON_A and buttons[BUTTON_A] > BUTTON_HELD)


class FrameStream:
    """Frames rendered on one worker thread of their own (a GL context belongs to the thread that
    made it), one at a time: while a frame is being made, newer steps wait for the next free turn
    rather than queueing, so a slow renderer lowers the frame rate and never the control rate."""

    def __init__(self, model, width: int, height: int, camera: str | None):
        from concurrent.futures import ThreadPoolExecutor

        from saps_mjx.traces.render import FrameRenderer

        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pilot-frames")
        self.renderer = self.pool.submit(FrameRenderer, model, width, height, camera).result()
        self.pending = None  # the frame being made (an asyncio future), if any

    @property
    def free(self) -> bool:
        return self.pending is None or self.pending.done()

    def jpeg_of(self, physics: np.ndarray) -> bytes:
        return jpeg(self.renderer.frame(physics))

    def start(self, loop, physics: np.ndarray):
        """Start making a frame of ``physics``; its future gives the JPEG."""
        self.pending = loop.run_in_executor(self.pool, self.jpeg_of, np.array(physics))
        return self.pending

    def close(self) -> None:
        self.pool.submit(self.renderer.close).result()
        self.pool.shutdown()


