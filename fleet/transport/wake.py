"""Waits that a signal cannot turn into a hang: the wake-up and the FIFO under every node loop's inbox.

CPython 3.11's ``queue.SimpleQueue.get(timeout=...)`` blocks forever when a signal interrupts its
wait and the Python handler returns after the deadline: it recomputes the time left without
clamping it, and its lock call reads a negative timeout as "no timeout" (reproduced here: a 50 ms
get with a 100 ms handler returned only when a put came 3 s later). A node's main loop spends most
of its time in such a wait, and the SIGTERM that stops the node is such a signal: in 4 of 115 stops
of a realtime fleet under load the plant hung there until the launcher killed it 23 s later, so the
run wrote no result (its stop flag was set; the loop never came back to look at it).

``threading.Lock.acquire(timeout=...)`` recomputes its timeout after a signal's handler and takes
a past deadline as a timeout, so both classes here wait on a plain lock used as a binary semaphore.
Producers (zenoh's callback threads) never block: ``put`` appends and releases.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Generic, TypeVar

T = TypeVar("T")


class Wake:
    """A binary wake-up for one waiting thread: ``set()`` from any thread (never blocks),
    ``wait(timeout=s)`` consumes it. A wait may also end early after a ``set`` that an earlier wait
    did not consume (a spurious wake-up): callers check their condition and wait again."""

    __slots__ = ("_lock",)

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lock.acquire()  # held: not set

    def set(self) -> None:
        if self._lock.locked():
            try:
                self._lock.release()
            except RuntimeError:  # another thread set it between the test and the release
                pass

    def wait(self, *, timeout: float | None = None) -> bool:
        """Wait up to ``timeout`` s (None: forever; <= 0: do not wait) for a ``set``; True if one
        came (it is consumed), False on timeout."""
        if timeout is None:
            return self._lock.acquire()
        if timeout <= 0:
            return self._lock.acquire(blocking=False)
        return self._lock.acquire(timeout=timeout)

    def clear(self) -> None:
        """Consume a pending ``set``, if any, without waiting."""
        self._lock.acquire(blocking=False)


class Fifo(Generic[T]):
    """An unbounded first-in first-out queue for one consumer thread and any number of producers:
    ``put`` never blocks (zenoh's threads are never held up), ``get(timeout=s)`` returns the oldest
    item or None once ``s`` seconds pass, whatever signals arrive meanwhile. (The wake-up of
    :class:`Wake`, inlined in ``put``: it runs once per message in zenoh's callback thread.)"""

    __slots__ = ("_items", "_ready")

    def __init__(self) -> None:
        self._items: deque[T] = deque()
        self._ready = threading.Lock()
        self._ready.acquire()  # held: no put since the consumer last woke

    def put(self, item: T) -> None:
        self._items.append(item)
        ready = self._ready
        if ready.locked():
            try:
                ready.release()
            except RuntimeError:  # another producer released it first
                pass

    def get(self, *, timeout: float | None = None) -> T | None:
        """The oldest item, waiting up to ``timeout`` s for one (None: forever; <= 0: no wait);
        None if there is none by then."""
        items = self._items
        if items:
            return items.popleft()
        if timeout is not None and timeout <= 0:
            return None
        deadline = None if timeout is None else time.monotonic() + timeout
        acquire = self._ready.acquire
        while True:
            if deadline is None:
                acquire()
            else:
                left = deadline - time.monotonic()
                if left <= 0 or not acquire(timeout=left):
                    return items.popleft() if items else None
            if items:  # else a wake-up left by a put whose item an earlier call took: wait again
                return items.popleft()

    def get_nowait(self) -> T | None:
        return self._items.popleft() if self._items else None

    def drain(self) -> list[T]:
        """Every item now pending, oldest first, without waiting."""
        items, out = self._items, []
        pop = items.popleft
        while items:
            out.append(pop())
        return out

    def __len__(self) -> int:
        return len(self._items)
