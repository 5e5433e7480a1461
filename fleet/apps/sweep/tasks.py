"""One task of a sweep: a cell x controller x seed run in-process (`fleet.run.engine.simulate`)
or as a lockstep `fleet run`, giving one result row."""

from __future__ import annotations

import json
import math
import os
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet.apps.sweep.grid import SweepError, cell_words

STATUSES = ("ok", "diverged", "crashed")
LINK_KEYS = ("sent", "delivered", "dropped")
ENGINES = ("inprocess", "lockstep")


@dataclass(frozen=True, kw_only=True)
class Task:
    """One task of a sweep: a cell x controller x seed, everything its run needs (a pure function of
    these fields; picklable, so it crosses to worker processes and Dask workers as it is).

    The cell's own values (`cell`: axis name -> the value's text as given on --grid) are kept as
    given; `netem`, `stale`, `spacing` and `input_delay` are what the run takes from them."""

    id: str
    """the task id (`grid.task_id`): the cell, the controller and the seed; a results row's ``task``"""
    scenario_text: str
    """the scenario file's text when the sweep was built (a task does not read the file again)"""
    scenario_source: str
    """the scenario file's resolved path (error messages, recordings, lockstep runs)"""
    cell_items: tuple[tuple[str, str], ...]
    """the cell, axis name -> value text, in --grid order (`cell` gives it as a dict)"""
    netem: str
    """the run's --netem text ("": the scenario's own [netem] table)"""
    controller: str
    """the controller: BLC, LC or LSMC"""
    seed: int
    """the run's seed"""
    case: str
    """the scenario case (--case)"""
    engine: str = "inprocess"
    """"inprocess" (`fleet.run.engine.simulate`) or "lockstep" (`fleet run --mode lockstep`)"""
    stale: str | None = None
    """the stale policy of the cell's stale axis (None: the scenario's)"""
    spacing: str | None = None
    """the formation's scale factor of the spacing axis (None: as the scenario has it)"""
    input_delay: str | None = None
    """the input delay of the input_delay axis, in control samples (None: the scenario's)"""
    reference: str | None = None
    """--reference (None: the scenario's)"""
    t_end: float | None = None
    """simulated seconds (None: the scenario's)"""
    control_rate: float | None = None
    """control rate, Hz (None: the scenario's)"""
    timeout: float | None = None
    """lockstep: wall seconds before the run is stopped (None: 600)"""
    record: str | None = None
    """the recording this task writes (None: none)"""

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise SweepError(f"--engine: inprocess or lockstep, got {self.engine!r}")
        if not isinstance(self.cell_items, tuple):
            object.__setattr__(self, "cell_items", tuple(self.cell_items))

    @property
    def cell(self) -> dict[str, str]:
        """The cell, axis name -> value text (a new dict each time: the task stays as it is)."""
        return dict(self.cell_items)



def fleet_spec(run, text: str):
    """The fleet link model of a task (None = ideal): `fleet sim`/`fleet run`'s own rule, i.e. the
    --netem text replaces the scenario's [netem] table, an empty text keeps it."""
    from fleet.run.runspec import netem_from_args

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


def _base_row(task: Task) -> dict:
    row: dict[str, Any] = {"task": task.id, "controller": task.controller, "seed": task.seed}
    row.update(task.cell_items)
    row["netem"] = task.netem
    row["status"] = "crashed"
    row["error"] = ""
    return row


def _finish_row(row: dict, metrics: dict | None, link_totals: dict | None, t0: float, engine: str) -> dict:
    from fleet.run.metrics import METRIC_KEYS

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

    from fleet.foundation.formation import slot_offsets

    if not (math.isfinite(factor) and factor > 0):
        raise SweepError(f"spacing: expected a scale factor > 0, got {factor!r}")
    delta = sc.delta.copy()
    delta[:, :, :3] *= factor
    h = slot_offsets(delta=sc.delta, adjacency=sc.adjacency)
    eta0 = sc.eta0.copy()
    eta0[:, :3] += (factor - 1.0) * h[:, :3]
    return replace(sc.with_delta(delta), eta0=eta0)


def _load_run(task: Task):
    from fleet.run.scenario import configure, parse_scenario

    sc = parse_scenario(task.scenario_text, source=task.scenario_source)
    if task.spacing is not None:
        sc = scale_spacing(sc, factor=float(task.spacing))
    delay = task.input_delay
    return configure(sc, controller=task.controller, case=task.case, reference=task.reference,
                     t_end=task.t_end, control_hz=task.control_rate, seed=task.seed,
                     input_delay=None if delay is None else int(delay))


def run_inprocess(task: Task) -> dict:
    """One task in this process: `fleet sim` semantics (same link model, same stale policy)."""
    t0 = time.perf_counter()
    row = _base_row(task)
    try:
        from fleet.run.engine import simulate
        from fleet.run.metrics import metrics_of
        from fleet.run.runspec import engine_links, engine_stale

        run = _load_run(task)
        spec = fleet_spec(run, task.netem)
        links = engine_links(run, spec)  # with the scenario's link faults, as `fleet sim`
        stale = engine_stale(run, links, policy=task.stale)  # the sweep's stale axis, if any
        res = simulate(run, links=links, stale=stale, record_theta=False)
        m = metrics_of(res, run)
        if task.record:
            _record_task(task, res, run)
        row["status"] = "diverged" if m["diverged"] else "ok"
        row["error"] = res.reason
        return _finish_row(row, m, _link_totals(res.links), t0, "inprocess")
    except Exception as exc:  # noqa: BLE001 - a crashing cell is a result
        if _is_interrupt(exc):
            raise KeyboardInterrupt from exc
        row["error"] = _error_text(exc)
        return _finish_row(row, None, None, t0, "inprocess")


def _record_task(task: Task, res, run) -> None:
    """`--record`: the task's engine run as a recording (its options, spacing included, in the file)."""
    from fleet.run.recording import options_of, record_sim, run_meta

    opts = {**options_of(run, netem=task.netem, mode="engine"), "spacing": task.spacing,
            "stale": task.stale}
    meta = run_meta(source="sim", scenario_path=task.scenario_source, scenario_text=task.scenario_text,
                    options=opts, argv=["fleet", "sweep", "task", task.id])
    Path(task.record).parent.mkdir(parents=True, exist_ok=True)
    record_sim(task.record, res=res, run=run, meta=meta)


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


def _scenario_file_for(task: Task) -> tuple[str, str | None]:
    """A path to the task's scenario text: its own file if it still holds that text, else a temp copy."""
    p = Path(task.scenario_source)
    try:
        if p.read_text() == task.scenario_text:
            return str(p), None
    except OSError:
        pass
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix="fleet-sweep-", suffix=".toml")
    with os.fdopen(fd, "w") as f:
        f.write(task.scenario_text)
    return tmp, tmp


def lockstep_argv(task: Task, scenario_path: str, run_id: str) -> list[str]:
    """The `fleet run` command line of a task."""
    argv = [sys.executable, "-m", "fleet", "run", scenario_path, "--mode", "lockstep", "--json",
            "--run", run_id, "--controller", task.controller, "--case", task.case, "--seed", str(task.seed)]
    for flag, key in (("--reference", "reference"), ("--t-end", "t_end"), ("--control-rate", "control_rate")):
        value = getattr(task, key)
        if value is not None:
            argv += [flag, repr(value) if isinstance(value, float) else str(value)]
    if task.netem:
        argv += ["--netem", task.netem]
    if task.input_delay is not None:
        argv += ["--input-delay", str(task.input_delay)]
    if task.record:
        Path(task.record).parent.mkdir(parents=True, exist_ok=True)
        argv += ["--record", task.record]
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


def run_lockstep(task: Task) -> dict:
    """One task as real processes over Zenoh (`fleet run --mode lockstep --json`)."""
    import signal
    import subprocess
    import uuid

    t0 = time.perf_counter()
    row = _base_row(task)
    if task.stale or task.spacing is not None:
        row["error"] = "the stale and spacing axes are not available with --engine lockstep"
        return _finish_row(row, None, None, t0, "lockstep")
    path, tmp = _scenario_file_for(task)
    timeout = task.timeout or 600.0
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


def run_task(task: Task) -> dict:
    """The result row of one task (never raises for a failing run: the row says crashed)."""
    return run_lockstep(task) if task.engine == "lockstep" else run_inprocess(task)
