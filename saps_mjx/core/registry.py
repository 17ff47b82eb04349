"""One registry helper for every kind of named thing: scenes, backends, policies, operators,
populations, methods and studies.

A :class:`Registry` maps names to entries in registration order and refuses unknown names with the
same one-line error everywhere (``scene: unknown scene 'x'; choose one of a, b``), which the CLI
prints as is. Entries are whatever the kind needs (a factory, a class, a config).
"""

from __future__ import annotations

import threading
from typing import Callable, Generic, Iterator, TypeVar

from saps_mjx.core.errors import UserError

T = TypeVar("T")

# Bumped by every change to any registry: what was built from their entries (a set-up's controller
# and its traced programs, which read the methods' registry while tracing) is kept only while it holds.
_changes = [0]


def changes() -> int:
    """How many times any registry has changed in this process (an entry added, replaced or removed)."""
    return _changes[0]


class Registry(Generic[T]):
    """Named entries of one kind; ``kind`` names the field in error messages. ``fill``, when given,
    registers the built-in entries on first use rather than at import (they may read data files)."""

    def __init__(self, kind: str, fill: Callable[[], None] | None = None):
        self.kind = kind
        self._entries: dict[str, T] = {}
        self._fill, self._filling = fill, threading.RLock()

    def _filled(self) -> dict[str, T]:
        if self._fill is not None:
            with self._filling:  # two threads' first lookups fill it once
                fill, self._fill = self._fill, None
                if fill is not None:
                    fill()
        return self._entries

    def register(self, name: str, entry: T, *, replace: bool = False) -> T:
        """Add ``entry`` under ``name``; a name is taken once unless ``replace``."""
        if not isinstance(name, str) or not name:
            raise UserError(f"{self.kind}: a name must be a non-empty string, got {name!r}")
        if name in self._filled() and not replace:
            raise UserError(f"{self.kind}: {name!r} is already registered")
        self._entries[name] = entry
        _changes[0] += 1
        return entry

    def remove(self, name: str) -> T:
        """Take ``name`` out again (tests, or a user replacing a plugin)."""
        entry = self.get(name)
        del self._entries[name]
        _changes[0] += 1
        return entry

    def decorator(self, name: str) -> Callable[[T], T]:
        """``@registry.decorator("name")`` registers the decorated object and returns it."""
        return lambda entry: self.register(name, entry)

    def get(self, name: str) -> T:
        if name not in self._filled():
            raise UserError(self.unknown(name))
        return self._entries[name]

    def check(self, name: str) -> str:
        """``name`` itself if it is registered, else the one-line error."""
        self.get(name)
        return name

    def unknown(self, name) -> str:
        return f"{self.kind}: unknown {self.kind} {name!r}; choose one of {', '.join(self._filled())}"

    def names(self) -> tuple[str, ...]:
        return tuple(self._filled())

    def items(self):
        return self._filled().items()

    def __contains__(self, name) -> bool:
        return name in self._filled()

    def __iter__(self) -> Iterator[str]:
        return iter(self._filled())

    def __len__(self) -> int:
        return len(self._filled())

    def __getitem__(self, name: str) -> T:
        return self.get(name)
