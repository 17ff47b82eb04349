"""The Panda-like arm every scene shares: its start pose, its geometry and its grip test.

The hand follows a mocap body through a weld; :class:`saps_mjx.scenes.base.Scene` turns a tcp target pose and
a gripper command (0 open .. 1 closed) into the mocap pose and the two finger position targets with
the numbers here.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.core.geometry import quat_rotate

START_TCP = (0.40, 0.0, 0.30)
TCP_OFFSET = 0.1034   # hand origin to tcp, along the hand's z axis
FINGER_OPEN = 0.04    # per-finger opening at "open"
WORKSPACE_LO = (0.20, -0.60, 0.015)
WORKSPACE_HI = (0.80, 0.60, 0.50)
# Grip test: the pads' opening within this of the object's width (a closed grip squeezes a little
# under it, an open hand is well over it), and the object's centre within GRIP_REACH of the tcp.
GRIP_UNDER, GRIP_OVER, GRIP_REACH = 0.01, 0.006, 0.03


def hand_for_tcp(tcp, quat) -> np.ndarray:
    """Hand (mocap) position that puts the tcp at ``tcp`` with the hand oriented ``quat``."""
    tcp = np.asarray(tcp, np.float32)
    return (tcp - np.asarray(quat_rotate(quat, np.array([0, 0, TCP_OFFSET], np.float32)))).astype(np.float32)


def in_grip(obs, index, width) -> jax.Array:
    """Fingers closed on something ``width`` wide, with object ``index`` of ``obs`` between the pads."""
    opening = jnp.sum(obs.fingers)
    width_ok = (opening > width - GRIP_UNDER) & (opening < width + GRIP_OVER)
    return width_ok & (jnp.linalg.norm(obs.objects[index] - obs.tcp_pos) < GRIP_REACH)
