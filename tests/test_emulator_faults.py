"""Process-level fault tests of `fleet run`: a killed agent, and clean stops (no orphan, port freed).

- SIGKILL of agent 3 mid-run (lockstep, long t_end): its liveliness token goes within 1 s, the
  lockstep barrier resumes within 1 s (so both the plant and the netem node noticed: each of them
  otherwise waits for agent 3 forever), the plant stops publishing vessel 3's state, the run reaches
  its end for the others, vessel 3 gets zero thrust from then on, and --json reports dead_agents [3];
- SIGINT (realtime, mid-run; and a realtime --forever demo) and SIGTERM (lockstep, mid-run) of the
  launcher: it exits promptly, no process with the run id in its command line is left, and the
  router port is free again.
"""

from __future__ import annotations

import json
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from fleet.transport import keys, wire

from helpers_proc import (
    PAPER,
    START_S,
    fleet_run,
    fleet_sim,
    load_trace,
    port_is_free,
    procs_with,
    run_deadline,
    run_to_end,
    trace_diff,
    wait_until,
    zenoh_client,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]  # a hang guard; the waits have derived deadlines


class Watch:
    """Our own zenoh client on the run: liveliness events and the newest state step per vessel."""

    def __init__(self, session, run_id: str) -> None:
        import zenoh

        from fleet.transport import keys, wire

        self.zenoh = zenoh
        self.lock = threading.Lock()
        self.alive_events: list[tuple[float, str, str]] = []  # (monotonic, kind, key)
        self.state: dict[int, list[tuple[float, int]]] = {}  # vessel -> [(monotonic, step)]
        self.dec = wire.Decoder(wire.VesselState)
        self.sub_alive = session.liveliness().declare_subscriber(keys.all_liveliness(run=run_id), self._on_alive,
                                                                 history=True)
        self.stamp: dict[int, list[tuple[float, int]]] = {}  # vessel -> [(plant's time.time(), step)]
        self.sub_state = session.declare_subscriber(keys.all_vessels(run=run_id, leaf="state"), self._on_state)
        self.tel_dec = wire.Decoder(wire.Telemetry)
        self.formation_seen: dict[int, list[tuple[int, int]]] = {}  # vessel -> [(step, formation_version)]
        self.sub_tel = session.declare_subscriber(keys.all_vessels(run=run_id, leaf="telemetry"), self._on_tel)

    def _on_alive(self, sample) -> None:
        kind = "put" if sample.kind == self.zenoh.SampleKind.PUT else "delete"
        with self.lock:
            self.alive_events.append((time.monotonic(), kind, str(sample.key_expr)))

    def _on_state(self, sample) -> None:
        now = time.monotonic()
        payload = sample.payload.to_bytes()
        with self.lock:  # the decoder is used under the lock only
            m = self.dec.decode(payload)
            if m is not None:
                self.state.setdefault(m.vessel, []).append((now, m.step))
                self.stamp.setdefault(m.vessel, []).append((m.wall, m.step))  # the plant's wall clock

    def _on_tel(self, sample) -> None:
        payload = sample.payload.to_bytes()
        with self.lock:
            m = self.tel_dec.decode(payload)
            if m is not None:
                self.formation_seen.setdefault(m.vessel, []).append((m.step, m.formation_version))

    def formation_versions(self, vessel: int, *, after_step: int = -1) -> list[int]:
        """The formation versions vessel's agent reported in its telemetry after ``after_step``."""
        with self.lock:
            return [v for k, v in self.formation_seen.get(vessel, []) if k > after_step]

    def deleted(self, key_suffix: str) -> float | None:
        with self.lock:
            for t, kind, key in self.alive_events:
                if kind == "delete" and key.endswith(key_suffix):
                    return t
        return None

    def newest_step(self, vessel: int) -> int:
        with self.lock:
            s = self.state.get(vessel)
            return s[-1][1] if s else -1

    def states(self, vessel: int) -> list[tuple[float, int]]:
        with self.lock:
            return list(self.state.get(vessel, []))

    def stamps(self, vessel: int) -> list[tuple[float, int]]:
        """(the plant's wall time of publication, step) of every state of ``vessel`` received."""
        with self.lock:
            return list(self.stamp.get(vessel, []))


@pytest.mark.parametrize("layout", [[], ["--hub"]], ids=["three", "hub"])
def test_sigkill_agent_mid_run(tmp_path, layout):
    """SIGKILL of agent 3 in lockstep: its token goes and the barrier moves on without it within 1 s
    (with the hub, the plant's served agents are the netem node's members: the same bound).
    Paced at 2x real time: the watcher here reads the step of the kill from the states it receives,
    and an unpaced hub run (~800 steps/s) outruns a watcher on a busy machine by tens of steps."""
    t_end, rate = 8.0, 100
    args = [str(PAPER), "--t-end", str(t_end), "--control-rate", str(rate), "--seed", "7", "--json",
            "--pace", "2", "--trace", str(tmp_path / "run.npz"), *layout]
    with fleet_run(args, tmp_path, tag="kill") as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s:
            w = Watch(s, fr.run_id)
            wait_until(lambda: w.newest_step(1) >= 100, timeout=run_deadline(1.0), what="sim time 1 s")
            victim = fr.node("agent", "--id", "3")
            assert victim.is_running()
            k_kill = w.newest_step(1)  # as the watcher sees it: the plant may be a few steps further on
            t_kill, wall_kill = time.monotonic(), time.time()
            victim.send_signal(signal.SIGKILL)
            # the token disappears (the process's socket closed)
            t_gone = wait_until(lambda: w.deleted("/alive/agent/3"), timeout=5, interval=0.005,
                                what="agent 3's liveliness token to go")
            # the barrier goes on: for step k_kill + 3 both netem (pose of 3 missing) and the plant
            # (tau of 3 missing) must have dropped agent 3
            wait_until(lambda: w.newest_step(1) >= k_kill + 3, timeout=5, interval=0.005,
                       what="the lockstep barrier to resume without agent 3")
            t_resume = min(t for t, k in w.states(1) if k >= k_kill + 3)
            assert t_gone - t_kill < 1.0, f"token gone after {t_gone - t_kill:.3f} s"
            assert t_resume - t_kill < 1.0, f"barrier resumed after {t_resume - t_kill:.3f} s"
            rc = fr.wait()
            last3 = max(k for _, k in w.states(3))
            last3_wall = max(t for t, _ in w.stamps(3))
            first1 = w.states(1)
        leftover = [p.cmdline() for p in procs_with(fr.run_id)]  # before the fixture's cleanup
    assert rc == 0, fr.diagnostics()
    print(f"\nSIGKILL agent 3 at step {k_kill}: token gone {1e3 * (t_gone - t_kill):.1f} ms, "
          f"barrier past step {k_kill + 3} {1e3 * (t_resume - t_kill):.1f} ms after the kill")
    rep = fr.json()
    assert rep["dead_agents"] == [3], rep["dead_agents"]
    assert not rep["diverged"]
    steps = int(round(t_end * rate))
    assert max(k for _, k in first1) == steps - 1, "the run went on to its end for the others"
    # the plant stops serving vessel 3 once it has noticed the kill (<= 1 s), by its own clock; the
    # watcher's step of the kill lags the plant's under load, so steps would not bound it
    assert last3_wall - wall_kill < 1.0, f"the plant still published vessel 3's state at step {last3}, " \
                                         f"{last3_wall - wall_kill:.3f} s after the kill"
    tr = load_trace(tmp_path / "run.npz")
    assert tr["t"].shape[0] == steps
    tau = tr["tau"]
    after = last3 + 1  # after its last state the agent answered no more
    assert np.all(tau[after:, 2] == 0.0), "the dead vessel gets zero thrust"
    assert np.all(np.isfinite(tr["eta"][:, 2])), "and drifts"
    for i in (0, 1, 3):
        assert np.count_nonzero(np.abs(tau[after:, i]).sum(axis=1)) > 0.9 * (steps - after), f"vessel {i + 1}"
    assert leftover == [], f"processes left after the end of the run: {leftover}"


def _assert_clean_exit(fr, sig: int, *, budget_s: float) -> None:
    pids = {p.pid for p in fr.nodes()}
    assert len(pids) == 7, [p.cmdline() for p in fr.nodes()]  # router, netem, 4 agents, plant
    t0 = time.monotonic()
    fr.proc.send_signal(sig)
    rc = fr.wait(timeout=30)
    dt = time.monotonic() - t0
    print(f"\n{signal.Signals(sig).name}: launcher exited {rc} after {1e3 * dt:.0f} ms")
    assert rc != 0, "a stopped run is not a success"  # 130 by convention
    assert dt < budget_s, f"{signal.Signals(sig).name}: took {dt:.1f} s\n{fr.diagnostics()}"
    left = [p for p in map(_proc, pids) if p is not None]
    assert left == [], f"node processes left behind: {[p.cmdline() for p in left]}"
    assert procs_with(fr.run_id) == [], "a process with the run id in its command line survived"
    wait_until(lambda: port_is_free(fr.port), timeout=2, what=f"port {fr.port} to be free")
    assert "fleet run: stopped" in fr.stderr()


def _proc(pid: int):
    try:
        p = psutil.Process(pid)
        return None if p.status() == psutil.STATUS_ZOMBIE else p
    except psutil.NoSuchProcess:
        return None


def test_sigint_realtime_mid_run_leaves_nothing(tmp_path):
    args = [str(PAPER), "--mode", "realtime", "--control-rate", "100", "--t-end", "60", "--json"]
    with fleet_run(args, tmp_path, tag="sigint") as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s:
            w = Watch(s, fr.run_id)
            wait_until(lambda: w.newest_step(1) >= 50, timeout=run_deadline(0.5), what="the realtime run to go")
        _assert_clean_exit(fr, signal.SIGINT, budget_s=10.0)
        assert "Traceback" not in fr.stderr(), fr.stderr()


def test_sigint_realtime_forever_stops_cleanly(tmp_path):
    """Ctrl-C is the normal end of a `--forever` demo: no traceback, exit code 130, nothing left.
    (Was xfail until 4ac9c4c: the plant recorded nothing with --forever and the launcher's report
    raised ValueError in fleet/run/metrics.py error_series: traceback, exit 1.)"""
    args = [str(PAPER), "--mode", "realtime", "--control-rate", "100", "--forever", "--json"]
    with fleet_run(args, tmp_path, tag="forever") as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s:
            w = Watch(s, fr.run_id)
            wait_until(lambda: w.newest_step(1) >= 50, timeout=run_deadline(0.5), what="the realtime run to go")
        _assert_clean_exit(fr, signal.SIGINT, budget_s=10.0)
        assert "Traceback" not in fr.stderr(), fr.stderr()[-1500:]
        assert fr.proc.returncode == 130


def test_sigterm_lockstep_mid_run_leaves_nothing(tmp_path):
    args = [str(PAPER), "--t-end", "60", "--control-rate", "100", "--json"]
    with fleet_run(args, tmp_path, tag="sigterm") as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s:
            w = Watch(s, fr.run_id)
            wait_until(lambda: w.newest_step(1) >= 50, timeout=run_deadline(0.5), what="the lockstep run to go")
        _assert_clean_exit(fr, signal.SIGTERM, budget_s=10.0)


def test_sigkill_of_the_launcher_leaks_nothing(tmp_path):
    """A launcher killed by SIGKILL cannot stop its nodes itself: each node gets SIGKILL from the
    kernel when the launcher dies (PR_SET_PDEATHSIG; SIGTERM left about 1 node in 15 running under
    load, its threads frozen) and ends; nothing keeps the port or a core.
    (Issue 10, finding 2: router, netem, plant and agents ran on with parent 1, forever.)"""
    args = [str(PAPER), "--mode", "realtime", "--control-rate", "100", "--forever"]
    with fleet_run(args, tmp_path, tag="kill9") as fr:
        fr.wait_ready()
        pids = {p.pid for p in fr.nodes()}
        assert len(pids) == 7, [p.cmdline() for p in fr.nodes()]
        t0 = time.monotonic()
        fr.proc.send_signal(signal.SIGKILL)
        fr.proc.wait(timeout=30)
        # each node's own SIGTERM handling is the bound: ~10 ms quiet here; 30 s is a hang guard
        try:
            wait_until(lambda: not [p for p in map(_proc, pids) if p is not None], timeout=30.0,
                       what="every node to end after its launcher's SIGKILL")
        except TimeoutError:
            left = [(p.pid, " ".join(p.cmdline()[2:4]), p.status()) for p in map(_proc, pids) if p is not None]
            raise AssertionError(f"nodes still running 30 s after the launcher's SIGKILL: {left}") from None
        dt = time.monotonic() - t0
        print(f"\nnodes gone {1e3 * dt:.0f} ms after the launcher's SIGKILL")
        assert procs_with(fr.run_id) == []
        wait_until(lambda: port_is_free(fr.port), timeout=30.0, what=f"port {fr.port} to be free")


def test_frozen_agent_is_lost_then_rejoins_realtime(tmp_path):
    """Issue 10, finding 1: SIGSTOP of an agent past its lease, then SIGCONT. Before, the plant
    marked it dead and never sent it a state again, yet waited for its tau every step (10 s took
    33-42 s, "ok"). Now its token's return makes it live again at the next step: it is sent states,
    its vessel gets thrust again, and the report lists the departure with both times."""
    t_end, rate = 20.0, 100
    args = [str(PAPER), "--mode", "realtime", "--control-rate", str(rate), "--t-end", str(t_end), "--json",
            "--allow-slip", "--trace", str(tmp_path / "rt.npz")]
    with fleet_run(args, tmp_path, tag="freeze") as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s:
            w = Watch(s, fr.run_id)
            wait_until(lambda: w.newest_step(1) >= rate, timeout=run_deadline(1.0), what="sim time 1 s")
            victim = fr.node("agent", "--id", "2")
            victim.suspend()  # SIGSTOP
            try:
                # its own lease (0.5 s) lapses at the router: the token goes
                wait_until(lambda: w.deleted("/alive/agent/2"), timeout=30, what="the frozen agent's token to lapse")
                k_lost = w.newest_step(1)
                wait_until(lambda: w.newest_step(1) >= k_lost + rate // 2, timeout=run_deadline(0.5),
                           what="half a simulated second without agent 2")
            finally:
                victim.resume()  # SIGCONT
            k_resumed = w.newest_step(1)
            wait_until(lambda: w.newest_step(2) > k_resumed, timeout=run_deadline(2.0),
                       what="the plant to send vessel 2's state again")
            rc = fr.wait()
    assert rc == 0, fr.diagnostics()
    rep = fr.json()
    print(f"\nfrozen agent 2: departures {rep['departures']}, realtime factor {rep['realtime_factor']:.3f}, "
          f"late steps {100 * rep['late_ratio']:.1f} %, missed states {100 * rep['missed_ratio']:.1f} %")
    assert rep["dead_agents"] == [], rep["dead_agents"]
    dep = [d for d in rep["departures"] if d["agent"] == 2]
    assert len(dep) == 1 and dep[0]["rejoined_t"] is not None, rep["departures"]
    assert dep[0]["lost_t"] < dep[0]["rejoined_t"] < t_end
    tr = load_trace(tmp_path / "rt.npz")
    back = int(round(dep[0]["rejoined_t"] * rate)) + 5
    thrust = np.abs(tr["tau"][back:, 1]).sum(axis=1) > 0
    # (before the fix: exactly zero from the loss to the end)
    assert thrust.mean() > 0.5, f"vessel 2 has thrust in {100 * thrust.mean():.0f} % of the steps after its rejoin"


def _scenario_formation(*, version: int):
    """A Formation message that restates the paper scenario's own Delta_ij (shared reference)."""
    from fleet.transport import wire
    from fleet.foundation.formation import undirected_edges
    from fleet.run.scenario import load_scenario

    sc = load_scenario(PAPER)
    edges = tuple((i + 1, j + 1, tuple(float(x) for x in sc.delta[i, j]))
                  for i, j in undirected_edges(adjacency=sc.adjacency))
    assert sc.file.reference == "shared"
    return wire.Formation(version=version, reference="shared", edges=edges)


def _new_pid(fr, words: tuple[str, ...], old: int) -> int | None:
    try:
        p = fr.node(*words)
        return p.pid if p.pid != old and p.status() != psutil.STATUS_ZOMBIE else None
    except (LookupError, psutil.Error):  # not started yet, or the old one (a zombie) found first
        return None


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_killed_agent_is_restarted_and_the_formation_recovers(tmp_path, mode):
    """`--restart on-failure`: SIGKILL of agent 3 mid-run; the launcher starts it again (fresh
    estimator), it rejoins at the plant's next step (lockstep: announced to the netem node), its
    vessel is controlled again and the fleet's consensus error falls back (measured here, realtime:
    |e| 58 after the rejoin, 6.6 ten seconds later). A Formation published live before the kill
    (version 1; the scenario's own Delta, so the dynamics stay those of the scenario) is known to the
    restarted agent from its first sample: it asks the plant for the run's newest one at start."""
    rate = 100
    args = [str(PAPER), "--mode", mode, "--control-rate", str(rate), "--forever", "--t-end", "120",
            "--restart", "on-failure", "--json", "--allow-slip", "--trace", str(tmp_path / "rt.npz")]
    if mode == "lockstep":
        args += ["--pace", "1"]  # the restart takes seconds of wall time: keep the sim near it
    with fleet_run(args, tmp_path, tag="restart") as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s:
            w = Watch(s, fr.run_id)
            wait_until(lambda: w.newest_step(1) >= rate, timeout=run_deadline(1.0), what="sim time 1 s")
            s.put(keys.formation(run=fr.run_id), wire.encode(_scenario_formation(version=1)))
            wait_until(lambda: 1 in w.formation_versions(3), timeout=run_deadline(1.0),
                       what="agent 3 to report formation version 1")
            victim = fr.node("agent", "--id", "3")
            old_pid = victim.pid
            victim.send_signal(signal.SIGKILL)
            wait_until(lambda: w.deleted("/alive/agent/3"), timeout=30, what="agent 3's token to go")
            k_lost = w.newest_step(1)
            # a fresh interpreter: its start-up is the bound, as for a fleet's start
            wait_until(lambda: _new_pid(fr, ("agent", "--id", "3"), old_pid), timeout=60,
                       what="the launcher to start agent 3 again")
            wait_until(lambda: w.newest_step(3) > k_lost + 1, timeout=START_S,
                       what="the restarted agent 3 to rejoin (the plant sends its state again)")
            k_back = w.newest_step(1)
            wait_until(lambda: w.newest_step(1) >= k_back + 10 * rate, timeout=run_deadline(10.0),
                       what="10 simulated seconds after the rejoin")
            versions_after = w.formation_versions(3, after_step=k_back)
        fr.proc.send_signal(signal.SIGINT)
        rc = fr.wait(timeout=60)
    assert rc == 130, fr.diagnostics()
    rep = fr.json()
    assert [r["node"] for r in rep["restarts"]] == ["agent3"], rep["restarts"]
    assert rep["restarts"][0]["exit_code"] == -signal.SIGKILL
    dep = [d for d in rep["departures"] if d["agent"] == 3]
    assert len(dep) == 1 and dep[0]["rejoined_t"] is not None, rep["departures"]
    assert rep["dead_agents"] == []
    # (before the fix: 0, the scenario's shape, until the next live edit)
    assert versions_after and set(versions_after) == {1}, versions_after
    from test_emulator_realtime import true_error_norm

    tr = load_trace(tmp_path / "rt.npz")
    t, en = true_error_norm(PAPER, tr)
    t_back = dep[0]["rejoined_t"]
    thrust = np.abs(tr["tau"][t >= t_back + 0.05, 2]).sum(axis=1) > 0
    assert thrust.mean() > 0.5, f"vessel 3 has thrust in {100 * thrust.mean():.0f} % of the steps after its rejoin"
    peak = float(en[(t >= t_back) & (t <= t_back + 2.0)].max())
    final = float(en[-1])
    print(f"\nagent 3 restarted: lost at {dep[0]['lost_t']:.2f} s, rejoined at {t_back:.2f} s (sim); |e| {peak:.2f} "
          f"after the rejoin, {final:.3f} at {t[-1]:.1f} s; late steps {100 * (rep.get('late_ratio') or 0.0):.1f} %")
    assert final < 0.5 * peak, f"|e| did not fall back: {peak:.3f} after the rejoin, {final:.3f} at the end"


RESTART_AT_5 = '\n[[faults]]\nat = 5.0\nnode = "agent3"\naction = "restart"\ndown = 1.0\n'


@pytest.fixture(scope="module")
def restart_at_5_sim(tmp_path_factory) -> Path:
    """The engine's trace of the paper's 30 s at 100 Hz with agent 3 restarted at 5 s (down 1 s)."""
    d = tmp_path_factory.mktemp("sched-restart-sim")
    scen = d / "restart.toml"
    scen.write_text(PAPER.read_text() + RESTART_AT_5)
    fleet_sim([scen, "--control-rate", "100", "--t-end", "30", "--trace", d / "sim.npz"], timeout=300)
    return d / "sim.npz"


@pytest.mark.parametrize("layout", [[], ["--hub"]], ids=["three", "hub"])
def test_scheduled_restart_lockstep_equals_engine(tmp_path, layout, restart_at_5_sim):
    """Issue 10: agent 3 killed at 5 s of a 30 s lockstep run and restarted (a ``restart`` fault,
    down 1 s). The plant owns the schedule: from sample 500 it serves agent 3 no state and its vessel
    no thrust, whenever the launcher's SIGKILL lands; it holds sample 600 until the new process's
    token is there; the netem node follows its announcements. The run equals the engine given the
    same schedule bit for bit (max abs difference 0.0 in eta, nu, tau), so two runs are identical
    to each other too. The restarted agent (fresh estimator) brings the true consensus error back
    below its value at the fault within 2 s of its return (measured: 0.84 s; the run is exact, so
    that figure is the same on every machine). The engine takes the schedule from the scenario
    file, the fleet from ``--fault``: the two forms are one schedule."""
    common = ["--control-rate", "100", "--t-end", "30"]
    # the fleet gets the same schedule from the command line (--fault, passed on to every node)
    rc, fr = run_to_end([str(PAPER), *common, "--fault", "5 agent3 restart down=1", "--json", "--trace",
                         str(tmp_path / "run.npz"), *layout], tmp_path, tag="sched-restart")
    assert rc == 0, fr.diagnostics()
    rep = fr.json()
    assert [(r["node"], r["exit_code"]) for r in rep["restarts"]] == [("agent3", -signal.SIGKILL)], rep["restarts"]
    assert rep["departures"] == [{"agent": 3, "lost_t": 5.0, "rejoined_t": 6.0}], rep["departures"]
    assert rep["dead_agents"] == []
    same = trace_diff(tmp_path / "run.npz", restart_at_5_sim)
    assert max(same.values()) == 0.0, same
    from test_emulator_realtime import true_error_norm

    tr = load_trace(tmp_path / "run.npz")
    assert np.all(tr["tau"][500:600, 2] == 0.0) and np.all(np.abs(tr["tau"][600:, 2]).sum(axis=1) > 0)
    t, en = true_error_norm(PAPER, tr)
    pre = float(en[500])
    after = np.nonzero(t >= 6.0)[0]
    above = after[en[after] >= pre]
    back_in = float(t[above[-1]] + 0.01 - 6.0) if above.size else 0.0
    print(f"\nscheduled restart of agent 3 (lockstep == engine): |e| {pre:.3f} at the fault, peak "
          f"{en[after].max():.2f} after the return, below {pre:.3f} for good {back_in:.2f} s after it")
    assert back_in < 2.0, f"|e| stayed above its value at the fault ({pre:.3f}) until {back_in:.2f} s after the return"


def test_a_killed_viewer_leaves_the_fleet_unaffected(tmp_path):
    """Issue 10: a `fleet viewer` attached to a running lockstep fleet (found by its run id) is
    SIGKILLed mid-run: the fleet runs to its end, exit 0, and its metrics are the engine's to the
    last digit (the viewer only listens and publishes on request; nothing waits for it)."""
    from fleet.transport.nodeutil import LiveSet
    from helpers_proc import FLEET, free_port

    t_end = 8.0
    common = [str(PAPER), "--control-rate", "100", "--t-end", str(t_end)]
    sim = fleet_sim([*common, "--json"], timeout=300)
    sim_m = json.loads(sim.stdout.strip().splitlines()[-1])
    with fleet_run([*common, "--pace", "1", "--json"], tmp_path, tag="viewer-kill") as fr:
        fr.wait_ready()
        viewer = fr.group.start(FLEET + ["viewer", "--run", fr.run_id, "--port", str(free_port())],
                                log=tmp_path / "viewer.log")
        with zenoh_client(fr.endpoint) as s:
            live = LiveSet(s, run=fr.run_id)
            w = Watch(s, fr.run_id)
            wait_until(lambda: any(r == "viewer" for r, _ in live.snapshot()), timeout=START_S,
                       what="the viewer's liveliness token")
            k_kill = w.newest_step(1)
            viewer.send_signal(signal.SIGKILL)
            wait_until(lambda: not any(r == "viewer" for r, _ in live.snapshot()), timeout=30,
                       what="the viewer's token to go")
        rc = fr.wait()
    assert rc == 0, fr.diagnostics()
    assert k_kill < t_end * 100 - 1, "the viewer was killed before the run's end"
    own = fr.json()
    keys_ = ("rms_consensus_error", "rms_shape_error", "rms_observation_error", "peak_tau", "control_energy",
             "total_variation", "convergence_time", "diverged", "sim_s")
    assert {k: own[k] for k in keys_} == {k: sim_m[k] for k in keys_}
    assert own["dead_agents"] == [] and own["departures"] == []


@pytest.mark.parametrize(("role", "mode"), [("plant", "lockstep"), ("netem", "realtime"), ("router", "lockstep"),
                                           ("router", "realtime"), ("hub", "realtime")])
def test_a_killed_core_node_ends_the_run_clearly(tmp_path, role, mode):
    """SIGKILL of the plant, the netem node or the router mid-run (no --restart), or of the hub
    (`--hub`: all three in one process): the launcher says which node died, exits 1, and nothing is
    left running or bound (issue 10: the crash cases; all six node x mode pairs measured 0.7-1.1 s
    from kill to exit; four kept here for the suite's time)."""
    args = [str(PAPER), "--mode", mode, "--control-rate", "100", "--t-end", "600", "--allow-slip"]
    if role == "hub":
        args.append("--hub")
    if mode == "lockstep":
        args += ["--pace", "1"]
    with fleet_run(args, tmp_path, tag=f"kill-{role}") as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s:
            w = Watch(s, fr.run_id)
            wait_until(lambda: w.newest_step(1) >= 50, timeout=run_deadline(0.5), what="the run to go")
        pids = {p.pid for p in fr.nodes()}
        words = ("fleet.transport.router",) if role == "router" else ("fleet", role)
        victim = fr.node(*words)
        t0 = time.monotonic()
        victim.send_signal(signal.SIGKILL)
        rc = fr.wait(timeout=60)
        dt = time.monotonic() - t0
        left = [p for p in map(_proc, pids) if p is not None]
    print(f"\n{role} killed ({mode}): launcher exited {rc} after {1e3 * dt:.0f} ms")
    assert rc == 1, fr.diagnostics()
    assert re.search(rf"(node|the) {role} exited with code -9", fr.stderr()), fr.stderr()[-2000:]
    assert "Traceback" not in fr.stderr().split("exited with code")[0]
    assert left == [], f"left running: {[p.cmdline()[2:4] for p in left]}"
    assert procs_with(fr.run_id) == []
    wait_until(lambda: port_is_free(fr.port), timeout=30, what=f"port {fr.port} to be free")


def test_a_killed_netem_is_restarted_and_the_links_carry_again_realtime(tmp_path):
    """`--restart on-failure`: the netem node dies (a total outage: every agent's neighbours go
    stale), is started again, and the links deliver poses again; the run ends normally."""
    args = [str(PAPER), "--mode", "realtime", "--control-rate", "100", "--t-end", "60", "--forever",
            "--restart", "on-failure", "--json", "--allow-slip"]
    with fleet_run(args, tmp_path, tag="netem-restart") as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s:
            from fleet.transport import keys

            got: list[int] = []
            sub = s.declare_subscriber(keys.pose_rx(run=fr.run_id, vessel=1), lambda smp: got.append(1))
            w = Watch(s, fr.run_id)
            wait_until(lambda: w.newest_step(1) >= 50, timeout=run_deadline(0.5), what="the run to go")
            old = fr.node("fleet", "netem")
            old.send_signal(signal.SIGKILL)
            wait_until(lambda: _new_pid(fr, ("fleet", "netem"), old.pid), timeout=60,
                       what="the launcher to start netem again")
            n0 = len(got)
            wait_until(lambda: len(got) > n0 + 50, timeout=START_S,
                       what="agent 1 to receive pose bundles from the restarted netem")
            sub.undeclare()
        fr.proc.send_signal(signal.SIGINT)
        rc = fr.wait(timeout=60)
    assert rc == 130, fr.diagnostics()
    rep = fr.json()
    assert [r["node"] for r in rep["restarts"]] == ["netem"], rep["restarts"]
    assert rep["dead_agents"] == []
