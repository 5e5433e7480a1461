"""Realtime emulator load test: period jitter, missed deadlines and CPU per process for N agents.

    .venv/bin/python benchmarks/bench_realtime.py [--agents 4 16 32] [--t-end 10] [--rate 100] [--layout three|hub|both]

For each N, a scenario is built programmatically (a temp TOML from scenarios/paper.toml with N
vessels on a ring graph, b_i = 1, slots on a circle of 10 m spacing, every vessel started on its slot:
reference "slots", a straight-line cruise at 1.5 m/s) and run with `fleet run --mode realtime --control-rate RATE --t-end T --json`.
Printed per N: the agents' p99 period jitter (the launcher reports the worst agent's p99; the
jitter is |interval between answered states - k h|), state-to-tau p50, missed deadlines (states an
agent never answered) and their ratio, rms |e|, and the CPU of every process over the steady part
of the run (from 1 s after ready to the end; psutil cpu_times, % of one core; the machine has
os.cpu_count() cores). Target with 16 agents: p99 jitter <= 2 ms and < 1 % missed.

A run stops at divergence (the plant's check): the figures are then those of the part that ran, and
the line says so. The controller tolerates no input delay at 100 Hz (one 10 ms sample of delay
diverges in 0.13-0.25 s in the engine), so every agent must answer each state within the period.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from helpers_proc import PAPER, FleetRun, argv_of, is_fork_server  # noqa: E402

SPACING = 10.0


def ring_scenario(n: int, t_end: float, rate: float, speed: float = 1.5) -> str:
    """paper.toml with N vessels on a ring (b_i = 1), slots on a circle, started on the slots, the
    reference a straight line at `speed` m/s along x (0: station keeping)."""
    base = PAPER.read_text()
    head, rest = base.split("[[vessels]]", 1)
    tail = rest[rest.index("[trajectory]"):]
    # a cruise (straight line at 1.5 m/s) rather than the paper's 30 m/s start: this is a load test
    tail = re.sub(r'\[trajectory\]\nkind = "paper"\n',
                  f'[trajectory]\nkind = "line"\nvelocity = [{speed}, 0.0, 0.0]\norigin = [0.0, 0.0, 0.0]\n', tail)
    assert 'kind = "line"' in tail
    head = re.sub(r'(?m)^name = .*$', f'name = "ring{n}"', head)
    head = re.sub(r'(?m)^description = .*$', f'description = "{n} vessels on a ring, b_i = 1 (bench_realtime)"', head)
    head = re.sub(r'(?m)^t_end = .*$', f"t_end = {t_end}", head)
    head = re.sub(r'(?m)^reference = .*$', 'reference = "slots"', head)
    head = re.sub(r'(?m)^control_hz = .*$', f"control_hz = {rate}", head)
    r = SPACING * n / (2 * math.pi) if n > 2 else SPACING / 2
    pos = [(r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n)) for i in range(n)]
    out = [head.rstrip() + "\n"]
    for x, y in pos:
        out.append(f"[[vessels]]\neta0 = [{x:.4f}, {y:.4f}, 0.0, 0.0, 0.0, 0.0]\n")
    edges = [(i + 1, (i + 1) % n + 1) for i in range(n)]
    out.append("\n[graph]\nedges = [" + ", ".join(f"[{i}, {j}]" for i, j in edges) + "]\n")
    out.append("b = [" + ", ".join("1.0" for _ in range(n)) + "]\n\n")
    for i, j in edges:
        (xi, yi), (xj, yj) = pos[i - 1], pos[j - 1]
        out.append(f"[[formation.delta]]\ni = {i}\nj = {j}\nd = [{xi - xj:.6f}, {yi - yj:.6f}, 0.0]\n")
    out.append("\n" + tail)
    return "".join(out)


def role_of(cmdline: list[str]) -> str:
    cmdline = argv_of(cmdline)  # a node forked by the fork server shows its command line as one title
    if "fleet.transport.router" in cmdline:
        return "router"
    role = cmdline[cmdline.index("fleet") + 1]
    return role + cmdline[cmdline.index("--id") + 1] if role == "agent" else role


def cpu_seconds(procs: dict[int, psutil.Process]) -> dict[int, float]:
    """User + system CPU seconds of each process so far, by pid (one that is gone is left out)."""
    out = {}
    for pid, p in procs.items():
        try:
            t = p.cpu_times()
            out[pid] = t.user + t.system
        except psutil.Error:
            pass
    return out


def process_role(cmdline: list[str]) -> str:
    """The role of any process of a run, the agents pooled: "agent", "plant", "netem", "router",
    "record", "launcher" (``fleet run``), "demo" (``fleet demo``: the viewer) or "fork-server"."""
    if is_fork_server(cmdline):
        return "fork-server"
    role = role_of(cmdline)
    return "agent" if role.startswith("agent") else {"run": "launcher"}.get(role, role)


#: a bare subscriber to every key of a run (``--listener-pairs``): counts what it gets, nothing else
LISTENER = """
import sys, signal, threading
sys.path.insert(0, {root!r})
from fleet.transport.session import make_config, open_session
n = [0]
done = threading.Event()
signal.signal(signal.SIGTERM, lambda *a: done.set())
with open_session(make_config(mode="client", connect=[{endpoint!r}])) as s:
    sub = s.declare_subscriber("fleet/{run}/**", lambda sample: n.__setitem__(0, n[0] + 1))
    print("listening", flush=True)
    done.wait()
    sub.undeclare()
print(n[0], flush=True)
"""


def run_one(n: int, t_end: float, rate: float, tmp: Path, speed: float = 1.5, record: Path | None = None,
            hub: bool = False, listener: bool = False) -> dict:
    scen = tmp / f"ring{n}.toml"
    scen.write_text(ring_scenario(n, t_end, rate, speed))
    args = [str(scen), "--mode", "realtime", "--control-rate", f"{rate:g}", "--t-end", f"{t_end:g}", "--json",
            "--start-timeout", "240", "--allow-slip"]  # a slip is a figure here
    if record is not None:
        args += ["--record", str(record)]
    if hub:
        args.append("--hub")
    fr = FleetRun(args, tmp / f"n{n}{'-rec' if record else ''}{'-hub' if hub else ''}", tag=f"bench-rt{n}")
    t_start = time.monotonic()
    lis = None
    heard = None
    try:
        fr.start()
        fr.wait_ready(timeout=300)
        if listener:
            import subprocess

            lis = subprocess.Popen([sys.executable, "-c", LISTENER.format(root=str(ROOT), endpoint=fr.endpoint,
                                                                         run=fr.run_id)],
                                   stdout=subprocess.PIPE, text=True)
            if lis.stdout.readline().strip() != "listening":
                raise RuntimeError("the listener did not start")
        t_ready = time.monotonic()
        procs = {p.pid: p for p in fr.nodes()}
        names = {}
        for pid, p in procs.items():
            try:
                names[pid] = role_of(p.cmdline())
            except (psutil.NoSuchProcess, ValueError, IndexError):
                names[pid] = "?"
        first: dict[int, float] = {}
        last: dict[int, float] = {}
        t_first = t_last = None
        while fr.proc.poll() is None:
            now = time.monotonic()
            snap = cpu_seconds(procs)
            if now - t_ready >= 1.0 and t_first is None:
                first, t_first = snap, now
            elif t_first is not None and len(snap) == len(procs):
                last, t_last = snap, now
            try:
                fr.proc.wait(timeout=0.1)
            except Exception:  # noqa: BLE001 - TimeoutExpired
                pass
        rc = fr.wait(timeout=300)
    finally:
        if lis is not None:
            lis.terminate()
            try:
                out, _ = lis.communicate(timeout=30)
                heard = int(out.split()[-1]) if out.split() else None
            except Exception:  # noqa: BLE001 - a figure lost, not the run
                lis.kill()
                lis.wait()
        fr.cleanup()
    if rc != 0:
        raise RuntimeError(f"N={n}: fleet run failed ({rc}):\n{fr.diagnostics()}")
    rep = fr.json()
    dt = (t_last - t_first) if (t_first is not None and t_last is not None) else float("nan")
    cpu = {names[pid]: 100.0 * (last[pid] - first[pid]) / dt for pid in last if pid in first}
    return {"n": n, "report": rep, "cpu": cpu, "startup_s": t_ready - t_start, "window_s": dt, "hub": hub,
            "heard": heard}


def show(n: int, r: dict, la: float) -> None:
    rep, cpu = r["report"], r["cpu"]
    agents = sorted(v for k, v in cpu.items() if k.startswith("agent"))
    others = {k: v for k, v in cpu.items() if not k.startswith("agent")}
    jit, lat = rep.get("period_jitter_p99_ms"), rep.get("state_to_tau_p50_ms")
    missed, ratio = rep.get("missed_deadlines"), rep.get("missed_ratio")
    ok = (jit is not None and jit <= 2.0) and (ratio is not None and ratio < 0.01)
    layout = "hub" if r.get("hub") else "router, plant, netem: 3 processes"
    print(f"\nN = {n:2d} agents, {layout} (load average before {la:.2f}; {r['startup_s']:.1f} s to ready; "
          f"{rep['sim_s']:.1f} s sim in {rep['wall_s']:.2f} s wall; diverged {rep['diverged']})")
    print(f"  period jitter p99 (worst agent) {jit if jit is None else round(jit, 3)} ms; "
          f"state->tau p50 {lat if lat is None else round(lat, 3)} ms; missed {missed} "
          f"({'n/a' if ratio is None else f'{100 * ratio:.2f} %'})"
          + ("" if rep.get("rms_consensus_error") is None else f"; rms |e| {rep['rms_consensus_error']:.4g}")
          + (f"   [target for 16: p99 <= 2 ms, < 1 % missed: {'met' if ok else 'MISSED'}]" if n == 16 else ""))
    print(f"  CPU % of one core over {r['window_s']:.1f} s: total {sum(cpu.values()):.0f} % "
          f"(of {100 * os.cpu_count()} %); " + ", ".join(f"{k} {v:.0f}" for k, v in sorted(others.items()))
          + (f"; agents mean {sum(agents) / len(agents):.1f}, min {agents[0]:.1f}, max {agents[-1]:.1f}"
             if agents else ""))
    links = rep.get("links", {})
    if links:
        print(f"  links {len(links)}: sent {sum(s['sent'] for s in links.values())}, delivered "
              f"{sum(s['delivered'] for s in links.values())}, dropped {sum(s['dropped'] for s in links.values())}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[4, 16, 32])
    ap.add_argument("--t-end", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--speed", type=float, default=1.5, help="reference speed along x, m/s (0: station keeping)")
    ap.add_argument("--layout", choices=("three", "hub", "both"), default="three",
                    help="the router, plant and netem node as three processes (fleet run's default), in one "
                         "(`fleet run --hub`), or both, run after run for each N")
    ap.add_argument("--listener", action="store_true",
                    help="with --record-pairs: the 'with' arm has a bare subscriber to every key of the run (it "
                         "counts messages, writes nothing) instead of the recorder: what any full subscriber costs")
    ap.add_argument("--record-pairs", type=int, default=0, metavar="K",
                    help="instead: for each N, K pairs of runs without and with the launcher's recorder "
                         "(--record), alternating; the jitter figures of both and their medians")
    args = ap.parse_args()
    if args.record_pairs:
        return record_pairs(args)
    t0 = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix="bench-realtime-"))
    print(f"realtime benchmark at {args.rate:g} Hz, {args.t_end:g} s per run, reference {args.speed:g} m/s, python {sys.version.split()[0]}, "
          f"{os.cpu_count()} cpus")
    hubs = {"three": (False,), "hub": (True,), "both": (False, True)}[args.layout]
    for n in args.agents:
        for hub in hubs:
            la = os.getloadavg()[0]
            try:
                r = run_one(n, args.t_end, args.rate, tmp, args.speed, hub=hub)
            except Exception as exc:  # noqa: BLE001 - report and go on with the next size
                print(f"\nN = {n:2d} agents{' (hub)' if hub else ''}: FAILED: {exc}")
                continue
            show(n, r, la)
    print(f"\ntotal {time.monotonic() - t0:.1f} s")
    return 0


def record_pairs(args) -> int:
    """Does the recorder change the fleet's realtime figures? K pairs per N, run by run alternating
    without and with --record (same machine state for both arms, as far as alternation gives it)."""
    import statistics

    tmp = Path(tempfile.mkdtemp(prefix="bench-realtime-rec-"))
    if args.layout == "both":
        raise SystemExit("--record-pairs: give --layout three or hub")
    print(f"recorder pairs at {args.rate:g} Hz, {args.t_end:g} s per run, {args.record_pairs} pairs per N, "
          f"layout {args.layout}, {os.cpu_count()} cpus")
    keys_ = (("period_jitter_p99_ms", "p99 jitter ms"), ("missed_ratio", "missed"), ("late_ratio", "late"),
             ("realtime_factor", "rtf"))
    for n in args.agents:
        arms: dict[str, list[dict]] = {"without": [], "with": []}
        for k in range(args.record_pairs):
            for arm in ("without", "with"):
                rec = tmp / f"n{n}-{k}.mcap" if arm == "with" and not args.listener else None
                try:
                    r = run_one(n, args.t_end, args.rate, tmp, args.speed, record=rec, hub=args.layout == "hub",
                                listener=arm == "with" and args.listener)
                except Exception as exc:  # noqa: BLE001
                    print(f"  N={n} pair {k} {arm}: FAILED: {exc}")
                    continue
                rep = r["report"]
                arms[arm].append(rep)
                print(f"  N={n} pair {k} {arm:7s}: " + ", ".join(
                    f"{label} {rep.get(key) if rep.get(key) is None else round(rep[key], 4)}" for key, label in keys_)
                    + (f", listener heard {r['heard']} messages" if r.get("heard") is not None else ""),
                    flush=True)
        for key, label in keys_:
            med = {a: statistics.median([r[key] for r in v if r.get(key) is not None] or [float("nan")])
                   for a, v in arms.items()}
            ratio = med["with"] / med["without"] if med["without"] else float("nan")
            print(f"N={n} median {label}: without {med['without']:.4g}, with {med['with']:.4g} (ratio {ratio:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
