"""An agent's telemetry follows its audience (issue 14): on the telemetry key at ``--telemetry-hz``
only while a subscriber matches there (a watched viewer, a recorder), on the report key for the
launcher every ``REPORT_PERIOD_S`` of wall time and at the run's last sample, whoever listens.

One lockstep agent of the paper's scenario (agent 2, in this process) on a zenoh router session of
its own on 127.0.0.1; the subscribers are a second session, a client of it. Its control samples are
driven by hand with a made-up measured state: what the telemetry carries is not under test here,
only when it is built and sent. The agent's telemetry publisher is wrapped to count its puts (a
put with no subscriber reaches no one, so only the publisher can say it was skipped).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from helpers_proc import wait_until

REPO = Path(__file__).resolve().parents[1]
TELEMETRY_HZ = 20.0  # sim Hz in lockstep: at 100 Hz control, one sample in 5


class CountingPublisher:
    """A real zenoh publisher whose puts are counted."""

    def __init__(self, pub) -> None:
        self.pub, self.puts = pub, 0

    def put(self, payload) -> None:
        self.puts += 1
        self.pub.put(payload)

    def __getattr__(self, name):
        return getattr(self.pub, name)


@pytest.fixture
def agent():
    import agents.node as an
    from fleet.run.nodeoptions import NodeOptions
    from fleet.run.runspec import run_spec_from_args
    from fleet.transport.nodeutil import StopFlag
    from fleet.transport.session import free_tcp_port, make_config, open_session

    p = an.node_parser("test", "one agent")
    p.add_argument("--id", type=int)
    p.add_argument("--hub", action="store_true")
    args = p.parse_args(["--id", "2", str(REPO / "scenarios" / "paper.toml"), "--time-mode", "lockstep", "--hub",
                         "--control-rate", "100", "--t-end", "2", "--telemetry-hz", str(TELEMETRY_HZ),
                         "--run", "tel"])
    run = run_spec_from_args(args)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with open_session(make_config(mode="router", listen=[ep])) as s, \
            open_session(make_config(mode="client", connect=[ep])) as listener:
        node = an.AgentNode(s, run, NodeOptions.from_args(args), StopFlag(install=False))
        node.warm_up()
        node.tel_pub = CountingPublisher(node.tel_pub)
        yield node, run, listener


def _sample(node, run, step: int) -> None:
    from fleet.transport import wire

    st = wire.VesselState(vessel=2, step=step, t=step * run.h, eta=(0.0,) * 6, nu=(0.0,) * 6,
                          eta_meas=tuple(run.scenario.eta0[1].tolist()), nu_meas=tuple(run.scenario.nu0[1].tolist()),
                          wall=time.time())
    node._control(st)


def test_telemetry_only_while_heard_and_the_report_at_its_rate_and_at_the_last_step(agent):
    from agents.node import REPORT_PERIOD_S
    from fleet.transport import keys, wire

    node, run, listener = agent
    every = round(run.control_hz / TELEMETRY_HZ)
    assert every == 5 and run.steps == 200
    dec = wire.Decoder(wire.Telemetry)
    reports: list[tuple[int, float]] = []  # (step, when received)
    tels: list[int] = []
    listener.declare_subscriber(keys.report(run="tel", vessel=2),
                                lambda s: reports.append((dec.decode(s.payload.to_bytes()).step, time.monotonic())))
    wait_until(lambda: node.report_pub.matching_status.matching, timeout=30, what="the report subscriber")

    # no one on the telemetry key: nothing built for it, the report at its rate (wall clock)
    t0 = time.monotonic()
    for k in range(0, 50):
        _sample(node, run, k)
    elapsed = time.monotonic() - t0
    assert node.tel_pub.puts == 0
    wait_until(lambda: reports and reports[0][0] == 0, timeout=30, what="the first sample's report")
    n_reports = len(reports)
    assert 1 <= n_reports <= 1 + elapsed / REPORT_PERIOD_S + 1, (reports, elapsed)

    # a telemetry subscriber: every `every`-th sample (sim rate), each one received
    sub = listener.declare_subscriber(keys.telemetry(run="tel", vessel=2),
                                      lambda s: tels.append(dec.decode(s.payload.to_bytes()).step))
    wait_until(lambda: bool(node._tel_heard), timeout=30, what="the agent hearing the telemetry subscriber")
    for k in range(50, 100):
        _sample(node, run, k)
    expected = [k for k in range(50, 100) if k % every == 0]
    assert node.tel_pub.puts == len(expected)
    wait_until(lambda: len(tels) >= len(expected), timeout=30, what="the telemetry samples")
    assert tels == expected

    # the subscriber gone: no more telemetry built; the run's last sample is reported at once
    sub.undeclare()
    wait_until(lambda: not node._tel_heard, timeout=30, what="the agent seeing no telemetry subscriber")
    before = len(reports)
    for k in range(100, run.steps):
        _sample(node, run, k)
    assert node.tel_pub.puts == len(expected)
    wait_until(lambda: reports[-1][0] == run.steps - 1, timeout=30, what="the last sample's report")
    assert len(reports) > before
    # the rate is wall time's, not the samples' (they came back to back here): the first sample's
    # report, one per REPORT_PERIOD_S since, and the last sample's
    total = time.monotonic() - t0
    assert len(reports) <= 2 + total / REPORT_PERIOD_S, (len(reports), total)
    assert [k for k, _ in reports] == sorted(k for k, _ in reports)
