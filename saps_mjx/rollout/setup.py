"""One rollout set-up: scene + backend + controller (policy, operator, arbitration) + horizon.

``saps-mjx run``, ``sweep``, ``bench``, ``render`` and policy training all build what they roll out
here, so a scene, a backend, a policy or an operator is wired in one place only.
"""

from __future__ import annotations

import collections
import dataclasses
import threading
import time
from typing import Any, Callable

from saps_mjx.operators import OPERATORS, get_operator
from saps_mjx.backends import Backend, make_backend
from saps_mjx.core import registry
from saps_mjx.sim.controller import Controller
from saps_mjx.policies import POLICIES, HostFunctionPolicy, LearnedPolicy, get_policy
from saps_mjx.core.run_settings import BackendChoice
from saps_mjx.sim.study import Study
from saps_mjx.scenes import get_scene


@dataclasses.dataclass
class RolloutSetup:
    """What a batch of EpisodeSpecs is rolled out with; close it (or use ``with``) when done."""

    scene: Any
    backend: Backend
    controller: Controller
    horizon: int  # control steps of the scan (the longest time limit among the chosen variants)

    def rollout(self) -> Callable:
        """The backend's ``specs -> results`` function (not compiled yet)."""
        return self.backend.make_rollout(self.controller, horizon=self.horizon)

    def compile(self, specs) -> tuple[Callable, float]:
        """The rollout compiled for the batch shape of ``specs`` (placed), and the seconds it took."""
        t0 = time.perf_counter()
        compiled = self.backend.compile(self.rollout(), self.backend.place(specs))
        return compiled, time.perf_counter() - t0

    def close(self) -> None:
        self.backend.close()

    def __enter__(self) -> "RolloutSetup":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def scaled_limit(steps, time_limit_scale: float = 1.0) -> int:
    """A step limit times a study's ``time_limit_scale`` (whole control steps)."""
    return int(round(int(steps) * time_limit_scale))


def horizon_for(scene, variant_names=None, time_limit_scale: float = 1.0) -> int:
    """The scan length: the longest (scaled) time limit among the chosen variants (at most the scene's)."""
    variants = scene.select_variants(variant_names)
    return min(scaled_limit(scene.horizon, time_limit_scale),
               max(scaled_limit(v.params["time_limit"], time_limit_scale) for v in variants))


# Controllers kept between set-ups of the same scene, policy, operator and step limit, so that their
# jitted programs are traced and compiled once per process (backends/slots.py): most of a short
# study's time is tracing and compiling. A choice: room for the few structures a process alternates between.
KEPT_CONTROLLERS = 16
# Policies whose instance is more than its class and scene: a learned policy's weights are read from
# a file that training may rewrite, and a host policy is handed each rollout's inputs.
REBUILT_POLICIES = (LearnedPolicy, HostFunctionPolicy)
_kept: collections.OrderedDict = collections.OrderedDict()
_kept_lock = threading.Lock()


def controller_for(scene, policy: str, operator: str, max_steps: int) -> Controller:
    """The controller of ``scene`` with these policy, operator and step limit: one kept from an earlier
    set-up (:func:`kept_controller`), else a new one for a policy in :data:`REBUILT_POLICIES`."""
    policy_class = POLICIES.get(policy)
    build = lambda: Controller(scene, get_policy(policy, scene), get_operator(operator, scene), max_steps=max_steps)
    if not isinstance(policy_class, type) or issubclass(policy_class, REBUILT_POLICIES):
        return build()
    return kept_controller((scene, policy_class, OPERATORS.get(operator)), (policy, operator, max_steps), build)


def kept_controller(parts: tuple, names: tuple, build: Callable[[], Controller]) -> Controller:
    """The controller ``build()`` made for the same ``parts`` (the very objects it is built from) and
    ``names`` (its other settings) while no registry has changed since, else a new one, kept
    (:data:`KEPT_CONTROLLERS`)."""
    key = names + (registry.changes(),) + tuple(id(part) for part in parts)
    with _kept_lock:
        kept = _kept.get(key)
        if kept is not None and all(a is b for a, b in zip(kept[0], parts)):  # the same objects, not ids reused
            _kept.move_to_end(key)
            return kept[1]
    controller = build()
    with _kept_lock:
        _kept[key] = (parts, controller)  # the parts held too, so that their ids stay theirs
        while len(_kept) > KEPT_CONTROLLERS:
            _kept.popitem(last=False)
    return controller


def set_up(scene_name: str, *, policy: str = "scripted", operator: str = "goal-directed",
           backend: str | Backend | BackendChoice = "auto", variants=None, horizon: int | None = None,
           time_limit_scale: float = 1.0) -> RolloutSetup:
    """Build the set-up by names; ``backend`` may also be a ready :class:`Backend` (of this scene), or a
    :class:`BackendChoice` of one."""
    scene = get_scene(scene_name)
    be = make_backend(backend, scene)
    controller = controller_for(scene, policy, operator, scaled_limit(scene.horizon, time_limit_scale))
    return RolloutSetup(scene, be, controller, horizon or horizon_for(scene, variants, time_limit_scale))


def set_up_study(study: Study, backend: str | Backend | BackendChoice = "auto") -> RolloutSetup:
    return set_up(study.scene, policy=study.policy, operator=study.operator, backend=backend,
                  variants=study.variants, time_limit_scale=study.time_limit_scale)
