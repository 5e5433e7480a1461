"""Wire format (fleet.transport.wire) and key expressions (fleet.transport.keys): round trips, strict decoding."""

from __future__ import annotations

import math
import threading
import time

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleet.transport import keys, wire
from fleet.transport.wire import (
    WIRE_VERSION,
    Clock,
    Membership,
    Command,
    Control,
    Decoder,
    Formation,
    Hello,
    Inbox,
    LinkStat,
    LinkStatsMsg,
    NetemAck,
    NetemConfig,
    Pose,
    PoseBundle,
    Ready,
    RunInfo,
    Telemetry,
    VesselState,
)

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
vec6 = st.tuples(*([finite] * 6))
vec24 = st.tuples(*([finite] * 24))
vid = st.integers(min_value=1, max_value=10_000)
step = st.integers(min_value=0, max_value=2**62)

Z6 = (0.0,) * 6


def _samples() -> list[wire.Msg]:
    """One (non-trivial) instance of every message type."""
    pose = Pose(src=2, step=7, t=0.007, seq=7, eta=(1, 2, 3, 0.1, 0.2, 0.3), nu=(0.5,) * 6)
    return [
        VesselState(vessel=1, step=7, t=0.007, eta=(1.0,) * 6, nu=Z6, eta_meas=(1.1,) * 6,
                    nu_meas=(0.1,) * 6, paused=True),
        pose,
        PoseBundle(dst=1, step=7, t=0.007, poses=(pose, pose)),
        PoseBundle(dst=1, step=8, t=0.008),  # empty: a lockstep barrier
        Control(vessel=3, step=7, t=0.007, tau=(1e4, -2e4, 3.0, 0.0, 0.0, 5.5), formation_version=2),
        Telemetry(vessel=1, step=7, t=0.007, e=Z6, z=(1.0,) * 6, v_tilde=Z6,
                  theta=tuple(float(i) for i in range(24)), vartheta=Z6, tau=Z6,
                  formation_version=3, neighbour_ages={2: 0.01, 3: 1.5}, active=(2, 3),
                  controller="BLC", period_jitter_ms=0.12, state_to_tau_ms=None, dropped=4),
        Formation(version=2, reference="slots", edges=((1, 2, (10.0, 0, 0, 0, 0, 0)),),
                  offsets=((1, (5.0, 0, 0, 0, 0, 0)), (2, (-5.0, 0, 0, 0, 0, 0)))),
        Formation(version=0, reference="shared"),
        NetemConfig(version=1, spec="delay 50ms 10ms distribution normal loss 5%", apply_at_step=100),
        NetemAck(version=1, applied_at_step=100, ok=True, error=None),
        NetemAck(version=2, ok=False, error="bad spec"),
        LinkStatsMsg(step=10, t=0.01, links={
            "1->2": LinkStat(sent=10, delivered=9, dropped=1, delay_mean_ms=50.0,
                             delay_p50_ms=49.0, delay_p99_ms=70.0, ge_state="good"),
            "2->1": LinkStat(),
        }),
        Command(name="set_noise", args={"std": 0.1, "vessel": 2, "on": True, "dist": "normal"}),
        Command(name="pause"),
        Clock(step=5, t=0.005, wall=1.7e9, mode="realtime"),
        Membership(step=7, t=0.07, members=(1, 2, 4), departures=(0, 1, 0)),
        Hello(role="agent", ident="3", pid=1234),
        Ready(role="agent", ident="3", step=0),
        RunInfo(scenario_text="[graph]\nadjacency = [[0, 1], [1, 0]]\n", scenario_source="scenarios/x.toml",
                controller="blc", case="noise", reference="slots", t_end=20.0, control_hz=100.0, seed=2**63 - 1,
                input_delay=2, netem="delay 10ms", stale="predict", faults=("5 agent3 restart down=1",),
                mode="lockstep", pace=1.0),
    ]


SAMPLES = _samples()


# ------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_every_type(msg):
    dec = Decoder(type(msg))
    out = dec.decode(wire.encode(msg))
    assert out == msg
    assert out.v == WIRE_VERSION
    assert dec.dropped == 0 and dec.decoded == 1
    # the catch-all decoder agrees
    assert wire.AnyDecoder().decode(wire.encode(msg)) == msg


def test_every_type_is_covered_and_tagged():
    assert {type(m) for m in SAMPLES} == set(wire.MESSAGE_TYPES)
    tags = [t.__struct_config__.tag for t in wire.MESSAGE_TYPES]
    assert len(set(tags)) == len(tags)
    # encoded as a tagged array: [tag, v, ...]
    raw = msgspec.msgpack.decode(wire.encode(SAMPLES[1]))
    assert raw[:2] == ["Pose", WIRE_VERSION]


def test_messages_are_frozen():
    with pytest.raises(AttributeError):
        SAMPLES[1].step = 3  # type: ignore[misc]


def test_vec_helper_and_numpy():
    a = np.arange(6, dtype=float)
    p = Pose(src=1, step=0, t=0.0, seq=0, eta=wire.vec(a), nu=wire.vec(a * 2))
    out = Decoder(Pose).decode(wire.encode(p))
    np.testing.assert_array_equal(np.asarray(out.eta), a)
    assert all(type(x) is float for x in out.nu)


def test_decodes_zbytes_bytearray_memoryview():
    import zenoh

    b = wire.encode(SAMPLES[1])
    dec = Decoder(Pose)
    for payload in (b, bytearray(b), memoryview(b), zenoh.ZBytes(b)):
        assert dec.decode(payload) == SAMPLES[1]
    assert dec.dropped == 0


@FAST
@given(src=vid, step=step, t=finite, seq=st.integers(0, 2**63 - 1), eta=vec6, nu=vec6)
def test_property_pose_round_trip(src, step, t, seq, eta, nu):
    p = Pose(src=src, step=step, t=t, seq=seq, eta=eta, nu=nu)
    assert Decoder(Pose).decode(wire.encode(p)) == p


@FAST
@given(v=vid, step=step, t=finite, a=vec6, b=vec6, c=vec6, d=vec6, paused=st.booleans())
def test_property_state_round_trip(v, step, t, a, b, c, d, paused):
    m = VesselState(vessel=v, step=step, t=t, eta=a, nu=b, eta_meas=c, nu_meas=d, paused=paused)
    assert Decoder(VesselState).decode(wire.encode(m)) == m


@FAST
@given(theta=vec24, tau=vec6, ages=st.dictionaries(vid, st.floats(0, 1e9), max_size=5))
def test_property_telemetry_round_trip(theta, tau, ages):
    m = Telemetry(vessel=1, step=1, t=0.0, e=tau, z=tau, v_tilde=tau, theta=theta,
                  vartheta=tau, tau=tau, neighbour_ages=ages, active=tuple(sorted(ages)))
    assert Decoder(Telemetry).decode(wire.encode(m)) == m


@FAST
@given(poses=st.lists(st.builds(Pose, src=vid, step=step, t=finite, seq=st.integers(0, 99),
                                eta=vec6, nu=vec6), max_size=8))
def test_property_bundle_round_trip(poses):
    m = PoseBundle(dst=1, step=3, t=0.1, poses=tuple(poses))
    assert Decoder(PoseBundle).decode(wire.encode(m)) == m


# ------------------------------------------------------------------------------ strictness


def _raw(msg):
    return msgspec.msgpack.decode(wire.encode(msg))


def _enc(raw):
    return msgspec.msgpack.encode(raw)


def _decode_bad(dec, payload, reason):
    before = dec.dropped
    assert dec.decode(payload) is None
    assert dec.dropped == before + 1
    assert dec.reasons[reason] >= 1, dec.reasons


@FAST
@given(payload=st.binary(max_size=300))
def test_property_arbitrary_bytes_never_raise(payload):
    for t in (Pose, PoseBundle, Telemetry, Command, LinkStatsMsg):
        dec = Decoder(t)
        out = dec.decode(payload)
        assert out is None or isinstance(out, t)
        assert dec.dropped + dec.decoded == 1


@FAST
@given(data=st.data())
def test_property_mutated_valid_payload_never_raises(data):
    msg = data.draw(st.sampled_from(SAMPLES))
    b = bytearray(wire.encode(msg))
    i = data.draw(st.integers(0, len(b) - 1))
    b[i] = data.draw(st.integers(0, 255))
    dec = wire.AnyDecoder()
    out = dec.decode(bytes(b))
    assert out is None or isinstance(out, wire.Msg)
    if out is not None:  # whatever was accepted is fully valid
        assert out.v == WIRE_VERSION


def test_garbage_and_non_bytes():
    dec = Decoder(Pose)
    _decode_bad(dec, b"", "truncated")
    _decode_bad(dec, b"\xc1", "malformed")  # never-used msgpack byte
    _decode_bad(dec, b"hello world", "malformed")
    _decode_bad(dec, msgspec.msgpack.encode({"a": 1}), "wrong-type")
    _decode_bad(dec, msgspec.msgpack.encode(12), "wrong-type")
    for x in (None, 12, "text", [1, 2]):
        _decode_bad(dec, x, "not-bytes")
    assert dec.dropped == 9 and dec.decoded == 0


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_every_truncation_is_dropped(msg):
    b = wire.encode(msg)
    dec = Decoder(type(msg))
    for n in range(len(b)):
        assert dec.decode(b[:n]) is None
    assert dec.dropped == len(b)
    assert set(dec.reasons) <= {"truncated", "malformed", "wrong-type", "schema"}
    assert dec.reasons["truncated"] >= 1
    # trailing garbage is refused too
    assert dec.decode(b + b"\x00") is None


def test_wrong_version():
    dec = Decoder(Pose)
    raw = _raw(SAMPLES[1])
    for v in (0, 2, 99, -1):
        raw[1] = v
        _decode_bad(dec, _enc(raw), "version")
    assert dec.reasons["version"] == 4
    # an unknown version with a different layout is still reported as a version problem
    _decode_bad(dec, _enc(["Pose", 2, "something", "else"]), "version")


def test_valid_payload_of_another_type_is_refused():
    for msg in SAMPLES:
        for t in wire.MESSAGE_TYPES:
            if t is type(msg):
                continue
            dec = Decoder(t)
            _decode_bad(dec, wire.encode(msg), "wrong-type")


@pytest.mark.parametrize("field", ["eta", "nu"])
@pytest.mark.parametrize("length", [0, 5, 7, 12])
def test_wrong_length_arrays(field, length):
    dec = Decoder(Pose)
    raw = _raw(SAMPLES[1])
    idx = 2 + list(Pose.__struct_fields__).index(field) - 1  # tag, v, fields...
    raw[idx] = [0.0] * length
    _decode_bad(dec, _enc(raw), "schema")


def test_wrong_length_theta_and_nested_pose():
    m = SAMPLES[5]  # Telemetry
    raw = _raw(m)
    idx = 1 + list(Telemetry.__struct_fields__).index("theta")
    raw[idx] = raw[idx][:23]
    _decode_bad(Decoder(Telemetry), _enc(raw), "schema")
    raw = _raw(SAMPLES[2])  # bundle: damage the nested pose's eta
    raw[1 + list(PoseBundle.__struct_fields__).index("poses")][0][6] = [0.0] * 5
    _decode_bad(Decoder(PoseBundle), _enc(raw), "schema")


def test_pose_of_is_the_measurement_of_the_state():
    """wire.pose_of: what an agent sends for a state (and what a hub's netem node makes from it)."""
    st = SAMPLES[0]
    p = wire.pose_of(st, wall=12.5)
    assert (p.src, p.step, p.t, p.seq) == (st.vessel, st.step, st.t, st.step)
    assert (p.eta, p.nu) == (st.eta_meas, st.nu_meas) and (p.eta, p.nu) != (st.eta, st.nu)
    assert p.wall == 12.5 and p.plant_wall == st.wall
    assert Decoder(Pose).decode(wire.encode(p)) == p


def test_a_hub_bundle_carries_a_valid_state_or_is_refused():
    """A hub's bundle (PoseBundle.state) round-trips; a NaN in its nested state, or a state of
    another type, drops the whole bundle (strict decoding reaches nested messages)."""
    st = SAMPLES[0]  # VesselState
    b = PoseBundle(dst=st.vessel, step=st.step, t=st.t, poses=SAMPLES[2].poses, state=st)
    assert Decoder(PoseBundle).decode(wire.encode(b)) == b
    raw = _raw(b)
    at = 1 + list(PoseBundle.__struct_fields__).index("state")
    eta = 1 + list(VesselState.__struct_fields__).index("eta")
    raw[at][eta] = [math.nan] + [0.0] * 5
    _decode_bad(Decoder(PoseBundle), _enc(raw), "nonfinite")
    raw = _raw(b)
    raw[at] = _raw(SAMPLES[4])  # a Control where the state goes
    _decode_bad(Decoder(PoseBundle), _enc(raw), "schema")


NONFINITE = [math.nan, math.inf, -math.inf]


@pytest.mark.parametrize("bad", NONFINITE, ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize(
    "msg, field",
    [(SAMPLES[0], f) for f in ("t", "eta", "nu", "eta_meas", "nu_meas")]
    + [(SAMPLES[1], f) for f in ("t", "eta", "nu")]
    + [(SAMPLES[4], f) for f in ("t", "tau")]
    + [(SAMPLES[5], f) for f in ("e", "z", "v_tilde", "theta", "vartheta", "tau")],
    ids=lambda x: x if isinstance(x, str) else type(x).__name__,
)
def test_nonfinite_is_refused(msg, field, bad):
    raw = _raw(msg)
    idx = 1 + list(type(msg).__struct_fields__).index(field)
    if isinstance(raw[idx], list):
        raw[idx][-1] = bad
    else:
        raw[idx] = bad
    _decode_bad(Decoder(type(msg)), _enc(raw), "nonfinite")


def test_nonfinite_nested_and_in_dicts():
    raw = _raw(SAMPLES[2])
    raw[1 + list(PoseBundle.__struct_fields__).index("poses")][1][7][2] = math.nan  # second pose, nu[2]
    _decode_bad(Decoder(PoseBundle), _enc(raw), "nonfinite")
    raw = _raw(SAMPLES[5])
    idx = 1 + list(Telemetry.__struct_fields__).index("neighbour_ages")
    raw[idx] = {2: math.inf}
    _decode_bad(Decoder(Telemetry), _enc(raw), "nonfinite")
    raw = _raw(SAMPLES[12])  # Command args
    raw[3] = {"std": math.nan}
    _decode_bad(Decoder(Command), _enc(raw), "nonfinite")


def test_semantic_constraints():
    # vessel ids are 1-based, steps non-negative, link names "i->j", command names known
    raw = _raw(SAMPLES[1]); raw[2] = 0
    _decode_bad(Decoder(Pose), _enc(raw), "schema")
    raw = _raw(SAMPLES[1]); raw[3] = -1
    _decode_bad(Decoder(Pose), _enc(raw), "schema")
    raw = _raw(SAMPLES[1]); raw[2] = True  # bool is not an int on the wire
    _decode_bad(Decoder(Pose), _enc(raw), "schema")
    raw = _raw(SAMPLES[11]); raw[4] = {"1-2": msgspec.to_builtins(LinkStat())}
    _decode_bad(Decoder(LinkStatsMsg), _enc(raw), "schema")
    raw = _raw(SAMPLES[12]); raw[2] = "format_disk"
    _decode_bad(Decoder(Command), _enc(raw), "schema")
    raw = _raw(SAMPLES[6]); raw[3] = "mixed"
    _decode_bad(Decoder(Formation), _enc(raw), "schema")


def test_union_decoder_and_counters_are_per_decoder():
    d1 = Decoder(Pose, Control)
    assert isinstance(d1.decode(wire.encode(SAMPLES[1])), Pose)
    assert isinstance(d1.decode(wire.encode(SAMPLES[4])), Control)
    assert d1.decode(wire.encode(SAMPLES[0])) is None
    d2 = Decoder(Pose)
    assert d1.dropped == 1 and d2.dropped == 0
    assert d1.reasons == {"wrong-type": 1}
    with pytest.raises(TypeError):
        Decoder()
    with pytest.raises(TypeError):
        Decoder(dict)  # type: ignore[arg-type]


def test_decode_is_fast():
    b = wire.encode(SAMPLES[1])
    dec = Decoder(Pose)
    n = 20000
    t0 = time.perf_counter()
    for _ in range(n):
        dec.decode(b)
    us = (time.perf_counter() - t0) / n * 1e6
    assert us < 20, us  # ~0.4 us here; generous bound for loaded CI


# ----------------------------------------------------------------------------------- inbox


class _FakeKey:
    def __init__(self, s):
        self.s = s

    def __str__(self):
        return self.s


class _FakeSample:
    """Quacks like zenoh.Sample for the Inbox callbacks (real zenoh in test_session.py)."""

    def __init__(self, key, payload):
        import zenoh

        self.key_expr = _FakeKey(key)
        self.payload = zenoh.ZBytes(payload)


def test_latest_inbox_keeps_newest_per_key():
    inbox = Inbox.latest()
    assert not inbox.wait(0.0)
    inbox(_FakeSample("a", b"1"))
    inbox(_FakeSample("a", b"2"))
    inbox(_FakeSample("b", b"3"))
    assert inbox.wait(0.0) and len(inbox) == 2
    assert inbox.get("b") == b"3" and inbox.get("b") is None
    assert inbox.take() == {"a": b"2"}
    assert inbox.take() == {}
    assert inbox.received == 3 and inbox.overwritten == 1


def test_latest_inbox_wait_wakes_up_across_threads():
    inbox = Inbox.latest()
    got = []

    def consumer():
        deadline = time.monotonic() + 5
        while len(got) < 100 and time.monotonic() < deadline:
            if inbox.wait(0.5):
                got.extend(inbox.take().values())

    th = threading.Thread(target=consumer)
    th.start()
    for i in range(100):
        inbox.put(f"k{i}", b"x")  # distinct keys: none may be lost
    th.join(6)
    assert len(got) == 100


def test_fifo_inbox_order_and_drain():
    inbox = Inbox.fifo()
    assert inbox.get(timeout=0.0) is None and inbox.get_nowait() is None
    for i in range(5):
        inbox(_FakeSample(f"k{i % 2}", bytes([i])))
    assert len(inbox) == 5
    assert inbox.get(timeout=1.0) == ("k0", b"\x00")
    assert inbox.drain() == [("k1", b"\x01"), ("k0", b"\x02"), ("k1", b"\x03"), ("k0", b"\x04")]
    assert inbox.drain() == []
    t = threading.Timer(0.05, inbox.put, args=("late", b"z"))
    t.start()
    assert inbox.get(timeout=5.0) == ("late", b"z")


# ------------------------------------------------------------------------------------ keys


def test_keys_layout():
    r = "run_1-a"
    assert keys.plant_state(run=r, vessel=1) == "fleet/run_1-a/vessel/1/state"
    assert keys.pose_tx(run=r, vessel=2) == "fleet/run_1-a/vessel/2/tx"
    assert keys.pose_rx(run=r, vessel=2) == "fleet/run_1-a/vessel/2/rx"
    assert keys.control(run=r, vessel=3) == "fleet/run_1-a/vessel/3/tau"
    assert keys.telemetry(run=r, vessel=4) == "fleet/run_1-a/vessel/4/telemetry"
    assert keys.formation(run=r) == "fleet/run_1-a/formation"
    assert keys.netem_config(run=r) == "fleet/run_1-a/netem/config"
    assert keys.netem_ack(run=r) == "fleet/run_1-a/netem/ack"
    assert keys.link_stats(run=r) == "fleet/run_1-a/netem/stats"
    assert keys.clock(run=r) == "fleet/run_1-a/clock"
    assert keys.command(run=r) == "fleet/run_1-a/command"
    assert keys.liveliness(run=r, role="agent", ident=3) == "fleet/run_1-a/alive/agent/3"
    assert keys.all_vessels(run=r, leaf="tx") == "fleet/run_1-a/vessel/*/tx"
    assert keys.all_liveliness(run=r) == "fleet/run_1-a/alive/**"
    assert keys.all_liveliness(run=r, role="agent") == "fleet/run_1-a/alive/agent/*"
    assert keys.scene_name(5) == "/fleet/vessel/5"


def test_keys_parse_and_validate():
    assert keys.parse_vessel("fleet/r/vessel/12/tx") == 12
    assert keys.parse_vessel(keys.telemetry(run="x", vessel=7)) == 7
    assert keys.parse_liveliness("fleet/r/alive/agent/3") == ("r", "agent", "3")
    for bad in ("fleet/r/vessel/0/tx", "fleet/r/vessel/x/tx", "fleet/r/formation", "vessel/1/tx"):
        with pytest.raises(ValueError):
            keys.parse_vessel(bad)
    for run in ("", "a/b", "a*", "a b", "**", "é"):
        with pytest.raises(ValueError):
            keys.formation(run=run)
    for vessel in (0, -1, 1.0, True, "1"):
        with pytest.raises(ValueError):
            keys.pose_tx(run="r", vessel=vessel)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        keys.all_vessels(run="r", leaf="bogus")
    with pytest.raises(TypeError):
        keys.pose_tx("r", 1)  # type: ignore[misc]  # keyword-only


def test_run_info_key():
    assert keys.run_info(run="demo") == "fleet/demo/info"
    with pytest.raises(TypeError):
        keys.run_info("demo")  # type: ignore[misc]  # keyword-only


def test_keys_are_valid_zenoh_key_expressions():
    import zenoh

    for k in (keys.plant_state(run="r", vessel=1), keys.all_vessels(run="r", leaf="state"),
              keys.liveliness(run="r", role="router", ident=0), keys.run_all(run="r")):
        assert str(zenoh.KeyExpr(k)) == k
    assert zenoh.KeyExpr(keys.all_vessels(run="r", leaf="tx")).intersects(keys.pose_tx(run="r", vessel=9))
    assert not zenoh.KeyExpr(keys.run_all(run="a")).intersects(keys.pose_tx(run="b", vessel=1))


# ------------------------------------------------------------------------------- RunInfo


def _info(**kw) -> RunInfo:
    base = dict(scenario_text="x = 1\n", controller="blc", case="nominal", reference="slots", t_end=3.0,
                control_hz=100.0, seed=7)
    return RunInfo(**{**base, **kw})


def test_run_info_text_bound_is_the_scenario_files():
    from fleet.run.scenario import MAX_FILE_BYTES

    assert wire.MAX_TEXT == MAX_FILE_BYTES
    big = "#" * (wire.MAX_TEXT - 1) + "\n"  # the largest scenario file passes
    dec = Decoder(RunInfo)
    assert dec.decode(wire.encode(_info(scenario_text=big))).scenario_text == big


@pytest.mark.parametrize("bad, reason", [
    (dict(scenario_text="#" * (wire.MAX_TEXT + 1)), "schema"),  # oversized
    (dict(t_end=0.0), "schema"),
    (dict(control_hz=-1.0), "schema"),
    (dict(t_end=math.inf), "nonfinite"),
    (dict(seed=-1), "schema"),
    (dict(reference="diagonal"), "schema"),
    (dict(mode="fast"), "schema"),
    (dict(stale="forget"), "schema"),
    (dict(controller="x" * 5000), "schema"),
])
def test_run_info_malformed_is_dropped_and_counted(bad, reason):
    dec = Decoder(RunInfo)
    assert dec.decode(wire.encode(_info(**bad))) is None
    assert dec.dropped == 1 and dec.reasons[reason] == 1
    for junk in (b"", b"\xc1", wire.encode(_info())[:-3], wire.encode(Hello(role="plant", ident="0"))):
        assert dec.decode(junk) is None
    assert dec.dropped == 5 and dec.decoded == 0


def test_run_info_round_trips_the_run(tmp_path):
    """run_info_of -> wire -> run_spec_from_info gives the run the nodes resolved (options included)."""
    import argparse
    from pathlib import Path

    from fleet.run.nodeoptions import NodeOptions
    from fleet.run.runspec import run_info_of, run_spec_from_args, run_spec_from_info
    from fleet.run.scenario import read_scenario_text

    paper = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
    args = argparse.Namespace(scenario=str(paper), controller="lc", case="noise", reference="shared", t_end=2.5,
                              control_rate=100.0, seed=11, input_delay=1, stale="predict", netem="delay 5ms",
                              time_mode="lockstep", pace=1.0, forever=False, run="default", telemetry_hz=20.0,
                              start_timeout=120.0)
    run = run_spec_from_args(args)
    info = Decoder(RunInfo).decode(wire.encode(run_info_of(run=run, text=read_scenario_text(paper),
                                                           source=str(paper), opts=NodeOptions.from_args(args))))
    assert info is not None and info.netem == "delay 5ms" and info.mode == "lockstep"
    back = run_spec_from_info(info)
    for name in ("controller", "case", "reference", "t_end", "control_hz", "plant_hz", "seed", "input_delay"):
        assert getattr(back, name) == getattr(run, name), name
    assert back.scenario.file == run.scenario.file  # [stale] policy replaced alike
    np.testing.assert_array_equal(back.gains, run.gains)
    np.testing.assert_array_equal(back.offsets, run.offsets)


def test_fifo_inbox_sheds_its_oldest_backlog_past_a_limit():
    """`FifoInbox.drain(limit=L)`: the newest L payloads in arrival order, the rest counted in ``shed``
    (the realtime netem node's bound on its backlog); without a limit nothing is shed."""
    box = wire.FifoInbox()
    for i in range(1500):
        box.put("k", i.to_bytes(2, "big"))
    got = box.drain(limit=1000)
    assert [int.from_bytes(p, "big") for _, p in got] == list(range(500, 1500))
    assert box.shed == 500 and box.pending() == 0
    for i in range(10):
        box.put("k", bytes([i]))
    assert len(box.drain(limit=1000)) == 10 and box.shed == 500
    for i in range(2000):
        box.put("k", b"x")
    assert len(box.drain()) == 2000 and box.shed == 500


def test_counting_inbox_wakes_its_consumer_once_the_count_is_reached():
    """`CountingInbox.take(want=m, timeout=s)`: returns at once with what is pending when asked not to
    wait; a waiting consumer stays asleep while fewer than m payloads are pending and gets all of
    them, in arrival order, when the m-th comes; a take that returned leaves no wake-up behind (the
    next one waits its timeout for a payload that never comes)."""
    import threading
    import time

    box = wire.CountingInbox()
    box.put("a", b"1")
    box.put("b", b"2")
    assert box.take(want=3, timeout=0.0) == [("a", b"1"), ("b", b"2")]
    got: list = []
    consumer = threading.Thread(target=lambda: got.append(box.take(want=3, timeout=60.0)))
    consumer.start()
    box.put("a", b"3")
    box.put("b", b"4")
    consumer.join(timeout=0.3)
    assert consumer.is_alive() and not got, "woke with 2 of the 3 payloads it waits for"
    box.put("c", b"5")
    consumer.join(timeout=60.0)
    assert not consumer.is_alive() and got == [[("a", b"3"), ("b", b"4"), ("c", b"5")]]
    box.put("a", b"6")  # want is back to 1: this one leaves a wake-up token, taken with it
    assert box.take(timeout=0.0) == [("a", b"6")]
    t0 = time.monotonic()
    assert box.take(want=1, timeout=0.2) == []
    assert time.monotonic() - t0 >= 0.19, "a token left from an earlier take woke it"
    assert box.received == 6
