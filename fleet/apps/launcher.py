"""`fleet run`: the multi-process emulator on one machine.

Starts a router (tcp/127.0.0.1:PORT), the netem node, one agent process per vessel and the plant,
each a fresh interpreter (with ``--hosts FILE``: on the hosts the file names, network namespaces of
this machine started with ``ip netns exec``, or, with ``--print``, the commands for each machine); supervises them; shows a status line on a terminal; stops everything on
Ctrl-C / SIGTERM / the end of the run (SIGTERM, then SIGKILL after a grace period: no orphans);
exits non-zero with a clear message if a node fails to start or dies (an agent's death is an
experiment, not a failure: the run goes on and --json reports it).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fleet.apps.cli import add_run_options
from fleet.apps.forkserver import ForkServer, ForkServerError
from fleet.apps.hosts import HostsError, load_hosts, plan_run
from fleet.transport.nodeutil import STACKS_SIGNAL, StopFlag, child_env, die_with_parent
from fleet.transport.options import nonneg_int, pace_value, port_value, positive_seconds, rate_hz, run_id
from fleet.run.runspec import run_spec_from_args
from fleet.run.scenario import ScenarioError
from fleet.transport.session import free_tcp_port

GRACE_S = 3.0
#: a node that does not stop in time: how long to wait for its stack dump (`Child.report_stuck`), s,
#: and how many lines of its log to print with it
STACKS_WAIT_S = 1.0
STACK_LINES = 80
#: on a stop (SIGINT/SIGTERM of the launcher): how long to wait for the plant to write its result and
#: exit, s; it normally takes well under a second, but a loaded machine (the suite's busy core) has
#: taken more than GRACE_S, and the run then ended without its report
PLANT_STOP_S = 20.0
#: a realtime run kept its promise when it simulated at least this fraction of its wall time ...
REALTIME_MIN_FACTOR = 0.95
#: ... and missed at most this fraction of its states (a missed state is a period without control)
REALTIME_MAX_MISSED = 0.05
#: exit code of a realtime run that did not keep real time (its figures are not realtime figures)
EXIT_SLIPPED = 3


#: children that are a router (a fresh interpreter whose first stdout line says where it listens)
ROUTER_NAMES = ("router", "hub")
#: report samples (the agents' telemetry on ``keys.report``) the launcher's monitor keeps between two
#: polls (50 ms apart): each agent sends one every 0.5 s of wall time and one at the run's last step, so
#: 64 agents send at most ~70 in that time
TELEMETRY_RING = 512


class Child:
    """One node process: forked by ``spawner`` (a warm :class:`fleet.apps.forkserver.ForkServer`) when
    given, else (a router, whose stdout the launcher reads; the server not running) a fresh interpreter."""

    def __init__(self, name: str, argv: list[str], logdir: Path, *, append: bool = False,
                 spawner: ForkServer | None = None) -> None:
        self.name = name
        self.argv = argv
        self.logdir = logdir
        self.spawner = spawner
        self.log_path = logdir / f"{name}.log"
        self.log = open(self.log_path, "ab" if append else "wb")
        if spawner is not None and not name.startswith(ROUTER_NAMES):
            try:
                self.proc = spawner.spawn(argv, log=str(self.log_path), env=child_env())
                return
            except ForkServerError as exc:
                print(f"fleet run: {exc}; {name} starts as a new interpreter", file=sys.stderr)
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE if name.startswith(ROUTER_NAMES) else self.log,
                                     stderr=self.log, stdin=subprocess.DEVNULL, start_new_session=True, env=child_env(),
                                     preexec_fn=die_with_parent())  # a killed launcher leaks nothing

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def report_stuck(self, why: str, *, lines: int = STACK_LINES) -> None:
        """This node has not stopped in time: ask it for its threads' stacks (`STACKS_SIGNAL`, which
        every node answers from ``faulthandler``) and print them with its log's tail, so the hang
        is on record before the node is killed. (A node that has not registered the handler yet
        ends on the signal: it was about to be killed anyway.)"""
        try:
            self.proc.send_signal(STACKS_SIGNAL)
        except (ProcessLookupError, OSError):
            return
        size, deadline = -1, time.monotonic() + STACKS_WAIT_S  # the dump is written at once: until the log stops growing
        while time.monotonic() < deadline:
            try:
                now = self.log_path.stat().st_size
            except OSError:
                break
            if now == size:
                break
            size = now
            time.sleep(0.1)
        print(f"fleet run: {self.name} {why}; its threads' stacks and the end of its log:\n{self.tail(lines)}",
              file=sys.stderr, flush=True)


#: the nodes' zenoh lease in lockstep, ms. A killed node is still noticed in milliseconds (its socket
#: closes); the lease only decides when a frozen one is dropped. At the realtime default (500 ms) a
#: node starved of CPU on a loaded machine lost its token for a moment mid-run (seen in a CI run: two
#: lockstep fleets at once beside a busy core; the plant dropped and retook an agent, and the result
#: left the engine's), which a deterministic run must not do.
LOCKSTEP_LEASE_MS = 3000
#: first back-off of --restart on-failure, s; doubled at each restart of the same node
RESTART_BACKOFF_S = 0.5


class Restarts:
    """--restart on-failure: an agent (or, realtime, the netem node) that exits with a failure (a crash, a
    kill) is started again after a back-off (RESTART_BACKOFF_S, doubling), at most ``limit`` times
    per node. An agent restarts with a fresh estimator and controller state (what a rebooted
    vessel computer has; nothing it published is a full controller state) and rejoins at the
    plant's next step; netem restarts with the run's link spec (live changes made before are lost)."""

    def __init__(self, *, policy: str, limit: int, mode: str) -> None:
        self.policy, self.limit = policy, limit
        self.roles = ("agent", "netem") if mode == "realtime" else ("agent",)  # lockstep netem holds the barrier
        self.count: dict[str, int] = {}
        self.due: dict[str, float] = {}  # node name -> monotonic time of its restart
        self.log: list[dict] = []

    def wants(self, c: Child) -> bool:
        return (self.policy == "on-failure" and c.name.startswith(self.roles)
                and c.proc.returncode not in (0, None) and self.count.get(c.name, 0) < self.limit)

    def schedule(self, c: Child, *, now: float) -> None:
        if c.name not in self.due:
            k = self.count.get(c.name, 0)
            self.due[c.name] = now + RESTART_BACKOFF_S * 2 ** k
            print(f"fleet run: {c.name} exited with code {c.proc.returncode}; restart {k + 1}/{self.limit} "
                  f"in {RESTART_BACKOFF_S * 2 ** k:.1f} s", file=sys.stderr, flush=True)

    def force(self, name: str, *, now: float, after: float = RESTART_BACKOFF_S) -> None:
        """Restart ``name`` once it has exited, ``after`` s from now (a scheduled ``restart`` fault),
        whatever the policy."""
        self.due[name] = now + max(RESTART_BACKOFF_S, after)

    def run_due(self, children: list[Child], *, now: float) -> None:
        for name, at in list(self.due.items()):
            if now < at:
                continue
            j = next(j for j, c in enumerate(children) if c.name == name)
            old = children[j]
            if old.proc.poll() is None:  # (a forced restart: still exiting)
                continue
            del self.due[name]
            old.log.close()
            children[j] = Child(name, old.argv, old.logdir, append=True, spawner=old.spawner)
            self.count[name] = self.count.get(name, 0) + 1
            self.log.append({"node": name, "exit_code": old.proc.returncode, "restarted_wall_s": now})


def _apply_node_fault(ft, children: list[Child], restarts: Restarts, *, t_sim: float, now: float,
                      mode: str) -> dict:
    """Do one scheduled node fault ([[faults]] node/action) to the launcher's child of that name. A
    restart is started again RESTART_BACKOFF_S after its exit in lockstep (the plant holds the
    scheduled step until it is back), and ``down`` s after the kill in realtime (sim ~ wall time)."""
    c = next((c for c in children if c.name == ft.node), None)
    done = {"at": ft.at, "node": ft.node, "action": ft.action, "applied_t": round(t_sim, 6)}
    if c is None or c.proc.poll() is not None:
        done["skipped"] = "not running"
        return done
    sig = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT, "restart": signal.SIGKILL}[ft.action]
    c.proc.send_signal(sig)
    if ft.action == "restart":
        restarts.force(c.name, now=now, after=ft.down if mode == "realtime" else RESTART_BACKOFF_S)
    print(f"fleet run: fault at t={ft.at:g} s: {ft.action} {ft.node}", file=sys.stderr, flush=True)
    return done


def _tls_config(args) -> dict:
    """A client's TLS settings for this run (`make_config` keywords; paths resolved): the CA, and with
    --tls-mutual the fleet's certificate and key, presented by every client."""
    if not args.tls_ca:
        return {}
    out = {"tls_ca": str(Path(args.tls_ca).resolve())}
    if args.tls_mutual:
        out.update(tls_cert=str(Path(args.tls_cert).resolve()), tls_key=str(Path(args.tls_key).resolve()),
                   tls_mutual=True)
    return out


def _tls_argv(args, *, router: bool) -> list[str]:
    """The TLS flags of the run's router (its certificate and key; the CA too with --tls-mutual) or of
    a client node (`_tls_config` as flags)."""
    if not args.tls_ca:
        return []
    cert = ["--tls-cert", str(Path(args.tls_cert).resolve()), "--tls-key", str(Path(args.tls_key).resolve())]
    ca = ["--tls-ca", str(Path(args.tls_ca).resolve())]
    if router:
        return cert + (ca + ["--tls-mutual"] if args.tls_mutual else [])
    return ca + (cert + ["--tls-mutual"] if args.tls_mutual else [])


def _stop_all(children: list[Child]) -> None:
    for c in children:
        if c.proc.poll() is None:
            try:
                c.proc.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + GRACE_S
    for c in children:
        left = max(0.0, deadline - time.monotonic())
        try:
            c.proc.wait(timeout=left)
        except subprocess.TimeoutExpired:
            c.report_stuck(f"did not stop within {GRACE_S:.0f} s of SIGTERM (killed)")
            try:
                os.killpg(c.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            c.proc.wait()
        c.log.close()


class Monitor:
    """The launcher's own zenoh client: clock, link stats and telemetry for the status line."""

    def __init__(self, endpoint: str, run: str, *, auth_file: str | None = None, tls: dict | None = None) -> None:
        from fleet.transport import keys, wire
        from fleet.transport.session import NewestSubscription, make_config, open_session

        self.wire = wire
        self._cm = open_session(make_config(mode="client", connect=[endpoint], auth_file=auth_file, **(tls or {})))
        self.s = self._cm.__enter__()
        self.clock = wire.LatestInbox()
        self.stats = wire.LatestInbox()
        self.s.declare_subscriber(keys.clock(run=run), self.clock)
        self.s.declare_subscriber(keys.link_stats(run=run), self.stats)
        # the agents' telemetry as reported to the launcher (keys.report: 2 Hz of wall time and the run's
        # last step, whatever --telemetry-hz; not the telemetry key, which the agents then send only
        # while a viewer or a recorder listens); only the newest of each is read, at each poll: kept
        # in zenoh's ring, not by a Python callback per message
        self.tel = NewestSubscription(self.s, keys.all_vessels(run=run, leaf="report"), capacity=TELEMETRY_RING)
        self.last_clock = None
        self.last_stats = None
        self.telemetry: dict[int, object] = {}
        self.dec_clock = wire.Decoder(wire.Clock)
        self.dec_stats = wire.Decoder(wire.LinkStatsMsg)
        self.dec_tel = wire.Decoder(wire.Telemetry)
        from fleet.transport.nodeutil import LiveSet

        self.live = LiveSet(self.s, run=run)

    def poll(self) -> None:
        for _, p in self.clock.take().items():
            m = self.dec_clock.decode(p)
            if m is not None:
                self.last_clock = m
        for _, p in self.stats.take().items():
            m = self.dec_stats.decode(p)
            if m is not None:
                self.last_stats = m
        for _, p in self.tel.take().items():
            m = self.dec_tel.decode(p)
            if m is not None:
                self.telemetry[m.vessel] = m

    def close(self) -> None:
        self._cm.__exit__(None, None, None)


def _status(mon: Monitor, t_start: float) -> str:
    c = mon.last_clock
    if c is None:
        return "starting..."
    wall = time.monotonic() - t_start
    e = np.sqrt(sum(float(np.sum(np.square(m.e))) for m in mon.telemetry.values())) if mon.telemetry else float("nan")
    links = ""
    if mon.last_stats is not None and mon.last_stats.links:
        sent = sum(s.sent for s in mon.last_stats.links.values())
        drop = sum(s.dropped for s in mon.last_stats.links.values())
        links = f" links {len(mon.last_stats.links)} sent {sent} dropped {drop}"
    return f"t {c.t:7.2f} s  rtf {c.t / wall:5.1f}x  |e| {e:9.4f}{links}"


def build_parser() -> argparse.ArgumentParser:
    """`fleet run`'s command line."""
    p = argparse.ArgumentParser(prog="fleet run", description="Run the fleet as separate processes over Zenoh.")
    add_run_options(p)
    p.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"))
    p.add_argument("--run", type=run_id, default=None, help="run id, [A-Za-z0-9_-]+ (default: run-<pid>)")
    p.add_argument("--port", type=port_value, default=None,
                   help="router port on 127.0.0.1 (default: a free one); with --hosts: on every host (default: run.port)")
    p.add_argument("--forever", action="store_true", help="run until stopped (t_end is the length of the record kept)")
    p.add_argument("--pace", type=pace_value, default=0.0, metavar="X",
                   help="lockstep: at most X times real time (0 = as fast as possible; same result)")
    p.add_argument("--telemetry-hz", type=rate_hz, default=20.0)
    p.add_argument("--hosts", default=None, metavar="FILE",
                   help="TOML: which nodes run on which host (fleet/apps/hosts.py); hosts that are network namespaces "
                        "are started here with `ip netns exec` (as root), others need --print")
    p.add_argument("--print", action="store_true", dest="print_only",
                   help="with --hosts: print the command to run on each host and exit")
    p.add_argument("--start-timeout", type=positive_seconds, default=120.0)
    p.add_argument("--record", default=None, metavar="FILE.mcap",
                   help="record the run to an MCAP file (a recorder node, started before the others)")
    p.add_argument("--record-nice", type=int, default=0, choices=range(20), metavar="0..19",
                   help="with --record: the recorder's scheduling group's nice (`fleet record --nice`; default 0, "
                        "a fair share; 19 halves its effect on realtime jitter but can starve it on a saturated "
                        "machine: the file's counts say what it missed)")
    p.add_argument("--restart", default="never", choices=("never", "on-failure"),
                   help="start a crashed or killed agent (or, realtime, the netem node) again (back-off 0.5 s, "
                        "doubling); an agent rejoins at the plant's next step, announced to the netem node")
    p.add_argument("--max-restarts", type=nonneg_int, default=3, metavar="N", help="per node (default 3)")
    p.add_argument("--auth", default=None, metavar="FILE",
                   help="zenoh user:password authentication: the router accepts the file's lines, every node "
                        "(and the launcher) authenticates as its first; clients without it are refused")
    p.add_argument("--tls-ca", default=None, metavar="FILE",
                   help="TLS on every link (with --tls-cert, --tls-key): the router listens on tls/127.0.0.1 with "
                        "that certificate and key, every node (and the launcher) verifies it against this CA")
    p.add_argument("--tls-cert", default=None, metavar="FILE", help="the router's PEM certificate (with --tls-ca)")
    p.add_argument("--tls-key", default=None, metavar="FILE", help="the router's PEM private key (with --tls-ca)")
    p.add_argument("--tls-mutual", action="store_true",
                   help="mutual TLS: every node (and the launcher) also presents --tls-cert, and the router accepts "
                        "only clients whose certificate the CA signed")
    p.add_argument("--allow-slip", action="store_true",
                   help=f"realtime: exit 0 even when the run did not keep real time (it still says SLIPPED; "
                        f"otherwise exit {EXIT_SLIPPED})")
    p.add_argument("--cold-start", action="store_true",
                   help="start each node as a fresh interpreter (by default, on one machine, nodes are forked "
                        "from one warm process: fleet.apps.forkserver; ready ~2x sooner)")
    p.add_argument("--hub", action="store_true",
                   help="the router, the plant and the netem node in one process (`fleet hub`): each hop of a step "
                        "is one network leg instead of two (benchmarks/bench_lockstep.py measures both); the agents "
                        "stay one process each. Not with --hosts; --restart then restarts agents only (not the netem node)")
    p.add_argument("--keep-logs", action="store_true",
                   help="keep the node-log folder (fleet-<run>-* in the temp directory) after a successful run "
                        "(a failed run always keeps it)")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    try:
        run = run_spec_from_args(args)
        from fleet.run.runspec import netem_from_args

        netem_from_args(run, args.netem)
    except (ScenarioError, ValueError) as exc:
        print(f"fleet run: {exc}", file=sys.stderr)
        return 2
    rid = args.run or f"run-{os.getpid()}"
    hosts = None
    try:
        if args.hub and args.hosts:
            raise HostsError("--hub with --hosts: the hub is one process on one host (put the plant, the netem "
                             "node and the router on one host in the hosts file instead)")
        if args.auth:
            from fleet.transport.session import read_credentials

            read_credentials(args.auth)
            if args.hosts:
                raise HostsError("--auth with --hosts: give each host's nodes a zenoh --config file with "
                                 "transport/auth instead (README, Several machines)")
        if args.hosts:
            hosts = load_hosts(args.hosts)
            hosts.check_vessels(n=run.n)
            if not hosts.local and not args.print_only:
                raise HostsError(f"{args.hosts}: hosts without netns are other machines: use --print for "
                                 f"the command to run on each")
            if hosts.local and not args.print_only:
                hosts.check_netns()
        elif args.print_only:
            raise HostsError("--print needs --hosts FILE")
        tls = (args.tls_ca, args.tls_cert, args.tls_key)
        if args.tls_mutual and not all(tls):
            raise ValueError("--tls-mutual needs --tls-ca, --tls-cert and --tls-key")
        if any(tls):
            if not all(tls):
                raise ValueError("--tls-ca, --tls-cert and --tls-key go together (the CA, and the router's "
                                 "certificate and key signed by it)")
            for flag, path in zip(("--tls-ca", "--tls-cert", "--tls-key"), tls):
                if not Path(path).is_file():
                    raise ValueError(f"{flag} {path}: no such file")
            if args.hosts:
                raise HostsError("--tls-* with --hosts: give each host's nodes a zenoh --config file with "
                                 "transport/link/tls instead (README, Several machines)")
    except ValueError as exc:  # HostsError, a bad --auth file, incomplete --tls-*
        print(f"fleet run: {exc}", file=sys.stderr)
        return 2
    port = args.port or (None if hosts else free_tcp_port())
    endpoint = f"{'tls' if args.tls_ca else 'tcp'}/127.0.0.1:{port}"
    py = [sys.executable, "-m", "fleet"]
    common = [args.scenario, "--controller", args.controller, "--case", args.case, "--run", rid,
              "--time-mode", args.mode, "--telemetry-hz", str(args.telemetry_hz),
              "--start-timeout", str(args.start_timeout)]
    for flag, val in (("--reference", args.reference), ("--t-end", args.t_end), ("--control-rate", args.control_rate),
                      ("--seed", args.seed), ("--netem", args.netem), ("--stale", args.stale),
                      ("--input-delay", args.input_delay)):
        if val is not None:
            common += [flag, str(val)]
    for text in args.fault or ():  # every node sees the same schedule (plant: outages; netem: link faults)
        common += ["--fault", text]
    if args.mode == "lockstep":  # see LOCKSTEP_LEASE_MS
        common += ["--lease-ms", str(LOCKSTEP_LEASE_MS)]
    if args.forever:
        common.append("--forever")
    if args.pace:
        common += ["--pace", repr(args.pace)]
    if args.print_only:
        print(plan_run(hosts, n=run.n, run_id=rid, node_args=common, prog=["fleet"], result=f"fleet-{rid}.npz",
                       port=port).text())
        return 0
    logdir = Path(tempfile.mkdtemp(prefix=f"fleet-{rid}-"))
    code = 1
    try:
        code = _launch(args, run, rid, hosts, port, endpoint, py, common, logdir)
        return code
    finally:
        _tidy_logs(logdir, code, keep=args.keep_logs)


def _tidy_logs(logdir: Path, code: int, *, keep: bool) -> None:
    """The node-log folder: removed after a successful run (exit 0) or a clean stop (130) unless
    --keep-logs; kept, with its path printed, when the run failed."""
    if code in (0, 130) and not keep:
        shutil.rmtree(logdir, ignore_errors=True)
    elif code in (0, 130):
        print(f"fleet run: node logs and result.npz in {logdir}", file=sys.stderr)
    else:
        print(f"fleet run: node logs kept in {logdir}", file=sys.stderr)


def _launch(args, run, rid: str, hosts, port, endpoint: str, py: list[str], common: list[str], logdir: Path) -> int:
    """Start the router(s) and nodes, supervise them to the end, report; the exit code."""
    result = logdir / "result.npz"
    if hosts is not None:
        plan = plan_run(hosts, n=run.n, run_id=rid, node_args=common, prog=py, result=str(result),
                        monitor_socket=str(logdir / "router.sock"), port=port)
        routers = [(ln.name, ln.local_argv()) for ln in plan.routers]
        nodes = [(ln.name, ln.local_argv()) for ln in plan.nodes]
        endpoint, mon_endpoint = plan.router_endpoint, plan.monitor_endpoint
    else:
        auth = ["--auth", str(Path(args.auth).resolve())] if args.auth else []
        # lockstep: the router's lease too (a resumed SIGSTOPped agent otherwise finds the router's 500 ms
        # lease past, drops its link and reconnects: its token flaps just as the plant takes it back)
        lease = ["--lease-ms", str(LOCKSTEP_LEASE_MS)] if args.mode == "lockstep" else []
        conn = ["--connect", endpoint, *auth, *_tls_argv(args, router=False)]
        hub = ["--hub"] if args.hub else []
        agents = [(f"agent{i + 1}", py + ["agent", "--id", str(i + 1)] + common + conn + hub) for i in range(run.n)]
        if args.hub:  # one process: router + plant + netem (common holds the lockstep lease)
            routers = [("hub", py + ["hub"] + common + ["--mode", "router", "--listen", endpoint, *auth,
                                                         *_tls_argv(args, router=True), "--result", str(result)])]
            nodes = agents
        else:
            routers = [("router", [sys.executable, "-m", "fleet.transport.router", "--listen", endpoint, "--run", rid,
                                   *auth, *_tls_argv(args, router=True), *lease])]
            nodes = ([("netem", py + ["netem"] + common + conn)] + agents
                     + [("plant", py + ["plant"] + common + conn + ["--result", str(result)])])
        mon_endpoint = endpoint
    children: list[Child] = []
    restarts = Restarts(policy=args.restart, limit=args.max_restarts, mode=args.mode)
    from fleet.run.scenario import node_faults

    faults_due = node_faults(run.scenario)
    faults_done: list[dict] = []
    stop = StopFlag()  # SIGTERM/SIGINT; safe against repeated signals
    mon = None
    registry = None
    code = 0
    tty = sys.stderr.isatty()
    t_start = time.monotonic()
    # forked before this process opens any zenoh session (the Monitor below); on one machine only
    spawner = ForkServer(title=f"fleet fork-server --run {rid}").start() if hosts is None and not args.cold_start else None
    try:
        for name, argv in routers:
            router = Child(name, argv, logdir)
            children.append(router)
            line = router.proc.stdout.readline().decode(errors="replace")
            if "router listening" not in line:
                print(f"fleet run: the {name} did not start:\n{router.tail()}", file=sys.stderr)
                return 1
        mon = Monitor(mon_endpoint, rid, auth_file=args.auth, tls=_tls_config(args))
        recorder = None
        if args.record:  # subscribed before any node starts, so it misses no step; in no barrier
            from fleet.nodes.record_node import recorder_argv, wait_recorder

            rec_argv = recorder_argv(py=py, file=args.record, node_args=common, endpoint=endpoint,
                                     plant_result=str(result), nice=args.record_nice)
            if args.auth:
                rec_argv += ["--auth", str(Path(args.auth).resolve())]
            rec_argv += _tls_argv(args, router=False)
            recorder = Child("recorder", rec_argv, logdir, spawner=spawner)
            children.append(recorder)
            if not wait_recorder(mon.live, recorder.proc, timeout=args.start_timeout):
                print(f"fleet run: the recorder did not start:\n{recorder.tail()}", file=sys.stderr)
                return 1
        for name, argv in nodes:
            children.append(Child(name, argv, logdir, spawner=spawner))
        plant = children[0] if args.hub else children[-1]  # the process whose end (or result) ends the run
        need = {("agent", str(i + 1)) for i in range(run.n)} | {("netem", "0"), ("plant", "0")}
        deadline = time.monotonic() + args.start_timeout
        ready = False
        last = 0.0
        while not stop.is_set():
            restarts.run_due(children, now=time.monotonic())
            for c in children:
                if c.proc.poll() is not None and (c is not plant or not ready):
                    if ready and restarts.wants(c):
                        restarts.schedule(c, now=time.monotonic())
                        continue
                    if (c.name.startswith("agent") or c is recorder or c.name in restarts.due) and ready:
                        continue
                    if c is plant and c.proc.returncode == 0 and ready:
                        break
                    print(f"fleet run: node {c.name} exited with code {c.proc.returncode}:\n{c.tail()}",
                          file=sys.stderr)
                    return 1
            if plant.proc.poll() is not None or (args.hub and ready and result.exists()):
                break  # the hub writes the result and stays up (the router) until stopped
            if not ready and need <= mon.live.snapshot():
                ready = True
                t_start = time.monotonic()
                print(f"fleet ready run={rid} router={endpoint}", flush=True)
                from fleet.apps.runs import registered  # `fleet netem`/`fleet viewer` find this run without flags

                registry = registered(run=rid, endpoint=mon_endpoint, mode=args.mode,
                                      scenario=str(Path(args.scenario).resolve()),
                                      auth=str(Path(args.auth).resolve()) if args.auth else None,
                                      tls=_tls_config(args))
                registry.__enter__()
            if not ready and time.monotonic() > deadline:
                print(f"fleet run: nodes not live after {args.start_timeout:.0f} s: "
                      f"{sorted(need - mon.live.snapshot())}", file=sys.stderr)
                return 1
            mon.poll()
            while ready and faults_due and mon.last_clock is not None and faults_due[0].at <= mon.last_clock.t + 1e-9:
                faults_done.append(_apply_node_fault(faults_due.pop(0), children, restarts, t_sim=mon.last_clock.t,
                                                     now=time.monotonic(), mode=args.mode))
            if tty and time.monotonic() - last > 0.25:
                last = time.monotonic()
                sys.stderr.write("\r" + _status(mon, t_start).ljust(100))
                sys.stderr.flush()
            stop.wait(0.05)
        if tty:
            sys.stderr.write("\n")
        if stop.is_set():
            print("fleet run: stopped", file=sys.stderr)
            code = 130
            if plant.proc.poll() is None:
                plant.proc.send_signal(signal.SIGTERM)
                try:
                    plant.proc.wait(timeout=PLANT_STOP_S)
                except subprocess.TimeoutExpired:
                    plant.report_stuck(f"did not stop within {PLANT_STOP_S:.0f} s of SIGTERM")
        elif plant.proc.poll() is not None and plant.proc.returncode != 0:
            print(f"fleet run: the {plant.name} exited with code {plant.proc.returncode}:\n{plant.tail()}",
                  file=sys.stderr)
            return 1
        # let the netem node's final statistics arrive
        t_wait = time.monotonic() + (0.0 if stop.is_set() or args.mode == "realtime" else 1.0)
        while time.monotonic() < t_wait:
            mon.poll()
            st = mon.last_stats
            if st is not None and st.step >= run.steps:
                break
            time.sleep(0.02)
        mon.poll()
        if recorder is not None:  # it writes its backlog and finalises the file
            from fleet.nodes.record_node import stop_recorder

            if stop_recorder(recorder.proc) != 0:
                print(f"fleet run: the recorder failed; {args.record} may be partial:\n{recorder.tail()}",
                      file=sys.stderr)
        if not result.exists():
            tail = plant.tail()
            print(f"fleet run: the plant wrote no result (exit code {plant.proc.poll()}): no metrics, no report"
                  + (f"; its log ends:\n{tail}" if tail else ""), file=sys.stderr)
            return code if code else 1
        report = _report(run, result, mon, children, args.mode)
        report["faults"] = faults_done
        report["restarts"] = [{**r, "restarted_wall_s": round(r["restarted_wall_s"] - t_start, 3)}
                              for r in restarts.log]
        if args.trace:
            from fleet.run.metrics import write_trace

            with np.load(result) as r:
                write_trace(args.trace, t=r["t"], eta=r["eta"], nu=r["nu"], tau=r["tau"])
        summary = (f"{run.scenario.file.name}: {args.mode} {run.controller}/{run.case}: "
                   f"{run_status(report, interrupted=stop.is_set(), agents=run.n)}, rms |e| {report['rms_consensus_error']}, "
                   f"{report['sim_s']:.1f} s simulated in {report['wall_s']:.2f} s, {report['processes']} processes")
        print(summary, file=sys.stderr if args.json else sys.stdout)
        if args.json:
            print(json.dumps(report))
        if report.get("realtime_kept") is False and code == 0 and not args.allow_slip:
            code = EXIT_SLIPPED
        return code
    finally:
        if registry is not None:
            registry.__exit__(None, None, None)
        if mon is not None:
            mon.close()
        _stop_all(children)
        if spawner is not None:
            spawner.close()
        stop.restore()


def run_status(report: dict, *, interrupted: bool, agents: int | None = None) -> str:
    """The summary line's verdict: "interrupted" (stopped before t_end: partial metrics), else
    "DIVERGED", "SLIPPED (...)" (realtime, the clock or the deadlines not kept), "NO CONTROL (...)"
    (every one of the run's ``agents`` lost: no vessel was controlled to the end), or "ok", which
    names the agents lost when there are any (``dead_agents``: zero thrust from their loss on)."""
    if interrupted:
        return "interrupted (partial metrics)"
    if report["diverged"]:
        return "DIVERGED"
    if report.get("realtime_kept") is False:
        return (f"SLIPPED (real time not kept: {report['sim_s']:.1f} s simulated in {report['wall_s']:.1f} s, "
                f"{100 * report.get('late_ratio', 0.0):.0f} % of the steps late)")
    dead = sorted(report.get("dead_agents") or [])
    names = ", ".join(map(str, dead))
    if dead and agents is not None and len(dead) >= agents:
        return f"NO CONTROL (every agent lost: {names}; the vessels drifted with zero thrust)"
    if dead:
        return f"ok, agent{'s' if len(dead) > 1 else ''} {names} lost (zero thrust from then on)"
    return "ok"


def realtime_kept(*, sim_s: float, wall_s: float, late_ratio: float) -> bool:
    """Did a realtime run keep its promise: simulated time >= REALTIME_MIN_FACTOR x wall time (s)
    and at most REALTIME_MAX_MISSED of the plant's steps late (a tick overrun, or a live agent's
    tau not there within the grace)? An agent that was lost (frozen, killed) does not count: its
    vessel's missing control is the fault under study, reported in ``departures``."""
    factor = sim_s / wall_s if wall_s > 0 else float("inf")
    return factor >= REALTIME_MIN_FACTOR and late_ratio <= REALTIME_MAX_MISSED


def _report(run, result: Path, mon: Monitor, children: list[Child], mode: str) -> dict:
    from fleet.run.metrics import compute_metrics

    sc = run.scenario
    with np.load(result) as r:
        t, eta, nu, tau, vhat, etad = (r[k] for k in ("t", "eta", "nu", "tau", "v_hat", "eta_d"))
        diverged = bool(r["diverged"])
        wall = float(r["wall_s"])
        dead = [int(x) for x in r["dead"]]
        plant_dropped = int(r["dropped"])
        departures = r["departures"].tolist() if "departures" in r.files else []
        sim_total = int(r["steps"]) * run.h if "steps" in r.files else None  # with --forever: all, not the ring
        overruns = int(r["overruns"]) if "overruns" in r.files else 0
        late_taus = int(r["late_taus"]) if "late_taus" in r.files else 0
    vh = np.where(np.isfinite(vhat), vhat, nu)  # a dead agent reports no v_hat
    m = compute_metrics(t=t, eta=eta, eta_d=etad, nu=nu, v_hat=vh, tau=tau, delta=sc.delta, adjacency=sc.adjacency,
                        b=sc.b, edges=sc.edges, h=run.h, diverged=diverged, wall_s=wall)
    m["mode"] = mode
    m["processes"] = len(children)
    links = {}
    if mon.last_stats is not None:
        for name, s in mon.last_stats.links.items():
            links[name] = {"sent": s.sent, "delivered": s.delivered, "dropped": s.dropped,
                           "mean_delay_ms": s.delay_mean_ms}
    m["links"] = links
    m["dead_agents"] = dead
    m["departures"] = [{"agent": int(a), "lost_t": float(t0), "rejoined_t": None if np.isnan(t1) else float(t1)}
                       for a, t0, t1 in departures]
    m["link_delays_ms"], m["state_delays_ms"] = _delays(mon)
    netem_dropped = mon.last_stats.dropped_messages if mon.last_stats is not None else 0
    m["dropped_messages"] = int(sum(getattr(tm, "dropped", 0) for tm in mon.telemetry.values())) + plant_dropped + netem_dropped
    if mode == "realtime":
        jit = [tm.period_jitter_ms for tm in mon.telemetry.values() if tm.period_jitter_ms is not None]
        lat = [tm.state_to_tau_ms for tm in mon.telemetry.values() if tm.state_to_tau_ms is not None]
        m["netem_shed"] = int(mon.last_stats.shed_messages) if mon.last_stats is not None else 0
        m["period_jitter_p99_ms"] = float(max(jit)) if jit else None
        m["state_to_tau_p50_ms"] = float(np.median(lat)) if lat else None
        samples = sum(tm.samples for tm in mon.telemetry.values())
        missed = sum(tm.missed for tm in mon.telemetry.values())
        m["missed_deadlines"] = int(missed)
        m["plant_overruns"] = overruns
        m["late_taus"] = late_taus
        m["missed_ratio"] = float(missed / (samples + missed)) if samples + missed else None
        sim_total = m["sim_s"] if sim_total is None else float(sim_total)
        m["realtime_factor"] = float(sim_total / wall) if wall > 0 else None
        steps_total = max(1, int(round(sim_total / run.h)))
        m["late_ratio"] = float(min(1.0, (overruns + late_taus) / steps_total))
        m["realtime_kept"] = realtime_kept(sim_s=sim_total, wall_s=wall, late_ratio=m["late_ratio"])
    return m


def _delays(mon: Monitor) -> tuple[dict, dict]:
    """Measured wall one-way delays from the agents' newest telemetry: per link "j->i" (agent j's
    publication to agent i's receipt, through the netem node) and per "plant->i" (state publication
    to receipt): {"p50": ms, "p99": ms, "n": samples} (the newest 2000 samples of each)."""
    links: dict[str, dict] = {}
    states: dict[str, dict] = {}
    for i, tm in sorted(mon.telemetry.items()):
        for j, (p50, p99, cnt) in sorted(getattr(tm, "link_delays", {}).items()):
            links[f"{j}->{i}"] = {"p50": p50, "p99": p99, "n": cnt}
        sd = getattr(tm, "state_delay", None)
        if sd is not None:
            states[f"plant->{i}"] = {"p50": sd[0], "p99": sd[1], "n": sd[2]}
    return dict(sorted(links.items())), states


if __name__ == "__main__":
    sys.exit(main())
