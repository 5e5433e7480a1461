"""The `fleet` command: one entry point, one sub-command per job.

  fleet sim SCENARIO ...      single-process engine (this module)
  fleet paper --out DIR       the paper's 3 cases x 3 controllers, figures and table
  fleet run SCENARIO ...      the multi-process emulator (router, plant, netem, one agent per vessel)
  fleet demo [SCENARIO]       realtime fleet + web viewer (the project's main job)
  fleet viewer --connect ...  attach a viewer to a running fleet
  fleet plant|agent|netem|router   the nodes, runnable alone for multi-host runs
  fleet hub                   router + plant + netem node in one process (`fleet run --hub`)
  fleet netem set LINK SPEC / fleet netem show   live link control
  fleet sweep SCENARIO ...    communication-fault sweeps
  fleet record FILE.mcap --connect ENDPOINT --run ID   record a running fleet (MCAP)
  fleet report FILE.mcap --out DIR   metrics JSON and figures of a recording
  fleet export FILE.mcap --csv DIR   a recording's channels as CSV tables
  fleet replay FILE.mcap      the viewer from a recording (time slider, play/pause, speed)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fleet.run.runspec import (  # noqa: F401  (re-exported: they lived here)
    add_run_options,
    engine_links,
    engine_stale,
    netem_from_args,
    run_spec_from_args,
    stale_from_run,
)


def cmd_sim(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="fleet sim", description="Run a scenario in the single-process engine.")
    add_run_options(p)
    p.add_argument("--out", default=None, metavar="DIR", help="write metrics.json, trace.npz and figures here")
    p.add_argument("--record", default=None, metavar="FILE.mcap",
                   help="write the run as an MCAP recording (fleet report / fleet export / Foxglove read it)")
    args = p.parse_args(argv)
    from fleet.run.metrics import write_trace
    from fleet.run.runspec import run_engine
    from fleet.run.scenario import ScenarioError

    try:
        run = run_spec_from_args(args)
        spec = netem_from_args(run, args.netem)
    except (ScenarioError, ValueError) as exc:
        print(f"fleet sim: {exc}", file=sys.stderr)
        return 2
    try:  # the same code path as fleet.apps.api.simulate
        res, m = run_engine(run, spec, note=lambda text: print(f"fleet sim: {text}", file=sys.stderr))
    except BaseException as exc:  # Ctrl-C: no partial metrics passed off as a result
        from fleet.apps.sweep import _is_interrupt

        if _is_interrupt(exc):
            print("fleet sim: interrupted (no metrics)", file=sys.stderr)
            return 130
        raise
    if args.record:
        from fleet.run.recording import RecordingError, options_of, record_sim, run_meta
        from fleet.run.scenario import read_scenario_text

        meta = run_meta(source="sim", scenario_path=str(args.scenario), scenario_text=read_scenario_text(args.scenario),
                        options=options_of(run, netem=args.netem, mode="engine"), argv=["fleet", "sim", *argv])
        try:
            record_sim(args.record, res=res, run=run, meta=meta)
        except RecordingError as exc:
            print(f"fleet sim: {exc}", file=sys.stderr)
            return 1
    if args.trace:
        write_trace(args.trace, t=res.t, eta=res.eta, nu=res.nu, tau=res.tau)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
        write_trace(out / "trace.npz", t=res.t, eta=res.eta, nu=res.nu, tau=res.tau)
        from fleet.apps.figures import run_figures

        run_figures(res, run, out=out, tag=f"{run.case}_{run.controller}")
    if not args.json or sys.stdout.isatty():
        status = "DIVERGED" if m["diverged"] else "ok"
        ct = m["convergence_time"]
        print(
            f"{run.scenario.file.name}: {run.controller} / {run.case} / {run.reference}: {status}; "
            f"rms |e| {m['rms_consensus_error']:.4g}, shape {m['rms_shape_error']:.4g} m, "
            f"converged at {'never' if ct is None else f'{ct:.2f} s'}; {m['sim_s']:.1f} s simulated in "
            f"{m['wall_s']:.2f} s ({m['rtf']:.1f}x real time)",
            file=sys.stderr if args.json else sys.stdout,
        )
    if args.json:
        print(json.dumps(m))
    return 0


def _module_main(module: str, argv: list[str]) -> int:
    import importlib

    return int(importlib.import_module(module).main(argv) or 0)


COMMANDS = {
    "sim": lambda a: cmd_sim(a),
    "paper": lambda a: _module_main("fleet.apps.paper", a),
    "run": lambda a: _module_main("fleet.apps.launcher", a),
    "demo": lambda a: _module_main("viewer.demo", a),
    "viewer": lambda a: _module_main("viewer.app", a),
    "plant": lambda a: _module_main("plant.node", a),
    "agent": lambda a: _module_main("agents.node", a),
    "router": lambda a: _module_main("fleet.transport.router", a),
    "hub": lambda a: _module_main("fleet.nodes.hub", a),
    "sweep": lambda a: _module_main("fleet.apps.sweep", a),
    "record": lambda a: _module_main("fleet.nodes.record_node", a),
    "report": lambda a: _report_main("main_report", a),
    "export": lambda a: _report_main("main_export", a),
    "replay": lambda a: _module_main("viewer.replay", a),
}


def _report_main(name: str, argv: list[str]) -> int:
    from fleet.apps import report

    return int(getattr(report, name)(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd != "netem" and cmd not in COMMANDS:
        print(f"fleet: unknown command {cmd!r}\n\n{__doc__.strip()}", file=sys.stderr)
        return 2
    try:
        if cmd == "netem":
            if rest and rest[0] in ("set", "show"):
                return _module_main("netem.control", rest)
            return _module_main("netem.node", rest)
        return COMMANDS[cmd](rest)
    except Exception as exc:  # a zenoh error (no router at --connect, a bad --config): one line, no traceback
        if type(exc).__name__ != "ZError" or not type(exc).__module__.startswith("zenoh"):
            raise
        why = str(exc).split("  at ")[0].strip()
        print(f"fleet {cmd}: zenoh: {why} (is the fleet's router running? --connect ENDPOINT names it)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
