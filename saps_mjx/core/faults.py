"""Faults that stop a run, told in one line that names what failed and in which episode.

A user's policy that raises inside the jitted step, or answers with NaN or a wrong-shaped chunk,
cannot be run around: its episodes would read as ordinary failures. The rollout turns such a fault
into an :class:`EpisodeFault` holding the flat grid elements of the episodes it hit; the grid roller,
which knows what those elements are, adds the scene, variant, method, episode and seed. Faults a run
survives (a host worker that dies or hangs) are handled by the host backend and only counted.
"""

from __future__ import annotations

import re

import numpy as np


class EpisodeFault(Exception):
    """A fault the run stops on: ``reason`` (one line, e.g. naming the policy and what was wrong), the
    flat grid elements of the episodes it hit (``episodes``), and ``where`` they are (filled in by
    the grid roller)."""

    def __init__(self, reason: str, episodes=(), where: str = ""):
        self.reason, self.episodes, self.where = reason, np.asarray(episodes, np.int64).reshape(-1), where
        super().__init__(f"{reason} ({where})" if where else reason)


def callback_error(exc: BaseException) -> str | None:
    """The message of a Python error raised inside a jitted step's host callback (a user's host policy),
    which JAX re-raises wrapped in its runtime error with the whole traceback; None for any other error."""
    text = str(exc)
    if "callback" not in text.lower():
        return None
    raised = [line for line in text.splitlines() if re.match(r"^[A-Za-z_][\w.]*(Error|Exception): ", line)]
    return raised[-1].split(": ", 1)[1].strip() if raised else None


def one_line(exc: BaseException) -> str:
    """An exception as ``Type: first line of its message``."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def describe_episodes(first: dict, more: int) -> str:
    """Where a fault happened: the first episode it hit (``first``: scene, variant, method, episode,
    seed) and how many more."""
    text = (f"scene {first['scene']!r}, variant {first['variant']!r}, method {first['method']!r}, "
            f"episode {first['episode']}, seed {first['seed']}")
    return text + (f"; and {more} more episode(s)" if more else "")
