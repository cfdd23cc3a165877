"""A bounded hand-off queue that never blocks its producers: full means dropped, counted."""

from __future__ import annotations

import threading
from collections import Counter, deque
from typing import Any


class DropQueue:
    """FIFO bounded by item count and by payload bytes.

    ``put`` never waits: when either bound would be exceeded the item is dropped and
    counted under its ``key``. ``force=True`` (control items: start, stop) ignores the
    bounds so an episode boundary is never lost.
    """

    def __init__(self, *, max_items: int, max_bytes: int) -> None:
        if max_items < 1 or max_bytes < 1:
            raise ValueError("queue bounds must be >= 1")
        self.max_items = max_items
        self.max_bytes = max_bytes
        self._items: deque[tuple[Any, int]] = deque()
        self._bytes = 0
        self._cond = threading.Condition()
        self.dropped: Counter[str] = Counter()
        self.high_water_items = 0

    def put(
        self, item: Any, *, key: str, nbytes: int = 0, force: bool = False, wait: bool = False
    ) -> bool:
        """Append ``item``; when full, drop it (count under ``key``) or, with ``wait``
        (offline producers such as the simulator), wait for room."""

        def full() -> bool:
            return len(self._items) >= self.max_items or self._bytes + nbytes > self.max_bytes

        with self._cond:
            if not force and wait and self._items:
                self._cond.wait_for(lambda: not full() or not self._items)
            elif not force and full():
                self.dropped[key] += 1
                return False
            self._items.append((item, nbytes))
            self._bytes += nbytes
            self.high_water_items = max(self.high_water_items, len(self._items))
            self._cond.notify()
            return True

    def get(self, timeout_s: float) -> Any | None:
        """The oldest item, or None after ``timeout_s`` without one."""
        with self._cond:
            if not self._items and not self._cond.wait_for(lambda: bool(self._items), timeout_s):
                return None
            item, nbytes = self._items.popleft()
            self._bytes -= nbytes
            self._cond.notify_all()
            return item

    def take_dropped(self) -> dict[str, int]:
        """Drop counts since the last call, then reset."""
        with self._cond:
            out = dict(self.dropped)
            self.dropped.clear()
            return out

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)
