"""Bad input (issue 10, findings 4-8 and 10): every mistake gets a clear error naming the file and
field, or the option, and exit code 2 (usage/input) - never a traceback, never a silent last-wins,
never "diverged" for a NaN in the file. Fast: in-process, tiny runs."""

from __future__ import annotations

import math
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from fleet.apps import cli, sweep
from fleet.run.scenario import (
    MAX_FILE_BYTES,
    RECORD_BYTES_PER_VESSEL_STEP,
    ScenarioError,
    configure,
    load_scenario,
    parse_scenario,
)

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "scenarios" / "paper.toml"
SRC = "edited/bad.toml"


def _mod(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, f"{old!r} not found exactly once"
    return text.replace(old, new)


def _refused(text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source=SRC)
    msg = str(info.value)
    assert msg.startswith(f"{SRC}: "), msg
    return msg


# ---- finding 5: NaN / inf physical values are refused, the field named -----------------------------

NONFINITE = [
    ("[vessel] weight = nan", "mass = 25.0\n", "mass = 25.0\nweight = nan\n", "vessel.weight"),
    ("[vessel] buoyancy = inf", "mass = 25.0\n", "mass = 25.0\nbuoyancy = inf\n", "vessel.buoyancy"),
    ("[vessel] mass = inf", "mass = 25.0\n", "mass = inf\n", "vessel.mass"),
    ("theta0_other = nan", "theta0_other = 0.0", "theta0_other = nan", "estimator.theta0_other"),
    ("disturbance omega = nan", "omega = 1.0\n", "omega = nan\n", "cases.disturbance.disturbance.omega"),
    ("controller a = -inf", "a = 10.0\n", "a = -inf\n", "controller.blc.a"),
    ("plant_hz = inf", "plant_hz = 1000.0", "plant_hz = inf", "rates.plant_hz"),
    ("a per-vessel mass = nan", "eta0 = [2.0, 3.0, 3.0, 0.3, 0.0, 0.2]",
     "eta0 = [2.0, 3.0, 3.0, 0.3, 0.0, 0.2]\nparams = { mass = nan }", "vessels[2].params.mass"),
    ("sigma_eta = inf", "sigma_eta = 0.2", "sigma_eta = inf", "cases.noise.noise.sigma_eta"),
    ("t_end = nan", "t_end = 20.0", "t_end = nan", "t_end"),
]


@pytest.mark.parametrize("old, new, field", [c[1:] for c in NONFINITE], ids=[c[0] for c in NONFINITE])
def test_nonfinite_values_are_refused_with_the_field(paper_text, old, new, field):
    msg = _refused(_mod(paper_text, old, new))
    assert f": {field}: " in msg and "finite" in msg, msg


def test_tau_max_may_be_inf_but_not_nan(paper_text):
    ok = parse_scenario(_mod(paper_text, "mass = 25.0\n", "mass = 25.0\ntau_max = inf\n"), source=SRC)
    assert ok.vessels[0].tau_max == math.inf
    msg = _refused(_mod(paper_text, "mass = 25.0\n", "mass = 25.0\ntau_max = nan\n"))
    assert ": vessel.tau_max: " in msg


# ---- finding 6: no silent last-wins ------------------------------------------------------------------

EDGES = "edges = [[1, 2], [2, 3], [3, 4]]\nweights = [1.0, 1.0, 1.0]"
DELTA34 = "i = 3\nj = 4\nd = [0.0, -10.0, 0.0]"


def test_duplicate_edge_is_refused(paper_text):
    msg = _refused(_mod(paper_text, EDGES, "edges = [[1, 2], [2, 3], [3, 4], [2, 1]]\nweights = [1.0, 1.0, 1.0, 5.0]"))
    assert ": graph.edges[3]: " in msg and "twice" in msg and "graph.edges[0]" in msg, msg
    # the same orientation twice, same weight: still refused
    msg = _refused(_mod(paper_text, EDGES, "edges = [[1, 2], [2, 3], [3, 4], [2, 3]]\nweights = [1.0, 1.0, 1.0, 1.0]"))
    assert ": graph.edges[3]: " in msg and "graph.edges[1]" in msg, msg


def test_contradictory_delta_is_refused(paper_text):
    msg = _refused(_mod(paper_text, DELTA34, DELTA34 + "\n[[formation.delta]]\ni = 4\nj = 3\nd = [0.0, 4.0, 0.0]"))
    assert ": formation.delta[3]: " in msg and "(4, 3)" in msg and "twice" in msg, msg


def test_delta_on_a_non_edge_is_refused(paper_text):
    msg = _refused(_mod(paper_text, DELTA34, DELTA34 + "\n[[formation.delta]]\ni = 1\nj = 3\nd = [0.0, 4.0, 0.0]"))
    assert ": formation.delta[3]: " in msg and "(1, 3)" in msg and "not an edge" in msg, msg


# ---- finding 7: messages say what is wrong, and where ------------------------------------------------


def test_infinite_weight_names_the_weight(paper_text):
    msg = _refused(_mod(paper_text, EDGES, EDGES.replace("weights = [1.0,", "weights = [inf,")))
    assert ": graph.weights[0]: " in msg and "finite" in msg and "Eigenvalues" not in msg, msg


def test_huge_weight_is_not_called_no_b(paper_text):
    msg = _refused(_mod(paper_text, EDGES, EDGES.replace("weights = [1.0,", "weights = [1e308,")))
    assert ": graph.weights[0]: " in msg and "b_i" not in msg, msg
    # within the bound but 1e12 times the rest: numerically singular, and said so (b_i > 0 everywhere)
    msg = _refused(_mod(paper_text, EDGES, EDGES.replace("weights = [1.0,", "weights = [1e12,")))
    assert ": graph: " in msg and "numerically singular" in msg and "no vessel has b_i" not in msg, msg


def test_no_b_is_still_explained(paper_text):
    msg = _refused(_mod(paper_text, "b = [1.0, 1.0, 1.0, 1.0]", "b = [0.0, 0.0, 0.0, 0.0]"))
    assert "no vessel has b_i > 0" in msg


def test_netem_link_to_an_unknown_vessel_names_file_and_field(paper_text):
    msg = _refused(_mod(paper_text, "[trajectory]", '[netem.links]\n"2->9" = "delay 10ms"\n\n[trajectory]'))
    assert ': netem.links."2->9": ' in msg and "1..4" in msg, msg


def test_binary_garbage_names_the_file(tmp_path):
    p = tmp_path / "garbage.toml"
    p.write_bytes(b"name = \"x\"\n\xff\xfe\x00\x99binary")
    with pytest.raises(ScenarioError, match=re.escape(str(p)) + r": not UTF-8 text \(byte 0xff at offset 11\)"):
        load_scenario(p)


@pytest.mark.parametrize("path", ["/dev/zero", "/dev/null", "DIR"])
def test_non_regular_files_are_refused_without_reading(path, tmp_path):
    if path == "DIR":
        path = str(tmp_path)
    elif not os.path.exists(path):
        pytest.skip(f"{path} does not exist here")
    with pytest.raises(ScenarioError, match=re.escape(path) + ": not a regular file"):
        load_scenario(path)


def test_fifo_is_refused_without_blocking(tmp_path):
    p = tmp_path / "fifo.toml"
    os.mkfifo(p)  # opening it for reading would block until a writer comes
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario(p)


def test_oversized_file_is_refused(tmp_path, paper_text):
    p = tmp_path / "big.toml"
    p.write_text(paper_text + "\n# " + "x" * MAX_FILE_BYTES + "\n")
    with pytest.raises(ScenarioError, match=re.escape(str(p)) + r": too large .*at most 1 MiB"):
        load_scenario(p)
    p.write_text(paper_text + "\n# " + "x" * (MAX_FILE_BYTES - len(paper_text) - 10) + "\n")
    assert load_scenario(p).n == 4  # just under the bound: fine


def test_sim_on_dev_zero_exits_2_at_once(capsys):
    assert cli.main(["sim", "/dev/zero"]) == 2
    assert "/dev/zero: not a regular file" in capsys.readouterr().err


# ---- finding 4: run options ------------------------------------------------------------------------


def _usage_error(main, argv, option, capsys) -> str:
    """main(argv) is refused by argparse: SystemExit(2), the option named on stderr, no traceback."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}" in err and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("argv, option", [
    (["--seed", "-1"], "--seed"),
    (["--seed", "1.5"], "--seed"),
    (["--seed", str(2**64)], "--seed"),
    (["--t-end", "inf"], "--t-end"),
    (["--t-end", "nan"], "--t-end"),
    (["--t-end", "0"], "--t-end"),
    (["--t-end", "-3"], "--t-end"),
    (["--control-rate", "1e9"], "--control-rate"),
    (["--control-rate", "0"], "--control-rate"),
    (["--control-rate", "nan"], "--control-rate"),
])
def test_sim_option_types(argv, option, capsys):
    _usage_error(cli.main, ["sim", str(PAPER), *argv], option, capsys)


@pytest.mark.parametrize("argv, option", [
    (["--seed", "-1"], "--seed"),
    (["--run", "a/b"], "--run"),
    (["--run", ""], "--run"),
    (["--port", "70000"], "--port"),
    (["--t-end", "inf"], "--t-end"),
    (["--telemetry-hz", "-1"], "--telemetry-hz"),
    (["--start-timeout", "nan"], "--start-timeout"),
])
def test_run_option_types(argv, option, capsys):
    from fleet.apps import launcher

    _usage_error(launcher.main, [str(PAPER), *argv], option, capsys)


@pytest.mark.parametrize("argv, option", [
    (["--seed", "-1"], "--seed"),
    (["--seeds", "0"], "--seeds"),
    (["--jobs", "-2"], "--jobs"),
    (["--t-end", "1e400"], "--t-end"),
    (["--control-rate", "inf"], "--control-rate"),
    (["--timeout", "0"], "--timeout"),
])
def test_sweep_option_types(argv, option, capsys, tmp_path):
    _usage_error(sweep.main, [str(PAPER), "--out", str(tmp_path / "s"), *argv], option, capsys)


@pytest.mark.parametrize("argv, option", [
    (["show", "--run", "a/b"], "--run"),
    (["show", "--timeout", "-1"], "--timeout"),
    (["set", "all", "delay", "1ms", "--apply-at-step", "-5"], "--apply-at-step"),
    (["show", "--lease-ms", "0"], "--lease-ms"),
])
def test_netem_control_option_types(argv, option, capsys):
    from netem import control

    _usage_error(control.main, argv, option, capsys)


def test_zero_step_run_is_refused(paper_scenario):
    for t_end in (1e-4, 4e-4):
        with pytest.raises(ScenarioError, match=r"^--t-end: .* no control sample.*t_end >= 0\.001 s"):
            configure(paper_scenario, t_end=t_end)
    assert configure(paper_scenario, t_end=6e-4).steps == 1  # one sample: fine


@pytest.mark.parametrize("t_end", [1e308, 1e9])
def test_huge_t_end_is_refused_before_allocating(paper_scenario, t_end):
    with pytest.raises(ScenarioError) as info:
        configure(paper_scenario, t_end=t_end)
    msg = str(info.value)
    assert msg.startswith("--t-end: ") and "above the limit of 2 GiB" in msg, msg


def test_record_bound_is_the_stated_one(paper_scenario, monkeypatch):
    """The bound is exact: steps x vessels x RECORD_BYTES_PER_VESSEL_STEP against 2 GiB (and
    FLEET_MAX_RECORD_GIB moves it)."""
    limit_steps = (2 << 30) // (4 * RECORD_BYTES_PER_VESSEL_STEP)  # 932067 samples for 4 vessels
    assert configure(paper_scenario, t_end=limit_steps / 1000.0).steps == limit_steps
    with pytest.raises(ScenarioError, match="above the limit of 2 GiB"):
        configure(paper_scenario, t_end=(limit_steps + 1) / 1000.0)
    monkeypatch.setenv("FLEET_MAX_RECORD_GIB", "0.5")
    with pytest.raises(ScenarioError, match="above the limit of 512 MiB"):
        configure(paper_scenario, t_end=limit_steps / 1000.0)


def test_engine_recording_matches_the_stated_bytes():
    """RECORD_BYTES_PER_VESSEL_STEP is what fleet.run.engine really allocates per vessel and sample."""
    from fleet.run.engine import _alloc

    rec = _alloc(10, 3, True)
    assert sum(a.nbytes for a in rec.values()) == 10 * 3 * RECORD_BYTES_PER_VESSEL_STEP


def test_sim_t_end_1e9_exits_2_quickly_with_the_size():
    """The real command line: exit 2 with the option and the size, not a 175 TiB allocation."""
    p = subprocess.run([sys.executable, "-m", "fleet", "sim", str(PAPER), "--t-end", "1e9", "--json"],
                       capture_output=True, text=True, timeout=120, cwd=str(REPO))
    assert p.returncode == 2, p.stderr
    assert "--t-end" in p.stderr and "PiB" in p.stderr and "limit of 2 GiB" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and p.stdout == ""


def test_run_hub_refuses_a_hosts_file_before_starting_anything(capsys, tmp_path):
    """`fleet run --hub` puts the plant and the netem node in the router's process: it refuses a hosts
    file (the hub is one process on one host), whatever the file holds."""
    from fleet.apps import launcher

    assert launcher.main([str(PAPER), "--hub", "--hosts", str(tmp_path / "hosts.toml"), "--run", "never"]) == 2
    assert "--hub with --hosts" in capsys.readouterr().err


def test_run_refuses_a_huge_t_end_before_starting_anything(capsys):
    from fleet.apps import launcher

    assert launcher.main([str(PAPER), "--t-end", "1e9", "--run", "never-started"]) == 2
    assert "--t-end" in capsys.readouterr().err


def test_scenario_rates_extremes(paper_text):
    msg = _refused(_mod(paper_text, "plant_hz = 1000.0", "plant_hz = 1e308"))
    assert ": rates.plant_hz: " in msg
    msg = _refused(_mod(paper_text, "control_hz = 1000.0", "control_hz = 1e-308"))
    assert ": rates: " in msg and "plant steps per control sample" in msg
    msg = _refused(_mod(paper_text, "seed = 1\n", "seed = -1\n"))
    assert ": seed: " in msg


# ---- finding 8: a control rate that does not divide the plant rate -----------------------------------


@pytest.mark.parametrize("rate", [7.0, 3.0, 2000.0, 999.0])
def test_control_rate_must_divide_the_plant_rate(paper_scenario, rate):
    with pytest.raises(ScenarioError) as info:
        configure(paper_scenario, control_hz=rate)
    msg = str(info.value)
    assert msg.startswith("--control-rate: ") and "does not divide the plant rate 1000 Hz" in msg, msg
    assert "rates.plant_hz" in msg


@pytest.mark.parametrize("rate", [1000.0, 500.0, 100.0, 40.0, 1000.0 / 3])
def test_divisors_are_accepted_and_the_plant_rate_kept(paper_scenario, rate):
    run = configure(paper_scenario, control_hz=rate)
    assert run.plant_hz == 1000.0 and run.substeps == round(1000.0 / rate)


def test_sweep_exit_code_when_every_task_crashed(monkeypatch, tmp_path, capsys):
    import fleet.run.engine

    def boom(*a, **kw):
        raise RuntimeError("injected")

    monkeypatch.setattr(fleet.run.engine, "simulate", boom)
    out = tmp_path / "allcrash"
    argv = [str(PAPER), "--grid", "delay=0,10ms", "--t-end", "0.05", "--control-rate", "100", "--no-progress",
            "--no-plots", "--out", str(out)]
    assert sweep.main(argv) == 1
    assert "every task crashed (2 of 2" in capsys.readouterr().err


def test_sweep_exit_codes():
    o = sweep.SweepOutcome
    assert sweep.exit_code(o(tasks=3, skipped=0, ran=3, counts={"ok": 0, "diverged": 0, "crashed": 3, "tasks": 3})) == 1
    assert sweep.exit_code(o(tasks=3, skipped=0, ran=3, counts={"ok": 1, "diverged": 0, "crashed": 2, "tasks": 3})) == 0
    assert sweep.exit_code(o(tasks=3, skipped=0, ran=3, counts={"ok": 0, "diverged": 3, "crashed": 0, "tasks": 3})) == 0
    assert sweep.exit_code(o(tasks=3, skipped=0, ran=1, counts={"ok": 0, "diverged": 0, "crashed": 1, "tasks": 3},
                             interrupted=True)) == 130


def test_sweep_out_existing_file(tmp_path, capsys):
    f = tmp_path / "results.txt"
    f.write_text("not a directory\n")
    assert sweep.main([str(PAPER), "--t-end", "0.05", "--control-rate", "100", "--no-progress",
                       "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"--out {f}: exists and is not a directory" in err and "Traceback" not in err
    assert f.read_text() == "not a directory\n"


def test_run_summary_says_interrupted():
    from fleet.apps.launcher import run_status

    assert run_status({"diverged": False}, interrupted=True).startswith("interrupted")
    assert run_status({"diverged": True}, interrupted=True).startswith("interrupted")
    assert run_status({"diverged": False}, interrupted=False) == "ok"
    assert run_status({"diverged": True}, interrupted=False) == "DIVERGED"


def test_sim_interrupted_prints_no_metrics(monkeypatch, capsys):
    import fleet.run.engine

    def interrupted(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(fleet.run.engine, "simulate", interrupted)
    assert cli.main(["sim", str(PAPER), "--t-end", "0.01", "--json"]) == 130
    cap = capsys.readouterr()
    assert "interrupted" in cap.err and cap.out == ""


# ---- netem set/show with no router ------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("verb", [["show"], ["set", "2->3", "delay", "10ms"]])
def test_netem_control_without_a_router(verb, capsys):
    from netem import control

    ep = f"tcp/127.0.0.1:{_free_port()}"
    assert control.main([*verb, "--connect", ep, "--timeout", "1"]) == 1
    err = capsys.readouterr().err
    assert f"cannot reach a fleet router at {ep}" in err and "--connect" in err and "Traceback" not in err, err


def test_sweep_seeds_past_the_seed_range(tmp_path, capsys):
    out = tmp_path / "s"
    assert sweep.main([str(PAPER), "--seed", str(2**63 - 1), "--seeds", "2", "--t-end", "0.05", "--control-rate",
                       "100", "--no-progress", "--out", str(out)]) == 2
    assert "--seeds: seeds 9223372036854775807..9223372036854775808" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("node", [["plant"], ["agent", "--id", "1"]])
def test_node_without_a_router_says_so(node, capsys):
    ep = f"tcp/127.0.0.1:{_free_port()}"
    assert cli.main([*node, str(PAPER), "--t-end", "0.1", "--connect", ep]) == 1
    err = capsys.readouterr().err
    assert f"fleet {node[0]}: zenoh: Unable to connect" in err and "--connect" in err and "Traceback" not in err, err
