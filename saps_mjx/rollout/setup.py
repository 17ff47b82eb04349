"""One rollout set-up: scene + backend + controller (policy, operator, arbitration) + horizon.

``saps-mjx run``, ``sweep``, ``bench``, ``render`` and policy training all build what they roll out
here, so a scene, a backend, a policy or an operator is wired in one place only.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

from saps_mjx.operators import get_operator
from saps_mjx.backends import Backend, make_backend
from saps_mjx.sim.controller import Controller
from saps_mjx.policies import get_policy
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


def set_up(scene_name: str, *, policy: str = "scripted", operator: str = "goal-directed",
           backend: str | Backend | BackendChoice = "auto", variants=None, horizon: int | None = None,
           time_limit_scale: float = 1.0) -> RolloutSetup:
    """Build the set-up by names; ``backend`` may also be a ready :class:`Backend` (of this scene), or a
    :class:`BackendChoice` of one."""
    scene = get_scene(scene_name)
    be = make_backend(backend, scene)
    controller = Controller(scene, get_policy(policy, scene), get_operator(operator, scene),
                            max_steps=scaled_limit(scene.horizon, time_limit_scale))
    return RolloutSetup(scene, be, controller, horizon or horizon_for(scene, variants, time_limit_scale))


def set_up_study(study: Study, backend: str | Backend | BackendChoice = "auto") -> RolloutSetup:
    return set_up(study.scene, policy=study.policy, operator=study.operator, backend=backend,
                  variants=study.variants, time_limit_scale=study.time_limit_scale)
