"""Scenes: MJCF models written from primitives, with their tasks and perturbation variants."""

from scenes import calvin, libero_pro, pick_place  # noqa: F401  (register "calvin", "libero-pro", "pick")
from scenes.base import SCENES, get_scene, register_scene

__all__ = ["SCENES", "get_scene", "register_scene"]
