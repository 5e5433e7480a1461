"""Process-level tests of the realtime emulator (`fleet run --mode realtime`) on the paper's nominal case.

Target (issue 3): at 100 Hz control the fleet converges, |e| < 0.05 after 15 s, where e is the true
consensus error of eq. (24) computed from the trace (fleet.formation.consensus_error_true with eta_d
from the run's reference). The agents report period jitter (p99) and state-to-tau latency (p50).

Two causes keep the paper's scenario (stale policy "hold") from meeting the target; both are
measured here and marked xfail(strict=True) until they are fixed in the nodes:

A. start-up: each agent declares its liveliness token (agents/node.py AgentNode.start) before its
   first control step, and the plant starts its wall clock as soon as every token is there
   (plant/node.py PlantNode.wait_start). The first call of the numba-cached step functions
   (reference_all, controller_step) costs 0.3-1.1 s (numba loads its registries and imports
   numba.np.arraymath -> scipy.linalg for the BLAS check), so every vessel runs with ZERO thrust for
   the first 0.3-2 s while the reference already moves at 5 m/s: convergence comes seconds late.
B. steady state: in realtime an agent's tick for step k comes before its neighbours' poses for step k
   (they travel plant -> agent j -> netem -> agent i), so with the "hold" policy agent i uses
   eta_j(t - h). Its controller drives the PERCEIVED error to zero, so the true error settles at
   e_i = -deg_i * h * d(eta^d)/dt: |e| = h |v_ref| sqrt(sum deg_i^2) = 0.01 * sqrt(5^2 + 2^2) * sqrt(10)
   = 0.170 for the paper's path graph, 3.4x the target, whatever the CPU load (measured: 0.175; the
   per-vessel y/z errors are -0.05/-0.02 for the end vessels and -0.10/-0.04 for the middle ones,
   i.e. exactly deg_i * h * (5, 2)). The engine shows the same offset with `--netem "delay 10ms"`,
   and the stale policy "predict" (extrapolate eta_j with its velocity) removes it in both.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from helpers_proc import PAPER, load_trace, run_to_end

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

T_END = 20.0
RATE = 100
ARGS = ["--mode", "realtime", "--control-rate", str(RATE), "--t-end", str(T_END), "--reference", "shared", "--json"]


def true_error_norm(scenario_path: Path, trace: dict) -> tuple[np.ndarray, np.ndarray]:
    """(t, |e|(t)) of the true stacked consensus error from a trace."""
    from fleet.formation import consensus_error_true
    from fleet.scenario import configure, load_scenario

    sc = load_scenario(scenario_path)
    run = configure(sc, control_hz=RATE, reference="shared", t_end=T_END)
    t, eta = trace["t"], trace["eta"]
    eta_d = np.stack([run.reference_at(float(tt))[:, 0] for tt in t])
    e = consensus_error_true(eta=eta, eta_d=eta_d, delta=sc.delta, adjacency=sc.adjacency, b=sc.b)
    return t, np.linalg.norm(e.reshape(len(t), -1), axis=1)


def _realtime(scenario: Path, tmp: Path, tag: str) -> dict:
    rc, fr = run_to_end([str(scenario), *ARGS, "--trace", str(tmp / "rt.npz")], tmp, timeout=120, tag=tag)
    assert rc == 0, fr.diagnostics()
    tr = load_trace(tmp / "rt.npz")
    t, en = true_error_norm(scenario, tr)
    rep = fr.json()
    first = [int(np.argmax(np.abs(tr["tau"][:, i]).sum(axis=1) > 0)) for i in range(tr["tau"].shape[1])]
    out = {"report": rep, "trace": tr, "t": t, "e": en, "first_thrust_step": first}
    fig = {k: rep.get(k) for k in ("period_jitter_p99_ms", "state_to_tau_p50_ms", "missed_deadlines",
                                   "missed_ratio", "rms_consensus_error", "peak_tau", "wall_s")}
    at = {s: float(en[t >= s].max()) if np.any(t >= s) else None for s in (5.0, 10.0, 15.0, 18.0)}
    print(f"\n[{tag}] {len(t)} samples (diverged: {rep['diverged']}); max |e| after t: {at}; "
          f"first nonzero tau at steps {first}; {fig}")
    return out


@pytest.fixture(scope="module")
def paper_rt(tmp_path_factory):
    return _realtime(PAPER, tmp_path_factory.mktemp("rt-paper"), "rt-paper")


STARVED = 0.05


def skip_if_starved(rep: dict) -> None:
    """Realtime needs the CPU: on this shared 2-core machine other jobs can starve the nodes (seen:
    load average 7-13, 86-92 % missed states, state->tau p50 0.6-1.4 s, then divergence). A run
    with more than 5 % missed states measured the machine, not the emulator."""
    ratio = rep.get("missed_ratio")
    if ratio is not None and ratio > STARVED:
        pytest.skip(f"realtime run starved of CPU: {100 * ratio:.0f} % missed states, state->tau p50 "
                    f"{rep.get('state_to_tau_p50_ms')} ms, load average {os.getloadavg()[0]:.1f}")


def test_realtime_runs_and_reports_timing(paper_rt):
    rep = paper_rt["report"]
    assert rep["mode"] == "realtime"
    assert rep["dead_agents"] == []
    for k in ("period_jitter_p99_ms", "state_to_tau_p50_ms"):
        assert isinstance(rep.get(k), float) and rep[k] >= 0.0, (k, rep.get(k))
    assert isinstance(rep.get("missed_deadlines"), int)
    skip_if_starved(rep)
    assert not rep["diverged"], rep
    assert paper_rt["trace"]["t"].shape[0] == int(T_END * RATE)
    # the links carried poses at about the control rate
    for name, st in rep["links"].items():
        assert st["sent"] >= 0.8 * T_END * RATE, (name, st)


@pytest.mark.xfail(strict=True, reason="B: hold policy + neighbour poses one period stale in realtime -> "
                   "|e| settles at h|v_ref|sqrt(sum deg^2) = 0.17 (and A: zero thrust for the first 0.3-2 s)")
def test_realtime_converges_nominal_100hz(paper_rt):
    t, en = paper_rt["t"], paper_rt["e"]
    assert float(en[t >= 15.0].max()) < 0.05


@pytest.mark.xfail(strict=True, reason="A: agents declare liveliness before their first (0.3-1 s) control step, "
                   "the plant starts the clock on liveliness: zero thrust at the start")
def test_realtime_thrust_from_the_start(paper_rt):
    """Every vessel gets a control input within 50 ms (5 samples) of the plant's start."""
    assert max(paper_rt["first_thrust_step"]) <= 5, paper_rt["first_thrust_step"]


def test_realtime_predict_policy_steady_state(tmp_path):
    """The same realtime run with stale policy "predict": the one-period staleness is compensated and
    the steady state meets the target (|e| < 0.05 over the last 2 s); isolates cause B."""
    text = PAPER.read_text().replace("[rates]", '[stale]\npolicy = "predict"\n\n[rates]', 1)
    scen = tmp_path / "paper_predict.toml"
    scen.write_text(text)
    out = _realtime(scen, tmp_path, "rt-predict")
    skip_if_starved(out["report"])
    assert not out["report"]["diverged"]
    t, en = out["t"], out["e"]
    assert float(en[t >= T_END - 2.0].max()) < 0.05
