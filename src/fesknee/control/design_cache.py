"""The bounded, explicit cache of designs a controller design owns (operating angle and period -> design)."""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Any, TypeVar

__all__ = ["DesignCache", "MEMO_SIZE"]

_T = TypeVar("_T")

MEMO_SIZE = 256
"""Entries a :class:`DesignCache` keeps (one per operating angle and period; the oldest is dropped first)."""


class DesignCache:
    """A bounded, explicit cache of designs, owned by a controller design: a **pure cache**.

    What it holds under a key depends only on that key (and on the frozen
    design that owns it), so dropping an entry, or the whole cache, changes no
    result: an entry is rebuilt identically on the next use. Entries may carry
    live solver workspaces and scratch buffers; those are overwritten in full
    before every use and never carry information from one step to the next.
    Not thread-safe: step one design from one thread at a time.

    >>> c = DesignCache()
    >>> c.get(1.0, lambda k: k * 2), c.get(1.0, lambda k: 0), len(c)
    (2.0, 2.0, 1)
    """

    __slots__ = ("_entries", "size")

    def __init__(self, size: int = MEMO_SIZE):
        self._entries: dict[Any, Any] = {}
        self.size = int(size)

    def get(self, key: Hashable, build: Callable[[Any], _T]) -> _T:
        """``build(key)`` on first use of ``key``, the stored entry afterwards."""
        entries = self._entries
        entry = entries.get(key)
        if entry is None:
            if len(entries) >= self.size:
                entries.pop(next(iter(entries)))
            entry = entries[key] = build(key)
        return entry

    def clear(self) -> None:
        """Drop every entry (they are rebuilt on demand)."""
        self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)
