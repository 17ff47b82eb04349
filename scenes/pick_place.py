"""LIBERO-style pick-and-place: put the cream-cheese box in the basket.

Mirrors the SAPS paper's distance-perturbation study (Appendix, "Distance-Based Perturbation Task
Setup for LIBERO"): the box starts at its nominal (training) position or at one of nine offsets
whose |dX|, |dY| pairs are the paper's Table. The paper gives magnitudes only; the signs chosen here
keep every start within the arm's comfortable reach and on the side of the table away from the
basket (dY < 0), so a larger offset also means a longer carry:

    |dX| 0.00 0.10 0.00 0.18 0.13 0.05 0.06 0.20 0.08
    |dY| 0.08 0.08 0.18 0.05 0.15 0.23 0.23 0.16 0.28
    dX   0    -    0    +    +    -    +    +    -        (dY is always negative)

``distance_m`` is the Euclidean norm of (dX, dY); the paper's rounded label is kept as
``paper_distance_m`` (its table lists, e.g., 0.20 for (0.05, 0.23), whose norm is 0.235).
"""

from __future__ import annotations

import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from scenes.arm import START_TCP, MocapArm, hand_for_tcp
from scenes.base import (Obs, Phase, PhysicsInit, Variant, load_model, register_scene,
                         sensor_slices, settled_arm, variant_params, VariantTable)

ASSET = os.path.join(os.path.dirname(__file__), "assets", "pick_place.xml")

# The paper's Table: (|dX|, |dY|, rounded distance label), with the signs documented above.
PAPER_OFFSETS = (
    (0.00, -0.08, 0.08), (-0.10, -0.08, 0.13), (0.00, -0.18, 0.18), (0.18, -0.05, 0.18),
    (0.13, -0.15, 0.20), (-0.05, -0.23, 0.20), (0.06, -0.23, 0.23), (0.20, -0.16, 0.26),
    (-0.08, -0.28, 0.29),
)

# Task geometry (metres). The tcp is the point between the finger pads.
HOVER = 0.10          # approach height above the grasp point
CARRY_Z = 0.15        # tcp height while carrying
RELEASE_Z = 0.045     # tcp height at release: the box bottom ~1 cm above the basket floor
JITTER_XY = 0.01      # +- uniform start jitter of the box, per axis
JITTER_YAW = 0.1      # +- uniform start yaw jitter of the box (rad)
GRASP_STEPS = 8       # control steps the expert keeps closing before it lifts
RELEASE_STEPS = 6

APPROACH, DESCEND, GRASP, LIFT, TRANSPORT, LOWER, RELEASE, RETREAT = range(8)
PHASE_NAMES = ("approach", "descend", "grasp", "lift", "transport", "lower", "release", "retreat")
CLOSED_PHASES = (GRASP, LIFT, TRANSPORT, LOWER)
CARRY_PHASES = (LIFT, TRANSPORT, LOWER)


class PickPlaceScene(MocapArm, VariantTable):
    """The pick-and-place scene; see the module docstring for the layout and variants."""

    name = "pick"
    description = "LIBERO-style: pick the cream-cheese box and place it in the basket"
    ctrl_dt = 0.05    # 20 Hz control, as in LIBERO
    horizon = 240     # control steps (12 s)

    def __init__(self, model_path: str = ASSET):
        self.model = load_model(model_path)
        m = self.model
        self.n_substeps = int(round(self.ctrl_dt / m.opt.timestep))
        self.sensors = sensor_slices(m)
        obj_body = m.body("object")
        self.obj_qadr = int(m.jnt_qposadr[m.body_jntadr[obj_body.id]])
        self.obj_half = np.array(m.geom("object").size, dtype=np.float32)
        self.obj_width = float(2 * self.obj_half[0])  # across the fingers (x)
        self.nominal_obj = np.array(obj_body.pos, dtype=np.float32)
        floor = m.geom("basket_floor")
        basket = m.body("basket")
        self.basket_pos = np.array(basket.pos, dtype=np.float32)
        self.basket_half = np.array(floor.size[:2], dtype=np.float32)
        self.basket_floor_top = float(floor.pos[2] + floor.size[2])
        self.down_quat = np.array(m.body("mocap").quat, dtype=np.float32)
        self.start_hand = hand_for_tcp(START_TCP, self.down_quat)
        self.qpos0 = settled_arm(m, self.start_hand, self.down_quat).astype(np.float32)
        self.variants = self._make_variants()

    # ---- variants -------------------------------------------------------------------------
    def _params(self, offset) -> dict:
        # One stage: the box (object 0) into the basket. The policy remembers the nominal position.
        return variant_params({"object": [0]}, n_stages=1, time_limit=self.horizon,
                              train_objects=self.nominal_obj[None], offset=np.asarray(offset, np.float32))

    def _make_variants(self) -> tuple[Variant, ...]:
        out = [Variant("nominal", 0.0, self._params(np.zeros(3)), "training position")]
        for dx, dy, label in PAPER_OFFSETS:
            d = math.hypot(dx, dy)
            out.append(Variant(
                f"d{label:.2f}_dx{dx:+.2f}_dy{dy:+.2f}", round(d, 4), self._params([dx, dy, 0.0]),
                f"box moved by dX={dx:+.2f}, dY={dy:+.2f} m (paper label {label:.2f} m)"))
        return tuple(out)

    # ---- episode start ------------------------------------------------------------------
    def reset(self, key: jax.Array, variant: dict) -> PhysicsInit:
        """Initial physics state: settled arm, box at nominal + offset + small jitter."""
        k_xy, k_yaw = jax.random.split(key)
        jitter = jax.random.uniform(k_xy, (2,), minval=-JITTER_XY, maxval=JITTER_XY)
        yaw = jax.random.uniform(k_yaw, (), minval=-JITTER_YAW, maxval=JITTER_YAW)
        pos = jnp.asarray(self.nominal_obj) + variant["offset"] + jnp.concatenate([jitter, jnp.zeros(1)])
        quat = jnp.stack([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])
        qpos = jnp.asarray(self.qpos0)
        qpos = qpos.at[self.obj_qadr:self.obj_qadr + 3].set(pos).at[self.obj_qadr + 3:self.obj_qadr + 7].set(quat)
        return self.arm_state(qpos)

    # ---- observation and command -----------------------------------------------------------
    def observe(self, sensordata: jax.Array) -> Obs:
        s = self.sensors
        fingers = jnp.concatenate([sensordata[s["finger_left"]], sensordata[s["finger_right"]]])
        return Obs(tcp_pos=sensordata[s["tcp_pos"]], tcp_quat=sensordata[s["tcp_quat"]], fingers=fingers,
                   objects=sensordata[s["object_pos"]][None], object_vels=sensordata[s["object_linvel"]][None],
                   joints=jnp.zeros((0,)), finite=jnp.all(jnp.isfinite(sensordata)))


    # ---- the task -------------------------------------------------------------------------
    def in_hand(self, obs: Obs) -> jax.Array:
        """Fingers closed on something box-wide, with the box between the pads."""
        opening = jnp.sum(obs.fingers)
        width_ok = (opening > self.obj_width - 0.01) & (opening < self.obj_width + 0.006)
        return width_ok & (jnp.linalg.norm(obs.objects[0] - obs.tcp_pos) < 0.03)

    def in_basket(self, obs: Obs) -> jax.Array:
        box = obs.objects[0]
        rel = box[:2] - jnp.asarray(self.basket_pos[:2])
        inside = jnp.all(jnp.abs(rel) <= jnp.asarray(self.basket_half) - jnp.asarray(self.obj_half[:2]))
        low = box[2] < self.basket_floor_top + self.obj_half[2] + 0.01
        return inside & low

    def success(self, obs: Obs) -> jax.Array:
        """The box rests inside the basket and the gripper has let go of it."""
        released = jnp.sum(obs.fingers) > self.obj_width + 0.01
        at_rest = jnp.linalg.norm(obs.object_vels[0]) < 0.05
        return self.in_basket(obs) & released & at_rest

    # The task has one stage and needs no memory beyond the observation.
    def memo_init(self, variant, obs):
        return jnp.zeros(())

    def memo_update(self, variant, memo, obs, stage_started):
        return memo

    def stage_success(self, variant, row, memo, obs):
        return self.success(obs)

    def expert(self, ph: Phase, obs: Obs, objects_est: jax.Array, row=None):
        """The subgoal machine: approach, descend, grasp, lift, transport, lower, release, retreat.

        ``objects_est`` is where the agent believes the objects are (the truth for the operator, a
        distorted belief for the policy stand-in); the gripper state it reads from ``obs`` is true for
        both. Returns the new phase, the tcp subgoal and the gripper command (0 open, 1 close).
        """
        tcp = obs.tcp_pos
        grasp_pt = objects_est[0]
        above_obj = grasp_pt + jnp.array([0.0, 0.0, HOVER])
        # Align over the box without climbing back to the hover height if already lower (but clear
        # of its top): what a person steering a descending robot does.
        approach = above_obj.at[2].set(jnp.clip(tcp[2], grasp_pt[2] + 0.04, above_obj[2]))
        place = jnp.asarray(self.basket_pos)
        above_place = jnp.array([place[0], place[1], CARRY_Z])
        release_pt = jnp.array([place[0], place[1], RELEASE_Z])
        holding = self.in_hand(obs)
        near = lambda target, tol: jnp.linalg.norm(tcp - target) < tol
        xy_near = lambda target, tol: jnp.linalg.norm(tcp[:2] - target[:2]) < tol

        p, timer = ph.phase, ph.timer
        nxt = jnp.select(
            [p == APPROACH, p == DESCEND, p == GRASP, p == LIFT, p == TRANSPORT, p == LOWER, p == RELEASE],
            [jnp.where(xy_near(above_obj, 0.01) & (tcp[2] < above_obj[2] + 0.02), DESCEND, APPROACH),
             jnp.where(near(grasp_pt, 0.008), GRASP, DESCEND),
             jnp.where(timer >= GRASP_STEPS, LIFT, GRASP),
             jnp.where(tcp[2] > CARRY_Z - 0.02, TRANSPORT, LIFT),
             jnp.where(xy_near(above_place, 0.015), LOWER, TRANSPORT),
             jnp.where(near(release_pt, 0.012), RELEASE, LOWER),
             jnp.where(timer >= RELEASE_STEPS, RETREAT, RELEASE)],
            RETREAT)
        carrying = (p == LIFT) | (p == TRANSPORT) | (p == LOWER)
        dropped = carrying & (timer > 3) & ~holding
        lost = (p == RETREAT) & (timer > 10) & ~self.in_basket(obs) & ~holding
        failed = dropped | lost
        nxt = jnp.where(failed, APPROACH, nxt)
        # Someone else (the operator) got the box into the hand: carry on from there.
        lifted = obs.objects[0, 2] > self.obj_half[2] + 0.015
        nxt = jnp.where(((p == APPROACH) | (p == DESCEND)) & holding & lifted, LIFT, nxt)
        nxt = nxt.astype(jnp.int32)
        new = ph.replace(phase=nxt, timer=jnp.where(nxt == p, timer + 1, 0).astype(jnp.int32),
                         failures=(ph.failures + failed.astype(jnp.int32)).astype(jnp.int32))

        target = jnp.select(
            [nxt == APPROACH, nxt == DESCEND, nxt == GRASP, nxt == LIFT, nxt == TRANSPORT, nxt == LOWER,
             nxt == RELEASE],
            [approach, grasp_pt, grasp_pt, jnp.array([tcp[0], tcp[1], CARRY_Z]), above_place, release_pt,
             release_pt],
            above_place)
        closed = (nxt == GRASP) | (nxt == LIFT) | (nxt == TRANSPORT) | (nxt == LOWER)
        return new, target, closed.astype(jnp.float32)


@register_scene("pick")
def make_pick_scene() -> PickPlaceScene:
    return PickPlaceScene()
