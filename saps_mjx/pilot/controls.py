"""What a person's keys and gamepad mean: end-effector commands at the paper's speed cap, in the
directions the view shows."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterable
import mujoco
import numpy as np

from saps_mjx.core.paper_data import paper_setup


@functools.cache
def speed_cap() -> float:
    """m/s: a held key's speed and the cap on the summed translation, the paper's teleoperation speed
    cap (the keyboard operator's key_speed and the gamepad's full scale use the same entry)."""
    return float(paper_setup("teleop_speed_cap"))


# Browser KeyboardEvent.code -> (direction, sign): W/S away from / towards the viewer, D/A to the
# viewer's right / left, Q/E up / down (the planar layout of robosuite's keyboard device, a choice).
# The arrow keys do as W/S/A/D (a first-time participant reaches for them).
MOTION_KEYS = {"KeyW": ("forward", +1.0), "KeyS": ("forward", -1.0), "KeyD": ("right", +1.0),
               "KeyA": ("right", -1.0), "KeyQ": ("up", +1.0), "KeyE": ("up", -1.0),
               "ArrowUp": ("forward", +1.0), "ArrowDown": ("forward", -1.0), "ArrowRight": ("right", +1.0),
               "ArrowLeft": ("right", -1.0)}
# Held: close the gripper (1); released: open (0), the operators' gripper button (blocks.gripper_button).
GRIPPER_KEY = "Space"
KNOWN_KEYS = frozenset(MOTION_KEYS) | {GRIPPER_KEY}
# Watch and flag: held (or the pad's A button) while the person would step in. The gripper key: in a
# watch session no key drives the robot, and one big key is easy to hold and let go of.
FLAG_KEY = GRIPPER_KEY


@dataclasses.dataclass(frozen=True)
class KeyMap:
    """The world directions (unit 3-vectors) of the viewer's forward, right and up."""

    forward: tuple[float, float, float] = (1.0, 0.0, 0.0)
    right: tuple[float, float, float] = (0.0, -1.0, 0.0)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


WORLD_KEYS = KeyMap()  # a viewer standing at -x looking along +x (no camera to go by)


def view_key_map(model, camera: str | None = None) -> KeyMap:
    """The key map of someone watching through ``camera`` (default the model's first): forward and
    right are the camera's view direction and right-hand side laid flat on the table (world z up)."""
    if camera is None and not model.ncam:
        return WORLD_KEYS
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    x, y, z = data.cam_xmat[model.camera(camera if camera is not None else 0).id].reshape(3, 3).T
    # A MuJoCo camera looks along its -z; looking (nearly) straight down, the image's up is forward.
    ahead = -z if np.linalg.norm(z[:2]) >= np.linalg.norm(y[:2]) else y
    flat = lambda v: tuple(float(c) + 0.0 for c in np.array([v[0], v[1], 0.0]) / np.linalg.norm(v[:2]))  # no -0.0
    return KeyMap(forward=flat(ahead), right=flat(x))


def keys_to_command(held: Iterable[str], key_map: KeyMap = WORLD_KEYS) -> np.ndarray:
    """The 7-D command (linear m/s, angular rad/s, gripper 0..1) of a set of held keys.

    Each motion key adds :func:`speed_cap` along its direction of ``key_map`` (opposite keys cancel);
    the translation's norm is then capped at :func:`speed_cap`, so two keys at once are not faster
    than one. No key turns the end effector (the scenes' tasks keep the start orientation). Keys not
    in :data:`KNOWN_KEYS` are ignored (a browser reports every key).
    """
    held = set(held)
    motion = np.zeros(3, np.float64)
    for code, (direction, sign) in MOTION_KEYS.items():
        if code in held:
            motion += sign * speed_cap() * np.asarray(getattr(key_map, direction))
    norm = np.linalg.norm(motion)
    if norm > speed_cap():
        motion *= speed_cap() / norm
    grip = 1.0 if GRIPPER_KEY in held else 0.0
    return np.concatenate([motion, np.zeros(3), [grip]]).astype(np.float32)



# The browser's "standard" gamepad layout (W3C Gamepad, Standard Gamepad section): axes 0/1 the left
# stick's x (right +) and y (down +), axis 3 the right stick's y (down +); button 0 the bottom face
# button (A), 6/7 the left/right triggers (values 0..1).
LEFT_X, LEFT_Y, RIGHT_Y = 0, 1, 3
BUTTON_A, LEFT_TRIGGER, RIGHT_TRIGGER = 0, 6, 7
# Fraction of full deflection that reads 0: the gamepad interface's default dead zone
# (``ComposableParams.dead_zone`` in operators/composable.py), so a person's pad reads as the synthetic gamepad user's.
DEAD_ZONE = 0.1
# A button counts as held past half its travel (a choice; the A button is digital, 0 or 1, anyway).
BUTTON_HELD = 0.5
MAX_PAD_VALUES = 32  # more axes or buttons than any pad reports: a message beyond it is not a pad


def dead_zoned(deflection: float, dead_zone: float = DEAD_ZONE) -> float:
    """A stick deflection in [-1, 1] with its dead zone removed and the rest rescaled, so the dead
    zone's edge reads 0 and full deflection 1 (as the gamepad interface block does)."""
    d = min(max(float(deflection), -1.0), 1.0)
    return float(np.sign(d)) * max(abs(d) - dead_zone, 0.0) / (1.0 - dead_zone)


def gamepad_to_command(axes, buttons, key_map: KeyMap = WORLD_KEYS) -> np.ndarray:
    """The 7-D command of a gamepad's raw ``axes`` and button ``values`` (browser standard layout):
    left stick right/forward, right stick up/down (or right trigger up, left trigger down), A held
    closes the gripper. Full deflection is :func:`speed_cap` and so is the capped translation, as
    with the keys; a pad reporting fewer axes or buttons reads 0 for the missing ones."""
    at = lambda values, i: float(values[i]) if i < len(values) else 0.0
    right = dead_zoned(at(axes, LEFT_X))
    forward = dead_zoned(-at(axes, LEFT_Y))
    up = dead_zoned(-at(axes, RIGHT_Y) + at(buttons, RIGHT_TRIGGER) - at(buttons, LEFT_TRIGGER))
    motion = speed_cap() * (right * np.asarray(key_map.right) + forward * np.asarray(key_map.forward)
                          + up * np.asarray(key_map.up))
    norm = np.linalg.norm(motion)
    if norm > speed_cap():
        motion *= speed_cap() / norm
    grip = 1.0 if at(buttons, BUTTON_A) > BUTTON_HELD else 0.0
    return np.concatenate([motion, np.zeros(3), [grip]]).astype(np.float32)


def combined_command(keys_command: np.ndarray, pad_command: np.ndarray) -> np.ndarray:
    """Keys and pad together: translations add and the sum is capped at :func:`speed_cap` (two
    devices are no faster than one); the gripper closes if either closes it."""
    motion = np.asarray(keys_command[:3], np.float64) + np.asarray(pad_command[:3], np.float64)
    norm = np.linalg.norm(motion)
    if norm > speed_cap():
        motion *= speed_cap() / norm
    grip = max(float(keys_command[6]), float(pad_command[6]))
    return np.concatenate([motion, np.zeros(3), [grip]]).astype(np.float32)


