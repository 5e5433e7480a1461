"""netem.acoustic and acoustic links: Thorp, TL, SNR, BER, PER; delay = d / c + bits / bitrate; range;
the modem's queue; delivery ratios against the model's prediction; bad words refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.run.linkbus import LinkBus
from netem import Link, SpecError, parse_link_spec, parse_netem_spec
from netem.acoustic import bit_error_rate, packet_error_rate, snr_db, thorp_db_per_km, transmission_loss_db

# ------------------------------------------------------------------------------------ physics


# Thorp's alpha (dB/km) as printed, to three decimals, by independent sources that evaluated the formula
# (alpha = 0.11 f^2/(1+f^2) + 44 f^2/(4100+f^2) + 2.75e-4 f^2 + 0.003, f in kHz): 5 kHz 0.382,
# 10 kHz 1.187, 15 kHz 2.463, 25 kHz 6.105; 1 kHz 0.069 and 50 kHz 17.467 by hand.
@pytest.mark.parametrize("f_khz, printed", [(1.0, 0.069), (5.0, 0.382), (10.0, 1.187), (15.0, 2.463),
                                            (25.0, 6.105), (50.0, 17.467)])
def test_thorp_against_printed_values(f_khz: float, printed: float) -> None:
    assert round(thorp_db_per_km(f_khz), 3) == printed


def test_thorp_grows_with_frequency() -> None:
    a = [thorp_db_per_km(f) for f in (0.5, 1, 2, 5, 10, 20, 50, 100)]
    assert all(x < y for x, y in zip(a, a[1:]))


# alpha(10 kHz) by hand: 0.11*100/101 + 44*100/4200 + 0.0275 + 0.003 = 1.18702993...
ALPHA10 = 0.11 * 100 / 101 + 44 * 100 / 4200 + 0.0275 + 0.003


@pytest.mark.parametrize("d, spread, tl", [
    (1000.0, 1.5, 45.0 + ALPHA10),          # 15 log10(1000) = 45
    (100.0, 2.0, 40.0 + 0.1 * ALPHA10),     # spherical: 20 log10(100) = 40
    (10.0, 1.0, 10.0 + 0.01 * ALPHA10),     # cylindrical
    (0.5, 1.5, 1e-3 * ALPHA10),             # clamped to 1 m: no spreading loss below 1 m
])
def test_transmission_loss_by_hand(d: float, spread: float, tl: float) -> None:
    assert transmission_loss_db(d, spread, thorp_db_per_km(10.0)) == pytest.approx(tl, abs=1e-12)


def test_snr_by_hand() -> None:
    # SL 170 dB, NL 50 dB, 1 km at 10 kHz, practical spreading: 170 - (45 + 1.187) - 50 = 73.813 dB
    assert snr_db(1000.0, 1.5, thorp_db_per_km(10.0), 170.0, 50.0) == pytest.approx(170 - 45 - ALPHA10 - 50, abs=1e-12)
    # 2 km at 25 kHz: 15 log10(2000) = 49.515 dB, 2 km * 6.105 dB/km = 12.21 dB
    assert snr_db(2000.0, 1.5, thorp_db_per_km(25.0), 140.0, 70.0) == pytest.approx(
        140 - 15 * math.log10(2000) - 2 * thorp_db_per_km(25.0) - 70, abs=1e-12)
    assert snr_db(2000.0, 1.5, thorp_db_per_km(25.0), 140.0, 70.0) == pytest.approx(8.275, abs=1e-3)


def test_bit_error_rates_textbook() -> None:
    # textbook operating points: BPSK reaches BER 1e-5 at Eb/N0 = 9.6 dB; non-coherent BFSK at
    # 2 ln(5e4) = 21.64 (13.35 dB); at 0 dB BFSK is 0.5 e^-0.5 = 0.3033, BPSK 0.5 erfc(1) = 0.0786
    assert bit_error_rate(9.6, 0) == pytest.approx(1.0e-5, rel=0.05)
    assert bit_error_rate(10 * math.log10(2 * math.log(5e4)), 1) == pytest.approx(1.0e-5, rel=1e-9)
    assert bit_error_rate(0.0, 1) == pytest.approx(0.30327, abs=1e-5)
    assert bit_error_rate(0.0, 0) == pytest.approx(0.07865, abs=1e-5)
    assert bit_error_rate(-40.0, 0) == pytest.approx(0.5, abs=0.01)  # noise only: a coin toss


def test_packet_error_rate_and_range() -> None:
    alpha = thorp_db_per_km(25.0)
    ber = bit_error_rate(snr_db(1150.0, 1.5, alpha, 120.0, 60.0), 0)
    assert 1e-4 < ber < 1e-2
    per = packet_error_rate(1150.0, 1.5, alpha, 120.0, 60.0, 400, 0, 2000.0)
    assert per == pytest.approx(1.0 - (1.0 - ber) ** 400, rel=1e-12)
    assert packet_error_rate(2000.0, 1.5, alpha, 170.0, 50.0, 400, 0, 2000.0) < 1e-12  # at the range: fine
    assert packet_error_rate(2000.001, 1.5, alpha, 170.0, 50.0, 400, 0, 2000.0) == 1.0  # beyond: nothing
    assert packet_error_rate(float("nan"), 1.5, alpha, 170.0, 50.0, 400, 0, 2000.0) == 1.0


# ------------------------------------------------------------------------------------ the link


def _send_spaced(link: Link, *, n: int, d: float, period: float = 1.0) -> list:
    for k in range(n):
        link.send(t=k * period, payload=k, distance_m=d)
    return link.deliver(t=n * period + 100.0)


@pytest.mark.parametrize("d", [0.0, 7.5, 15.0, 1000.0, 1999.0])
def test_delay_is_distance_over_c_plus_serialisation_exactly(d: float) -> None:
    link = Link(parse_link_spec("acoustic c 1480m/s bitrate 4800bit bits 400"), seed=3)
    out = _send_spaced(link, n=50, d=d)  # one every second: the transmitter is idle at every send
    assert len(out) == 50
    ser = 400 / 4800
    for k, dv in enumerate(out):
        assert dv.payload == k
        assert dv.t_arrival == (k * 1.0 + ser) + d / 1480.0  # bit for bit
    assert 10.0 / 1500 == pytest.approx(0.00667, abs=1e-5)  # the brief's figure: 10 m ~ 7 ms


def test_lockstep_bus_delay_and_true_positions() -> None:
    """Through LinkBus as the engine drives it: positions set per sample, delivery at sample times."""
    n = 2
    adj = np.array([[0.0, 1.0], [1.0, 0.0]])
    bus = LinkBus(spec=parse_netem_spec("acoustic bitrate 19200bit bits 192"), n=n, adjacency=adj, seed=1)
    h = 0.001
    pos = np.array([[0.0, 0.0, 0.0], [30.0, 40.0, 0.0]])  # 50 m apart
    got = []
    for k in range(200):
        bus.set_positions(positions=pos)
        if k % 20 == 0:
            bus.publish(src=0, t=k * h, payload=k)
        got += bus.deliver(dst=1, t=k * h)
    # arrival = send + 192/19200 (10 ms) + 50/1500 (33.3 ms): first sample at or after it
    assert [d.payload for d in got] == list(range(0, 160, 20))
    for d in got:
        assert d.t_arrival == (d.t_sent + 0.01) + 50.0 / 1500.0


def test_nothing_beyond_range() -> None:
    link = Link(parse_link_spec("acoustic range 500m"), seed=5)
    assert _send_spaced(link, n=200, d=500.5) == []
    assert link.stats.dropped == 200
    link2 = Link(parse_link_spec("acoustic range 500m"), seed=5)
    assert len(_send_spaced(link2, n=200, d=499.5)) == 200  # SNR ~ 70 dB inside: all arrive


def test_busy_transmitter_queues_then_drops() -> None:
    # 125 ms per packet (1200 bits at 9600 bit/s), a message every 46.875 ms (3/64 s), 0 m apart
    # (binary fractions: every time below is exact)
    link = Link(parse_link_spec("acoustic bits 1200 queue 1"), seed=1)
    for k in range(10):
        link.send(t=k * 0.046875, payload=k, distance_m=0.0)
    out = link.deliver(t=100.0)
    # by hand: 0 sends [0, .125]; 1 waits, [.125, .25]; 2 (.094) finds one waiting: dropped; 3 (.141)
    # waits, [.25, .375]; 4, 5 dropped; 6 (.281) [.375, .5]; 7 dropped; 8 (.375) [.5, .625]; 9 dropped
    assert [d.payload for d in out] == [0, 1, 3, 6, 8]
    assert [d.t_arrival for d in out] == [0.125, 0.25, 0.375, 0.5, 0.625]
    assert link.stats.dropped == 5
    q0 = Link(parse_link_spec("acoustic bits 1200 queue 0"), seed=1)
    for k in range(10):
        q0.send(t=k * 0.046875, payload=k, distance_m=0.0)
    # never waits: 0 [0, .125]; 3 (.141) [.141, .266]; 6 (.281) [.281, .406]; 9 (.422): busy means dropped
    assert [d.payload for d in q0.deliver(t=100.0)] == [0, 3, 6, 9]


def test_acoustic_needs_a_distance() -> None:
    link = Link(parse_link_spec("acoustic"), seed=1)
    with pytest.raises(ValueError, match="distance"):
        link.send(t=0.0, payload=1)
    with pytest.raises(ValueError, match="distance"):
        link.send(t=0.0, payload=1, distance_m=-1.0)
    for bad in (math.nan, math.inf):  # a diverged run's positions: lost, not a crash
        link.send(t=0.0, payload=1, distance_m=bad)
    assert link.deliver(t=1e9) == [] and link.stats.dropped == 2
    bus = LinkBus(spec=parse_netem_spec("acoustic"), n=2, adjacency=np.ones((2, 2)) - np.eye(2), seed=1)
    with pytest.raises(ValueError, match="positions"):
        bus.publish(src=0, t=0.0, payload=1)


def _tolerance(p_sum: float, var_sum: float) -> float:
    """4.5 standard deviations of a sum of independent Bernoulli outcomes (false alarm ~ 7e-6)."""
    return 4.5 * math.sqrt(var_sum) + 1.0


# the link budget for the statistical tests: FSK, SL 120 dB, NL 60 dB, 25 kHz, 256 bits
BUDGET = "acoustic sl 120dB nl 60dB modulation fsk"


def _per(d: float) -> float:
    """The model's PER, computed here independently (math only) for the prediction."""
    f2 = 25.0**2
    alpha = 0.11 * f2 / (1 + f2) + 44 * f2 / (4100 + f2) + 2.75e-4 * f2 + 0.003
    snr = 120.0 - (15.0 * math.log10(d) + alpha * d / 1000.0) - 60.0
    ber = 0.5 * math.exp(-0.5 * 10 ** (snr / 10))
    return 1.0 - (1.0 - ber) ** 256


def test_delivery_ratio_at_a_fixed_range() -> None:
    d = 870.0  # SNR ~ 10.9 dB: PER ~ 0.34
    p = 1.0 - _per(d)
    assert 0.6 < p < 0.7
    n = 20_000
    link = Link(parse_link_spec(BUDGET), seed=11)
    got = len(_send_spaced(link, n=n, d=d))
    assert abs(got - n * p) <= _tolerance(n * p, n * p * (1 - p)), (got, n * p)


def test_moving_apart_lowers_the_delivery_ratio_as_predicted() -> None:
    """Two vessels drift apart from 700 m to 1000 m over a run (LinkBus fed true positions per
    sample, as in the engine): the delivered count per phase matches sum(1 - PER(d_k))."""
    adj = np.array([[0.0, 1.0], [1.0, 0.0]])
    bus = LinkBus(spec=parse_netem_spec(BUDGET), n=2, adjacency=adj, seed=4)
    steps, period = 24_000, 0.05  # one pose every 50 ms (the modem needs 26.7 ms per packet)
    dist = np.linspace(700.0, 1000.0, steps)
    sent_phase = np.repeat(np.arange(4), steps // 4)
    delivered = np.zeros(4)
    for k in range(steps):
        bus.set_positions(positions=[(0.0, 0.0, 0.0), (dist[k] * 0.6, dist[k] * 0.8, 0.0)])
        bus.publish(src=0, t=k * period, payload=int(sent_phase[k]))
        for dv in bus.deliver(dst=1, t=k * period):
            delivered[dv.payload] += 1
    for dv in bus.deliver(dst=1, t=steps * period + 10):
        delivered[dv.payload] += 1
    q = np.array([1.0 - _per(x) for x in dist])
    for ph in range(4):
        qs = q[sent_phase == ph]
        exp, var = qs.sum(), (qs * (1 - qs)).sum()
        assert abs(delivered[ph] - exp) <= _tolerance(exp, var), (ph, delivered[ph], exp)
    ratios = delivered / (steps // 4)
    assert all(a > b for a, b in zip(ratios, ratios[1:])), ratios
    assert ratios[0] > 0.9 and ratios[-1] < 0.2  # the channel closes as they part


def test_tc_words_compose_and_streams_are_separate() -> None:
    """'acoustic ... delay 5ms 2ms loss 10%': the tc delay adds, the tc loss removes ~10 % more, and the
    tc delay draws are those of the plain link with the same seed (common random numbers)."""
    n, d = 4000, 15.0
    plain = Link(parse_link_spec("delay 5ms 2ms"), seed=9)
    ac = Link(parse_link_spec("acoustic delay 5ms 2ms"), seed=9)
    a = _send_spaced(plain, n=n, d=d)
    b = _send_spaced(ac, n=n, d=d)
    ser = 256 / 9600
    assert [x.t_arrival - x.t_sent for x in a] == pytest.approx([y.t_arrival - y.t_sent - ser - d / 1500 for y in b],
                                                               abs=1e-12)
    lossy = Link(parse_link_spec("acoustic delay 5ms 2ms loss 10%"), seed=9)
    got = len(_send_spaced(lossy, n=n, d=d))
    assert abs(got - 0.9 * n) <= _tolerance(0.9 * n, n * 0.09)


def test_live_change_to_acoustic_and_back() -> None:
    bus = LinkBus(spec=parse_netem_spec("delay 10ms"), n=2, adjacency=np.ones((2, 2)) - np.eye(2), seed=2,
                  positions=np.array([[0.0, 0.0, 0.0], [0.0, 150.0, 0.0]]))
    bus.publish(src=0, t=0.0, payload="plain")
    bus.apply_update("acoustic", t=1.0)
    assert bus.acoustic
    bus.publish(src=0, t=1.0, payload="acoustic")
    bus.apply_update("clear", t=2.0)
    bus.publish(src=0, t=2.0, payload="ideal")
    out = bus.deliver(dst=1, t=10.0)
    delays = {d.payload: d.t_arrival - d.t_sent for d in out}
    assert delays["plain"] == pytest.approx(0.01)
    assert delays["acoustic"] == pytest.approx(256 / 9600 + 0.1)
    assert delays["ideal"] == 0.0


# ------------------------------------------------------------------------------------ the words


@pytest.mark.parametrize("text, word, position", [
    ("acoustic c 1500", "1500", 3),
    ("acoustic c 1500km/s", "1500km/s", 3),
    ("acoustic freq 25", "25", 3),
    ("acoustic freq 0kHz", "0kHz", 3),
    ("acoustic sl 170", "170", 3),
    ("acoustic nl 5OdB", "5OdB", 3),
    ("acoustic spread 4.5", "4.5", 3),
    ("acoustic spread x", "x", 3),
    ("acoustic bitrate 9600", "9600", 3),
    ("acoustic bits 0", "0", 3),
    ("acoustic bits 2.5", "2.5", 3),
    ("acoustic range 2", "2", 3),
    ("acoustic range 0m", "0m", 3),
    ("acoustic modulation qam", "qam", 3),
    ("acoustic queue -1", "-1", 3),
    ("acoustic range 1km range 2km", "range", 4),
    ("delay 5ms acoustic rate 1kbit", "rate", 4),
    ("acoustic delay 10ms reorder 5%", "reorder", 4),
    ("acoustic acoustic", "acoustic", 2),
    ("acoustic c", "c", 2),
    ("accoustic", "accoustic", 1),
])
def test_bad_acoustic_words_are_named(text: str, word: str, position: int) -> None:
    with pytest.raises(SpecError) as ei:
        parse_link_spec(text)
    assert ei.value.word == word and ei.value.position == position, str(ei.value)
    assert repr(word) in str(ei.value) or f"'{word}'" in str(ei.value)


def test_acoustic_words_defaults_and_units() -> None:
    a = parse_link_spec("acoustic").acoustic
    assert a is not None
    assert (a.sound_speed_m_s, a.freq_hz, a.source_level_db, a.noise_level_db, a.spread, a.bitrate_bit_s, a.bits,
            a.range_m, a.modulation, a.queue) == (1500.0, 25e3, 170.0, 50.0, 1.5, 9600.0, 256, 2000.0, "bpsk", 1)
    b = parse_link_spec("acoustic c 1.48e3m/s freq 9500Hz sl 150dB nl -3dB spread 2 bitrate 1.2kbps bits 64 "
                        "range 750m modulation FSK queue 0").acoustic
    assert (b.sound_speed_m_s, b.freq_hz, b.noise_level_db, b.bitrate_bit_s, b.range_m, b.modulation, b.queue) == (
        1480.0, 9500.0, -3.0, 9600.0, 750.0, "fsk", 0)
    assert str(parse_link_spec("loss 1% acoustic range 1.5km")) == "acoustic range 1.5km loss random 1%"


# ------------------------------------------------------------------------------------ shared medium


def _line_bus(spec: str, xs=(0.0, 100.0, 200.0)) -> LinkBus:
    """Vessels 0 - 1 - 2 on a line (path graph), 100 m apart by default."""
    adj = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    return LinkBus(spec=parse_netem_spec(spec), n=3, adjacency=adj, seed=1,
                   positions=np.array([[x, 0.0, 0.0] for x in xs]))


def _check_invariant(bus: LinkBus) -> None:
    for lk in bus.links.values():
        st = lk.stats
        assert st.sent + st.duplicated == st.delivered + st.dropped + lk.in_flight


@pytest.mark.parametrize("order", [(0, 2), (2, 0)])
def test_shared_medium_overlapping_receptions_collide(order):
    bus = _line_bus("acoustic medium shared")
    for src in order:  # 0 and 2 transmit at once: both packets reach 1 over [67 ms, 93 ms]
        bus.publish(src=src, t=0.0, payload=src)
    assert bus.deliver(dst=1, t=10.0) == []
    assert bus.collisions == [0, 2, 0]
    assert bus.deliver(dst=0, t=10.0) == []  # vessel 1 sent nothing
    _check_invariant(bus)
    # 1 ms apart, the receptions (26.7 ms long) still overlap; 30 ms apart they do not
    bus.publish(src=0, t=20.0, payload="a")
    bus.publish(src=2, t=20.001, payload="b")
    bus.publish(src=0, t=40.0, payload="c")
    bus.publish(src=2, t=40.03, payload="d")
    assert [d.payload for d in bus.deliver(dst=1, t=50.0)] == ["c", "d"]
    assert bus.collisions == [0, 4, 0]
    _check_invariant(bus)


def test_shared_medium_edges_and_what_does_not_collide():
    ser = 256 / 9600
    # back to back: b's first bit arrives exactly when a's last bit does (equal ranges): no overlap
    bus = _line_bus("acoustic medium shared")
    bus.publish(src=0, t=0.0, payload="a")
    bus.publish(src=2, t=ser, payload="b")
    assert [d.payload for d in bus.deliver(dst=1, t=10.0)] == ["a", "b"]
    # one sender's packets to one receiver queue, they never collide; 1's broadcast to 0 and 2 is fine
    bus = _line_bus("acoustic medium shared queue 5")
    for k in range(3):
        bus.publish(src=0, t=0.0, payload=k)
    bus.publish(src=1, t=0.0, payload="x")
    assert [d.payload for d in bus.deliver(dst=1, t=10.0)] == [0, 1, 2]
    assert [d.payload for d in bus.deliver(dst=0, t=10.0)] == ["x"] == [d.payload for d in bus.deliver(dst=2, t=10.0)]
    assert bus.collisions == [0, 0, 0]
    # private medium (the default): simultaneous packets both arrive
    bus = _line_bus("acoustic")
    bus.publish(src=0, t=0.0, payload=0)
    bus.publish(src=2, t=0.0, payload=2)
    assert sorted(d.payload for d in bus.deliver(dst=1, t=10.0)) == [0, 2]
    # a sender beyond the range neither arrives nor interferes
    bus = _line_bus("acoustic medium shared range 500m", xs=(0.0, 100.0, 700.0))
    bus.publish(src=0, t=0.0, payload=0)
    bus.publish(src=2, t=0.0, payload=2)
    assert [d.payload for d in bus.deliver(dst=1, t=10.0)] == [0]
    assert bus.collisions == [0, 0, 0]
    _check_invariant(bus)


def test_shared_medium_words():
    assert parse_link_spec("acoustic medium shared").acoustic.medium == "shared"
    assert str(parse_link_spec("acoustic medium private")) == "acoustic"
    with pytest.raises(SpecError) as ei:
        parse_link_spec("acoustic medium air")
    assert ei.value.word == "air" and ei.value.position == 3
