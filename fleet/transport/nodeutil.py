"""What every node shares on the transport: stop signals, the live set of nodes (liveliness), the
launcher watch, background priority, lose-once fault hooks and the run's description from its plant.

Nodes are thin adapters: they parse options into the same `RunSpec` the engine uses
(`fleet.run.nodeoptions`: their command line and typed options), hand zenoh samples to their own loop
(never compute in callbacks), and call the core's pure step functions.
"""

from __future__ import annotations

import errno
import os
import signal
import threading
import time
from collections.abc import Callable

import zenoh

from fleet.transport import keys, wire


#: fault hook: ``FLEET_LOSE_ONCE="plant:state2@5,agent3:pose@40,netem:bundle1@80,agent4:tau@120"``
#: makes the named node leave out ONE lockstep message each, as if lost on the wire (a session its
#: router dropped loses what was sent meanwhile): plant ``stateV`` (vessel V's state), agent ``pose``
#: and ``tau``, netem ``bundleV`` (the bundle to vessel V), each at the step after ``@``. The nodes'
#: repeat protocol (plant.node.RESEND_S) must recover it with the run unchanged.
LOSE_ONCE_ENV = "FLEET_LOSE_ONCE"
PR_SET_PDEATHSIG = 1
LAUNCHER_ENV = "FLEET_LAUNCHER_PID"  # set by a launcher for its nodes: their parent's pid
PARENT_POLL_S = 0.5  # how often a node started by a launcher checks that its launcher still lives


class LoseOnce:
    """The messages one node is to leave out once (LOSE_ONCE_ENV), as (what, step) pairs. A node's hot
    path tests ``pending`` before it builds a message's name (``if lose.pending and
    lose.take(f"state{v}", k)``): a string per message and step otherwise."""

    __slots__ = ("pending",)

    def __init__(self, pending: set[tuple[str, int]]) -> None:
        self.pending = set(pending)

    def take(self, what: str, step: int) -> bool:
        """True if message ``what`` of step ``step`` is to be left out (then it is forgotten: once)."""
        if not self.pending or (what, step) not in self.pending:
            return False
        self.pending.discard((what, step))
        return True


def lose_once_from_env(*, role: str, ident: int = 0, environ: dict[str, str] | None = None) -> LoseOnce:
    """The messages this node is to leave out once (``FLEET_LOSE_ONCE``, see LOSE_ONCE_ENV): the
    (what, step) pairs for ``role`` (``plant``, ``netem`` or ``agent``) and ``ident`` (the agent's id,
    1-based). A malformed entry raises ValueError naming it (a fault asked for and not made is no test)."""
    text = (os.environ if environ is None else environ).get(LOSE_ONCE_ENV, "")
    out: set[tuple[str, int]] = set()
    for entry in filter(None, (e.strip() for e in text.split(","))):
        node, sep, rest = entry.partition(":")
        what, at, step = rest.partition("@")
        if not sep or not at or not what or not step.isdigit():
            raise ValueError(f"{LOSE_ONCE_ENV}: {entry!r} is not NODE:WHAT@STEP (e.g. agent2:tau@5)")
        if node == (role if role != "agent" else f"agent{ident}"):
            out.add((what, int(step)))
    return LoseOnce(out)


class BackgroundPriority:
    """A node that must not delay the fleet (the recorder) runs behind it: CPU it takes only when the
    fleet's nodes do not want it, unless it falls behind.

    Linux schedules a session's processes as one group (autogroup, ``/proc/self/autogroup``) and
    every node is its own session, so a plain ``nice`` orders threads only inside the recorder's own
    group; the group's nice is what the fleet feels. :meth:`behind` (True: the backlog is past its
    bound) sets the group's nice to 0 so the recorder gets a fair share and its memory stays bounded;
    False puts it back to ``nice``. Raising a group's nice needs no privilege, and neither does
    setting it back to 0 (``sched(7)``); the kernel takes at most ten such changes a second from an
    unprivileged process, so a refused change is tried again at the next call. Without autogroup
    (or where /proc refuses), and in a process that is not its session's leader (whose group is,
    say, the shell's it was started from), it is a no-op, and says so in :attr:`how`.
    """

    PATH = "/proc/self/autogroup"

    def __init__(self, *, nice: int = 19) -> None:
        """``nice``: the group's nice while the node keeps up (0..19)."""
        if not 0 <= nice <= 19:
            raise ValueError(f"nice: 0..19, got {nice}")
        self.nice = nice
        self.current: int | None = None
        self.changes = 0
        if not os.path.exists(self.PATH):
            self.how = "none (no autogroup)"
        elif os.getsid(0) != os.getpid():  # the group is its session's: a shell's, say; not ours to change
            self.how = "none (not its own session: the group is shared)"
        else:
            self.how = "autogroup"
            try:
                with open(self.PATH) as f:  # "/autogroup-123 nice 0"
                    self.current = int(f.read().split("nice")[1])
            except (OSError, IndexError, ValueError):
                self.current = None
        self._set(nice)

    def _set(self, nice: int) -> None:
        if self.current == nice or self.how != "autogroup":
            return
        try:
            with open(self.PATH, "w") as f:
                f.write(str(nice))
        except OSError as exc:  # EAGAIN: the kernel's rate limit (try again next time); EPERM, EACCES: no
            if exc.errno not in (errno.EAGAIN, errno.EBUSY):
                self.how = f"none ({exc.strerror})"
            return
        self.current = nice
        self.changes += 1

    def behind(self, late: bool) -> None:
        """Fair share while ``late`` (its backlog past the node's bound), background otherwise."""
        self._set(0 if late else self.nice)


def child_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a node this process launches: ``env`` (default: ours) plus
    ``FLEET_LAUNCHER_PID``, so the node's :class:`StopFlag` stops it when it is orphaned."""
    out = dict(os.environ if env is None else env)
    out[LAUNCHER_ENV] = str(os.getpid())
    return out


def launcher_gone() -> bool:
    """True when this process was started by a launcher (``FLEET_LAUNCHER_PID``) that is no longer
    its parent (the launcher died and the process was re-parented)."""
    pid = os.environ.get(LAUNCHER_ENV, "")
    return pid.isdigit() and os.getppid() != int(pid)


def die_with_parent(sig: int = signal.SIGKILL):
    """A ``preexec_fn`` for ``subprocess.Popen``: the child gets ``sig`` when the process that
    started it dies, also by SIGKILL (Linux ``prctl(PR_SET_PDEATHSIG)``; kept across exec of a
    non-setuid program, e.g. ``ip netns exec``). A launcher that is killed so cannot leak its nodes.
    A parent that died before the call is caught by comparing the parent pid. Elsewhere: a no-op.

    SIGKILL by default: a launcher that stops normally stops its nodes itself (SIGTERM, then SIGKILL
    after a grace), so this signal only ever comes when the launcher was killed, and the run's
    results are lost with it anyway. SIGTERM was not enough: a node's Python handler (and the
    orphan check of `StopFlag`) needs the GIL, and in about 1 of 15 loaded trials a node whose
    router had just vanished had every thread frozen with 0 CPU (py-spy: the main thread waiting
    in a 5 ms queue get for 30 s), so it never ran its handler and leaked."""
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


#: the signal that makes a node write every thread's Python stack to its log (stderr): the launcher
#: sends it to a node that has not stopped in time, before it gives up on it, so that the hang is
#: on record (`dump_stacks_on_signal`)
STACKS_SIGNAL = signal.SIGUSR1


def dump_stacks_on_signal() -> None:
    """On :data:`STACKS_SIGNAL`, write the Python stack of every thread to stderr (a node's log).
    ``faulthandler`` writes from its C signal handler without taking the GIL, so a node whose
    threads are stuck (waiting for the GIL, or in zenoh) still says where. Call it once, early in
    a node's main. A stderr that is no file (a node's main called in process with its output
    captured) gets nothing registered: faulthandler writes to a file descriptor."""
    import faulthandler
    import io
    import sys

    try:
        faulthandler.register(STACKS_SIGNAL, file=sys.stderr, all_threads=True)
    except (AttributeError, ValueError, io.UnsupportedOperation):
        pass


class StopFlag:
    """An event that SIGTERM/SIGINT set, safe however many signals arrive (children started from a
    non-interactive shell ignore SIGINT, so launchers stop nodes with SIGTERM).

    The handler takes no lock: it only writes a byte to a pipe, and a watcher thread sets the event.
    (A handler that calls ``threading.Event.set`` deadlocks when a second signal arrives while the
    first handler holds the event's lock, and a killed launcher sends several: the kernel sends
    the parent-death signal each time one of the dead launcher's threads exits.)

    A second, independent guard: a process started by a launcher (``FLEET_LAUNCHER_PID`` in its
    environment, see :func:`child_env`) stops within ``PARENT_POLL_S`` of being orphaned, should
    the kernel's parent-death signal not come (it is a per-thread setting, and a run in CI once
    lost it for one node).

    Event-like: ``set()``, ``is_set()``, ``wait(timeout)``, ``bool(flag)``. ``install=False`` makes
    a plain event (for use off the main thread); ``restore()`` puts the previous handlers back.
    """

    def __init__(self, *, signals: tuple[int, ...] = (signal.SIGTERM, signal.SIGINT), install: bool = True) -> None:
        self.event = threading.Event()
        self.signum: int | None = None
        self._old: dict[int, object] = {}
        if not install or threading.current_thread() is not threading.main_thread():
            return
        self._r, self._w = os.pipe()
        os.set_blocking(self._w, False)
        threading.Thread(target=self._watch, name="stop-signal", daemon=True).start()
        for sig in signals:
            self._old[sig] = signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:  # noqa: ARG002 - async-signal context: no locks
        self.signum = signum
        try:
            os.write(self._w, b"!")
        except OSError:  # pipe full (a storm of signals): one byte in it is enough
            pass

    def _watch(self) -> None:
        import select

        watch_parent = LAUNCHER_ENV in os.environ
        while True:
            try:
                ready, _, _ = select.select([self._r], [], [], PARENT_POLL_S if watch_parent else None)
                if ready and os.read(self._r, 64):
                    self.event.set()
                elif watch_parent and launcher_gone():
                    self.signum = 0
                    self.event.set()
            except OSError:
                return

    def set(self) -> None:
        self.event.set()

    def on_set(self, fn: Callable[[], object]) -> None:
        """Call ``fn()`` once, from a thread of its own, when the flag is set (at once if it is):
        to wake a loop that blocks where the flag cannot be polled (`fleet.transport.session.ChannelInbox`)."""
        def call() -> None:
            self.event.wait()
            fn()

        threading.Thread(target=call, name="stop-hook", daemon=True).start()

    def is_set(self) -> bool:
        return self.event.is_set()

    def __bool__(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.event.wait(timeout)

    def restore(self) -> None:
        """Put back the signal handlers that were there before (main thread only)."""
        for sig, h in self._old.items():
            signal.signal(sig, h if h is not None else signal.SIG_DFL)
        self._old = {}


class LiveSet:
    """The run's live nodes from liveliness tokens: {(role, ident)}; thread-safe.

    A killed process's token disappears within milliseconds (socket closed); a frozen one after its
    own lease (500 ms by default in fleet.transport.session).
    """

    def __init__(self, session, *, run: str) -> None:
        self._lock = threading.Condition()
        self._live: set[tuple[str, str]] = set()
        self._version = 0  # + 1 at every change of _live
        self._agents: tuple[int, frozenset[int]] = (-1, frozenset())  # (version, agents()) cached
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
            self._version += 1
            self._lock.notify_all()

    def snapshot(self) -> set[tuple[str, str]]:
        with self._lock:
            return set(self._live)

    def agents(self) -> frozenset[int]:
        """Live agent ids (1-based). Kept between changes: the plant and the netem node ask at every
        step (a set built anew each time was ~7 % of the hub's busy time)."""
        with self._lock:
            version, cached = self._agents
            if version != self._version:
                cached = frozenset(int(i) for r, i in self._live if r == "agent" and i.isdigit())
                self._agents = (self._version, cached)
            return cached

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


#: how long `fleet viewer` / `fleet record` ask for the run's description before they go on without it
RUN_INFO_TIMEOUT_S = 3.0


def fetch_run_info(session, *, run: str, timeout: float, stop: StopFlag | None = None,
                   decoder: wire.Decoder | None = None) -> wire.RunInfo | None:
    """The run's description from its plant (``keys.run_info`` queryable, a `wire.RunInfo`), asked
    again every ~0.2 s (a plant that is starting answers later) until ``timeout`` s have passed or
    ``stop`` is set: None then. A malformed answer is dropped and counted by ``decoder`` (made here
    when not given), as every decoder drops a malformed message; a failing query is no answer."""
    dec = decoder if decoder is not None else wire.Decoder(wire.RunInfo)
    key = keys.run_info(run=run)
    deadline = time.monotonic() + max(0.0, timeout)
    while True:
        left = deadline - time.monotonic()
        try:
            for reply in session.get(key, timeout=max(0.05, min(1.0, left))):
                if reply.ok is not None:
                    info = dec.decode(reply.ok.payload)
                    if info is not None:
                        return info
        except zenoh.ZError:
            pass
        left = deadline - time.monotonic()
        if left <= 0 or (stop is not None and stop.is_set()):
            return None
        if stop is not None:
            stop.wait(min(0.2, left))
        else:
            time.sleep(min(0.2, left))
