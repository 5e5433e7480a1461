"""One directed, seeded, time-source-agnostic netem link.

:class:`Link` is the whole impairment pipeline of one directed link ``i->j``. It never reads a
clock: every call passes the time ``t`` in seconds, from any source, as long as it is one source
per link (lockstep sim time ``t = k * dt``, or ``time.monotonic()`` in realtime). It is not
thread-safe: one owner calls it.

What happens to a message sent at ``t`` (every random draw is made here, in ``send``, in this fixed
order; ``deliver`` draws nothing, so when and how often it is called cannot change the schedule):

1. cut: if the spec says ``cut``, the message is dropped (no draws).
2. duplicate: with probability ``duplicate`` a second copy is made (``Delivery.duplicate`` is true
   for it).
3. the original: its delay d is drawn, then its loss is decided (random / gemodel / state,
   ``netem.models``); if it survives, the reorder decision (tc semantics, ``netem.models.Reorderer``:
   a selected message skips the delay and the rate queue and arrives at ``t``, ahead of
   everything still in flight), then it is scheduled (step 5).
4. the duplicate, if any: its own delay draw and its own loss draw, with the loss probability a
   message sent right after the original would have (``next_probability()`` of the loss model: it
   sees the same channel state, but does not advance the Markov chain); then reorder and schedule
   like the original. (tc re-enqueues the clone through the whole qdisc and lets one loss event
   remove only one of the two copies; here each copy is lost or not on its own.)
5. schedule: ``t + d``, then
   * with ``rate``: tc's rule ``max(t + d, tail) + serialisation`` (``tail`` = the latest scheduled
     arrival on the link): queueing delay accumulates and order is FIFO, as in tc;
   * else with ``fifo`` (a project extension): ``max(t + d, tail)``, a real pipe's order: jitter never
     makes a message overtake an earlier one;
   * else (the default, as tc): ``t + d``; with jitter, a message may overtake an earlier one.
     Default chosen to be tc's because the project promises tc semantics and because it keeps the
     delay distribution exactly the one asked for (FIFO order distorts it upwards when the jitter
     is large against the send interval).

Each kind of draw has its own random stream (delay, loss, duplicate, reorder, and one for the
duplicate copies' delay and loss). So, with one seed, runs that differ only in some parameters share
their random numbers (common random numbers, handy for parameter sweeps): the originals' delays do
not depend on the loss, duplicate or reorder settings (a reordered message just does not use its
delay); the originals' loss pattern does not depend on the delay, duplicate or reorder settings;
the duplicate decisions depend on nothing else. The reorder decisions do depend on the loss and
duplicate settings, because tc's gap counts the messages that were not lost.

Acoustic links (``acoustic ...``, physics in ``netem.acoustic``): ``send`` takes the TRUE
sender-receiver distance d at the send time (the motion of the vessels during propagation is
neglected: at 2 m/s against c = 1500 m/s the distance changes by < 0.14 % of itself before
arrival). Per copy (original, then a duplicate): the tc delay draw and the tc loss draw as above,
then one uniform u from the link's own "acoustic" stream, always. The modem's transmitter holds one
packet in transmission and ``queue`` waiting (a copy finding it full is dropped); a copy starts when
the transmitter is free, occupies it ``bits / bitrate`` seconds (lost or not: the modem transmits
anyway), is lost if ``u < PER(d)`` (PER = 1 beyond ``range``) or if the tc loss says so, and
arrives at ``end of transmission + d / c + tc delay`` (``fifo`` keeps order as above). So in
lockstep with no tc delay the delay is exactly ``queueing + bits / bitrate + d / c``.
With ``medium shared`` the link also logs each transmission's reception interval at its receiver
(``take_receptions``: first bit ``start + d/c``, last bit ``end + d/c``, within range only, decoded or
not) so that the owner (``fleet.run.linkbus.LinkBus``) can find collisions between links into the same
receiver and ``revoke`` the copies that collided.

``deliver(t)`` pops every message with arrival time ``<= t`` in arrival order, ties broken by send
order (and the original before its duplicate).

Live change (``set_spec``): messages already in flight keep the schedule they were given; the new
spec applies to messages sent from then on. The random streams continue (they are not reseeded),
a loss model of the same kind keeps its state (a gemodel link in its bad state stays there), a new
kind starts in its initial state, correlated streams continue from their last value, the reorder
count is kept, and the link's tail time is kept (a message sent after a rate change still queues
behind the backlog). So ``cut`` then lifting the cut (``set_spec(spec.with_cut(False))`` or a
``clear``) restores delivery for new messages at once.

Statistics (``stats``): counters since creation; delay mean, p50 and p99 (ms) over the last
``stats_window`` (default 4096) delivered messages (a rolling window, so that they follow a live
change), of ``t_arrival - t_sent``; ``None`` before the first delivery. A delivery counts as
``reordered`` when a message sent later was delivered before it (RFC 4737's definition, counted on
message send order; a duplicate arriving after its original is not counted). Invariant:
``sent + duplicated == delivered + dropped + in_flight``.

Determinism: ``Link(spec, seed=s)`` with the same sequence of ``send``/``set_spec`` calls gives the
same delivery schedule bit for bit, whatever the ``deliver`` calls. Use :func:`link_seed` to derive
one seed per link from a run seed, so that changing one link's seed changes only that link.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .models import (
    BlockRandom,
    CorrelatedBernoulli,
    DelayModel,
    FourStateMarkov,
    GilbertElliott,
    RateLimiter,
    Reorderer,
)
from .spec import GilbertElliottLoss, LinkSpec, RandomLoss, StateLoss
from fleet.foundation.window import DelayWindow, percentiles

__all__ = ["Delivery", "LinkStats", "Link", "link_seed", "STATS_WINDOW"]

STATS_WINDOW = 4096
"""Default number of recent deliveries over which the delay statistics are computed."""


class Delivery(NamedTuple):
    """One delivered message."""

    payload: object
    """What was sent, unchanged (the same object)."""
    t_sent: float
    """When it entered the link (s)."""
    t_arrival: float
    """Its scheduled arrival time (s), ``<= t`` of the ``deliver`` call that returned it."""
    duplicate: bool
    """True for the copy made by ``duplicate``."""


@dataclass(frozen=True, kw_only=True)
class LinkStats:
    """A snapshot of one link's statistics (see the module docstring for the definitions)."""

    sent: int
    """Messages passed to ``send``."""
    delivered: int
    """Copies returned by ``deliver`` (duplicates included)."""
    dropped: int
    """Copies lost (loss model or cut)."""
    duplicated: int
    """Duplicate copies made."""
    reordered: int
    """Deliveries that came after a later-sent message's delivery."""
    delay_mean_ms: float | None
    """Mean of ``t_arrival - t_sent`` (ms) over the recent window; None before any delivery."""
    delay_p50_ms: float | None
    """Median delay (ms) over the recent window; None before any delivery."""
    delay_p99_ms: float | None
    """99th percentile delay (ms) over the recent window (numpy's linear interpolation)."""
    ge_state: str | None
    """Loss-model state: ``good``/``bad`` (gemodel), ``gap_tx``/``burst_tx``/``burst_loss``/``gap_loss``
    (4-state); None otherwise."""

    def as_dict(self) -> dict[str, object]:
        """The fields as a plain dict (exactly these keys)."""
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped": self.dropped,
            "duplicated": self.duplicated,
            "reordered": self.reordered,
            "delay_mean_ms": self.delay_mean_ms,
            "delay_p50_ms": self.delay_p50_ms,
            "delay_p99_ms": self.delay_p99_ms,
            "ge_state": self.ge_state,
        }


def link_seed(*, run_seed: int, src: int, dst: int) -> int:
    """The seed of link ``src -> dst`` in a run: independent streams per link, from one run seed.

    Uses numpy's ``SeedSequence(run_seed, spawn_key=(src, dst))``, so each link's seed depends
    only on the run seed and its own ids.

    Args:
        run_seed: the run's seed, >= 0.
        src: sending vessel id (>= 0; the project uses 1-based ids).
        dst: receiving vessel id (>= 0).

    Returns:
        A 128-bit non-negative integer for ``Link(..., seed=...)``.
    """
    for name, v in (("run_seed", run_seed), ("src", src), ("dst", dst)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{name}: expected an integer >= 0, got {v!r}")
    ss = np.random.SeedSequence(int(run_seed), spawn_key=(int(src), int(dst)))
    return int.from_bytes(ss.generate_state(4, np.uint32).tobytes(), "little")


_STREAMS = ("delay", "loss", "duplicate", "reorder", "copy", "acoustic")
# (appending a stream leaves the others' sequences unchanged: SeedSequence child i depends only on i)


class Link:
    """One directed link with tc-netem impairments (see the module docstring).

    Args:
        spec: the impairment.
        seed: the link's seed (an integer >= 0, e.g. from :func:`link_seed`).
        stats_window: number of recent deliveries the delay statistics cover, >= 1.
    """

    __slots__ = (
        "_spec",
        "_heap",
        "_counter",
        "_sent",
        "_delivered",
        "_dropped",
        "_duplicated",
        "_reordered",
        "_max_seq",
        "_window",
        "_tail",
        "_rand",
        "_delay",
        "_copy_delay",
        "_const_delay",
        "_loss",
        "_loss_fn",
        "_dup",
        "_dup_on",
        "_reorder",
        "_reorder_on",
        "_rate",
        "_fifo",
        "_cut",
        "_ideal",
        "_changed_at",
        "_acoustic",
        "_ac_args",
        "_tx",
        "_last_per",
        "_revoked",
        "_rx_log",
        "_per_fn",
    )

    def __init__(self, spec: LinkSpec, *, seed: int, stats_window: int = STATS_WINDOW) -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
        if stats_window < 1:
            raise ValueError(f"stats_window: expected >= 1, got {stats_window!r}")
        # stream m: the Generator of SeedSequence(seed).spawn(6)[m], made at its first draw
        self._rand = {name: BlockRandom((int(seed), m)) for m, name in enumerate(_STREAMS)}
        self._heap: list[tuple[float, int, int, float, object, bool]] = []
        self._counter = 0
        self._sent = self._delivered = self._dropped = self._duplicated = self._reordered = 0
        self._max_seq = 0
        self._window = DelayWindow(int(stats_window))  # the newest deliveries' delays, s
        self._tail = -math.inf
        self._loss: CorrelatedBernoulli | GilbertElliott | FourStateMarkov | None = None
        self._delay = DelayModel(delay_s=0.0, jitter_s=0.0, rng=self._rand["delay"])
        self._copy_delay = DelayModel(delay_s=0.0, jitter_s=0.0, rng=self._rand["copy"])
        self._dup = CorrelatedBernoulli(probability=0.0, rng=self._rand["duplicate"])
        self._reorder = Reorderer(probability=0.0, rng=self._rand["reorder"])
        self._changed_at: float | None = None
        self._tx: deque[float] = deque()
        self._last_per: float | None = None
        self._revoked: set[int] = set()
        self._rx_log: list[tuple[float, float, int | None]] = []
        self._apply(spec)

    # ---------------------------------------------------------------- configuration

    def _apply(self, spec: LinkSpec) -> None:
        if not isinstance(spec, LinkSpec):
            raise TypeError(f"spec: expected a LinkSpec, got {type(spec).__name__}")
        self._spec = spec
        for model in (self._delay, self._copy_delay):
            model.set_params(
                delay_s=spec.delay_s,
                jitter_s=spec.jitter_s,
                correlation=spec.delay_correlation,
                distribution=spec.distribution,
            )
        self._const_delay = spec.delay_s if spec.jitter_s == 0.0 else None
        loss = spec.loss
        old = self._loss
        if loss is None:
            self._loss = None
        elif isinstance(loss, RandomLoss):
            if isinstance(old, CorrelatedBernoulli):
                old.set_params(probability=loss.probability, correlation=loss.correlation)
            else:
                self._loss = CorrelatedBernoulli(probability=loss.probability, correlation=loss.correlation, rng=self._rand["loss"])
        elif isinstance(loss, GilbertElliottLoss):
            assert loss.r is not None
            kw = dict(p=loss.p, r=loss.r, one_minus_h=loss.one_minus_h, one_minus_k=loss.one_minus_k)
            if isinstance(old, GilbertElliott):
                old.set_params(**kw)
            else:
                self._loss = GilbertElliott(**kw, rng=self._rand["loss"])
        elif isinstance(loss, StateLoss):
            assert loss.p31 is not None
            kw = dict(p13=loss.p13, p31=loss.p31, p32=loss.p32, p23=loss.p23, p14=loss.p14)
            if isinstance(old, FourStateMarkov):
                old.set_params(**kw)
            else:
                self._loss = FourStateMarkov(**kw, rng=self._rand["loss"])
        lm = self._loss
        self._loss_fn = None if lm is None else (lm.draw if isinstance(lm, CorrelatedBernoulli) else lm.lost)
        self._dup.set_params(probability=spec.duplicate_prob, correlation=spec.duplicate_correlation)
        self._dup_on = spec.duplicate_prob > 0.0
        self._reorder.set_params(probability=spec.reorder_prob, correlation=spec.reorder_correlation, gap=spec.reorder_gap)
        self._reorder_on = spec.reorder_prob > 0.0
        self._rate = (
            RateLimiter(
                rate_bit_s=spec.rate_bit_s,
                packet_overhead=spec.packet_overhead,
                cell_size=spec.cell_size,
                cell_overhead=spec.cell_overhead,
            )
            if spec.rate_bit_s is not None
            else None
        )
        self._fifo = spec.fifo
        self._cut = spec.cut
        self._ideal = spec.is_ideal
        ac = spec.acoustic
        self._acoustic = ac
        if ac is not None:
            # imported here: numba loads only for links that are acoustic (the CLI and viewer parse specs)
            from .acoustic import MODULATION_CODE, packet_error_rate, thorp_db_per_km

            self._per_fn = packet_error_rate
            self._ac_args = (
                ac.spread, thorp_db_per_km(ac.freq_hz * 1e-3), ac.source_level_db, ac.noise_level_db, ac.bits,
                MODULATION_CODE[ac.modulation], ac.range_m,
            )

    @property
    def spec(self) -> LinkSpec:
        """The spec applied to messages sent from now on."""
        return self._spec

    @property
    def spec_changed_at(self) -> float | None:
        """Time (s) of the last ``set_spec``, None if never changed."""
        return self._changed_at

    def set_spec(self, spec: LinkSpec, *, t: float) -> None:
        """Change the impairment live (see the module docstring: in-flight messages keep their schedule).

        Args:
            spec: the new spec.
            t: the time of the change (s), recorded in ``spec_changed_at``.
        """
        if not math.isfinite(t):
            raise ValueError(f"t: expected a finite time (s), got {t!r}")
        self._apply(spec)
        self._changed_at = float(t)

    # ---------------------------------------------------------------- traffic

    @property
    def is_acoustic(self) -> bool:
        """True when the current spec has an ``acoustic`` channel (``send`` then needs ``distance_m``)."""
        return self._acoustic is not None

    @property
    def last_packet_error(self) -> float | None:
        """The acoustic packet error probability of the last message sent (None: none sent, or not acoustic)."""
        return self._last_per

    def send(self, *, t: float, payload: object, size_bytes: int = 128, distance_m: float | None = None) -> None:
        """A message enters the link at time ``t``; all its random draws are made now.

        Args:
            t: send time (s), finite.
            payload: any object; delivered as is (not copied).
            size_bytes: message size (bytes) for the rate limit, >= 0.
            distance_m: the TRUE sender-receiver distance (m) at ``t``; required (>= 0) on an
                acoustic link (NaN or inf: out of range, the message is lost), ignored otherwise.
        """
        if not math.isfinite(t):
            raise ValueError(f"t: expected a finite time (s), got {t!r}")
        if self._acoustic is not None:
            self._send_acoustic(t, payload, distance_m)
            return
        self._sent += 1
        seq = self._sent
        if self._ideal:
            self._counter += 1
            heapq.heappush(self._heap, (t, self._counter, seq, t, payload, False))
            return
        if self._cut:
            self._dropped += 1
            return
        if size_bytes < 0:
            raise ValueError(f"size_bytes: expected >= 0, got {size_bytes!r}")
        dup = self._dup_on and self._dup.draw()
        d = self._const_delay
        if d is None:
            d = self._delay.draw()
        lost = self._loss_fn
        if lost is not None and lost():
            self._dropped += 1
        else:
            self._schedule(t, d, size_bytes, seq, payload, False)
        if dup:
            self._duplicated += 1
            d = self._const_delay
            if d is None:
                d = self._copy_delay.draw()
            loss = self._loss
            q = 0.0 if loss is None else loss.next_probability()
            if q > 0.0 and (q >= 1.0 or self._rand["copy"].uniform() < q):
                self._dropped += 1
            else:
                self._schedule(t, d, size_bytes, seq, payload, True)

    def _send_acoustic(self, t: float, payload: object, distance_m: float | None) -> None:
        """``send`` on an acoustic link (see the module docstring, "Acoustic links")."""
        if distance_m is None or distance_m < 0.0:
            raise ValueError(f"distance_m: an acoustic link needs the sender-receiver distance (m) >= 0, got {distance_m!r}")
        if not math.isfinite(distance_m):  # a diverged run: out of range, lost (PER = 1), never a crash
            distance_m = math.inf
        self._sent += 1
        seq = self._sent
        if self._cut:
            self._dropped += 1
            return
        dup = self._dup_on and self._dup.draw()
        d = self._const_delay
        if d is None:
            d = self._delay.draw()
        lost = self._loss_fn
        tc_lost = lost is not None and lost()
        per = self._per_fn(distance_m, *self._ac_args)
        self._last_per = per
        self._acoustic_copy(t, d, per, distance_m, tc_lost, seq, payload, False)
        if dup:
            self._duplicated += 1
            d = self._const_delay
            if d is None:
                d = self._copy_delay.draw()
            loss = self._loss
            q = 0.0 if loss is None else loss.next_probability()
            tc_lost = q > 0.0 and (q >= 1.0 or self._rand["copy"].uniform() < q)
            self._acoustic_copy(t, d, per, distance_m, tc_lost, seq, payload, True)

    def _acoustic_copy(self, t: float, d: float, per: float, distance_m: float, tc_lost: bool, seq: int,
                       payload: object, dup: bool) -> None:
        """One transmission: the transmitter queue, the channel's loss, then arrival (one acoustic draw, always)."""
        ac = self._acoustic
        assert ac is not None
        u = self._rand["acoustic"].uniform()
        tx = self._tx
        while tx and tx[0] <= t:
            tx.popleft()
        if len(tx) > ac.queue:  # one in transmission + `queue` waiting: full
            self._dropped += 1
            return
        start = tx[-1] if tx else t
        end = start + ac.serialization_s
        tx.append(end)  # the modem transmits whether or not the receiver will decode it
        shared = ac.medium == "shared" and distance_m <= ac.range_m  # within range it also interferes
        prop = distance_m / ac.sound_speed_m_s
        if u < per or tc_lost:
            self._dropped += 1
            if shared:
                self._rx_log.append((start + prop, end + prop, None))
            return
        arrival = end + prop + d
        if self._fifo and arrival < self._tail:
            arrival = self._tail
        if arrival > self._tail:
            self._tail = arrival
        self._counter += 1
        heapq.heappush(self._heap, (arrival, self._counter, seq, t, payload, dup))
        if shared:
            self._rx_log.append((start + prop, end + prop, self._counter))

    def take_receptions(self) -> list[tuple[float, float, int | None]]:
        """Shared-medium acoustic links: the receptions of the copies sent since the last call, as
        ``(first bit, last bit, ticket)`` at the receiver (s; the tc delay not included); ``ticket``
        is for :meth:`revoke`, None for a copy already lost (it still occupies the medium)."""
        out, self._rx_log = self._rx_log, []
        return out

    def revoke(self, ticket: int) -> bool:
        """A scheduled copy is lost after all (a collision at the receiver): it is dropped, never delivered.

        Returns False if the ticket is not in flight (delivered already, or revoked)."""
        if ticket in self._revoked or not any(e[1] == ticket for e in self._heap):
            return False
        self._revoked.add(ticket)
        self._dropped += 1
        return True

    def _schedule(self, t: float, d: float, size_bytes: int, seq: int, payload: object, dup: bool) -> None:
        if self._reorder_on and self._reorder.immediate():
            arrival = t
        else:
            arrival = t + d
            if self._rate is not None:
                arrival = self._rate.schedule(t_ready=arrival, size_bytes=size_bytes, tail=self._tail)
            elif self._fifo and arrival < self._tail:
                arrival = self._tail
            if arrival > self._tail:
                self._tail = arrival
        self._counter += 1
        heapq.heappush(self._heap, (arrival, self._counter, seq, t, payload, dup))

    def deliver(self, *, t: float) -> list[Delivery]:
        """Pop every message whose arrival time is ``<= t``, in arrival order (ties: send order).

        Args:
            t: the current time (s), finite.

        Returns:
            The deliveries (possibly none).
        """
        if not math.isfinite(t):
            raise ValueError(f"t: expected a finite time (s), got {t!r}")
        heap = self._heap
        if not heap or heap[0][0] > t:
            return []
        out: list[Delivery] = []
        pop = heapq.heappop
        window = self._window.add
        max_seq = self._max_seq
        reordered = 0
        revoked = self._revoked
        while heap and heap[0][0] <= t:
            arrival, ticket, seq, t_sent, payload, dup = pop(heap)
            if revoked and ticket in revoked:
                revoked.discard(ticket)
                continue
            out.append(Delivery(payload, t_sent, arrival, dup))
            window(arrival - t_sent)
            if seq < max_seq:
                reordered += 1
            else:
                max_seq = seq
        self._max_seq = max_seq
        self._reordered += reordered
        self._delivered += len(out)
        return out

    def next_arrival(self) -> float | None:
        """The earliest scheduled arrival time (s) of a message in flight, None if none."""
        heap, revoked = self._heap, self._revoked
        while revoked and heap and heap[0][1] in revoked:
            revoked.discard(heapq.heappop(heap)[1])
        return heap[0][0] if heap else None

    @property
    def in_flight(self) -> int:
        """Number of copies scheduled but not yet delivered."""
        return len(self._heap) - len(self._revoked)

    # ---------------------------------------------------------------- statistics

    @property
    def stats(self) -> LinkStats:
        """A snapshot of the statistics (costs O(window) for the percentiles)."""
        if self._window:
            w = self._window.values() * 1e3
            mean: float | None = float(w.mean())
            p50, p99 = percentiles(w, percents=(50.0, 99.0))
        else:
            mean = p50 = p99 = None
        loss = self._loss
        if isinstance(loss, GilbertElliott):
            state: str | None = loss.state
        elif isinstance(loss, FourStateMarkov):
            state = loss.state_name
        else:
            state = None
        return LinkStats(
            sent=self._sent,
            delivered=self._delivered,
            dropped=self._dropped,
            duplicated=self._duplicated,
            reordered=self._reordered,
            delay_mean_ms=mean,
            delay_p50_ms=p50,
            delay_p99_ms=p99,
            ge_state=state,
        )
