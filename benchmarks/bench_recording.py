"""Recording overhead: CPU and bytes per simulated second, engine and fleet.

    .venv/bin/python benchmarks/bench_recording.py [--run-t-end 10] [--run-rate 100] [--skip-run]

1. The paper run in the engine (scenarios/paper.toml: 4 vessels, 20 s, 1 kHz control), in this
   process: the engine's own wall time, then `fleet.run.recording.record_sim` of its result (what
   `fleet sim --record` adds): CPU s, wall s, file bytes, bytes per simulated second, us per
   vessel-step.
2. The same scenario as a lockstep `fleet run` (--run-rate Hz, --run-t-end s), without and with
   `--record`: the fleet's wall_s of both (the recorder is in no barrier: the fleet's pace should
   not change beyond noise), the recorder's CPU s and max RSS (its own getrusage, its last log
   line), file bytes and bytes per simulated second.
Compare only figures of one run of this script (machines of this kind vary by 6x).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
PAPER = ROOT / "scenarios" / "paper.toml"
FLEET = [sys.executable, "-m", "fleet"]


def engine_part(tmp: Path) -> dict:
    from fleet.apps.cli import run_spec_from_args
    from fleet.run.engine import simulate
    from fleet.run.recording import options_of, record_sim, run_meta

    ns = argparse.Namespace(scenario=str(PAPER), controller="blc", case="nominal", reference=None, t_end=None,
                            control_rate=None, seed=None)
    run = run_spec_from_args(ns)
    simulate(run)  # warm (numba cache load)
    res = simulate(run)
    meta = run_meta(source="sim", scenario_path=str(PAPER), scenario_text=PAPER.read_text(),
                    options=options_of(run, netem=None, mode="engine"), argv=["bench"])
    f = tmp / "engine.mcap"
    c0, w0 = time.process_time(), time.perf_counter()
    counts = record_sim(f, res=res, run=run, meta=meta)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    size = f.stat().st_size
    sim_s = res.steps * run.h
    return {"steps": res.steps, "vessels": run.n, "engine_wall_s": res.wall_s, "record_cpu_s": cpu,
            "record_wall_s": wall, "bytes": size, "bytes_per_sim_s": size / sim_s, "messages": sum(counts.values()),
            "us_per_vessel_step": cpu / (res.steps * run.n) * 1e6, "record_over_engine": wall / res.wall_s}


def _sample_recorder_rss(proc: subprocess.Popen, out: list[tuple[float, int]]) -> None:
    """Every 0.5 s: (time, RSS bytes) of the launcher's recorder child, until the launcher exits."""
    import psutil
    from helpers_proc import argv_of

    while proc.poll() is None:
        try:
            for c in psutil.Process(proc.pid).children(recursive=True):
                if "record" in argv_of(c.cmdline())[3:4]:  # (a forked node: one title)
                    out.append((time.monotonic(), c.memory_info().rss))
        except psutil.Error:
            pass
        time.sleep(0.5)


def fleet_run(args: list[str], rss: list[tuple[float, int]] | None = None) -> tuple[dict, str]:
    import threading

    proc = subprocess.Popen(FLEET + ["run", str(PAPER), *args, "--json", "--keep-logs"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)
    th = None
    if rss is not None:
        th = threading.Thread(target=_sample_recorder_rss, args=(proc, rss), daemon=True)
        th.start()
    stdout, stderr = proc.communicate(timeout=3600)
    if th is not None:
        th.join()
    r = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    if r.returncode != 0:
        raise SystemExit(f"fleet run failed ({r.returncode}):\n{r.stderr[-3000:]}")
    m = re.search(r"node logs and result.npz in (\S+)", r.stderr)
    log = ""
    if m:
        rl = Path(m.group(1)) / "recorder.log"
        log = rl.read_text() if rl.exists() else ""
        subprocess.run(["rm", "-rf", m.group(1)], check=False)
    return json.loads(r.stdout.strip().splitlines()[-1]), log


def run_part(tmp: Path, *, t_end: float, rate: float) -> dict:
    base = ["--t-end", str(t_end), "--control-rate", str(rate)]
    plain, _ = fleet_run(base)
    f = tmp / "run.mcap"
    samples: list[tuple[float, int]] = []
    rec, log = fleet_run([*base, "--record", str(f)], samples)
    # RSS growth over the run: the median of the last third of the samples minus that of the first third
    third = max(1, len(samples) // 3)
    growth = (float(np.median([b for _, b in samples[-third:]])) - float(np.median([b for _, b in samples[:third]]))
              if len(samples) >= 3 else float("nan"))
    m = re.search(r"\((\d+) bytes, (\d+) messages\).*missing: (\d+).*cpu ([\d.]+) s, max rss (\d+) KiB, "
                  r"rss at the first state (\d+) KiB, at the end (\d+) KiB", log)
    if not m:
        raise SystemExit(f"no recorder summary line in its log:\n{log[-2000:]}")
    size, msgs, missing, cpu, rss = int(m.group(1)), int(m.group(2)), int(m.group(3)), float(m.group(4)), int(m.group(5))
    rss_first, rss_end = int(m.group(6)), int(m.group(7))
    return {"t_end": t_end, "rate_hz": rate, "wall_s_plain": plain["wall_s"], "wall_s_recorded": rec["wall_s"],
            "recorder_cpu_s": cpu, "recorder_cpu_per_sim_s": cpu / t_end, "recorder_max_rss_kib": rss,
            "bytes": size, "bytes_per_sim_s": size / t_end, "messages": msgs, "missing": missing,
            "rss_samples": len(samples), "rss_growth_mib": growth / 2**20,
            "rss_first_state_mib": rss_first / 1024, "rss_end_mib": rss_end / 1024,
            "metrics_equal": all(plain[k] == rec[k] for k in ("rms_consensus_error", "peak_tau", "control_energy"))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run-t-end", type=float, default=10.0, help="simulated s of the fleet runs")
    p.add_argument("--run-rate", type=float, default=100.0, help="control Hz of the fleet runs")
    p.add_argument("--skip-run", action="store_true", help="engine part only")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-rec-") as d:
        tmp = Path(d)
        e = engine_part(tmp)
        print(f"engine, paper run ({e['steps']} steps x {e['vessels']} vessels): engine {e['engine_wall_s']:.2f} s; "
              f"record_sim cpu {e['record_cpu_s']:.2f} s (wall {e['record_wall_s']:.2f} s, "
              f"{e['record_over_engine']:.1f}x the engine), {e['us_per_vessel_step']:.1f} us per vessel-step, "
              f"{e['bytes'] / 1e6:.2f} MB = {e['bytes_per_sim_s'] / 1e6:.3f} MB per simulated s, "
              f"{e['messages']} messages")
        out = {"engine": e}
        if not args.skip_run:
            r = run_part(tmp, t_end=args.run_t_end, rate=args.run_rate)
            print(f"fleet run lockstep {r['rate_hz']:g} Hz, {r['t_end']:g} s: wall {r['wall_s_plain']:.2f} s plain, "
                  f"{r['wall_s_recorded']:.2f} s recorded; recorder cpu {r['recorder_cpu_s']:.2f} s "
                  f"({r['recorder_cpu_per_sim_s']:.3f} s per simulated s), max rss {r['recorder_max_rss_kib'] / 1024:.0f} "
                  f"MiB (RSS at the first state {r['rss_first_state_mib']:.0f} MiB, at the end "
                  f"{r['rss_end_mib']:.0f} MiB; sampled from its start: +{r['rss_growth_mib']:.1f} MiB); "
                  f"{r['bytes'] / 1e6:.2f} MB = {r['bytes_per_sim_s'] / 1e3:.1f} kB per simulated s, "
                  f"{r['messages']} messages, {r['missing']} per-step messages missing; "
                  f"metrics equal: {r['metrics_equal']}")
            out["run"] = r
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
