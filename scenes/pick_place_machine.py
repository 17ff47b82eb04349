"""The pick-and-place subgoal machine of the pick and LIBERO-PRO scenes' experts.

Phases: approach (above the grasp point, without climbing back up when already lower), descend,
grasp (keep closing for ``GRASP_STEPS``), lift (to ``CARRY_Z``), transport (above the place point),
lower (to the release point), release (open for ``RELEASE_STEPS``), retreat. A drop while carrying,
or an object neither in hand nor placed well after the release, counts as a failure and restarts
the approach. The scene says what differs: where to grasp (its belief), where to release, which
object, and its own in-hand and placed tests.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from saps_mjx.scenes.base import Obs, Phase

APPROACH, DESCEND, GRASP, LIFT, TRANSPORT, LOWER, RELEASE, RETREAT = range(8)

# Geometry (metres; the tcp is the point between the finger pads) and timers (control steps).
HOVER = 0.10          # approach height above the grasp point
CARRY_Z = 0.15        # tcp height while carrying
GRASP_STEPS = 8       # steps the expert keeps closing before it lifts
RELEASE_STEPS = 6     # steps it keeps open before it retreats
DROP_GRACE_STEPS = 3  # a choice: steps into a carry before an empty hand counts as a drop
LOST_GRACE_STEPS = 10  # a choice: steps after the release before an unplaced object counts as lost
LIFTED = 0.015        # object bottom this far above the table: off the table (someone lifted it)


def pick_place_step(ph: Phase, obs: Obs, grasp_pt: jax.Array, release_pt: jax.Array, *, obj, half_z,
                    holding: jax.Array, placed: jax.Array):
    """One step of the machine.

    ``grasp_pt`` is the believed object centre, ``release_pt`` the tcp point at which to open (the
    transport goes above it at ``CARRY_Z``); ``obj`` indexes the object in ``obs.objects`` and
    ``half_z`` is its half height; ``holding`` and ``placed`` are the scene's in-hand and in-target
    tests on the true state. Returns the next phase, the tcp subgoal, the gripper command (0 open,
    1 closed) and whether this step counts as a failed attempt; :meth:`Phase.advance` takes the
    phase and the failure.
    """
    tcp = obs.tcp_pos
    above_obj = grasp_pt + jnp.array([0.0, 0.0, HOVER])
    # Align over the object without climbing back to the hover height if already lower (but clear
    # of its top): what a person steering a descending robot does.
    approach = above_obj.at[2].set(jnp.clip(tcp[2], grasp_pt[2] + 0.04, above_obj[2]))
    above_place = jnp.array([release_pt[0], release_pt[1], CARRY_Z])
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
    dropped = carrying & (timer > DROP_GRACE_STEPS) & ~holding
    lost = (p == RETREAT) & (timer > LOST_GRACE_STEPS) & ~placed & ~holding
    failed = dropped | lost
    nxt = jnp.where(failed, APPROACH, nxt)
    # Someone else (the operator) got the object into the hand: carry on from there.
    lifted = obs.objects[obj, 2] > half_z + LIFTED
    nxt = jnp.where(((p == APPROACH) | (p == DESCEND)) & holding & lifted, LIFT, nxt)

    target = jnp.select(
        [nxt == APPROACH, nxt == DESCEND, nxt == GRASP, nxt == LIFT, nxt == TRANSPORT, nxt == LOWER,
         nxt == RELEASE],
        [approach, grasp_pt, grasp_pt, jnp.array([tcp[0], tcp[1], CARRY_Z]), above_place, release_pt,
         release_pt],
        above_place)
    closed = (nxt == GRASP) | (nxt == LIFT) | (nxt == TRANSPORT) | (nxt == LOWER)
    return nxt, target, closed.astype(jnp.float32), failed
