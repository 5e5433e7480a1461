"""`fleet.transport.wake`: the waits under every node loop's inbox end on time whatever signals come.

CPython 3.11's ``queue.SimpleQueue.get(timeout=...)`` blocks forever when a signal interrupts it and
the handler returns after the deadline (the time left goes negative: "no timeout"). The nodes'
inboxes were built on it, and the SIGTERM that stops a node is such a signal: a realtime plant hung
until it was killed, about once in 40 stops under load, and its run wrote no result.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from fleet.transport.wake import Fifo, Wake

REPO = Path(__file__).resolve().parents[1]

#: in a fresh interpreter (signals go to its main thread): each wait has a 1 s timeout; a SIGTERM
#: comes 0.1 s into it, and its handler returns 0.3 s after the deadline; a put 20 s later would
#: end a wait that hangs (the hang guard), and the wait would then return the rescue item
CHILD = textwrap.dedent(
    """
    import json, os, signal, sys, threading, time
    from fleet.transport.wake import Fifo, Wake
    from fleet.transport.wire import CountingInbox, FifoInbox

    TIMEOUT, SIGNAL_AT, RESCUE_AT = 1.0, 0.1, 20.0
    case = sys.argv[1]
    started = {}

    def handler(signum, frame):
        started["at"] = time.monotonic() - t0
        time.sleep(max(0.0, t0 + TIMEOUT + 0.3 - time.monotonic()))  # returns after the wait's deadline

    signal.signal(signal.SIGTERM, handler)
    if case == "fifo":
        q = Fifo(); wait = lambda: q.get(timeout=TIMEOUT); rescue = lambda: q.put("rescue")
    elif case == "wake":
        w = Wake(); wait = lambda: w.wait(timeout=TIMEOUT); rescue = w.set
    elif case == "fifo_inbox":
        q = FifoInbox(); wait = lambda: q.get(timeout=TIMEOUT); rescue = lambda: q.put("k", b"rescue")
    else:
        q = CountingInbox(); wait = lambda: q.take(want=1, timeout=TIMEOUT); rescue = lambda: q.put("k", b"rescue")
    threading.Timer(SIGNAL_AT, os.kill, (os.getpid(), signal.SIGTERM)).start()
    guard = threading.Timer(RESCUE_AT, rescue)
    guard.daemon = True
    guard.start()
    t0 = time.monotonic()
    got = wait()
    print(json.dumps({"got": repr(got), "elapsed": time.monotonic() - t0, "signal_at": started.get("at")}))
    """
)


@pytest.mark.parametrize(("case", "timed_out"), [("fifo", "None"), ("wake", "False"), ("fifo_inbox", "None"),
                                                 ("counting_inbox", "[]")])
def test_a_signal_whose_handler_outlasts_the_timeout_does_not_hang_the_wait(case, timed_out):
    import json

    p = subprocess.run([sys.executable, "-c", CHILD, case], cwd=str(REPO), capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    # the signal came while the wait blocked (else this run tested nothing) ...
    assert out["signal_at"] is not None and out["signal_at"] < 1.0, out
    # ... and the wait ended as a timeout, not with the item the hang guard put 20 s in
    assert out["got"] == timed_out, out
    assert out["elapsed"] < 20.0, out


def test_fifo_keeps_order_and_times_out_empty():
    q: Fifo[int] = Fifo()
    for i in range(5):
        q.put(i)
    assert len(q) == 5
    assert [q.get(timeout=0.0) for _ in range(3)] == [0, 1, 2]
    assert q.drain() == [3, 4]
    assert q.get(timeout=0.0) is None and q.get_nowait() is None
    assert q.get(timeout=0.02) is None  # a wait with nothing put


def test_fifo_delivers_every_item_of_many_producers_once():
    q: Fifo[tuple[int, int]] = Fifo()
    producers, per = 4, 2000

    def produce(p: int) -> None:
        for i in range(per):
            q.put((p, i))

    threads = [threading.Thread(target=produce, args=(p,)) for p in range(producers)]
    for t in threads:
        t.start()
    got: list[tuple[int, int]] = []
    deadline = time.monotonic() + 60.0  # a hang guard: the items come within milliseconds
    while len(got) < producers * per and time.monotonic() < deadline:
        item = q.get(timeout=1.0)
        if item is not None:
            got.append(item)
    for t in threads:
        t.join()
    assert len(got) == producers * per and q.get(timeout=0.0) is None
    assert sorted(got) == [(p, i) for p in range(producers) for i in range(per)]
    for p in range(producers):  # each producer's items in the order it put them
        mine = [i for (pp, i) in got if pp == p]
        assert mine == list(range(per))


def test_fifo_get_without_timeout_wakes_on_a_put_from_another_thread():
    q: Fifo[str] = Fifo()
    threading.Timer(0.05, q.put, ("late",)).start()
    assert q.get(timeout=None) == "late"


def test_wake_is_binary_and_clear_consumes_it():
    w = Wake()
    assert w.wait(timeout=0.0) is False
    w.set()
    w.set()  # a second set before the wait is the same wake-up
    assert w.wait(timeout=0.0) is True
    assert w.wait(timeout=0.01) is False
    w.set()
    w.clear()
    assert w.wait(timeout=0.0) is False
