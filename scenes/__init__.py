"""Scenes: MJCF models written from primitives, with their tasks and perturbation variants."""

from scenes import libero_pro, pick_place  # noqa: F401  (register "libero-pro" and "pick")
from scenes.base import SCENES, get_scene, register_scene

__all__ = ["SCENES", "get_scene", "register_scene"]
