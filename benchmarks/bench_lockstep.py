"""Lockstep emulator speed: real-time factor and per-step cost against the raw zenoh hops.

    .venv/bin/python benchmarks/bench_lockstep.py [--steps 2000] [--hop-count 1000] [--profile DIR] [--no-16]
    .venv/bin/python benchmarks/bench_lockstep.py --pairs K

For the paper's 4 vessels (4 agent processes + plant + netem + router, `fleet run`), at 100 Hz and
at 1 kHz control, each run `--steps` lockstep steps:
- from `--json`: RTF = sim_s / wall_s and the per-step wall cost wall_s / steps (nothing subtracted:
  the plant's wall clock starts at step 0 and includes the first-call warm-up of its step functions);
- from the plant's clock messages (our own zenoh client; one every control_hz/20 steps, stamped
  with the plant's wall time): the steady per-step cost (median slope after the first sim second);
- CPU seconds of every process over the run (psutil), per step.
Beside them, in the same benchmark run, the raw zenoh one-way hop and round trip between two client
processes through a Python router (benchmarks/bench_zenoh_hops.measure). A lockstep step needs four
sequential hops (state -> agent, pose -> netem, bundle -> agent, tau -> plant), each one
client -> router -> client; the target is step <= 1.5 x (4 x one-way hop), and >= 10x real time at
100 Hz. Each run twice: the router, plant and netem node as three processes (the default), and
with `fleet run --hub` (one process; its netem node takes the poses from the plant in process and
each bundle carries its agent's state, so a step is two sequential one-leg hops, bundle -> agent and
tau -> hub: its floor is 2 x the raw one-leg hop, measured peer to peer; 4 x is printed beside it,
the design's four hops at one leg each). Then (unless --no-16) a 16-vessel ring at 100 Hz in both
layouts (target >= 3x real time). With --profile DIR, one more 100 Hz run with every node under cProfile (DIR/<node>.prof,
top functions printed).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_realtime import cpu_seconds, role_of  # noqa: E402
from helpers_proc import PAPER, FleetRun, ProcGroup, free_port, node_argv, wait_until, zenoh_client  # noqa: E402


def hops(count: int, topology: str = "router") -> dict[str, float]:
    """One-way (1 kHz paced) and round trip, p50/p99/mean in us: through a Python router (two legs,
    client -> router -> client), or "peer" (one leg, as an agent to the hub)."""
    from bench_zenoh_hops import measure

    lines = measure(topology, count)
    out: dict[str, float] = {}
    for line in lines:
        m = re.search(r"p50\s+([\d.]+) us\s+p99\s+([\d.]+) us\s+mean\s+([\d.]+) us", line)
        if not m:
            continue
        kind = "oneway" if "one-way" in line else "rtt"
        out[f"{kind}_p50"], out[f"{kind}_p99"], out[f"{kind}_mean"] = map(float, m.groups())
    print("\n".join(lines))
    return out


class ClockWatch:
    def __init__(self, session, run_id: str) -> None:
        from fleet.transport import keys, wire

        self.dec = wire.Decoder(wire.Clock)
        self.samples: list[tuple[int, float]] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(keys.clock(run=run_id), self._on)

    def _on(self, sample) -> None:
        b = sample.payload.to_bytes()
        with self.lock:
            m = self.dec.decode(b)
            if m is not None:
                self.samples.append((m.step, m.wall))

    def steady_step_ms(self, skip_steps: int) -> float | None:
        with self.lock:
            s = sorted(set(self.samples))
        s = [x for x in s if x[0] >= skip_steps]
        if len(s) < 3:
            return None
        slopes = [(b[1] - a[1]) / (b[0] - a[0]) for a, b in zip(s, s[1:]) if b[0] > a[0]]
        return statistics.median(slopes) * 1e3


def lockstep_run(rate: float, steps: int, tmp: Path, *, hub: bool = False, agents: int = 4) -> dict:
    t_end = steps / rate
    scen = PAPER
    if agents != 4:  # bench_realtime's ring of N vessels (b_i = 1, started on the slots)
        from bench_realtime import ring_scenario

        scen = tmp / f"ring{agents}.toml"
        scen.write_text(ring_scenario(agents, t_end, rate))
    args = [str(scen), "--t-end", f"{t_end:g}", "--control-rate", f"{rate:g}", "--seed", "7", "--json"]
    if hub:
        args.append("--hub")
    fr = FleetRun(args, tmp, tag=f"bench-ls-{int(rate)}")
    names: dict[int, str] = {}
    procs: dict[int, psutil.Process] = {}
    last_cpu: dict[int, float] = {}
    try:
        fr.start()
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s:
            cw = ClockWatch(s, fr.run_id)
            for p in fr.nodes():
                names[p.pid] = role_of(p.cmdline())
                procs[p.pid] = p
            skip = int(min(rate, steps / 4))  # steady state: after the first sim second (or quarter)
            base_cpu = cpu_seconds(procs)
            steady_cpu: dict[int, float] | None = None
            k_steady = 0
            while fr.proc.poll() is None:
                last_cpu.update(cpu_seconds(procs))
                if steady_cpu is None and cw.samples and cw.samples[-1][0] >= skip:
                    steady_cpu, k_steady = dict(last_cpu), cw.samples[-1][0]
                try:
                    fr.proc.wait(timeout=0.05)
                except Exception:  # noqa: BLE001 - TimeoutExpired
                    pass
            rc = fr.wait(timeout=300)
            steady = cw.steady_step_ms(skip_steps=skip)
    finally:
        fr.cleanup()
    if rc != 0:
        raise RuntimeError(f"fleet run failed ({rc}):\n{fr.diagnostics()}")
    rep = fr.json()
    cpu = {names[pid]: last_cpu.get(pid, base_cpu[pid]) - base_cpu[pid] for pid in base_cpu}
    steady_cpu = steady_cpu or base_cpu
    cpu_steady = {names[pid]: (last_cpu.get(pid, steady_cpu[pid]) - steady_cpu[pid]) / max(1, steps - k_steady)
                  for pid in steady_cpu}
    return {"rate": rate, "hub": hub, "agents": agents, "steps": steps, "wall_s": rep["wall_s"], "sim_s": rep["sim_s"], "rtf": rep["rtf"],
            "step_ms": rep["wall_s"] / steps * 1e3, "steady_step_ms": steady, "cpu": cpu, "cpu_steady": cpu_steady}


def profile_run(rate: float, steps: int, outdir: Path) -> None:
    """All nodes started by hand (same command lines as the launcher), each under cProfile."""
    import pstats
    import subprocess

    outdir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    from helpers_proc import new_run_id

    rid = new_run_id("bench-prof")
    extra = ["--t-end", f"{steps / rate:g}", "--control-rate", f"{rate:g}", "--seed", "7", "--time-mode", "lockstep"]
    g = ProcGroup(run_ids=[rid])
    try:
        rout = outdir / "router.out"
        g.start([sys.executable, "-m", "fleet.transport.router", "--listen", ep, "--run", rid], log=outdir / "router.log",
                stdout=rout)
        wait_until(lambda: "router listening" in rout.read_text(), timeout=30, what="router")

        def prof(name: str, role: str, more: list[str]) -> subprocess.Popen:
            argv = node_argv(role, PAPER, run_id=rid, endpoint=ep, extra=[*extra, *more])
            argv = [sys.executable, "-m", "cProfile", "-o", str(outdir / f"{name}.prof")] + argv[1:]
            return g.start(argv, log=outdir / f"{name}.log")

        nodes = [prof("netem", "netem", [])] + [prof(f"agent{i}", "agent", ["--id", str(i)]) for i in (1, 2, 3, 4)]
        plant = prof("plant", "plant", ["--result", str(outdir / "result.npz")])
        plant.wait(timeout=300)
        for p in nodes:  # SIGTERM: the nodes return from main and cProfile writes its file
            p.terminate()
        for p in nodes:
            p.wait(timeout=30)
    finally:
        g.cleanup()
    import numpy as np

    with np.load(outdir / "result.npz") as r:
        wall = float(r["wall_s"])
    print(f"\nprofiled 100 Hz run: {steps} steps in {wall:.2f} s ({wall / steps * 1e3:.2f} ms/step under cProfile)")
    for name in ("plant", "netem", "agent2"):
        f = outdir / f"{name}.prof"
        if not f.exists():
            print(f"  {name}: no profile written")
            continue
        print(f"\n--- {name}: top by own time")
        st = pstats.Stats(str(f))
        st.sort_stats("tottime").print_stats(r"(fleet|agents|plant|netem)/|Publisher|SimpleQueue|msgspec|numpy", 14)


def layout_pairs(k: int, steps: int, tmp: Path) -> int:
    """K pairs (three processes, then the hub) of the 4-agent run at 100 Hz: medians and ratios."""
    three, hub, ratios = [], [], []
    for i in range(k):
        a = lockstep_run(100.0, steps, tmp, hub=False)["rtf"]
        b = lockstep_run(100.0, steps, tmp, hub=True)["rtf"]
        three.append(a)
        hub.append(b)
        ratios.append(b / a)
        print(f"pair {i + 1}: three processes {a:.2f}x, hub {b:.2f}x real time (hub / three {b / a:.2f})", flush=True)
    print(f"\n4 agents, 100 Hz, {steps} steps, {k} pairs: three processes median {statistics.median(three):.2f}x, "
          f"hub median {statistics.median(hub):.2f}x real time; hub / three: median {statistics.median(ratios):.2f} "
          f"({min(ratios):.2f}-{max(ratios):.2f})")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=2000, help="lockstep steps per run")
    ap.add_argument("--hop-count", type=int, default=1000)
    ap.add_argument("--profile", default=None, metavar="DIR", help="also profile every node of a 100 Hz run")
    ap.add_argument("--pairs", type=int, default=0, metavar="K",
                    help="instead: K pairs of 4-agent 100 Hz runs, three processes then --hub, alternated; "
                         "each layout's median real-time factor and the median of the pairs' ratios")
    ap.add_argument("--no-16", dest="agents16", action="store_false",
                    help="skip the 16-agent ring runs (100 Hz, both layouts)")
    args = ap.parse_args()
    t0 = time.monotonic()
    la = os.getloadavg()
    print(f"lockstep benchmark, 4 agents, python {sys.version.split()[0]}, {os.cpu_count()} cpus, "
          f"load average at start {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}")
    tmp = Path(tempfile.mkdtemp(prefix="bench-lockstep-"))
    if args.pairs:
        return layout_pairs(args.pairs, args.steps, tmp)
    h = hops(args.hop_count)
    hp = hops(args.hop_count, "peer")
    four = 4 * h["oneway_p50"] / 1e3
    four_leg = 4 * hp["oneway_p50"] / 1e3
    two_leg = 2 * hp["oneway_p50"] / 1e3
    results = []
    for rate in (100.0, 1000.0):  # the two layouts alternated, so the machine's drift hits both alike
        for hub in (False, True):
            results.append(lockstep_run(rate, args.steps, tmp, hub=hub))
    if args.agents16:
        for hub in (False, True):
            results.append(lockstep_run(100.0, args.steps, tmp, hub=hub, agents=16))
    h2 = hops(args.hop_count)  # again after the runs: shows the drift of the machine
    print(f"\nraw zenoh through the router (before / after the runs): one-way p50 {h['oneway_p50']:.0f} / "
          f"{h2['oneway_p50']:.0f} us, round trip p50 {h['rtt_p50']:.0f} / {h2['rtt_p50']:.0f} us; "
          f"4 one-way hops = {four:.3f} ms")
    print(f"raw zenoh, one leg (peer to peer, as agent <-> hub): one-way p50 {hp['oneway_p50']:.0f} us, round trip "
          f"p50 {hp['rtt_p50']:.0f} us; 2 one-leg hops = {two_leg:.3f} ms, 4 = {four_leg:.3f} ms")
    for r in results:
        tot_cpu = sum(r["cpu"].values())
        cpu_txt = ", ".join(f"{k} {v / r['steps'] * 1e3:.2f}" for k, v in sorted(r["cpu"].items()))
        steady = r["steady_step_ms"]
        layout = "hub (router + plant + netem in one process)" if r["hub"] else "router, plant, netem: 3 processes"
        target = ">= 10x at 100 Hz" if r["agents"] == 4 else ">= 3x with 16 agents at 100 Hz"
        print(f"\n{r['agents']} agents, {r['rate']:.0f} Hz, {layout}: {r['steps']} steps, sim {r['sim_s']:.2f} s in "
              f"wall {r['wall_s']:.2f} s -> RTF {r['rtf']:.2f}x (target {target})")
        print(f"         per step {r['step_ms']:.3f} ms (wall_s/steps); steady {steady if steady is None else round(steady, 3)} ms "
              f"(clock slope after 1 s sim)")
        if r["hub"]:
            print(f"         step / (2 x one-leg hop, the hub's chain) = {r['step_ms'] / two_leg:.2f} "
                  f"(steady {steady / two_leg if steady else float('nan'):.2f}; target <= 1.5); "
                  f"/ (4 x one-leg hop) = {r['step_ms'] / four_leg:.2f}")
        else:
            print(f"         step / (4 x one-way hop through the router) = {r['step_ms'] / four:.2f} "
                  f"(steady {steady / four if steady else float('nan'):.2f}; target <= 1.5)")
        print(f"         CPU ms per step, whole run after ready: total {tot_cpu / r['steps'] * 1e3:.2f} ({cpu_txt})")
        cs = r["cpu_steady"]
        print(f"         CPU ms per step, steady state: total {sum(cs.values()) * 1e3:.2f} ("
              + ", ".join(f"{k} {v * 1e3:.2f}" for k, v in sorted(cs.items())) + ")")
    if args.profile:
        profile_run(100.0, min(args.steps, 1000), Path(args.profile))
    print(f"\ntotal {time.monotonic() - t0:.1f} s; load average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
