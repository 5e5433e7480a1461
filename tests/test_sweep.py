"""`fleet sweep`: results files, resume, crashes and divergence, engines and a Dask cluster.

Small grids only: 2 s simulated at 100 Hz control per task (paper scenario).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

PAPER_TOML = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
from fleet.apps import sweep

FAST = ["--t-end", "2", "--control-rate", "100", "--no-progress"]
GRID = ["--grid", "delay=0,50ms", "--grid", "loss=0,20%"]
N_TASKS = 2 * 2 * 1 * 2  # cells x controllers x seeds


def sweep_argv(out: Path, *extra: str) -> list[str]:
    return [str(PAPER_TOML), *GRID, "--controller", "blc", "--seeds", "2", *FAST, "--out", str(out), *extra]


def rows_of(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / sweep.RESULTS_JSONL).read_text().splitlines()]


def csv_rows(out: Path) -> list[dict]:
    import csv

    with open(out / sweep.RESULTS_CSV, newline="") as f:
        return list(csv.DictReader(f))


def strip(row: dict) -> dict:
    """A row without what depends on the machine (timings) or on the engine's name."""
    return {k: v for k, v in row.items() if k not in sweep.TIMING_KEYS and k != "engine"}


def by_task(rows: list[dict]) -> dict[str, dict]:
    return {r["task"]: strip(r) for r in rows}


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory) -> Path:
    """The reference sweep: 2 x 2 grid, BLC, seeds 1 and 2, in this process."""
    out = tmp_path_factory.mktemp("sweep") / "local"
    assert sweep.main(sweep_argv(out)) == 0
    return out


def _copy_prefix(src: Path, dst: Path, keep: int, *, torn: bool = False) -> list[bytes]:
    """dst = src's sweep.json and the first `keep` result rows (a torn extra line if asked)."""
    dst.mkdir(parents=True)
    shutil.copy(src / sweep.SWEEP_JSON, dst / sweep.SWEEP_JSON)
    lines = (src / sweep.RESULTS_JSONL).read_bytes().splitlines(keepends=True)
    data = b"".join(lines[:keep]) + (lines[keep][: len(lines[keep]) // 2] if torn else b"")
    (dst / sweep.RESULTS_JSONL).write_bytes(data)
    csv_lines = (src / sweep.RESULTS_CSV).read_bytes().splitlines(keepends=True)
    (dst / sweep.RESULTS_CSV).write_bytes(b"".join(csv_lines[: keep + 1]))
    return lines[:keep]


# ---- grid parsing ---------------------------------------------------------------------------


def test_grid_axes_map_to_netem_words():
    d = sweep.parse_grid("delay=0,50,100,200ms")
    assert d == sweep.Axis("delay", ("0ms", "50ms", "100ms", "200ms"))
    assert sweep.parse_grid("loss=0,10,30,50%").values == ("0%", "10%", "30%", "50%")
    assert sweep.parse_grid("delay=0,1s,250ms").values == ("0ms", "1s", "250ms")
    assert sweep.cell_words({"delay": "50ms", "loss": "10%"}) == "delay 50ms loss 10%"
    assert sweep.cell_words({"jitter": "5ms", "loss": "1%", "rate": "1mbit"}) == "delay 0ms 5ms loss 1% rate 1mbit"
    assert sweep.cell_words({"delay": "20ms", "jitter": "5ms", "reorder": "25%"}, "distribution normal") == \
        "delay 20ms 5ms reorder 25% distribution normal"
    cells = sweep.cells_of([d, sweep.parse_grid("loss=0,10%")])
    assert len(cells) == 8 and cells[1] == {"delay": "0ms", "loss": "10%"}
    for bad in ("delay", "speed=1,2", "delay=a,b", "loss=1,1%", "stale=hold,maybe"):
        with pytest.raises(sweep.SweepError):
            sweep.parse_grid(bad)


@pytest.mark.parametrize("grid, word", [
    (["--grid", "reorder=10%"], "reorder"),  # tc: reorder needs a delay
    (["--grid", "loss=0,150%"], "150"),
    (["--grid", "delay=0,50ms", "--grid", "delay=1ms"], "twice"),
])
def test_bad_cells_are_refused_before_anything_runs(tmp_path, capsys, grid, word):
    import multiprocessing

    out = tmp_path / "bad"
    assert sweep.main([str(PAPER_TOML), *grid, *FAST, "--jobs", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "fleet sweep:" in err and word in err
    assert not (out / sweep.RESULTS_JSONL).exists()
    assert multiprocessing.active_children() == []  # no worker was started (it would hold up the exit)


# ---- files ----------------------------------------------------------------------------------


def test_small_grid_writes_results_heatmaps_and_summary(local_sweep):
    rows = rows_of(local_sweep)
    assert len(rows) == N_TASKS
    ids = {r["task"] for r in rows}
    assert ids == {f"blc/seed={s}/delay={d}/loss={lo}" for s in (1, 2) for d in ("0ms", "50ms") for lo in ("0%", "20%")}
    assert all(r["status"] == "ok" and r["error"] == "" for r in rows)
    assert {r["netem"] for r in rows} == {f"delay {d} loss {lo}" for d in ("0ms", "50ms") for lo in ("0%", "20%")}
    for r in rows:
        assert r["sim_s"] == 2.0 and r["engine"] == "inprocess" and r["sent"] == 1200  # 6 directed links x 200
        assert (r["dropped"] == 0) == (r["loss"] == "0%")
    # the CSV holds the same rows, same columns
    crow = csv_rows(local_sweep)
    assert [c["task"] for c in crow] == [r["task"] for r in rows]
    assert list(crow[0]) == sweep.columns(["delay", "loss"])
    assert all(float(c["rms_consensus_error"]) == r["rms_consensus_error"] for c, r in zip(crow, rows))
    for name in sweep.HEATMAPS:
        png = local_sweep / f"heatmap_{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    summ = json.loads((local_sweep / "summary.json").read_text())
    assert summ["counts"] == {"ok": N_TASKS, "diverged": 0, "crashed": 0, "tasks": N_TASKS, "missing": 0}
    assert len(summ["cells"]) == 4 and all(c["runs"] == 2 and c["divergence_rate"] == 0.0 for c in summ["cells"])
    md = (local_sweep / "summary.md").read_text()
    assert "## BLC" in md and "| delay | loss | runs |" in md and md.count("\n| ") >= 5


def test_a_row_is_what_fleet_sim_prints(local_sweep, capsys):
    """Same scenario, netem words and seed: the row's metrics are `fleet sim --json`'s."""
    from fleet.apps.cli import cmd_sim

    row = next(r for r in rows_of(local_sweep) if r["task"] == "blc/seed=2/delay=50ms/loss=20%")
    capsys.readouterr()
    assert cmd_sim([str(PAPER_TOML), "--netem", "delay 50ms loss 20%", "--seed", "2", "--t-end", "2",
                    "--control-rate", "100", "--json"]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for k, v in m.items():
        if k not in sweep.TIMING_KEYS:
            assert row[k] == v, k


# ---- resume ---------------------------------------------------------------------------------


def test_resume_runs_only_the_missing_tasks(local_sweep, tmp_path):
    out = tmp_path / "resume"
    kept = _copy_prefix(local_sweep, out, 5, torn=True)  # killed while writing the 6th row
    ran: list[str] = []

    def counting(task):
        ran.append(task.id)
        return sweep.run_task(task)

    cfg = sweep.config_from_args(sweep.parser().parse_args(sweep_argv(out)))
    res = sweep.run_sweep(cfg, task_fn=counting, log=lambda m: None)
    ref = rows_of(local_sweep)
    assert res.skipped == 5 and res.ran == 3
    assert sorted(ran) == sorted(r["task"] for r in ref[5:])
    lines = (out / sweep.RESULTS_JSONL).read_bytes().splitlines(keepends=True)
    assert lines[:5] == kept  # the rows already there are untouched
    assert len(lines) == N_TASKS and by_task(rows_of(out)) == by_task(ref)
    assert [c["task"] for c in csv_rows(out)] == [r["task"] for r in rows_of(out)]
    # nothing left to do: a third run runs nothing and rewrites nothing
    before = (out / sweep.RESULTS_JSONL).read_bytes()
    ran.clear()
    res = sweep.run_sweep(cfg, task_fn=counting, log=lambda m: None)
    assert ran == [] and res.ran == 0 and (out / sweep.RESULTS_JSONL).read_bytes() == before


def test_grid_may_grow_but_options_may_not_change(local_sweep, tmp_path, capsys):
    out = tmp_path / "grow"
    shutil.copytree(local_sweep, out)
    before = (out / sweep.RESULTS_JSONL).read_bytes()
    # another t_end is another sweep: refused, nothing touched
    argv = sweep_argv(out)
    argv[argv.index("--t-end") + 1] = "3"
    assert sweep.main(argv) == 2
    assert "holds a different sweep" in capsys.readouterr().err
    assert (out / sweep.RESULTS_JSONL).read_bytes() == before
    # one more loss value: only its 4 tasks run
    argv = sweep_argv(out)
    argv[argv.index("loss=0,20%")] = "loss=0,20,40%"
    assert sweep.main(argv) == 0
    rows = rows_of(out)
    assert len(rows) == N_TASKS + 4
    assert (out / sweep.RESULTS_JSONL).read_bytes().startswith(before)
    assert {r["loss"] for r in rows[N_TASKS:]} == {"40%"}


# ---- crashes and divergence -----------------------------------------------------------------


def test_a_crashing_cell_is_recorded_and_the_rest_complete(tmp_path, monkeypatch):
    import fleet.run.engine

    real = fleet.run.engine.simulate

    def flaky(run, *, links=None, **kw):
        d = links.spec.default
        if d.delay_s == 0.05 and d.loss.probability == 0.2:
            raise RuntimeError("injected failure")
        return real(run, links=links, **kw)

    monkeypatch.setattr(fleet.run.engine, "simulate", flaky)
    out = tmp_path / "crash"
    argv = [str(PAPER_TOML), *GRID, *FAST, "--out", str(out)]
    assert sweep.main(argv) == 0
    rows = {r["task"]: r for r in rows_of(out)}
    assert len(rows) == 4
    bad = rows.pop("blc/seed=1/delay=50ms/loss=20%")
    assert bad["status"] == "crashed" and "RuntimeError: injected failure" in bad["error"]
    assert bad["rms_consensus_error"] is None
    assert all(r["status"] == "ok" for r in rows.values())
    summ = json.loads((out / "summary.json").read_text())
    assert summ["counts"]["crashed"] == 1 and summ["counts"]["ok"] == 3
    assert "## Crashes" in (out / "summary.md").read_text()
    assert (out / "heatmap_consensus_error.png").exists()
    # a resume keeps the crash unless asked to retry it; then the newest row wins
    monkeypatch.setattr(fleet.run.engine, "simulate", real)
    assert sweep.main(argv) == 0 and len(rows_of(out)) == 4
    assert sweep.main(argv + ["--retry-crashed"]) == 0
    rows2 = rows_of(out)
    assert len(rows2) == 5 and rows2[-1]["task"] == bad["task"] and rows2[-1]["status"] == "ok"
    assert json.loads((out / "summary.json").read_text())["counts"]["crashed"] == 0


def test_a_diverging_cell_is_recorded_as_diverged(tmp_path):
    """At 30 Hz control the paper's gains diverge with ideal-delay links, but not with 100 ms delay.
    (The plant at 1020 Hz, a multiple of 30 Hz: a control rate that does not divide the plant rate is refused.)"""
    out = tmp_path / "div"
    text = PAPER_TOML.read_text()
    assert text.count("plant_hz = 1000.0\ncontrol_hz = 1000.0") == 1
    scen = tmp_path / "paper30.toml"
    scen.write_text(text.replace("plant_hz = 1000.0\ncontrol_hz = 1000.0", "plant_hz = 1020.0\ncontrol_hz = 30.0"))
    assert sweep.main([str(scen), "--grid", "delay=0,100ms", "--t-end", "2",
                       "--no-progress", "--out", str(out)]) == 0
    rows = {r["delay"]: r for r in rows_of(out)}
    assert rows["0ms"]["status"] == "diverged" and rows["0ms"]["error"].startswith("diverged at t =")
    assert rows["0ms"]["diverged"] is True and rows["0ms"]["sim_s"] < 2.0
    assert rows["100ms"]["status"] == "ok"
    cells = {c["delay"]: c for c in json.loads((out / "summary.json").read_text())["cells"]}
    assert cells["0ms"]["divergence_rate"] == 1.0 and cells["100ms"]["divergence_rate"] == 0.0
    assert (out / "heatmap_divergence_rate.png").exists()


def dies_on_50ms_20pct(task: dict) -> dict:
    """A task function whose process dies (no exception, no row) on one cell."""
    if task.cell == {"delay": "50ms", "loss": "20%"}:
        os._exit(7)
    return sweep.run_task(task)


@pytest.mark.slow
def test_a_dying_worker_process_does_not_stop_the_sweep(local_sweep, tmp_path):
    out = tmp_path / "dies"
    cfg = sweep.config_from_args(sweep.parser().parse_args(sweep_argv(out, "--jobs", "2")))
    res = sweep.run_sweep(cfg, task_fn=dies_on_50ms_20pct, log=lambda m: None)
    assert res.ran == N_TASKS
    rows = {r["task"]: r for r in rows_of(out)}
    ref = by_task(rows_of(local_sweep))
    for tid, r in rows.items():
        if "/delay=50ms/loss=20%" in tid:
            assert r["status"] == "crashed" and "worker process died" in r["error"]
        else:
            assert strip(r) == ref[tid]


# ---- engines --------------------------------------------------------------------------------


@pytest.mark.slow
def test_jobs_2_gives_the_local_results(local_sweep, tmp_path):
    out = tmp_path / "jobs2"
    assert sweep.main(sweep_argv(out, "--jobs", "2")) == 0
    assert by_task(rows_of(out)) == by_task(rows_of(local_sweep))


@pytest.mark.slow
def test_lockstep_engine_gives_the_inprocess_numbers(local_sweep, tmp_path):
    """Real processes over Zenoh (`fleet run --mode lockstep`) vs the in-process engine, same seeds."""
    from fleet.run.metrics import METRIC_KEYS

    out = tmp_path / "lockstep"
    argv = [str(PAPER_TOML), "--grid", "delay=50ms", "--grid", "loss=0,20%", "--controller", "blc", *FAST,
            "--engine", "lockstep", "--jobs", "2", "--out", str(out)]
    assert sweep.main(argv) == 0
    rows = rows_of(out)
    ref = {r["task"]: r for r in rows_of(local_sweep)}
    assert len(rows) == 2
    for r in rows:
        assert r["status"] == "ok" and r["engine"] == "lockstep", r["error"]
        want = ref[r["task"]]
        for k in METRIC_KEYS:
            if k in sweep.TIMING_KEYS:
                continue
            if isinstance(want[k], float):
                assert r[k] == pytest.approx(want[k], rel=1e-9, abs=1e-12), k
            else:
                assert r[k] == want[k], k
        for k in sweep.LINK_KEYS:
            assert r[k] == want[k], k


@pytest.mark.slow
def test_dask_cluster_gives_the_local_results_and_resumes(local_sweep, tmp_path):
    """A LocalCluster of two worker processes on 127.0.0.1; the sweep starts from 3 rows already there."""
    from distributed import Client, LocalCluster

    out = tmp_path / "dask"
    kept = _copy_prefix(local_sweep, out, 3)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        with Client(cluster) as c:
            workers = c.scheduler_info()["workers"]
            assert len(workers) == 2 and all(a.startswith("tcp://127.0.0.1:") for a in workers)
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert sweep.main(sweep_argv(out, "--cluster", cluster.scheduler_address)) == 0
    lines = (out / sweep.RESULTS_JSONL).read_bytes().splitlines(keepends=True)
    assert lines[:3] == kept and len(lines) == N_TASKS
    assert by_task(rows_of(out)) == by_task(rows_of(local_sweep))
    assert json.loads((out / "summary.json").read_text())["counts"]["ok"] == N_TASKS


def test_scenario_link_overrides_are_kept_in_every_cell(tmp_path):
    text = PAPER_TOML.read_text().replace("[trajectory]", '[netem]\ndefault = "delay 10ms"\n[netem.links]\n"2->3" = "cut"\n\n[trajectory]', 1)
    scen = tmp_path / "cut.toml"
    scen.write_text(text)
    out = tmp_path / "ov"
    assert sweep.main([str(scen), "--grid", "loss=0,10%", "--t-end", "1", "--control-rate", "100", "--no-progress",
                       "--no-plots", "--out", str(out)]) == 0
    rows = {r["loss"]: r for r in rows_of(out)}
    assert rows["0%"]["netem"] == "*: loss 0%; 2->3: cut"  # the cell's words replace the default "delay 10ms"
    assert rows["0%"]["dropped"] == 100 and rows["0%"]["sent"] == 600  # 2->3 cut: its 100 poses lost
    assert rows["10%"]["dropped"] > 100


#: the interrupted sweep: enough work that SIGINT lands mid-sweep on a fast machine too (a 6 s task
#: takes 15 ms with the compiled engine: the old 8 x 6 s sweep was over before the signal; measured
#: here 40 x 60 s tasks: 0.14 s each, about 3 s of sweep after its second row on a quiet machine)
INTR_SEEDS, INTR_T_END = 10, "60"
INTR_TASKS = 2 * 2 * INTR_SEEDS


@pytest.mark.slow
def test_ctrl_c_stops_the_sweep_and_a_rerun_completes_it(tmp_path):
    """SIGINT to a running `fleet sweep`: exit 130 with whole rows only; the same command finishes the rest."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "intr"
    cmd = _with_seeds(_with_t_end(sweep_argv(out), INTR_T_END), INTR_SEEDS)
    argv = [sys.executable, "-m", "fleet", "sweep", *cmd]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    jl = out / sweep.RESULTS_JSONL
    deadline = time.monotonic() + 150  # a cold numba cache (someone edited the engine) compiles first
    while time.monotonic() < deadline and proc.poll() is None and (
            not jl.exists() or len(jl.read_bytes().splitlines()) < 2):
        time.sleep(0.01)
    assert proc.poll() is None, proc.communicate()[1]
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "resume" in err, err
    done = rows_of(out)
    assert 2 <= len(done) < INTR_TASKS and all(r["status"] == "ok" for r in done), (len(done), err)
    assert sweep.main(cmd) == 0
    rows = rows_of(out)
    assert len(rows) == INTR_TASKS and len({r["task"] for r in rows}) == INTR_TASKS
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows if r["status"] != "ok"]


def _with_seeds(argv: list[str], seeds: int) -> list[str]:
    argv = list(argv)
    argv[argv.index("--seeds") + 1] = str(seeds)
    return argv


def _with_t_end(argv: list[str], t_end: str) -> list[str]:
    argv = list(argv)
    argv[argv.index("--t-end") + 1] = t_end
    return argv


def _task(tid: str) -> sweep.Task:
    return sweep.Task(id=tid, scenario_text="", scenario_source="", cell_items=(), netem="", controller="BLC",
                      seed=1, case="nominal")


def test_a_task_is_frozen_and_checks_its_engine(tmp_path):
    """Tasks are values: no field can be changed after the sweep built them, and a bad engine is named."""
    import dataclasses
    import pickle

    cfg = sweep.config_from_args(sweep.parser().parse_args(sweep_argv(tmp_path / "never-run")))
    tasks, _ = sweep.build_tasks(cfg)
    t = tasks[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        t.seed = 3
    t.cell["delay"] = "999ms"  # a copy
    assert t.cell["delay"] != "999ms" and t.cell == dict(t.cell_items)
    assert pickle.loads(pickle.dumps(t)) == t  # crosses to worker processes as it is
    assert len({x.id for x in tasks}) == len(tasks)
    with pytest.raises(sweep.SweepError, match="--engine"):
        dataclasses.replace(t, engine="fast")


@pytest.mark.parametrize("how", ["raises", "returns_a_crash_row"])
def test_a_ctrl_c_turned_into_another_error_still_interrupts(how):
    """A SIGINT that lands where compiled code turns it into another error (a proof run: numba's
    unboxing of a Generator gave "AttributeError: 'PCG64' object has no attribute 'ctypes'", no
    KeyboardInterrupt chained) interrupts the serial sweep: no row for that task, none after it."""
    import os
    import signal

    emitted = []

    def fn(task):
        if task.id != "b":
            return {"task": task.id, "status": "ok"}
        hit = False
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs at the next bytecode boundary
                pass
        except KeyboardInterrupt:
            hit = True
        assert hit
        if how == "raises":
            raise AttributeError("'numpy.random._pcg64.PCG64' object has no attribute 'ctypes'")
        return {"task": task.id, "status": "crashed"}

    before = signal.getsignal(signal.SIGINT)  # (not always Python's default: pytest plugins may set their own)
    with pytest.raises(KeyboardInterrupt):
        sweep._run_serial([_task(i) for i in "abc"], fn, lambda t, row: emitted.append(row["task"]))
    assert emitted == ["a"]
    assert signal.getsignal(signal.SIGINT) is before, "the sweep's SIGINT handler was not put back"
