"""Scenes: MJCF models written from primitives, with their tasks and perturbation variants."""

from scenes import pick_place  # noqa: F401  (registers "pick")
from scenes.base import SCENES, get_scene, register_scene

__all__ = ["SCENES", "get_scene", "register_scene"]
