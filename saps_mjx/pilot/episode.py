"""One pilot episode: the study's controller on the C engine, stepped one control step at a time
with the person's command."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.sim.study import Study
from saps_mjx.core.errors import UserError
from saps_mjx.pilot.operator import ExternalOperator, ExternalParams, WatchOperator

def method_of(study: Study, label: str):
    """The study's method labelled ``label``; a one-line ValueError names the choices."""
    by_label = {m.display: m for m in study.methods}
    if label not in by_label:
        raise UserError(f"method: unknown method {label!r} in study {study.name!r}; "
                        f"choose from {', '.join(by_label)}")
    return by_label[label]


def pilot_study(study: Study, method: str, variant: str, episode: int) -> Study:
    """``study`` narrowed to one method and one variant, with room for ``episode``; validated."""
    from saps_mjx.scenes import get_scene

    spec = method_of(study, method)
    names = [v.name for v in get_scene(study.scene).variants]
    if variant not in names:
        raise UserError(f"variant: scene {study.scene!r} has no variant {variant!r}; choose from {', '.join(names)}")
    if isinstance(episode, bool) or not isinstance(episode, int) or not 0 <= episode < 2**31 - 1:
        raise UserError(f"episode: must be an integer in [0, 2^31 - 1), got {episode!r}")
    return study.replace(methods=(spec,), variants=(variant,), episodes=max(study.episodes, episode + 1)).validated()


@dataclasses.dataclass
class Step:
    """One control step as the person drove it."""

    step: int
    time_s: float                # the step's start, s since the episode began
    command: np.ndarray          # (7,) the person's command (float32)
    active: bool                 # the controller counted the person active (||cmd[:6]|| > eps, episode live)
    alpha: float                 # the executed policy weight
    action: np.ndarray           # (7,) the executed action
    policy_action: np.ndarray    # (7,) what the policy proposed
    stage: int
    done: bool
    success: bool
    diverged: bool
    physics: np.ndarray          # full physics state after the step's control (mjSTATE_FULLPHYSICS)
    # watch and flag only (None otherwise): the person held the flag; the gripper, objects, the
    # expert machine's subgoal and its gripper command when the step began (WatchOperator)
    flag: bool | None = None
    tcp: np.ndarray | None = None
    objects: np.ndarray | None = None
    subgoal: np.ndarray | None = None
    grip: float | None = None


class PilotEpisode:
    """One episode of ``study`` under ``method``, stepped one control step at a time with the human's
    command given to :meth:`step`. Close it (or use ``with``) when done: it holds a thread pool."""

    def __init__(self, study: Study, method: str, variant: str, episode: int, watch: bool = False):
        """``watch``: a watch-and-flag episode (``method`` must be the policy alone; see the module
        docstring), stepped by :meth:`step` with a zero command and the person's ``flag``."""
        from saps_mjx.backends.mujoco_backend import EngineRollout
        from saps_mjx.sim.controller import Controller
        from saps_mjx.rollout.grid import build_cells, chunk_specs
        from saps_mjx.rollout.setup import kept_controller, set_up_study

        self.given_study = study  # what a trace folder records: every cell of a session is drawn from it
        self.study = pilot_study(study, method, variant, episode)
        if watch and self.study.methods[0].name != "policy":
            raise UserError(f"method: a watch-and-flag episode shows the policy alone; {method!r} is "
                            f"{self.study.methods[0].name!r}")
        self.method, self.variant, self.episode, self.watch = method, variant, episode, watch
        setup = set_up_study(self.study, backend="mujoco")
        self.setup, self.scene = setup, setup.scene
        self.horizon = setup.horizon
        operator = WatchOperator if watch else ExternalOperator
        policy, max_steps = setup.controller.policy, setup.controller.max_steps
        # one controller for every episode of this policy and operator, so that its programs are compiled once
        build = lambda: Controller(setup.scene, policy, operator(setup.scene), max_steps=max_steps)
        self.controller = kept_controller((setup.scene, policy, operator), ("pilot", max_steps), build)
        cells, _ = build_cells(self.study, setup.scene)
        specs = chunk_specs(cells, self.study.seed, self.study.episodes, 0, 1, self.study.episodes,
                            self.study.population, flat=np.array([episode]))
        specs = specs.replace(operator=ExternalParams(always_active=jnp.zeros(1, bool)))
        # The batched runs' programs and slot layout (its never-used tail slots included), so the
        # numbers are those of a batched run of this episode.
        self.engine = EngineRollout(setup.backend, self.controller, self.horizon)
        self.slots = self.engine.prepare(specs, np.arange(1))
        n = len(self.slots.ids)
        self.buffers = (np.empty((n, self.scene.n_substeps, setup.backend.nstate)),
                        np.empty((n, self.scene.n_substeps, self.scene.model.nsensordata)))
        self.steps: list[Step] = []
        self.warm_up()

    def warm_up(self) -> None:
        """Compile the step and finish programs now (their results are dropped: they are pure), so
        that the first step a person drives is not held up by compilation."""
        p, slots = self.engine.programs, self.slots
        sensors = jnp.asarray(slots.sensors, jnp.float32)
        jax.block_until_ready((p["step"](slots.specs, slots.state, sensors),
                               p["finish"](slots.specs, slots.state, sensors)))

    @property
    def n_steps(self) -> int:
        return int(self.slots.steps[0])

    @property
    def finished(self) -> bool:
        """The episode ended (success, failure, time limit, divergence) or the horizon was reached."""
        return bool(self.slots.done[0]) or self.n_steps >= self.horizon

    @property
    def physics(self) -> np.ndarray:
        """The current full physics state (what a frame shows now)."""
        return np.array(self.slots.physics[0])

    @property
    def tcp_pos(self) -> np.ndarray:
        """Where the end effector is now, as the controller observes it."""
        return np.asarray(self.scene.observe(jnp.asarray(self.slots.sensors[0], jnp.float32)).tcp_pos)

    @property
    def time_left_s(self) -> float:
        limit = min(int(self.slots.specs.variant["time_limit"][0]), self.horizon)
        return max(limit - self.n_steps, 0) * self.scene.ctrl_dt

    def step(self, command, flag: bool | None = None) -> Step:
        """One control step with the person's 7-D ``command``; refused once :attr:`finished`. In a
        watch episode ``flag`` (required) is whether the person holds the flag: the step records it
        with what the operator model judges (:class:`WatchOperator`)."""
        if self.watch != (flag is not None):
            raise UserError("flag: a watch-and-flag episode takes a flag with each step, and only it")
        command = np.asarray(command, np.float32)
        if command.shape != (7,) or not np.isfinite(command).all():
            raise UserError(f"command: must be 7 finite numbers, got {command!r}")
        if self.finished:
            raise UserError("command: the episode has ended; start another")
        slots, p = self.slots, self.engine.programs
        commands = np.zeros((len(slots.ids), 7), np.float32)
        commands[0] = command
        slots.state = slots.state.replace(operator=slots.state.operator.replace(command=jnp.asarray(commands)))
        active_before = int(slots.state.metrics.active_steps[0])
        t = self.n_steps
        slots.state, controls = p["step"](slots.specs, slots.state, jnp.asarray(slots.sensors, jnp.float32))
        slots.steps[0] += 1
        slots.done = np.array(slots.state.metrics.done)
        live = np.zeros(len(slots.ids), bool)
        live[0] = not slots.done[0]
        self.engine.step_live(slots, live, np.asarray(controls, np.float64), self.buffers)
        state = jax.tree.map(lambda x: np.asarray(x[0]), slots.state)
        n_stages = int(slots.specs.variant["n_stages"][0])
        record = Step(step=t, time_s=t * self.scene.ctrl_dt, command=command,
                      active=int(state.metrics.active_steps) > active_before, alpha=float(state.last_alpha),
                      action=np.array(state.last_action, np.float32),
                      policy_action=np.array(state.operator.policy_action, np.float32),
                      stage=int(state.task.stage), done=bool(state.metrics.done),
                      success=bool(state.task.stage >= n_stages) and not bool(state.metrics.diverged),
                      diverged=bool(state.metrics.diverged), physics=self.physics)
        if self.watch:
            op = state.operator
            record = dataclasses.replace(record, flag=bool(flag), tcp=np.array(op.tcp, np.float32),
                                         objects=np.array(op.objects, np.float32),
                                         subgoal=np.array(op.subgoal, np.float32), grip=float(op.grip))
        self.steps.append(record)
        return record

    def result(self) -> dict:
        """The episode's results as a study reports them (success, completion time, intervention...)."""
        out = jax.device_get(self.engine.programs["finish"](self.slots.specs, self.slots.state,
                                                            jnp.asarray(self.slots.sensors, jnp.float32)))
        return {k: np.asarray(v)[0].item() for k, v in out.items()}

    def close(self) -> None:
        """Give back the physics thread pool (again is fine)."""
        if self.setup is not None:
            self.setup.close()
            self.setup = None

    def __enter__(self) -> "PilotEpisode":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


