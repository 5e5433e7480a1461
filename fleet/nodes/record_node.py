"""The recorder node (`fleet record FILE.mcap --connect ENDPOINT --run ID`): records a running fleet.

A passive subscriber to ``fleet/<run>/**`` and the run's liveliness tokens: it is in no barrier, so
the fleet never waits for it, and its death (SIGTERM, SIGKILL) changes nothing for the fleet. Every
message is decoded with fleet.transport.wire (strictly; a malformed one is counted, never written) and written
by fleet.run.recording: the plant's states and the agents' inputs as /vessel/<i>/truth and
/vessel/<i>/control, the agents' telemetry as /vessel/<i>/signals, link statistics as /links, the
scene (FrameTransform, SceneEntity) once every vessel's state of a step is in, and every other message
as received under /raw/... .

The run (the scenario's text and the resolved options, kept in the file for `fleet report`): from
``--scenario FILE`` and the options given, else from the fleet's plant (``keys.run_info``, a
`wire.RunInfo`), asked once the subscribers are declared (what arrives meanwhile waits in the inbox);
``--wait S`` also waits for a router that is not up yet, so a recorder started before the fleet
records it from its first step.

SIGTERM or SIGINT: the node takes what is still on its way (until the stream is quiet for
STOP_QUIET_S, at most STOP_DRAIN_S), writes it and finalises the file (exit 0). After
SIGKILL the file is readable (`fleet report --partial`) up to its last complete chunk: a chunk is
closed every FLUSH_S (1 s) of wall time or CHUNK_BYTES of records, whichever comes first.

Counts (metadata ``fleet.counts``): per key of the every-step kinds (state, tau, tx, rx) the steps
received against the steps published, from the messages' own step numbers (a fleet publishes each
of them once per control step from step 0: published = last step + 1, missing = published - the
distinct steps received, gaps = the missing ones after the first step received, i.e. not counting a
late start). In realtime netem delivers bundles as poses arrive and an agent that misses a deadline
skips a step, so there rx and tau gaps are not losses. Per other key the messages received;
malformed messages dropped per reason.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import queue
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from fleet.transport import keys, wire
from fleet.run.recording import FLUSH_S, VISUAL_HZ, RecordingError, RecordingWriter, options_of, run_meta

#: the run options (with a value) the recorder takes from a launcher's node options
RUN_VALUE_OPTIONS = ("--run", "--controller", "--case", "--reference", "--t-end", "--control-rate", "--seed",
                     "--netem", "--stale", "--time-mode", "--input-delay", "--fault")
#: wire leaves published once per control step by each vessel (counted by step number)
PER_STEP_LEAVES = ("state", "tau", "tx", "rx")
#: an agent's ``keys.report``: a copy of its telemetry, at 2 Hz, for the launcher (not recorded)
REPORT_SUFFIX = "/report"
#: the loop's wake-up period, s: it drains what arrived meanwhile
BATCH_S = 0.05
#: messages between two sched_yield()s (~0.3 ms of work): the scheduler lets a running task finish
#: its slice (ms) before a woken one of equal rank, so the recorder hands the CPU back often
YIELD_EVERY = 8
#: a backlog past this many messages (~10 MB) gives the recorder its fair share of the CPU until it
#: is below a tenth of it; below, it runs behind the fleet (`fleet.transport.nodeutil.BackgroundPriority`)
LATE_PENDING = 20_000
#: ... or a state written this long (wall s) after the plant published it: a backlog outside this
#: process too (the socket, the router's queue: a router drops what a slow subscriber's link cannot
#: take). The plant's and the recorder's clocks are compared: on two hosts, their offset counts.
LATE_S = 0.25
#: at a stop, messages are still taken until none came for STOP_QUIET_S, for at most STOP_DRAIN_S
#: (wall s): a recorder behind the fleet has some in flight when the fleet ends
STOP_QUIET_S = 0.3
STOP_DRAIN_S = 3.0


def _rss() -> int:
    """This process's resident set size, bytes."""
    import psutil

    return int(psutil.Process().memory_info().rss)


class StepCount:
    """The steps received on one key: a bit per step (1 MiB covers 8 M steps), so duplicates and
    gaps are told apart from the messages' own step numbers."""

    __slots__ = ("received", "distinct", "first", "last", "_bits")

    def __init__(self) -> None:
        self.received = 0
        self.distinct = 0
        self.first = -1
        self.last = -1
        self._bits = bytearray()

    def add(self, step: int) -> None:
        self.received += 1
        byte, bit = divmod(step, 8)
        if byte >= len(self._bits):
            self._bits.extend(bytes(max(byte + 1 - len(self._bits), len(self._bits))))
        if not self._bits[byte] >> bit & 1:
            self._bits[byte] |= 1 << bit
            self.distinct += 1
        if self.first < 0 or step < self.first:
            self.first = step
        self.last = max(self.last, step)

    def as_dict(self) -> dict:
        published = self.last + 1  # from step 0 to the newest step seen
        return {"received": self.received, "distinct_steps": self.distinct, "first_step": self.first,
                "last_step": self.last, "published": published, "missing": published - self.distinct,
                "gaps": (self.last - self.first + 1) - self.distinct if self.distinct else 0}


class Recorder:
    """The node's loop state: a writer, the counters and the step assembly for the scene."""

    def __init__(self, writer: RecordingWriter, *, run_id: str, n: int, run=None) -> None:
        self.w = writer
        self.rid = run_id
        self.prefix = keys.run_prefix(run=run_id) + "/"
        self.n = n
        self.run = run
        self.dec = wire.AnyDecoder()
        self.per_step: dict[str, StepCount] = {}
        self.other: dict[str, int] = {}
        self.dropped: dict[str, int] = {}
        self.t = 0.0
        self.first_wall: float | None = None
        self.last_wall: float | None = None
        self.first_step = self.last_step = -1
        self.rss_first: int | None = None
        """RSS (bytes) when the first state arrived: against the end, the recorder's memory growth"""
        self.lag = 0.0
        """the largest wall-clock lag (s) of a state since the last :meth:`late`: written - published"""
        self.late_spells = 0
        """how many times the backlog passed LATE_PENDING (the recorder then took its fair share)"""
        self._pending: dict[int, np.ndarray] = {}
        self._pending_n: dict[int, int] = {}
        self._traj = None
        self._reference_all = None
        if run is not None:  # imported (and its compiled code loaded) before the run, not at its first step
            from fleet.run.closedloop import reference_all
            from fleet.foundation.reference import pack

            self._traj = pack(run.scenario.trajectory)
            self._reference_all = reference_all
            reference_all(self._traj, run.offsets, 0.0)

    def on_message(self, key: str, payload: bytes) -> None:
        if key.endswith(REPORT_SUFFIX):
            return  # the launcher's copy of a telemetry message the recorder has on the telemetry key
        before = self.dec.dropped
        msg = self.dec.decode(payload)
        if msg is None:
            if self.dec.dropped > before:
                self.dropped[key] = self.dropped.get(key, 0) + 1
            return
        tail = key[len(self.prefix):] if key.startswith(self.prefix) else key
        t = getattr(msg, "t", None)
        if t is not None:
            self.t = max(self.t, float(t))
        leaf = tail.rsplit("/", 1)[-1] if tail.startswith("vessel/") else ""
        if leaf in PER_STEP_LEAVES:
            self.per_step.setdefault(tail, StepCount()).add(msg.step)
        else:
            self.other[tail] = self.other.get(tail, 0) + 1
        now = time.time()
        if isinstance(msg, wire.VesselState):
            self._state(msg)
        elif isinstance(msg, wire.Control):
            self.w.control(vessel=msg.vessel, step=msg.step, t=msg.t, wall=now, tau=list(msg.tau),
                           v_hat=None if msg.v_hat is None else list(msg.v_hat))
        elif isinstance(msg, wire.Telemetry):
            self.w.signals(vessel=msg.vessel, step=msg.step, t=msg.t, wall=now, e=list(msg.e), tau=list(msg.tau))
            self.w.raw(topic="/raw/" + tail, msg=msg, t=msg.t)
        elif isinstance(msg, wire.LinkStatsMsg):
            stats = {name: {"sent": s.sent, "delivered": s.delivered, "dropped": s.dropped,
                            "delay_mean_ms": s.delay_mean_ms, "delay_p50_ms": s.delay_p50_ms,
                            "delay_p99_ms": s.delay_p99_ms} for name, s in msg.links.items()}
            self.w.links(step=msg.step, t=msg.t, wall=now, stats=stats)
            self.w.raw(topic="/raw/" + tail, msg=msg, t=msg.t)
        else:
            self.w.raw(topic="/raw/" + tail, msg=msg, t=self.t if t is None else float(t))

    def _state(self, msg: wire.VesselState) -> None:
        now = time.time()
        self.w.truth(vessel=msg.vessel, step=msg.step, t=msg.t, wall=msg.wall, eta=list(msg.eta), nu=list(msg.nu),
                     eta_meas=list(msg.eta_meas), nu_meas=list(msg.nu_meas), written=now)
        self.lag = max(self.lag, now - msg.wall)
        if self.first_wall is None:
            self.rss_first = _rss()
        if self.first_wall is None or msg.step < self.first_step:
            self.first_wall, self.first_step = msg.wall, msg.step
        if msg.step >= self.last_step:
            self.last_wall, self.last_step = msg.wall, msg.step
        if self.run is None or not 1 <= msg.vessel <= self.n:
            return  # without the scenario the fleet's size is unknown: no scene (the states are recorded)
        k = msg.step
        rows = self._pending.get(k)
        if rows is None:
            if len(self._pending) > 64:  # a step whose other states never come (a vessel gone): forget
                for old in sorted(self._pending)[:32]:
                    self._pending.pop(old)
                    self._pending_n.pop(old)
            rows = self._pending[k] = np.zeros((self.n, 6))
            self._pending_n[k] = 0
        rows[msg.vessel - 1] = msg.eta
        self._pending_n[k] += 1
        if self._pending_n[k] == self.n:
            self._pending.pop(k)
            self._pending_n.pop(k)
            if self.w.visual_due(msg.t):
                eta_d = None
                if self._reference_all is not None:
                    eta_d = self._reference_all(self._traj, self.run.offsets, float(msg.t))[:, 0]
                self.w.scene(t=msg.t, eta=rows, eta_d=eta_d)

    def late(self, pending: int, *, fair: bool) -> bool:
        """Is the recorder behind, with ``pending`` messages waiting and :attr:`lag` (s, since the
        last call)? Past LATE_PENDING or LATE_S it is, and stays so (``fair``: it has its fair share
        now) until both are below a tenth of their bounds. The lag also sees a backlog outside this
        process (its socket, the router's queue, where the router drops what does not fit)."""
        lag, self.lag = self.lag, 0.0
        if pending > LATE_PENDING or lag > LATE_S:
            self.late_spells += 0 if fair else 1
            return True
        return fair and (pending > LATE_PENDING // 10 or lag > LATE_S / 10)

    def on_liveliness(self, key: str, alive: bool) -> None:
        try:
            _, role, ident = keys.parse_liveliness(key)
        except ValueError:
            return
        self.w.liveliness(key=key, role=role, ident=ident, alive=alive, t=self.t, wall=time.time())

    def counts(self) -> dict:
        return {"per_step": {k: c.as_dict() for k, c in sorted(self.per_step.items())},
                "received": dict(sorted(self.other.items())),
                "dropped": dict(sorted(self.dropped.items())),
                "dropped_reasons": dict(self.dec.reasons)}

    def wall_s(self) -> float:
        """The run's wall time estimated from the plant's publication stamps of its first and last
        state, extended by one step (the plant measures its loop; this is within a step of it)."""
        if self.first_wall is None or self.last_step <= self.first_step:
            return 0.0
        k = self.last_step - self.first_step
        return float((self.last_wall - self.first_wall) * (k + 1) / k)


def _result(rec: Recorder, plant_result: str | None) -> dict:
    """The ``fleet.result`` metadata: the plant's own figures when its result file is there."""
    if plant_result and Path(plant_result).is_file():
        try:
            with np.load(plant_result) as r:
                return {"wall_s": float(r["wall_s"]), "diverged": bool(r["diverged"]),
                        "dead_agents": [int(x) for x in r["dead"]], "wall_s_source": "plant"}
        except (OSError, KeyError, ValueError) as exc:
            print(f"fleet record: {plant_result}: unreadable ({exc}); wall_s is the recorder's estimate",
                  file=sys.stderr)
    return {"wall_s": rec.wall_s(), "wall_s_source": "recorder (plant publication stamps)"}


def port_or_zero(text: str) -> int:
    """A TCP port 1..65535, or 0 (a free one)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0..65535, got {v}")
    return v


def parser() -> argparse.ArgumentParser:
    from fleet.transport.options import nonneg_int, positive_seconds, rate_hz, run_id, seed_value
    from fleet.transport.session import add_zenoh_args

    p = argparse.ArgumentParser(prog="fleet record", description="Record a running fleet to an MCAP file.")
    p.add_argument("file", metavar="FILE.mcap", nargs="?", default=None,
                   help="the recording to write (replaced if it exists); may be left out with --foxglove (live only)")
    p.add_argument("--run", type=run_id, default="default", help="run id: record fleet/<run>/**")
    p.add_argument("--scenario", default=None, metavar="FILE",
                   help="the fleet's scenario, kept in the file so that fleet report can compute metrics (default: "
                        "the scenario and the run options as the fleet's plant describes them, fleet/<run>/info; "
                        "the options below are then the fleet's own)")
    p.add_argument("--wait", type=positive_seconds, default=None, metavar="S",
                   help="wait up to S s for the fleet's router and its plant (a recorder started before the fleet, "
                        "so that it records from the first step; default: the router must be up, and the plant "
                        "is asked for the run for 3 s)")
    p.add_argument("--controller", default="blc", choices=("blc", "lc", "lsmc"))
    p.add_argument("--case", default="nominal", choices=("nominal", "disturbance", "noise"))
    p.add_argument("--reference", default=None, choices=("shared", "slots"))
    p.add_argument("--t-end", type=positive_seconds, default=None)
    p.add_argument("--control-rate", type=rate_hz, default=None)
    p.add_argument("--seed", type=seed_value, default=None)
    p.add_argument("--netem", default=None, metavar="SPEC")
    p.add_argument("--stale", default=None, choices=("hold", "predict", "drop"), help="kept in the options")
    p.add_argument("--input-delay", type=nonneg_int, default=None, metavar="SAMPLES")
    p.add_argument("--fault", action="append", default=None, metavar="'AT TARGET WORDS'")
    p.add_argument("--time-mode", default="lockstep", choices=("lockstep", "realtime"), dest="time_mode")
    p.add_argument("--visual-hz", type=rate_hz, default=VISUAL_HZ, help="sim Hz of the Foxglove scene channels")
    p.add_argument("--flush-s", type=positive_seconds, default=FLUSH_S,
                   help="close a chunk at least this often (wall s): what a SIGKILL can lose at most")
    p.add_argument("--plant-result", default=None, metavar="FILE.npz",
                   help="the plant's --result file (fleet run passes it): when it exists at the end, the "
                        "plant's own wall_s and diverged go into the recording (else the recorder's estimate)")
    p.add_argument("--foxglove", type=port_or_zero, nargs="?", const=8765, default=None, metavar="PORT",
                   help="also serve the channels live to Foxglove at ws://127.0.0.1:PORT (default 8765; loopback only)")
    p.add_argument("--nice", type=int, default=0, choices=range(20), metavar="0..19",
                   help="the recorder's scheduling group's nice while it keeps up (Linux autogroup; default 0: a "
                        "fair share; 19: it runs on CPU the fleet leaves, which halves its effect on realtime "
                        "jitter but, on a saturated machine, can starve its receiving so that the router drops "
                        f"messages to it: the file's counts say so). Behind (a backlog of {LATE_PENDING} messages "
                        f"or a state {LATE_S:g} s late) it takes its fair share until it has caught up")
    p.add_argument("--ident", default="0", help="this recorder's liveliness ident (logger/<ident>)")
    add_zenoh_args(p)
    return p


def _open_waiting(stack: contextlib.ExitStack, args: argparse.Namespace, *, stop) -> Any:
    """The zenoh session (entered on ``stack``), or None with the reason printed. With ``--wait S`` a
    router that is not up yet is tried again every 0.1 s for up to S s (a recorder started before the
    fleet); without, the first failure is the answer."""
    import zenoh

    from fleet.transport.session import config_from_args, open_session

    deadline = time.monotonic() + (args.wait or 0.0)
    note = bool(args.wait)
    while True:
        try:
            return stack.enter_context(open_session(config_from_args(args)))
        except zenoh.ZError as exc:
            if stop or time.monotonic() >= deadline:
                waited = f" within {args.wait:g} s" if args.wait else ""
                print(f"fleet record: cannot reach the fleet's router{waited}: {exc}".split(" at /")[0], file=sys.stderr)
                return None
            if note:
                print(f"fleet record: waiting up to {args.wait:g} s for the router ({' '.join(args.connect or [])})",
                      file=sys.stderr, flush=True)
                note = False
            stop.wait(0.1)


def ask_fleet(session: Any, *, run_id: str, timeout: float, stop: Any = None) -> tuple[Any, str, dict, str] | None:
    """What the fleet's plant says the run is (`fleet.transport.nodeutil.fetch_run_info`): (RunSpec, scenario
    text, the options as `fleet.run.recording.options_of` gives them, the scenario's name on the plant's
    host), or None with the reason printed (no plant answered within ``timeout`` s, or its description
    is unusable): then the file holds the messages but no scenario, and `fleet report` refuses it."""
    from fleet.transport.nodeutil import fetch_run_info
    from fleet.run.runspec import run_spec_from_info
    from fleet.run.scenario import ScenarioError

    info = fetch_run_info(session, run=run_id, timeout=timeout, stop=stop)
    if info is None:
        if not stop:
            print(f"fleet record: no plant of run {run_id} answered on {keys.run_info(run=run_id)} within "
                  f"{timeout:g} s: recording without the run's scenario (fleet report needs it: pass --scenario "
                  "FILE, or start the recorder before the fleet with --wait S)", file=sys.stderr, flush=True)
        return None
    try:
        run = run_spec_from_info(info)
    except (ScenarioError, ValueError) as exc:
        print(f"fleet record: the fleet's run description is unusable ({exc}): recording without it",
              file=sys.stderr, flush=True)
        return None
    opts = options_of(run, netem=info.netem, mode=info.mode)
    opts["stale"] = info.stale
    if info.faults:
        opts["fault"] = list(info.faults)
    print(f"fleet record: run {run_id}: {info.scenario_source or 'its scenario'} ({run.n} vessels, {run.controller}, "
          f"{run.case}, {info.mode}), as its plant describes it", file=sys.stderr, flush=True)
    return run, info.scenario_text, opts, info.scenario_source


def run_of(args: argparse.Namespace, *, text: str):
    """The run of ``--scenario`` (its TOML ``text``) with the recorder's run options, resolved as the
    fleet's nodes resolve theirs (`fleet.run.runspec.run_spec_from_args`: --stale, --input-delay and
    --fault included); ScenarioError naming the field."""
    from fleet.run.runspec import run_spec_from_args
    from fleet.run.scenario import parse_scenario

    return run_spec_from_args(argparse.Namespace(
        scenario=parse_scenario(text, source=str(args.scenario)), controller=args.controller, case=args.case,
        reference=args.reference, t_end=args.t_end, control_rate=args.control_rate, seed=args.seed,
        stale=args.stale, input_delay=args.input_delay, fault=args.fault))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = parser()
    args = ap.parse_args(argv)
    if args.file is None and args.foxglove is None:
        ap.error("give FILE.mcap, --foxglove PORT, or both")
    from fleet.transport.nodeutil import RUN_INFO_TIMEOUT_S, BackgroundPriority, StopFlag, dump_stacks_on_signal
    from fleet.run.scenario import ScenarioError, read_scenario_text

    stop = StopFlag()
    dump_stacks_on_signal()  # the launcher asks for the stacks of a node that does not stop
    run = None
    text = None
    try:
        if args.scenario:
            text = read_scenario_text(args.scenario)
            run = run_of(args, text=text)
        keys.liveliness(run=args.run, role="logger", ident=args.ident)
    except (ScenarioError, ValueError) as exc:
        print(f"fleet record: {exc}", file=sys.stderr)
        return 2
    opts = options_of(run, netem=args.netem, mode=args.time_mode) if run is not None else {"mode": args.time_mode}
    opts["stale"] = args.stale
    scenario_path = args.scenario

    def open_writer() -> RecordingWriter | None:
        meta = run_meta(source="record", scenario_path=scenario_path, scenario_text=text, options=opts,
                        argv=["fleet", "record", *argv], run_id=args.run)
        try:
            return RecordingWriter(None if args.file is None else Path(args.file), n=run.n if run is not None else 64,
                                   run_meta=meta, visual_hz=args.visual_hz, live_port=args.foxglove)
        except RecordingError as exc:
            print(f"fleet record: {exc}", file=sys.stderr)
            return None

    writer = open_writer() if run is not None else None  # given the run: the file is checked before anything
    if run is not None and writer is None:
        return 1
    inbox = wire.FifoInbox()
    alive: queue.SimpleQueue[tuple[str, bool]] = queue.SimpleQueue()

    def on_token(sample) -> None:
        import zenoh

        alive.put((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    with contextlib.ExitStack() as stack:
        if writer is not None:
            stack.callback(writer.close)  # (a no-op after the close below)
        s = _open_waiting(stack, args, stop=stop)
        if s is None:
            return 0 if stop else 1
        sub = s.declare_subscriber(keys.run_all(run=args.run), inbox)
        lsub = s.liveliness().declare_subscriber(keys.all_liveliness(run=args.run), on_token, history=True)
        s.liveliness().declare_token(keys.liveliness(run=args.run, role="logger", ident=args.ident))
        if run is None:  # no --scenario: the fleet's plant tells what the run is (meanwhile the inbox fills)
            asked = ask_fleet(s, run_id=args.run, timeout=args.wait or RUN_INFO_TIMEOUT_S, stop=stop)
            if asked is not None:
                run, text, opts, scenario_path = asked
            writer = open_writer()
            if writer is None:
                return 1
        rec = Recorder(writer, run_id=args.run, n=run.n if run is not None else 64, run=run)
        prio = BackgroundPriority(nice=args.nice)
        try:
            live = f"; live in Foxglove at ws://127.0.0.1:{writer.live_port}" if writer.live_port else ""
            print(f"fleet record: recording run {args.run} to {args.file}{live}", file=sys.stderr, flush=True)
            next_flush = time.monotonic() + args.flush_s
            while not stop:
                stop.wait(BATCH_S)  # wake in batches, not once per message: fewer switches beside the fleet
                for j, (k, p) in enumerate(inbox.drain()):
                    rec.on_message(k, p)
                    if j % YIELD_EVERY == YIELD_EVERY - 1:
                        os.sched_yield()  # a fleet node woken on this CPU runs now, not at the end of our slice
                    if j % 256 == 255:
                        prio.behind(late=rec.late(inbox.pending(), fair=prio.current == 0))
                        if time.monotonic() >= next_flush:  # a backlog: keep the bound
                            writer.flush()
                            next_flush = time.monotonic() + args.flush_s
                prio.behind(late=rec.late(inbox.pending(), fair=prio.current == 0))
                while True:
                    try:
                        rec.on_liveliness(*alive.get_nowait())
                    except queue.Empty:
                        break
                if time.monotonic() >= next_flush:
                    writer.flush()
                    next_flush = time.monotonic() + args.flush_s
            # stopped: what is still on its way (its socket, the router's queue) comes in first, with a
            # fair share of the CPU (a fleet that has ended sends nothing new: the stream goes quiet)
            end, last = time.monotonic() + STOP_DRAIN_S, time.monotonic()
            while time.monotonic() < end:
                prio.behind(late=True)
                batch = inbox.drain()
                for k, p in batch:
                    rec.on_message(k, p)
                if batch:
                    last = time.monotonic()
                elif time.monotonic() - last >= STOP_QUIET_S:
                    break
                else:
                    time.sleep(0.02)
            lsub.undeclare()
            sub.undeclare()
            for k, p in inbox.drain():  # what arrived before the subscriber went
                rec.on_message(k, p)
        finally:
            counts = rec.counts()
            s.close()  # the session first (as before: the file is finalised after it); idempotent
            writer.close(result=_result(rec, args.plant_result), counts=counts)
    import resource

    lost = sum(c["missing"] for c in counts["per_step"].values())
    ru = resource.getrusage(resource.RUSAGE_SELF)
    size = Path(args.file).stat().st_size if args.file and Path(args.file).exists() else 0
    print(f"fleet record: {args.file} written ({size} bytes, {sum(writer.counts.values())} messages); per-step "
          f"messages missing: {lost}; malformed dropped: {sum(counts['dropped'].values())}; "
          f"cpu {ru.ru_utime + ru.ru_stime:.3f} s, max rss {ru.ru_maxrss} KiB, rss at the first state "
          f"{(rec.rss_first or 0) // 1024} KiB, at the end {_rss() // 1024} KiB; priority: {prio.how} nice "
          f"{prio.nice}, fell behind {rec.late_spells} times", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())


# ------------------------------------------------------------------------------ for the launcher


def recorder_argv(*, py: list[str], file: str, node_args: list[str], endpoint: str,
                  plant_result: str | None = None, nice: int = 0) -> list[str]:
    """The recorder's command line in a `fleet run`: ``node_args`` are the options every node gets
    (the scenario first), ``endpoint`` the router's, ``plant_result`` the plant's --result file,
    ``nice`` its scheduling group's nice (``fleet record --nice``: 0..19)."""
    extra = ["--plant-result", str(plant_result)] if plant_result else []
    if nice:
        extra += ["--nice", str(int(nice))]
    picked: list[str] = []
    rest = list(node_args[1:])
    while rest:  # only the options this node knows: a launcher may give its nodes more
        tok = rest.pop(0)
        if tok in RUN_VALUE_OPTIONS and rest:
            picked += [tok, rest.pop(0)]
    return py + ["record", str(Path(file).resolve()), "--scenario", node_args[0], *picked,
                 "--connect", endpoint, *extra]


def wait_recorder(live, proc, *, timeout: float) -> bool:
    """Wait until the recorder's liveliness token is up (it declares it after its subscribers, so
    every node started afterwards is recorded from its first message); False if it exited or timed out."""
    live.wait_for(lambda s: ("logger", "0") in s or proc.poll() is not None, timeout=timeout)
    return ("logger", "0") in live.snapshot() and proc.poll() is None


def stop_recorder(proc, *, timeout: float = 120.0) -> int | None:
    """SIGTERM the recorder and wait for it to write its backlog and finalise the file (its exit
    code; None if it did not finish within ``timeout`` s: then the caller's clean-up kills it and the
    file is readable to its last complete chunk)."""
    import signal
    import subprocess

    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        return None


def start_live_recorder(*, port: int, endpoint: str, run_id: str, scenario: str, node_args: list[str]):
    """A `fleet record` node serving the fleet live to Foxglove (ws://127.0.0.1:PORT, no file), as a
    child that dies with its parent (`fleet demo --foxglove`); stop it with :func:`stop_recorder`."""
    import subprocess

    from fleet.transport.nodeutil import die_with_parent

    argv = [sys.executable, "-m", "fleet", "record", "--foxglove", str(port), "--connect", endpoint, "--run",
            run_id, "--scenario", scenario, "--ident", "foxglove", *node_args]
    return subprocess.Popen(argv, stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=die_with_parent())
