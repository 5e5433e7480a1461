"""Soak: a realtime fleet under loss with one agent restart; crashes, memory growth and timing.

    .venv/bin/python benchmarks/soak.py [--agents 16] [--t-end 60] [--rate 100] [--loss 20] [--restart-at 20]

The ring scenario of bench_realtime.py (N vessels, b_i = 1, started on their slots, a 1.5 m/s cruise),
`fleet run --mode realtime --netem "loss L%" --restart on-failure --allow-slip --json`, with a
scheduled restart of agent N/2 + 1 (`[[faults]] action = "restart"`: SIGKILL when the plant's clock
passes --restart-at, started again 1 s later). Printed: whether any node crashed (other than the
restarted one), the restart and the rejoin, the RSS of every process sampled every 0.5 s (growth
over the second half, MiB), the realtime figures (realtime factor, late steps, missed states, p99
jitter), rms |e| over the last 5 s, and the check (`check`: what `tests/test_soak.py` asserts).
A machine of this kind runs 16 realtime agents behind real time (issue 14): the figures then show
the slip; the soak's question is whether anything crashes or grows.
"""

from __future__ import annotations

import argparse
import signal
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_realtime import ring_scenario, role_of  # noqa: E402
from helpers_proc import FleetRun, zenoh_client  # noqa: E402


#: what the check allows a process's RSS to grow over the second half of the run: MiB, and a
#: fraction of its RSS at the half (a leak of one pose per step, 200 B at 100 Hz x 16 links, would
#: be ~10 MiB per 30 s per process; warm-up growth (numba, zenoh buffers) is over by the half)
RSS_GROWTH_MIB = 6.0
RSS_GROWTH_FRAC = 0.03


def rss_by_pid(fr: FleetRun) -> dict[int, tuple[str, float]]:
    """{pid: (role, RSS MiB)} of every node of the run now."""
    out: dict[int, tuple[str, float]] = {}
    for p in fr.nodes():
        try:
            out[p.pid] = (role_of(p.cmdline()), p.memory_info().rss / 2**20)
        except (psutil.Error, ValueError, IndexError):
            pass
    return out


def run_soak(*, agents: int = 16, t_end: float = 60.0, rate: float = 100.0, loss: float = 20.0,
             restart_at: float = 20.0, tmp: Path | None = None) -> dict:
    """One soak run (see the module docstring); returns its figures:
    rc, report (the --json line), victim, crashes (restarts other than the victim's), rss (pid ->
    [(wall s after ready, role, MiB)]), growth (pid -> (role, MiB at the half, MiB at the end)),
    and the run's folder."""
    tmp = tmp or Path(tempfile.mkdtemp(prefix="soak-"))
    victim = agents // 2 + 1
    scen = tmp / f"ring{agents}.toml"
    scen.write_text(ring_scenario(agents, t_end, rate)
                    + f'\n[[faults]]\nat = {restart_at}\nnode = "agent{victim}"\naction = "restart"\n')
    fr = FleetRun([str(scen), "--mode", "realtime", "--control-rate", f"{rate:g}", "--t-end", f"{t_end:g}",
                   "--netem", f"loss {loss:g}%", "--restart", "on-failure", "--allow-slip", "--json",
                   "--start-timeout", "300"], tmp / "run", tag="soak")
    series: dict[int, list[tuple[float, str, float]]] = {}
    try:
        fr.start()
        fr.wait_ready(timeout=600)
        t_ready = time.monotonic()
        while fr.proc.poll() is None:
            now = time.monotonic() - t_ready
            for pid, (role, mib) in rss_by_pid(fr).items():
                series.setdefault(pid, []).append((now, role, mib))
            time.sleep(0.5)
        rc = fr.wait(timeout=300)
    finally:
        fr.cleanup()
    rep = fr.json() if rc in (0, 3) else {}
    growth = {}
    for pid, ser in series.items():
        if ser[-1][0] - ser[0][0] < 20.0:  # (a node that lived less than 20 s: the restarted one)
            continue
        t0, t1 = ser[0][0], ser[-1][0]
        half = min(ser, key=lambda x: abs(x[0] - (t0 + t1) / 2))
        growth[pid] = (ser[0][1], half[2], ser[-1][2])
    return {"rc": rc, "report": rep, "victim": victim, "rss": series, "growth": growth, "dir": tmp,
            "crashes": [r for r in rep.get("restarts", []) if r["node"] != f"agent{victim}"]}


def check(fig: dict) -> list[str]:
    """What a soak must hold, as failures (empty: it held): the run ended (exit 0 or 3, slips
    allowed), nothing crashed but the restarted agent, which came back, no vessel diverged, no node
    dropped a message as malformed, and no process's RSS grew more than RSS_GROWTH_MIB +
    RSS_GROWTH_FRAC x its RSS over the second half of the run."""
    rep, bad = fig["report"], []
    if fig["rc"] not in (0, 3):
        return [f"the run exited {fig['rc']}"]
    if fig["crashes"]:
        bad.append(f"crashed: {fig['crashes']}")
    back = [d for d in rep.get("departures", []) if d["agent"] == fig["victim"] and d.get("rejoined_t") is not None]
    if not back:
        bad.append(f"agent {fig['victim']} did not come back: {rep.get('departures')}")
    if rep.get("diverged"):
        bad.append("diverged")
    if rep.get("dropped_messages", 0):
        bad.append(f"{rep['dropped_messages']} messages dropped as malformed")
    for pid, (role, half, end) in fig["growth"].items():
        if end - half > RSS_GROWTH_MIB + RSS_GROWTH_FRAC * half:
            bad.append(f"{role} (pid {pid}) RSS grew {half:.1f} -> {end:.1f} MiB over the second half")
    return bad


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=16)
    ap.add_argument("--t-end", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--loss", type=float, default=20.0, help="loss on every link, %%")
    ap.add_argument("--restart-at", type=float, default=20.0, help="simulated s of the scheduled restart of one agent")
    args = ap.parse_args()
    print(f"soak: {args.agents} agents, realtime {args.rate:g} Hz, {args.t_end:g} s, loss {args.loss:g} % on every "
          f"link, agent {args.agents // 2 + 1} restarted at {args.restart_at:g} s (a [[faults]] restart)", flush=True)
    fig = run_soak(agents=args.agents, t_end=args.t_end, rate=args.rate, loss=args.loss, restart_at=args.restart_at)
    rep = fig["report"]
    print(f"  launcher exit {fig['rc']}; restarts {rep.get('restarts')}; departures {rep.get('departures')}; "
          f"dead at the end {rep.get('dead_agents')}; diverged {rep.get('diverged')}; "
          f"dropped messages {rep.get('dropped_messages')}")
    print(f"  crashes other than the restart: {len(fig['crashes'])} {fig['crashes'] or ''}")
    by_role: dict[str, list[tuple[float, float]]] = {}
    for role, half, end in fig["growth"].values():
        by_role.setdefault("agent" if role.startswith("agent") else role, []).append((half, end))
    print("  RSS MiB at the run's half -> end (max growth per role): " + ", ".join(
        f"{r} {max(v, key=lambda x: x[1] - x[0])[0]:.0f} -> {max(v, key=lambda x: x[1] - x[0])[1]:.0f} "
        f"({max(e - h for h, e in v):+.1f})" for r, v in sorted(by_role.items())))
    rtf, late, miss = rep.get("realtime_factor"), rep.get("late_ratio"), rep.get("missed_ratio")
    print(f"  realtime factor {rtf if rtf is None else round(rtf, 3)}, late steps "
          f"{'n/a' if late is None else f'{100 * late:.1f} %'}, missed states {'n/a' if miss is None else f'{100 * miss:.1f} %'}, "
          f"p99 jitter {rep.get('period_jitter_p99_ms')} ms, rms |e| (last 5 s) {rep.get('rms_consensus_error')}")
    links = rep.get("links", {})
    if links:
        sent = sum(v["sent"] for v in links.values())
        dlv = sum(v["delivered"] for v in links.values())
        print(f"  links {len(links)}: delivered {dlv} of {sent} ({100 * dlv / max(1, sent):.1f} %)")
    bad = check(fig)
    print("  check: " + ("held" if not bad else "FAILED: " + "; ".join(bad)))
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main())
