"""A user's policy in any framework (PyTorch, TensorFlow, a remote server): a plain Python callable.

``fn(observation) -> chunk`` takes the observation dictionary of a batch, NumPy arrays with a leading
batch axis (``tcp_pos``, ``tcp_quat``, ``fingers``, ``objects``, ``joints``, ``task``: the state the
JAX policies see, see :func:`saps_mjx.policies.base.features`), and returns an action chunk per
episode as a NumPy array ``(batch, chunk_len, 7)`` = (vx, vy, vz, wx, wy, wz, gripper 0 open .. 1
closed). It runs on the host through ``jax.pure_callback`` inside the same jitted controller as
every other policy, called only on the control steps where some episode of the batch replans, once,
with those episodes' observations (:meth:`HostFunctionPolicy.act`). On the host backend with
cameras on (``saps-mjx run ... --backend libero --camera``) the dictionary also holds each camera's
latest image, ``<camera>_image`` (batch, height, width, 3) uint8, e.g. ``agentview_image``.
"""

from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.core.faults import one_line
from saps_mjx.policies.base import ChunkPolicy, chunk_agreement, features
from saps_mjx.policies.learned import LearnedPolicyParams, LearnedState
from saps_mjx.scenes.base import Obs, stage_row
from saps_mjx.core.errors import UserError


class HostInputs:
    """What a host backend hands its host policy beside the jitted step: each slot's latest camera
    images (slot -> {"<camera>_image": array}; they stay on the host, in the batch's slot order) and
    which slots hold an episode (the others are padding, which the callable never sees; None: every
    slot). One per rollout, given to the policy by :meth:`HostFunctionPolicy.take_host_inputs`."""

    def __init__(self):
        self.frames: dict[int, dict] = {}
        self.live_slots: np.ndarray | None = None
        self.fault_slots: np.ndarray | None = None  # the slots of the last refused answer (see take_fault_slots)

    def set_frame(self, slot: int, images: dict) -> None:
        self.frames[int(slot)] = images

    def set_live_slots(self, mask) -> None:
        self.live_slots = None if mask is None else np.asarray(mask, bool)

    def take_fault_slots(self) -> np.ndarray | None:
        """The slots whose episodes the last refused answer was for (None: no answer was refused), once:
        the error itself crosses the jitted step as text, so the rollout learns the slots here."""
        slots, self.fault_slots = self.fault_slots, None
        return slots


def observation_dict(obs: Obs, row: dict) -> dict:
    """What the host callable sees of one episode (batched by vmap)."""
    return {"tcp_pos": obs.tcp_pos, "tcp_quat": obs.tcp_quat, "fingers": obs.fingers, "objects": obs.objects,
            "joints": obs.joints, "task": features(obs, row)}


class HostFunctionPolicy(ChunkPolicy):
    """``fn(observation dict) -> (batch, chunk_len, 7)`` on the host, in chunks (see the module docstring)."""

    Params = LearnedPolicyParams
    fn = staticmethod(lambda observation: np.zeros((len(observation["tcp_pos"]), 10, 7)))
    chunk_len = 10
    host_inputs: HostInputs | None = None  # none off the host backend: no images, every slot live

    def take_host_inputs(self, inputs: HostInputs) -> None:
        """Read camera images and the live slots from ``inputs`` (the host backend's rollout fills it)."""
        self.host_inputs = inputs

    def init(self, params: LearnedPolicyParams, key, obs: Obs, variant: dict) -> LearnedState:
        return LearnedState.start(self.chunk_len, params.exec_steps)

    def plan(self, params: LearnedPolicyParams, state: LearnedState, obs: Obs, key, variant: dict,
             stage) -> LearnedState:
        shape = jax.ShapeDtypeStruct((self.chunk_len, 7), jnp.float32)
        call = lambda o: self.answer(o, np.arange(batch_size(o)))
        chunk = jax.pure_callback(call, shape, observation_dict(obs, stage_row(variant["task"], stage)),
                                  vmap_method="expand_dims")
        return state.planned(chunk, stage)

    def act(self, params: LearnedPolicyParams, state: LearnedState, obs: Obs, key, variant: dict, stage):
        """:meth:`ChunkPolicy.act` without its ``lax.cond``: under the controller's vmap a cond on each
        episode's replan flag becomes a select that runs both branches, so ``fn`` would run at every
        step. Here the callback gets the flags, calls ``fn`` only on steps where some episode replans
        and only with those episodes, and keeps the other episodes' chunks (the same result)."""
        replan = (state.index >= params.exec_steps) | (self.planned_stage(state) != stage)
        shape = jax.ShapeDtypeStruct((self.chunk_len, 7), jnp.float32)
        observation = observation_dict(obs, stage_row(variant["task"], stage))
        chunk = jax.pure_callback(self.call_replanning, shape, replan, state.chunk, observation,
                                  vmap_method="expand_dims")
        new = state.planned(chunk, stage).replace(agreement=chunk_agreement(state.chunk, state.index, chunk))
        state = jax.tree.map(lambda n, o: jnp.where(replan, n, o), new, state)
        return state.replace(index=state.index + 1), state.chunk[state.index]

    def call_replanning(self, replan, old_chunks, observation) -> np.ndarray:
        """The batch's chunks: ``fn``'s for the episodes that replan, the old ones for the others."""
        replan = np.asarray(replan, bool).reshape(-1)
        inputs = self.host_inputs or HostInputs()
        live, frames = inputs.live_slots, inputs.frames
        if live is not None and len(live) == len(replan):
            replan = replan & live
        out = np.array(old_chunks, np.float32).reshape(-1, self.chunk_len, 7)
        out = np.broadcast_to(out, (len(replan), *out.shape[1:])).copy()
        if replan.any():
            mine = {k: np.broadcast_to(np.asarray(v), (len(replan), *np.shape(v)[1:]))[replan]
                    for k, v in observation.items()}
            if frames:  # slots without an environment (the batch's padding) get blank images
                blank = {k: np.zeros_like(v) for k, v in next(iter(frames.values())).items()}
                views = [frames.get(int(s), blank) for s in np.flatnonzero(replan)]
                mine.update({k: np.stack([v[k] for v in views]) for k in blank})
            out[replan] = self.answer(mine, np.flatnonzero(replan))
        return out if len(out) > 1 or np.ndim(old_chunks) == 3 else out[0]  # unbatched: no leading axis

    def answer(self, observation: dict, slots: np.ndarray) -> np.ndarray:
        """``fn``'s checked chunks for the observations of ``slots`` (the batch's rows). An exception it
        raises, or an answer :func:`checked_chunks` refuses, becomes one :class:`HostPolicyError` naming
        the policy, and the slots of the episodes it was for go to the host inputs."""
        try:
            return checked_chunks(self.name, self.fn(observation), len(slots), self.chunk_len)
        except HostPolicyError as exc:
            error, hit = exc, slots[exc.rows]
        except Exception as exc:  # anything a user's code raises: its episodes cannot go on
            error, hit = HostPolicyError(f"policy {self.name!r}: raised {one_line(exc)}"), slots
        (self.host_inputs or HostInputs()).fault_slots = hit
        raise error


class HostPolicyError(ValueError):
    """A host callable's answer that cannot be run: its message is the whole story (one line);
    ``rows``: which of the observations it was for the answer failed."""

    def __init__(self, message: str, rows=slice(None)):
        super().__init__(message)
        self.rows = rows


def _not_a_checked_answer(record: logging.LogRecord) -> bool:
    return not (record.exc_info and isinstance(record.exc_info[1], HostPolicyError))


# JAX logs every error raised inside a callback with its traceback before re-raising it; the checks
# below say all there is in one line, which the command line prints, so only theirs are not logged.
logging.getLogger("jax._src.callback").addFilter(_not_a_checked_answer)


def batch_size(observation: dict) -> int:
    """Episodes in an observation dictionary (1 when it has no batch axis)."""
    tcp = np.asarray(observation["tcp_pos"])
    return 1 if tcp.ndim == 1 else len(tcp)


def checked_chunks(name: str, chunks, n: int, chunk_len: int) -> np.ndarray:
    """A host callable's answer for ``n`` episodes as ``(n, chunk_len, 7)`` float32, or a one-line
    ValueError naming the policy: a wrong shape or a NaN action would otherwise run on as garbage
    (a NaN target stalls the arm, and the episode reads as an ordinary failure)."""
    out = np.asarray(chunks, np.float32)
    if out.shape != (n, chunk_len, 7) and not (n == 1 and out.shape == (chunk_len, 7)):
        raise HostPolicyError(f"policy {name!r}: returned shape {out.shape} for {n} observation(s); a host policy "
                              f"returns (episodes, {chunk_len}, 7) action chunks")
    out = out.reshape(n, chunk_len, 7)
    bad = ~np.isfinite(out).all(axis=(1, 2))
    if bad.any():
        raise HostPolicyError(f"policy {name!r}: returned NaN or infinite actions for {int(bad.sum())} of {n} "
                              "observation(s)", rows=np.flatnonzero(bad))
    return out


def host_policy(name: str, fn, chunk_len: int = 10) -> type[HostFunctionPolicy]:
    """The policy class that runs the host callable ``fn`` as ``name``."""
    if not callable(fn):
        raise UserError(f"policy {name!r}: fn must be callable, got {type(fn).__name__}")
    return type(f"HostFunctionPolicy_{name}", (HostFunctionPolicy,),
                {"name": name, "fn": staticmethod(fn), "chunk_len": int(chunk_len)})
