"""Rolling windows of non-negative timings and np.percentile's quantiles without its cost.

`DelayWindow` keeps the newest ``size`` samples (s) in a preallocated ring; `percentiles` is
np.percentile's "linear" method from a partial sort (``np.partition``): the same float64 operations,
so the same bits, at a fraction of the cost (np.percentile of 4096 values ~90-200 us here; a
partition ~30 us). The agents' telemetry (link delays, state delay, period jitter, latency) and the
links' delay statistics (`netem.link.Link.stats`) use them. Pure: numpy only.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["DelayWindow", "percentiles"]


def percentiles(values: np.ndarray, *, percents: tuple[float, ...]) -> tuple[float, ...]:
    """``np.percentile(values, percents)`` (percents in 0..100, linear interpolation), bit for bit,
    as floats; () for an empty array."""
    n = int(values.shape[0])
    if n == 0:
        return ()
    where = []  # numpy's "linear" method, step by step in the same float64 operations
    for p in percents:
        pos = (n - 1) * (p / 100.0)
        lo = math.floor(pos)
        where.append((lo, min(lo + 1, n - 1), pos - lo))
    srt = np.partition(values, sorted({k for lo, hi, _ in where for k in (lo, hi)}))
    out = []
    for lo, hi, frac in where:
        below, above = float(srt[lo]), float(srt[hi])
        diff = above - below
        out.append(above - diff * (1.0 - frac) if frac >= 0.5 else below + diff * frac)
    return tuple(out)


class DelayWindow:
    """Wall one-way delays (s) of one link (or any non-negative timing), the newest ``size`` of them in
    a preallocated ring, and how many in all. Quantiles are np.percentile's (`percentiles`): a
    p50/p99 summary of 2000 samples costs ~10 us here, against 130 us for np.percentile of a deque."""

    __slots__ = ("_buf", "_size", "_next", "count")

    def __init__(self, size: int) -> None:
        """size: how many of the newest samples the window holds, >= 1."""
        if int(size) < 1:
            raise ValueError(f"size: expected >= 1, got {size!r}")
        self._buf = np.empty(int(size))
        self._size = int(size)
        self._next = 0
        self.count = 0

    def add(self, delay_s: float) -> None:
        """One sample, s (a negative one, clock skew between hosts, counts as 0)."""
        i = self._next
        self._buf[i] = delay_s if delay_s > 0.0 else 0.0  # (negative or NaN: 0, as max(0.0, delay_s))
        self._next = i + 1 if i + 1 < self._size else 0
        self.count += 1

    def __len__(self) -> int:
        return min(self.count, self._buf.size)

    def __bool__(self) -> bool:
        return self.count > 0

    def values(self) -> np.ndarray:
        """The window's samples, s, oldest first (a new array)."""
        if self.count <= self._buf.size:
            return self._buf[: self.count].copy()
        return np.concatenate((self._buf[self._next:], self._buf[: self._next]))

    def quantiles(self, *, percents: tuple[float, ...]) -> tuple[float, ...]:
        """The window's percentiles (0..100), s, as ``np.percentile(window, percents)``; () when empty."""
        return percentiles(self._buf[: len(self)], percents=percents)

    def summary(self) -> tuple[float, float, int] | None:
        """(p50 ms, p99 ms, samples so far), or None before the first sample."""
        if not self.count:
            return None
        p50, p99 = self.quantiles(percents=(50.0, 99.0))
        return p50 * 1e3, p99 * 1e3, self.count
