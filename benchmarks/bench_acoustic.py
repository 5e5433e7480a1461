"""Per-message cost of an acoustic link against the plain tc link, measured in the same run.

Run: ``.venv/bin/python benchmarks/bench_acoustic.py [--messages N] [--repeat R]``.

Traffic shape as in ``bench_netem.py``: one message per step, ``deliver`` every step. Two levels:

* ``Link``: ``Link.send`` + ``Link.deliver`` (the acoustic ones with a sender-receiver distance that
  changes every message, i.e. one compiled ``packet_error_rate`` call per message);
* ``LinkBus``: 4 vessels on the paper's path graph (6 directed links), ``set_positions`` + one
  ``publish`` per vessel + one ``deliver`` per vessel per step, as the engine and the netem node do:
  the acoustic cost then includes the distance of each link.

Figures are the best of R runs, in microseconds of this process's CPU time (time.process_time, so that
other load on the machine hurts less) per message (per directed-link message for the bus),
and the ratio to the plain case ("delay 20ms", measured alternately with each case).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from fleet.run.linkbus import LinkBus
from netem import Link, parse_link_spec, parse_netem_spec

PLAIN = "delay 20ms"
CASES = {
    "plain delay": PLAIN,
    "plain delay+loss": "delay 20ms 5ms loss 5%",
    "acoustic (defaults)": "acoustic bitrate 1mbit",
    "acoustic + delay+loss": "acoustic bitrate 1mbit delay 20ms 5ms loss 5%",
    "acoustic, lossy range": "acoustic sl 130dB nl 70dB modulation fsk bitrate 1mbit",
}
STEP = 0.01  # s between messages; bitrate 1mbit keeps the modem idle (256 bits = 0.26 ms), so no queue drops


def _link(text: str, n: int) -> float:
    link = Link(parse_link_spec(text), seed=1)
    send, deliver = link.send, link.deliver
    dist = (400.0 + 500.0 * np.sin(np.arange(n) * 1e-3) ** 2).tolist()
    t0 = time.process_time()
    for k in range(n):
        t = k * STEP
        send(t=t, payload=k, distance_m=dist[k])
        deliver(t=t)
    deliver(t=n * STEP + 10.0)
    return time.process_time() - t0


def _bus(text: str, steps: int) -> tuple[float, int]:
    adj = np.zeros((4, 4))
    for i, j in ((0, 1), (1, 2), (2, 3)):
        adj[i, j] = adj[j, i] = 1.0
    bus = LinkBus(spec=parse_netem_spec(text), n=4, adjacency=adj, seed=1)
    base = np.array([[-5.0, 5.0, 5.0], [-5.0, -5.0, 5.0], [5.0, -5.0, 5.0], [5.0, 5.0, 5.0]]) * 60.0
    drift = np.array([1.0, 0.3, 0.0])
    payload = (np.zeros(6), np.zeros(6))
    t0 = time.process_time()
    for k in range(steps):
        t = k * STEP
        bus.set_positions(positions=base + drift * t)
        for j in range(4):
            bus.publish(src=j, t=t, payload=payload)
        for i in range(4):
            bus.deliver(dst=i, t=t)
    return time.process_time() - t0, steps * len(bus.links)


def main(messages: int = 100_000, repeat: int = 5) -> None:
    """Print per-message cost (us) and the ratio to the plain link, for Link and for LinkBus."""
    for level in ("Link", "LinkBus"):
        print(f"{level}: {'case':<24} {'us/msg':>8} {'plain':>8} {'ratio':>6}")
        for name, text in CASES.items():
            plain, cost = math.inf, math.inf
            for _ in range(repeat):
                if level == "Link":
                    plain = min(plain, _link(PLAIN, messages) / messages)
                    cost = min(cost, _link(text, messages) / messages)
                else:
                    steps = messages // 6
                    tp, m = _bus(PLAIN, steps)
                    tc, _ = _bus(text, steps)
                    plain, cost = min(plain, tp / m), min(cost, tc / m)
            print(f"{'':<{len(level) + 2}}{name:<24} {cost * 1e6:8.3f} {plain * 1e6:8.3f} {cost / plain:6.2f}   [{text}]")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    main(messages=a.messages, repeat=a.repeat)
