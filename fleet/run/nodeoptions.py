"""The options a node takes besides its `RunSpec`, typed (`NodeOptions`), and the command line
every node shares (`node_parser`: the run's options as `fleet sim` takes them, the run id, the time
mode, zenoh flags). One-run level: the nodes and `fleet.run.runspec.run_info_of` read them."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from fleet.run.runspec import add_run_options
from fleet.transport.options import pace_value, positive_seconds, rate_hz, run_id
from fleet.transport.session import add_zenoh_args


@dataclass(frozen=True, kw_only=True)
class NodeOptions:
    """What a node takes besides its `RunSpec`: the options of :func:`node_parser`, typed
    (:meth:`from_args` reads them off a parsed command line; a script builds one directly)."""

    run: str = "default"
    """run id: every key lives under fleet/<run>/"""
    time_mode: str = "lockstep"
    """"lockstep" (deterministic, sim time) or "realtime" (wall clock)"""
    forever: bool = False
    """run until stopped (the plant ignores t_end and keeps a ring buffer)"""
    pace: float = 0.0
    """lockstep: at most this many times real time (0: as fast as possible; the result is the same)"""
    telemetry_hz: float = 20.0
    """telemetry rate, Hz (sim Hz in lockstep, wall Hz in realtime)"""
    start_timeout: float = 120.0
    """s to wait for the other nodes"""
    netem: str | None = None
    """the --netem link spec text (None: the scenario's [netem] table)"""
    stale: str | None = None
    """the --stale policy given (None: the scenario's)"""
    faults: tuple[str, ...] = ()
    """the --fault entries given"""
    ident: int = 0
    """an agent's vessel id, 1-based (0: not an agent)"""
    result: str | None = None
    """the plant's --result FILE.npz (None: none written)"""
    hub: bool = False
    """an agent's --hub: the run's plant and netem node are one process (`fleet hub`), whose netem
    node takes the agents' poses from the plant in process (no pose subscriber to wait for; in
    lockstep each bundle carries the agent's state)"""

    def __post_init__(self) -> None:
        if self.time_mode not in ("lockstep", "realtime"):
            raise ValueError(f"time_mode: 'lockstep' or 'realtime', got {self.time_mode!r}")
        if not self.start_timeout > 0:
            raise ValueError(f"start_timeout: must be > 0 s, got {self.start_timeout!r}")
        if not self.telemetry_hz > 0:
            raise ValueError(f"telemetry_hz: must be > 0 Hz, got {self.telemetry_hz!r}")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> NodeOptions:
        """The options of a command line parsed by :func:`node_parser` (a node's own extra options,
        ``--id`` and ``--result``, when it has them)."""
        return cls(run=args.run, time_mode=args.time_mode, forever=bool(args.forever), pace=float(args.pace or 0.0),
                   telemetry_hz=float(args.telemetry_hz), start_timeout=float(args.start_timeout),
                   netem=getattr(args, "netem", None), stale=getattr(args, "stale", None),
                   faults=tuple(getattr(args, "fault", None) or ()), ident=int(getattr(args, "id", 0) or 0),
                   result=getattr(args, "result", None), hub=bool(getattr(args, "hub", False)))


def node_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """The options every node takes: the run's options (as `fleet sim`), the run id, the mode, zenoh flags."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    add_run_options(p)
    p.add_argument("--run", type=run_id, default=NodeOptions.run, help="run id: every key lives under fleet/<run>/")
    p.add_argument("--time-mode", default=NodeOptions.time_mode, choices=("lockstep", "realtime"), dest="time_mode",
                   help="lockstep (deterministic, sim time) or realtime (wall clock)")
    p.add_argument("--forever", action="store_true", help="run until stopped (ignore t_end; the plant keeps a ring buffer)")
    p.add_argument("--pace", type=pace_value, default=NodeOptions.pace, metavar="X",
                   help="lockstep: at most X times real time (0 = as fast as possible; the result is the same)")
    p.add_argument("--telemetry-hz", type=rate_hz, default=NodeOptions.telemetry_hz, help="telemetry rate (sim Hz in lockstep, wall Hz in realtime)")
    p.add_argument("--start-timeout", type=positive_seconds, default=NodeOptions.start_timeout, help="s to wait for the other nodes")
    add_zenoh_args(p)
    return p
