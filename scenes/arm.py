"""The Panda-like arm every scene shares: its start pose and its end-effector controller.

The hand follows a mocap body through a weld; the controller turns a tcp target pose and a gripper
command (0 open .. 1 closed) into the mocap pose and the two finger position targets. A scene that
mixes in :class:`MocapArm` sets ``model``, ``down_quat`` (the mocap's downward orientation) and
``start_hand`` (from :func:`hand_for_tcp`) in its constructor.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.geometry import quat_rotate
from scenes.base import Command, PhysicsInit

START_TCP = (0.40, 0.0, 0.30)
TCP_OFFSET = 0.1034   # hand origin to tcp, along the hand's z axis
FINGER_OPEN = 0.04    # per-finger opening at "open"
WORKSPACE_LO = (0.20, -0.60, 0.015)
WORKSPACE_HI = (0.80, 0.60, 0.50)


def hand_for_tcp(tcp, quat) -> np.ndarray:
    """Hand (mocap) position that puts the tcp at ``tcp`` with the hand oriented ``quat``."""
    tcp = np.asarray(tcp, np.float32)
    return (tcp - np.asarray(quat_rotate(quat, np.array([0, 0, TCP_OFFSET], np.float32)))).astype(np.float32)


class MocapArm:
    """Start pose and end-effector controller of the shared arm (see the module docstring)."""

    def arm_state(self, qpos: jax.Array) -> PhysicsInit:
        """An episode's initial physics state: ``qpos`` at rest, hand at the start pose, fingers open."""
        return PhysicsInit(qpos=qpos, qvel=jnp.zeros(self.model.nv), mocap_pos=jnp.asarray(self.start_hand)[None],
                           mocap_quat=jnp.asarray(self.down_quat)[None], ctrl=jnp.full((2,), FINGER_OPEN))

    def start_target(self):
        """The controller's initial tcp target pose."""
        return jnp.asarray(START_TCP, jnp.float32), jnp.asarray(self.down_quat)

    def command(self, tcp_target: jax.Array, quat_target: jax.Array, gripper: jax.Array) -> Command:
        """tcp target pose and gripper (0 open .. 1 closed) -> mocap hand pose and finger control."""
        hand = tcp_target - quat_rotate(quat_target, jnp.array([0.0, 0.0, TCP_OFFSET]))
        ctrl = FINGER_OPEN * (1.0 - jnp.clip(gripper, 0.0, 1.0))
        return Command(mocap_pos=hand[None], mocap_quat=quat_target[None], ctrl=jnp.stack([ctrl, ctrl]))

    def clip_target(self, tcp_target):
        return jnp.clip(tcp_target, jnp.array(WORKSPACE_LO), jnp.array(WORKSPACE_HI))
