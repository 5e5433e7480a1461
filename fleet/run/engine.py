"""The single-process engine: every vessel's controller and the plant in one loop.

Per control sample k (t_k = k h): sensors read the true state (+ noise), each agent receives its
neighbours' poses (ideal links, or a netem link model in sim time), runs `controller_step`, and the
plant integrates RK4 with tau held over [t_k, t_k+1). The agents' and the plant's code is the same
compiled code the emulator's nodes run, so the two agree bit for bit.

Two paths with identical arithmetic:
- compiled (`_run_loop`, in chunks): ideal links, or a `LinkBus` (or `fleet.apps.sweep.ScheduledLinks`)
  of non-acoustic links, with any stale policy. The links' sends run in compiled code too
  (`fleet.run.linkplan`, `netem.kernel`): per link and sample, the newest pose delivered; the loop keeps
  the measurements sent and reads each agent's neighbours from them (neighbour lists: no N x N work);
- per sample in Python (`_run_stepwise`): acoustic links (their loss follows the true positions),
  any other links object, and agent outages (the scenario's node faults, `fleet.run.outages`: an agent
  lost, frozen or restarted as the lockstep plant applies them); it is also the reference the
  compiled path is tested against (`simulate(..., compiled=False)`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agents.controllers import (D_E, D_Z, DIAG_SIZE, S_THETA, S_VARTHETA, S_VHAT, WORK_SIZE, agent_step_into,
                                controller_step)
from agents.neighbours import POLICY_CODE, NeighbourTable, StalePolicy, stale_weight_into
from fleet._numba_cache import NO_REFCOUNT, njit
from fleet.run.closedloop import (DIVERGENCE_LIMIT, InputDelay, check_divergence, measure, reference_all,  # noqa: F401  (re-exported)
                                  reference_all_into)
from fleet.run.linkplan import compile_links
from fleet.run.outages import outages_of
from fleet.foundation.reference import pack
from fleet.run.scenario import RunSpec, node_faults
from plant.integrate import rk4_hold, rk4_hold_into, saturate, saturate_into
from plant.noise import SensorNoise, draw_fleet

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


#: neighbour-list link codes besides a link's index: heard every sample (ideal), never heard
IDEAL_LINK, NO_LINK = -2, -1


@njit(cache=True, inline="always")
def _neighbour_view_into(k, t, h, i, ptr, idx, wts, link, newest, mhist, hist, kind, timeout, ke, kn, w):
    """Agent i's (known_eta, known_nu, weights) over its neighbour list at sample k (t = k h s): the
    pose each link delivered last (NeighbourTable semantics) under agent i's stale policy, written
    into the first deg rows of ke, kn (max degree x 6) and w; returns deg."""
    deg = ptr[i + 1] - ptr[i]
    for c in range(deg):
        q = ptr[i] + c
        lk = link[q]
        s = k if lk == IDEAL_LINK else (-1 if lk == NO_LINK else newest[lk, k])
        w[c] = 0.0
        for a in range(6):
            ke[c, a] = 0.0
            kn[c, a] = 0.0
        if s < 0:  # never heard: left out (a_ij -> 0)
            continue
        row = mhist[s if hist else 0, idx[q]]
        for a in range(6):
            ke[c, a] = row[a]
            kn[c, a] = row[6 + a]
        w[c] = stale_weight_into(kind, timeout, t - s * h, wts[q], row[:6], row[6:], ke[c])
    return deg


@njit(cache=True, **NO_REFCOUNT)
def _run_loop(
    k0, k1, h, substeps, x, state, gains, noise, traj, offsets, b, m_diag, d_diag, restoring, tau_max, dist,
    current, ptr, idx, wts, link, dlt, newest, mhist, kinds, timeouts, rec_eta, rec_nu, rec_tau, rec_e, rec_z,
    rec_vhat, rec_vartheta, rec_theta, rec_etad, record_theta, tau_ring, ke, kn, w, tau, applied, limited, ref, diag,
    work, stages,
):
    """Samples k0..k1-1 of the closed loop, compiled; returns the k of divergence or -1.

    Neighbours as lists (ptr/idx/wts/link/dlt: CSR over a_ij != 0, increasing j, the same order and
    skips as `consensus_error` over full rows); mhist (steps or 1, N, 12) the measurements sent.
    tau_ring (d + 1, N, 6), zeros at the start: the input delay d; the tau computed at sample k acts
    at sample k + d (rec_tau holds the tau acting on the plant). x and state are advanced in place.
    The rest is scratch (`_buffers`): nothing is allocated, and the loop is compiled without
    reference counting (`fleet._numba_cache.NO_REFCOUNT`), so copies are loops of scalars."""
    n = x.shape[0]
    hist = mhist.shape[0] > 1
    ring = tau_ring.shape[0]
    for k in range(k0, k1):
        t = k * h
        meas = mhist[k if hist else 0]
        for i in range(n):
            for c in range(12):
                meas[i, c] = x[i, c] + noise[k - k0, i, c]  # measure(x, noise)
        reference_all_into(traj, offsets, t, ref)
        for i in range(n):
            deg = _neighbour_view_into(k, t, h, i, ptr, idx, wts, link, newest, mhist, hist, kinds[i], timeouts[i],
                                       ke, kn, w)
            agent_step_into(state[i], gains[i], meas[i, :6], meas[i, 6:], ke[:deg], kn[:deg], w[:deg],
                            dlt[ptr[i]:ptr[i + 1]], b[i], ref[i], h, tau[i], diag, work)
            for c in range(6):
                rec_e[k, i, c] = diag[D_E + c]
                rec_z[k, i, c] = diag[D_Z + c]
        act = tau
        if ring > 1:  # input delay: act with the tau of sample k - d (zero before the first)
            slot, due = k % ring, (k + 1) % ring
            for i in range(n):
                for c in range(6):
                    tau_ring[slot, i, c] = tau[i, c]
                    applied[i, c] = tau_ring[due, i, c] if k + 1 >= ring else 0.0
            act = applied
        for i in range(n):
            for c in range(6):
                rec_eta[k, i, c] = x[i, c]
                rec_nu[k, i, c] = x[i, 6 + c]
                rec_tau[k, i, c] = act[i, c]
                rec_vhat[k, i, c] = state[i, S_VHAT + c]
                rec_vartheta[k, i, c] = state[i, S_VARTHETA + c]
                rec_etad[k, i, c] = ref[i, 0, c]
            if record_theta:
                for c in range(24):
                    rec_theta[k, i, c] = state[i, S_THETA + c]
        if check_divergence(x, act, ref, DIVERGENCE_LIMIT):
            return k
        saturate_into(act, tau_max, limited)
        rk4_hold_into(t, x, limited, h / substeps, substeps, m_diag, d_diag, restoring, dist, current, stages)
    return -1


def _buffers(*, n: int, maxdeg: int) -> tuple:
    """`_run_loop`'s scratch: ke, kn, w (its neighbour view), tau, applied, limited (N x 6), ref
    (N x 3 x 6), diag, work (one agent's), stages (RK4)."""
    return (np.empty((maxdeg, 6)), np.empty((maxdeg, 6)), np.empty(maxdeg), np.empty((n, 6)), np.empty((n, 6)),
            np.empty((n, 6)), np.empty((n, 3, 6)), np.empty(DIAG_SIZE), np.empty(WORK_SIZE), np.empty((5, n, 12)))


def _neighbour_lists(adjacency: np.ndarray, delta: np.ndarray, *, plan, stale: bool):
    """CSR lists of every agent's neighbours (a_ij != 0): ptr, j, a_ij, link code, Delta_ij rows."""
    n = adjacency.shape[0]
    ptr, idx, wts, link, dlt = [0], [], [], [], []
    for i in range(n):
        for j in range(n):
            a = float(adjacency[i, j])
            if a == 0.0:
                continue
            if plan is not None:
                code = plan.index.get((j, i), NO_LINK)
            else:  # ideal links: heard every sample (with a stale policy, as its tables: a_ij > 0 only)
                code = IDEAL_LINK if (not stale or a > 0) else NO_LINK
            idx.append(j)
            wts.append(a)
            link.append(code)
            dlt.append(delta[i, j])
        ptr.append(len(idx))
    return (np.array(ptr, np.int64), np.array(idx, np.int64), np.array(wts, float), np.array(link, np.int64),
            np.array(dlt, float).reshape(len(idx), 6))


def simulate(
    run: RunSpec,
    *,
    links: "object | None" = None,
    stale: StalePolicy | None = None,
    record_theta: bool = True,
    progress: Callable[[int, int], None] | None = None,
    compiled: bool = True,
) -> SimResult:
    """Run `run` to its end (or to divergence) in this process.

    links: a `netem` fleet link model (anything with `send(src, dst, t, payload)` / `deliver(dst, t)`
    semantics, see `fleet.run.linkbus.LinkBus`) carrying poses in sim time; None = ideal links.
    stale: what agents do with stale neighbours (None = use the latest value, as with ideal links).
    progress(k, steps) is called between chunks.
    compiled: False forces the per-sample Python path (the reference the compiled one is tested
    against); True (default) compiles everything but acoustic links, unknown link objects and
    runs with node faults. On the compiled path the bus's own `Link`s carry nothing (its scheduled
    updates are applied): the link statistics are in the result's `links`.

    The scenario's node faults ([[faults]] node = "agent<i>") are agent outages (`fleet.run.outages`),
    modelled as the lockstep plant and netem node apply them: the agent's vessel gets zero thrust, it
    sends no pose and receives none until it is back (its links hold what they carry), and a
    ``restart`` brings it back with a fresh controller state and neighbour table. With ideal links
    such a run carries its poses through an ideal `LinkBus`, as the netem node does.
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
    plan = None
    outages = outages_of(faults=node_faults(sc), n=n, h=h)
    if outages and links is None:  # what the lockstep netem node does with no spec: an ideal bus
        from fleet.run.linkbus import LinkBus
        from netem.spec import parse_netem_spec

        links = LinkBus(spec=parse_netem_spec(""), n=n, adjacency=sc.adjacency, seed=run.seed)
    if links is not None and compiled and not outages:
        plan = compile_links(links, steps=steps, h=h)
    if (links is None or plan is not None) and compiled and not outages:
        ptr, idx, wts, code, dlt = _neighbour_lists(weights, sc.delta, plan=plan, stale=stale is not None)
        policy = stale if stale is not None else StalePolicy.latest(n=n)
        kinds = np.array([POLICY_CODE.get(policy.for_agent(i).kind, 0) for i in range(n)], np.int64)
        timeouts = np.array([float(policy.for_agent(i).timeout) for i in range(n)])
        newest = plan.newest if plan is not None else np.full((0, 1), -1, np.int64)
        mhist = np.empty((steps if plan is not None else 1, n, 12))
        tau_ring = np.zeros((run.input_delay + 1, n, 6))
        bufs = _buffers(n=n, maxdeg=max(1, int(np.max(np.diff(ptr)))))
        k0 = 0
        planned = 0  # the links' sends are done up to here, from one scheduled update to the next
        while k0 < steps:
            k1 = min(steps, k0 + CHUNK)
            if plan is not None:  # (a chunk ends where a scheduled update applies: as the loop reaches it)
                k1 = min(k1, max(k0 + 1, plan.next_update(k0 + 1)))
            while plan is not None and planned < k1:
                upto = min(steps, max(planned + 1, plan.next_update(planned + 1)))
                plan.advance(k0=planned, k1=upto)
                planned = upto
            noise = draw_fleet(noises, rows=k1 - k0)
            stop = _run_loop(
                k0, k1, h, run.substeps, x, state, run.gains, noise, traj, run.offsets, b,
                p.m_diag, p.d_diag, p.restoring, p.tau_max, run.dist, run.current,
                ptr, idx, wts, code, dlt, newest, mhist, kinds, timeouts,
                rec["eta"], rec["nu"], rec["tau"], rec["e"], rec["z"], rec["v_hat"], rec["vartheta"],
                rec["theta"], rec["eta_d"], record_theta, tau_ring, *bufs,
            )
            if progress is not None:
                progress(k1 if stop < 0 else stop + 1, steps)
            if stop >= 0:
                break
            k0 = k1
        if plan is not None:
            link_stats = plan.stats(last=steps - 1 if stop < 0 else stop)
    else:
        stop, link_stats = _run_stepwise(run, x, state, noises, traj, weights, b, rec, record_theta, links, stale,
                                         progress, outages)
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


def _run_stepwise(run, x, state, noises, traj, weights, b, rec, record_theta, links, stale, progress, outages=()):
    """The per-sample Python loop around the compiled steps (link model and/or stale policy, agent
    outages: an out agent neither publishes nor is delivered to, its controller does not run (its
    state is kept; NaN recorded for its e, z, v_hat, vartheta, theta), its vessel gets zero thrust;
    a ``reset`` outage ends with the scenario's initial controller state and an empty table)."""
    n, steps, h = run.n, run.steps, run.h
    sc = run.scenario
    p = run.plant
    policy = stale if stale is not None else StalePolicy.latest(n=n)
    tables = [NeighbourTable(n=n, me=i) for i in range(n)]
    nbrs = [np.nonzero(sc.adjacency[i] > 0)[0] for i in range(n)]
    delayed = InputDelay(n=n, samples=run.input_delay)
    out: list[int] = []
    for k in range(steps):
        t = k * h
        noise = draw_fleet(noises)[0]
        meas = measure(x, noise)
        ref = reference_all(traj, run.offsets, t)
        if outages:
            for o in outages:
                if o.reset and o.k_to == k:  # back as a new process: fresh estimator, empty table
                    state[o.agent] = run.state0[o.agent]
                    tables[o.agent] = NeighbourTable(n=n, me=o.agent)
            out = sorted({o.agent for o in outages if o.covers(k)})
        if links is None:
            for i in range(n):
                for j in nbrs[i]:
                    tables[i].update(src=int(j), t_sent=t, eta=meas[j, :6], nu=meas[j, 6:])
        else:
            set_positions = getattr(links, "set_positions", None)
            if set_positions is not None:  # acoustic links: the channel follows the TRUE positions
                set_positions(positions=x[:, :3])
            for j in range(n):
                if j not in out:
                    links.publish(src=j, t=t, step=k, eta=meas[j, :6], nu=meas[j, 6:])
            for i in range(n):
                if i in out:
                    continue
                for d in links.deliver(dst=i, t=t):
                    tables[i].update(src=d.src, t_sent=d.t_sent, eta=d.eta, nu=d.nu)
        known_eta = np.empty((n, n, 6))
        known_nu = np.empty((n, n, 6))
        w = np.empty((n, n))
        for i in range(n):
            known_eta[i], known_nu[i], w[i] = tables[i].view(t=t, base_weights=weights[i], policy=policy.for_agent(i))
        kept = state[out].copy() if out else None
        state, tau, diag = controller_step(
            state, run.gains, meas[:, :6].copy(), meas[:, 6:].copy(), known_eta, known_nu, w, sc.delta, b, ref, h
        )
        if out:  # no controller runs for an out agent: its state is kept, its vessel gets zero thrust
            state[out] = kept
            tau[out] = 0.0
            diag[out] = np.nan
        tau = delayed.push(k=k, tau=tau)
        rec["eta"][k] = x[:, :6]
        rec["nu"][k] = x[:, 6:]
        rec["tau"][k] = tau
        rec["e"][k] = diag[:, D_E:D_E + 6]
        rec["z"][k] = diag[:, D_Z:D_Z + 6]
        rec["v_hat"][k] = state[:, S_VHAT:S_VHAT + 6]
        rec["vartheta"][k] = state[:, S_VARTHETA:S_VARTHETA + 6]
        rec["eta_d"][k] = ref[:, 0]
        if record_theta:
            rec["theta"][k] = state[:, S_THETA:S_THETA + 24]
        if out:  # (as the plant records an agent that sent no Control: v_hat NaN)
            for name in ("v_hat", "vartheta", "theta") if record_theta else ("v_hat", "vartheta"):
                rec[name][k, out] = np.nan
        if check_divergence(x, tau, ref, DIVERGENCE_LIMIT):
            return k, (links.stats() if links is not None else None)
        x = rk4_hold(t, x, saturate(tau, p.tau_max), h / run.substeps, run.substeps, p.m_diag, p.d_diag,
                     p.restoring, run.dist, run.current)
        if progress is not None and (k + 1) % CHUNK == 0:
            progress(k + 1, steps)
    return -1, (links.stats() if links is not None else None)
