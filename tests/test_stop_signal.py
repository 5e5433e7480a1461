"""`fleet.transport.nodeutil.StopFlag`: the stop event of every node and launcher survives any number of signals.

A killed launcher's nodes each get several SIGTERMs within microseconds (the kernel sends the
parent-death signal each time one of the dead launcher's threads exits); a handler that took the
event's lock deadlocked when the next signal arrived while the first handler held it (seen in CI:
a plant hung forever in `Event.set` nested four deep). These tests hold that lock on purpose.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent(
    """
    import signal, sys
    from fleet.transport.nodeutil import StopFlag
    flag = StopFlag()
    # hold the event's own lock, as a first handler does while a second signal arrives
    with flag.event._cond:
        for _ in range(5):
            signal.raise_signal(signal.SIGTERM)  # the Python handler runs here, in this thread
        set_inside = flag.is_set()
    ok = flag.wait(30.0)  # the watcher thread sets the event once the lock is free
    print(f"set_inside={set_inside} ok={ok} signum={flag.signum}", flush=True)
    sys.exit(0 if ok else 3)
    """
)


def test_signals_while_the_event_lock_is_held_neither_deadlock_nor_get_lost():
    # a deadlocked child never prints; 120 s is a hang guard (a healthy child ends in ~1 s)
    p = subprocess.run([sys.executable, "-c", CHILD], cwd=str(REPO), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, (p.returncode, p.stdout, p.stderr[-2000:])
    assert "ok=True" in p.stdout and f"signum={15}" in p.stdout, p.stdout


def test_flag_without_handlers_is_a_plain_event():
    from fleet.transport.nodeutil import StopFlag

    flag = StopFlag(install=False)
    assert not flag and not flag.is_set() and flag.wait(0.0) is False
    flag.set()
    assert flag and flag.is_set() and flag.wait(0.0) is True


def test_restore_puts_back_the_previous_handlers():
    import signal

    from fleet.transport.nodeutil import StopFlag

    before = signal.getsignal(signal.SIGTERM)
    flag = StopFlag()
    assert signal.getsignal(signal.SIGTERM) == flag._handler
    flag.restore()
    assert signal.getsignal(signal.SIGTERM) == before


NODE = textwrap.dedent(
    """
    import os
    from fleet.transport.nodeutil import StopFlag
    flag = StopFlag()
    print(os.getpid(), flush=True)
    flag.wait()
    """
)

LAUNCHER = textwrap.dedent(
    """
    import subprocess, sys, time
    from fleet.transport.nodeutil import child_env
    # no parent-death signal on purpose: the orphan guard alone must stop the node
    node = subprocess.Popen([sys.executable, "-c", sys.argv[1]], env=child_env(), stdout=subprocess.PIPE, text=True)
    print(node.stdout.readline().strip(), flush=True)
    while True:
        time.sleep(3600)
    """
)


def test_a_node_whose_launcher_dies_stops_without_the_kernel_signal():
    import os
    import signal
    import time

    import psutil
    from helpers_proc import wait_until

    from fleet.transport.nodeutil import PARENT_POLL_S

    launcher = subprocess.Popen([sys.executable, "-c", LAUNCHER, NODE], cwd=str(REPO), stdout=subprocess.PIPE,
                                text=True, start_new_session=True)
    node_pid = None
    try:
        node_pid = int(launcher.stdout.readline())
        node = psutil.Process(node_pid)
        assert node.ppid() == launcher.pid
        t0 = time.monotonic()
        launcher.kill()
        launcher.wait(timeout=30)

        def gone() -> bool:
            try:
                return node.status() == psutil.STATUS_ZOMBIE
            except psutil.NoSuchProcess:
                return True

        # the guard polls every PARENT_POLL_S; 30 s is a hang guard for a slow machine
        wait_until(gone, timeout=30.0, what="the orphaned node to stop")
        print(f"\norphan stopped {1e3 * (time.monotonic() - t0):.0f} ms after its launcher died "
              f"(poll period {1e3 * PARENT_POLL_S:.0f} ms)")
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
        if node_pid is not None:
            try:
                os.kill(node_pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def test_on_set_calls_once_when_set_and_at_once_if_already_set():
    import threading

    from fleet.transport.nodeutil import StopFlag

    flag = StopFlag(install=False)
    calls: list[str] = []
    done = threading.Event()
    flag.on_set(lambda: (calls.append("a"), done.set()))
    assert not done.wait(0.2) and calls == []  # not before the flag is set
    flag.set()
    assert done.wait(10.0) and calls == ["a"]
    late = threading.Event()
    flag.on_set(late.set)  # already set: called at once
    assert late.wait(10.0)
    assert calls == ["a"]
