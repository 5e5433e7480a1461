"""netem.link.Link: ordering, determinism, live changes, statistics bookkeeping."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from netem import Delivery, Link, LinkSpec, LinkStats, link_seed, parse_link_spec
from netem.models import BlockRandom

IMPAIRED = "delay 30ms 20ms 25% distribution paretonormal loss gemodel 2% 20% 70% 1% duplicate 3% reorder 5% gap 2 rate 2mbit"


def schedule(link: Link, n: int, *, dt: float = 0.01, deliver_every: int | None = 1, t0: float = 0.0) -> list[Delivery]:
    """Send n messages (payload k at t0 + k dt); deliver every `deliver_every` steps (None: only at the end)."""
    out: list[Delivery] = []
    for k in range(n):
        t = t0 + k * dt
        link.send(t=t, payload=k, size_bytes=100 + (k % 7) * 50)
        if deliver_every is not None and k % deliver_every == 0:
            out += link.deliver(t=t)
    out += link.deliver(t=t0 + n * dt + 1e3)
    return out


# ------------------------------------------------------------------------------ basic behaviour


def test_ideal_link_delivers_at_once_and_keeps_the_object() -> None:
    link = Link(LinkSpec(), seed=0)
    obj = {"pose": 1}
    link.send(t=1.0, payload=obj)
    assert link.next_arrival() == 1.0
    assert link.deliver(t=0.999) == []
    (d,) = link.deliver(t=1.0)
    assert d == Delivery(obj, 1.0, 1.0, False) and d.payload is obj
    assert link.next_arrival() is None and link.deliver(t=2.0) == []


def test_constant_delay_and_tie_break_by_send_order() -> None:
    link = Link(parse_link_spec("delay 50ms"), seed=0)
    for k in range(5):
        link.send(t=0.0, payload=k)
    link.send(t=0.01, payload=5)
    assert link.next_arrival() == 0.05
    assert link.deliver(t=0.0499) == []
    out = link.deliver(t=0.05)
    assert [d.payload for d in out] == [0, 1, 2, 3, 4]
    assert [d.payload for d in link.deliver(t=1.0)] == [5]


def test_deliver_returns_arrival_order() -> None:
    link = Link(parse_link_spec("delay 100ms 80ms"), seed=3)
    for k in range(2000):
        link.send(t=k * 0.001, payload=k)
    out: list[Delivery] = []
    for step in range(1, 400):
        got = link.deliver(t=step * 0.01)
        assert all(d.t_arrival <= step * 0.01 for d in got)
        out += got
    arrivals = [d.t_arrival for d in out]
    assert len(out) == 2000 and arrivals == sorted(arrivals)
    assert [d.payload for d in out] != list(range(2000))  # tc default: jitter reorders


def test_fifo_keeps_send_order_under_jitter() -> None:
    link = Link(parse_link_spec("delay 100ms 80ms fifo"), seed=3)
    out = schedule(link, 2000, dt=0.001)
    assert [d.payload for d in out] == list(range(2000))
    assert link.stats.reordered == 0
    assert all(d.t_arrival - d.t_sent >= 0.02 - 1e-12 for d in out)  # never earlier than its own delay


def test_rate_with_jitter_is_fifo_like_tc() -> None:
    link = Link(parse_link_spec("delay 100ms 80ms rate 10mbit"), seed=3)
    out = schedule(link, 2000, dt=0.001)
    assert [d.payload for d in out] == list(range(2000))


def test_next_arrival_drives_an_event_loop() -> None:
    link = Link(parse_link_spec("delay 40ms 30ms"), seed=8)
    for k in range(200):
        link.send(t=k * 0.005, payload=k)
    seen = 0
    while (t := link.next_arrival()) is not None:
        got = link.deliver(t=t)
        assert got and all(d.t_arrival == t for d in got)
        seen += len(got)
    assert seen == 200


# ------------------------------------------------------------------------------ determinism


def _fingerprint(out: list[Delivery]) -> list[tuple]:
    return [(d.payload, d.t_sent, d.t_arrival, d.duplicate) for d in out]


def test_same_seed_same_schedule_whatever_the_deliver_calls() -> None:
    spec = parse_link_spec(IMPAIRED)
    a = schedule(Link(spec, seed=42), 5000, deliver_every=1)
    b = schedule(Link(spec, seed=42), 5000, deliver_every=1)
    c = schedule(Link(spec, seed=42), 5000, deliver_every=37)
    d = schedule(Link(spec, seed=42), 5000, deliver_every=None)
    assert _fingerprint(a) == _fingerprint(b)  # bit for bit
    # deliver only pops: the schedule (who arrives when) is the same; only the batching differs
    key = lambda x: (x[2], x[0], x[3])  # noqa: E731
    assert sorted(_fingerprint(a), key=key) == sorted(_fingerprint(c), key=key) == _fingerprint(d)
    assert _fingerprint(schedule(Link(spec, seed=43), 5000)) != _fingerprint(a)


def test_block_size_does_not_change_the_streams() -> None:
    # Generator.random(n) / standard_normal(n) consume the bit stream sequentially, so blocks of any
    # size give the same values: blocks are an optimisation, not part of the stream's definition.
    for draw in ("uniform", "normal"):
        big = BlockRandom(np.random.default_rng(9), block=1024)
        small = BlockRandom(np.random.default_rng(9), block=7)
        assert [getattr(big, draw)() for _ in range(3000)] == [getattr(small, draw)() for _ in range(3000)]


def test_lazy_streams_are_the_spawned_children() -> None:
    # A link's six streams are made at their first draw, one by one: stream m must still be the m-th
    # child of SeedSequence(seed).spawn(6), so that every seed gives the streams it always gave.
    from netem.models import stream_generator

    seed = link_seed(run_seed=7, src=2, dst=3)
    children = np.random.SeedSequence(seed).spawn(6)
    for m, child in enumerate(children):
        want = np.random.Generator(np.random.PCG64(child))
        lazy = BlockRandom((seed, m), block=64)
        assert [lazy.uniform() for _ in range(100)] == want.random(128)[:100].tolist()
        assert stream_generator(seed=seed, stream=m).standard_normal(5).tolist() == \
            np.random.Generator(np.random.PCG64(child)).standard_normal(5).tolist()


def test_changing_one_link_seed_changes_only_that_link() -> None:
    spec = parse_link_spec(IMPAIRED)
    pairs = [(i, j) for i in range(1, 5) for j in range(1, 5) if i != j]

    def fleet(seeds: dict[tuple[int, int], int]) -> dict[tuple[int, int], list[tuple]]:
        return {p: _fingerprint(schedule(Link(spec, seed=seeds[p]), 1500)) for p in pairs}

    seeds = {(i, j): link_seed(run_seed=7, src=i, dst=j) for i, j in pairs}
    base = fleet(seeds)
    assert len({tuple(v) for v in base.values()}) == len(pairs)  # every link has its own stream
    changed = dict(seeds)
    changed[(2, 3)] = link_seed(run_seed=8, src=2, dst=3)
    other = fleet(changed)
    assert other[(2, 3)] != base[(2, 3)]
    assert all(other[p] == base[p] for p in pairs if p != (2, 3))


def _fate(text: str, n: int = 4000) -> dict[int, float | None]:
    """Delay of each original (None if lost), same seed."""
    out = schedule(Link(parse_link_spec(text), seed=21), n)
    fate: dict[int, float | None] = dict.fromkeys(range(n))
    for d in out:
        if not d.duplicate:
            fate[d.payload] = d.t_arrival - d.t_sent
    return fate


def test_common_random_numbers_across_parameters() -> None:
    base = _fate("delay 50ms 20ms loss gemodel 2% 20% 70% 1%")
    lost = {k for k, v in base.items() if v is None}
    assert 0 < len(lost) < 4000
    # adding duplication changes nothing for the originals
    assert _fate("delay 50ms 20ms loss gemodel 2% 20% 70% 1% duplicate 30%") == base
    # changing the delay changes no loss; changing the loss changes no surviving delay
    assert {k for k, v in _fate("delay 5ms 1ms distribution normal loss gemodel 2% 20% 70% 1%").items() if v is None} == lost
    other = _fate("delay 50ms 20ms loss 30%")
    assert all(other[k] == base[k] for k in base if other[k] is not None and base[k] is not None)
    assert all(v is not None for v in _fate("delay 50ms 20ms").values())


def test_link_seed_is_a_pure_function() -> None:
    assert link_seed(run_seed=1, src=1, dst=2) == link_seed(run_seed=1, src=1, dst=2)
    seeds = {link_seed(run_seed=r, src=i, dst=j) for r in range(3) for i in range(1, 4) for j in range(1, 4)}
    assert len(seeds) == 27
    with pytest.raises(ValueError, match="run_seed"):
        link_seed(run_seed=-1, src=1, dst=2)


def test_wall_time_and_sim_time_behave_the_same() -> None:
    # the same traffic at t = k dt and at t = t0 + k dt (a time.monotonic()-like origin)
    spec = parse_link_spec(IMPAIRED)
    t0 = 123456.789
    a = schedule(Link(spec, seed=5), 3000)
    b = schedule(Link(spec, seed=5), 3000, t0=t0)
    assert [(d.payload, d.duplicate) for d in a] == [(d.payload, d.duplicate) for d in b]
    assert max(abs((x.t_arrival - x.t_sent) - (y.t_arrival - y.t_sent)) for x, y in zip(a, b)) < 1e-9


# ------------------------------------------------------------------------------ live changes


def test_set_spec_keeps_in_flight_schedule() -> None:
    link = Link(parse_link_spec("delay 1s"), seed=0)
    link.send(t=0.0, payload="old")
    link.set_spec(parse_link_spec("delay 10ms"), t=0.5)
    assert link.spec == parse_link_spec("delay 10ms") and link.spec_changed_at == 0.5
    link.send(t=0.5, payload="new")
    assert [(d.payload, d.t_arrival) for d in link.deliver(t=0.6)] == [("new", 0.51)]
    assert [(d.payload, d.t_arrival) for d in link.deliver(t=1.0)] == [("old", 1.0)]
    assert link.stats.reordered == 1


def test_cut_then_clear_restores_delivery() -> None:
    link = Link(parse_link_spec("delay 20ms"), seed=0)
    link.send(t=0.0, payload="in flight")
    link.set_spec(link.spec.with_cut(True), t=0.001)
    for k in range(10):
        link.send(t=0.001 + k * 0.001, payload=f"cut {k}")
    assert [d.payload for d in link.deliver(t=1.0)] == ["in flight"]  # in flight keeps its schedule
    assert link.stats.dropped == 10
    link.set_spec(parse_link_spec("clear"), t=1.0)
    link.send(t=1.0, payload="after")
    assert [d.payload for d in link.deliver(t=1.0)] == ["after"]
    # lifting the cut (rather than clearing) restores the old impairment
    link.set_spec(parse_link_spec("delay 20ms cut"), t=2.0)
    link.send(t=2.0, payload="x")
    link.set_spec(parse_link_spec("delay 20ms cut").with_cut(False), t=2.0)
    link.send(t=2.0, payload="y")
    assert [(d.payload, d.t_arrival) for d in link.deliver(t=3.0)] == [("y", 2.02)]


def test_live_change_keeps_loss_model_state_and_streams() -> None:
    link = Link(parse_link_spec("loss gemodel 100% 0%"), seed=0)  # G->B at once, never back
    link.send(t=0.0, payload=0)
    assert link.stats.ge_state == "bad"
    link.set_spec(parse_link_spec("loss gemodel 0% 0% 50%"), t=0.0)  # same kind: stays bad
    assert link.stats.ge_state == "bad"
    link.set_spec(parse_link_spec("loss state 1%"), t=0.0)  # another kind starts fresh
    assert link.stats.ge_state == "gap_tx"
    link.set_spec(parse_link_spec("loss 1%"), t=0.0)
    assert link.stats.ge_state is None


def test_rate_backlog_survives_a_rate_change() -> None:
    link = Link(parse_link_spec("rate 8kbit"), seed=0)  # 1000 B = 1 s each
    for _ in range(3):
        link.send(t=0.0, payload="q", size_bytes=1000)
    link.set_spec(parse_link_spec("rate 80kbit"), t=0.0)  # 0.1 s each
    link.send(t=0.0, payload="fast", size_bytes=1000)
    arrivals = [round(d.t_arrival, 9) for d in link.deliver(t=10.0)]
    assert arrivals == [1.0, 2.0, 3.0, 3.1]


# ------------------------------------------------------------------------------ statistics


def test_stats_bookkeeping_and_dict() -> None:
    link = Link(parse_link_spec(IMPAIRED), seed=11)
    s0 = link.stats
    assert (s0.sent, s0.delivered, s0.delay_mean_ms, s0.delay_p50_ms, s0.delay_p99_ms) == (0, 0, None, None, None)
    out = []
    for k in range(6000):
        link.send(t=k * 0.002, payload=k)
        out += link.deliver(t=k * 0.002)
        if k == 3000:
            s = link.stats  # mid-run: the invariant holds with messages in flight
            assert s.sent + s.duplicated == s.delivered + s.dropped + link.in_flight
    out += link.deliver(t=1e6)
    s = link.stats
    assert isinstance(s, LinkStats) and dataclasses.is_dataclass(s)
    assert s.sent == 6000 and s.delivered == len(out) and link.in_flight == 0
    assert s.sent + s.duplicated == s.delivered + s.dropped
    assert 0 < sum(d.duplicate for d in out) <= s.duplicated  # a duplicate copy can be lost too
    # reordered: deliveries after a later-sent message (independent count from the deliveries)
    mx, reordered = -1, 0
    for d in out:
        if d.payload < mx:
            reordered += 1
        mx = max(mx, d.payload)
    assert s.reordered == reordered > 0
    # delay figures over the last 4096 deliveries
    last = np.array([(d.t_arrival - d.t_sent) * 1e3 for d in out[-4096:]])
    assert s.delay_mean_ms == pytest.approx(last.mean(), rel=1e-12)
    assert s.delay_p50_ms == pytest.approx(np.percentile(last, 50), rel=1e-12)
    assert s.delay_p99_ms == pytest.approx(np.percentile(last, 99), rel=1e-12)
    assert s.ge_state in ("good", "bad")
    d = s.as_dict()
    assert list(d) == ["sent", "delivered", "dropped", "duplicated", "reordered", "delay_mean_ms", "delay_p50_ms", "delay_p99_ms", "ge_state"]
    assert d == dataclasses.asdict(s)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.sent = 0  # type: ignore[misc]


def test_stats_window_follows_a_live_change() -> None:
    link = Link(parse_link_spec("delay 100ms"), seed=0, stats_window=100)
    schedule(link, 500)
    assert link.stats.delay_p50_ms == pytest.approx(100.0)
    link.set_spec(parse_link_spec("delay 10ms"), t=100.0)
    schedule(link, 500, t0=100.0)
    assert link.stats.delay_mean_ms == pytest.approx(10.0) and link.stats.delay_p99_ms == pytest.approx(10.0)


# ------------------------------------------------------------------------------ argument checks


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_times_are_refused(bad: float) -> None:
    link = Link(LinkSpec(), seed=0)
    with pytest.raises(ValueError, match="t:"):
        link.send(t=bad, payload=0)
    with pytest.raises(ValueError, match="t:"):
        link.deliver(t=bad)
    with pytest.raises(ValueError, match="t:"):
        link.set_spec(LinkSpec(), t=bad)


def test_constructor_checks() -> None:
    with pytest.raises(ValueError, match="seed"):
        Link(LinkSpec(), seed=-1)
    with pytest.raises(TypeError, match="LinkSpec"):
        Link("delay 10ms", seed=0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="size_bytes"):
        Link(parse_link_spec("rate 1mbit"), seed=0).send(t=0.0, payload=0, size_bytes=-1)
