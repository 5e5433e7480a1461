"""`fleet sweep`: communication-fault sweeps, from a grid of tc-netem impairments to stability maps.

  fleet sweep SCENARIO --grid "delay=0,50,100,200ms" --grid "loss=0,10,30,50%"
      [--controller blc,lc,lsmc] [--seeds 5] [--jobs 2] [--engine inprocess|lockstep]
      [--cluster ADDRESS] [--t-end S] [--control-rate HZ] [--case nominal|disturbance|noise]
      [--reference shared|slots] [--seed BASE] [--netem WORDS] --out DIR

Grid axes (each `--grid NAME=V1,V2,...[UNIT]`; a unit on the last value applies to every value
written without one; several --grid options form the cartesian product):

  delay=0,50ms       -> "delay 50ms"                 (every link)
  jitter=0,10ms      -> the JITTER of the delay clause ("delay 50ms 10ms"; delay 0ms if no delay axis)
  loss=0,10%         -> "loss 10%"
  duplicate=0,5%     -> "duplicate 5%"
  reorder=0,25%      -> "reorder 25%"                (needs a delay, as in tc)
  rate=64kbit,1mbit  -> "rate 64kbit"
  stale=hold,predict,drop -> the agents' stale-neighbour policy (overrides the scenario's [stale]
                        policy for every agent; its timeout stays; in-process engine only)
  spacing=0.5,1,2,4  -> a scale factor on the formation: every Delta_ij (its x, y, z) is multiplied by it
                        and each vessel's start moves with its slot (eta_i(0) += (factor - 1) h_i, h_i the
                        centred slot offsets), so the fleet starts that much wider with the same initial
                        errors, and is asked to stay so (with acoustic links: that much farther apart).
                        In-process engine only.
  input_delay=0,1,2  -> the control loop's own delay, in control samples (`--input-delay`): the tau
                        computed at t_k acts from t_{k+d}; both engines. A controller's delay margin
                        is the largest d whose row has not diverged.

`--netem WORDS` adds fixed words to every cell ("distribution normal"). A cell's words become the
default of every link (replacing a scenario [netem] default); the scenario's per-link overrides are
kept (appended as clauses, they replace the default on their links, see `netem.spec`), so the row's
netem text is exactly what both engines get as `--netem`. A cell without netem words runs with the
scenario's [netem] table as it is. Every cell is validated before anything runs.

One task = one cell x controller x seed (seed s = BASE + s, s = 0..seeds-1, BASE = --seed or the
scenario's seed). A task is a pure function of (scenario text, cell, controller, seed, options)
returning one result row: the cell's values, the controller, the seed, the netem text, status
(ok | diverged | crashed), the error text of a crash, the `fleet sim --json` metrics
(`fleet.run.metrics.METRIC_KEYS`) and the link totals (sent, delivered, dropped).

Files in DIR:
  sweep.json     the sweep's identity (scenario hash, axes, options); a resumed sweep must match it
                 (grid values, controllers and seeds may grow; other options may not change)
  results.jsonl  one JSON object per finished task, appended and flushed as it finishes (the source
                 of truth for resuming; a torn last line from a kill is dropped)
  results.csv    the same rows as CSV (rebuilt from results.jsonl if they disagree)
  heatmap_consensus_error.png, heatmap_shape_error.png, heatmap_divergence_rate.png
                 per controller over the first two grid axes (x = first, y = second), averaged over
                 seeds (and over any further axes); errors are means over the non-diverged runs
  summary.md, summary.json   per controller and cell: runs, ok, diverged, crashed, divergence rate,
                 mean and std of the final consensus and shape errors
  recordings/<task>.mcap     with --record: each task's run (fleet/run/recording.py; `fleet report` reads it)

Resuming: run the same command again; finished tasks (any status) are skipped, so an interrupted
sweep carries on where it stopped. `--retry-crashed` re-runs tasks whose row says crashed (the new
row is appended; the newest row of a task wins).

Engines:
  inprocess (default)  `fleet.run.engine.simulate` with `fleet.run.linkbus.LinkBus` in sim time, exactly what
                       `fleet sim --netem` does; `--jobs N` runs N spawned worker processes
                       (concurrent.futures, spawn context: fresh interpreters, numba's on-disk cache).
  lockstep             each task is `fleet run SCENARIO --mode lockstep --json` (a unique --run id, a
                       free port), i.e. real processes over Zenoh; the last JSON line is the result.
                       For the same seed both engines give the same numbers.
  --cluster ADDRESS    tasks go to a Dask distributed scheduler (`distributed.Client(ADDRESS)`)
                       instead of local processes; results file and resume behaviour are the same
                       (this process is the only writer).

A worker process that dies (segfault, os._exit) does not stop a local sweep: the tasks in flight
are re-run one by one in a fresh process and the one that kills its process again is recorded as
crashed. On a Dask cluster the scheduler's own retry policy applies (KilledWorker -> crashed).

The package: `grid` (axes, cells, task ids), `tasks` (one task, in-process or lockstep: one row),
`store` (results.jsonl and results.csv), `executors` (serial, local processes, Dask), `report`
(summary and heatmaps); this module builds the tasks, runs the sweep and holds the CLI.

`ScheduledLinks` (a wrapper of a `LinkBus` that applies timed live updates, "at t = 5 s cut 2<->3",
while `fleet.run.engine.simulate` runs) lives in `fleet.run.linkbus` and is re-exported here.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

# the package's parts (re-exported: `from fleet.apps.sweep import X` as before the split)
from fleet.apps.sweep.executors import (  # noqa: F401
    TaskFn,
    _run_dask,
    _run_isolated,
    _run_pool,
    _run_serial,
    _SigintGuard,
)
from fleet.apps.sweep.grid import (  # noqa: F401
    AXIS_NAMES,
    NETEM_AXES,
    OTHER_AXES,
    Axis,
    SweepError,
    cell_words,
    cells_of,
    parse_grid,
    recording_path,
    task_id,
)
from fleet.apps.sweep.report import HEATMAPS, aggregate, heatmaps, load_plotting, write_summary  # noqa: F401
from fleet.apps.sweep.store import (  # noqa: F401
    RESULTS_CSV,
    RESULTS_JSONL,
    SWEEP_JSON,
    TIMING_KEYS,
    ResultStore,
    columns,
    read_rows,
)
from fleet.apps.sweep.tasks import (  # noqa: F401
    ENGINES,
    LINK_KEYS,
    STATUSES,
    Task,
    _is_interrupt,
    fleet_spec,
    lockstep_argv,
    run_inprocess,
    run_lockstep,
    run_task,
    scale_spacing,
    scenario_overrides,
    task_netem,
)


@dataclass
class SweepConfig:
    scenario: str
    axes: list[Axis]
    controllers: list[str]
    seeds: int = 1
    jobs: int = 1
    engine: str = "inprocess"
    cluster: str | None = None
    t_end: float | None = None
    control_rate: float | None = None
    case: str = "nominal"
    reference: str | None = None
    seed: int | None = None
    netem: str = ""
    out: str = "sweep"
    timeout: float | None = None
    retry_crashed: bool = False
    progress: bool = True
    plots: bool = True
    record: bool = False
    """write every task's run as DIR/recordings/<task>.mcap (fleet/run/recording.py)"""


@dataclass
class SweepOutcome:
    tasks: int
    skipped: int
    ran: int
    counts: dict
    interrupted: bool = False


IDENTITY_KEYS = ("scenario_sha256", "axes", "t_end", "control_rate", "case", "reference", "base_seed", "netem")


def _identity(cfg: SweepConfig, text: str, base_seed: int) -> dict:
    """What a resumed sweep must share with the one that wrote DIR (grid values may grow)."""
    return {
        "scenario_sha256": hashlib.sha256(text.encode()).hexdigest(),
        "axes": [a.name for a in cfg.axes],
        "t_end": cfg.t_end, "control_rate": cfg.control_rate, "case": cfg.case, "reference": cfg.reference,
        "base_seed": base_seed, "netem": cfg.netem,
    }


def build_tasks(cfg: SweepConfig) -> tuple[list[Task], dict]:
    """Validate the options and make every task (raises SweepError / ScenarioError with the option named)."""
    from fleet.run.scenario import CONTROLLERS, configure, load_scenario
    from netem.spec import SpecError

    if cfg.engine not in ("inprocess", "lockstep"):
        raise SweepError(f"--engine: inprocess or lockstep, got {cfg.engine!r}")
    for c in cfg.controllers:
        if c not in CONTROLLERS:
            raise SweepError(f"--controller: {c!r} is not one of {', '.join(CONTROLLERS)}")
    if len(set(cfg.controllers)) != len(cfg.controllers) or not cfg.controllers:
        raise SweepError("--controller: give each controller once")
    if cfg.seeds < 1:
        raise SweepError("--seeds: must be >= 1")
    if cfg.jobs < 1:
        raise SweepError("--jobs: must be >= 1")
    names = [a.name for a in cfg.axes]
    if len(set(names)) != len(names):
        raise SweepError(f"--grid: axis given twice ({', '.join(names)})")
    if "stale" in names and cfg.engine == "lockstep":
        raise SweepError("--grid stale=...: the stale axis needs the in-process engine (agents read [stale] from the scenario)")
    if "spacing" in names and cfg.engine == "lockstep":
        raise SweepError("--grid spacing=...: the spacing axis needs the in-process engine (the nodes read the scenario file)")
    path = Path(cfg.scenario)
    sc = load_scenario(path)
    text = path.read_text()
    run0 = configure(sc, controller=cfg.controllers[0], case=cfg.case, reference=cfg.reference, t_end=cfg.t_end,
                     control_hz=cfg.control_rate, seed=cfg.seed)
    base_seed = run0.seed
    from fleet.transport.options import SEED_MAX

    if base_seed + cfg.seeds - 1 > SEED_MAX:
        raise SweepError(f"--seeds: seeds {base_seed}..{base_seed + cfg.seeds - 1} go past 2**63-1")
    cells = cells_of(cfg.axes)
    for cell in cells:
        words = task_netem(sc, cell, cfg.netem)
        try:
            fleet_spec(run0, words)
        except (SpecError, ValueError) as exc:
            where = " ".join(f"{k}={v}" for k, v in cell.items()) or "--netem"
            raise SweepError(f"--grid cell {where}: netem words {words!r}: {exc}") from None
    tasks = []
    for cell in cells:
        words = task_netem(sc, cell, cfg.netem)
        for c in cfg.controllers:
            for s in range(cfg.seeds):
                seed = base_seed + s
                tid = task_id(cell=cell, controller=c, seed=seed)
                tasks.append(Task(
                    id=tid, scenario_text=text, scenario_source=str(path.resolve()), cell_items=tuple(cell.items()),
                    netem=words, stale=cell.get("stale"), spacing=cell.get("spacing"),
                    input_delay=cell.get("input_delay"), controller=c, seed=seed, case=cfg.case,
                    reference=cfg.reference, t_end=cfg.t_end, control_rate=cfg.control_rate, engine=cfg.engine,
                    timeout=cfg.timeout, record=str(recording_path(out=cfg.out, task=tid)) if cfg.record else None,
                ))
    ident = _identity(cfg, text, base_seed)
    ident["scenario"] = str(path)
    ident["scenario_name"] = sc.file.name
    ident["reference"] = cfg.reference or sc.file.reference
    ident["t_end"] = run0.t_end
    ident["control_rate"] = run0.control_hz
    return tasks, ident


def _check_identity(out: Path, ident: dict) -> None:
    p = out / SWEEP_JSON
    if not p.exists():
        return
    try:
        old = json.loads(p.read_text()).get("identity", {})
    except ValueError:
        return
    diff = [k for k in ident if k in old and old[k] != ident[k]]
    if diff:
        raise SweepError(
            f"--out {out}: holds a different sweep ({', '.join(f'{k}: {old[k]!r} there, {ident[k]!r} now' for k in diff)}); "
            "use another --out directory or delete its results to start over")


def run_sweep(cfg: SweepConfig, *, task_fn: TaskFn = run_task, log=None) -> SweepOutcome:
    """Run (or resume) a sweep; writes DIR's files. task_fn(task) -> row (for tests: a crashing task)."""
    log = log or (lambda msg: print(msg, file=sys.stderr))
    tasks, info = build_tasks(cfg)
    out = Path(cfg.out)
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out}: exists and is not a directory (the sweep writes several files into DIR)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"--out {out}: cannot create the directory: {exc.strerror or exc}") from None
    ident = {k: info[k] for k in IDENTITY_KEYS}  # resolved values: "--t-end 20" = the scenario's 20 s
    _check_identity(out, ident)
    config = {**info, "controllers": cfg.controllers, "seeds": cfg.seeds, "engine": cfg.engine,
              "grid": {a.name: list(a.values) for a in cfg.axes}, "cluster": cfg.cluster, "jobs": cfg.jobs}
    (out / SWEEP_JSON).write_text(json.dumps({"identity": ident, "config": config}, indent=1) + "\n")
    store = ResultStore(out, [a.name for a in cfg.axes])
    latest = store.latest()
    done_ids = {k for k, r in latest.items() if not (cfg.retry_crashed and r.get("status") == "crashed")}
    todo = [t for t in tasks if t.id not in done_ids]
    skipped = len(tasks) - len(todo)
    if skipped:
        log(f"fleet sweep: resuming: {skipped} of {len(tasks)} tasks already in {out / RESULTS_JSONL}")
    counts = {s: 0 for s in STATUSES}
    for t in tasks:
        r = latest.get(t.id)
        if r is not None and t.id in done_ids:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), initial=skipped, unit="task", desc="fleet sweep", dynamic_ncols=True,
                   smoothing=0.1, file=sys.stderr)
        bar.set_postfix(counts, refresh=False)
    ran = 0

    def emit(task: Task, row: dict) -> None:
        nonlocal ran
        store.append(row)
        ran += 1
        counts[row["status"]] = counts.get(row["status"], 0) + 1
        if bar is not None:
            bar.set_postfix(counts, refresh=False)
            bar.update(1)

    interrupted = False
    loader = None  # matplotlib's import while the workers run (the parent waits for them anyway)
    if cfg.plots and todo and cfg.jobs > 1:
        loader = threading.Thread(target=load_plotting, name="load-plotting", daemon=True)
        loader.start()
    try:
        if not todo:
            pass
        elif cfg.cluster:
            _run_dask(todo, task_fn, emit, cfg.cluster)
        elif cfg.jobs == 1:
            _run_serial(todo, task_fn, emit)
        else:
            _run_pool(todo, task_fn, emit, cfg.jobs)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
        store.close()
    latest = {r["task"]: r for r in read_rows(out)}  # what is on disk, rows of earlier runs included
    cur = [latest[t.id] for t in tasks if t.id in latest]
    counts = {s: sum(1 for r in cur if r["status"] == s) for s in STATUSES}
    counts["tasks"] = len(tasks)
    counts["missing"] = len(tasks) - len(cur)
    if interrupted:
        log(f"fleet sweep: interrupted with {len(cur)} of {len(tasks)} tasks done; run the same command to resume")
        return SweepOutcome(tasks=len(tasks), skipped=skipped, ran=ran, counts=counts, interrupted=True)
    try:
        agg = aggregate(cur, axes=cfg.axes, controllers=cfg.controllers)
        write_summary(agg, axes=cfg.axes, controllers=cfg.controllers, config=config, counts=counts, out=out)
        if cfg.plots:
            title = f"{info['scenario_name']} / {cfg.case} / {config['t_end']:g} s at {config['control_rate']:g} Hz"
            if loader is not None:  # its import done before pyplot is used here (never half imported)
                loader.join()
            heatmaps(agg, axes=cfg.axes, controllers=cfg.controllers, out=out, title=title)
    except KeyboardInterrupt:
        log("fleet sweep: interrupted while writing the summary; run the same command to write it")
        return SweepOutcome(tasks=len(tasks), skipped=skipped, ran=ran, counts=counts, interrupted=True)
    return SweepOutcome(tasks=len(tasks), skipped=skipped, ran=ran, counts=counts)


def parser() -> argparse.ArgumentParser:
    from fleet.transport.options import positive_int, positive_seconds, rate_hz, seed_value

    p = argparse.ArgumentParser(prog="fleet sweep", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Grid axes: " + ", ".join(AXIS_NAMES) + " (see `pydoc fleet.apps.sweep`).")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,..[UNIT]",
                   help='a grid axis, e.g. "delay=0,50,100,200ms" or "loss=0,10,30,50%%" (repeatable: product)')
    p.add_argument("--controller", default="blc", help="comma-separated: blc,lc,lsmc (default blc)")
    p.add_argument("--seeds", type=positive_int, default=1, help="seeds per cell: BASE, BASE+1, ... (default 1)")
    p.add_argument("--seed", type=seed_value, default=None, help="BASE seed, 0..2**63-1 (default: the scenario's)")
    p.add_argument("--jobs", type=positive_int, default=1, help="local worker processes (default 1: in this process)")
    p.add_argument("--engine", default="inprocess", choices=("inprocess", "lockstep"))
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="Dask distributed scheduler address (tcp://HOST:PORT); replaces --jobs")
    p.add_argument("--t-end", type=positive_seconds, default=None, help="simulated seconds per task (default: the scenario's)")
    p.add_argument("--control-rate", type=rate_hz, default=None,
                   help="control rate, Hz, a divisor of the scenario's plant rate (default: the scenario's)")
    p.add_argument("--case", default="nominal", choices=("nominal", "disturbance", "noise"))
    p.add_argument("--reference", default=None, choices=("shared", "slots"), help="default: the scenario's")
    p.add_argument("--netem", default="", metavar="WORDS", help='tc-netem words added to every cell ("distribution normal")')
    p.add_argument("--timeout", type=positive_seconds, default=None, help="lockstep: seconds per task before it is stopped (default 600)")
    p.add_argument("--retry-crashed", action="store_true", help="on resume, run again the tasks recorded as crashed")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="no heatmaps (summary only)")
    p.add_argument("--record", action="store_true",
                   help="write every task's run as DIR/recordings/<task>.mcap (fleet report reads it)")
    p.add_argument("--out", required=True, metavar="DIR", help="results directory (resumed if it holds this sweep)")
    return p


def config_from_args(args: argparse.Namespace) -> SweepConfig:
    return SweepConfig(
        scenario=args.scenario, axes=[parse_grid(g) for g in args.grid],
        controllers=[c.strip() for c in args.controller.split(",") if c.strip()], seeds=args.seeds,
        jobs=args.jobs, engine=args.engine, cluster=args.cluster, t_end=args.t_end, control_rate=args.control_rate,
        case=args.case, reference=args.reference, seed=args.seed, netem=args.netem, out=args.out,
        timeout=args.timeout, retry_crashed=args.retry_crashed, progress=not args.no_progress,
        plots=not args.no_plots, record=args.record,
    )


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from fleet.run.scenario import ScenarioError

    try:
        cfg = config_from_args(args)
        res = run_sweep(cfg)
    except (SweepError, ScenarioError) as exc:
        print(f"fleet sweep: {exc}", file=sys.stderr)
        return 2
    c = res.counts
    print(f"fleet sweep: {c['tasks']} tasks ({res.skipped} resumed, {res.ran} run): ok {c['ok']}, "
          f"diverged {c['diverged']}, crashed {c['crashed']}"
          + (f", missing {c['missing']}" if c.get("missing") else "") + f"; results in {args.out}",
          file=sys.stderr)
    return exit_code(res)


def exit_code(res: SweepOutcome) -> int:
    """130 if interrupted; 1 if every task of the sweep crashed (no result at all: a broken scenario,
    engine or cluster); else 0, with a warning when some crashed (a crashed task is a recorded
    result: its row says why and --retry-crashed runs it again; a diverged cell is a result too)."""
    c = res.counts
    if res.interrupted:
        return 130
    crashed = c.get("crashed", 0)
    if crashed and crashed == c.get("tasks"):
        print(f"fleet sweep: every task crashed ({crashed} of {c['tasks']}; the error column of {RESULTS_JSONL} "
              "says why): exit code 1", file=sys.stderr)
        return 1
    if crashed:
        print(f"fleet sweep: warning: {crashed} of {c['tasks']} tasks crashed (see the error column of "
              f"{RESULTS_JSONL}; --retry-crashed runs them again)", file=sys.stderr)
    return 0


def __getattr__(name: str):
    """`fleet.apps.sweep.ScheduledLinks`: it lives in `fleet.run.linkbus` now (imported on first use: numpy)."""
    if name == "ScheduledLinks":
        from fleet.run.linkbus import ScheduledLinks

        return ScheduledLinks
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

