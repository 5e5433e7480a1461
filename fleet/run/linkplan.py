"""A fleet's links, compiled, for the single-process engine: who knows which pose when.

The engine sends every vessel's pose on each of its links at every sample t_k = k h, and (for
non-acoustic links) a link's schedule does not depend on what it carries. So, from one scheduled
update to the next (the whole run when there is none), a `LinkPlan` runs each link's sends in
compiled code (`netem.kernel.LinkKernel`, the twin of the `netem.link.Link` the `LinkBus` holds)
and turns the arrival times into one number per link and sample: the newest send step delivered
by t_k (-1: nothing yet). An agent's table of a neighbour (`agents.neighbours.NeighbourTable`: keep
the newest pose, ignore older ones) is exactly the pose sent at that step, so the engine's compiled
loop needs nothing else.

A copy arriving at time a (s) is delivered at the first sample k >= its send step with k h >= a,
as `LinkBus.deliver(t=k h)` pops it. Statistics (`stats`) are those `LinkBus.stats()` would give
after the same samples: counters, reordering (RFC 4737, in delivery order = arrival order, ties in
send order, original first) and the delay window of the last `netem.link.STATS_WINDOW` deliveries.

Live changes: a `fleet.apps.sweep.ScheduledLinks` (timed `LinkBus.apply_update`s) is followed: its
updates are applied, through the object itself, at the first sample it would apply them, and each
link's kernel takes the link's new spec (`netem.link.Link` semantics: state and streams continue).

`compile_links` returns None when the links cannot be compiled (an acoustic link now or after a
scheduled update, an unknown links object, a bus that already carried traffic): the engine then
keeps its per-sample path. After a compiled run the bus's own `Link`s have carried nothing; the
statistics are in the engine's result. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math

import numpy as np
from fleet._numba_cache import njit

from fleet.foundation.window import percentiles
from fleet.run.linkbus import LinkBus, merge_update
from netem.kernel import DROP_DUP, DROP_ORIG, DUP_MADE, LinkKernel, kernel_supports, loss_state_name
from netem.link import STATS_WINDOW, link_seed

__all__ = ["LinkPlan", "compile_links"]


def _bus_and_schedule(links) -> tuple[LinkBus, object | None] | None:
    if isinstance(links, LinkBus):
        return links, None
    bus = getattr(links, "bus", None)
    if isinstance(bus, LinkBus) and hasattr(links, "pending") and hasattr(links, "_advance"):
        return bus, links
    return None


def compile_links(links, *, steps: int, h: float) -> "LinkPlan | None":
    """A `LinkPlan` for `links` (a `LinkBus` or a `ScheduledLinks` around one), or None (module docstring).

    steps: samples of the run; h: sample period (s).
    """
    found = _bus_and_schedule(links)
    if found is None:
        return None
    bus, sched = found
    if any(lk.stats.sent or lk.in_flight for lk in bus.links.values()):
        return None
    specs = [bus.spec]
    if sched is not None:
        spec = bus.spec
        for _, text in sched.pending:
            spec = merge_update(spec, text)
            specs.append(spec)
    for fleet_spec in specs:
        for (j, i) in bus.links:
            if not kernel_supports(fleet_spec.for_link(src=j + 1, dst=i + 1)):
                return None
    return LinkPlan(bus=bus, schedule=sched, steps=steps, h=h)


class LinkPlan:
    """Compiled links of one engine run (see the module docstring); build it with `compile_links`."""

    def __init__(self, *, bus: LinkBus, schedule, steps: int, h: float) -> None:
        self.bus = bus
        self.schedule = schedule
        self.steps = int(steps)
        self.h = float(h)
        self.keys = sorted(bus.links)  # (src, dst), 0-based
        self.index = {key: m for m, key in enumerate(self.keys)}
        self.kernels = [LinkKernel(bus.links[key].spec, seed=link_seed(run_seed=bus.seed, src=key[0] + 1, dst=key[1] + 1))
                        for key in self.keys]
        n_links = len(self.keys)
        # what each send did (`LinkKernel.run` writes every sample it runs; `stats` reads only those)
        self.arr0 = np.empty((n_links, steps))
        self.arr1 = np.empty((n_links, steps))
        self.flags = np.empty((n_links, steps), np.int8)
        self.loss_state = np.empty((n_links, steps), np.int8)
        self._carry = np.full(n_links, -1, np.int64)
        self.newest = np.full((n_links, steps), -1, np.int64)
        """(links, steps): the newest send step delivered to the link's receiver by sample k (-1: none)"""

    def next_update(self, k: int) -> int:
        """The first sample >= k at which a scheduled update applies (steps if none)."""
        if self.schedule is None or not self.schedule.pending:
            return self.steps
        ts = self.schedule.pending[0][0]
        kk = max(k, int(math.floor((ts - 1e-9) / self.h)) - 1)
        while kk < self.steps and not ts <= kk * self.h + 1e-9:  # ScheduledLinks._advance's test
            kk += 1
        return kk

    def advance(self, *, k0: int, k1: int) -> None:
        """Run every link's sends of samples k0..k1-1 and fill `newest[:, k0:k1]` (k0 is the first
        sample not yet done; updates due at k0 are applied first; k1 must not pass `next_update(k0 + 1)`)."""
        if self.schedule is not None and self.next_update(k0) == k0:
            self.schedule._advance(k0 * self.h)
            for m, key in enumerate(self.keys):
                spec = self.bus.links[key].spec
                if spec != self.kernels[m].spec:
                    self.kernels[m].set_spec(spec)
        for m, kern in enumerate(self.kernels):
            kern.run(k0=k0, k1=k1, h=self.h, arr0=self.arr0[m], arr1=self.arr1[m], flags=self.flags[m],
                     loss_state=self.loss_state[m])
        _deliveries(self.arr0, self.arr1, self._carry, self.newest, k0, k1, self.h)

    def stats(self, *, last: int) -> dict[str, dict]:
        """`LinkBus.stats()` after samples 0..last (each with its sends, then its deliveries)."""
        out = {}
        window = np.empty(STATS_WINDOW)
        for m, (j, i) in enumerate(self.keys):
            delivered, dropped, duplicated, reordered, nw = _link_stats(
                self.arr0[m], self.arr1[m], self.flags[m], last, self.h, window)
            if nw:
                w = window[:nw]
                mean: float | None = float(w.mean())
                p50, p99 = percentiles(w, percents=(50.0, 99.0))
            else:
                mean, p50, p99 = None, None, None
            out[f"{j + 1}->{i + 1}"] = {
                "sent": last + 1, "delivered": delivered, "dropped": dropped,
                "duplicated": duplicated, "reordered": reordered,
                "delay_mean_ms": mean, "delay_p50_ms": p50, "delay_p99_ms": p99,
                "ge_state": loss_state_name(int(self.loss_state[m, last])),
            }
        return out  # in LinkBus.stats()'s order: sorted by (src, dst)


@njit(cache=True, inline="always")
def _delivery_step(a, s, h):
    """The first sample k >= s with k h >= a (the caller checks a is finite)."""
    k = int(math.floor(a / h)) - 2
    if k < s:
        k = s
    while k * h < a:
        k += 1
    return k


@njit(cache=True)
def _link_stats(arr0, arr1, flags, last, h, window):
    """One link's counters after samples 0..last: (delivered, dropped, duplicated, reordered, nw),
    and in window[:nw] the delays (ms) of its newest nw <= window.size deliveries, oldest first.

    The copies of sends 0..last delivered by sample `last` are taken in delivery order: by arrival,
    ties in send order, the original first (collected in that order, then sorted stably when they
    are not in order already). reordered: how many arrived after a later send's copy (RFC 4737)."""
    n = last + 1
    a = np.empty(2 * n)
    seq = np.empty(2 * n, np.int64)
    c = 0
    dropped = 0
    duplicated = 0
    in_order = True
    lim = last * h  # delivered by sample last <=> arrival <= last h (`_delivery_step`: k h grows with k)
    for s in range(n):
        f = flags[s]
        if f & DROP_ORIG:
            dropped += 1
        if f & DROP_DUP:
            dropped += 1
        if f & DUP_MADE:
            duplicated += 1
        for x in (arr0[s], arr1[s]):
            if x <= lim:  # (inf, a lost copy, is not)
                if c > 0 and x < a[c - 1]:
                    in_order = False
                a[c] = x
                seq[c] = s
                c += 1
    a = a[:c]
    seq = seq[:c]
    if not in_order:
        order = np.argsort(a, kind="mergesort")  # stable
        a = a[order]
        seq = seq[order]
    reordered = 0
    top = -1
    for q in range(c):
        if seq[q] < top:
            reordered += 1
        elif seq[q] > top:
            top = seq[q]
    nw = min(c, window.shape[0])
    for q in range(nw):
        r = c - nw + q
        window[q] = (a[r] - seq[r] * h) * 1e3
    return c, dropped, duplicated, reordered, nw


@njit(cache=True)
def _deliveries(arr0, arr1, carry, newest, k0, k1, h):
    """newest[:, k0:k1] from the arrivals of sends k0..k1-1. Beyond k1, newest holds for now the
    newest send arriving at each sample (-1: none); up to k1 the newest delivered so far (carry:
    that of sample k0 - 1)."""
    steps = newest.shape[1]
    for m in range(newest.shape[0]):
        for s in range(k0, k1):
            for a in (arr0[m, s], arr1[m, s]):
                if math.isfinite(a) and a <= (steps - 1) * h:  # else delivered after the run's last sample
                    kd = _delivery_step(a, s, h)
                    if kd < steps and s > newest[m, kd]:
                        newest[m, kd] = s
        c = carry[m]
        for k in range(k0, k1):
            if newest[m, k] > c:
                c = newest[m, k]
            newest[m, k] = c
        carry[m] = c
