"""Property-based fuzzing of the boundaries (issue 10): the wire decoders, the scenario loader and the
numeric command-line options. Whatever comes in, the answer is a value or the boundary's own error
(None + a counted drop, ScenarioError naming the file, exit 2 naming the option), never another
exception."""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
import re
from pathlib import Path

import msgspec
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from fleet.transport import options, wire
from fleet.run.scenario import CONTROLLERS, ScenarioError, configure, parse_scenario

REPO = Path(__file__).resolve().parents[1]
PAPER_TEXT = (REPO / "scenarios" / "paper.toml").read_text()
SRC = "fuzzed/paper.toml"
#: FLEET_FUZZ_EXAMPLES=N fuzzes deeper (the suite's default keeps this file at ~15 s)
FUZZ = settings(max_examples=int(os.environ.get("FLEET_FUZZ_EXAMPLES", "120")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


# ---- (a) every wire decoder --------------------------------------------------------------------------


def _samples() -> list[wire.Msg]:
    """One valid instance of every message type (each with floats where the type has them)."""
    z6 = (0.0,) * 6
    pose = wire.Pose(src=2, step=7, t=0.007, seq=7, eta=(1, 2, 3, 0.1, 0.2, 0.3), nu=(0.5,) * 6, wall=1.0)
    return [
        wire.VesselState(vessel=1, step=7, t=0.007, eta=(1.0,) * 6, nu=z6, eta_meas=(1.1,) * 6, nu_meas=z6),
        pose,
        wire.PoseBundle(dst=1, step=7, t=0.007, poses=(pose, pose)),
        wire.Control(vessel=3, step=7, t=0.007, tau=(1e4, -2e4, 3.0, 0.0, 0.0, 5.5), v_hat=(0.1,) * 6),
        wire.Telemetry(vessel=1, step=7, t=0.007, e=z6, z=(1.0,) * 6, v_tilde=z6, theta=(0.5,) * 24, vartheta=z6,
                       tau=z6, neighbour_ages={2: 0.01}, active=(2,), period_jitter_ms=0.1,
                       link_delays={2: (1.0, 2.0, 3)}, state_delay=(0.5, 0.9, 10)),
        wire.Formation(version=2, edges=((1, 2, (10.0, 0, 0, 0, 0, 0)),), offsets=((1, (5.0, 0, 0, 0, 0, 0)),)),
        wire.NetemConfig(version=1, spec="delay 50ms", apply_at_step=3, t=0.5),
        wire.NetemAck(version=1, ok=True, applied_at_step=3, t=0.5),
        wire.LinkStatsMsg(step=10, t=0.01, links={"1->2": wire.LinkStat(sent=3, delay_mean_ms=50.0)}),
        wire.Command(name="set_noise", args={"std": 0.1, "vessel": 2}, t=0.25),
        wire.Clock(step=5, t=0.005, wall=1.7e9),
        wire.Membership(step=7, t=0.07, members=(1, 2, 4), departures=(0, 1, 0)),
        wire.Hello(role="agent", ident="3", pid=12, t=0.5),
        wire.Ready(role="agent", ident="3", t=0.5),
        wire.RunInfo(scenario_text=PAPER_TEXT, scenario_source="scenarios/paper.toml", controller="blc",
                     case="nominal", reference="shared", t_end=2.0, control_hz=100.0, seed=1, input_delay=0,
                     netem="delay 10ms",
                     faults=("1 agent2 stop",), mode="lockstep", pace=0.5),
    ]


SAMPLES = _samples()


def test_samples_cover_every_type():
    assert {type(m) for m in SAMPLES} == set(wire.MESSAGE_TYPES)


def _one(dec: wire.Decoder, payload) -> object:
    """Decode once: never raises, and exactly one of decoded/dropped moves."""
    before = (dec.decoded, dec.dropped)
    out = dec.decode(payload)
    if out is None:
        assert (dec.decoded, dec.dropped) == (before[0], before[1] + 1)
    else:
        assert (dec.decoded, dec.dropped) == (before[0] + 1, before[1])
    return out


def _float_paths(obj, path=()):
    """Paths to every float in a decoded (builtin) msgpack tree."""
    if isinstance(obj, float):
        yield path
    elif isinstance(obj, list):
        for k, v in enumerate(obj):
            yield from _float_paths(v, path + (k,))
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _float_paths(v, path + (k,))


def _set(obj, path, value):
    for k in path[:-1]:
        obj = obj[k]
    obj[path[-1]] = value


msg_types = st.sampled_from(wire.MESSAGE_TYPES)


@FUZZ
@given(t=msg_types, payload=st.binary(max_size=400))
def test_random_bytes(t, payload):
    out = _one(wire.Decoder(t), payload)
    assert out is None or isinstance(out, t)


@FUZZ
@given(data=st.data())
def test_truncated_and_oversized(data):
    msg = data.draw(st.sampled_from(SAMPLES))
    b = wire.encode(msg)
    dec = wire.Decoder(type(msg))
    n = data.draw(st.integers(0, len(b) - 1))
    assert _one(dec, b[:n]) is None  # a prefix of a valid message
    extra = data.draw(st.binary(min_size=1, max_size=64))
    assert _one(dec, b + extra) is None  # trailing bytes
    assert _one(dec, b) == msg  # the valid one still decodes
    assert _one(wire.AnyDecoder(), b + extra) is None


@FUZZ
@given(data=st.data())
def test_wrong_version(data):
    msg = data.draw(st.sampled_from(SAMPLES))
    raw = msgspec.msgpack.decode(wire.encode(msg))
    raw[1] = data.draw(st.one_of(st.integers(-2**63, 2**63 - 1).filter(lambda v: v != wire.WIRE_VERSION),
                                 st.text(max_size=3), st.none(), st.floats(allow_nan=True)))
    dec = wire.Decoder(type(msg))
    assert _one(dec, msgspec.msgpack.encode(raw)) is None


@FUZZ
@given(data=st.data(), bad=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_nonfinite_anywhere_is_dropped(data, bad):
    """Every float of every message type is a finite field: NaN/inf in any of them is dropped."""
    msg = data.draw(st.sampled_from(SAMPLES))
    raw = msgspec.msgpack.decode(wire.encode(msg))
    paths = list(_float_paths(raw))
    assert paths, type(msg).__name__
    _set(raw, data.draw(st.sampled_from(paths)), bad)
    dec = wire.Decoder(type(msg))
    assert _one(dec, msgspec.msgpack.encode(raw)) is None
    assert dec.reasons["nonfinite"] == 1, dec.reasons


@FUZZ
@given(data=st.data())
def test_mutated_trees(data):
    """A valid message with one element replaced by anything msgpack can carry (huge arrays,
    strings, maps, huge ints): a valid message or a counted drop."""
    msg = data.draw(st.sampled_from(SAMPLES))
    raw = msgspec.msgpack.decode(wire.encode(msg))
    leaf = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(), st.text(max_size=8),
                     st.binary(max_size=8))
    value = data.draw(st.one_of(leaf, st.lists(leaf, max_size=30), st.dictionaries(st.text(max_size=3), leaf,
                                                                                  max_size=3),
                                st.just([0.0] * 5000)))
    k = data.draw(st.integers(0, len(raw) - 1))
    raw[k] = value
    out = _one(wire.Decoder(type(msg)), msgspec.msgpack.encode(raw))
    if out is not None:
        assert isinstance(out, type(msg)) and out.v == wire.WIRE_VERSION


@FUZZ
@given(payload=st.one_of(st.none(), st.integers(), st.text(max_size=20), st.lists(st.integers(), max_size=3)))
def test_not_bytes(payload):
    dec = wire.AnyDecoder()
    assert _one(dec, payload) is None and dec.reasons["not-bytes"] == 1


# ---- (b) the scenario loader -------------------------------------------------------------------------

_NUM = re.compile(r"(?<![\w.])[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w.])")


def _number_spans(text: str) -> list[tuple[int, int]]:
    """(start, end) of every number on the right of `key = ...` outside strings and comments."""
    spans, pos = [], 0
    for line in text.splitlines(keepends=True):
        code = line.split("#", 1)[0]
        if "=" in code and '"' not in code:
            eq = code.index("=")
            spans += [(pos + m.start(), pos + m.end()) for m in _NUM.finditer(code, eq + 1)]
        pos += len(line)
    return spans


SPANS = _number_spans(PAPER_TEXT)
NONFINITE_WORDS = ("nan", "inf", "-inf", "+inf")
REPLACEMENTS = st.one_of(
    st.sampled_from(NONFINITE_WORDS + ("1e308", "-1e308", "1e-308", "-1", "0", "0.0", "-0.0", "1e12", "1e13",
                                       "9223372036854775808", '"x"', "true", "[]", "{}", "[1.0, nan]", "{ a = 1 }")),
    st.integers(1, 3000).map(lambda n: "[" + ", ".join(["1.0"] * n) + "]"),  # a huge array
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
)


def test_spans_cover_the_numbers():
    assert len(SPANS) > 80  # every vessel, gain and graph number of paper.toml
    assert all(re.fullmatch(_NUM.pattern, PAPER_TEXT[a:b]) for a, b in SPANS)


def _check(text: str) -> object:
    """The loader's contract: a Scenario (which also configures) or a ScenarioError naming the file."""
    try:
        sc = parse_scenario(text, source=SRC)
    except ScenarioError as exc:
        assert str(exc).startswith(f"{SRC}: "), exc
        return exc
    for c in CONTROLLERS:
        try:
            configure(sc, controller=c)
        except ScenarioError as exc:  # e.g. a t_end whose recording is above the bound
            assert str(exc).startswith(("--", f"{SRC}: ")), exc
    return sc


@FUZZ
@given(data=st.data())
def test_mutated_values(data):
    picks = data.draw(st.lists(st.sampled_from(range(len(SPANS))), min_size=1, max_size=3, unique=True))
    reps = [data.draw(REPLACEMENTS) for _ in picks]
    text = PAPER_TEXT
    for k, r in sorted(zip(picks, reps), key=lambda p: -SPANS[p[0]][0]):  # right to left: spans stay valid
        a, b = SPANS[k]
        text = text[:a] + r + text[b:]
    out = _check(text)
    if any(r in NONFINITE_WORDS or "nan" in r for r in reps):
        assert isinstance(out, ScenarioError), f"a NaN/inf was accepted: {reps}"


TABLES = ("", "[rates]", "[vessel]", "[graph]", "[trajectory]", "[estimator]", "[controller.blc]",
          "[cases.noise.noise]")


@FUZZ
@given(data=st.data())
def test_unknown_keys_are_refused(data):
    lines = PAPER_TEXT.splitlines(keepends=True)
    heads = [k for k, ln in enumerate(lines) if ln.strip() in TABLES[1:]]
    at = data.draw(st.sampled_from([0] + heads))
    key = data.draw(st.from_regex(r"[a-z][a-z_]{0,10}", fullmatch=True))
    text = "".join(lines[:at + 1]) + f"{key}_x = 1.0\n" + "".join(lines[at + 1:]) if at else f"{key}_x = 1.0\n" + PAPER_TEXT
    out = _check(text)
    assert isinstance(out, ScenarioError) and f"{key}_x" in str(out), out


@FUZZ
@given(cut=st.integers(0, len(PAPER_TEXT)), junk=st.text(max_size=20))
def test_truncated_text(cut, junk):
    _check(PAPER_TEXT[:cut] + junk)


@FUZZ
@given(text=st.text(max_size=300))
def test_arbitrary_text(text):
    assert isinstance(_check(text), ScenarioError)


# ---- (c) the numeric options --------------------------------------------------------------------------

TYPES = {
    options.seed_value: lambda x: isinstance(x, int) and 0 <= x <= options.SEED_MAX,
    options.positive_int: lambda x: isinstance(x, int) and x >= 1,
    options.nonneg_int: lambda x: isinstance(x, int) and x >= 0,
    options.port_value: lambda x: isinstance(x, int) and 1 <= x <= 65535,
    options.positive_seconds: lambda x: isinstance(x, float) and 0 < x < math.inf,
    options.rate_hz: lambda x: isinstance(x, float) and 0 < x <= options.RATE_MAX_HZ,
}

option_text = st.one_of(
    st.integers(-2**70, 2**70).map(str),
    st.floats().map(repr),
    st.sampled_from(["nan", "inf", "-inf", "1e308", "1e-308", "1e400", "", " ", "0x10", "1_000", "1.5", "--", "1e9"]),
    st.text(max_size=6),
)


@FUZZ
@given(text=option_text, typ=st.sampled_from(list(TYPES)))
def test_option_types(text, typ):
    """A value in range, or ArgumentTypeError with a message that quotes the text."""
    try:
        x = typ(text)
    except argparse.ArgumentTypeError as exc:
        assert "expected" in str(exc) and repr(text) in str(exc)
        return
    assert TYPES[typ](x), (text, x)


@FUZZ
@given(text=st.one_of(st.text(max_size=12), st.from_regex(r"[A-Za-z0-9_-]{1,12}", fullmatch=True)))
def test_run_id(text):
    from fleet.transport import keys

    try:
        rid = options.run_id(text)
    except argparse.ArgumentTypeError as exc:
        assert repr(text) in str(exc)
        with pytest.raises(ValueError):
            keys.validate_run(text)
        return
    assert keys.run_prefix(run=rid) == f"fleet/{rid}"


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(option=st.sampled_from(["--t-end", "--control-rate", "--seed"]), value=option_text)
@example(option="--control-rate", value="0.015625")  # found by hypothesis: the error named the file's t_end
def test_sim_parser(option, value):
    """`fleet sim`'s parser: a value, or exit 2 naming the option (the scenario is resolved too: its
    error is exit 2 naming the option; no run is started here)."""
    from fleet.apps.cli import add_run_options, run_spec_from_args

    p = argparse.ArgumentParser(prog="fleet sim")
    add_run_options(p)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            args = p.parse_args([str(REPO / "scenarios" / "paper.toml"), f"{option}={value}"])
    except SystemExit as exc:
        assert exc.code == 2
        assert f"argument {option}" in err.getvalue(), err.getvalue()
        return
    try:
        run_spec_from_args(args)
    except ScenarioError as exc:
        assert str(exc).startswith(option), exc


@pytest.mark.parametrize("argv", [
    ["--t-end", "0.002", "--control-rate", "1000", "--seed", "0"],
    ["--t-end", "0.01", "--control-rate", "100", "--seed", str(options.SEED_MAX)],
    ["--t-end", "1e-4"],
    ["--t-end", "1e300"],
    ["--control-rate", "3"],
    ["--seed", "-0"],
])
def test_sim_main_tiny_runs(argv, capsys):
    """main() itself on a few cases: 0 with the JSON line, or 2 naming the option; no traceback."""
    from fleet.apps import cli

    rc = cli.main(["sim", str(REPO / "scenarios" / "paper.toml"), *argv, "--json"])
    cap = capsys.readouterr()
    assert rc in (0, 2) and "Traceback" not in cap.err
    if rc == 0:
        assert cap.out.strip().splitlines()[-1].startswith('{"rms_consensus_error"')
    else:
        assert re.search(r"--t-end|--control-rate|--seed", cap.err), cap.err
