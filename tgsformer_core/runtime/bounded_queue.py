"""A FIFO bounded by item count *and* bytes, for the node's input buffers.

A count bound alone lets a peer grow the buffers without limit by sending large messages (32
depth images of 24 MB held 611 MB); with a byte bound the worst case is ``max_bytes`` per
buffer whatever the sizes. Oldest items go first. Not thread-safe: the caller holds its lock.
"""

from __future__ import annotations

import collections
from collections.abc import Iterator
from typing import Generic, TypeVar

from tgsformer_core.errors import InputError

T = TypeVar("T")


class BoundedQueue(Generic[T]):
    """FIFO of at most ``max_items`` items and ``max_bytes`` bytes (each item's size given on append).

    Args:
        max_items: count bound (>= 1).
        max_bytes: byte bound (>= 1); an item larger than this alone is refused by :meth:`append`.
    """

    def __init__(self, max_items: int, max_bytes: int) -> None:
        for name, v in (("max_items", max_items), ("max_bytes", max_bytes)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InputError(f"{name}: expected an int >= 1, got {v!r}")
        self.max_items = max_items
        self.max_bytes = max_bytes
        self._q: collections.deque[tuple[T, int]] = collections.deque()
        self._nbytes = 0

    def __len__(self) -> int:
        return len(self._q)

    def __iter__(self) -> Iterator[T]:
        return (item for item, _ in self._q)

    def __getitem__(self, i: int) -> T:
        return self._q[i][0]

    @property
    def nbytes(self) -> int:
        """Bytes held now (sum of the sizes given to :meth:`append`)."""
        return self._nbytes

    def append(self, item: T, nbytes: int) -> list[T]:
        """Add ``item`` of ``nbytes`` bytes; returns what was evicted to make room (oldest first),
        or ``[item]`` itself when it is larger than ``max_bytes`` (nothing else is touched)."""
        nbytes = int(nbytes)
        if nbytes < 0:
            raise InputError(f"nbytes: expected >= 0, got {nbytes}")
        if nbytes > self.max_bytes:
            return [item]
        self._q.append((item, nbytes))
        self._nbytes += nbytes
        evicted = []
        while len(self._q) > self.max_items or self._nbytes > self.max_bytes:
            evicted.append(self.popleft())
        return evicted

    def popleft(self) -> T:
        item, n = self._q.popleft()
        self._nbytes -= n
        return item

    def remove(self, item: T) -> None:
        """Remove the first entry that ``is`` ``item`` (ValueError when absent)."""
        for i, (it, n) in enumerate(self._q):
            if it is item:
                del self._q[i]
                self._nbytes -= n
                return
        raise InputError("item not in the queue")

    def clear(self) -> None:
        self._q.clear()
        self._nbytes = 0

    def resize(self, max_items: int | None = None, max_bytes: int | None = None) -> list[T]:
        """Change the bounds; returns what no longer fits (oldest first)."""
        probe = BoundedQueue(max_items if max_items is not None else self.max_items, max_bytes if max_bytes is not None else self.max_bytes)
        self.max_items, self.max_bytes = probe.max_items, probe.max_bytes
        evicted = []
        while len(self._q) > self.max_items or self._nbytes > self.max_bytes:
            evicted.append(self.popleft())
        return evicted
