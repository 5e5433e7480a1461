"""The control loop's own delay as a fault (`--input-delay SAMPLES`, `rates.input_delay`, issue 10): the
tau computed at sample k acts on the plant from sample k + d, zero before. The engine's compiled ring
and the stepwise path's `InputDelay` (also the plant node's) are independent implementations of it and
must agree bit for bit; lockstep equals the engine with it; bad values name the option or field."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.run.closedloop import InputDelay
from fleet.run.engine import simulate
from fleet.run.scenario import ScenarioError, configure, load_scenario, parse_scenario, read_scenario_text
from helpers_proc import PAPER


def test_input_delay_is_a_pure_shift():
    rng = np.random.default_rng(3)
    taus = rng.normal(size=(20, 4, 6))
    for d in (0, 1, 3):
        dl = InputDelay(n=4, samples=d)
        out = np.array([dl.push(k=k, tau=taus[k]) for k in range(20)])
        expect = np.concatenate([np.zeros((d, 4, 6)), taus[:20 - d]])
        assert np.array_equal(out, expect), d


@pytest.mark.parametrize("d", [1, 2])
def test_compiled_ring_equals_the_stepwise_path(d):
    """1 kHz (where the paper's BLC survives one sample and not two), with a link model on, so both
    paths run their neighbour handling too."""
    from fleet.run.runspec import engine_links, engine_stale, netem_from_args

    run = configure(load_scenario(PAPER), t_end=0.4, input_delay=d, seed=5)
    spec = netem_from_args(run, "delay 2ms loss 5%")
    la, lb = engine_links(run, spec), engine_links(run, spec)
    a = simulate(run, links=la, stale=engine_stale(run, la))
    b = simulate(run, links=lb, stale=engine_stale(run, lb), compiled=False)
    for k in ("eta", "nu", "tau"):
        assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
    assert np.all(a.tau[:d] == 0.0) and np.any(a.tau[d] != 0.0)


def test_zero_delay_is_the_paper_loop_and_one_sample_at_100hz_diverges():
    """d = 0 is the loop without the option (bit for bit); one 10 ms sample of input delay diverges the
    paper's BLC within 0.2 s (the README's statement, measured)."""
    sc = load_scenario(PAPER)
    base = simulate(configure(sc, control_hz=100, t_end=2))
    zero = simulate(configure(sc, control_hz=100, t_end=2, input_delay=0))
    assert np.array_equal(base.eta, zero.eta) and np.array_equal(base.tau, zero.tau)
    one = simulate(configure(sc, control_hz=100, t_end=2, input_delay=1))
    assert not base.diverged and one.diverged and one.t[-1] < 0.2, one.reason


def test_bad_input_delay_names_the_option_or_field(tmp_path):
    sc = load_scenario(PAPER)
    for bad in (-1, 1.5, True, 10**9):
        with pytest.raises(ScenarioError, match="--input-delay"):
            configure(sc, input_delay=bad)
    text = read_scenario_text(PAPER).replace("[rates]", "[rates]\ninput_delay = -2", 1)
    assert "input_delay = -2" in text
    with pytest.raises(ScenarioError, match="rates.input_delay"):
        parse_scenario(text, source="x.toml")
    from fleet import simulate as api_simulate

    with pytest.raises(ScenarioError, match="^input_delay"):
        api_simulate(scenario=PAPER, input_delay=-1)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_lockstep_with_input_delay_equals_the_engine(tmp_path):
    """The plant node's delay line against the engine's compiled ring: 1 kHz, one sample, 0.5 s."""
    from helpers_proc import fleet_run, fleet_sim, load_trace, trace_diff

    args = ["--t-end", "0.5", "--control-rate", "1000", "--seed", "7", "--input-delay", "1"]
    fleet_sim([PAPER, *args, "--trace", tmp_path / "sim.npz"], timeout=300)
    with fleet_run([str(PAPER), *args, "--json", "--trace", str(tmp_path / "run.npz")], tmp_path, tag="indelay") as fr:
        rc = fr.wait()
    assert rc == 0, fr.diagnostics()
    tr = load_trace(tmp_path / "run.npz")
    assert tr["t"].shape[0] == 500 and np.all(tr["tau"][0] == 0.0)
    diff = trace_diff(tmp_path / "run.npz", tmp_path / "sim.npz")
    assert max(diff.values()) == 0.0, diff
