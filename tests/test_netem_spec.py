"""netem.spec: tc-netem words <-> LinkSpec / NetemSpec."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from netem import (
    AcousticSpec,
    GilbertElliottLoss,
    LinkSpec,
    NetemSpec,
    RandomLoss,
    SpecError,
    StateLoss,
    format_link_spec,
    format_netem_spec,
    parse_link_spec,
    parse_netem_spec,
)

# ------------------------------------------------------------------------------------ parsing


def test_empty_and_clear_are_ideal() -> None:
    assert parse_link_spec("") == LinkSpec()
    assert parse_link_spec("   ") == LinkSpec()
    assert parse_link_spec("clear") == LinkSpec()
    assert LinkSpec().is_ideal
    assert not parse_link_spec("delay 1ms").is_ideal
    assert format_link_spec(LinkSpec()) == ""


def test_delay_jitter_correlation_distribution() -> None:
    s = parse_link_spec("delay 10ms 5ms 25% distribution normal")
    assert (s.delay_s, s.jitter_s, s.delay_correlation, s.distribution) == (0.01, 0.005, 0.25, "normal")
    assert parse_link_spec("latency 10ms") == parse_link_spec("delay 10ms")
    assert parse_link_spec("delay 10ms 5ms 25").delay_correlation == 0.25  # '%' optional


@pytest.mark.parametrize(
    "word, seconds",
    [("1s", 1.0), ("1.5sec", 1.5), ("2secs", 2.0), ("250ms", 0.25), ("3msec", 0.003), ("4msecs", 0.004),
     ("100us", 1e-4), ("7usec", 7e-6), ("5usecs", 5e-6), ("20ns", 2e-8), ("1MS", 0.001), ("1e3ms", 1.0), (".5s", 0.5)],
)
def test_time_units(word: str, seconds: float) -> None:
    assert parse_link_spec(f"delay {word}").delay_s == seconds


@pytest.mark.parametrize(
    "word, bit_s",
    [("1bit", 1.0), ("1kbit", 1e3), ("1mbit", 1e6), ("2gbit", 2e9), ("1tbit", 1e12), ("1kibit", 1024.0),
     ("1mibit", 1024.0**2), ("1gibit", 1024.0**3), ("1bps", 8.0), ("1kbps", 8e3), ("1mbps", 8e6), ("1gbps", 8e9),
     ("1kibps", 8 * 1024.0), ("1Mbit", 1e6), ("1MBps", 8e6), ("1.5mbit", 1.5e6)],
)
def test_rate_units_like_tc(word: str, bit_s: float) -> None:
    # tc matches rate suffixes case-insensitively, so 'mbps' is megaBYTES per second, as in tc.
    assert parse_link_spec(f"rate {word}").rate_bit_s == bit_s


def test_rate_overheads() -> None:
    s = parse_link_spec("rate 1mbit -20 48 5")
    assert (s.rate_bit_s, s.packet_overhead, s.cell_size, s.cell_overhead) == (1e6, -20, 48, 5)


def test_loss_forms_and_tc_defaults() -> None:
    assert parse_link_spec("loss 5%").loss == RandomLoss(probability=0.05)
    assert parse_link_spec("loss 5").loss == RandomLoss(probability=0.05)
    assert parse_link_spec("loss random 5% 30%").loss == RandomLoss(probability=0.05, correlation=0.3)
    assert parse_link_spec("drop 5%") == parse_link_spec("loss 5%")
    # loss state P13 -> p31 = 100 - p13, p32 = 0, p23 = 100, p14 = 0 (iproute2 q_netem.c)
    s = parse_link_spec("loss state 10%").loss
    assert isinstance(s, StateLoss)
    assert (s.p13, s.p31, s.p32, s.p23, s.p14) == (0.1, 0.9, 0.0, 1.0, 0.0)
    s = parse_link_spec("loss state 1% 30% 10% 20% 0.5%").loss
    assert (s.p13, s.p31, s.p32, s.p23, s.p14) == (0.01, 0.3, 0.1, 0.2, 0.005)
    # loss gemodel P -> r = 100 - p, 1-h = 100, 1-k = 0 (man tc-netem)
    g = parse_link_spec("loss gemodel 2%").loss
    assert isinstance(g, GilbertElliottLoss)
    assert (g.p, g.r, g.one_minus_h, g.one_minus_k) == (0.02, 0.98, 1.0, 0.0)
    g = parse_link_spec("loss gemodel 2% 20% 70% 1%").loss
    assert (g.p, g.r, g.one_minus_h, g.one_minus_k) == (0.02, 0.2, 0.7, 0.01)


def test_duplicate_reorder_gap_cut_fifo() -> None:
    s = parse_link_spec("delay 10ms reorder 25% 50% gap 5 duplicate 1% 10% cut fifo")
    assert (s.reorder_prob, s.reorder_correlation, s.reorder_gap) == (0.25, 0.5, 5)
    assert (s.duplicate_prob, s.duplicate_correlation, s.cut, s.fifo) == (0.01, 0.1, True, True)
    assert parse_link_spec("delay 10ms reorder 25%").reorder_gap == 1  # tc's default gap
    # tc accepts 'gap' anywhere (it is its own keyword)
    assert parse_link_spec("gap 3 delay 1ms reorder 5%").reorder_gap == 3
    assert parse_link_spec("cut").with_cut(False).is_ideal


@pytest.mark.parametrize(
    "text, word, position",
    [
        ("delay 10xs loss 5%", "10xs", 2),
        ("delay 10", "10", 2),  # a bare number is refused: unit required
        ("delay 10ms 5", "5", 3),
        ("delay 10ms 5ms 120%", "120%", 4),
        ("loss 5% delay -1ms", "-1ms", 4),
        ("loss 101%", "101%", 2),
        ("loss 5%%", "5%%", 2),
        ("loss banana", "banana", 2),
        ("loss state 10% 200%", "200%", 4),
        ("loss gemodel x", "x", 3),
        ("rate 10", "10", 2),  # unit required
        ("rate 1mbyte", "1mbyte", 2),
        ("rate 1mbit 1.5", "1.5", 3),
        ("distribution gauss", "gauss", 2),
        ("duplicate 5% 10% 3%", "3%", 4),
        ("delay 1ms reorder 5% gap 0", "0", 6),
        ("delay 1ms frobnicate", "frobnicate", 3),
        ("delay 1ms limit 1000", "limit", 3),
        ("corrupt 1%", "corrupt", 1),
        ("delay 1ms delay 2ms", "delay", 3),
        ("delay 1ms clear", "clear", 3),
        ("reorder 10%", "reorder", 1),  # tc: reordering needs a delay
        ("delay 1ms gap 3", "gap", 3),  # tc: gap needs reorder
    ],
)
def test_bad_specs_name_the_word(text: str, word: str, position: int) -> None:
    with pytest.raises(SpecError) as info:
        parse_link_spec(text)
    e = info.value
    assert e.word == word and e.position == position
    assert f"'{word}'" in str(e) and f"word {position}" in str(e)


def test_error_message_example_from_the_brief() -> None:
    with pytest.raises(SpecError, match=r"^bad time '10xs' at word 2"):
        parse_link_spec("delay 10xs loss 5%")


@pytest.mark.parametrize("text", ["delay", "loss", "loss state", "rate", "distribution", "delay 1ms reorder"])
def test_missing_argument(text: str) -> None:
    with pytest.raises(SpecError, match="missing"):
        parse_link_spec(text)


def test_state_loss_outgoing_probabilities_must_sum_to_at_most_one() -> None:
    with pytest.raises(SpecError, match="p13 \\+ p14"):
        parse_link_spec("loss state 60% 50% 0% 100% 50%")


@pytest.mark.parametrize(
    "kw, field",
    [({"delay_s": -1.0}, "delay_s"), ({"jitter_s": math.nan}, "jitter_s"), ({"duplicate_prob": 1.5}, "duplicate_prob"),
     ({"reorder_gap": 0}, "reorder_gap"), ({"rate_bit_s": 0.0}, "rate_bit_s"), ({"distribution": "cauchy"}, "distribution"),
     ({"reorder_prob": 0.1}, "reorder"), ({"cell_size": -1}, "cell_size"), ({"packet_overhead": 8}, "rate_bit_s")],
)
def test_linkspec_validates_fields(kw: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        LinkSpec(**kw)


# ------------------------------------------------------------------------------ round trip

_prob = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)
_time = st.one_of(st.just(0.0), st.floats(min_value=0.0, max_value=100.0, allow_nan=False, allow_subnormal=False))
_losses = st.one_of(
    st.none(),
    st.builds(RandomLoss, probability=_prob, correlation=_prob),
    st.tuples(st.floats(0.0, 0.5), st.floats(0.0, 0.5), _prob, st.floats(0.0, 0.5), st.floats(0.0, 0.5)).map(
        lambda v: StateLoss(p13=v[0], p31=v[1], p32=v[2] * (1.0 - v[1]), p23=v[3], p14=v[4])
    ),
    st.builds(StateLoss, p13=_prob),
    st.builds(GilbertElliottLoss, p=_prob, r=_prob, one_minus_h=_prob, one_minus_k=_prob),
    st.builds(GilbertElliottLoss, p=_prob),
)


_acoustic = st.builds(
    AcousticSpec,
    sound_speed_m_s=st.floats(min_value=1e-3, max_value=1e5, allow_subnormal=False),
    freq_hz=st.floats(min_value=1e-3, max_value=1e7, allow_subnormal=False),
    source_level_db=st.floats(min_value=-300.0, max_value=300.0, allow_subnormal=False),
    noise_level_db=st.floats(min_value=-300.0, max_value=300.0, allow_subnormal=False),
    spread=st.floats(min_value=0.0, max_value=4.0, allow_subnormal=False),
    bitrate_bit_s=st.floats(min_value=1.0, max_value=1e12, allow_nan=False),
    bits=st.integers(1, 100_000),
    range_m=st.floats(min_value=1e-3, max_value=1e8, allow_subnormal=False),
    modulation=st.sampled_from(["bpsk", "fsk"]),
    queue=st.integers(0, 1000),
    medium=st.sampled_from(["private", "shared"]),
)


@st.composite
def link_specs(draw: st.DrawFn) -> LinkSpec:
    delay = draw(_time)
    acoustic = draw(st.one_of(st.none(), st.just(AcousticSpec()), _acoustic))
    rate = draw(st.one_of(st.none(), st.floats(min_value=1.0, max_value=1e13, allow_nan=False)))
    if acoustic is not None:  # an acoustic link has its modem's bitrate and no tc reorder
        rate = None
        delay_for_reorder = 0.0
    else:
        delay_for_reorder = delay
    cells = draw(st.tuples(st.integers(-64, 64), st.integers(0, 128), st.integers(-8, 8))) if rate is not None else (0, 0, 0)
    reorder = draw(_prob) if delay_for_reorder > 0 else 0.0
    return LinkSpec(
        delay_s=delay,
        jitter_s=draw(_time),
        delay_correlation=draw(_prob),
        distribution=draw(st.sampled_from(["uniform", "normal", "pareto", "paretonormal"])),
        loss=draw(_losses),
        duplicate_prob=draw(_prob),
        duplicate_correlation=draw(_prob),
        reorder_prob=reorder,
        reorder_correlation=draw(_prob) if delay_for_reorder > 0 else 0.0,
        reorder_gap=draw(st.integers(1, 1000)) if acoustic is None else 1,
        rate_bit_s=rate,
        packet_overhead=cells[0],
        cell_size=cells[1],
        cell_overhead=cells[2],
        fifo=draw(st.booleans()),
        cut=draw(st.booleans()),
        acoustic=acoustic,
    )


@settings(max_examples=300, deadline=None)
@given(link_specs())
def test_round_trip_parse_format(spec: LinkSpec) -> None:
    text = format_link_spec(spec)
    assert parse_link_spec(text) == spec  # exact: every float bit for bit
    assert format_link_spec(parse_link_spec(text)) == text  # canonical


def test_format_is_readable() -> None:
    s = parse_link_spec("delay 0.05s 10000us 25 distribution pareto loss 5 duplicate 1% rate 125kbps")
    assert format_link_spec(s) == "delay 50ms 10ms 25% distribution pareto loss random 5% duplicate 1% rate 1mbit"
    assert format_link_spec(parse_link_spec("loss gemodel 1% 99%")) == "loss gemodel 1%"  # default r omitted
    assert format_link_spec(parse_link_spec("loss state 1% 99% 0% 100% 0%")) == "loss state 1%"
    assert str(parse_link_spec("delay 0.1s cut")) == "delay 100ms cut" and str(LinkSpec()) == "clear"


@settings(max_examples=100, deadline=None)
@given(link_specs(), st.dictionaries(st.tuples(st.integers(1, 20), st.integers(1, 20)).filter(lambda p: p[0] != p[1]), link_specs(), max_size=4))
def test_netem_round_trip(default: LinkSpec, links: dict) -> None:
    spec = NetemSpec(default=default, links=links)
    assert parse_netem_spec(format_netem_spec(spec)) == spec
    assert NetemSpec.from_toml_dict(spec.to_toml_dict()) == spec


# ------------------------------------------------------------------------------ fleet specs


def test_netem_spec_all_links_and_overrides() -> None:
    n = parse_netem_spec("delay 50ms loss 10%")
    assert n.links == {} and n.for_link(src=1, dst=2) == parse_link_spec("delay 50ms loss 10%")

    n = parse_netem_spec("*: delay 20ms; 1->2: cut\n2<->3: loss 5%")
    assert n.default == parse_link_spec("delay 20ms")
    assert n.for_link(src=1, dst=2) == parse_link_spec("cut")  # replaces: no delay on 1->2
    assert n.for_link(src=1, dst=2).delay_s == 0.0
    assert n.for_link(src=2, dst=1) == n.default
    assert n.for_link(src=2, dst=3) == n.for_link(src=3, dst=2) == parse_link_spec("loss 5%")
    assert set(n.links) == {(1, 2), (2, 3), (3, 2)}


def test_netem_spec_last_clause_wins_and_blank_clauses() -> None:
    n = parse_netem_spec("1<->2: loss 5%;; 1->2: cut;\n")
    assert n.for_link(src=1, dst=2).cut and n.for_link(src=2, dst=1).loss == RandomLoss(probability=0.05)
    assert parse_netem_spec("") == NetemSpec()


@pytest.mark.parametrize(
    "text, clause, fragment",
    [
        ("*: delay 20ms; 1->2: delay 10xs", 2, "bad time '10xs' at word 2"),
        ("1->1: cut", 1, "different vessels"),
        ("0->2: cut", 1, "1-based"),
        ("a->b: cut", 1, "bad link 'a->b'"),
        ("delay 1ms; *: delay 2ms", 2, "already set by clause 1"),
    ],
)
def test_netem_spec_errors_name_the_clause(text: str, clause: int, fragment: str) -> None:
    with pytest.raises(SpecError) as info:
        parse_netem_spec(text)
    assert info.value.clause == clause
    assert f"clause {clause}" in str(info.value) and fragment in str(info.value)


def test_netem_from_toml_dict() -> None:
    n = NetemSpec.from_toml_dict({"default": "delay 10ms", "links": {"2->3": "loss 5%", "1<->4": "cut"}})
    assert n.default.delay_s == 0.01
    assert n.for_link(src=2, dst=3).loss == RandomLoss(probability=0.05)
    assert n.for_link(src=4, dst=1).cut and n.for_link(src=1, dst=4).cut
    assert NetemSpec.from_toml_dict({}) == NetemSpec()
    n.check_vessels(n_vessels=4)
    with pytest.raises(SpecError, match="1..3"):
        n.check_vessels(n_vessels=3)


@pytest.mark.parametrize(
    "table, fragment",
    [
        ({"default": "delay 10xs"}, "netem.default: bad time '10xs' at word 2"),
        ({"default": 10}, "netem.default: expected a string"),
        ({"links": {"2->3": "loss 500%"}}, 'netem.links."2->3": bad percentage \'500%\' at word 2'),
        ({"links": {"2-3": "cut"}}, 'netem.links."2-3"'),
        ({"links": {"3->3": "cut"}}, 'netem.links."3->3"'),
        ({"links": {"2->3": 5}}, 'netem.links."2->3": expected a string'),
        ({"links": ["2->3"]}, "netem.links: expected a table"),
        ({"defaults": "delay 1ms"}, "netem.defaults: unknown field"),
    ],
)
def test_netem_from_toml_dict_errors_name_the_field(table: dict, fragment: str) -> None:
    with pytest.raises(SpecError) as info:
        NetemSpec.from_toml_dict(table)
    assert fragment in str(info.value)


def test_netem_spec_is_frozen_and_hashable() -> None:
    n = parse_netem_spec("*: delay 1ms; 1->2: cut")
    with pytest.raises(dataclasses.FrozenInstanceError):
        n.default = LinkSpec()  # type: ignore[misc]
    with pytest.raises(TypeError):
        n.links[(1, 3)] = LinkSpec()  # type: ignore[index]
    assert hash(n) == hash(parse_netem_spec("1->2: cut; *: delay 1ms"))
