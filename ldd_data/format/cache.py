"""The small least-recently-used cache every dataset backend keeps its built values in.

Its own module because both backends (the native reader and the Hub reader) use it and neither
should import the other.
"""
from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

V = TypeVar("V")


class LRU(Generic[V]):
    """Built values (decoded tables, converted columns, read plans) by key, at most ``maxsize``."""

    def __init__(self, maxsize: int):
        self.maxsize = maxsize
        self._d: OrderedDict[Hashable, V] = OrderedDict()

    def get(self, key: Hashable, build: Callable[[], V]) -> V:
        """The value of ``key``, built with ``build()`` (and the oldest evicted) when missing."""
        v = self._d.get(key)
        if v is None:
            v = self._d[key] = build()
            if len(self._d) > self.maxsize:
                self._d.popitem(last=False)
        else:
            self._d.move_to_end(key)
        return v

    def peek(self, key: Hashable) -> V | None:
        """The cached value or None, without building or reordering."""
        return self._d.get(key)
