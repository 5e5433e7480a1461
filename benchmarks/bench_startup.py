"""Launch cost of `fleet run`: nodes forked from the warm fork server (the default) vs fresh interpreters.

    .venv/bin/python benchmarks/bench_startup.py [--runs 5] [--t-end 1] [--mode lockstep]

Each trial runs `fleet run scenarios/paper.toml --mode MODE --t-end T --control-rate 100` twice, once
as it is and once with `--cold-start`, in alternating order (so a machine that gets busier or quieter
during the benchmark affects both alike). Printed per variant: the wall time from the launch to the
launcher's "fleet ready" line, from the launch to its exit, and the CPU of the launcher and all its
descendants (user + system, from getrusage of the waited-for children). Then the medians and the
ratios cold / forked, measured in the same run. The simulated part is the same in both.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"


def one(*, cold: bool, t_end: float, mode: str) -> dict:
    argv = [sys.executable, "-m", "fleet", "run", str(PAPER), "--mode", mode, "--t-end", str(t_end),
            "--control-rate", "100"] + (["--cold-start"] if cold else [])
    before = os.times()
    t0 = time.perf_counter()
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT,
                         text=True)
    t_ready = None
    out = []
    for line in p.stdout:
        out.append(line)
        if t_ready is None and line.startswith("fleet ready"):
            t_ready = time.perf_counter() - t0
    rc = p.wait()
    t_exit = time.perf_counter() - t0
    after = os.times()
    if rc != 0 or t_ready is None:
        raise SystemExit(f"fleet run failed ({rc}):\n{''.join(out)[-3000:]}")
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    return {"ready": t_ready, "total": t_exit, "cpu": cpu}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--t-end", type=float, default=1.0)
    ap.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"))
    a = ap.parse_args(argv)
    res: dict[str, list[dict]] = {"forked": [], "cold": []}
    for k in range(a.runs):
        order = ("forked", "cold") if k % 2 == 0 else ("cold", "forked")
        for name in order:
            r = one(cold=name == "cold", t_end=a.t_end, mode=a.mode)
            res[name].append(r)
            print(f"run {k + 1} {name:6s}: ready {r['ready']:6.2f} s, exit {r['total']:6.2f} s, "
                  f"cpu {r['cpu']:6.2f} s", flush=True)
    med = {n: {f: statistics.median(r[f] for r in rs) for f in ("ready", "total", "cpu")} for n, rs in res.items()}
    print(f"\n{a.runs} runs each, {a.mode}, {a.t_end:g} s simulated at 100 Hz, 4 vessels "
          f"({os.cpu_count()} cores); medians:")
    for n in ("forked", "cold"):
        m = med[n]
        print(f"  {n:6s}: launch->ready {m['ready']:6.2f} s, launch->exit {m['total']:6.2f} s, cpu {m['cpu']:6.2f} s")
    f, c = med["forked"], med["cold"]
    print(f"  cold / forked: ready {c['ready'] / f['ready']:.2f}x, exit {c['total'] / f['total']:.2f}x, "
          f"cpu {c['cpu'] / f['cpu']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
