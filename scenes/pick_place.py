"""LIBERO-style pick-and-place: put the cream-cheese box in the basket.

Mirrors the SAPS paper's distance-perturbation study (Appendix, "Distance-Based Perturbation Task
Setup for LIBERO"): the box starts at its nominal (training) position or at one of nine offsets
whose |dX|, |dY| pairs are the paper's Table A1 (read from ``saps_mjx/data/saps_paper_results.toml``,
``[setup.distance_offsets]``). The paper gives magnitudes only; the signs chosen here keep every start
within the arm's comfortable reach and on the side of the table away from the basket (dY < 0), so a
larger offset also means a longer carry:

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

from saps_mjx.core.paper_data import paper_setup
from saps_mjx.scenes.arm import in_grip
from saps_mjx.scenes.base import (ASSETS, Obs, Phase, PhysicsInit, Scene, Variant, jittered_poses, register_scene,
                         set_free_bodies, variant_params)
from saps_mjx.scenes.pick_place_machine import pick_place_step

# The signs of dX (a choice, documented above; dY is always negative), one per offset of the paper's table.
DX_SIGNS = (+1, -1, +1, +1, +1, -1, +1, +1, -1)


def paper_offsets() -> tuple[tuple[float, float, float], ...]:
    """(dX, dY, the paper's rounded distance label) per offset: the paper's |dX|, |dY| with
    :data:`DX_SIGNS` (read from the paper's data when the scene is built, not at import)."""
    return tuple((sign * abs_dx, -abs_dy, label)
                 for sign, (abs_dx, abs_dy, label) in zip(DX_SIGNS, paper_setup("distance_offsets"), strict=True))


TIME_LIMIT = 240      # control steps (12 s at 20 Hz)
RELEASE_Z = 0.045     # tcp height at release: the box bottom ~1 cm above the basket floor


@register_scene("pick")
class PickPlaceScene(Scene):
    """The pick-and-place scene; see the module docstring for the layout and variants."""

    name = "pick"
    description = "LIBERO-style: pick the cream-cheese box and place it in the basket"
    asset = os.path.join(ASSETS, "pick_place.xml")

    def read_model(self, m) -> None:
        obj_body = m.body("object")
        self.obj_qadr = int(m.jnt_qposadr[m.body_jntadr[obj_body.id]])
        self.obj_half = np.array(m.geom("object").size, dtype=np.float32)
        self.obj_width = float(2 * self.obj_half[0])  # across the fingers (x)
        self.nominal_obj = np.array(obj_body.pos, dtype=np.float32)
        floor = m.geom("basket_floor")
        self.basket_pos = np.array(m.body("basket").pos, dtype=np.float32)
        self.basket_half = np.array(floor.size[:2], dtype=np.float32)
        self.basket_floor_top = float(floor.pos[2] + floor.size[2])

    # ---- variants -------------------------------------------------------------------------
    def _params(self, offset) -> dict:
        # One stage: the box (object 0) into the basket. The policy remembers the nominal position.
        return variant_params({"object": [0]}, n_stages=1, time_limit=TIME_LIMIT,
                              train_objects=self.nominal_obj[None], offset=np.asarray(offset, np.float32))

    def make_variants(self) -> tuple[Variant, ...]:
        out = [Variant("nominal", 0.0, self._params(np.zeros(3)), "training position")]
        for dx, dy, label in paper_offsets():
            d = math.hypot(dx, dy)
            out.append(Variant(
                f"d{label:.2f}_dx{dx:+.2f}_dy{dy:+.2f}", round(d, 4), self._params([dx, dy, 0.0]),
                f"box moved by dX={dx:+.2f}, dY={dy:+.2f} m (paper label {label:.2f} m)"))
        return tuple(out)

    # ---- episode start and observation -----------------------------------------------------
    def reset(self, key: jax.Array, variant: dict) -> PhysicsInit:
        """Initial physics state: settled arm, box at nominal + offset + small jitter."""
        pos, quat = jittered_poses(key, (jnp.asarray(self.nominal_obj) + variant["offset"])[None])
        return self.arm_state(set_free_bodies(jnp.asarray(self.qpos0), [self.obj_qadr], pos, quat))

    def observe(self, sensordata: jax.Array) -> Obs:
        s = self.sensors
        return self.observation(sensordata, objects=sensordata[s["object_pos"]][None],
                                object_vels=sensordata[s["object_linvel"]][None])

    # ---- the task -------------------------------------------------------------------------
    def in_hand(self, obs: Obs) -> jax.Array:
        """Fingers closed on something box-wide, with the box between the pads."""
        return in_grip(obs, 0, self.obj_width)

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

    # One stage, and no task memory (the base's memo): the test reads only the observation.
    def stage_success(self, variant, row, memo, obs):
        return self.success(obs)

    def expert(self, ph: Phase, obs: Obs, objects_est: jax.Array, row=None):
        """The pick-and-place machine (:mod:`saps_mjx.scenes.pick_place_machine`) from the box to the basket."""
        place = jnp.asarray(self.basket_pos)
        release_pt = jnp.array([place[0], place[1], RELEASE_Z])
        nxt, target, grip, failed = pick_place_step(ph, obs, objects_est[0], release_pt, obj=0,
                                                    half_z=self.obj_half[2], holding=self.in_hand(obs),
                                                    placed=self.in_basket(obs))
        return ph.advance(nxt, failed), target, grip
