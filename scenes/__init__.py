"""Scenes: MJCF models written from primitives, with their tasks and perturbation variants.

A scene is one module here (a :class:`saps_mjx.scenes.base.Scene` subclass under ``@register_scene``) plus
its model in ``assets/``; importing it below registers it.
"""

# register "calvin", "libero-pro", "libero-pro-real" (imports without libero) and "pick"
from saps_mjx.scenes import calvin, libero_pro, libero_real, pick_place  # noqa: F401
from saps_mjx.scenes.base import SCENES, Scene, get_scene, register_scene

__all__ = ["SCENES", "Scene", "get_scene", "register_scene"]
