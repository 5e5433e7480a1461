"""The single-process engine (fleet.run.engine), its metrics (fleet.run.metrics) and `fleet sim` (fleet.apps.cli):
the paper's nominal case, determinism, fast path = stepwise path, metric definitions, the CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.neighbours import StalePolicy
from fleet.run.engine import simulate
from fleet.foundation.formation import shared_equilibrium
from fleet.run.metrics import CONVERGENCE_THRESHOLD, METRIC_KEYS, compute_metrics, error_series, metrics_of
from fleet.run.scenario import configure

REPO = Path(__file__).resolve().parents[1]
FLEET = Path(sys.executable).with_name("fleet")
CONTROLLERS = ("blc", "lc", "lsmc")
FIELDS = ("eta", "nu", "tau", "e", "z", "v_hat", "vartheta", "theta", "eta_d")


def _series(res, sc):
    return error_series(eta=res.eta, eta_d=res.eta_d, nu=res.nu, v_hat=res.v_hat, delta=sc.delta,
                        adjacency=sc.adjacency, b=sc.b, edges=sc.edges)


def _analytic_shared_shape_error(sc) -> float:
    """Shape error at e = 0 with one shared eta^d, from scratch: (L + B) x = sum_j a_ij Delta_ij."""
    a = sc.adjacency
    n = a.shape[0]
    lap = np.diag(a.sum(axis=1)) - a
    rhs = np.zeros((n, 6))
    for i in range(n):
        for j in range(n):
            rhs[i] += a[i, j] * sc.delta[i, j]
    x = np.linalg.solve(lap + np.diag(sc.b), rhs)
    sq = [np.sum((x[i] - x[j] - sc.delta[i, j]) ** 2) for i in range(n) for j in range(i + 1, n) if a[i, j] > 0]
    return math.sqrt(np.mean(sq))


# --- the paper's nominal case ----------------------------------------------------------------------


@pytest.mark.parametrize("reference", ["shared", "slots"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_nominal_paper_case_converges_before_10s(paper_run, paper_scenario, controller, reference):
    run, res = paper_run(controller, "nominal", reference)
    assert not res.diverged and res.steps == 20000
    s = _series(res, paper_scenario)
    above = np.nonzero(~(s["e_norm"] < CONVERGENCE_THRESHOLD))[0]
    assert above.size and above[-1] < res.steps - 1
    t_conv = res.t[above[-1] + 1]
    assert t_conv < 10.0
    assert metrics_of(res, run)["convergence_time"] == pytest.approx(t_conv, abs=0)
    assert np.all(s["e_norm"][res.t >= 10.0] < CONVERGENCE_THRESHOLD)


def test_shared_equilibrium_matches_independent_solve(paper_scenario):
    sc = paper_scenario
    x = shared_equilibrium(delta=sc.delta, adjacency=sc.adjacency, b=sc.b)
    a = sc.adjacency
    # e_i = sum_j a_ij (x_i - x_j - Delta_ij) + b_i x_i = 0 for every vessel
    e = np.array([sum(a[i, j] * (x[i] - x[j] - sc.delta[i, j]) for j in range(4)) + sc.b[i] * x[i] for i in range(4)])
    np.testing.assert_allclose(e, 0.0, atol=1e-12)
    # DESIGN.md: the paper's square shrinks to a trapezoid with edges ~6.8, 5.7, 6.8 m
    edges = [np.linalg.norm(x[i, :3] - x[j, :3]) for i, j in sc.edges]
    np.testing.assert_allclose(edges, [6.8, 5.7, 6.8], atol=0.05)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_shared_reference_settles_on_analytic_shape_error(paper_run, paper_scenario, controller):
    run, res = paper_run(controller, "nominal", "shared")
    expected = _analytic_shared_shape_error(paper_scenario)
    assert expected > 1.0  # the shared equilibrium is far from the Delta shape
    last = _series(res, paper_scenario)["shape"][res.t >= 17.0]
    assert np.all(np.abs(last - expected) <= 0.01 * expected)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_slots_reference_reaches_the_delta_shape(paper_run, paper_scenario, controller):
    run, res = paper_run(controller, "nominal", "slots")
    shape = _series(res, paper_scenario)["shape"]
    assert shape[0] > 1.0
    assert np.all(shape[res.t >= 19.0] < 0.05)
    # the slot offsets reproduce Delta on every edge and are centred
    h = run.offsets
    for i, j in paper_scenario.edges:
        np.testing.assert_allclose(h[i] - h[j], paper_scenario.delta[i, j], atol=1e-9)
    np.testing.assert_allclose(h.sum(axis=0), 0.0, atol=1e-9)


# --- determinism and the two engine paths ----------------------------------------------------------


def test_same_seed_same_result_bit_for_bit(paper_scenario):
    run = configure(paper_scenario, controller="blc", case="noise", t_end=1.0)
    a, b = simulate(run), simulate(run)
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


def test_different_seeds_differ_in_the_noise_case_only(paper_scenario):
    a = simulate(configure(paper_scenario, controller="blc", case="noise", t_end=0.5, seed=1))
    b = simulate(configure(paper_scenario, controller="blc", case="noise", t_end=0.5, seed=2))
    assert np.array_equal(a.eta[0], b.eta[0])  # same initial state
    assert not np.array_equal(a.tau, b.tau)
    assert not np.array_equal(a.eta, b.eta)
    # without noise the seed has nothing to act on
    c = simulate(configure(paper_scenario, controller="blc", case="nominal", t_end=0.5, seed=1))
    d = simulate(configure(paper_scenario, controller="blc", case="nominal", t_end=0.5, seed=2))
    assert np.array_equal(c.eta, d.eta) and np.array_equal(c.tau, d.tau)


@pytest.mark.parametrize("case", ["nominal", "noise"])
def test_compiled_path_equals_stepwise_path(paper_scenario, case):
    """simulate(run) runs the compiled loop; a StalePolicy forces the per-step Python loop (ideal links)."""
    run = configure(paper_scenario, controller="blc", case=case, t_end=2.0)
    fast = simulate(run)
    slow = simulate(run, stale=StalePolicy())
    assert fast.steps == slow.steps == 2000
    for f in FIELDS:
        assert np.array_equal(getattr(fast, f), getattr(slow, f)), f
    assert not np.array_equal(fast.tau[0], fast.tau[-1])  # something happened


def _blown_up(eta, eta_d, nu, tau) -> np.ndarray:
    """Per sample: a NaN/inf, or some vessel with |eta_i - eta_i^d| or |nu_i| above 1e4 (2-norms)."""
    bad = ~np.isfinite(eta).all(axis=(-1, -2)) | ~np.isfinite(nu).all(axis=(-1, -2)) | ~np.isfinite(tau).all(axis=(-1, -2))
    with np.errstate(invalid="ignore", over="ignore"):
        big = (np.linalg.norm(eta - eta_d, axis=-1) > 1e4).any(axis=-1) | (np.linalg.norm(nu, axis=-1) > 1e4).any(axis=-1)
    return bad | big


def test_divergence_is_detected_and_stops_the_run(paper_scenario):
    """Control at 10 Hz is far too slow for the paper's gains: the run blows up, stops at the first
    sample past the limit, and says so (and the metrics report it)."""
    run = configure(paper_scenario, controller="lc", control_hz=10.0)
    res = simulate(run)
    assert res.diverged and res.steps < 200 and "diverged" in res.reason
    flags = _blown_up(res.eta, res.eta_d, res.nu, res.tau)
    assert flags[-1] and not flags[:-1].any()
    m = metrics_of(res, run)
    assert m["diverged"] is True and m["convergence_time"] is None


# --- metrics on a synthetic input ------------------------------------------------------------------


def _synthetic(a_k, *, diverged=False, wall=2.0):
    """2 vessels, a_12 = 1, b = (1, 1), Delta_12 = (1, 0, ...), shared eta^d = 0, h = 1 s, K = 10.

    The e = 0 pose is x = (1/3, -1/3); vessel 1 sits a_k further along x, so e_1 = 2 a_k,
    e_2 = -a_k (|e| = sqrt(5) |a_k|) and the shape error is |a_k - 1/3|."""
    k = len(a_k)
    eta = np.zeros((k, 2, 6))
    eta[:, 0, 0] = 1 / 3 + np.asarray(a_k)
    eta[:, 1, 0] = -1 / 3
    nu = np.zeros((k, 2, 6))
    v_hat = np.zeros((k, 2, 6))
    v_hat[:, 0, 0] = 3.0
    v_hat[:, 1, 1] = 4.0  # |v_hat - v| = 5
    tau = np.zeros((k, 2, 6))
    tau[:, 0, 0] = np.arange(k)  # |tau_1| = k
    tau[:, 1, 1] = 2.0 * (-1.0) ** np.arange(k)  # |tau_2| = 2, jumps of 4
    adj = np.array([[0.0, 1.0], [1.0, 0.0]])
    delta = np.zeros((2, 2, 6))
    delta[0, 1, 0], delta[1, 0, 0] = 1.0, -1.0
    return compute_metrics(t=np.arange(k) * 1.0, eta=eta, eta_d=np.zeros((k, 2, 6)), nu=nu, v_hat=v_hat, tau=tau,
                           delta=delta, adjacency=adj, b=np.array([1.0, 1.0]), edges=[(0, 1)], h=1.0,
                           diverged=diverged, wall_s=wall)


def test_metrics_definitions_on_hand_computed_example():
    a_k = [1.0, 0.5, 0.1, 0.05, 0.001, 0.0, 0.01, 0.002, 0.0, 0.0]
    m = _synthetic(a_k)
    assert tuple(m) == METRIC_KEYS
    assert set(m) == {"rms_consensus_error", "rms_shape_error", "rms_observation_error", "peak_tau", "control_energy",
                      "total_variation", "convergence_time", "diverged", "sim_s", "wall_s", "rtf"}
    # the RMS window is the last 5 s: samples t = 5..9
    win = a_k[5:]
    assert m["rms_consensus_error"] == pytest.approx(math.sqrt(sum(5 * a * a for a in win) / 5), rel=1e-12)
    assert m["rms_shape_error"] == pytest.approx(math.sqrt(sum((a - 1 / 3) ** 2 for a in win) / 5), rel=1e-12)
    assert m["rms_observation_error"] == pytest.approx(5.0, rel=1e-15)
    assert m["peak_tau"] == pytest.approx(9.0)
    assert m["control_energy"] == pytest.approx(sum(k * k for k in range(10)) + 10 * 4.0)  # sum |tau|^2 dt, dt = 1
    assert m["total_variation"] == pytest.approx(9 * 1.0 + 9 * 4.0)
    # |e| = sqrt(5) a_k: above 0.02 at k = 0..3 and 6 (sqrt(5) 0.01 = 0.022), below from k = 7 on
    assert m["convergence_time"] == 7.0
    assert m["diverged"] is False
    assert m["sim_s"] == 10.0 and m["wall_s"] == 2.0 and m["rtf"] == 5.0
    json.dumps(m)  # plain JSON types


def test_metrics_convergence_edge_cases():
    assert _synthetic([0.0] * 10)["convergence_time"] == 0.0
    assert _synthetic([0.0] * 9 + [1.0])["convergence_time"] is None  # still above at the end
    d = _synthetic([0.0] * 10, diverged=True)
    assert d["diverged"] is True and d["convergence_time"] is None


# --- the CLI ---------------------------------------------------------------------------------------


def _fleet(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([str(FLEET), *args], cwd=cwd, capture_output=True, text=True, timeout=120)


def test_cli_sim_json_last_line(paper_scenario):
    out = _fleet("sim", "scenarios/paper.toml", "--t-end", "0.5", "--json")
    assert out.returncode == 0, out.stderr
    last = out.stdout.strip().splitlines()[-1]
    m = json.loads(last)
    assert isinstance(m, dict)
    assert set(m) == {"rms_consensus_error", "rms_shape_error", "rms_observation_error", "peak_tau", "control_energy",
                      "total_variation", "convergence_time", "diverged", "sim_s", "wall_s", "rtf"}
    assert m["sim_s"] == 0.5 and m["diverged"] is False
    # the same numbers as the in-process engine (wall-clock ones aside)
    run = configure(paper_scenario, t_end=0.5)
    ref = metrics_of(simulate(run), run)
    for k in ("rms_consensus_error", "rms_shape_error", "rms_observation_error", "peak_tau", "control_energy",
              "total_variation", "convergence_time"):
        assert m[k] == ref[k], k


def test_cli_sim_trace(tmp_path, paper_scenario):
    trace = tmp_path / "f.npz"
    out = _fleet("sim", "scenarios/paper.toml", "--t-end", "0.5", "--trace", str(trace))
    assert out.returncode == 0, out.stderr
    with np.load(trace) as z:
        assert set(z.files) == {"t", "eta", "nu", "tau"}
        assert z["t"].shape == (500,)
        for k in ("eta", "nu", "tau"):
            assert z[k].shape == (500, 4, 6), k
        np.testing.assert_allclose(z["t"], np.arange(500) * 1e-3, rtol=0, atol=1e-15)
        res = simulate(configure(paper_scenario, t_end=0.5))
        assert np.array_equal(z["eta"], res.eta) and np.array_equal(z["tau"], res.tau) and np.array_equal(z["nu"], res.nu)


def test_cli_bad_scenario_names_the_field(tmp_path, paper_text):
    bad = tmp_path / "bad.toml"
    text = paper_text.replace("P = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]", "P = [0.1, 0.1, 0.0, 0.1, 0.1, 0.1]")
    assert text != paper_text
    bad.write_text(text)
    out = _fleet("sim", str(bad), "--t-end", "0.5", "--json")
    assert out.returncode != 0
    assert "estimator.P" in out.stderr and str(bad) in out.stderr
    assert out.stdout.strip() == ""


def test_running_the_engine_loads_no_blas_and_blas_still_compiles():
    """The engine (every compiled piece of a run, links included) loads without scipy's BLAS, which
    numba's import-time probe would import (`fleet._numba_cache.njit`); compiled code that does use
    BLAS (`@`) still compiles in the same process afterwards. A fresh
    interpreter, so that no other test's import counts."""
    import subprocess
    import sys
    from pathlib import Path

    paper = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
    code = (
        "import sys\n"
        "import numpy as np\n"
        "from fleet.run.engine import simulate\n"
        "from fleet.run.linkbus import LinkBus\n"
        "from fleet.run.scenario import configure, load_scenario\n"
        "from netem.spec import parse_netem_spec\n"
        f"run = configure(load_scenario({str(paper)!r}), controller='blc', t_end=0.05)\n"
        "bus = LinkBus(spec=parse_netem_spec('delay 5ms loss 10%'), n=run.n, adjacency=run.scenario.adjacency,\n"
        "              seed=run.seed)\n"
        "assert not simulate(run, links=bus).diverged\n"
        "print('scipy.linalg' in sys.modules)\n"
        "from fleet._numba_cache import njit\n"
        "matvec = njit(lambda a, b: a @ b)\n"
        "print(matvec(2.0 * np.eye(3), np.arange(3.0)).tolist(), 'scipy.linalg' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["False", "[0.0, 2.0, 4.0] True"], out.stdout
