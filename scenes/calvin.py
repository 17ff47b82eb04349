"""CALVIN-style desk: 11 single subtasks and five-subtask chains (the SAPS paper's CALVIN setup).

The desk (``assets/calvin_desk.xml``) has a drawer, a sliding door ("slider"), a button that toggles a
green LED, a switch that toggles a lightbulb and three blocks. LED and lightbulb are *logical* states
kept in the task memo, as CALVIN does: the LED toggles on the button's press edge (the button joint
passes ``PRESS_DEPTH`` after having been up past ``RELEASE_DEPTH``), the bulb is on while the switch is
past its midpoint. The 11 subtasks and their success tests follow CALVIN (see :data:`SUBTASKS`):

- open/close_drawer: the drawer joint moved by more than 0.12 m (of 0.24) in the right direction;
- move_slider_left/right: the door joint moved by more than 0.15 m (of 0.56) (left = +y = +q);
- turn_on/off_lightbulb, turn_on/off_led: the state flipped since the stage start and is now the
  asked-for one (with a valid start state that is the same as "flipped");
- lift_{red,pink,blue}_block: the block is more than 0.05 m above its height at the stage start, in
  the hand, and the hand was not touching it at the stage start.

Layouts. ``train`` is the policy's training layout; ``D`` (CALVIN's ABC -> D split) shifts the whole
desk by ``D_SHIFT`` (9 cm, as data: the desk body's two slide joints in qpos, damped so heavily that
the pushes of a whole five-subtask chain move the desk by about 0.1 mm) and each block by 9-13 cm,
more than the policy stand-in's wrist-camera sight (``near_sight_m``), so arriving near its wrong
belief does not simply correct it. Observed fixture points (``Obs.objects[3:]``) are the desk's reference sites
-- where each handle/knob is at joint zero -- so the policy stand-in's belief of where the *desk* is
gets pulled toward the training layout while the joint positions it reads (``Obs.joints``) are true;
the expert adds ``q * axis`` to find the handle. (Deviation from "framepos of the handle": a moving
handle would be pulled toward its training spot at another joint value, which would break the
policy in its own training layout.)

Policy failure modes in layout D (the paper: wrong subtask, stalling out of distribution): the
belief pull (``policy_pull`` of layout D in ``scripted_standin.toml``) makes it hook/push/press/grasp at
the training spot, miss, and retry with a partly corrected belief; with probability ``confusion`` it
does a related wrong subtask (:data:`CONFUSED_WITH`): the opposite direction on the drawer and door
(which stalls against the end stop), the other light (LED <-> lightbulb), a look-alike block (red <->
pink, blue -> red).

Variants (one compiled program; all share one pytree structure with 5 task rows):
``<subtask>@train`` and ``<subtask>@D`` (n_stages 1, 240 steps = CALVIN's 360 steps at 30 Hz) and
``chain_00`` .. ``chain_09`` (layout D, five subtasks with persistent state, 240 steps per subtask).
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.core.paper_data import standin_constants
from saps_mjx.scenes.arm import in_grip
from saps_mjx.scenes.base import (ASSETS, Obs, Phase, PhysicsInit, Scene, Variant, jittered_poses, register_scene,
                         set_free_bodies, variant_params)
from saps_mjx.core.errors import UserError

SUBTASKS = ("open_drawer", "close_drawer", "move_slider_left", "move_slider_right", "turn_on_lightbulb",
            "turn_off_lightbulb", "turn_on_led", "turn_off_led", "lift_red_block", "lift_pink_block",
            "lift_blue_block")
SKILL = {name: i for i, name in enumerate(SUBTASKS)}
# The policy's "related wrong subtask" when confused (see the module docstring).
CONFUSED_WITH = {"open_drawer": "close_drawer", "close_drawer": "open_drawer",
                 "move_slider_left": "move_slider_right", "move_slider_right": "move_slider_left",
                 "turn_on_lightbulb": "turn_on_led", "turn_off_lightbulb": "turn_off_led",
                 "turn_on_led": "turn_on_lightbulb", "turn_off_led": "turn_off_lightbulb",
                 "lift_red_block": "lift_pink_block", "lift_pink_block": "lift_red_block",
                 "lift_blue_block": "lift_red_block"}

# The same as skill ids, for a stand-in that may confuse any stage of a chain (goal-choice-chains).
CONFUSED_SKILL = np.array([SKILL[CONFUSED_WITH[n]] for n in SUBTASKS], np.int32)

BLOCKS = ("red", "pink", "blue")
FIXTURES = ("drawer", "slider", "button", "switch")          # Obs.objects[3:], reference sites
JOINTS = ("drawer", "slider", "switch", "button")            # Obs.joints
N_STAGE_ROWS = 5
STAGE_LIMIT = 240        # CALVIN: 360 steps at 30 Hz = 12 s = 240 steps at 20 Hz
N_STAGES_CHAIN = 5

# Success thresholds (CALVIN's).
DRAWER_MOVE = 0.12
SLIDER_MOVE = 0.15
LIFT_RISE = 0.05
SWITCH_MID = 0.04        # bulb on while the switch joint is past this
PRESS_DEPTH = 0.008      # button joint below -PRESS_DEPTH: pressed
RELEASE_DEPTH = 0.003    # ... above -RELEASE_DEPTH: up again (re-armed)

# Joint start states and the experts' end points.
DRAWER_CLOSED, DRAWER_OPEN = 0.0, 0.20
SLIDER_RIGHT, SLIDER_LEFT = 0.10, 0.40
SWITCH_OFF, SWITCH_ON = 0.01, 0.07

# Layouts (metres). Blocks rest with their centre 2.5 cm above the desk.
BLOCK_HALF = 0.025
TRAIN_BLOCKS = ((0.42, 0.02), (0.50, -0.12), (0.34, 0.14))
D_BLOCKS = ((0.46, 0.10), (0.54, -0.04), (0.28, 0.06))
D_SHIFT = (-0.04, 0.08, 0.0)
# The policy stand-in in layout D is data (saps_mjx/data/scripted_standin.toml, with the sources, read
# when the scene is built): singles a choice; the chains' pull calibrated to pi0.5's 91% subtask success
# (Table 1), milder. A confused chain episode gets CHAINS' confused row wrong.

# Expert geometry. The closed finger pads are two capsules side by side along x: 1.4 cm half-width
# along x, 0.7 cm along y, 1.9 cm half-height about the tcp.
HOVER = 0.08
MIN_HOVER_Z = 0.12       # clear of everything on the desk
MARGIN = 0.012           # pre-contact gap between pads and knob
LIFT_Z = 0.13
PRESS_BELOW_TOP = 0.016  # pad bottoms this far below the button's rest top
PAD_HALF_Z = 0.019
GRASP_STEPS = 8
DESCEND_STEPS = 40
PUSH_STEPS = 80
PRESS_STEPS = 30

PUSH, PRESS, LIFT = range(3)
APPROACH, DESCEND, ACT, HOLD, RETREAT = range(5)

# Per-subtask tables, indexed by skill id: kind, object index, joint index, joint axis (world), push
# sign along the axis, the expert's end joint value, and the knob half-size plus the pads' half-size
# along the push (the tcp's distance from the knob centre at contact).
_X, _Y, _0 = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 0.0)
_DRAWER_AXIS = (-1.0, 0.0, 0.0)
SKILL_TABLE = {
    #                       kind   obj jnt axis          sign q_end          contact
    "open_drawer":        (PUSH,  3, 0, _DRAWER_AXIS, +1, DRAWER_OPEN,  0.022),
    "close_drawer":       (PUSH,  3, 0, _DRAWER_AXIS, -1, 0.002,        0.022),
    "move_slider_left":   (PUSH,  4, 1, _Y,           +1, SLIDER_LEFT,  0.019),
    "move_slider_right":  (PUSH,  4, 1, _Y,           -1, SLIDER_RIGHT, 0.019),
    "turn_on_lightbulb":  (PUSH,  6, 2, _X,           +1, 0.075,        0.024),
    "turn_off_lightbulb": (PUSH,  6, 2, _X,           -1, 0.005,        0.024),
    "turn_on_led":        (PRESS, 5, 3, _0,           0, 0.0,           0.0),
    "turn_off_led":       (PRESS, 5, 3, _0,           0, 0.0,           0.0),
    "lift_red_block":     (LIFT,  0, 0, _0,           0, 0.0,           0.0),
    "lift_pink_block":    (LIFT,  1, 0, _0,           0, 0.0,           0.0),
    "lift_blue_block":    (LIFT,  2, 0, _0,           0, 0.0,           0.0),
}
_rows = [SKILL_TABLE[n] for n in SUBTASKS]
KIND = np.array([r[0] for r in _rows], np.int32)
OBJ = np.array([r[1] for r in _rows], np.int32)
JNT = np.array([r[2] for r in _rows], np.int32)
AXIS = np.array([r[3] for r in _rows], np.float32)
SIGN = np.array([r[4] for r in _rows], np.float32)
Q_END = np.array([r[5] for r in _rows], np.float32)
CONTACT = np.array([r[6] for r in _rows], np.float32)

# Chains: (drawer, slider, switch start joints, LED on at start), five subtasks, and the one row a
# confused policy gets wrong. Every chain is valid from its start (checked by chain_is_valid).
_C, _O = DRAWER_CLOSED, DRAWER_OPEN
_R, _L = SLIDER_RIGHT, SLIDER_LEFT
_OFF, _ON = SWITCH_OFF, SWITCH_ON
CHAINS = (
    ((_C, _R, _OFF, 0), ("open_drawer", "move_slider_left", "turn_on_led", "lift_blue_block", "turn_on_lightbulb"), 3),
    ((_O, _L, _ON, 1), ("close_drawer", "turn_off_led", "move_slider_right", "lift_red_block", "turn_off_lightbulb"), 1),
    ((_C, _L, _OFF, 0), ("turn_on_lightbulb", "open_drawer", "move_slider_right", "lift_pink_block", "turn_on_led"), 3),
    ((_O, _R, _ON, 0), ("turn_off_lightbulb", "turn_on_led", "close_drawer", "move_slider_left", "lift_red_block"), 4),
    ((_C, _R, _ON, 1), ("lift_pink_block", "open_drawer", "turn_off_led", "turn_off_lightbulb", "move_slider_left"), 0),
    ((_O, _L, _OFF, 1), ("move_slider_right", "turn_on_lightbulb", "close_drawer", "turn_off_led", "lift_blue_block"), 2),
    ((_C, _L, _ON, 0), ("turn_on_led", "turn_off_lightbulb", "move_slider_right", "open_drawer", "lift_red_block"), 1),
    ((_O, _R, _OFF, 0), ("lift_blue_block", "close_drawer", "turn_on_lightbulb", "move_slider_left", "turn_on_led"), 4),
    ((_C, _R, _OFF, 1), ("turn_off_led", "open_drawer", "lift_pink_block", "move_slider_left", "turn_on_lightbulb"), 2),
    ((_O, _L, _ON, 1), ("turn_off_lightbulb", "move_slider_right", "close_drawer", "turn_off_led", "lift_blue_block"), 0),
)

# Start states for the single subtasks: the fixture it acts on in the state that makes it valid.
_SINGLE_START = {"open_drawer": (_C, _R, _OFF, 0), "close_drawer": (_O, _R, _OFF, 0),
                 "move_slider_left": (_C, _R, _OFF, 0), "move_slider_right": (_C, _L, _OFF, 0),
                 "turn_on_lightbulb": (_C, _R, _OFF, 0), "turn_off_lightbulb": (_C, _R, _ON, 0),
                 "turn_on_led": (_C, _R, _OFF, 0), "turn_off_led": (_C, _R, _OFF, 1),
                 "lift_red_block": (_C, _R, _OFF, 0), "lift_pink_block": (_C, _R, _OFF, 0),
                 "lift_blue_block": (_C, _R, _OFF, 0)}


def chain_is_valid(start, subtasks) -> bool:
    """Every subtask of the chain can succeed from the state the previous ones leave (logically)."""
    drawer, slider, switch, led = start
    state = {"drawer_open": drawer > 0.1, "slider_left": slider > 0.25, "bulb": switch > SWITCH_MID,
             "led": bool(led)}
    needs = {"open_drawer": ("drawer_open", False), "close_drawer": ("drawer_open", True),
             "move_slider_left": ("slider_left", False), "move_slider_right": ("slider_left", True),
             "turn_on_lightbulb": ("bulb", False), "turn_off_lightbulb": ("bulb", True),
             "turn_on_led": ("led", False), "turn_off_led": ("led", True)}
    for name in subtasks:
        if name in needs:
            key, before = needs[name]
            if state[key] != before:
                return False
            state[key] = not before
    return True


@register_scene("calvin")
class CalvinScene(Scene):
    """The CALVIN-style desk; see the module docstring."""

    name = "calvin"
    training_variants = tuple(f"{n}@train" for n in SUBTASKS)  # what a learned stand-in is trained on
    description = "CALVIN-style desk: 11 subtasks (drawer, slider, LED, lightbulb, blocks) and 5-subtask chains"
    asset = os.path.join(ASSETS, "calvin_desk.xml")

    def read_model(self, m) -> None:
        qadr = lambda j: int(m.jnt_qposadr[m.joint(j).id])
        self.block_qadr = np.array([qadr(f"{b}_block") for b in BLOCKS])
        self.desk_qadr = np.array([qadr("desk_x"), qadr("desk_y")])
        self.fixture_qadr = np.array([qadr("drawer"), qadr("slider"), qadr("switch")])
        self.block_width = 2 * BLOCK_HALF
        self.train_fixtures = np.array([m.site(f"{f}_ref").pos for f in FIXTURES], np.float32)

    # ---- variants -------------------------------------------------------------------------
    def layout_objects(self, layout: str) -> np.ndarray:
        """(7, 3) object points of a layout: block rest centres, then the fixture reference sites."""
        blocks = TRAIN_BLOCKS if layout == "train" else D_BLOCKS
        shift = np.zeros(3) if layout == "train" else np.asarray(D_SHIFT)
        pts = [(x, y, BLOCK_HALF) for x, y in blocks] + list(self.train_fixtures + shift)
        return np.asarray(pts, np.float32)

    def _params(self, subtasks, policy_subtasks, layout, start, *, confusion, n_stages, pull) -> dict:
        """One variant's arrays: 5 task rows (the last live one repeated), layout, start state."""
        rows = list(subtasks) + [subtasks[-1]] * (N_STAGE_ROWS - len(subtasks))
        prows = list(policy_subtasks) + [policy_subtasks[-1]] * (N_STAGE_ROWS - len(policy_subtasks))
        shift = np.zeros(3) if layout == "train" else np.asarray(D_SHIFT)
        return variant_params(
            {"skill": [SKILL[n] for n in rows]}, n_stages=n_stages, time_limit=n_stages * STAGE_LIMIT,
            stage_limit=STAGE_LIMIT, train_objects=self.layout_objects("train"),
            policy_task={"skill": [SKILL[n] for n in prows]}, confusion=confusion, policy_pull=pull,
            offset=shift.astype(np.float32), blocks=self.layout_objects(layout)[:3],
            joints0=np.asarray(start[:3], np.float32), led0=np.bool_(start[3]))

    def make_variants(self) -> tuple[Variant, ...]:
        standin = standin_constants()["calvin"]
        single, chain = standin["D"], standin["chains"]
        out = []
        d_dist = round(float(np.linalg.norm(D_SHIFT)), 4)
        for layout in ("train", "D"):
            train = layout == "train"
            for name in SUBTASKS:
                params = self._params([name], [CONFUSED_WITH[name]], layout, _SINGLE_START[name],
                                      confusion=0.0 if train else single["confusion"], n_stages=1,
                                      pull=1.0 if train else single["policy_pull"])
                where = "the training layout" if train else "the shifted layout D"
                out.append(Variant(f"{name}@{layout}", 0.0 if train else d_dist, params, f"{name} in {where}"))
        for i, (start, subtasks, wrong) in enumerate(CHAINS):
            if not chain_is_valid(start, subtasks):
                raise UserError(f"chain_{i:02d}: not valid from its start state {start}")
            confused = [CONFUSED_WITH[n] if k == wrong else n for k, n in enumerate(subtasks)]
            params = self._params(subtasks, confused, "D", start, confusion=chain["confusion"],
                                  n_stages=N_STAGES_CHAIN, pull=chain["policy_pull"])
            out.append(Variant(f"chain_{i:02d}", d_dist, params, "layout D: " + " -> ".join(subtasks)))
        return tuple(out)

    # ---- episode start ------------------------------------------------------------------
    def reset(self, key: jax.Array, variant: dict) -> PhysicsInit:
        """Settled arm; desk shifted by the variant's offset; fixtures at their start; blocks jittered."""
        pos, quat = jittered_poses(key, variant["blocks"])
        qpos = jnp.asarray(self.qpos0)
        qpos = qpos.at[self.desk_qadr].set(variant["offset"][:2]).at[self.fixture_qadr].set(variant["joints0"])
        return self.arm_state(set_free_bodies(qpos, self.block_qadr, pos, quat))

    # ---- observation -----------------------------------------------------------------------
    def observe(self, sensordata: jax.Array) -> Obs:
        s = self.sensors
        get = lambda names, suffix: jnp.stack([sensordata[s[f"{n}{suffix}"]] for n in names])
        return self.observation(sensordata, objects=jnp.concatenate([get(BLOCKS, "_pos"), get(FIXTURES, "_ref")]),
                                object_vels=jnp.concatenate([get(BLOCKS, "_vel"), get(FIXTURES, "_vel")]),
                                joints=jnp.concatenate([sensordata[s[j]] for j in JOINTS]))

    # ---- logical states and the task memo -----------------------------------------------------
    def in_hand(self, obs: Obs, block) -> jax.Array:
        """Fingers closed on a block-wide gap with block ``block`` between the pads."""
        return in_grip(obs, block, self.block_width)

    def touching(self, obs: Obs) -> jax.Array:
        """(3,) the hand touches (or holds) each block: its centre within reach of the pads."""
        d = jnp.abs(obs.objects[:3] - obs.tcp_pos)
        return (d[:, 0] < BLOCK_HALF + 0.03) & (d[:, 1] < BLOCK_HALF + 0.015) & (d[:, 2] < BLOCK_HALF + 0.02)

    @staticmethod
    def bulb_on(obs: Obs) -> jax.Array:
        return obs.joints[2] > SWITCH_MID

    def _snapshot(self, memo: dict, obs: Obs) -> dict:
        """The stage-start record the success tests compare against."""
        return {**memo, "joints0": obs.joints, "led0": memo["led"], "bulb0": memo["bulb"],
                "blocks_z0": obs.objects[:3, 2], "touch0": self.touching(obs)}

    def memo_init(self, variant, obs):
        led = jnp.asarray(variant["led0"], bool)
        return self._snapshot({"led": led, "bulb": self.bulb_on(obs), "armed": obs.joints[3] > -RELEASE_DEPTH},
                              obs)

    def memo_update(self, variant, memo, obs, stage_started):
        """LED toggles on the press edge; the bulb follows the switch; a new stage takes a snapshot."""
        pressed = obs.joints[3] < -PRESS_DEPTH
        toggle = pressed & memo["armed"]
        armed = jnp.where(toggle, False, memo["armed"] | (obs.joints[3] > -RELEASE_DEPTH))
        memo = {**memo, "led": memo["led"] ^ toggle, "bulb": self.bulb_on(obs), "armed": armed}
        snap = self._snapshot(memo, obs)
        return jax.tree.map(lambda a, b: jnp.where(stage_started, a, b), snap, memo)

    def stage_success(self, variant, row, memo, obs):
        """CALVIN's success test for the row's subtask (see the module docstring)."""
        skill = row["skill"]
        q, q0 = obs.joints, memo["joints0"]
        block = jnp.clip(jnp.asarray(OBJ)[skill], 0, 2)
        tests = [
            q[0] - q0[0] > DRAWER_MOVE, q0[0] - q[0] > DRAWER_MOVE,
            q[1] - q0[1] > SLIDER_MOVE, q0[1] - q[1] > SLIDER_MOVE,
            (memo["bulb"] != memo["bulb0"]) & memo["bulb"], (memo["bulb"] != memo["bulb0"]) & ~memo["bulb"],
            (memo["led"] != memo["led0"]) & memo["led"], (memo["led"] != memo["led0"]) & ~memo["led"],
        ]
        lifted = ((obs.objects[block, 2] - memo["blocks_z0"][block] > LIFT_RISE) & self.in_hand(obs, block)
                  & ~memo["touch0"][block])
        tests = tests + [lifted, lifted, lifted]
        return jnp.select([skill == i for i in range(len(SUBTASKS))], tests, False)

    # ---- the two bindings a goal-choice stand-in weighs (saps_mjx.policies.chain_goal_choice) ------
    @staticmethod
    def wrong_rows(task: dict) -> dict:
        """The task table with every row's subtask replaced by its related wrong one (:data:`CONFUSED_WITH`)."""
        return {**task, "skill": jnp.asarray(CONFUSED_SKILL)[task["skill"]]}

    @staticmethod
    def contact_point(row, obs: Obs, objects_est: jax.Array) -> jax.Array:
        """Where the row's action starts, as ``objects_est`` places it: the handle or knob at its present
        joint value, the button, or the block (the expert's pre-contact point is a few cm beside it)."""
        skill = row["skill"]
        return objects_est[jnp.asarray(OBJ)[skill]] + obs.joints[jnp.asarray(JNT)[skill]] * jnp.asarray(AXIS)[skill]

    # ---- the expert -----------------------------------------------------------------------
    def expert(self, ph: Phase, obs: Obs, objects_est: jax.Array, row):
        """One subgoal machine for every subtask kind (push along a joint, press, lift).

        Phases: approach (above the pre-contact point, climbing first when low), descend (to the
        pre-contact point), act (push to the end point / press / close on the block), hold (lift
        only: carry the block up), retreat (straight up, then retry unless the goal is reached).
        Positions come from ``objects_est`` (the belief), joint values and fingers from ``obs``.
        """
        skill = row["skill"]
        kind, obj, jnt = jnp.asarray(KIND)[skill], jnp.asarray(OBJ)[skill], jnp.asarray(JNT)[skill]
        axis, sign = jnp.asarray(AXIS)[skill], jnp.asarray(SIGN)[skill]
        q_end, contact = jnp.asarray(Q_END)[skill], jnp.asarray(CONTACT)[skill]
        tcp, q = obs.tcp_pos, obs.joints[jnt]
        ref = objects_est[obj]
        push_dir = sign * axis
        knob = ref + q * axis  # for presses and lifts axis is zero: the point itself

        # Contact, pre-contact and end points per kind.
        up = jnp.array([0.0, 0.0, 1.0])
        pre = jnp.select([kind == PUSH, kind == PRESS],
                         [knob - push_dir * (contact + MARGIN), knob + up * (PAD_HALF_Z + MARGIN)], knob)
        push_end = ref + q_end * axis - push_dir * (contact - 0.002)
        press_pt = knob + up * (PAD_HALF_Z - PRESS_BELOW_TOP)
        act_pt = jnp.select([kind == PUSH, kind == PRESS], [push_end, press_pt], knob)
        hover_z = jnp.maximum(pre[2] + HOVER, MIN_HOVER_Z)
        above = pre.at[2].set(hover_z)

        near = lambda target, tol: jnp.linalg.norm(tcp - target) < tol
        xy_dist = jnp.linalg.norm(tcp[:2] - pre[:2])
        closed = jnp.sum(obs.fingers) < 0.01
        holding = self.in_hand(obs, obj)
        pushed_home = sign * (q - q_end) > -0.03
        pressed = obs.joints[3] < -PRESS_DEPTH

        p, timer = ph.phase, ph.timer
        ready = (xy_dist < 0.01) & (jnp.abs(tcp[2] - hover_z) < 0.02) & (closed | (kind == LIFT))
        act_next = jnp.select(
            [kind == PUSH, kind == PRESS],
            [jnp.where(near(push_end, 0.01) | (timer >= PUSH_STEPS), RETREAT, ACT),
             jnp.where(pressed | (timer >= PRESS_STEPS), RETREAT, ACT)],
            jnp.where(timer >= GRASP_STEPS, HOLD, ACT))
        goal_met = jnp.select([kind == PUSH, kind == PRESS], [pushed_home, False], holding)
        nxt = jnp.select(
            [p == APPROACH, p == DESCEND, p == ACT, p == HOLD, p == RETREAT],
            [jnp.where(ready, DESCEND, APPROACH),
             jnp.where(near(pre, 0.008), ACT, jnp.where(timer >= DESCEND_STEPS, RETREAT, DESCEND)),
             act_next,
             HOLD,
             jnp.where((tcp[2] > hover_z - 0.02) & ~goal_met, APPROACH, RETREAT)],
            APPROACH)
        # Failures (the policy corrects its belief after each): a descent that never got there, a push
        # that ended with the joint short of its goal, a press that never went down, a dropped block.
        descend_fail = (p == DESCEND) & (nxt == RETREAT)
        act_fail = (p == ACT) & (nxt == RETREAT) & jnp.select([kind == PUSH, kind == PRESS],
                                                            [~pushed_home, ~pressed], False)
        dropped = (p == HOLD) & (timer > 3) & ~holding
        failed = descend_fail | act_fail | dropped
        nxt = jnp.where(dropped, APPROACH, nxt)
        # Someone else (the operator) got the block into the hand: carry on from there.
        nxt = jnp.where((kind == LIFT) & ((p == APPROACH) | (p == DESCEND)) & holding, HOLD, nxt)
        nxt = nxt.astype(jnp.int32)
        new = ph.advance(nxt, failed)

        # Approach: climb straight up first when low and far, so the hand never sweeps the desk.
        low_far = (tcp[2] < hover_z - 0.03) & (xy_dist > 0.03)
        approach = jnp.where(low_far, jnp.array([tcp[0], tcp[1], hover_z]), above)
        target = jnp.select(
            [nxt == APPROACH, nxt == DESCEND, nxt == ACT, nxt == HOLD],
            [approach, pre, act_pt, jnp.array([tcp[0], tcp[1], LIFT_Z])],
            jnp.array([tcp[0], tcp[1], hover_z]))
        # Pushes and presses use the closed fingers (closed once over the target); lifts close to grasp.
        grip_push = jnp.where(nxt == APPROACH, xy_dist < 0.04, True)
        grip_lift = (nxt == ACT) | (nxt == HOLD)
        grip = jnp.where(kind == LIFT, grip_lift, grip_push)
        return new, target, grip.astype(jnp.float32)
