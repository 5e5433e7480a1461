"""Per-message cost of ``Link.send`` + ``Link.deliver`` against a plain deque push/pop baseline.

Run: ``.venv/bin/python benchmarks/bench_netem.py [--messages N] [--repeat R]``.

Traffic shape: one message per 10 ms step, ``deliver`` called every step (lockstep-like), so a
delayed link holds about delay/10 ms messages in flight. Figures are the best of R runs, in
microseconds per message, and the ratio to the deque baseline measured alternately with each case.
"""

from __future__ import annotations

import argparse
import math
import time
from collections import deque

from netem import Link, parse_link_spec

CASES = {
    "ideal": "",
    "delay+loss": "delay 50ms 10ms distribution normal loss 5%",
    "delay+loss correlated": "delay 50ms 10ms 25% distribution normal loss 5% 25%",
    "gemodel": "delay 20ms loss gemodel 1% 10% 70% 0.1%",
    "4-state": "delay 20ms loss state 1% 30% 10% 20% 0.5%",
    "rate+dup+reorder": "delay 20ms 5ms reorder 5% duplicate 1% rate 1mbit",
}


def _baseline(n: int) -> float:
    q: deque[tuple[float, int]] = deque()
    push, pop = q.append, q.popleft
    t0 = time.perf_counter()
    for k in range(n):
        t = k * 0.01
        push((t, k))
        out = []
        while q and q[0][0] <= t:
            out.append(pop())
    return time.perf_counter() - t0


def _link(text: str, n: int) -> float:
    link = Link(parse_link_spec(text), seed=1)
    send, deliver = link.send, link.deliver
    t0 = time.perf_counter()
    for k in range(n):
        t = k * 0.01
        send(t=t, payload=k)
        deliver(t=t)
    deliver(t=n * 0.01 + 10.0)
    return time.perf_counter() - t0


def main(messages: int = 200_000, repeat: int = 5) -> None:
    """Print the per-message cost (us) of each case and its ratio to the deque baseline.

    The baseline is re-measured alternately with each case (best of ``repeat`` each), so that a
    busy machine slows both alike and the ratio stays meaningful.
    """
    print(f"{'case':<24} {'us/msg':>8} {'baseline':>9} {'ratio':>6}")
    for name, text in CASES.items():
        base, cost = math.inf, math.inf
        for _ in range(repeat):
            base = min(base, _baseline(messages))
            cost = min(cost, _link(text, messages))
        b, c = base / messages * 1e6, cost / messages * 1e6
        print(f"{name:<24} {c:8.3f} {b:9.3f} {c / b:6.1f}   [{text or 'clear'}]")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    main(messages=a.messages, repeat=a.repeat)
