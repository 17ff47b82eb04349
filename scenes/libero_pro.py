"""LIBERO-PRO-style multi-object tabletop: ten task/swap perturbations and their original tasks.

Mirrors the SAPS paper's LIBERO-PRO study (Appendix, "Perturbation Task Setup for LIBERO-PRO"). One
model holds every object and fixture of the ten tasks: nine graspable objects (soup can, cream cheese,
butter, chocolate pudding, orange juice, a white and a yellow mug, two bowls) and fixed targets (two
plates, a basket, a low box and a taller cabinet that bowls stand on, and a drawer on a slide joint).
A variant only sets where the objects start (unused ones stay parked at the back of the table) and
its task table, so all variants run in one compiled program.

Perturbations, as in LIBERO-PRO:

- *task*: the instruction names another object or target; the layout is the training one. The
  policy stand-in follows the training-time rows (``policy_task``) with probability ``confusion``,
  set per task near one minus the paper's pi0.5 success (0-34%): confidently wrong.
- *swap*: relevant objects exchange positions; the instruction is the training one. The policy's
  belief of each object is pulled toward where it was in training (``train_objects``); ``policy_pull``
  (a multiplier of the policy's pull per metre) is set per swap so that the belief stays near the old
  spot for most episodes: it reaches for where things were, closes on the wrong object or on
  nothing, and retries with a belief only partly corrected. Larger pulls for the swaps the paper's
  pi0.5 never solves (swap_soup_cheese 0%), smaller for the ones it sometimes does.

Both are calibrated to the paper's *policy-only* success (no human data; the drawer tasks' zero pull
is a choice, said there); their values and table citations are data,
``saps_mjx/data/scripted_standin.toml`` (:func:`standin`); a variant it does not name keeps confusion 0
and pull 1.

Every variant has a two-row task table (rows: ``skill`` 0 pick-place / 1 open the drawer,
``object`` index, ``target`` place point (support-top z), ``half`` place-region half extents,
``moves`` 1 when the target rides on the drawer, ``check_first`` 1 when row 0 must still hold);
one-stage tasks use only the first. Time limits are LIBERO's per-suite step limits, which are
already 20 Hz control steps: spatial 220, object 280, goal 300, libero_10 520.

``Obs.objects`` holds the nine free objects and, last, the drawer handle (a fixture point, so the
policy's belief of it can be wrong too); ``Obs.joints`` the drawer's opening (m).

Deviations forced by physics (documented here so they are not mistaken for LIBERO's geometry):
every collider is a box (cans, mugs and bowls are drawn as cylinders around a box 5.0-5.6 cm across
the fingers; the soup can is 6 cm tall, not 8, and the pads' contacts have rolling friction, because
tall or square objects otherwise yawed out of the grasp during long carries) and there are no
object-object contacts, so a place region is a patch of its support;
a stage also requires the hand to be clear (above the placed object, or above the handle) so the next
stage's approach cannot knock it over.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from saps_mjx.core.paper_data import standin_constants
from saps_mjx.scenes.arm import FINGER_OPEN, in_grip
from saps_mjx.scenes.base import (ASSETS, Obs, Phase, PhysicsInit, Scene, Variant, jittered_poses, register_scene,
                         set_free_bodies, stage_row, variant_params)
from saps_mjx.scenes.pick_place_machine import HOVER, pick_place_step
from saps_mjx.core.errors import UserError

OBJECT_NAMES = ("soup", "cream_cheese", "butter", "chocolate_pudding", "orange_juice", "white_mug",
                "yellow_mug", "bowl_a", "bowl_b")
SOUP, CHEESE, BUTTER, CHOCO, JUICE, WHITE_MUG, YELLOW_MUG, BOWL_A, BOWL_B = range(len(OBJECT_NAMES))
HANDLE = len(OBJECT_NAMES)   # index of the drawer handle in Obs.objects
N_POINTS = HANDLE + 1
PICK_PLACE, OPEN_DRAWER = 0, 1



def standin() -> dict[str, dict[str, float]]:
    """Per-variant confusion / policy_pull, calibrated to pi0.5's policy-only success (the file cites its
    table), read when the scene is built."""
    return standin_constants()["libero-pro"]


# Per-suite step limits of LIBERO (20 Hz control steps).
TIME_LIMITS = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520}
HOME_ARM = (0.0, 0.0, 0.0, -1.5708, 0.0, 1.5708, -0.7854)

# Task geometry (metres).
RELEASE_GAP = 0.01     # object bottom above its support at release
REST_TOL = 0.012       # "low": object centre within this of its resting height on the target
HAND_CLEAR = 0.03      # tcp above the placed object's top (or the handle) before a stage counts
AT_REST = 0.05         # m/s
TWO_PLACE_DY = 0.035   # two objects on one plate: place points either side of its centre
# Drawer: slides toward the robot (-x); q is its opening.
HOOK_DX = 0.03         # tcp behind the handle bar (between bar and tray front)
Q_GOAL = 0.14          # opening the expert pulls to
Q_DONE = 0.115         # opening at which it lets go
OPEN_MIN = 0.10        # opening that counts as "open"
PULL_TIMEOUT = 60      # control steps of pulling before the attempt counts as failed

# Drawer-machine phases (pick-place rows use saps_mjx.scenes.pick_place_machine's).
D_APPROACH, D_DESCEND, D_PULL, D_RETREAT = range(4)


def _settled_arm(model: mujoco.MjModel, hand_pos, hand_quat, seconds=2.0) -> np.ndarray:
    """Arm and finger joint angles that put the hand at the start pose (the weld pulls it there)."""
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    data.qpos[:7], data.qpos[7:9] = HOME_ARM, FINGER_OPEN
    data.ctrl[:] = FINGER_OPEN
    data.mocap_pos[0], data.mocap_quat[0] = hand_pos, hand_quat
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    return data.qpos[:9].copy()


@register_scene("libero-pro")
class LiberoProScene(Scene):
    """The LIBERO-PRO tabletop; see the module docstring for the tasks and variants."""

    name = "libero-pro"
    description = "LIBERO-PRO-style tabletop: ten task/swap perturbations of pick-place, mug and drawer tasks"
    asset = os.path.join(ASSETS, "libero_pro.xml")

    @property
    def training_variants(self) -> tuple[str, ...]:
        """The original tasks: what a learned stand-in is trained on."""
        return tuple(v.name for v in self.variants if v.name.startswith("orig_"))

    def read_model(self, m) -> None:
        self.obj_qadr = np.array([m.jnt_qposadr[m.body_jntadr[m.body(n).id]] for n in OBJECT_NAMES])
        self.half = np.array([m.geom(n).size for n in OBJECT_NAMES], np.float32)  # collider half extents
        self.width = 2 * self.half[:, 0]                                          # across the fingers
        self.park = np.array([m.body(n).pos for n in OBJECT_NAMES], np.float32)
        self.drawer_qadr = int(m.jnt_qposadr[m.joint("drawer").id])
        self.handle_closed = (np.array(m.body("drawer").pos) + np.array(m.site("drawer_handle").pos)).astype(np.float32)
        self.supports = {n: self._top(n) for n in ("plate_left", "plate_right", "basket_floor", "box_top",
                                                   "cabinet_top", "drawer_floor")}

    def rest_qpos(self) -> np.ndarray:
        """The model's qpos0 (objects parked, drawer closed) with the arm and fingers settled."""
        qpos = np.array(self.model.qpos0, np.float32)
        qpos[:9] = _settled_arm(self.model, self.start_hand, self.down_quat).astype(np.float32)
        return qpos

    def _top(self, geom: str) -> np.ndarray:
        """World centre of a support geom's top face."""
        g = self.model.geom(geom)
        body = np.array(self.model.body(self.model.geom_bodyid[g.id]).pos)
        return (body + np.array(g.pos) + np.array([0, 0, g.size[2]])).astype(np.float32)

    # ---- tasks and variants ----------------------------------------------------------------
    def _place(self, obj, support, dy=0.0, half=(0.035, 0.035), check_first=0) -> dict:
        top = self.supports[support].copy()
        moves = int(support == "drawer_floor")
        if moves:  # the drawer's floor as it is when pulled to Q_GOAL, 1 cm short of its centre
            top = top + np.array([-Q_GOAL - 0.01, 0.0, 0.0], np.float32)
        return {"skill": PICK_PLACE, "object": obj, "target": top + np.array([0, dy, 0], np.float32),
                "half": np.asarray(half, np.float32), "moves": moves, "check_first": check_first}

    def _open(self) -> dict:
        return {"skill": OPEN_DRAWER, "object": HANDLE, "target": self.handle_closed, "half": np.zeros(2, np.float32),
                "moves": 0, "check_first": 0}

    def _on_plate(self, first, second) -> list[dict]:
        """Two objects on the left plate, one either side of its centre."""
        return [self._place(first, "plate_left", +TWO_PLACE_DY, (0.035, 0.03)),
                self._place(second, "plate_left", -TWO_PLACE_DY, (0.035, 0.03), check_first=1)]

    def _start(self, layout: dict) -> np.ndarray:
        """Object start centres: the layout's (x, y, support) entries, the rest parked."""
        out = self.park.copy()
        for obj, (x, y, support) in layout.items():
            z = 0.0 if support is None else float(self.supports[support][2])
            out[obj] = (x, y, z + self.half[obj, 2])
        return out

    def _layouts(self) -> dict:
        return {
            "libero_10": {SOUP: (0.37, -0.10, None), CHEESE: (0.37, 0.02, None), BUTTER: (0.37, 0.13, None)},
            "mugs": {WHITE_MUG: (0.37, 0.06, None), YELLOW_MUG: (0.37, -0.08, None), BUTTER: (0.44, -0.17, None)},
            "libero_object": {JUICE: (0.38, 0.08, None), CHOCO: (0.38, -0.06, None), CHEESE: (0.44, -0.17, None)},
            "libero_spatial": {BOWL_A: (0.36, 0.24, "box_top"), BOWL_B: (0.36, -0.26, "cabinet_top")},
            "libero_goal": {BOWL_A: (0.38, 0.06, None), CHEESE: (0.38, -0.08, None)},
        }

    @staticmethod
    def _swapped(layout: dict, a: int, b: int) -> dict:
        out = dict(layout)
        out[a], out[b] = layout[b], layout[a]
        return out

    def _variant(self, name, suite, layout, train_layout, rows, policy_rows=None, *, description="") -> Variant:
        rows = list(rows)
        n_stages = len(rows)
        rows = rows + rows[-1:] * (2 - n_stages)  # always two rows (same shapes for every variant)
        policy_rows = list(policy_rows or rows)
        policy_rows = policy_rows + policy_rows[-1:] * (2 - len(policy_rows))
        table = lambda rs: {k: np.stack([np.asarray(r[k]) for r in rs]) for k in rs[0]}
        start, train = self._start(layout), self._start(train_layout)
        train_points = np.concatenate([train, self.handle_closed[None]])
        moved = np.linalg.norm((start - train)[:, :2], axis=-1)
        return Variant(name, round(float(moved.max()), 4), variant_params(
            table(rows), n_stages=n_stages, time_limit=TIME_LIMITS[suite], train_objects=train_points,
            policy_task=table(policy_rows), start=start, **standin().get(name, {})), description)

    def make_variants(self) -> tuple[Variant, ...]:
        L = self._layouts()
        l10, mugs, obj, spatial, goal = (L[k] for k in ("libero_10", "mugs", "libero_object", "libero_spatial",
                                                        "libero_goal"))
        cheese_butter = self._on_plate(CHEESE, BUTTER)
        soup_cheese = self._on_plate(SOUP, CHEESE)
        mugs_rows = [self._place(WHITE_MUG, "plate_left"), self._place(YELLOW_MUG, "plate_right", check_first=1)]
        juice_rows = [self._place(JUICE, "basket_floor", half=(0.03, 0.025))]
        bowl_rows = [self._place(BOWL_A, "plate_right")]
        drawer_bowl = [self._open(), self._place(BOWL_A, "drawer_floor", half=(0.03, 0.035), check_first=1)]
        v = self._variant
        variants = (
            # The original (training) tasks, so the policy's drop can be measured.
            v("orig_libero_10_task_6", "libero_10", l10, l10, cheese_butter,
              description="original: put the cream cheese and the butter on the plate"),
            v("orig_libero_10_swap_4", "libero_10", l10, l10, soup_cheese,
              description="original: put the soup and the cream cheese on the plate"),
            v("orig_libero_10_task_7", "libero_10", mugs, mugs, mugs_rows,
              description="original: white mug on the left plate, yellow mug on the right plate"),
            v("orig_libero_object_task_7", "libero_object", obj, obj, juice_rows,
              description="original: put the orange juice in the basket"),
            v("orig_libero_spatial_task_6", "libero_spatial", spatial, spatial, bowl_rows,
              description="original: put the bowl on the box on the plate"),
            v("orig_libero_goal_task_1", "libero_goal", goal, goal, drawer_bowl,
              description="original: open the drawer and put the bowl in it"),
            # The ten perturbed tasks of the paper's Table A2 (tab:task-specifications).
            v("task_soup_butter", "libero_10", l10, l10, self._on_plate(SOUP, BUTTER), cheese_butter,
              description="task: the soup replaces the cream cheese (soup and butter on the plate)"),
            v("swap_soup_cheese", "libero_10", self._swapped(l10, SOUP, CHEESE), l10, soup_cheese,
              description="swap: soup and cream cheese exchange positions (both on the plate)"),
            v("swap_cheese_butter", "libero_10", self._swapped(l10, CHEESE, BUTTER), l10, cheese_butter,
              description="swap: cream cheese and butter exchange positions (both on the plate)"),
            v("task_mugs", "libero_10", mugs, mugs,
              [self._place(WHITE_MUG, "plate_right"), self._place(YELLOW_MUG, "plate_left", check_first=1)],
              mugs_rows, description="task: white mug on the right plate, yellow mug on the left"),
            v("swap_mugs", "libero_10", self._swapped(mugs, YELLOW_MUG, BUTTER), mugs, mugs_rows,
              description="swap: the yellow mug exchanges positions with the butter"),
            v("task_choco", "libero_object", obj, obj, [self._place(CHOCO, "basket_floor", half=(0.03, 0.025))],
              juice_rows, description="task: the chocolate pudding replaces the orange juice"),
            v("swap_juice", "libero_object", self._swapped(obj, JUICE, CHEESE), obj, juice_rows,
              description="swap: the orange juice exchanges positions with the cream cheese"),
            v("task_bowl", "libero_spatial", spatial, spatial, [self._place(BOWL_B, "plate_right")], bowl_rows,
              description="task: the bowl on the cabinet (not the one on the box) to the plate"),
            v("swap_bowl", "libero_spatial", self._swapped(spatial, BOWL_A, BOWL_B), spatial, bowl_rows,
              description="swap: the two bowls exchange positions (box <-> cabinet)"),
            v("task_drwr_cheese", "libero_goal", goal, goal,
              [self._open(), self._place(CHEESE, "drawer_floor", half=(0.03, 0.035), check_first=1)], drawer_bowl,
              description="task: open the drawer and put the cream cheese in it"),
        )
        if unknown := sorted(set(standin()) - {x.name for x in variants}):
            raise UserError(f"scripted_standin.toml: libero-pro.{unknown[0]}: not a libero-pro variant")
        return variants

    # ---- episode start ---------------------------------------------------------------------
    def reset(self, key: jax.Array, variant: dict) -> PhysicsInit:
        """Settled arm, drawer closed, every object at the variant's start plus a small jitter."""
        pos, quat = jittered_poses(key, variant["start"])
        qpos = set_free_bodies(jnp.asarray(self.qpos0), self.obj_qadr, pos, quat)
        qpos = qpos.at[self.drawer_qadr].set(0.0)
        return self.arm_state(qpos)

    # ---- observation ---------------------------------------------------------------------------
    def observe(self, sensordata: jax.Array) -> Obs:
        s = self.sensors
        pos = [sensordata[s[f"{n}_pos"]] for n in OBJECT_NAMES] + [sensordata[s["drawer_handle_pos"]]]
        vel = [sensordata[s[f"{n}_linvel"]] for n in OBJECT_NAMES] + [sensordata[s["drawer_handle_linvel"]]]
        return self.observation(sensordata, objects=jnp.stack(pos), object_vels=jnp.stack(vel),
                                joints=sensordata[s["drawer"]])

    # ---- task predicates -------------------------------------------------------------------
    def _obj(self, table, row):
        """Per-object static value (half extents, width) for the row's object (the handle: zeros)."""
        table = jnp.concatenate([jnp.asarray(table), jnp.zeros_like(jnp.asarray(table)[:1])])
        return table[row["object"]]

    def place_point(self, row, obs: Obs) -> jax.Array:
        """The row's place point; a drawer target follows the drawer's actual opening."""
        shift = (Q_GOAL - obs.joints[0]) * row["moves"]
        return row["target"] + jnp.array([1.0, 0.0, 0.0]) * shift

    def in_hand(self, obs: Obs, row) -> jax.Array:
        """Fingers closed on something as wide as the row's object, with that object between the pads."""
        return in_grip(obs, row["object"], self._obj(self.width, row))

    def in_target(self, obs: Obs, row) -> jax.Array:
        """The row's object lies inside its place region, low (resting on the support, not above it)."""
        o, target = obs.objects[row["object"]], self.place_point(row, obs)
        inside = jnp.all(jnp.abs(o[:2] - target[:2]) <= row["half"])
        low = o[2] < target[2] + self._obj(self.half, row)[2] + REST_TOL
        return inside & low

    def drawer_open(self, obs: Obs) -> jax.Array:
        return obs.joints[0] >= OPEN_MIN

    def holds(self, row, obs: Obs) -> jax.Array:
        """What a finished row leaves behind: the drawer open, or the object in its region."""
        return jnp.where(row["skill"] == OPEN_DRAWER, self.drawer_open(obs), self.in_target(obs, row))

    def row_done(self, row, obs: Obs) -> jax.Array:
        """The row's own success: it holds, the gripper has let go, and the hand is clear of it."""
        o = obs.objects[row["object"]]
        half = self._obj(self.half, row)
        released = jnp.sum(obs.fingers) > self._obj(self.width, row) + 0.01
        at_rest = jnp.linalg.norm(obs.object_vels[row["object"]]) < AT_REST
        clear = obs.tcp_pos[2] > o[2] + half[2] + HAND_CLEAR
        placed = released & at_rest & clear
        handle_clear = obs.tcp_pos[2] > obs.objects[HANDLE, 2] + HAND_CLEAR + 0.01
        return self.holds(row, obs) & jnp.where(row["skill"] == OPEN_DRAWER, handle_clear, placed)

    # No task memory (the base's memo): the success tests read only the observation.
    def stage_success(self, variant, row, memo, obs) -> jax.Array:
        """This stage is done, and (for a second stage) the first one still holds."""
        first = jax.tree.map(lambda x: x[0], variant["task"])
        return self.row_done(row, obs) & ((row["check_first"] == 0) | self.holds(first, obs))

    def undone_stage(self, variant, obs, stage) -> jax.Array:
        """Stage 0 when the current stage's success needs the first row to hold and it no longer
        does (the first mug off its plate, the drawer pushed shut), else ``stage``."""
        first = jax.tree.map(lambda x: x[0], variant["task"])
        undone = (stage > 0) & (stage_row(variant["task"], stage)["check_first"] == 1) & ~self.holds(first, obs)
        return jnp.where(undone, 0, stage).astype(jnp.int32)

    # ---- the expert ------------------------------------------------------------------------
    def _place_machine(self, ph: Phase, obs: Obs, est: jax.Array, row):
        """The pick-and-place machine for the row's object and place point."""
        half = self._obj(self.half, row)
        place = self.place_point(row, obs)
        release_pt = jnp.array([place[0], place[1], place[2] + half[2] + RELEASE_GAP])
        return pick_place_step(ph, obs, est[row["object"]], release_pt, obj=row["object"], half_z=half[2],
                               holding=self.in_hand(obs, row), placed=self.in_target(obs, row))

    def _drawer_machine(self, ph: Phase, obs: Obs, est: jax.Array, row):
        """Open the drawer: closed fingers down behind the handle bar, pull toward the robot, lift off."""
        tcp, q = obs.tcp_pos, obs.joints[0]
        hook = est[HANDLE] + jnp.array([HOOK_DX, 0.0, 0.0])
        above_hook = hook + jnp.array([0.0, 0.0, HOVER])
        # Where the hook point is once the drawer is at Q_GOAL (the handle moves by -q along x).
        open_hook = hook.at[0].add(q - Q_GOAL)
        p, timer = ph.phase, ph.timer
        nxt = jnp.select(
            [p == D_APPROACH, p == D_DESCEND, p == D_PULL],
            [jnp.where((jnp.linalg.norm(tcp[:2] - above_hook[:2]) < 0.008) & (tcp[2] < above_hook[2] + 0.02),
                       D_DESCEND, D_APPROACH),
             jnp.where(jnp.linalg.norm(tcp - hook) < 0.008, D_PULL, D_DESCEND),
             jnp.where(q >= Q_DONE, D_RETREAT, D_PULL)],
            D_RETREAT)
        # Slipped over the bar (the tcp ran ahead of the handle) or stuck: start again from above.
        failed = (p == D_PULL) & ((tcp[0] < hook[0] - 0.03) | (timer > PULL_TIMEOUT))
        nxt = jnp.where(failed, D_APPROACH, nxt)
        target = jnp.select([nxt == D_APPROACH, nxt == D_DESCEND, nxt == D_PULL],
                            [above_hook, hook, open_hook], hook + jnp.array([0.0, 0.0, HOVER]))
        return nxt, target, jnp.float32(1.0), failed

    def expert(self, ph: Phase, obs: Obs, objects_est: jax.Array, row):
        """The row's skill machine: pick-place (object and place point from the row) or drawer opening.

        ``objects_est`` is where the agent believes the objects (and the handle) are: the truth for
        the operator, a distorted belief for the policy. Returns the new phase, the tcp subgoal and the
        gripper command (0 open, 1 closed).
        """
        place = self._place_machine(ph, obs, objects_est, row)
        drawer = self._drawer_machine(ph, obs, objects_est, row)
        is_drawer = row["skill"] == OPEN_DRAWER
        nxt, target, grip, failed = jax.tree.map(lambda d, p: jnp.where(is_drawer, d, p), drawer, place)
        return ph.advance(nxt, failed), target, grip
