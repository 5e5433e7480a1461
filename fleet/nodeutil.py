"""What every node shares: its command line, stop signals, and the live set of nodes (liveliness).

Nodes are thin adapters: they parse options into the same `RunSpec` the engine uses, hand zenoh
samples to their own loop (never compute in callbacks), and call the core's pure step functions.
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
import time
from collections.abc import Callable

import zenoh

from fleet import keys
from fleet.session import add_zenoh_args


PR_SET_PDEATHSIG = 1


def die_with_parent(sig: int = signal.SIGTERM):
    """A ``preexec_fn`` for ``subprocess.Popen``: the child gets ``sig`` when the process that
    started it dies, also by SIGKILL (Linux ``prctl(PR_SET_PDEATHSIG)``; kept across exec of a
    non-setuid program, e.g. ``ip netns exec``). A launcher that is killed so cannot leak its nodes.
    A parent that died before the call is caught by comparing the parent pid. Elsewhere: a no-op."""
    parent = os.getpid()

    def preexec() -> None:
        try:
            import ctypes

            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        except (OSError, AttributeError):  # not Linux/glibc
            return
        if os.getppid() != parent:
            os.kill(os.getpid(), sig)

    return preexec


def node_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """The options every node takes: the run's options (as `fleet sim`), the run id, the mode, zenoh flags."""
    from fleet.cli import add_run_options
    from fleet.options import pace_value, positive_seconds, rate_hz, run_id

    p = argparse.ArgumentParser(prog=prog, description=description)
    add_run_options(p)
    p.add_argument("--run", type=run_id, default="default", help="run id: every key lives under fleet/<run>/")
    p.add_argument("--time-mode", default="lockstep", choices=("lockstep", "realtime"), dest="time_mode",
                   help="lockstep (deterministic, sim time) or realtime (wall clock)")
    p.add_argument("--forever", action="store_true", help="run until stopped (ignore t_end; the plant keeps a ring buffer)")
    p.add_argument("--pace", type=pace_value, default=0.0, metavar="X",
                   help="lockstep: at most X times real time (0 = as fast as possible; the result is the same)")
    p.add_argument("--telemetry-hz", type=rate_hz, default=20.0, help="telemetry rate (sim Hz in lockstep, wall Hz in realtime)")
    p.add_argument("--start-timeout", type=positive_seconds, default=120.0, help="s to wait for the other nodes")
    add_zenoh_args(p)
    return p


class StopFlag:
    """Set by SIGTERM or SIGINT (children started from a non-interactive shell ignore SIGINT, so
    launchers stop nodes with SIGTERM)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:  # noqa: ARG002
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float) -> bool:
        return self.event.wait(timeout)


class LiveSet:
    """The run's live nodes from liveliness tokens: {(role, ident)}; thread-safe.

    A killed process's token disappears within milliseconds (socket closed); a frozen one after its
    own lease (500 ms by default in fleet.session).
    """

    def __init__(self, session, *, run: str) -> None:
        self._lock = threading.Condition()
        self._live: set[tuple[str, str]] = set()
        self.departed: list[tuple[str, str, float]] = []
        self._sub = session.liveliness().declare_subscriber(
            keys.all_liveliness(run=run), self._on_sample, history=True
        )

    def _on_sample(self, sample) -> None:
        try:
            _, role, ident = keys.parse_liveliness(str(sample.key_expr))
        except Exception:  # noqa: BLE001 - a foreign token is ignored
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add((role, ident))
            else:
                if (role, ident) in self._live:
                    self._live.discard((role, ident))
                    self.departed.append((role, ident, time.monotonic()))
            self._lock.notify_all()

    def snapshot(self) -> set[tuple[str, str]]:
        with self._lock:
            return set(self._live)

    def agents(self) -> set[int]:
        """Live agent ids (1-based)."""
        return {int(i) for r, i in self.snapshot() if r == "agent" and i.isdigit()}

    def has(self, role: str, ident: str | int = "0") -> bool:
        with self._lock:
            return (role, str(ident)) in self._live

    def wait_for(self, predicate: Callable[[set[tuple[str, str]]], bool], *, timeout: float,
                 stop: StopFlag | None = None) -> bool:
        """Wait until predicate(live set) holds; False on timeout or stop."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while not predicate(self._live):
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop):
                    return False
                self._lock.wait(min(left, 0.05))
            return True


def wait_matching(publishers, *, timeout: float, stop: StopFlag | None = None) -> bool:
    """Wait until every publisher has at least one matching subscriber (samples published before a
    subscriber exists are lost)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(p.matching_status.matching for p in publishers):
            return True
        if stop is not None and stop:
            return False
        time.sleep(0.005)
    return False
