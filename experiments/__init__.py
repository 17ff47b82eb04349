"""The studies that ship with saps-mjx, in one registry: ``saps-mjx run NAME`` runs one.

Each benchmark's studies live beside its scene's documentation (``libero_distance.py`` for the pick scene,
``libero_pro.py``, ``calvin.py``; studies across scenes, such as ``rules.py``'s comparison of arbitration rules,
in their own module); this module registers them all. Add a study: write a
:class:`~saps_mjx.sim.study.Study` and ``STUDIES.register(name, study)`` (here, or from your own code).

The registry is filled on its first use (:func:`get_study`, or ``STUDIES`` taken from this module), not
at import: building the studies reads the shipped calibrations and the paper's data and sets their
scenes up, which importing the package must not do.
"""

import threading

from saps_mjx.analyses.decision_map import MapAxis
from saps_mjx.core.registry import Registry
from saps_mjx.sim.study import Study

_built: list[Registry[Study]] = []  # the registry once built (one per process)
_building = threading.RLock()  # two threads' first lookups build it once, and share it


def _registry() -> Registry[Study]:
    """Every built-in study, in the order ``saps-mjx list`` shows them; built on the first call."""
    with _building:
        if not _built:
            from saps_mjx.experiments import calvin, libero_distance, libero_pro, libero_real, rules, steerability

            studies: Registry[Study] = Registry("study")
            for module in (libero_distance, libero_pro, calvin, rules, libero_real, steerability):
                for name, study in module.STUDIES.items():
                    studies.register(name, study)
            _built.append(studies)
    return _built[0]


def __getattr__(name: str):
    """``STUDIES``: the registry, filled on first use."""
    if name == "STUDIES":
        return _registry()
    raise AttributeError(f"module 'saps_mjx.experiments' has no attribute {name!r}")

DEFAULT_STUDY = "libero-distance"

# The parameters a study's answer may rest on that none of its inputs fixes, mapped by ``saps-mjx run``
# (saps_mjx.analyses.decision_map). The paper never probed pi0.5, so its steerability is unknown: the range runs
# from the unsteerable stand-in (0) through the hand-set 0.06 m to the 0.18 m fitted to the distance
# study's shared-autonomy cells, and a little beyond.
STEERABILITY = MapAxis("policy.near_sight_m", (0.0, 0.06, 0.12, 0.18, 0.24),
                       source="0 = unsteerable, 0.06 m hand-set, 0.18 m fitted to the distance study's "
                              "shared-autonomy cells; pi0.5 was never probed",
                       fixed_by="a hand-over probe of your own policy (saps-mjx probe)")
# For the goal-choice stand-in and the operator who lets go: the proximity sensitivity (unprobed for
# pi0.5) and the release speed (no watch-and-flag pilot of the paper's operator exists).
PROXIMITY = MapAxis("policy.proximity_per_m", (5.0, 20.0, 55.0, 150.0),
                    source="5/m: 10 cm nearer barely shifts the odds; 55/m the default (2 cm nearer wins at an "
                           "even prior); 150/m a hand-over at 1-2 cm flips even a confident choice",
                    fixed_by="a hand-over probe of your own policy (saps-mjx probe)")
RELEASE = MapAxis("operator.release_speed", (0.01, 0.02, 0.04),
                  source="half to twice the default 0.02 m/s (the operator's own stall speed)",
                  fixed_by="a watch-and-flag pilot (saps-mjx pilot --watch)")
CARRY = MapAxis("policy.correction_retention", (0.0, 0.5, 1.0),
                source="0: a stage's correction counts for nothing at the next (G3); 1 the default: all of it",
                fixed_by="a two-stage nudge-and-release probe of your own policy (correct the first stage, let go, "
                         "see which row the second binds)")
DECISION_MAPS: dict[str, tuple[MapAxis, ...]] = {"libero-distance": (STEERABILITY,),
                                                 "libero-pro": (PROXIMITY, RELEASE, CARRY),
                                                 "libero-pro-scripted": (STEERABILITY,),
                                                 "libero-pro-human-goal-choice": (PROXIMITY, RELEASE),
                                                 "libero-pro-human-goal-choice-3": (PROXIMITY, RELEASE),
                                                 "libero-pro-human-goal-choice-4": (PROXIMITY, RELEASE, CARRY),
                                                 "libero-pro-goal-choice-4": (PROXIMITY, RELEASE, CARRY),
                                                 "libero-pro-human-goal-choice-5": (PROXIMITY, RELEASE, CARRY),
                                                 "libero-pro-goal-choice-5": (PROXIMITY, RELEASE, CARRY)}


def get_study(name: str) -> Study:
    """The registered study ``name`` (a one-line error naming the registered ones when unknown)."""
    return _registry().get(name)


__all__ = ["DECISION_MAPS", "DEFAULT_STUDY", "STUDIES", "get_study"]
