"""The single-process engine: every vessel's controller and the plant in one loop.

Per control sample k (t_k = k h): sensors read the true state (+ noise), each agent receives its
neighbours' poses (ideal links, or a netem link model in sim time), runs `controller_step`, and the
plant integrates RK4 with tau held over [t_k, t_k+1). The agents' and the plant's code is the same
compiled code the emulator's nodes run, so the two agree bit for bit.

Two paths with identical arithmetic:
- ideal links and no stale-neighbour policy: the whole loop is compiled (`_run_ideal`), in chunks;
- a link model or a stale policy: a Python loop per sample around the same compiled steps.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from agents.controllers import controller_step
from agents.neighbours import NeighbourTable, StalePolicy
from fleet.reference import pack, reference_eval
from fleet.scenario import RunSpec
from plant.integrate import rk4_hold, saturate
from plant.noise import SensorNoise, draw_fleet

#: |eta - eta^d| or |nu| above this counts as divergence (m, rad, m/s)
DIVERGENCE_LIMIT = 1e4
CHUNK = 1000


@dataclass
class SimResult:
    """Recorded signals at the control instants (k = 0..steps-1); K = number of samples recorded."""

    t: np.ndarray
    """(K,) s"""
    eta: np.ndarray
    """(K, N, 6) true pose"""
    nu: np.ndarray
    """(K, N, 6) true velocity"""
    tau: np.ndarray
    """(K, N, 6) commanded input (N, N m)"""
    e: np.ndarray
    """(K, N, 6) consensus error as each agent computed it (from measurements)"""
    z: np.ndarray
    """(K, N, 6) auxiliary variable"""
    v_hat: np.ndarray
    """(K, N, 6) observer state"""
    vartheta: np.ndarray
    """(K, N, 6) shunting state"""
    theta: np.ndarray | None
    """(K, N, 24) parameter estimates (if recorded)"""
    eta_d: np.ndarray
    """(K, N, 6) each vessel's reference eta_i^d"""
    diverged: bool
    wall_s: float
    reason: str = ""
    links: dict | None = None
    """per directed link "i->j" statistics, when a link model was used"""

    @property
    def steps(self) -> int:
        return int(self.t.shape[0])


def _alloc(k: int, n: int, record_theta: bool) -> dict[str, np.ndarray]:
    out = {name: np.empty((k, n, 6)) for name in ("eta", "nu", "tau", "e", "z", "v_hat", "vartheta", "eta_d")}
    out["theta"] = np.empty((k, n, 24)) if record_theta else np.empty((0, n, 24))
    return out


@njit(cache=True)
def measure(x: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """What the sensors read: x (N x 12) + noise (N x 12)."""
    return x + noise


@njit(cache=True)
def reference_all(traj: np.ndarray, offsets: np.ndarray, t: float) -> np.ndarray:
    """(N x 3 x 6) per-vessel reference: the shared trajectory shifted by each vessel's offset h_i."""
    n = offsets.shape[0]
    r = reference_eval(traj, t)
    out = np.empty((n, 3, 6))
    for i in range(n):
        out[i] = r
        out[i, 0] = r[0] + offsets[i]
    return out


@njit(cache=True)
def check_divergence(x: np.ndarray, tau: np.ndarray, ref: np.ndarray, limit: float) -> bool:
    """A NaN/inf anywhere, or |eta_i - eta_i^d| or |nu_i| above limit."""
    for i in range(x.shape[0]):
        de = 0.0
        dv = 0.0
        for k in range(6):
            if not (np.isfinite(x[i, k]) and np.isfinite(x[i, 6 + k]) and np.isfinite(tau[i, k])):
                return True
            de += (x[i, k] - ref[i, 0, k]) ** 2
            dv += x[i, 6 + k] ** 2
        if de > limit * limit or dv > limit * limit:
            return True
    return False


@njit(cache=True)
def _run_ideal(
    k0, k1, h, substeps, x, state, gains, noise, traj, offsets, weights, delta, b,
    m_diag, d_diag, restoring, tau_max, dist, current, rec_eta, rec_nu, rec_tau, rec_e, rec_z, rec_vhat,
    rec_vartheta, rec_theta, rec_etad, record_theta,
):
    n = x.shape[0]
    known_eta = np.empty((n, n, 6))
    known_nu = np.empty((n, n, 6))
    for k in range(k0, k1):
        t = k * h
        meas = measure(x, noise[k - k0])
        ref = reference_all(traj, offsets, t)
        for i in range(n):
            for j in range(n):
                known_eta[i, j] = meas[j, :6]
                known_nu[i, j] = meas[j, 6:]
        state, tau, diag = controller_step(
            state, gains, meas[:, :6].copy(), meas[:, 6:].copy(), known_eta, known_nu, weights, delta, b, ref, h
        )
        rec_eta[k] = x[:, :6]
        rec_nu[k] = x[:, 6:]
        rec_tau[k] = tau
        rec_e[k] = diag[:, 0:6]
        rec_z[k] = diag[:, 6:12]
        rec_vhat[k] = state[:, 0:6]
        rec_vartheta[k] = state[:, 30:36]
        rec_etad[k] = ref[:, 0]
        if record_theta:
            rec_theta[k] = state[:, 6:30]
        if check_divergence(x, tau, ref, 1e4):
            return k, x, state
        x = rk4_hold(t, x, saturate(tau, tau_max), h / substeps, substeps, m_diag, d_diag, restoring, dist, current)
    return -1, x, state


def simulate(
    run: RunSpec,
    *,
    links: "object | None" = None,
    stale: StalePolicy | None = None,
    record_theta: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> SimResult:
    """Run `run` to its end (or to divergence) in this process.

    links: a `netem` fleet link model (anything with `send(src, dst, t, payload)` / `deliver(dst, t)`
    semantics, see `fleet.linkbus.LinkBus`) carrying poses in sim time; None = ideal links.
    stale: what agents do with stale neighbours (None = use the latest value, as with ideal links).
    progress(k, steps) is called between chunks.
    """
    n, steps, h = run.n, run.steps, run.h
    sc = run.scenario
    rec = _alloc(steps, n, record_theta)
    x = np.hstack([sc.eta0, sc.nu0]).astype(float)
    state = run.state0.copy()
    noises = [SensorNoise(sigma=run.sigma, seed=run.seed, vessel=i + 1) for i in range(n)]
    traj = pack(sc.trajectory)
    weights = sc.adjacency.copy()
    b = sc.b.astype(float)
    p = run.plant
    t0 = time.perf_counter()
    stop = -1
    link_stats = None
    if links is None and stale is None:
        for k0 in range(0, steps, CHUNK):
            k1 = min(steps, k0 + CHUNK)
            noise = draw_fleet(noises, rows=k1 - k0)
            stop, x, state = _run_ideal(
                k0, k1, h, run.substeps, x, state, run.gains, noise, traj, run.offsets, weights, sc.delta, b,
                p.m_diag, p.d_diag, p.restoring, p.tau_max, run.dist, run.current,
                rec["eta"], rec["nu"], rec["tau"], rec["e"], rec["z"], rec["v_hat"], rec["vartheta"],
                rec["theta"], rec["eta_d"], record_theta,
            )
            if progress is not None:
                progress(k1 if stop < 0 else stop + 1, steps)
            if stop >= 0:
                break
    else:
        stop, link_stats = _run_stepwise(run, x, state, noises, traj, weights, b, rec, record_theta, links, stale, progress)
    wall = time.perf_counter() - t0
    kk = steps if stop < 0 else stop + 1
    return SimResult(
        t=np.arange(kk) * h,
        eta=rec["eta"][:kk], nu=rec["nu"][:kk], tau=rec["tau"][:kk], e=rec["e"][:kk], z=rec["z"][:kk],
        v_hat=rec["v_hat"][:kk], vartheta=rec["vartheta"][:kk],
        theta=rec["theta"][:kk] if record_theta else None, eta_d=rec["eta_d"][:kk],
        diverged=stop >= 0, wall_s=wall, reason="" if stop < 0 else f"diverged at t = {stop * h:.3f} s",
        links=link_stats,
    )


def _run_stepwise(run, x, state, noises, traj, weights, b, rec, record_theta, links, stale, progress):
    """The per-sample Python loop around the compiled steps (link model and/or stale policy)."""
    n, steps, h = run.n, run.steps, run.h
    sc = run.scenario
    p = run.plant
    policy = stale if stale is not None else StalePolicy.latest(n=n)
    tables = [NeighbourTable(n=n, me=i) for i in range(n)]
    nbrs = [np.nonzero(sc.adjacency[i] > 0)[0] for i in range(n)]
    for k in range(steps):
        t = k * h
        noise = draw_fleet(noises)[0]
        meas = measure(x, noise)
        ref = reference_all(traj, run.offsets, t)
        if links is None:
            for i in range(n):
                for j in nbrs[i]:
                    tables[i].update(src=int(j), t_sent=t, eta=meas[j, :6], nu=meas[j, 6:])
        else:
            set_positions = getattr(links, "set_positions", None)
            if set_positions is not None:  # acoustic links: the channel follows the TRUE positions
                set_positions(positions=x[:, :3])
            for j in range(n):
                links.publish(src=j, t=t, step=k, eta=meas[j, :6], nu=meas[j, 6:])
            for i in range(n):
                for d in links.deliver(dst=i, t=t):
                    tables[i].update(src=d.src, t_sent=d.t_sent, eta=d.eta, nu=d.nu)
        known_eta = np.empty((n, n, 6))
        known_nu = np.empty((n, n, 6))
        w = np.empty((n, n))
        for i in range(n):
            known_eta[i], known_nu[i], w[i] = tables[i].view(t=t, base_weights=weights[i], policy=policy.for_agent(i))
        state, tau, diag = controller_step(
            state, run.gains, meas[:, :6].copy(), meas[:, 6:].copy(), known_eta, known_nu, w, sc.delta, b, ref, h
        )
        rec["eta"][k] = x[:, :6]
        rec["nu"][k] = x[:, 6:]
        rec["tau"][k] = tau
        rec["e"][k] = diag[:, 0:6]
        rec["z"][k] = diag[:, 6:12]
        rec["v_hat"][k] = state[:, 0:6]
        rec["vartheta"][k] = state[:, 30:36]
        rec["eta_d"][k] = ref[:, 0]
        if record_theta:
            rec["theta"][k] = state[:, 6:30]
        if check_divergence(x, tau, ref, DIVERGENCE_LIMIT):
            return k, (links.stats() if links is not None else None)
        x = rk4_hold(t, x, saturate(tau, p.tau_max), h / run.substeps, run.substeps, p.m_diag, p.d_diag,
                     p.restoring, run.dist, run.current)
        if progress is not None and (k + 1) % CHUNK == 0:
            progress(k + 1, steps)
    return -1, (links.stats() if links is not None else None)
