"""Soak: a realtime fleet under loss with one agent restart; crashes, memory growth and timing.

    .venv/bin/python benchmarks/soak.py [--agents 16] [--t-end 60] [--rate 100] [--loss 20] [--kill-at 20]

The ring scenario of bench_realtime.py (N vessels, b_i = 1, started on their slots, a 1.5 m/s cruise),
`fleet run --mode realtime --netem "loss L%" --restart on-failure --allow-slip --json`; agent
N/2 + 1 is SIGKILLed when the plant's clock passes --kill-at and the launcher restarts it.
Printed: whether any node crashed (other than the killed one), the restart and the rejoin, the
RSS of every role at 10 s of wall time after ready and at the end (growth, MiB), the realtime figures
(realtime factor, late steps, missed states, p99 jitter) and rms |e| over the last 5 s.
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


def rss_by_role(fr: FleetRun) -> dict[str, float]:
    out: dict[str, float] = {}
    for p in fr.nodes():
        try:
            role = role_of(p.cmdline())
            role = "agent" if role.startswith("agent") else role
            out[role] = max(out.get(role, 0.0), p.memory_info().rss / 2**20)
        except (psutil.Error, ValueError, IndexError):
            pass
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=16)
    ap.add_argument("--t-end", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--loss", type=float, default=20.0, help="loss on every link, %%")
    ap.add_argument("--kill-at", type=float, default=20.0, help="simulated s at which one agent is killed")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="soak-"))
    scen = tmp / f"ring{args.agents}.toml"
    scen.write_text(ring_scenario(args.agents, args.t_end, args.rate))
    victim = args.agents // 2 + 1
    fr = FleetRun([str(scen), "--mode", "realtime", "--control-rate", f"{args.rate:g}", "--t-end", f"{args.t_end:g}",
                   "--netem", f"loss {args.loss:g}%", "--restart", "on-failure", "--allow-slip", "--json",
                   "--start-timeout", "300"], tmp / "run", tag="soak")
    print(f"soak: {args.agents} agents, realtime {args.rate:g} Hz, {args.t_end:g} s, loss {args.loss:g} % on every "
          f"link, agent {victim} killed at {args.kill_at:g} s (restart on failure)", flush=True)
    try:
        fr.start()
        fr.wait_ready(timeout=600)
        t_ready = time.monotonic()
        early = None
        end: dict[str, float] = {}
        killed = False
        from fleet import keys, wire

        with zenoh_client(fr.endpoint) as s:
            clock = wire.LatestInbox()
            s.declare_subscriber(keys.clock(run=fr.run_id), clock)
            dec = wire.Decoder(wire.Clock)
            while fr.proc.poll() is None:
                if early is None and time.monotonic() - t_ready >= 10.0:
                    early = rss_by_role(fr)
                if not killed:
                    for _, payload in clock.take().items():
                        c = dec.decode(payload)
                        if c is not None and c.t >= args.kill_at:
                            fr.node("agent", "--id", str(victim)).send_signal(signal.SIGKILL)
                            killed = True
                            print(f"  SIGKILL agent {victim} at t = {c.t:.2f} s (sim), "
                                  f"{time.monotonic() - t_ready:.1f} s after ready", flush=True)
                now_rss = rss_by_role(fr)
                if early is not None and set(early) <= set(now_rss):  # the last sample with every role alive
                    end = now_rss
                time.sleep(0.5)
        rc = fr.wait(timeout=300)
    finally:
        fr.cleanup()
    rep = fr.json() if rc in (0, 3) else {}
    print(f"  launcher exit {rc}; restarts {rep.get('restarts')}; departures {rep.get('departures')}; "
          f"dead at the end {rep.get('dead_agents')}; diverged {rep.get('diverged')}")
    crashed = [r for r in rep.get("restarts", []) if r["node"] != f"agent{victim}"]
    print(f"  crashes other than the kill: {len(crashed)} {crashed if crashed else ''}")
    if early:
        print("  RSS MiB (max per role) 10 s after ready -> end: "
              + ", ".join(f"{k} {early[k]:.0f} -> {end.get(k, float('nan')):.0f} ({end.get(k, 0) - early[k]:+.1f})"
                          for k in sorted(early)))
    rtf, late, miss = rep.get("realtime_factor"), rep.get("late_ratio"), rep.get("missed_ratio")
    print(f"  realtime factor {rtf if rtf is None else round(rtf, 3)}, late steps "
          f"{'n/a' if late is None else f'{100 * late:.1f} %'}, missed states {'n/a' if miss is None else f'{100 * miss:.1f} %'}, "
          f"p99 jitter {rep.get('period_jitter_p99_ms')} ms, rms |e| (last 5 s) {rep.get('rms_consensus_error')}")
    links = rep.get("links", {})
    if links:
        sent = sum(v["sent"] for v in links.values())
        dlv = sum(v["delivered"] for v in links.values())
        print(f"  links {len(links)}: delivered {dlv} of {sent} ({100 * dlv / max(1, sent):.1f} %)")
    return 0 if rc in (0, 3) and not crashed else 1


if __name__ == "__main__":
    sys.exit(main())
