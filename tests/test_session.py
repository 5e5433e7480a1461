"""Zenoh session factory and router: real zenoh over loopback TCP, real subprocesses, no mocks.

Every wait is on a condition with a deadline (no fixed sleeps); every process a test starts is
killed in a finally/fixture.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from fleet.transport import keys, wire
from fleet.transport.session import (
    add_zenoh_args,
    config_from_args,
    declare_lockstep_publisher,
    free_tcp_port,
    is_loopback_endpoint,
    make_config,
    open_session,
    wait_matching,
    wait_tokens,
    alive_tokens,
)

PY = sys.executable
ROOT = Path(__file__).resolve().parents[1]
NONLOCAL = ["tcp/192.0.2.1:7447", "tcp/[2001:db8::1]:7447", "tcp/example.com:7447", "udp/10.0.0.1:9"]


# ------------------------------------------------------------------------------- helpers


class Proc:
    """A child process whose stdout lines are collected by a reader thread."""

    def __init__(self, args: list[str], **kw) -> None:
        self.p = subprocess.Popen(
            args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, bufsize=1, **kw,
        )
        self.lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.p.stdout:  # type: ignore[union-attr]
            self.lines.put(line.rstrip("\n"))

    def wait_line(self, prefix: str, timeout: float = 10.0) -> str:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no line starting with {prefix!r}; rc={self.p.poll()} "
                                   f"stderr={self._stderr()!r}")
            try:
                line = self.lines.get(timeout=min(left, 0.1))
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    raise RuntimeError(f"process exited rc={self.p.returncode}: {self._stderr()!r}")
                continue
            if line.startswith(prefix):
                return line

    def _stderr(self) -> str:
        if self.p.poll() is None:
            return "<running>"
        return self.p.stderr.read() if self.p.stderr else ""  # type: ignore[union-attr]

    def kill(self) -> None:
        if self.p.poll() is None:
            try:
                os.kill(self.p.pid, signal.SIGCONT)  # in case it was stopped
                self.p.kill()
            except ProcessLookupError:
                pass
        try:
            self.p.wait(5)
        finally:
            for f in (self.p.stdin, self.p.stdout, self.p.stderr):
                try:
                    f.close()  # type: ignore[union-attr]
                except Exception:
                    pass


def wait_until(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(0.002)


def start_router(port: int, *extra: str) -> Proc:
    return Proc([PY, "-m", "fleet.transport.router", "--listen", f"tcp/127.0.0.1:{port}", *extra])


CLIENT = textwrap.dedent(
    """
    import sys
    from fleet.transport.session import make_config, open_session
    endpoint, token = sys.argv[1], sys.argv[2]
    with open_session(make_config(mode="client", connect=[endpoint])) as s:
        s.liveliness().declare_token(token)
        print("ready", flush=True)
        sys.stdin.read()  # until the test closes our stdin (or kills us)
    """
)


def start_client(endpoint: str, token: str) -> Proc:
    return Proc([PY, "-c", CLIENT, endpoint, token])


@pytest.fixture
def router() -> Iterator[tuple[Proc, str]]:
    port = free_tcp_port()
    proc = start_router(port, "--run", "test")
    try:
        line = proc.wait_line("router listening on")
        assert line == f"router listening on tcp/127.0.0.1:{port}"
        yield proc, f"tcp/127.0.0.1:{port}"
    finally:
        proc.kill()


def client(endpoint: str):
    return open_session(make_config(mode="client", connect=[endpoint]))


class LivelinessWatch:
    """Liveliness events (kind, key, monotonic time) seen by a session."""

    def __init__(self, session, key_expr: str) -> None:
        self.events: queue.SimpleQueue[tuple[str, str, float]] = queue.SimpleQueue()
        self.sub = session.liveliness().declare_subscriber(key_expr, self._cb, history=True)

    def _cb(self, sample: zenoh.Sample) -> None:
        kind = "put" if sample.kind == zenoh.SampleKind.PUT else "delete"
        self.events.put((kind, str(sample.key_expr), time.monotonic()))

    def wait(self, kind: str, key: str, timeout: float) -> float:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no liveliness {kind} for {key}")
            try:
                k, ky, t = self.events.get(timeout=left)
            except queue.Empty:
                continue
            if k == kind and ky == key:
                return t


# ------------------------------------------------------------------------ config (no I/O)


def test_default_configs_are_loopback_only_and_quiet():
    port = free_tcp_port()
    c = make_config(mode="router", port=port)
    assert json.loads(c.get_json("listen/endpoints")) == [f"tcp/127.0.0.1:{port}"]
    assert json.loads(make_config(mode="router").get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    for cfg in (c, make_config(connect=["tcp/127.0.0.1:7447"]), make_config(mode="peer")):
        assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
        assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False
        assert json.loads(cfg.get_json("transport/link/tx/lease")) == 500
        assert json.loads(cfg.get_json("transport/link/tx/keep_alive")) == 4
    cl = make_config(connect=["tcp/127.0.0.1:7447"])
    assert json.loads(cl.get_json("mode")) == "client"
    assert json.loads(cl.get_json("listen/endpoints")) == []
    assert json.loads(cl.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(make_config(mode="peer").get_json("listen/endpoints")) == []
    assert json.loads(make_config(mode="peer", lease_ms=800).get_json("transport/link/tx/lease")) == 800


def test_non_loopback_refused_without_allow_nonlocal():
    for ep in NONLOCAL:
        assert not is_loopback_endpoint(ep)
        with pytest.raises(ValueError, match="allow_nonlocal"):
            make_config(mode="router", listen=[ep])
        with pytest.raises(ValueError, match="allow_nonlocal"):
            make_config(mode="peer", listen=["tcp/127.0.0.1:0", ep])
        with pytest.raises(ValueError, match="allow_nonlocal"):
            make_config(mode="client", connect=[ep])
        # the explicit multi-host option
        c = make_config(mode="router", listen=[ep], allow_nonlocal=True)
        assert json.loads(c.get_json("listen/endpoints")) == [ep]
    for ep in ("tcp/127.0.0.1:7447", "tcp/127.0.0.2:1", "tcp/[::1]:7447", "tcp/localhost:7447",
               "unixsock-stream//tmp/fleet.sock"):
        assert is_loopback_endpoint(ep)
        make_config(mode="router", listen=[ep])


def test_invalid_arguments():
    with pytest.raises(ValueError, match="connect endpoint"):
        make_config(mode="client")
    with pytest.raises(ValueError, match="mode"):
        make_config(mode="zenohd")
    with pytest.raises(ValueError):
        make_config(mode="client", connect=["not an endpoint"])
    with pytest.raises(ValueError, match="does not listen"):
        make_config(mode="client", connect=["tcp/127.0.0.1:1"], listen=["tcp/127.0.0.1:2"])
    with pytest.raises(TypeError):
        make_config(mode="client", connect="tcp/127.0.0.1:1")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="lease"):
        make_config(mode="peer", lease_ms=0)


def test_config_file_is_checked(tmp_path):
    unsafe = tmp_path / "unsafe.json5"
    unsafe.write_text(json.dumps({"mode": "router", "listen": {"endpoints": ["tcp/192.0.2.7:7447"]}}))
    with pytest.raises(ValueError, match="allow_nonlocal"):
        make_config(mode="router", config_file=str(unsafe))
    mcast = tmp_path / "mcast.json5"
    mcast.write_text(json.dumps({"scouting": {"multicast": {"enabled": True}}}))
    with pytest.raises(ValueError, match="multicast"):
        make_config(mode="peer", config_file=str(mcast))
    plain = tmp_path / "plain.json5"
    plain.write_text(json.dumps({"transport": {"unicast": {"max_links": 1}}}))
    c = make_config(mode="router", config_file=str(plain), port=7500)
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7500"]
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    # explicit arguments override the file
    c = make_config(mode="router", config_file=str(unsafe), listen=["tcp/127.0.0.1:7501"])
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7501"]


def test_cli_flags():
    p = argparse.ArgumentParser()
    add_zenoh_args(p)
    a = p.parse_args([])
    c = config_from_args(a)
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    a = p.parse_args(["--connect", "tcp/127.0.0.1:1", "-e", "tcp/127.0.0.1:2", "--lease-ms", "700"])
    c = config_from_args(a)
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert json.loads(c.get_json("transport/link/tx/lease")) == 700
    a = p.parse_args(["--mode", "router", "--listen", "tcp/127.0.0.1:9"])
    assert json.loads(config_from_args(a).get_json("listen/endpoints")) == ["tcp/127.0.0.1:9"]
    with pytest.raises(ValueError):
        config_from_args(p.parse_args(["--mode", "router", "--listen", "tcp/192.0.2.1:9"]))
    a = p.parse_args(["--mode", "router", "--listen", "tcp/192.0.2.1:9", "--allow-nonlocal"])
    assert config_from_args(a) is not None


def test_free_tcp_port():
    ports = {free_tcp_port() for _ in range(5)}
    assert all(1024 < p < 65536 for p in ports) and len(ports) >= 2


# ------------------------------------------------------------------------ real sessions


def test_two_clients_exchange_exactly_n_messages(router):
    _, ep = router
    n = 300
    key = keys.pose_tx(run="test", vessel=1)
    with client(ep) as a, client(ep) as b:
        inbox = wire.Inbox.fifo()
        sub = b.declare_subscriber(key, inbox)
        pub = declare_lockstep_publisher(a, key)
        assert pub.congestion_control == zenoh.CongestionControl.BLOCK
        assert pub.reliability == zenoh.Reliability.RELIABLE
        wait_until(lambda: pub.matching_status.matching, 5, "publisher matching")
        for i in range(n):
            pub.put(wire.encode(wire.Pose(src=1, step=i, t=i * 1e-3, seq=i, eta=(float(i),) * 6,
                                          nu=(0.0,) * 6)))
        pub.put(wire.encode(wire.Ready(role="test", ident="end")))  # sentinel, same publisher
        dec = wire.Decoder(wire.Pose)
        got, deadline = [], time.monotonic() + 10
        while True:
            item = inbox.get(timeout=max(0.0, deadline - time.monotonic()))
            assert item is not None, f"timed out after {len(got)} messages"
            msg = dec.decode(item[1])
            if msg is None:
                assert wire.Decoder(wire.Ready).decode(item[1]) is not None
                break
            got.append(msg)
        assert len(got) == n
        assert [m.seq for m in got] == list(range(n))  # reliable, in order, no duplicates
        assert dec.dropped == 1 and dec.reasons == {"wrong-type": 1}  # only the sentinel
        assert inbox.received == n + 1
        sub.undeclare()


def test_latest_inbox_over_zenoh(router):
    _, ep = router
    key = keys.plant_state(run="test", vessel=2)
    with client(ep) as a, client(ep) as b:
        inbox = wire.Inbox.latest()
        b.declare_subscriber(keys.all_vessels(run="test", leaf="state"), inbox)
        pub = declare_lockstep_publisher(a, key)
        wait_until(lambda: pub.matching_status.matching, 5, "publisher matching")
        for i in range(50):
            pub.put(bytes([i]))
        wait_until(lambda: inbox.received == 50, 5, "50 samples")
        assert inbox.take() == {key: bytes([49])}


def test_channel_inbox_delivers_in_order_and_a_wake_up_stays_in_its_session(router):
    """`ChannelInbox`: every sample of its key in order (an empty payload is a sample, not a
    wake-up); `wake` from another thread ends a `get` that blocks, as a `StopFlag` hook does; and
    the wake-up never reaches another session's subscriber of the same key."""
    from fleet.transport.nodeutil import StopFlag
    from fleet.transport.session import ChannelInbox

    _, ep = router
    key = keys.pose_rx(run="test", vessel=3)
    with client(ep) as a, client(ep) as b:
        inbox = ChannelInbox(b, key)
        pub = declare_lockstep_publisher(a, key)
        wait_until(lambda: pub.matching_status.matching, 5, "publisher matching")  # b's subscriber, routed
        # a's own subscriber only now: declared first, it matched a's publisher at once, before b's
        # subscription had reached a, and the samples put then never went to b (seen under load: a
        # get that waited for good)
        other: list[bytes] = []
        a.declare_subscriber(key, lambda smp: other.append(smp.payload.to_bytes()))
        sent = [bytes([i]) * (i % 3) for i in range(40)]  # some of them empty
        for p in sent:
            pub.put(p)
        deadline = time.monotonic() + 30.0  # (a lost sample fails the test instead of hanging it)
        assert [inbox.get_until(deadline) for _ in sent] == sent
        stop = StopFlag(install=False)
        stop.on_set(inbox.wake)
        got: list[object] = []
        t = threading.Thread(target=lambda: got.append(inbox.get()))
        t.start()
        t.join(0.3)
        assert t.is_alive() and got == []  # blocked: nothing came, nothing woke it
        stop.set()
        t.join(10.0)
        assert not t.is_alive() and got == [None]
        # a sample of b's own after the wake-up: b's subscriber and a's both get it, and a wake-up
        # that had left b would have reached a before it (one session's puts on a key stay in order)
        b.put(key, b"marker")
        assert inbox.get_until(time.monotonic() + 30.0) == b"marker"
        wait_until(lambda: len(other) == len(sent) + 1, 5, "the other session's samples")
        assert other == [*sent, b"marker"]


def test_channel_inbox_waits_until_a_deadline_and_drains(router):
    """`ChannelInbox.get_until`: a sample that comes before the deadline is returned at once; with
    nothing coming it returns None, never before the deadline, also when the alarm of an earlier
    get (which a sample ended first) has fired into the FIFO meanwhile; a `wake` ends it early (a
    stop). `drain` returns what waits, in order, without the wake-ups."""
    from fleet.transport.session import ChannelInbox

    _, ep = router
    key = keys.pose_rx(run="test", vessel=4)
    with client(ep) as a, client(ep) as b:
        inbox = ChannelInbox(b, key)
        fired: list[float] = []
        fire = inbox._alarm_fired
        inbox._alarm_fired = lambda: (fire(), fired.append(time.monotonic()))  # counts the alarms put
        pub = declare_lockstep_publisher(a, key)
        wait_until(lambda: pub.matching_status.matching, 5, "publisher matching")
        pub.put(b"first")
        assert inbox.get_until(time.monotonic() + 30.0) == b"first"  # it came: no wait for the deadline
        # that call's alarm (+30 s) moves to a nearer deadline; nothing comes
        early = time.monotonic() + 0.2
        assert inbox.get_until(early) is None
        assert time.monotonic() >= early and len(fired) == 1
        # a sample ends a get; its alarm fires into the FIFO afterwards; the next get outlasts it
        pub.put(b"second")
        assert inbox.get_until(time.monotonic() + 0.2) == b"second"
        wait_until(lambda: len(fired) == 2, 10, "the stale alarm")
        later = time.monotonic() + 0.5
        assert inbox.get_until(later) is None
        assert time.monotonic() >= later and len(fired) == 3
        # a wake-up (a stop) ends the wait long before its deadline
        threading.Timer(0.1, inbox.wake).start()
        t0 = time.monotonic()
        assert inbox.get_until(t0 + 60.0) is None
        assert time.monotonic() - t0 < 30.0
        inbox.wake()
        for p in (b"x", b"", b"z"):
            pub.put(p)
        got: list[bytes] = []
        wait_until(lambda: got.extend(inbox.drain()) or len(got) >= 3, 10, "three samples")
        assert got == [b"x", b"", b"z"]
        assert inbox.get_nowait() is None


def test_runs_are_isolated_on_one_router(router):
    _, ep = router
    n = 40
    with client(ep) as a, client(ep) as b:
        inboxes = {}
        for run, s in (("runA", a), ("runB", b)):
            inboxes[run] = wire.Inbox.fifo()
            s.declare_subscriber(keys.run_all(run=run), inboxes[run])
        pubs = {}
        for run, s in (("runA", b), ("runB", a)):  # each run's traffic from the other session
            for leaf_key in (keys.pose_tx(run=run, vessel=1), keys.formation(run=run)):
                pubs[leaf_key] = declare_lockstep_publisher(s, leaf_key)
        wait_until(lambda: all(p.matching_status.matching for p in pubs.values()), 5, "matching")
        for i in range(n):
            for k, p in pubs.items():
                p.put(f"{k}|{i}".encode())
        for p in pubs.values():
            p.put(b"END")
        for run, inbox in inboxes.items():
            got, ends, deadline = [], 0, time.monotonic() + 10
            while ends < 2:
                item = inbox.get(timeout=max(0.0, deadline - time.monotonic()))
                assert item is not None, f"{run}: timed out"
                if item[1] == b"END":
                    ends += 1
                else:
                    got.append(item)
            assert len(got) == 2 * n
            assert all(k.startswith(f"fleet/{run}/") for k, _ in got)
            assert all(payload.decode().startswith(k) for k, payload in got)
            assert inbox.get(timeout=0.05) is None  # nothing else (e.g. of the other run)


def test_router_liveliness_token_and_open_session_closes(router):
    _, ep = router
    with client(ep) as s:
        watch = LivelinessWatch(s, keys.all_liveliness(run="test"))
        watch.wait("put", keys.liveliness(run="test", role="router", ident=0), 5)
        sub = s.declare_subscriber("fleet/test/**", lambda sample: None)
        raw = s.raw
        assert not raw.is_closed()
    assert raw.is_closed() and s.closed
    s.close()  # idempotent
    del sub


def test_sigkill_client_token_disappears_within_1s(router):
    _, ep = router
    token = keys.liveliness(run="test", role="agent", ident=1)
    with client(ep) as s:
        watch = LivelinessWatch(s, keys.all_liveliness(run="test", role="agent"))
        proc = start_client(ep, token)
        try:
            proc.wait_line("ready")
            watch.wait("put", token, 5)
            t0 = time.monotonic()
            proc.p.send_signal(signal.SIGKILL)
            dt = watch.wait("delete", token, 3) - t0
        finally:
            proc.kill()
    print(f"\nSIGKILL -> token gone in {dt * 1e3:.1f} ms")
    assert dt < 1.0


def test_sigstop_client_noticed_within_about_1s(router):
    _, ep = router
    token = keys.liveliness(run="test", role="agent", ident=2)
    with client(ep) as s:
        watch = LivelinessWatch(s, keys.all_liveliness(run="test", role="agent"))
        proc = start_client(ep, token)
        try:
            proc.wait_line("ready")
            watch.wait("put", token, 5)
            t0 = time.monotonic()
            proc.p.send_signal(signal.SIGSTOP)
            dt = watch.wait("delete", token, 5) - t0
        finally:
            proc.kill()  # SIGCONT + SIGKILL
    print(f"\nSIGSTOP -> token gone in {dt * 1e3:.0f} ms (lease 500 ms)")
    assert dt < 1.2


def test_client_exit_via_stdin_undeclares_token(router):
    _, ep = router
    token = keys.liveliness(run="test", role="agent", ident=3)
    with client(ep) as s:
        watch = LivelinessWatch(s, keys.all_liveliness(run="test", role="agent"))
        proc = start_client(ep, token)
        try:
            proc.wait_line("ready")
            watch.wait("put", token, 5)
            proc.p.stdin.close()  # type: ignore[union-attr]  # clean exit path: open_session closes
            assert proc.p.wait(5) == 0
            watch.wait("delete", token, 2)
        finally:
            proc.kill()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_router_signal_exits_0_promptly(sig):
    port = free_tcp_port()
    proc = start_router(port, "--run", "sig")
    try:
        proc.wait_line("router listening on")
        ep = f"tcp/127.0.0.1:{port}"
        with client(ep) as s:  # a connected client with a subscriber, like a real run
            s.declare_subscriber("fleet/sig/**", lambda sample: None)
            watch = LivelinessWatch(s, keys.all_liveliness(run="sig"))
            watch.wait("put", keys.liveliness(run="sig", role="router", ident=0), 5)
            t0 = time.monotonic()
            proc.p.send_signal(sig)
            rc = proc.p.wait(5)
            dt = time.monotonic() - t0
        assert rc == 0, proc._stderr()
        print(f"\n{sig.name} -> router exited 0 in {dt * 1e3:.1f} ms")
        assert dt < 0.5
    finally:
        proc.kill()


def test_router_refuses_non_loopback_listen():
    r = subprocess.run([PY, "-m", "fleet.transport.router", "--listen", "tcp/192.0.2.1:7447"],
                       capture_output=True, text=True, timeout=20)
    assert r.returncode == 2
    assert "allow-nonlocal" in r.stderr and r.stdout == ""


def test_router_port_in_use_fails_cleanly(router):
    _, ep = router
    r = subprocess.run([PY, "-m", "fleet.transport.router", "--listen", ep], capture_output=True, text=True,
                       timeout=20)
    assert r.returncode == 1 and "cannot open session" in r.stderr


def test_unclosed_router_session_with_callback_subscriber_still_exits():
    """The safety net: a script that forgets to close its session still exits (atexit close)."""
    port = free_tcp_port()
    code = textwrap.dedent(
        f"""
        from fleet.transport.session import make_config, open_session
        cm = open_session(make_config(mode="router", port={port}))
        s = cm.__enter__()
        s.declare_subscriber("fleet/x/**", lambda sample: None)
        s.liveliness().declare_subscriber("fleet/x/alive/**", lambda sample: None)
        print("ready", flush=True)
        """
    )
    proc = Proc([PY, "-c", code])
    try:
        proc.wait_line("ready")
        assert proc.p.wait(10) == 0
    finally:
        proc.kill()


def test_peer_to_peer_without_router():
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    with open_session(make_config(mode="peer", listen=[ep])) as a, \
            open_session(make_config(mode="peer", connect=[ep])) as b:
        inbox = wire.Inbox.fifo()
        a.declare_subscriber("fleet/p2p/**", inbox)
        pub = declare_lockstep_publisher(b, "fleet/p2p/x")
        wait_until(lambda: pub.matching_status.matching, 5, "matching")
        for i in range(20):
            pub.put(bytes([i]))
        wait_until(lambda: inbox.received == 20, 5, "20 samples")
        assert [p for _, p in inbox.drain()] == [bytes([i]) for i in range(20)]


def test_wait_helpers(router):
    _, ep = router
    run = "test"
    with client(ep) as a, client(ep) as b:
        assert wait_tokens(a, keys.all_liveliness(run=run), {keys.liveliness(run=run, role="router", ident=0)}, 5)
        pub = declare_lockstep_publisher(a, keys.clock(run=run))
        assert not wait_matching(pub, 0.05)  # nobody listens yet
        b.declare_subscriber(keys.clock(run=run), lambda sample: None)
        assert wait_matching(pub, 5)
        tok = b.liveliness().declare_token(keys.liveliness(run=run, role="agent", ident=7))
        seen = wait_tokens(a, keys.all_liveliness(run=run), 2, 5)
        assert keys.liveliness(run=run, role="agent", ident=7) in seen
        tok.undeclare()
        deadline = time.monotonic() + 5
        while keys.liveliness(run=run, role="agent", ident=7) in alive_tokens(a, keys.all_liveliness(run=run)):
            assert time.monotonic() < deadline
        with pytest.raises(TimeoutError):
            wait_tokens(a, keys.all_liveliness(run=run, role="plant"), 1, 0.1)


def test_one_link_runtime_is_set_unless_the_user_chose_one():
    """An agent's zenoh runtime pools: ONE_LINK_RUNTIME when ZENOH_RUNTIME is unset; a value the
    user set (the launcher passes its environment to every node) is kept, never overwritten."""
    from fleet.transport.session import ONE_LINK_RUNTIME, use_one_link_runtime

    env: dict[str, str] = {"PATH": "/usr/bin"}
    assert use_one_link_runtime(environ=env) == ONE_LINK_RUNTIME
    assert env == {"PATH": "/usr/bin", "ZENOH_RUNTIME": ONE_LINK_RUNTIME}
    mine = {"ZENOH_RUNTIME": "(rx: (worker_threads: 3))"}
    assert use_one_link_runtime(environ=mine) == "(rx: (worker_threads: 3))"
    assert mine == {"ZENOH_RUNTIME": "(rx: (worker_threads: 3))"}


def test_one_link_runtime_is_what_zenoh_parses():
    """ONE_LINK_RUNTIME is valid for zenoh (a bad RON string makes zenoh panic at its first session):
    a fresh interpreter with it opens two sessions linked over loopback and carries a sample, and
    zenoh starts no thread of an app pool (the handover) where its default starts some, and two
    threads fewer in all: one rx worker instead of two, and no app worker (a blocking thread the
    app pool may start is then rx's). Checked to fail with the rx setting alone."""
    from fleet.transport.session import ONE_LINK_RUNTIME

    code = textwrap.dedent("""
        import json, os, threading
        from fleet.transport.session import free_tcp_port, make_config, open_session
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        got = threading.Event()
        with open_session(make_config(mode="peer", listen=[ep])) as a, \\
                open_session(make_config(mode="peer", listen=["tcp/127.0.0.1:0"], connect=[ep])) as b:
            a.declare_subscriber("t/x", lambda _: got.set())
            while not got.is_set():
                b.put("t/x", b"1")
                got.wait(0.05)
            names = [open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task")]
        print(json.dumps(sorted(n for n in names if n.split("-")[0] in ("rx", "app", "tx", "acc", "net"))))
    """)

    def pools(value: str | None) -> list[str]:
        env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
        if value is not None:
            env["ZENOH_RUNTIME"] = value
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120,
                             cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        assert out.returncode == 0, out.stderr[-2000:]
        return json.loads(out.stdout.strip().splitlines()[-1])

    default, one = pools(None), pools(ONE_LINK_RUNTIME)
    assert any(n.startswith("app-") for n in default) and not any(n.startswith("app-") for n in one), (default, one)
    assert len(one) == len(default) - 2, (default, one)


def test_netem_acks_are_never_dropped_and_queue_apart_from_the_streams(router):
    """The netem node's ack of a link edit is awaited (the viewer's status line, `fleet netem set`):
    published reliable and blocking, at `CONTROL_PRIORITY` (above the 100 Hz DATA streams). With a
    default put one was very likely dropped under load (a CI run: the viewer said "waiting for
    netem..." with the cut applied)."""
    from fleet.run.nodeoptions import NodeOptions, node_parser
    from fleet.run.runspec import netem_from_args, run_spec_from_args
    from fleet.transport.nodeutil import StopFlag
    from fleet.transport.session import CONTROL_PRIORITY
    from netem.node import NetemNode

    _, endpoint = router
    args = node_parser("fleet netem", "").parse_args(
        [str(ROOT / "scenarios" / "paper.toml"), "--run", "acks", "--connect", endpoint])
    run = run_spec_from_args(args)
    with client(endpoint) as s:
        node = NetemNode(s, run, NodeOptions.from_args(args), StopFlag(install=False), netem_from_args(run, args.netem))
        pub = node.ack_pub
        assert pub.congestion_control == zenoh.CongestionControl.BLOCK
        assert pub.reliability == zenoh.Reliability.RELIABLE
        assert pub.priority == CONTROL_PRIORITY and CONTROL_PRIORITY != zenoh.Priority.DATA
        # the streams it shares a link with stay at zenoh's default DATA priority
        assert node.stats_pub.priority == zenoh.Priority.DATA
