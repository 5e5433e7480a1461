"""The public Python API (fleet/apps/api.py, README "Python API"): `from fleet import load_scenario, simulate`.

`simulate` goes through `fleet sim`'s code path (fleet.run.runspec.run_engine): for the same options it
gives the trace `fleet sim --trace` writes and the metrics `fleet sim --json` prints, exactly."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys

import numpy as np
import pytest
from helpers_proc import PAPER, REPO, TRACE_KEYS, fleet_sim, load_trace

from fleet import load_scenario, simulate
from fleet.run.scenario import ScenarioError

#: the metrics that depend on the wall clock
WALL = ("wall_s", "rtf")

CASES = {
    "ideal": {"t_end": 2.0},
    "netem": {"t_end": 2.0, "netem": "delay 50ms loss 10%", "controller": "lc", "case": "disturbance", "seed": 7,
              "stale": "predict", "control_rate": 500.0},
}


def _argv(opts: dict) -> list[str]:
    out = []
    for k, v in opts.items():
        out += [f"--{k.replace('_', '-')}={v}"]
    return out


@pytest.mark.parametrize("name", sorted(CASES))
def test_simulate_equals_fleet_sim(tmp_path, name):
    opts = CASES[name]
    trace = tmp_path / "trace.npz"
    out = fleet_sim([PAPER, *_argv(opts), "--json", "--trace", trace])
    cli_metrics = json.loads(out.stdout.strip().splitlines()[-1])
    cli_trace = load_trace(trace)

    r = simulate(scenario=PAPER, **opts)
    assert set(r.metrics) == set(cli_metrics)
    assert {k: v for k, v in r.metrics.items() if k not in WALL} == \
        {k: v for k, v in cli_metrics.items() if k not in WALL}
    for k in TRACE_KEYS:
        assert np.array_equal(getattr(r, k), cli_trace[k]), k
    assert r.run.t_end == opts["t_end"] and r.eta.shape == (round(opts["t_end"] * r.run.control_hz), r.run.n, 6)
    if name == "netem":
        assert r.result.links  # the link model was used
        # a loaded scenario is the same as its file
        again = simulate(scenario=load_scenario(PAPER), **opts)
        assert all(np.array_equal(getattr(again, k), getattr(r, k)) for k in TRACE_KEYS)


@pytest.mark.parametrize(
    ("opts", "name"),
    [
        ({"t_end": -1}, "t_end"),
        ({"t_end": float("nan")}, "t_end"),
        ({"t_end": 1e-5}, "t_end"),  # no control sample (checked by fleet.run.scenario.configure)
        ({"controller": "pid"}, "controller"),
        ({"case": "storm"}, "case"),
        ({"reference": "own"}, "reference"),
        ({"control_rate": 7.0}, "control_rate"),  # does not divide the plant rate
        ({"control_rate": 0}, "control_rate"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"seed": True}, "seed"),
        ({"netem": "delay banana"}, "netem"),
        ({"netem": 50}, "netem"),
        ({"stale": "forget"}, "stale"),
        ({"scenario": 3}, "scenario"),
    ],
)
def test_bad_option_names_it(opts, name):
    kw = {"scenario": PAPER, "t_end": 0.1, **opts}
    with pytest.raises(ScenarioError) as ei:
        simulate(**kw)
    assert str(ei.value).startswith(f"{name}: "), str(ei.value)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ScenarioError, match="nope.toml"):
        simulate(scenario=tmp_path / "nope.toml")


def test_keyword_only():
    with pytest.raises(TypeError):
        simulate(PAPER)  # type: ignore[misc]
    with pytest.raises(TypeError):
        simulate(PAPER, "blc")  # type: ignore[misc]
    params = inspect.signature(simulate).parameters.values()
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in params)


def test_options_mirror_fleet_sim():
    """simulate's keywords and defaults are `fleet sim`'s run options (output options aside)."""
    import argparse

    from fleet.run.runspec import add_run_options

    p = argparse.ArgumentParser()
    add_run_options(p)
    cli = {a.dest: a.default for a in p._actions if a.dest not in ("help", "json", "trace")}
    api = {k: v.default for k, v in inspect.signature(simulate).parameters.items()}
    assert api.pop("scenario") is inspect.Parameter.empty and cli.pop("scenario") is None
    assert api == cli
    for k in api:  # every argument documented
        assert f"{k}:" in simulate.__doc__, k


def test_import_fleet_stays_cheap():
    code = ("import sys, fleet; assert 'fleet.apps.api' not in sys.modules and 'numpy' not in sys.modules; "
            "from fleet import transport, simulate, SimulationResult; assert transport.__name__ == 'fleet.transport'; assert 'fleet.apps.api' in sys.modules; "
            "import fleet.apps.api as a; assert fleet.simulate is a.simulate\n"
            "try:\n    fleet.nothing\nexcept AttributeError:\n    pass\nelse:\n    raise SystemExit(1)")
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True, timeout=60)


def test_node_faults_are_outages(tmp_path, paper_text):
    """The engine applies node faults as `fleet run` in lockstep does (`fleet.run.outages`): agent 1
    killed at 0.05 s gives its vessel zero thrust from sample 5 (100 Hz) on; before, the run is the
    plain one bit for bit; the other vessels stay controlled."""
    sc = tmp_path / "nf.toml"
    sc.write_text(paper_text + '\n[[faults]]\nat = 0.05\nnode = "agent1"\naction = "kill"\n')
    plain = tmp_path / "plain.toml"
    plain.write_text(paper_text)
    r = simulate(scenario=sc, t_end=0.2, control_rate=100.0)
    p = simulate(scenario=plain, t_end=0.2, control_rate=100.0)
    assert np.array_equal(r.tau[:5], p.tau[:5])
    assert np.all(r.tau[5:, 0] == 0.0) and np.all(np.abs(r.tau[5:, 1:]).sum(axis=2) > 0)
