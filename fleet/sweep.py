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
(`fleet.metrics.METRIC_KEYS`) and the link totals (sent, delivered, dropped).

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
  recordings/<task>.mcap     with --record: each task's run (fleet/recording.py; `fleet report` reads it)

Resuming: run the same command again; finished tasks (any status) are skipped, so an interrupted
sweep carries on where it stopped. `--retry-crashed` re-runs tasks whose row says crashed (the new
row is appended; the newest row of a task wins).

Engines:
  inprocess (default)  `fleet.engine.simulate` with `fleet.linkbus.LinkBus` in sim time, exactly what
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

`ScheduledLinks` (a wrapper of a `LinkBus` that applies timed live updates, "at t = 5 s cut 2<->3",
while `fleet.engine.simulate` runs) lives in `fleet.linkbus` and is re-exported here.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

RESULTS_JSONL = "results.jsonl"
RESULTS_CSV = "results.csv"
SWEEP_JSON = "sweep.json"
STATUSES = ("ok", "diverged", "crashed")
#: columns that depend on the machine, not on the task (left out when comparing results)
TIMING_KEYS = ("wall_s", "rtf", "task_wall_s")
LINK_KEYS = ("sent", "delivered", "dropped")
HEATMAPS = {
    "consensus_error": ("rms_consensus_error", "final rms consensus error |e|"),
    "shape_error": ("rms_shape_error", "final rms shape error (m)"),
    "divergence_rate": (None, "divergence rate"),
}

# ----------------------------------------------------------------------------------------------
# grid


@dataclass(frozen=True)
class Axis:
    """One grid axis: a name and its values (labels as written, units included)."""

    name: str
    values: tuple[str, ...]


NETEM_AXES = ("delay", "jitter", "loss", "duplicate", "reorder", "rate")
OTHER_AXES = ("stale", "spacing", "input_delay")
AXIS_NAMES = NETEM_AXES + OTHER_AXES
_VALUE_RE = re.compile(r"^\s*([-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?)\s*([A-Za-z%]*)\s*$")


class SweepError(ValueError):
    """A bad sweep option (the message names it)."""


def parse_grid(text: str) -> Axis:
    """`NAME=V1,V2,...[UNIT]` -> Axis; a unit written on the last value applies to unit-less values."""
    name, eq, rest = text.partition("=")
    name = name.strip().lower()
    if not eq or not name:
        raise SweepError(f"--grid {text!r}: expected NAME=V1,V2,... (e.g. delay=0,50,100ms)")
    if name not in AXIS_NAMES:
        raise SweepError(f"--grid {text!r}: unknown axis {name!r} (one of {', '.join(AXIS_NAMES)})")
    raw = [v.strip() for v in rest.split(",")]
    if not raw or any(not v for v in raw):
        raise SweepError(f"--grid {text!r}: empty value")
    if name == "stale":
        from agents.neighbours import POLICIES

        for v in raw:
            if v not in POLICIES:
                raise SweepError(f"--grid {text!r}: stale policy must be one of {', '.join(POLICIES)}, got {v!r}")
        values = raw
    elif name == "input_delay":
        from fleet.scenario import MAX_INPUT_DELAY

        for v in raw:
            if not (v.isdigit() and int(v) <= MAX_INPUT_DELAY):
                raise SweepError(f"--grid {text!r}: input_delay is a whole number of control samples in "
                                 f"0..{MAX_INPUT_DELAY}, got {v!r}")
        values = [str(int(v)) for v in raw]
    elif name == "spacing":
        values = []
        for v in raw:
            try:
                f = float(v)
            except ValueError:
                f = math.nan
            if not (_VALUE_RE.match(v) and not _VALUE_RE.match(v).group(2) and math.isfinite(f) and f > 0):
                raise SweepError(f"--grid {text!r}: spacing is a scale factor > 0 without a unit, got {v!r}")
            values.append(v)
    else:
        parts = []
        for v in raw:
            m = _VALUE_RE.match(v)
            if m is None:
                raise SweepError(f"--grid {text!r}: bad value {v!r} (a number with an optional unit)")
            parts.append((m.group(1), m.group(2)))
        unit = parts[-1][1]
        values = [num + (u or unit) for num, u in parts]
    if len(set(values)) != len(values):
        raise SweepError(f"--grid {text!r}: a value is given twice")
    return Axis(name=name, values=tuple(values))


def cell_words(cell: dict[str, str], base: str = "") -> str:
    """The tc-netem words of one cell (for every link), plus `base` words."""
    words = []
    if "delay" in cell or "jitter" in cell:
        d = f"delay {cell.get('delay', '0ms')}"
        if "jitter" in cell:
            d += f" {cell['jitter']}"
        words.append(d)
    for name in ("loss", "duplicate", "reorder", "rate"):
        if name in cell:
            words.append(f"{name} {cell[name]}")
    if base.strip():
        words.append(base.strip())
    return " ".join(words)


def cells_of(axes: list[Axis]) -> list[dict[str, str]]:
    """The cartesian product of the axes, first axis slowest."""
    names = [a.name for a in axes]
    return [dict(zip(names, combo)) for combo in itertools.product(*(a.values for a in axes))]


def recording_path(*, out: str | Path, task: str) -> Path:
    """Where `--record` writes a task's recording: DIR/recordings/<task id, "/" as "__">.mcap."""
    return Path(out) / "recordings" / (re.sub(r"[^A-Za-z0-9_.=%-]", "_", task.replace("/", "__")) + ".mcap")


def task_id(*, cell: dict[str, str], controller: str, seed: int) -> str:
    """A task's stable name, e.g. "blc/seed=1/delay=50ms/loss=10%"."""
    return "/".join([controller, f"seed={seed}"] + [f"{k}={v}" for k, v in cell.items()])


# ----------------------------------------------------------------------------------------------
# one task


def fleet_spec(run, text: str):
    """The fleet link model of a task (None = ideal): `fleet sim`/`fleet run`'s own rule, i.e. the
    --netem text replaces the scenario's [netem] table, an empty text keeps it."""
    from fleet.runspec import netem_from_args

    return netem_from_args(run, text or None)


def scenario_overrides(sc) -> str:
    """The scenario's per-link [netem] overrides as clauses ("2->3: cut; ..."), "" if none."""
    f = sc.file.netem
    if not f.links:
        return ""
    from netem.spec import NetemSpec, format_link_spec

    spec = NetemSpec.from_toml_dict({"default": f.default, "links": dict(f.links)})
    return "; ".join(f"{i}->{j}: {format_link_spec(ls) or 'clear'}" for (i, j), ls in spec.links.items())


def task_netem(sc, cell: dict[str, str], base: str = "") -> str:
    """The --netem text of a cell: its words as the default of every link, then the scenario's
    per-link overrides (kept); "" (the scenario's own table) for a cell without netem words."""
    words = cell_words(cell, base)
    if not words:
        return ""
    ov = scenario_overrides(sc)
    return f"*: {words}; {ov}" if ov else words


def _base_row(task: dict) -> dict:
    row: dict[str, Any] = {"task": task["id"], "controller": task["controller"], "seed": task["seed"]}
    row.update(task["cell"])
    row["netem"] = task["netem"]
    row["status"] = "crashed"
    row["error"] = ""
    return row


def _finish_row(row: dict, metrics: dict | None, link_totals: dict | None, t0: float, engine: str) -> dict:
    from fleet.metrics import METRIC_KEYS

    m = metrics or {}
    for k in METRIC_KEYS:
        row[k] = m.get(k)
    for k in LINK_KEYS:
        row[k] = (link_totals or {}).get(k)
    row["engine"] = engine
    row["task_wall_s"] = time.perf_counter() - t0
    return row


def _link_totals(links: dict | None) -> dict | None:
    if not links:
        return None
    return {k: int(sum(int(s.get(k) or 0) for s in links.values())) for k in LINK_KEYS}


def scale_spacing(sc, *, factor: float):
    """Scenario `sc` with its formation `factor` times wider: Delta_ij[:3] * factor, and each start
    moved with its slot, eta_i(0)[:3] += (factor - 1) h_i[:3] (h_i: the centred slot offsets of Delta),
    so every vessel keeps its initial error from its slot (attitudes, velocities, reference unchanged)."""
    from dataclasses import replace

    from fleet.formation import slot_offsets

    if not (math.isfinite(factor) and factor > 0):
        raise SweepError(f"spacing: expected a scale factor > 0, got {factor!r}")
    delta = sc.delta.copy()
    delta[:, :, :3] *= factor
    h = slot_offsets(delta=sc.delta, adjacency=sc.adjacency)
    eta0 = sc.eta0.copy()
    eta0[:, :3] += (factor - 1.0) * h[:, :3]
    return replace(sc.with_delta(delta), eta0=eta0)


def _load_run(task: dict):
    from fleet.scenario import configure, parse_scenario

    sc = parse_scenario(task["scenario_text"], source=task["scenario_source"])
    if task.get("spacing") is not None:
        sc = scale_spacing(sc, factor=float(task["spacing"]))
    delay = task.get("input_delay")
    return configure(sc, controller=task["controller"], case=task["case"], reference=task["reference"],
                     t_end=task["t_end"], control_hz=task["control_rate"], seed=task["seed"],
                     input_delay=None if delay is None else int(delay))


def run_inprocess(task: dict) -> dict:
    """One task in this process: `fleet sim` semantics (same link model, same stale policy)."""
    t0 = time.perf_counter()
    row = _base_row(task)
    try:
        from fleet.engine import simulate
        from fleet.metrics import metrics_of
        from fleet.runspec import engine_links, engine_stale

        run = _load_run(task)
        spec = fleet_spec(run, task["netem"])
        links = engine_links(run, spec)  # with the scenario's link faults, as `fleet sim`
        stale = engine_stale(run, links, policy=task.get("stale"))  # the sweep's stale axis, if any
        res = simulate(run, links=links, stale=stale, record_theta=False)
        m = metrics_of(res, run)
        if task.get("record"):
            _record_task(task, res, run)
        row["status"] = "diverged" if m["diverged"] else "ok"
        row["error"] = res.reason
        return _finish_row(row, m, _link_totals(res.links), t0, "inprocess")
    except Exception as exc:  # noqa: BLE001 - a crashing cell is a result
        if _is_interrupt(exc):
            raise KeyboardInterrupt from exc
        row["error"] = _error_text(exc)
        return _finish_row(row, None, None, t0, "inprocess")


def _record_task(task: dict, res, run) -> None:
    """`--record`: the task's engine run as a recording (its options, spacing included, in the file)."""
    from fleet.recording import options_of, record_sim, run_meta

    opts = {**options_of(run, netem=task["netem"], mode="engine"), "spacing": task.get("spacing"),
            "stale": task.get("stale")}
    meta = run_meta(source="sim", scenario_path=task["scenario_source"], scenario_text=task["scenario_text"],
                    options=opts, argv=["fleet", "sweep", "task", task["id"]])
    Path(task["record"]).parent.mkdir(parents=True, exist_ok=True)
    record_sim(task["record"], res=res, run=run, meta=meta)


def _is_interrupt(exc: BaseException) -> bool:
    """A Ctrl-C that reached compiled code comes back as another exception (numba: "SystemError:
    CPUDispatcher(...) returned a result with an exception set") with the KeyboardInterrupt chained."""
    seen = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _error_text(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""
    return f"{type(exc).__name__}: {exc}{where}"


def _scenario_file_for(task: dict) -> tuple[str, str | None]:
    """A path to the task's scenario text: its own file if it still holds that text, else a temp copy."""
    p = Path(task["scenario_source"])
    try:
        if p.read_text() == task["scenario_text"]:
            return str(p), None
    except OSError:
        pass
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix="fleet-sweep-", suffix=".toml")
    with os.fdopen(fd, "w") as f:
        f.write(task["scenario_text"])
    return tmp, tmp


def lockstep_argv(task: dict, scenario_path: str, run_id: str) -> list[str]:
    """The `fleet run` command line of a task."""
    argv = [sys.executable, "-m", "fleet.cli", "run", scenario_path, "--mode", "lockstep", "--json",
            "--run", run_id, "--controller", task["controller"], "--case", task["case"], "--seed", str(task["seed"])]
    for flag, key in (("--reference", "reference"), ("--t-end", "t_end"), ("--control-rate", "control_rate")):
        if task.get(key) is not None:
            argv += [flag, repr(task[key]) if isinstance(task[key], float) else str(task[key])]
    if task["netem"]:
        argv += ["--netem", task["netem"]]
    if task.get("input_delay") is not None:
        argv += ["--input-delay", str(task["input_delay"])]
    if task.get("record"):
        Path(task["record"]).parent.mkdir(parents=True, exist_ok=True)
        argv += ["--record", task["record"]]
    return argv


def _last_json(text: str) -> dict | None:
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                return None
    return None


def run_lockstep(task: dict) -> dict:
    """One task as real processes over Zenoh (`fleet run --mode lockstep --json`)."""
    import signal
    import subprocess
    import uuid

    t0 = time.perf_counter()
    row = _base_row(task)
    if task.get("stale") or task.get("spacing") is not None:
        row["error"] = "the stale and spacing axes are not available with --engine lockstep"
        return _finish_row(row, None, None, t0, "lockstep")
    path, tmp = _scenario_file_for(task)
    timeout = task.get("timeout") or 600.0
    err = ""
    try:
        for attempt in range(2):  # one retry: a startup race (a port taken between pick and bind)
            rid = f"sweep-{os.getpid()}-{uuid.uuid4().hex[:8]}"
            proc = subprocess.Popen(lockstep_argv(task, path, rid), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    stdin=subprocess.DEVNULL, text=True)
            try:
                out, errtext = proc.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGTERM)  # the launcher stops its nodes on SIGTERM
                try:
                    out, errtext = proc.communicate(timeout=15)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    out, errtext = proc.communicate()
                tail = " | ".join((errtext or "").strip().splitlines()[-6:])
                err = f"timeout after {timeout:.0f} s" + (f": {tail}" if tail else "")
                break
            if proc.returncode in (130, -2):  # Ctrl-C reached the launcher too: the sweep is being stopped
                raise KeyboardInterrupt
            m = _last_json(out)
            if proc.returncode == 0 and m is not None:
                row["status"] = "diverged" if m.get("diverged") else "ok"
                return _finish_row(row, m, _link_totals(m.get("links")), t0, "lockstep")
            tail = " | ".join((errtext or "").strip().splitlines()[-4:])
            err = f"fleet run exited with code {proc.returncode}: {tail}"
        row["error"] = err
        return _finish_row(row, None, None, t0, "lockstep")
    except Exception as exc:  # noqa: BLE001
        row["error"] = _error_text(exc)
        return _finish_row(row, None, None, t0, "lockstep")
    finally:
        if tmp:
            os.unlink(tmp)


def run_task(task: dict) -> dict:
    """The result row of one task (never raises for a failing run: the row says crashed)."""
    return run_lockstep(task) if task["engine"] == "lockstep" else run_inprocess(task)


# ----------------------------------------------------------------------------------------------
# results files


def columns(axes: list[str]) -> list[str]:
    from fleet.metrics import METRIC_KEYS

    return (["task", "controller", "seed", *axes, "netem", "status", "error", *METRIC_KEYS, *LINK_KEYS,
             "engine", "task_wall_s"])


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


class ResultStore:
    """DIR/results.jsonl (source of truth) and DIR/results.csv, appended one flushed row at a time."""

    def __init__(self, out: Path, axes: list[str]) -> None:
        self.out = out
        self.cols = columns(axes)
        self.jsonl_path = out / RESULTS_JSONL
        self.csv_path = out / RESULTS_CSV
        self.rows: list[dict] = self._load()
        self._sync_csv()
        self._jf = open(self.jsonl_path, "a", encoding="utf-8")
        self._cf = open(self.csv_path, "a", encoding="utf-8", newline="")
        self._cw = csv.writer(self._cf)

    def _load(self) -> list[dict]:
        if not self.jsonl_path.exists():
            return []
        data = self.jsonl_path.read_bytes()
        rows, good_end = [], 0
        pos = 0
        for line in data.splitlines(keepends=True):
            pos += len(line)
            if not line.endswith(b"\n"):
                break  # torn last line (killed while writing): drop it
            try:
                r = json.loads(line)
            except ValueError:
                break
            if isinstance(r, dict) and "task" in r:
                rows.append(r)
            good_end = pos
        if good_end != len(data):
            with open(self.jsonl_path, "r+b") as f:
                f.truncate(good_end)
        return rows

    def _sync_csv(self) -> None:
        """Keep the CSV equal to the JSON lines (rebuilt if a kill left them out of step)."""
        expect = [self.cols] + [[_csv_value(r.get(c)) for c in self.cols] for r in self.rows]
        if self.csv_path.exists():
            with open(self.csv_path, newline="", encoding="utf-8") as f:
                try:
                    have = list(csv.reader(f))
                except csv.Error:
                    have = None
            if have == expect:
                return
        with open(self.csv_path, "w", newline="", encoding="utf-8") as f:
            csv.writer(f).writerows(expect)

    def latest(self) -> dict[str, dict]:
        """Task id -> its newest row."""
        return {r["task"]: r for r in self.rows}

    def append(self, row: dict) -> None:
        """Write one row to both files; a Ctrl-C meanwhile is held until both are written."""
        with _sigint_deferred():
            self.rows.append(row)
            self._jf.write(json.dumps(row, allow_nan=True) + "\n")
            self._jf.flush()
            self._cw.writerow([_csv_value(row.get(c)) for c in self.cols])
            self._cf.flush()
            try:
                os.fsync(self._jf.fileno())
            except OSError:
                pass

    def close(self) -> None:
        self._jf.close()
        self._cf.close()


class _sigint_deferred:
    """Hold SIGINT for the duration of the block (main thread only), then raise KeyboardInterrupt."""

    def __enter__(self):
        import signal
        import threading

        self.old = None
        self.hit = False
        if threading.current_thread() is threading.main_thread():
            def hold(signum, frame):  # noqa: ARG001
                self.hit = True

            self.old = signal.signal(signal.SIGINT, hold)
        return self

    def __exit__(self, *exc):
        import signal

        if self.old is not None:
            signal.signal(signal.SIGINT, self.old)
            if self.hit and exc[0] is None:
                raise KeyboardInterrupt
        return False


def read_rows(out: str | Path) -> list[dict]:
    """The rows of DIR/results.jsonl (complete lines only)."""
    p = Path(out) / RESULTS_JSONL
    rows = []
    for line in p.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            pass
    return rows


# ----------------------------------------------------------------------------------------------
# executors


TaskFn = Callable[[dict], dict]


def _crash_row(task: dict, error: str) -> dict:
    row = _base_row(task)
    row["error"] = error
    return _finish_row(row, None, None, time.perf_counter(), task["engine"])


class _sigint_noted:
    """SIGINT raises KeyboardInterrupt as usual, and is noted (``hit``) for the duration of the block
    (main thread only): a Ctrl-C that lands in code that turns it into another error is still a
    Ctrl-C (seen in a proof run: numba's unboxing of a `np.random.Generator` reads its bit
    generator's ``ctypes``, and the interrupt there came back as "AttributeError: 'PCG64' object
    has no attribute 'ctypes'", a crashed row, and the sweep went on to exit 0)."""

    def __enter__(self):
        import signal
        import threading

        self.old = None
        self.hit = False
        if threading.current_thread() is threading.main_thread():
            def note(signum, frame):  # noqa: ARG001
                self.hit = True
                raise KeyboardInterrupt

            self.old = signal.signal(signal.SIGINT, note)
        return self

    def __exit__(self, *exc):
        import signal

        if self.old is not None:
            signal.signal(signal.SIGINT, self.old)
        return False


def _run_serial(tasks: list[dict], fn: TaskFn, emit: Callable[[dict, dict], None]) -> None:
    with _sigint_noted() as sig:
        for t in tasks:
            try:
                row = fn(t)
            except Exception as exc:  # noqa: BLE001
                if sig.hit or _is_interrupt(exc):
                    raise KeyboardInterrupt from exc
                row = _crash_row(t, _error_text(exc))
            if sig.hit:  # a Ctrl-C that the task turned into an error row: not a whole row
                raise KeyboardInterrupt
            emit(t, row)


def _pool(workers: int):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))


def _run_pool(tasks: list[dict], fn: TaskFn, emit: Callable[[dict, dict], None], jobs: int) -> None:
    """Local worker processes, at most 2 x jobs tasks in flight; survives a worker's death."""
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(reversed(tasks))
    window = 2 * jobs
    suspects: list[dict] = []
    ex = _pool(jobs)
    inflight: dict = {}
    sig = _sigint_noted().__enter__()
    try:
        while queue or inflight:
            while queue and len(inflight) < window:
                t = queue.pop()
                inflight[ex.submit(fn, t)] = t
            done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            broken = False
            for f in done:
                t = inflight.pop(f)
                try:
                    row = f.result()
                except BrokenProcessPool:
                    broken = True
                    suspects.append(t)
                    continue
                except Exception as exc:  # noqa: BLE001 - fn raised: a crashed row
                    row = _crash_row(t, _error_text(exc))
                if sig.hit:  # (a worker's row from a Ctrl-C sent to the process group)
                    raise KeyboardInterrupt
                emit(t, row)
            if broken:
                suspects.extend(inflight.values())
                inflight.clear()
                ex.shutdown(wait=True, cancel_futures=True)
                for t, row in _run_isolated(suspects, fn):  # one at a time: the killer is known
                    emit(t, row)
                suspects.clear()
                ex = _pool(jobs)
    finally:
        sig.__exit__(None, None, None)
        ex.shutdown(wait=False, cancel_futures=True)


def _run_isolated(tasks: list[dict], fn: TaskFn):
    """Run tasks one after another in a single worker process (a fresh one after each death)."""
    from concurrent.futures.process import BrokenProcessPool

    ex = _pool(1)
    try:
        for t in tasks:
            try:
                row = ex.submit(fn, t).result()
            except BrokenProcessPool:
                row = _crash_row(t, "the worker process died while running this task (segfault, os._exit or OOM)")
                ex.shutdown(wait=True)
                ex = _pool(1)
            except Exception as exc:  # noqa: BLE001
                row = _crash_row(t, _error_text(exc))
            yield t, row
    finally:
        ex.shutdown(wait=True)


def _run_dask(tasks: list[dict], fn: TaskFn, emit: Callable[[dict, dict], None], address: str) -> None:
    """Tasks on a Dask distributed scheduler; this process receives the rows and writes them."""
    from distributed import Client, as_completed

    client = Client(address, set_as_default=False)
    try:
        futs = {}
        for t in tasks:
            key = "fleet-sweep-" + hashlib.sha1(f"{t['id']}|{time.time_ns()}".encode()).hexdigest()[:16]
            futs[client.submit(fn, t, key=key, pure=False)] = t
        for f in as_completed(list(futs), loop=client.loop):
            t = futs[f]
            try:
                row = f.result()
            except Exception as exc:  # noqa: BLE001 - includes KilledWorker
                row = _crash_row(t, _error_text(exc))
            emit(t, row)
            f.release()
    finally:
        client.close()


# ----------------------------------------------------------------------------------------------
# summary and heatmaps


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def aggregate(rows: Iterable[dict], *, axes: list[Axis], controllers: list[str]) -> list[dict]:
    """Per controller x cell (all axes): counts and mean/std of the final errors over seeds."""
    import numpy as np

    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        key = (r["controller"],) + tuple(str(r.get(a.name)) for a in axes)
        groups.setdefault(key, []).append(r)
    out = []
    for c in controllers:
        for cell in cells_of(axes):
            key = (c,) + tuple(cell[a.name] for a in axes)
            rs = groups.get(key, [])
            ok = [r for r in rs if r["status"] == "ok"]
            div = [r for r in rs if r["status"] == "diverged"]
            crashed = [r for r in rs if r["status"] == "crashed"]
            ent = {"controller": c, **cell, "runs": len(rs), "ok": len(ok), "diverged": len(div),
                   "crashed": len(crashed),
                   "divergence_rate": (len(div) / (len(ok) + len(div))) if (ok or div) else None}
            for metric in ("rms_consensus_error", "rms_shape_error", "convergence_time"):
                vals = np.array([r[metric] for r in ok if _finite(r.get(metric))], dtype=float)
                ent[f"{metric}_mean"] = float(vals.mean()) if vals.size else None
                ent[f"{metric}_std"] = float(vals.std()) if vals.size else None
                if metric == "convergence_time":
                    ent["converged"] = int(vals.size)
            ent["errors"] = sorted({r.get("error", "") for r in crashed if r.get("error")})
            out.append(ent)
    return out


def _grid_matrix(agg: list[dict], *, axes: list[Axis], controller: str, key: str):
    """(ny, nx) matrix of `key` for one controller over the first two axes, averaged over the rest."""
    import numpy as np

    xa = axes[0] if axes else None
    ya = axes[1] if len(axes) > 1 else None
    nx = len(xa.values) if xa else 1
    ny = len(ya.values) if ya else 1
    acc = [[[] for _ in range(nx)] for _ in range(ny)]
    for e in agg:
        if e["controller"] != controller:
            continue
        ix = xa.values.index(e[xa.name]) if xa else 0
        iy = ya.values.index(e[ya.name]) if ya else 0
        v = e.get(key)
        if _finite(v):
            acc[iy][ix].append(v)
    return np.array([[float(np.mean(c)) if c else np.nan for c in row] for row in acc])


def heatmaps(agg: list[dict], *, axes: list[Axis], controllers: list[str], out: Path, title: str) -> list[Path]:
    """The PNG heatmaps; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import LogNorm, Normalize

    files = []
    xa = axes[0] if axes else None
    ya = axes[1] if len(axes) > 1 else None
    rest = [a.name for a in axes[2:]]
    for name, (metric, label) in HEATMAPS.items():
        key = "divergence_rate" if metric is None else f"{metric}_mean"
        mats = [_grid_matrix(agg, axes=axes, controller=c, key=key) for c in controllers]
        allv = np.concatenate([m[np.isfinite(m)] for m in mats]) if mats else np.array([])
        if metric is None:
            norm, cmap = Normalize(0.0, 1.0), "Reds"
        elif allv.size and allv.min() > 0 and allv.max() / allv.min() > 20:
            norm, cmap = LogNorm(allv.min(), allv.max()), "viridis"
        else:
            hi = float(allv.max()) if allv.size else 1.0
            norm, cmap = Normalize(0.0, hi if hi > 0 else 1.0), "viridis"
        nx = mats[0].shape[1] if mats else 1
        ny = mats[0].shape[0] if mats else 1
        width = max(6.0, 1.0 + (0.9 * nx + 1.4) * len(controllers))
        fig, axs = plt.subplots(1, len(controllers), figsize=(width, 2.2 + 0.55 * ny), squeeze=False,
                                layout="constrained")
        im = None
        for ax, c, mat in zip(axs[0], controllers, mats):
            cm = plt.get_cmap(cmap).with_extremes(bad="0.85")
            im = ax.imshow(np.ma.masked_invalid(mat), origin="lower", aspect="auto", cmap=cm, norm=norm)
            for iy in range(mat.shape[0]):
                for ix in range(mat.shape[1]):
                    v = mat[iy, ix]
                    if np.isfinite(v):
                        r, g, b_, _ = cm(norm(v))
                        color = "k" if 0.299 * r + 0.587 * g + 0.114 * b_ > 0.5 else "w"
                        txt = f"{v:.0%}" if metric is None else f"{v:.3g}"
                    else:
                        color, txt = "k", "n/a"
                    ax.text(ix, iy, txt, ha="center", va="center", fontsize=8, color=color)
            ax.set_title(c.upper(), fontsize=10)
            ax.set_xticks(range(nx), list(xa.values) if xa else [""])
            ax.set_yticks(range(ny), list(ya.values) if ya else [""])
            ax.set_xlabel(xa.name if xa else "")
            ax.set_ylabel(ya.name if ya else "")
        if im is not None:
            fig.colorbar(im, ax=axs[0].tolist(), label=label, shrink=0.9)
        sub = f"{title}; mean over seeds" + (f" and {', '.join(rest)}" if rest else "")
        if metric is not None:
            sub += "; non-diverged runs (grey: none)"
        fig.suptitle(f"{label}\n{sub}", fontsize=9)
        p = out / f"heatmap_{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)
    return files


def _fmt(v, spec=".4g") -> str:
    return "—" if v is None else format(v, spec)


def write_summary(agg: list[dict], *, axes: list[Axis], controllers: list[str], config: dict, counts: dict,
                  out: Path) -> None:
    (out / "summary.json").write_text(json.dumps({"config": config, "counts": counts, "cells": agg}, indent=1) + "\n")
    names = [a.name for a in axes]
    lines = [f"# Sweep: {config['scenario_name']} ({config['case']}, reference {config['reference']})", "",
             f"t_end {config['t_end']} s, control rate {config['control_rate']} Hz, seeds "
             f"{config['base_seed']}..{config['base_seed'] + config['seeds'] - 1}, engine {config['engine']}"
             + (f", fixed netem words `{config['netem']}`" if config.get("netem") else ""), "",
             f"tasks {counts['tasks']}: ok {counts['ok']}, diverged {counts['diverged']}, crashed {counts['crashed']}"
             + (f", missing {counts['missing']}" if counts.get("missing") else ""), "",
             "Errors are over the last 5 s, means ± std over the non-diverged seeds; divergence rate = "
             "diverged / (ok + diverged).", ""]
    for c in controllers:
        lines += [f"## {c.upper()}", ""]
        head = names + ["runs", "ok", "div", "crash", "div rate", "rms consensus error", "rms shape error (m)",
                        "converged", "convergence time (s)"]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        for e in agg:
            if e["controller"] != c:
                continue
            dr = e["divergence_rate"]
            row = [e[n] for n in names] + [
                str(e["runs"]), str(e["ok"]), str(e["diverged"]), str(e["crashed"]),
                "—" if dr is None else f"{dr:.0%}",
                f"{_fmt(e['rms_consensus_error_mean'])} ± {_fmt(e['rms_consensus_error_std'], '.2g')}",
                f"{_fmt(e['rms_shape_error_mean'])} ± {_fmt(e['rms_shape_error_std'], '.2g')}",
                f"{e['converged']}/{e['ok']}", _fmt(e["convergence_time_mean"], ".3g"),
            ]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    errs = [(e["controller"], {n: e[n] for n in names}, err) for e in agg for err in e["errors"]]
    if errs:
        lines += ["## Crashes", ""]
        lines += [f"- {c} {' '.join(f'{k}={v}' for k, v in cell.items())}: `{err}`" for c, cell, err in errs]
        lines.append("")
    (out / "summary.md").write_text("\n".join(lines))


# ----------------------------------------------------------------------------------------------
# the sweep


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
    """write every task's run as DIR/recordings/<task>.mcap (fleet/recording.py)"""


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


def build_tasks(cfg: SweepConfig) -> tuple[list[dict], dict]:
    """Validate the options and make every task (raises SweepError / ScenarioError with the option named)."""
    from fleet.scenario import CONTROLLERS, configure, load_scenario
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
    from fleet.options import SEED_MAX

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
                tasks.append({
                    "id": task_id(cell=cell, controller=c, seed=seed), "scenario_text": text,
                    "scenario_source": str(path.resolve()), "cell": dict(cell), "netem": words,
                    "stale": cell.get("stale"), "spacing": cell.get("spacing"), "input_delay": cell.get("input_delay"),
                    "controller": c, "seed": seed, "case": cfg.case,
                    "reference": cfg.reference, "t_end": cfg.t_end, "control_rate": cfg.control_rate,
                    "engine": cfg.engine, "timeout": cfg.timeout,
                    "record": str(recording_path(out=cfg.out, task=task_id(cell=cell, controller=c, seed=seed)))
                    if cfg.record else None,
                })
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
    todo = [t for t in tasks if t["id"] not in done_ids]
    skipped = len(tasks) - len(todo)
    if skipped:
        log(f"fleet sweep: resuming: {skipped} of {len(tasks)} tasks already in {out / RESULTS_JSONL}")
    counts = {s: 0 for s in STATUSES}
    for t in tasks:
        r = latest.get(t["id"])
        if r is not None and t["id"] in done_ids:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), initial=skipped, unit="task", desc="fleet sweep", dynamic_ncols=True,
                   smoothing=0.1, file=sys.stderr)
        bar.set_postfix(counts, refresh=False)
    ran = 0

    def emit(task: dict, row: dict) -> None:
        nonlocal ran
        store.append(row)
        ran += 1
        counts[row["status"]] = counts.get(row["status"], 0) + 1
        if bar is not None:
            bar.set_postfix(counts, refresh=False)
            bar.update(1)

    interrupted = False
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
    cur = [latest[t["id"]] for t in tasks if t["id"] in latest]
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
            heatmaps(agg, axes=cfg.axes, controllers=cfg.controllers, out=out, title=title)
    except KeyboardInterrupt:
        log("fleet sweep: interrupted while writing the summary; run the same command to write it")
        return SweepOutcome(tasks=len(tasks), skipped=skipped, ran=ran, counts=counts, interrupted=True)
    return SweepOutcome(tasks=len(tasks), skipped=skipped, ran=ran, counts=counts)


def parser() -> argparse.ArgumentParser:
    from fleet.options import positive_int, positive_seconds, rate_hz, seed_value

    p = argparse.ArgumentParser(prog="fleet sweep", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Grid axes: " + ", ".join(AXIS_NAMES) + " (see `pydoc fleet.sweep`).")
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
    from fleet.scenario import ScenarioError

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
    """`fleet.sweep.ScheduledLinks`: it lives in `fleet.linkbus` now (imported on first use: numpy)."""
    if name == "ScheduledLinks":
        from fleet.linkbus import ScheduledLinks

        return ScheduledLinks
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if __name__ == "__main__":
    sys.exit(main())
