"""CPU of `fleet demo` with no browser open: every process of the demo, per role, in % of one core.

    .venv/bin/python benchmarks/bench_demo.py [--settle 10] [--window 30] [--runs 2]

Starts `fleet demo --port P` (the paper's 4 vessels, realtime, 100 Hz; nothing connects to the web
page), waits for its "fleet demo: ..." ready line and --settle s more, then reads the CPU time (user +
system) of the demo process and of every process below it at the start and at the end of a
--window s window: % of one core = CPU s / wall s x 100. The demo process is the viewer (it runs in
the demo's own process); below it are the launcher, its fork server, the router, the plant, the
netem node and the agents. Printed per run: each role's share and the total; then the median of
the runs. The issue's goal for the total is <= 25 % of one core (`fleet demo` used ~150 % before).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_realtime import cpu_seconds, process_role  # noqa: E402
from helpers_proc import free_port  # noqa: E402


def roles(demo: psutil.Process) -> dict[int, tuple[str, psutil.Process]]:
    out = {demo.pid: ("viewer (demo)", demo)}
    for p in demo.children(recursive=True):
        try:
            out[p.pid] = (process_role(p.cmdline()), p)
        except (psutil.Error, ValueError, IndexError):
            continue
    return out


def cpu_of(procs: dict[int, tuple[str, psutil.Process]]) -> dict[int, float]:
    return cpu_seconds({pid: p for pid, (_, p) in procs.items()})


def one(*, settle: float, window: float) -> dict[str, float]:
    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "fleet", "demo", "--port", str(port)], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, cwd=ROOT,
                         start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        for line in p.stdout:
            if line.startswith("fleet demo: fleet ready") or "http://" in line:
                break
            if time.monotonic() > deadline:
                raise SystemExit("fleet demo was not ready after 300 s")
        if p.poll() is not None:
            raise SystemExit(f"fleet demo exited with code {p.returncode}")
        time.sleep(settle)
        demo = psutil.Process(p.pid)
        procs = roles(demo)
        c0, w0 = cpu_of(procs), time.monotonic()
        time.sleep(window)
        c1, w1 = cpu_of(procs), time.monotonic()
        share: dict[str, float] = {}
        for pid, (role, _) in procs.items():
            if pid in c0 and pid in c1:
                share[role] = share.get(role, 0.0) + 100.0 * (c1[pid] - c0[pid]) / (w1 - w0)
        share["total"] = sum(share.values())
        return share
    finally:
        import os
        import signal

        try:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(timeout=30)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(p.pid, signal.SIGKILL)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settle", type=float, default=10.0, help="s after the demo is ready before the window")
    ap.add_argument("--window", type=float, default=30.0, help="s of the CPU window")
    ap.add_argument("--runs", type=int, default=2)
    a = ap.parse_args(argv)
    runs = []
    for k in range(a.runs):
        s = one(settle=a.settle, window=a.window)
        runs.append(s)
        print(f"run {k + 1}: " + ", ".join(f"{r} {v:.1f} %" for r, v in sorted(s.items(), key=lambda x: -x[1])),
              flush=True)
    keys = sorted({k for r in runs for k in r}, key=lambda k: -statistics.median(r.get(k, 0.0) for r in runs))
    print(f"\nfleet demo, no browser, % of one core (median of {len(runs)} runs of {a.window:g} s; "
          f"{psutil.cpu_count()} cores):")
    for k in keys:
        print(f"  {k:14s} {statistics.median(r.get(k, 0.0) for r in runs):6.1f} %")
    print("goal: total <= 25 % of one core")
    return 0


if __name__ == "__main__":
    sys.exit(main())
