"""What one message costs a process on this machine: a paced echo over a plain TCP socket and over zenoh.

    .venv/bin/python benchmarks/bench_message_floor.py [--messages 1500] [--rate 100] [--repeat 3]

The fleet's nodes exchange small messages at the control rate, each one after the process has slept
for most of a period: a realtime agent takes one bundle and sends one tau per sample. What that costs
a process is the floor under every node. This measures it with no fleet code in the loop:

- ``raw TCP``: this process sends a 300-byte message every 1/rate s (``time.sleep``) over loopback TCP
  (``TCP_NODELAY``) to an echo process, which blocks in ``recv`` and sends it back (``sendall``);
- ``zenoh``: the same echo over zenoh. This process is a router session, as a hub is (it listens on
  127.0.0.1, no scouting), the echo process a client session with the agents' runtime pools
  (`fleet.transport.session.use_one_link_runtime`). The echo blocks in a `ChannelInbox.get` (zenoh's
  FIFO) and answers on a `declare_lockstep_publisher`, as a realtime agent of a hub does. Both
  directions are reliable, ``CongestionControl.BLOCK``, express.

Printed per transport and round: the echo process's CPU per message (all its threads, ``getrusage``
over the messages after the first 100), this process's CPU per message, the round-trip p50 and p99;
then the medians and zenoh / raw TCP, measured in the same run. The echo's figure is what an agent
of a hub pays per sample before its own work (README "Performance": an agent's sample costs 280-330 us
of CPU here).
"""

from __future__ import annotations

import argparse
import os
import resource
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PAYLOAD = 300
WARM = 100  # messages before the echo's CPU is read
KEY_PING = "fleet/bench/floor/ping"
KEY_PONG = "fleet/bench/floor/pong"


def _cpu_s() -> float:
    """CPU seconds of this process, all threads (user + system)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _recv_exact(sock: socket.socket) -> bytes:
    """One PAYLOAD-byte message (a stream: it may come in pieces); RuntimeError if the peer closed."""
    m = b""
    while len(m) < PAYLOAD:
        chunk = sock.recv(PAYLOAD - len(m))
        if not chunk:
            raise RuntimeError("the other process closed the connection")
        m += chunk
    return m


# --------------------------------------------------------------------------- echo processes


def echo_tcp(port: int, messages: int) -> None:
    c = socket.create_connection(("127.0.0.1", port))
    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    cpu0 = 0.0
    for i in range(messages):
        if i == WARM:
            cpu0 = _cpu_s()
        c.sendall(_recv_exact(c))
    print(f"cpu {_cpu_s() - cpu0!r}", flush=True)
    c.close()


def echo_zenoh(port: int, messages: int) -> None:
    from fleet.transport.session import (
        ChannelInbox,
        declare_lockstep_publisher,
        make_config,
        open_session,
        use_one_link_runtime,
    )

    use_one_link_runtime()
    with open_session(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])) as s:
        inbox = ChannelInbox(s, KEY_PING, capacity=64)
        pub = declare_lockstep_publisher(s, KEY_PONG)
        print("ready", flush=True)
        cpu0 = 0.0
        for i in range(messages):
            if i == WARM:
                cpu0 = _cpu_s()
            payload = inbox.get()
            pub.put(payload)
        print(f"cpu {_cpu_s() - cpu0!r}", flush=True)
        time.sleep(0.2)  # (the last pong leaves before the session closes)


# --------------------------------------------------------------------------- this process's side


def _child(kind: str, port: int, messages: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, "--echo", kind, "--port", str(port), "--messages", str(messages)],
                            stdout=subprocess.PIPE, text=True)


def _child_cpu(proc: subprocess.Popen) -> float:
    out, _ = proc.communicate(timeout=60)
    for line in out.splitlines():
        if line.startswith("cpu "):
            return float(line.split()[1])
    raise RuntimeError(f"the echo process printed no CPU figure (exit {proc.returncode})")


def _paced(send, recv, *, messages: int, period: float) -> tuple[list[float], float]:
    """Send every ``period`` s, wait for the answer; (round trips s, this process's CPU s after WARM)."""
    payload = bytes(PAYLOAD)
    rtt: list[float] = []
    cpu0 = 0.0
    nxt = time.perf_counter()
    for i in range(messages):
        if i == WARM:
            cpu0 = _cpu_s()
        nxt += period
        left = nxt - time.perf_counter()
        if left > 0:
            time.sleep(left)
        t0 = time.perf_counter()
        send(payload)
        recv()
        rtt.append(time.perf_counter() - t0)
    return rtt[WARM:], _cpu_s() - cpu0


def round_tcp(messages: int, period: float) -> dict:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    proc = _child("tcp", srv.getsockname()[1], messages)
    try:
        s, _ = srv.accept()
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

        rtt, cpu = _paced(s.sendall, lambda: _recv_exact(s), messages=messages, period=period)
        echo = _child_cpu(proc)
        s.close()
    finally:
        srv.close()
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    return _figures(rtt, cpu, echo, messages)


def round_zenoh(messages: int, period: float) -> dict:
    from fleet.transport.session import (
        ChannelInbox,
        declare_lockstep_publisher,
        free_tcp_port,
        make_config,
        open_session,
        wait_matching,
    )

    port = free_tcp_port()
    with open_session(make_config(mode="router", port=port)) as s:
        inbox = ChannelInbox(s, KEY_PONG, capacity=64)
        pub = declare_lockstep_publisher(s, KEY_PING)
        proc = _child("zenoh", port, messages)
        try:
            assert proc.stdout is not None
            if proc.stdout.readline().strip() != "ready":
                raise RuntimeError("the zenoh echo process did not start")
            if not wait_matching(pub, 10.0):  # (its subscriber declared and routed to us)
                raise RuntimeError("the zenoh echo process's subscriber was not seen in 10 s")
            done = threading.Event()

            def watch() -> None:  # a dead echo process: the blocked get returns (None)
                while not done.wait(0.5):
                    if proc.poll() is not None:
                        inbox.wake()
                        return

            threading.Thread(target=watch, daemon=True).start()

            def recv() -> None:
                if inbox.get() is None:
                    raise RuntimeError(f"the zenoh echo process exited (code {proc.poll()})")

            try:
                rtt, cpu = _paced(pub.put, recv, messages=messages, period=period)
            finally:
                done.set()
            echo = _child_cpu(proc)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
    return _figures(rtt, cpu, echo, messages)


def _figures(rtt: list[float], cpu: float, echo: float, messages: int) -> dict:
    n = messages - WARM
    rtt = sorted(rtt)
    return {"echo_us": 1e6 * echo / n, "sender_us": 1e6 * cpu / n, "rtt_p50_us": 1e6 * rtt[len(rtt) // 2],
            "rtt_p99_us": 1e6 * rtt[min(len(rtt) - 1, int(0.99 * len(rtt)))]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--messages", type=int, default=1500, help="messages per round (the first 100 warm up)")
    p.add_argument("--rate", type=float, default=100.0, help="messages a second (Hz)")
    p.add_argument("--repeat", type=int, default=3, help="rounds, the two transports in turn")
    p.add_argument("--echo", choices=("tcp", "zenoh"), help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.echo == "tcp":
        echo_tcp(a.port, a.messages)
        return 0
    if a.echo == "zenoh":
        echo_zenoh(a.port, a.messages)
        return 0
    if a.messages <= WARM + 10:
        p.error(f"--messages must exceed {WARM + 10}")
    period = 1.0 / a.rate
    print(f"paced echo, {PAYLOAD}-byte messages at {a.rate:g} Hz, {a.messages} per round ({a.messages - WARM} "
          f"measured), {os.cpu_count()} cores")
    rows: dict[str, list[dict]] = {"raw TCP": [], "zenoh": []}
    for r in range(a.repeat):
        for name, fn in (("raw TCP", round_tcp), ("zenoh", round_zenoh)):
            f = fn(a.messages, period)
            rows[name].append(f)
            print(f"  round {r + 1} {name:8s} echo {f['echo_us']:6.1f} us CPU/message, sender {f['sender_us']:6.1f} us, "
                  f"round trip p50 {f['rtt_p50_us']:6.0f} us, p99 {f['rtt_p99_us']:6.0f} us", flush=True)
    med = {name: {k: statistics.median(f[k] for f in fs) for k in fs[0]} for name, fs in rows.items()}
    print("medians:")
    for name, m in med.items():
        print(f"  {name:8s} echo {m['echo_us']:6.1f} us CPU/message, sender {m['sender_us']:6.1f} us, "
              f"round trip p50 {m['rtt_p50_us']:6.0f} us")
    z, t = med["zenoh"], med["raw TCP"]
    print(f"zenoh / raw TCP: echo CPU {z['echo_us'] / t['echo_us']:.1f}x, sender CPU {z['sender_us'] / t['sender_us']:.1f}x, "
          f"round trip {z['rtt_p50_us'] / t['rtt_p50_us']:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
