"""Memory of a running fleet, per process: RSS, and what each process really costs (PSS, USS).

    .venv/bin/python benchmarks/bench_memory.py [--agents 4 16] [--settle 8]

For each fleet size N: the ring scenario of bench_realtime.py in lockstep (`fleet run RING --mode
lockstep --forever --pace 1`, paced at real time so that it stays up), once with its nodes forked
from the warm fork server (the default) and once with `--cold-start` (a fresh interpreter each).
After the launcher's "fleet ready" line and --settle s of running, every process of the run is
read once (psutil `memory_full_info`: RSS, PSS = its private pages plus its share of pages shared
with other processes, USS = its private pages only), then the run is stopped (SIGTERM).

RSS counts every page a process maps, shared or not: forked nodes share the fork server's
imported numpy/numba/zenoh/LLVM pages, so their RSS overstates what one more vessel costs. PSS
summed over processes is the machine's real total; an agent's USS is what one more agent adds.
Printed per variant: MiB per role (median over the agents), the fleet's total RSS and PSS, and the
cost of one more vessel estimated from the two fleet sizes (total PSS difference / vessel
difference), then the ratios cold / forked measured in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_realtime import process_role, ring_scenario  # noqa: E402
from helpers_proc import FleetRun  # noqa: E402

MIB = 2**20


def sample(fr: FleetRun) -> dict[str, list[dict[str, float]]]:
    """{role: [{rss, pss, uss} MiB per process]} of every process of the run now (the launcher and
    a fork server included, as "launcher" and "fork-server")."""
    out: dict[str, list[dict[str, float]]] = {}
    procs = [psutil.Process(fr.proc.pid), *fr.group.descendants(fr.proc)]
    for p in procs:
        try:
            m = p.memory_full_info()
            role = process_role(p.cmdline())
        except (psutil.Error, ValueError, IndexError):
            continue
        out.setdefault(role, []).append({"rss": m.rss / MIB, "pss": m.pss / MIB, "uss": m.uss / MIB})
    return out


def one(*, n: int, cold: bool, settle: float, tmp: Path) -> dict[str, list[dict[str, float]]]:
    scen = tmp / f"ring{n}.toml"
    scen.write_text(ring_scenario(n, 60.0, 100.0))
    fr = FleetRun([str(scen), "--mode", "lockstep", "--control-rate", "100", "--forever", "--pace", "1",
                   *(["--cold-start"] if cold else [])], tmp / f"run{n}{'c' if cold else 'f'}", tag="mem")
    try:
        fr.start()
        fr.wait_ready(timeout=600)
        deadline = time.monotonic() + settle
        while time.monotonic() < deadline and fr.proc.poll() is None:
            time.sleep(0.2)
        if fr.proc.poll() is not None:
            raise SystemExit(f"the fleet of {n} stopped early:\n{fr.stderr()[-3000:]}")
        return sample(fr)
    finally:
        fr.cleanup()


def total(s: dict[str, list[dict[str, float]]], key: str) -> float:
    return sum(p[key] for ps in s.values() for p in ps)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[4, 16])
    ap.add_argument("--settle", type=float, default=8.0, help="s of running after ready before the sample")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench-memory-"))
    res: dict[tuple[str, int], dict] = {}
    for n in a.agents:
        for variant in ("forked", "cold"):
            res[(variant, n)] = one(n=n, cold=variant == "cold", settle=a.settle, tmp=tmp)
    roles = ["agent", "plant", "netem", "router", "launcher", "fork-server"]
    for (variant, n), s in res.items():
        print(f"\n{variant}, {n} agents: MiB per process (agents: median of {len(s.get('agent', []))})")
        print(f"  {'role':12s} {'RSS':>8s} {'PSS':>8s} {'USS':>8s}")
        for r in roles:
            if r not in s:
                continue
            med = {k: statistics.median(p[k] for p in s[r]) for k in ("rss", "pss", "uss")}
            print(f"  {r:12s} {med['rss']:8.1f} {med['pss']:8.1f} {med['uss']:8.1f}")
        print(f"  fleet total: RSS {total(s, 'rss'):.0f} MiB, PSS {total(s, 'pss'):.0f} MiB "
              f"({sum(len(v) for v in s.values())} processes)")
    if len(a.agents) >= 2:
        lo, hi = min(a.agents), max(a.agents)
        print(f"\none more vessel (total PSS difference {lo} -> {hi} agents / {hi - lo}):")
        per = {}
        for variant in ("forked", "cold"):
            per[variant] = (total(res[(variant, hi)], "pss") - total(res[(variant, lo)], "pss")) / (hi - lo)
            print(f"  {variant:7s} {per[variant]:6.1f} MiB -> 64 vessels ~ "
                  f"{total(res[(variant, lo)], 'pss') + per[variant] * (64 - lo):.0f} MiB in all")
        print(f"  ratio cold / forked: {per['cold'] / per['forked']:.2f}x")
    for n in a.agents:
        f, c = res[("forked", n)], res[("cold", n)]
        print(f"{n} agents, total PSS cold / forked: {total(c, 'pss') / total(f, 'pss'):.2f}x; "
              f"agent RSS cold / forked: {statistics.median(p['rss'] for p in c['agent']) / statistics.median(p['rss'] for p in f['agent']):.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
