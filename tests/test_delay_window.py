"""fleet.foundation.window.DelayWindow: the agent's rolling delay and timing windows (link delays, state delay,
period jitter, state-to-tau latency in the telemetry and `fleet run --json`).

Its quantiles must be np.percentile's of the newest `size` samples, exactly (a partial sort
replaced np.percentile of a deque; the figures people read must not move)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.foundation.window import DelayWindow, percentiles

PERCENTS = (0.0, 1.0, 50.0, 90.0, 99.0, 99.9, 100.0)


@settings(max_examples=200, deadline=None)
@given(samples=st.lists(st.floats(min_value=0.0, max_value=10.0, allow_nan=False), min_size=1, max_size=120),
       size=st.integers(min_value=1, max_value=50))
def test_quantiles_are_numpys_percentiles_of_the_newest_samples(samples, size):
    w = DelayWindow(size)
    for x in samples:
        w.add(x)
    newest = np.asarray(samples[-size:])
    assert len(w) == newest.size and w.count == len(samples)
    expected = np.percentile(newest, PERCENTS)
    got = w.quantiles(percents=PERCENTS)
    assert got == tuple(float(v) for v in expected)  # bit for bit


def test_summary_in_ms_counts_everything_and_clips_negative_delays():
    w = DelayWindow(4)
    assert w.summary() is None and w.quantiles(percents=(50.0,)) == ()
    for x in (0.001, 0.002, -0.5, 0.004, 0.010, 0.020):  # the ring keeps the newest 4: 0, 4, 10, 20 ms
        w.add(x)
    p50, p99, n = w.summary()
    assert n == 6
    assert p50 == float(np.percentile([0.0, 0.004, 0.010, 0.020], 50) * 1e3)
    assert p99 == float(np.percentile([0.0, 0.004, 0.010, 0.020], 99) * 1e3)


@settings(max_examples=100, deadline=None)
@given(samples=st.lists(st.floats(min_value=0.0, max_value=10.0, allow_nan=False), min_size=1, max_size=60),
       size=st.integers(min_value=1, max_value=20))
def test_values_are_the_newest_samples_oldest_first(samples, size):
    """What `netem.link.Link.stats` reads: the mean of the window in delivery order must be the
    mean of the deque it replaced, so the order matters too."""
    w = DelayWindow(size)
    for x in samples:
        w.add(x)
    assert np.array_equal(w.values(), np.asarray(samples[-size:]))


@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), min_size=0, max_size=80))
def test_percentiles_are_numpys_bit_for_bit(values):
    a = np.asarray(values, dtype=float)
    got = percentiles(a, percents=PERCENTS)
    assert got == (tuple(float(v) for v in np.percentile(a, PERCENTS)) if a.size else ())
