"""Scenes: MJCF models written from primitives, with their tasks and perturbation variants.

A scene is one module here (a :class:`scenes.base.Scene` subclass under ``@register_scene``) plus
its model in ``assets/``; importing it below registers it.
"""

from scenes import calvin, libero_pro, pick_place  # noqa: F401  (register "calvin", "libero-pro", "pick")
from scenes.base import SCENES, Scene, get_scene, register_scene

__all__ = ["SCENES", "Scene", "get_scene", "register_scene"]
