"""The studies that ship with saps-mjx, in one registry: ``saps-mjx run NAME`` runs one.

Each benchmark's studies live beside its scene's documentation (``libero_distance.py`` for the pick scene,
``libero_pro.py``, ``calvin.py``; studies across scenes, such as ``rules.py``'s comparison of arbitration rules,
in their own module); this module registers them all. Add a study: write a
:class:`~saps_mjx.study.Study` and ``STUDIES.register(name, study)`` (here, or from your own code).
"""

from saps_mjx.experiments import calvin, libero_distance, libero_pro, libero_real, rules, steerability
from saps_mjx.registry import Registry
from saps_mjx.study import Study

STUDIES: Registry[Study] = Registry("study")
for _module in (libero_distance, libero_pro, calvin, rules, libero_real, steerability):
    for _name, _study in _module.STUDIES.items():
        STUDIES.register(_name, _study)

DEFAULT_STUDY = "libero-distance"


def get_study(name: str) -> Study:
    return STUDIES.get(name)


__all__ = ["DEFAULT_STUDY", "STUDIES", "get_study"]
