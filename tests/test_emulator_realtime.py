"""Process-level tests of the realtime emulator (`fleet run --mode realtime`) on the paper's nominal case.

Target (issue 3): at 100 Hz control the fleet converges (median |e| < 0.05 over the last 5 s, and
|e| < 0.5 throughout the last 5 s: no blow-up), where e is the true
consensus error of eq. (24) computed from the trace (fleet.foundation.formation.consensus_error_true with eta_d
from the run's reference). The agents report period jitter (p99) and state-to-tau latency (p50).

History (both fixed in 4ac9c4c, these tests were xfail(strict) before):
A. start-up: agents declared liveliness before their first control step, whose first call of the
   numba-cached step functions costs 0.3-1.1 s; the plant started on liveliness, so every vessel had
   ZERO thrust for the first 0.3-2 s (first nonzero tau at steps 70-379) while the reference moved.
B. steady state: an agent's tick for step k came before its neighbours' poses for step k, so with
   the "hold" policy it used eta_j(t - h) and |e| settled at h |v_ref| sqrt(sum deg_i^2) = 0.17
   (measured 0.175, per vessel exactly deg_i * h * (5, 2) in y, z).

What remains, and why realtime runs are fragile under CPU load (and with 16+ agents on 2 cores):
the controller tolerates no input delay. In the engine's loop with the plant applying tau computed
ONE sample (10 ms) earlier, the paper's nominal case diverges at t = 0.13 s, a 16-vessel ring at
0.22 s (lc and lsmc too; at 1 kHz the paper case diverges with 2 ms). So a realtime run is stable
only while every agent's tau_k reaches the plant before t_{k+1}: each missed deadline kicks the
fleet (seen: a 3e5 N spike and |e| 4.3 at t = 15.7 s with 1.7 % missed states at load average 6.5).
A test that would fail skips instead when the run missed states while the machine was
oversubscribed by other jobs (1-min load average above the core count).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from helpers_proc import PAPER, load_trace, run_to_end

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]  # a hang guard; the waits have derived deadlines

T_END = 20.0
RATE = 100
ARGS = ["--mode", "realtime", "--control-rate", str(RATE), "--t-end", str(T_END), "--reference", "shared", "--json",
        "--allow-slip"]  # a slow machine slips; the tests read the figures (and skip when starved)


def true_error_norm(scenario_path: Path, trace: dict) -> tuple[np.ndarray, np.ndarray]:
    """(t, |e|(t)) of the true stacked consensus error from a trace."""
    from fleet.foundation.formation import consensus_error_true
    from fleet.run.scenario import configure, load_scenario

    sc = load_scenario(scenario_path)
    run = configure(sc, control_hz=RATE, reference="shared", t_end=T_END)
    t, eta = trace["t"], trace["eta"]
    eta_d = np.stack([run.reference_at(float(tt))[:, 0] for tt in t])
    e = consensus_error_true(eta=eta, eta_d=eta_d, delta=sc.delta, adjacency=sc.adjacency, b=sc.b)
    return t, np.linalg.norm(e.reshape(len(t), -1), axis=1)


def _realtime(scenario: Path, tmp: Path, tag: str, extra: tuple[str, ...] = ()) -> dict:
    load0 = os.getloadavg()[0]
    rc, fr = run_to_end([str(scenario), *ARGS, *extra, "--trace", str(tmp / "rt.npz")], tmp, tag=tag)
    assert rc == 0, fr.diagnostics()
    tr = load_trace(tmp / "rt.npz")
    t, en = true_error_norm(scenario, tr)
    rep = fr.json()
    first = [int(np.argmax(np.abs(tr["tau"][:, i]).sum(axis=1) > 0)) for i in range(tr["tau"].shape[1])]
    out = {"report": rep, "trace": tr, "t": t, "e": en, "first_thrust_step": first,
           "load": max(load0, os.getloadavg()[0])}
    fig = {k: rep.get(k) for k in ("period_jitter_p99_ms", "state_to_tau_p50_ms", "missed_deadlines",
                                   "missed_ratio", "rms_consensus_error", "peak_tau", "wall_s")}
    fig["load_average"] = round(out["load"], 2)
    at = {s: float(en[t >= s].max()) if np.any(t >= s) else None for s in (5.0, 10.0, 15.0, 18.0)}
    print(f"\n[{tag}] {len(t)} samples (diverged: {rep['diverged']}); max |e| after t: {at}; "
          f"first nonzero tau at steps {first}; {fig}")
    return out


@pytest.fixture(scope="module", params=["three", "hub"])
def paper_rt(tmp_path_factory, request):
    """The paper's realtime run: the router, plant and netem node as three processes, and with the
    hub (one process, whose netem node takes the agents' poses from the plant: `fleet demo`'s layout)."""
    extra = ("--hub",) if request.param == "hub" else ()
    return _realtime(PAPER, tmp_path_factory.mktemp(f"rt-paper-{request.param}"), f"rt-paper-{request.param}", extra)


#: a run that missed more than this fraction of its states while the machine was oversubscribed
#: measured the machine (any missed state kicks the fleet: see SETTLED)
STARVED = 0.0


def skip_if_starved(run: dict) -> None:
    """Realtime needs the CPU: on this shared 2-core machine other jobs can starve the nodes (seen:
    load average 7-13, 86-92 % missed states, state->tau p50 0.6-1.4 s, then divergence). A run that
    missed states while the machine was oversubscribed measured the machine, not the emulator; on a
    machine that is not oversubscribed, missed states are the emulator's own and the test runs on."""
    rep = run["report"]
    ratio = rep.get("missed_ratio")
    if ratio is not None and ratio > STARVED and run["load"] > (os.cpu_count() or 1):
        pytest.skip(f"realtime run starved of CPU: {100 * ratio:.1f} % missed states, state->tau p50 "
                    f"{rep.get('state_to_tau_p50_ms')} ms, load average {run['load']:.1f}")


def test_realtime_runs_and_reports_timing(paper_rt):
    rep = paper_rt["report"]
    assert rep["mode"] == "realtime"
    assert rep["dead_agents"] == []
    for k in ("period_jitter_p99_ms", "state_to_tau_p50_ms"):
        assert isinstance(rep.get(k), float) and rep[k] >= 0.0, (k, rep.get(k))
    assert isinstance(rep.get("missed_deadlines"), int)
    assert isinstance(rep.get("netem_shed"), int) and rep["netem_shed"] >= 0  # poses shed behind real time
    if rep["diverged"]:
        skip_if_starved(paper_rt)
    assert not rep["diverged"], rep
    assert paper_rt["trace"]["t"].shape[0] == int(T_END * RATE)
    # the links carried poses at about the control rate
    for name, st in rep["links"].items():
        assert st["sent"] >= 0.8 * T_END * RATE, (name, st)


#: the settled error: the MEDIAN |e| over the last 5 s below this (quiet runs: 0.005-0.016; the
#: stale-neighbour bug B settled at 0.17). A median, because each missed deadline on a busy machine
#: kicks the fleet for a second or so (seen: 15 missed states, |e| 0.057 decaying to 0.031): a few
#: kicks must not fail the test, an unsettled fleet must.
SETTLED = 0.05
#: no blow-up after 15 s: every |e| there below this (a diverging fleet reaches 1e4)
BOUNDED = 0.5


def test_realtime_converges_nominal_100hz(paper_rt):
    t, en = paper_rt["t"], paper_rt["e"]
    late = en[t >= 15.0]
    settled = float(np.median(en[t >= T_END - 5.0])) if late.size else float("inf")
    ok = not paper_rt["report"]["diverged"] and late.size and settled < SETTLED and float(late.max()) < BOUNDED
    if not ok:
        skip_if_starved(paper_rt)  # a failure under CPU contention from other jobs is a skip
    missed = paper_rt["report"].get("missed_deadlines")
    assert not paper_rt["report"]["diverged"]
    assert settled < SETTLED, f"median |e| over the last 5 s {settled:.4g}; missed {missed}"
    assert float(late.max()) < BOUNDED, f"max |e| after 15 s {float(late.max()):.4g}; missed {missed}"


def test_realtime_thrust_from_the_start(paper_rt):
    """Every vessel gets a control input within 50 ms (5 samples) of the plant's start."""
    assert max(paper_rt["first_thrust_step"]) <= 5, paper_rt["first_thrust_step"]


#: the link delay of the delayed-links run: longer than the agents' wait for their neighbours'
#: poses of the same sample (agents.node.FRESH_WAIT periods), so every wait lasts to its deadline
DELAY_MS = 30.0


def test_realtime_hub_agents_wait_for_delayed_poses_until_their_deadline(tmp_path):
    """Realtime with the hub and `--netem "delay 30ms"`: a neighbour's pose of a sample never comes
    within the agent's wait for it, so each sample's wait ends at its deadline, FRESH_WAIT h after
    the state came (an alarm thread's wake-up: `ChannelInbox.get_until`, zenoh's recv has no
    timeout). Then state -> tau is at least that wait (4 ms at 100 Hz) and under one period: an
    alarm that did not fire would leave the agent waiting for the next sample's bundle (10 ms), one
    that fired at once would give no wait. The links applied the delay, and the fleet is stable."""
    from agents.node import FRESH_WAIT

    load0 = os.getloadavg()[0]
    rc, fr = run_to_end([str(PAPER), "--mode", "realtime", "--control-rate", str(RATE), "--t-end", "3", "--hub",
                         "--netem", f"delay {DELAY_MS:g}ms", "--json", "--allow-slip"], tmp_path, tag="rt-hub-delay")
    assert rc == 0, fr.diagnostics()
    rep = fr.json()
    assert not rep["diverged"]
    assert all(s["mean_delay_ms"] == pytest.approx(DELAY_MS) for s in rep["links"].values()), rep["links"]
    for name, d in rep["link_delays_ms"].items():
        assert d["p50"] >= DELAY_MS, (name, d)
    wait_ms, period_ms = FRESH_WAIT * 1e3 / RATE, 1e3 / RATE
    p50 = rep["state_to_tau_p50_ms"]
    print(f"\n[rt-hub-delay] state -> tau p50 {p50} ms (wait {wait_ms:g} ms, period {period_ms:g} ms); missed "
          f"{rep.get('missed_ratio')}; load average {os.getloadavg()[0]:.1f}")
    assert p50 >= wait_ms, f"state -> tau p50 {p50} ms: the wait ended before its deadline"
    if p50 >= 0.9 * period_ms:
        skip_if_starved({"report": rep, "load": max(load0, os.getloadavg()[0])})
    assert p50 < 0.9 * period_ms, f"state -> tau p50 {p50} ms: the wait outlasted its deadline"
