"""Soak: a realtime fleet under loss with one agent restart; crashes, memory growth and timing.

    .venv/bin/python benchmarks/soak.py [--agents 16] [--t-end 120] [--rate 100] [--loss 20] [--restart-at 20]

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
from fleet.transport import keys, wire  # noqa: E402
from helpers_proc import FleetRun, zenoh_client  # noqa: E402


#: a leak grows a process's RSS steadily: the check looks at three consecutive windows over the last
#: half of the run (the first half is warm-up: imports, numba, zenoh buffers; measured in a 240 s run
#: of this soak on a loaded machine, the netem node's RSS rose 91.8 -> 99.1 -> 101.5 MiB over the
#: first 20 % (~70 s of wall time) and stayed within 0.7 MiB of that after, which a 60 s run whose
#: windows began at a quarter took for a leak) and calls
#: a process leaking when its RSS grew by more than LEAK_MIB + LEAK_FRAC x RSS in EVERY window. A
#: one-off step is not a leak (seen here: every agent +19.7 MiB at one instant of a loaded run, the
#: router and netem node at the same instant; reported, not failed). A leak of one 200 B pose per
#: step at 100 Hz on 16 links would be ~1 MiB per process-window of the soak; the bound is a
#: few times that. The windows end where the fleet's sim clock reached t_end: what comes after is
#: the shutdown, no steady state (measured in loaded runs, in the last samples: the plant +18.7 and
#: +26.5 MiB assembling its result, the router +16.1 MiB, the netem node +16.7 MiB, which failed
#: the check when the windows ran to the last sample).
LEAK_MIB = 1.0
LEAK_FRAC = 0.005


def rss_by_pid(fr: FleetRun) -> dict[int, tuple[str, float]]:
    """{pid: (role, RSS MiB)} of every node of the run now."""
    out: dict[int, tuple[str, float]] = {}
    for p in fr.nodes():
        try:
            out[p.pid] = (role_of(p.cmdline()), p.memory_info().rss / 2**20)
        except (psutil.Error, ValueError, IndexError):
            pass
    return out


def recording_counts(path: Path) -> dict:
    """The ``fleet.counts`` metadata of a finalised recording (the recorder's received-vs-published
    counts), read with the mcap library's indexed reader (no message is loaded)."""
    import json

    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == "fleet.counts":
                return json.loads(m.metadata["json"])
    return {}


def run_soak(*, agents: int = 16, t_end: float = 120.0, rate: float = 100.0, loss: float = 20.0,
             restart_at: float = 20.0, record: bool = False, tmp: Path | None = None, cold_start: bool = False) -> dict:
    """One soak run (see the module docstring); returns its figures:
    rc, report (the --json line), victim, crashes (restarts other than the victim's), rss (pid ->
    [(wall s after ready, role, MiB, the fleet's sim s then)]), growth (pid -> (role, MiB at the half,
    MiB at the end of the running phase)),
    counts (with ``record``: the recording's received-vs-published counts; the launcher's recorder
    is then one of the processes sampled), stderr (the launcher's) and the run's folder."""
    tmp = tmp or Path(tempfile.mkdtemp(prefix="soak-"))
    victim = agents // 2 + 1
    scen = tmp / f"ring{agents}.toml"
    scen.write_text(ring_scenario(agents, t_end, rate)
                    + f'\n[[faults]]\nat = {restart_at}\nnode = "agent{victim}"\naction = "restart"\n')
    mcap = tmp / "soak.mcap"
    fr = FleetRun([str(scen), "--mode", "realtime", "--control-rate", f"{rate:g}", "--t-end", f"{t_end:g}",
                   "--netem", f"loss {loss:g}%", "--restart", "on-failure", "--allow-slip", "--json",
                   "--start-timeout", "300", *(["--record", str(mcap)] if record else []),
                   *(["--cold-start"] if cold_start else [])], tmp / "run", tag="soak")
    series: dict[int, list[tuple[float, str, float, float]]] = {}
    try:
        fr.start()
        fr.wait_ready(timeout=600)
        t_ready = time.monotonic()
        with zenoh_client(fr.endpoint) as zs:  # the fleet's sim clock: each sample says how far the run was
            clock = {"t": 0.0}
            dec = wire.Decoder(wire.Clock)

            def on_clock(sample) -> None:
                m = dec.decode(sample.payload.to_bytes())
                if m is not None:
                    clock["t"] = max(clock["t"], float(m.t))

            zs.declare_subscriber(keys.clock(run=fr.run_id), on_clock)
            while fr.proc.poll() is None:
                now, sim_t = time.monotonic() - t_ready, clock["t"]
                for pid, (role, mib) in rss_by_pid(fr).items():
                    series.setdefault(pid, []).append((now, role, mib, sim_t))
                time.sleep(0.5)
        rc = fr.wait(timeout=300)
    finally:
        fr.cleanup()
    rep = fr.json() if rc in (0, 3) else {}
    # the windows cover the run while it ran: samples until the plant's clock reached its end (or the
    # last one it reached, for a run that ended early); the shutdown after it (the plant assembling
    # its result, sessions closing, the recorder's final drain) is no steady state
    t_last = max((x[3] for ser in series.values() for x in ser), default=0.0)
    t_stop = min(t_end, t_last) - 2.0 / rate
    growth, windows = {}, {}
    for pid, ser in series.items():
        ser = [x for x in ser if x[3] < t_stop] or ser[:1]
        if ser[-1][0] - ser[0][0] < 20.0:  # (a node that lived less than 20 s: the restarted one)
            continue
        t0, t1 = ser[0][0], ser[-1][0]

        def at(frac, ser=ser, t0=t0, t1=t1):
            return min(ser, key=lambda x: abs(x[0] - (t0 + frac * (t1 - t0))))[2]

        growth[pid] = (ser[0][1], at(0.5), ser[-1][2])
        windows[pid] = (ser[0][1], [at(0.5), at(2 / 3), at(5 / 6), ser[-1][2]])
    import json

    (tmp / "rss.json").write_text(json.dumps({str(k): v for k, v in series.items()}))  # for a look afterwards
    counts = recording_counts(mcap) if record and mcap.exists() else None
    return {"rc": rc, "report": rep, "victim": victim, "rss": series, "growth": growth, "windows": windows, "dir": tmp,
            "crashes": [r for r in rep.get("restarts", []) if r["node"] != f"agent{victim}"],
            "record": record, "counts": counts, "stderr": fr.stderr()}


def check(fig: dict) -> list[str]:
    """What a soak must hold, as failures (empty: it held): the run ended (exit 0 or 3, slips
    allowed), nothing crashed but the restarted agent, which came back, no node dropped a message
    as malformed, and no process leaked (its RSS grew by more than LEAK_MIB + LEAK_FRAC x RSS in
    each of the three windows over the last half of the run). A divergence is reported,
    not failed: on a machine that runs 16 realtime agents far behind real time (missed states,
    late taus) the formation may blow up, which is the realtime figures' subject (issue 14), not
    the soak's; the plant then ends the run early and the windows cover what ran."""
    rep, bad = fig["report"], []
    if fig["rc"] not in (0, 3):
        return [f"the run exited {fig['rc']}"]
    if fig["crashes"]:
        bad.append(f"crashed: {fig['crashes']}")
    back = [d for d in rep.get("departures", []) if d["agent"] == fig["victim"] and d.get("rejoined_t") is not None]
    if not back:
        bad.append(f"agent {fig['victim']} did not come back: {rep.get('departures')}")
    if rep.get("dropped_messages", 0):
        bad.append(f"{rep['dropped_messages']} messages dropped as malformed")
    for pid, (role, w) in fig["windows"].items():
        if all(b - a > LEAK_MIB + LEAK_FRAC * a for a, b in zip(w, w[1:])):
            bad.append(f"{role} (pid {pid}) RSS grew in every window: " + " -> ".join(f"{x:.1f}" for x in w) + " MiB")
    if fig.get("record"):
        bad += check_recording(fig)
    return bad


def check_recording(fig: dict) -> list[str]:
    """With the launcher's recorder: the file is finalised, it recorded every vessel's state of
    every step from step 0 (the plant publishes one per step; the restarted agent's vessel has none
    while it is out, so it is left out), nothing malformed, and the recorder did not fail."""
    counts, bad = fig["counts"], []
    if not counts:
        return ["no finalised recording (no fleet.counts in the file)"]
    if "the recorder failed" in fig["stderr"]:
        bad.append("the launcher says the recorder failed")
    per = counts.get("per_step", {})
    n = sum(1 for k in per if k.endswith("/state"))
    if n < fig["victim"]:
        bad.append(f"states of {n} vessels recorded")
    for key, c in per.items():
        if key.endswith("/state") and key != f"vessel/{fig['victim']}/state" and c["missing"]:
            bad.append(f"{key}: {c['missing']} of {c['published']} steps missing in the recording")
    if sum(counts.get("dropped", {}).values()):
        bad.append(f"recorder dropped malformed messages: {counts['dropped']}")
    return bad


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=16)
    ap.add_argument("--t-end", type=float, default=120.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--loss", type=float, default=20.0, help="loss on every link, %%")
    ap.add_argument("--restart-at", type=float, default=20.0, help="simulated s of the scheduled restart of one agent")
    ap.add_argument("--record", action="store_true", help="with the launcher's recorder (--record), checked too")
    ap.add_argument("--cold-start", action="store_true", help="nodes as fresh interpreters (fleet run --cold-start), "
                    "not forked from the warm fork server")
    args = ap.parse_args()
    print(f"soak: {args.agents} agents, realtime {args.rate:g} Hz, {args.t_end:g} s, loss {args.loss:g} % on every "
          f"link, agent {args.agents // 2 + 1} restarted at {args.restart_at:g} s (a [[faults]] restart)", flush=True)
    fig = run_soak(agents=args.agents, t_end=args.t_end, rate=args.rate, loss=args.loss, restart_at=args.restart_at,
                   record=args.record, cold_start=args.cold_start)
    rep = fig["report"]
    print(f"  launcher exit {fig['rc']}; restarts {rep.get('restarts')}; departures {rep.get('departures')}; "
          f"dead at the end {rep.get('dead_agents')}; diverged {rep.get('diverged')}; "
          f"dropped messages {rep.get('dropped_messages')}; poses netem shed behind real time {rep.get('netem_shed')}")
    print(f"  crashes other than the restart: {len(fig['crashes'])} {fig['crashes'] or ''}")
    by_role: dict[str, list[tuple[float, float]]] = {}
    for role, half, end in fig["growth"].values():
        by_role.setdefault("agent" if role.startswith("agent") else role, []).append((half, end))
    print("  RSS MiB at the run's half -> end (max growth per role; steps included): " + ", ".join(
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
    if fig["counts"]:
        st = [c for k, c in fig["counts"]["per_step"].items() if k.endswith("/state")]
        print(f"  recording: states of {len(st)} vessels, {sum(c['received'] for c in st)} received, "
              f"{sum(c['missing'] for c in st)} missing (the restarted vessel's while it was out included)")
    bad = check(fig)
    print("  check: " + ("held" if not bad else "FAILED: " + "; ".join(bad)))
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main())
