"""Scenario files (fleet.run.scenario): the paper scenario resolves to the paper's arrays, and every kind
of mistake raises ScenarioError naming the source and the field."""

from __future__ import annotations

import re

import numpy as np
import pytest

from fleet.run.scenario import ScenarioError, configure, load_scenario, parse_scenario

SRC = "edited/paper-copy.toml"


def _mod(text: str, old: str, new: str) -> str:
    """text with `old` replaced by `new` exactly once (so a test cannot pass on an unmodified file)."""
    assert text.count(old) == 1, f"{old!r} not found exactly once in paper.toml"
    return text.replace(old, new)


def _error(text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source=SRC)
    msg = str(info.value)
    assert msg.startswith(f"{SRC}: "), msg  # the source comes first
    return msg


def test_paper_scenario_resolves(paper_text):
    sc = parse_scenario(paper_text, source=SRC)
    assert sc.n == 4 and sc.source == SRC
    adj = np.zeros((4, 4))
    for i, j in ((0, 1), (1, 2), (2, 3)):
        adj[i, j] = adj[j, i] = 1.0
    np.testing.assert_array_equal(sc.adjacency, adj)
    np.testing.assert_array_equal(sc.b, np.ones(4))
    np.testing.assert_array_equal(sc.delta[0, 1, :3], [0, 10, 0])
    np.testing.assert_array_equal(sc.delta, -np.swapaxes(sc.delta, 0, 1))
    np.testing.assert_array_equal(sc.eta0[1], [2.5, 3.5, 3.0, 0.2, 0.0, 0.25])
    run = configure(sc, controller="blc")
    assert run.h == 1e-3 and run.substeps == 1 and run.steps == 20000
    theta0 = run.state0[0, 6:30]
    np.testing.assert_array_equal(theta0[3::4], 0.02)
    assert np.all(np.delete(theta0, np.arange(3, 24, 4)) == 0.0)
    np.testing.assert_allclose(run.theta_star[0, 3::4], 1 / np.array([33, 31, 33, 50, 55, 60.0]), rtol=1e-15)


# (description, old, new, text the message must contain)
BAD = [
    ("missing graph.b", "b = [1.0, 1.0, 1.0, 1.0]\n", "", ["graph", "`b`", "missing"]),
    ("missing name", 'name = "paper"\n', "", ["`name`", "missing"]),
    ("missing eta0", "eta0 = [2.5, 3.5, 3.0, 0.2, 0.0, 0.25]", "nu0 = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
     ["vessels[1]", "`eta0`", "missing"]),
    ("eta0 with 5 values", "eta0 = [2.5, 3.5, 3.0, 0.2, 0.0, 0.25]", "eta0 = [2.5, 3.5, 3.0, 0.2, 0.0]",
     ["vessels[1].eta0", "6", "5"]),
    ("disconnected graph, all b_i = 0",
     "edges = [[1, 2], [2, 3], [3, 4]]\nweights = [1.0, 1.0, 1.0]\nb = [1.0, 1.0, 1.0, 1.0]",
     "edges = [[1, 2], [3, 4]]\nweights = [1.0, 1.0]\nb = [0.0, 0.0, 0.0, 0.0]", ["graph", "disconnected"]),
    ("disconnected graph, one component without b_i > 0",
     "edges = [[1, 2], [2, 3], [3, 4]]\nweights = [1.0, 1.0, 1.0]\nb = [1.0, 1.0, 1.0, 1.0]",
     "edges = [[1, 2], [3, 4]]\nweights = [1.0, 1.0]\nb = [1.0, 1.0, 0.0, 0.0]", ["graph", "disconnected"]),
    ("connected graph, all b_i = 0", "b = [1.0, 1.0, 1.0, 1.0]", "b = [0.0, 0.0, 0.0, 0.0]", ["graph", "b_i"]),
    ("negative b_i", "b = [1.0, 1.0, 1.0, 1.0]", "b = [1.0, -1.0, 1.0, 1.0]", ["graph.b", ">= 0"]),
    ("negative edge weight", "weights = [1.0, 1.0, 1.0]", "weights = [1.0, -1.0, 1.0]", ["graph.weights[1]"]),
    ("edge to an unknown vessel", "edges = [[1, 2], [2, 3], [3, 4]]", "edges = [[1, 2], [2, 3], [3, 5]]",
     ["graph.edges[2]"]),
    ("negative K1", "K1 = [25.0, 25.0, 25.0, 5.0, 5.0, 5.0]", "K1 = [25.0, -25.0, 25.0, 5.0, 5.0, 5.0]",
     ["controller.lc.K1", "> 0"]),
    ("zero K2", "K2 = [60.0, 60.0, 60.0, 15.0, 15.0, 15.0]", "K2 = [60.0, 60.0, 0.0, 15.0, 15.0, 15.0]",
     ["controller.lsmc.K2", "> 0"]),
    ("negative shunting a", "a = 10.0", "a = -10.0", ["controller.blc.a", "> 0"]),
    ("L with a zero entry", "L = [100.0, 100.0, 100.0, 100.0, 100.0, 100.0]",
     "L = [100.0, 100.0, 0.0, 100.0, 100.0, 100.0]", ["estimator.L", "positive definite"]),
    ("P with a negative entry", "P = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]", "P = [0.1, 0.1, 0.1, 0.1, -0.1, 0.1]",
     ["estimator.P", "positive definite"]),
    ("zero gain floor", "gain_floor = 0.002", "gain_floor = 0.0", ["estimator.gain_floor"]),
    ("unknown field in a table", "gain_floor = 0.002", "gain_floor = 0.002\ngain_flor = 0.003",
     ["estimator", "unknown field", "`gain_flor`"]),
    ("unknown top-level field", 'name = "paper"', 'name = "paper"\ncolour = "red"', ["unknown field", "`colour`"]),
    ("unknown field in a vessel", "eta0 = [2.5, 3.5, 3.0, 0.2, 0.0, 0.25]",
     "eta0 = [2.5, 3.5, 3.0, 0.2, 0.0, 0.25]\nspeed = 3.0", ["vessels[1]", "`speed`"]),
    ("wrong type", "t_end = 20.0", 't_end = "long"', ["t_end", "float"]),
    ("pitch at 90 deg", "eta0 = [2.5, 3.5, 3.0, 0.2, 0.0, 0.25]", "eta0 = [2.5, 3.5, 3.0, 0.2, 1.5707963, 0.25]",
     ["vessels[1].eta0", "singular"]),
    ("non-positive mass", "mass = 25.0", "mass = -25.0", ["vessel.mass"]),
    ("non-dissipative damping", "damping = [-10.0, -8.0, -12.0, -0.35, -0.2, -0.25]",
     "damping = [-10.0, 8.0, -12.0, -0.35, -0.2, -0.25]", ["vessel.damping"]),
    ("negative noise sigma", "sigma_nu = 0.2", "sigma_nu = -0.2", ["cases.noise.noise.sigma_nu"]),
    ("unknown case", "[cases.noise.noise]", "[cases.storm.noise]", ["cases.storm"]),
    ("bad TOML", "[graph]", "[graph", ["not valid TOML", "line 28"]),
]


@pytest.mark.parametrize("old,new,needles", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_invalid_scenario_names_source_and_field(paper_text, old, new, needles):
    msg = _error(_mod(paper_text, old, new))
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"


def test_inconsistent_cycle_is_refused_under_slots(paper_text):
    text = _mod(paper_text, 'reference = "shared"', 'reference = "slots"')
    text = _mod(text, "edges = [[1, 2], [2, 3], [3, 4]]\nweights = [1.0, 1.0, 1.0]",
                "edges = [[1, 2], [2, 3], [3, 4], [4, 1]]\nweights = [1.0, 1.0, 1.0, 1.0]")
    closing = "\n[[formation.delta]]\ni = 4\nj = 1\nd = [{x}, 0.0, 0.0]\n"
    parse_scenario(text + closing.format(x="10.0"), source=SRC)  # the square closes: fine
    msg = _error(text + closing.format(x="5.0"))
    assert "formation.delta" in msg and "cycle" in msg


def test_missing_file_names_the_path(tmp_path):
    with pytest.raises(ScenarioError, match=re.escape(str(tmp_path / "nope.toml"))):
        load_scenario(tmp_path / "nope.toml")


def test_configure_rejects_unknown_options(paper_scenario):
    with pytest.raises(ScenarioError, match="--controller"):
        configure(paper_scenario, controller="pid")
    with pytest.raises(ScenarioError, match="--case"):
        configure(paper_scenario, case="storm")
    with pytest.raises(ScenarioError, match="--t-end"):
        configure(paper_scenario, t_end=0.0)


def test_missing_gain_names_the_controller(paper_text):
    msg = _error(_mod(paper_text, "K2 = [10.0, 10.0, 10.0, 5.0, 5.0, 5.0]\n", ""))
    assert "`K2`" in msg
    assert "controller.lc" in msg, msg


def test_error_shows_plain_numbers(paper_text):
    msg = _error(_mod(paper_text, "K1 = [25.0, 25.0, 25.0, 5.0, 5.0, 5.0]", "K1 = [25.0, -25.0, 25.0, 5.0, 5.0, 5.0]"))
    assert "np.float64" not in msg, msg
    assert "-25.0" in msg


def test_reading_a_scenario_loads_no_compiler():
    """A scenario is read and configured (gains, initial states, the reference) without numba: the
    launcher and a sweep's parent process read scenarios and never run compiled code (`import numba`
    costs them ~0.6 s and ~50 MiB). A fresh interpreter, so that no other test's import counts."""
    import subprocess
    import sys
    from pathlib import Path

    paper = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
    code = (
        "import sys\n"
        "from fleet.run.scenario import configure, load_scenario\n"
        f"run = configure(load_scenario({str(paper)!r}), controller='lsmc', t_end=1.0)\n"
        "assert run.gains.shape[0] == 4 and run.state0.shape[0] == 4, (run.gains.shape, run.state0.shape)\n"
        "print(sorted(m for m in ('numba', 'llvmlite') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
