"""Across hosts, made here: network namespaces joined by veth pairs (tests/helpers_netns.py).

Hosts (10.213.0.0/24, addresses inside the test's namespaces only; the root namespace gets none):
a = router, b = plant + netem, c = agents 1, 2, d = agents 3, 4. Every node is started by
`fleet run --hosts FILE` with `ip netns exec`; the launcher itself stays in the root namespace and
watches the run through the router's unix socket.

- a lockstep run across the hosts equals the single-process engine (max abs difference 0.0), with one
  router and with a router per host; the run reports the measured one-way delay of every link;
- a realtime run across the hosts converges (median |e| over the last 3 s of 12 s below the engine's with
  one control period of delay on every link);
- the project's link model composes with the network: `--netem "delay 40ms"` shifts every measured
  link delay by 40 ms; a kernel netem qdisc on host d's veth (skipped where the kernel has none, the
  reason measured) adds its delay to the links leaving d only;
- a node on host c joins from a zenoh config file naming the router on host a (refused without
  --allow-nonlocal);
- SIGKILL of every process of host d (agents 3 and 4) is the agent-crash case: dead_agents [3, 4],
  the barrier moves on, the others run to the end;
- a sweep on a Dask scheduler (host a) with workers on hosts c and d, submitted from host b, gives the
  in-process sweep's rows for the same seeds.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from helpers_netns import NetnsHosts, netns_unavailable, tc_netem_unavailable
from helpers_proc import PAPER, PY, FleetRun, ProcGroup, fleet_sim, load_trace, trace_diff, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

LAYOUT = {"a": ["router"], "b": ["plant", "netem"], "c": ["agent:1", "agent:2"], "d": ["agent:3", "agent:4"]}
LOCKSTEP = ["--t-end", "3", "--control-rate", "100", "--seed", "7"]
LINKS = {"1->2", "2->1", "2->3", "3->2", "3->4", "4->3"}


@pytest.fixture(scope="module")
def hosts():
    why = netns_unavailable()
    if why:
        pytest.skip(f"cannot make network namespaces here: {why}")
    nh = NetnsHosts(["a", "b", "c", "d"])
    try:
        nh.__enter__()
    except subprocess.CalledProcessError as exc:  # e.g. no veth or bridge support in this kernel
        pytest.skip(f"cannot make hosts here: {' '.join(exc.cmd)}: {exc.stderr.strip()}")
    try:
        yield nh
    finally:
        nh.close()


def hosts_file(nh: NetnsHosts, tmp: Path, *, routers: str = "one") -> Path:
    p = tmp / f"hosts-{routers}.toml"
    p.write_text(nh.hosts_toml(LAYOUT, routers=routers))
    return p


def run_hosts(nh: NetnsHosts, tmp: Path, args: list[str], *, tag: str, routers: str = "one",
              timeout: float = 150.0) -> tuple[int, FleetRun]:
    fr = FleetRun([str(PAPER), "--hosts", str(hosts_file(nh, tmp, routers=routers)), *args, "--json"], tmp, tag=tag)
    try:
        fr.start()
        fr.wait_ready(timeout=120)
        rc = fr.wait(timeout=timeout)
    finally:
        fr.cleanup()
    return rc, fr


@pytest.fixture(scope="module")
def sim_lockstep(tmp_path_factory):
    p = tmp_path_factory.mktemp("hosts-sim") / "sim.npz"
    fleet_sim([str(PAPER), *LOCKSTEP, "--trace", str(p)])
    return p


@pytest.mark.parametrize("routers", ["one", "per-host"])
def test_lockstep_across_hosts_equals_engine(hosts, sim_lockstep, tmp_path, routers):
    rc, fr = run_hosts(hosts, tmp_path, [*LOCKSTEP, "--trace", str(tmp_path / "run.npz")], tag=f"ns-{routers}",
                       routers=routers)
    assert rc == 0, fr.diagnostics()
    diff = trace_diff(tmp_path / "run.npz", sim_lockstep)
    rep = fr.json()
    # (seen once under more than one busy core: the trace differed; the run's departures, restarts and
    # the launcher's stderr say whether a session was dropped meanwhile)
    assert max(diff.values()) == 0.0, (diff, {k: rep.get(k) for k in ("departures", "restarts", "dead_agents")},
                                       fr.stderr()[-3000:])
    assert rep["processes"] == (7 if routers == "one" else 10)  # + a router on each of b, c, d
    assert rep["dead_agents"] == [] and not rep["diverged"]
    assert f"router=tcp/{hosts.address['a']}:" in fr.stdout()
    # every link's one-way delay measured from (nearly) every pose: telemetry comes every 5 steps
    delays = rep["link_delays_ms"]
    assert set(delays) == LINKS, delays
    for name, d in delays.items():
        assert d["n"] >= 300 - 5 and 0.0 < d["p50"] <= d["p99"], (name, d)
    assert set(rep["state_delays_ms"]) == {f"plant->{i}" for i in (1, 2, 3, 4)}
    print(f"\n[{routers}] rtf {rep['rtf']:.2f}; link p50 ms "
          f"{ {k: round(v['p50'], 2) for k, v in delays.items()} }")


# ---- realtime ----------------------------------------------------------------------------------------

RT_END = 12.0
RT = ["--mode", "realtime", "--control-rate", "100", "--reference", "shared", "--allow-slip"]


def true_error_norm(trace: dict) -> tuple[np.ndarray, np.ndarray]:
    from fleet.foundation.formation import consensus_error_true
    from fleet.run.scenario import configure, load_scenario

    sc = load_scenario(PAPER)
    run = configure(sc, control_hz=100, reference="shared", t_end=RT_END)
    t, eta = trace["t"], trace["eta"]
    eta_d = np.stack([run.reference_at(float(tt))[:, 0] for tt in t])
    e = consensus_error_true(eta=eta, eta_d=eta_d, delta=sc.delta, adjacency=sc.adjacency, b=sc.b)
    return t, np.linalg.norm(e.reshape(len(t), -1), axis=1)


def skip_if_starved(rep: dict, load: float) -> None:
    """As tests/test_emulator_realtime.py: missed states while other jobs oversubscribed the machine
    measure the machine, not the emulator."""
    ratio = rep.get("missed_ratio")
    if ratio is not None and ratio > 0.002 and load > (os.cpu_count() or 1):
        pytest.skip(f"realtime run starved of CPU: {100 * ratio:.1f} % missed states, load average {load:.1f}")


@pytest.fixture(scope="module")
def realtime_plain(hosts, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hosts-rt")
    load0 = os.getloadavg()[0]
    rc, fr = run_hosts(hosts, tmp, [*RT, "--t-end", str(RT_END), "--trace", str(tmp / "rt.npz")], tag="ns-rt")
    assert rc == 0, fr.diagnostics()
    return fr.json(), load_trace(tmp / "rt.npz"), max(load0, os.getloadavg()[0])


@pytest.fixture(scope="module")
def one_period_bound(tmp_path_factory) -> float:
    """The engine's median true consensus error over the last 3 s with one control period (10 ms)
    of delay on every link: what a realtime run must not exceed. A realtime agent uses a pose that
    arrived within the current period (transport here is 3-6 ms) and counts any later one as missed, so
    its neighbour information is at most one period old, which the engine models exactly."""
    tmp = tmp_path_factory.mktemp("hosts-rt-bound")
    fleet_sim([PAPER, "--control-rate", "100", "--reference", "shared", "--t-end", RT_END,
               "--netem", "delay 10ms", "--trace", tmp / "bound.npz"])
    t, en = true_error_norm(load_trace(tmp / "bound.npz"))
    return float(np.median(en[t >= RT_END - 3.0]))


def test_realtime_across_hosts_converges(realtime_plain, one_period_bound):
    """The true consensus error over the last 3 s stays below the engine's with one control period of
    delay on every link (median 0.18 there; ideal links give 0.010, a loaded realtime run 0.026-0.066),
    and no excursion exceeds 0.5 (a late tau kicks the fleet; the controller tolerates no input delay).
    From an initial |e| of 28, both mean convergence by more than two orders of magnitude. (A fleet that
    always used one-period-old neighbour poses, the old stale-neighbour bug, is caught by the tighter
    20 s test in tests/test_emulator_realtime.py.)"""
    rep, tr, load = realtime_plain
    bound_median = one_period_bound
    t, en = true_error_norm(tr)
    late = en[t >= RT_END - 3.0]
    print(f"\nrealtime across hosts: |e| over the last 3 s median {float(np.median(late)):.4g} max "
          f"{float(late.max()):.4g} (bound: engine with 10 ms links, median {bound_median:.4g}), missed "
          f"{rep.get('missed_deadlines')}, state->tau p50 {rep.get('state_to_tau_p50_ms')} ms, "
          f"link p50 ms { {k: round(v['p50'], 2) for k, v in rep['link_delays_ms'].items()} }")
    if rep["diverged"] or float(np.median(late)) >= bound_median or float(late.max()) >= 0.5:
        skip_if_starved(rep, load)
    assert rep["dead_agents"] == [] and not rep["diverged"]
    assert tr["t"].shape[0] == int(RT_END * 100)
    assert float(np.median(late)) < bound_median, (float(np.median(late)), bound_median)
    assert float(late.max()) < 0.5, float(late.max())
    assert set(rep["link_delays_ms"]) == LINKS


NETEM_MS = 40.0


def _p50(rep: dict, links) -> float:
    return float(np.median([rep["link_delays_ms"][k]["p50"] for k in links]))


def test_project_link_model_adds_its_delay(hosts, realtime_plain, tmp_path):
    """Realtime, --netem "delay 40ms": the link model applies 40 ms (its own statistics) and every measured
    one-way delay is the network's (measured in the plain run) plus 40 ms. Tolerance: the plain run's p99
    of that link (the spread of the network legs) + 5 ms of scheduling."""
    base = realtime_plain[0]["link_delays_ms"]
    rc, fr = run_hosts(hosts, tmp_path, [*RT, "--t-end", "3", "--netem", f"delay {NETEM_MS:g}ms"], tag="ns-rt-netem")
    assert rc == 0, fr.diagnostics()
    rep = fr.json()
    assert all(s["mean_delay_ms"] == pytest.approx(NETEM_MS) for s in rep["links"].values()), rep["links"]
    for name, d in rep["link_delays_ms"].items():
        assert d["p50"] >= NETEM_MS, (name, d)
        assert d["p50"] <= NETEM_MS + base[name]["p99"] + 5.0, (name, d, base[name])


def test_kernel_netem_on_a_veth_composes(hosts, tmp_path):
    """tc netem delay 20ms on host d's eth0 (egress: what agents 3 and 4 send) plus the project's delay 40ms:
    links leaving d are measured at >= 60 ms, the others at >= 40 ms, and the links leaving d are slower than
    those leaving c by at least half the qdisc's delay (medians)."""
    ns = hosts.netns["d"]
    why = tc_netem_unavailable(ns, "eth0")
    if why:
        pytest.skip(why)
    tc_ms = 20.0
    subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", "eth0", "root", "netem", "delay",
                    f"{tc_ms:g}ms"], check=True, capture_output=True, timeout=30)
    try:
        rc, fr = run_hosts(hosts, tmp_path, [*RT, "--t-end", "3", "--netem", f"delay {NETEM_MS:g}ms"], tag="ns-tc")
    finally:
        subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", "eth0", "root"], capture_output=True,
                       timeout=30)
    assert rc == 0, fr.diagnostics()
    rep = fr.json()
    from_d, from_c = ("3->2", "3->4", "4->3"), ("1->2", "2->1", "2->3")
    for name in from_d:
        assert rep["link_delays_ms"][name]["p50"] >= NETEM_MS + tc_ms, (name, rep["link_delays_ms"][name])
    for name in from_c:
        assert rep["link_delays_ms"][name]["p50"] >= NETEM_MS, (name, rep["link_delays_ms"][name])
    assert _p50(rep, from_d) - _p50(rep, from_c) >= tc_ms / 2, rep["link_delays_ms"]


# ---- a node from a zenoh config file ------------------------------------------------------------------


def test_node_joins_from_a_zenoh_config_file(hosts, tmp_path):
    """`fleet agent --config FILE` on host c, FILE naming the router on host a: its liveliness token reaches
    our client (on the router's unix socket); without --allow-nonlocal the same command is refused."""
    import zenoh

    from fleet.transport import keys
    from helpers_proc import new_run_id, zenoh_client

    rid = new_run_id("ns-cfg")
    port = 7450
    cfg = tmp_path / "zenoh-c.json5"
    cfg.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [f"tcp/{hosts.address['a']}:{port}"]}}))
    sock = tmp_path / "router.sock"
    g = ProcGroup(run_ids=[rid])
    try:
        out = tmp_path / "router.out"
        g.start(hosts.exec_argv("a", [PY, "-m", "fleet.transport.router", "--listen", f"tcp/{hosts.address['a']}:{port}",
                                      "--listen", f"unixsock-stream/{sock}", "--allow-nonlocal", "--run", rid]),
                log=tmp_path / "router.log", stdout=out)
        wait_until(lambda: "router listening" in out.read_text(), timeout=60, what="the router on host a")
        agent = [PY, "-m", "fleet", "agent", "--id", "1", str(PAPER), "--run", rid, "--config", str(cfg)]
        refused = g.start(hosts.exec_argv("c", agent), log=tmp_path / "refused.log")
        with zenoh_client(f"unixsock-stream/{sock}") as s:
            seen = []
            s.liveliness().declare_subscriber(keys.all_liveliness(run=rid),
                                              lambda smp: seen.append((smp.kind, str(smp.key_expr))), history=True)
            # the agent declares its token once its tx and tau publishers match a subscriber: ours
            s.declare_subscriber(keys.pose_tx(run=rid, vessel=1), lambda smp: None)
            s.declare_subscriber(keys.control(run=rid, vessel=1), lambda smp: None)
            g.start(hosts.exec_argv("c", agent + ["--allow-nonlocal"]), log=tmp_path / "agent.log")
            want = keys.liveliness(run=rid, role="agent", ident=1)
            wait_until(lambda: (zenoh.SampleKind.PUT, want) in list(seen), timeout=120,
                       what="agent 1's liveliness token from host c")
        assert refused.wait(timeout=60) != 0
        assert "allow_nonlocal" in (tmp_path / "refused.log").read_text()
    finally:
        g.cleanup()


# ---- a host dies ---------------------------------------------------------------------------------------


def test_killing_a_host_is_the_agent_crash_case(hosts, tmp_path):
    from fleet.transport import keys, wire
    from helpers_proc import zenoh_client

    t_end, rate = 8.0, 100
    steps = int(t_end * rate)
    fr = FleetRun([str(PAPER), "--hosts", str(hosts_file(hosts, tmp_path)), "--t-end", str(t_end), "--control-rate",
                   str(rate), "--seed", "7", "--json", "--trace", str(tmp_path / "run.npz")], tmp_path, tag="ns-kill")
    try:
        fr.start()
        fr.wait_ready(timeout=120)
        sock = fr.logdir() / "router.sock"  # the launcher's own way in (the root namespace has no address)
        with zenoh_client(f"unixsock-stream/{sock}") as s:
            inbox = wire.LatestInbox()
            s.declare_subscriber(keys.clock(run=fr.run_id), inbox)
            dec = wire.Decoder(wire.Clock)
            newest = [-1]

            def step() -> int:
                for p in inbox.take().values():
                    m = dec.decode(p)
                    if m is not None:
                        newest[0] = max(newest[0], m.step)
                return newest[0]

            wait_until(lambda: step() >= 100, timeout=60, what="sim time 1 s")
            killed = hosts.kill_host("d")
            k_kill = step()
            wait_until(lambda: step() >= k_kill + 20, timeout=10, what="the barrier to move on without host d")
            k_resumed = step()
        rc = fr.wait(timeout=150)
    finally:
        fr.cleanup()
    assert len(killed) == 2, f"host d ran {len(killed)} processes, expected agents 3 and 4"
    assert rc == 0, fr.diagnostics()
    rep = fr.json()
    assert rep["dead_agents"] == [3, 4], rep["dead_agents"]
    assert not rep["diverged"]
    tr = load_trace(tmp_path / "run.npz")
    assert tr["t"].shape[0] == steps, "the run went on to its end for the others"
    tau = tr["tau"]
    assert np.all(tau[k_resumed:, 2:4] == 0.0), "the dead host's vessels get zero thrust"
    for i in (0, 1):
        assert np.count_nonzero(np.abs(tau[k_resumed:, i]).sum(axis=1)) > 0.9 * (steps - k_resumed), f"vessel {i + 1}"


# ---- sweeps on a Dask cluster across hosts ------------------------------------------------------------

SWEEP = ["--grid", "delay=0,50ms", "--grid", "loss=0,20%", "--controller", "blc", "--seeds", "2", "--t-end", "2",
         "--control-rate", "100", "--no-progress"]
N_TASKS = 8


def test_sweep_on_dask_workers_in_two_hosts(hosts, tmp_path):
    from fleet.apps import sweep

    local = tmp_path / "local"
    assert sweep.main([str(PAPER), *SWEEP, "--out", str(local)]) == 0
    sched = f"tcp://{hosts.address['a']}:8786"
    g = ProcGroup()
    try:
        slog = tmp_path / "scheduler.log"
        g.start(hosts.exec_argv("a", [PY, "-m", "distributed.cli.dask_scheduler", "--host", hosts.address["a"],
                                      "--port", "8786", "--no-dashboard"]), log=slog)
        for h in ("c", "d"):
            g.start(hosts.exec_argv(h, [PY, "-m", "distributed.cli.dask_worker", sched, "--host", hosts.address[h],
                                        "--nthreads", "1", "--nworkers", "1", "--no-nanny", "--no-dashboard",
                                        "--local-directory", str(tmp_path / f"w-{h}")]), log=tmp_path / f"worker-{h}.log")

        def registered() -> bool:
            text = slog.read_text(errors="replace")
            return all(f"tcp://{hosts.address[h]}:" in text for h in ("c", "d"))

        wait_until(registered, timeout=120, interval=0.1, what="both workers registered with the scheduler")
        out = tmp_path / "cluster"
        client = g.start(hosts.exec_argv("b", [PY, "-m", "fleet", "sweep", str(PAPER), *SWEEP, "--cluster", sched,
                                                "--out", str(out)]), log=tmp_path / "sweep.log")
        rc = client.wait(timeout=240)
        assert rc == 0, (tmp_path / "sweep.log").read_text()[-3000:]
    finally:
        g.cleanup()

    def rows(d: Path) -> dict:
        import json

        rs = [json.loads(ln) for ln in (d / sweep.RESULTS_JSONL).read_text().splitlines()]
        return {r["task"]: {k: v for k, v in r.items() if k not in sweep.TIMING_KEYS and k != "engine"} for r in rs}

    got, want = rows(out), rows(local)
    assert len(got) == N_TASKS
    assert got == want
