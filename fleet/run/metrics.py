"""Run metrics, all from the TRUE states (the interface of `fleet sim --json`).

RMS values are over the last 5 s of simulated time:
- rms_consensus_error: 2-norm of the stacked e (6N) of eq. (24);
- rms_shape_error: sqrt(mean over undirected edges of |eta_i - eta_j - Delta_ij|^2);
- rms_observation_error: 2-norm of the stacked v_hat - v;
peak_tau = max over time and vessels of |tau_i|_2; control_energy = sum over samples and vessels of
|tau_i|^2 dt; total_variation = sum over samples and vessels of |tau_i[k+1] - tau_i[k]|_1;
convergence_time = earliest t after which |e| stays below 0.02 (None if never); diverged: NaN/inf or
|eta - eta^d| or |v| above 1e4 (the run stops there).
"""

from __future__ import annotations

import numpy as np

from fleet.foundation.formation import consensus_error_true, shape_error

METRIC_KEYS = (
    "rms_consensus_error", "rms_shape_error", "rms_observation_error", "peak_tau", "control_energy",
    "total_variation", "convergence_time", "diverged", "sim_s", "wall_s", "rtf",
)
CONVERGENCE_THRESHOLD = 0.02
RMS_WINDOW_S = 5.0


def error_series(*, eta, eta_d, nu, v_hat, delta, adjacency, b, edges) -> dict[str, np.ndarray]:
    """Per-sample |e| (true), shape error and |v_hat - v| (K,)."""
    k = eta.shape[0]
    e = consensus_error_true(eta=eta, eta_d=eta_d, delta=delta, adjacency=adjacency, b=b)
    return {
        "e_norm": np.linalg.norm(e.reshape(k, -1), axis=1),
        "shape": shape_error(eta=eta, delta=delta, edges=edges),
        "obs_norm": np.linalg.norm((v_hat - nu).reshape(k, -1), axis=1),
    }


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def compute_metrics(
    *, t: np.ndarray, eta, eta_d, nu, v_hat, tau, delta, adjacency, b, edges, h: float, diverged: bool,
    wall_s: float,
) -> dict:
    """The metrics object (keys METRIC_KEYS). t (K,), arrays (K, N, 6), h the control period (s)."""
    s = error_series(eta=eta, eta_d=eta_d, nu=nu, v_hat=v_hat, delta=delta, adjacency=adjacency, b=b, edges=edges)
    k = t.shape[0]
    sim_s = float((round(t[-1] / h) + 1) * h) if k else 0.0  # a recording may start after t = 0 (ring buffer)
    win = t >= (sim_s - RMS_WINDOW_S) - 1e-12
    tn = np.linalg.norm(tau, axis=2) if k else np.zeros((0, 0))
    above = np.nonzero(~(s["e_norm"] < CONVERGENCE_THRESHOLD))[0]
    if diverged or k == 0:
        conv = None
    elif above.size == 0:
        conv = 0.0
    elif above[-1] == k - 1:
        conv = None
    else:
        conv = float(t[above[-1] + 1])
    out = {
        "rms_consensus_error": _finite_or_none(_rms(s["e_norm"][win])),
        "rms_shape_error": _finite_or_none(_rms(s["shape"][win])),
        "rms_observation_error": _finite_or_none(_rms(s["obs_norm"][win])),
        "peak_tau": _finite_or_none(tn.max()) if k else None,
        "control_energy": _finite_or_none(np.sum(tn * tn) * h),
        "total_variation": _finite_or_none(np.sum(np.abs(np.diff(tau, axis=0)))) if k > 1 else 0.0,
        "convergence_time": conv,
        "diverged": bool(diverged),
        "sim_s": float(sim_s),
        "wall_s": float(wall_s),
        "rtf": float(sim_s / wall_s) if wall_s > 0 else None,
    }
    return out


def metrics_of(result, run) -> dict:
    """Metrics of an engine `SimResult` for its `RunSpec`."""
    sc = run.scenario
    return compute_metrics(
        t=result.t, eta=result.eta, eta_d=result.eta_d, nu=result.nu, v_hat=result.v_hat, tau=result.tau,
        delta=sc.delta, adjacency=sc.adjacency, b=sc.b, edges=sc.edges, h=run.h, diverged=result.diverged,
        wall_s=result.wall_s,
    )


def write_trace(path, *, t, eta, nu, tau) -> None:
    """The trace file of `--trace`: npz with t (K), eta, nu, tau (K x N x 6) at the control instants."""
    np.savez_compressed(path, t=t, eta=eta, nu=nu, tau=tau)
