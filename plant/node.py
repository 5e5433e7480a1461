"""The plant node (`fleet plant`): integrates every vessel's true dynamics; a thin adapter around
plant.integrate.rk4_hold and plant.noise, the same code the single-process engine runs.

lockstep: publish VesselState k of every vessel -> wait for Control k of every LIVE agent -> RK4 over
[t_k, t_k+1) with tau held -> k+1. A dead agent (its liveliness token gone) gets zero thrust; its
vessel drifts. The scenario's node faults are agent outages the plant owns in lockstep
(`fleet.run.outages`): from the outage's first sample the agent gets no state and zero thrust, whenever
the launcher's signal lands; at its last it is taken back, the plant holding that sample until the
agent is there again (a restarted process: its new token after the old one went), and both steps are
announced to the netem node (wire.Membership): the same run as the engine's, bit for bit. realtime: the same step paced by the wall clock, with the newest tau of each vessel.
It records the run (true eta, nu, tau, v_hat at every control instant) and writes it with --result.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from fleet.transport import keys, wire
from fleet.run.closedloop import DIVERGENCE_LIMIT, InputDelay, measure, plant_sample_into
from fleet.transport.nodeutil import LiveSet, StopFlag, dump_stacks_on_signal, lose_once_from_env, wait_matching
from fleet.run.nodeoptions import NodeOptions, node_parser
from fleet.run.outages import outages_of
from fleet.foundation.reference import pack
from fleet.run.runspec import run_info_of, run_spec_from_args
from fleet.run.scenario import ScenarioError, node_faults, parse_scenario, read_scenario_text
from fleet.transport.session import (
    ChannelInbox,
    MatchingFlag,
    config_from_args,
    declare_lockstep_publisher,
    open_session,
)
from plant.noise import SensorNoise, draw_fleet
from plant.vectors import DISTURBANCE


#: lockstep: seconds the plant waits for a live agent's tau of a step before it sends that agent the
#: step's state again, and again each such period: a message lost (a session its router dropped and
#: that reconnected loses what was sent meanwhile) would otherwise stall the barrier for good. Every
#: node answers a repeat with what it already sent (agent: its tau or pose; netem: its bundle), so a
#: repeat to a node that was only slow changes nothing.
RESEND_S = 1.0
#: realtime: control periods the plant waits past its tick for a live agent's tau of the step
REALTIME_GRACE = 5.0
#: a `CountingInbox.take` count never reached: the wait lasts its timeout (realtime, before the tick:
#: 4 taus a step had woken the hub's main thread up to 4 times for nothing)
UNTIL_TIMEOUT = sys.maxsize


class PlantNode:
    def __init__(self, session, run, opts: NodeOptions, stop: StopFlag, *, info: wire.RunInfo | None = None) -> None:
        """``run``: the `RunSpec`; ``opts``: the node's options; ``info``: what it answers on keys.run_info."""
        self.s, self.run, self.opts, self.stop = session, run, opts, stop
        self.rid = opts.run
        self.mode = opts.time_mode
        n = run.n
        self.n = n
        sc = run.scenario
        self.x0 = np.hstack([sc.eta0, sc.nu0]).astype(float)
        self.x = self.x0.copy()  # advanced in place (rk4_hold_into)
        self._ref = np.empty((n, 3, 6))  # each sample's reference (reference_all_into)
        self._limited = np.empty((n, 6))  # each sample's saturated tau
        self._stages = np.empty((5, n, 12))  # RK4's scratch
        self.noises = [SensorNoise(sigma=run.sigma, seed=run.seed, vessel=i + 1) for i in range(n)]
        self.dist = run.dist.copy()
        self.dist_amp0 = run.dist[DISTURBANCE.slice("amplitude")].copy()
        self.traj = pack(sc.trajectory)
        self.cmd_in = wire.FifoInbox()
        self.ctrl_dec = wire.Decoder(wire.Control)
        self.cmd_dec = wire.Decoder(wire.Command)
        tau_key = keys.all_vessels(run=self.rid, leaf="tau")
        self.ctrl_in: wire.CountingInbox | None = None
        self.tau_channel: ChannelInbox | None = None
        if self.mode == "lockstep":  # a step's taus wake the loop once
            self.ctrl_in = wire.CountingInbox()
            self.s.declare_subscriber(tau_key, self.ctrl_in)
        else:  # realtime: the taus wait in zenoh's ring, taken at the tick (no Python callback per tau);
            # the newest tau of each agent is what counts, so a full ring drops the oldest
            self.tau_channel = ChannelInbox(session, tau_key, capacity=max(256, 32 * n), ring=True,
                                            wake_key=keys.control(run=self.rid, vessel=1))
        self.s.declare_subscriber(keys.command(run=self.rid), self.cmd_in)
        self.live = LiveSet(session, run=self.rid)
        self.pubs = [declare_lockstep_publisher(session, keys.plant_state(run=self.rid, vessel=i + 1)) for i in range(n)]
        # a state goes out only while someone subscribes to it: with a hub no one in the loop does (each
        # bundle carries its state), and encoding n states a step for no one was a cost of every step
        self.heard = [MatchingFlag(pub) for pub in self.pubs]
        self.clock_pub = session.declare_publisher(keys.clock(run=self.rid))
        self.paused = False
        self.overruns = 0
        self.dead: dict[int, float] = {}  # vessel index -> wall time it was marked dead
        self.t_sim = 0.0
        self.k_now = 0
        self._seen_departures = 0
        self.departure_count = np.zeros(n, dtype=int)
        self.members_pub = declare_lockstep_publisher(session, keys.membership(run=self.rid))
        # every departure: [vessel id, sim s it was marked dead, sim s it rejoined or nan]
        self.departures: list[list[float]] = []
        self.pending: dict[int, dict[int, wire.Control]] = {}
        self.latest_tau = np.zeros((n, 6))
        self.tau_step = np.full(n, -1)
        self.sent_states: dict[int, wire.VesselState] = {}  # this step's VesselStates, by vessel index
        # a hub (fleet.nodes.hub): called with each step's served VesselStates (and, in lockstep, again
        # with those sent again), to hand the netem node their agents' poses in process
        self.state_sink: Callable[..., None] | None = None  # (step, states, *, again)
        self.resent = 0  # lockstep: states sent again after RESEND_S without the agent's tau
        self.lose = lose_once_from_env(role="plant")
        self.late_taus = 0
        self.latest_vhat = np.full((n, 6), np.nan)
        self.input_delay = InputDelay(n=n, samples=run.input_delay)
        # lockstep: the scheduled outages (node faults) and the agents out by them now; per out agent
        # its departure count when the outage began (a restart is back after a departure more)
        self.outages = outages_of(faults=node_faults(sc), n=n, h=run.h) if self.mode == "lockstep" else []
        self.out: dict[int, int] = {}
        # the run's newest Formation (a live Delta edit), kept for an agent that starts late (a restart)
        # and asks for it (``keys.formation`` queryable): it must not fly the scenario's shape
        self.form_lock = threading.Lock()
        self.form_dec = wire.Decoder(wire.Formation)
        self.form_latest: tuple[int, bytes] | None = None  # (version, payload)
        self.s.declare_subscriber(keys.formation(run=self.rid), self._on_formation)
        self.form_queryable = self.s.declare_queryable(keys.formation(run=self.rid), self._on_formation_query)
        # what the run is (the scenario's text and the resolved options), for `fleet viewer`/`fleet record`
        # without the scenario file (``keys.run_info`` queryable); encoded once
        self.info_payload = wire.encode(info) if info is not None else None
        if self.info_payload is not None:
            self.info_queryable = self.s.declare_queryable(keys.run_info(run=self.rid), self._on_info_query)

    # ---- messages ---------------------------------------------------------------------------
    def _on_formation(self, sample) -> None:
        """(zenoh thread) Keep the newest Formation by version; a malformed one is dropped and counted."""
        payload = sample.payload.to_bytes()
        with self.form_lock:
            f = self.form_dec.decode(payload)
            if f is not None and (self.form_latest is None or f.version > self.form_latest[0]):
                self.form_latest = (f.version, payload)

    def _on_formation_query(self, query) -> None:
        """(zenoh thread) Reply with the newest Formation, if the run has one (else no reply)."""
        with self.form_lock:
            latest = self.form_latest
        if latest is not None:
            query.reply(keys.formation(run=self.rid), latest[1])

    def _on_info_query(self, query) -> None:
        """(zenoh thread) Reply with the run's description (wire.RunInfo, encoded at start)."""
        query.reply(keys.run_info(run=self.rid), self.info_payload)

    def _drain(self, timeout: float, *, want: int = 1) -> None:
        """Take the taus and commands that came, waiting up to ``timeout`` s for ``want`` taus
        (realtime: for one tau, or ``timeout`` whole with ``want=UNTIL_TIMEOUT``)."""
        ch = self.tau_channel
        if ch is None:
            payloads = [p for _, p in self.ctrl_in.take(want=want, timeout=timeout)]
        elif timeout <= 0.0:
            payloads = ch.drain()
        elif want == UNTIL_TIMEOUT:
            # a plain sleep, the cheapest timed wait (17-28 us of CPU here against 33-71 for a lock's
            # or an Event's); the caller looks at its stop flag between sleeps of 50 ms at most
            time.sleep(timeout)
            payloads = ch.drain()
        else:
            first = ch.get_until(time.monotonic() + timeout)
            payloads = ch.drain() if first is None else [first, *ch.drain()]
        for payload in payloads:
            msg = self.ctrl_dec.decode(payload)
            if msg is None or not 1 <= msg.vessel <= self.n:
                if msg is not None:
                    self.ctrl_dec.dropped += 1
                continue
            i = msg.vessel - 1
            if self.mode == "lockstep":
                self.pending.setdefault(msg.step, {})[i] = msg
            else:
                if msg.step >= self.tau_step[i]:
                    self.tau_step[i] = msg.step
                    self.latest_tau[i] = msg.tau
                if msg.v_hat is not None:
                    self.latest_vhat[i] = msg.v_hat
        for _, payload in self.cmd_in.drain():
            cmd = self.cmd_dec.decode(payload)
            if cmd is not None:
                self._command(cmd)

    def _command(self, cmd: wire.Command) -> None:
        a = cmd.args
        if cmd.name == "pause":
            self.paused = True
        elif cmd.name == "resume":
            self.paused = False
        elif cmd.name == "reset":
            self.x = self.x0.copy()
        elif cmd.name == "set_disturbance":
            on = bool(a.get("enabled", True))
            amp = a.get("amplitude")
            base = self.dist_amp0 if amp is None else np.array([amp] * 3 + [amp / 220.0] * 3, dtype=float)
            if amp is not None and not np.any(self.dist_amp0):
                self.dist[DISTURBANCE.slice("phase")] = [0.0, np.pi / 2, 0.0, 0.0, np.pi / 2, 0.0]
                self.dist[DISTURBANCE.offset("omega")] = 1.0
            self.dist[DISTURBANCE.slice("amplitude")] = base if on else 0.0
        elif cmd.name == "set_noise":
            sig = float(a.get("sigma", 0.0))
            if np.isfinite(sig) and sig >= 0:
                for nz in self.noises:
                    nz.sigma[:] = sig
                    nz.enabled = sig > 0
        elif cmd.name == "stop":
            self.stop.set()

    def _update_dead(self, *, rejoin: bool = False) -> set[int]:
        """Mark agents whose liveliness token went away as dead (zero thrust, no states sent).
        With ``rejoin`` (only at the start of a step, before its states go out): a dead agent whose
        token is back (a frozen process resumed, a restarted one) is live again from this step on,
        so it is sent this step's state and the plant waits for its tau again."""
        alive = self.live.agents()
        gone = set()  # token deletions seen since the last call (also a token already back)
        for role, ident, _ in self.live.departed[self._seen_departures:]:
            self._seen_departures += 1
            if role == "agent" and ident.isdigit() and 1 <= int(ident) <= self.n:
                gone.add(int(ident) - 1)
                self.departure_count[int(ident) - 1] += 1
        rejoined = False
        for i in range(self.n):
            if i in self.out:  # out by the schedule: it is taken back at its scheduled step only
                continue
            if ((i + 1) not in alive or i in gone) and i not in self.dead and self.started:
                self.dead[i] = time.monotonic()
                self.departures.append([i + 1, self.t_sim, float("nan")])
                print(f"fleet plant: agent {i + 1} lost at t={self.t_sim:.3f} s (its vessel gets zero thrust)",
                      file=sys.stderr, flush=True)
            elif rejoin and (i + 1) in alive and i in self.dead and i not in gone:
                del self.dead[i]
                rejoined = True
                for d in reversed(self.departures):
                    if d[0] == i + 1:
                        d[2] = self.t_sim
                        break
                print(f"fleet plant: agent {i + 1} rejoined at t={self.t_sim:.3f} s", file=sys.stderr, flush=True)
        if rejoined:  # before this step's states: a lockstep netem waits for its pose from this step on
            self._announce()
        return alive

    def _announce(self) -> None:
        """Tell the netem node who is served from this step on (before the step's states)."""
        members = tuple(i + 1 for i in range(self.n) if i not in self.dead and i not in self.out)
        self.members_pub.put(wire.encode(wire.Membership(
            step=self.k_now, t=self.t_sim, members=members,
            departures=tuple(int(self.departure_count[m - 1]) for m in members))))

    def _apply_outages(self, k: int) -> None:
        """Lockstep, at the start of sample k (before its states): the scheduled outages that end at k
        (wait until the agent is back: its token alive, and for a restart a departure more than when
        it went out) and those that begin at k; announce and publish the clock if any did."""
        changed = False
        for o in self.outages:
            if o.k_to == k and o.agent in self.out:
                self._await_return(o)
                changed = True
        for o in self.outages:
            if o.k_from == k and o.agent not in self.out:
                self._update_dead()
                self.out[o.agent] = int(self.departure_count[o.agent])
                self.departures.append([o.agent + 1, self.t_sim, float("nan")])
                what = "restarted" if o.reset else ("stopped" if o.k_to is not None else "lost")
                print(f"fleet plant: agent {o.agent + 1} out at t={self.t_sim:.3f} s by the fault schedule ({what}; "
                      "its vessel gets zero thrust)", file=sys.stderr, flush=True)
                changed = True
        if changed:
            self._announce()
            self.clock_pub.put(wire.encode(wire.Clock(step=k, t=self.t_sim, wall=time.time(), mode=self.mode,
                                                      paused=self.paused)))

    def _await_return(self, o) -> None:
        """Hold sample o.k_to until agent o.agent is back (at most --start-timeout s: then it stays
        lost, and can rejoin as an agent whose token came back does)."""
        i = o.agent
        self.clock_pub.put(wire.encode(wire.Clock(step=self.k_now, t=self.t_sim, wall=time.time(), mode=self.mode,
                                                  paused=self.paused)))  # so the launcher's signal lands
        deadline = time.monotonic() + self.opts.start_timeout
        back = False
        while not self.stop and time.monotonic() < deadline:
            alive = self._update_dead()
            if (i + 1) in alive and (not o.reset or self.departure_count[i] > self.out[i]):
                back = True
                break
            self._drain(timeout=0.05)
        del self.out[i]
        if back:
            self.dead.pop(i, None)
            for d in reversed(self.departures):
                if d[0] == i + 1:
                    d[2] = self.t_sim
                    break
            print(f"fleet plant: agent {i + 1} back at t={self.t_sim:.3f} s by the fault schedule", file=sys.stderr,
                  flush=True)
        elif not self.stop:
            self.dead[i] = time.monotonic()
            print(f"fleet plant: agent {i + 1} was not back for its scheduled step (t={self.t_sim:.3f} s) within "
                  f"{self.opts.start_timeout:.0f} s: it stays lost", file=sys.stderr, flush=True)

    # ---- the run ----------------------------------------------------------------------------
    def publish_states(self, k: int, t: float, meas: np.ndarray) -> None:
        wall = time.time()
        self.sent_states.clear()
        xs, ms = self.x.tolist(), meas.tolist()  # (what wire.vec gives, row by row: Python floats)
        for i in range(self.n):
            if i in self.dead or i in self.out:
                continue
            x, m = xs[i], ms[i]
            self.sent_states[i] = wire.VesselState(
                vessel=i + 1, step=k, t=t, eta=tuple(x[:6]), nu=tuple(x[6:]), eta_meas=tuple(m[:6]),
                nu_meas=tuple(m[6:]), paused=self.paused, wall=wall,
            )
        if self.state_sink is not None:
            self.state_sink(k, list(self.sent_states.values()))
        for i, msg in self.sent_states.items():
            if self.lose.pending and self.lose.take(f"state{i + 1}", k):
                continue
            if self.heard[i]:  # (a hub's: only while a viewer or a recorder subscribes)
                self.pubs[i].put(wire.encode(msg))

    def wait_start(self) -> bool:
        n = self.n
        need = {("agent", str(i + 1)) for i in range(n)} | {("netem", "0")}
        ok = self.live.wait_for(lambda live: need <= live, timeout=self.opts.start_timeout, stop=self.stop)
        if not ok:
            missing = sorted(need - self.live.snapshot())
            print(f"fleet plant: nodes not live after {self.opts.start_timeout:.0f} s: {missing}", file=sys.stderr)
            return False
        if self.state_sink is not None:  # a hub's: each bundle carries its state (lockstep and realtime)
            return True
        if not wait_matching(self.pubs, timeout=10.0, stop=self.stop):
            print("fleet plant: no subscriber of the vessels' states after 10 s", file=sys.stderr)
            return False
        return True

    def warm_up(self) -> None:
        """Call the compiled steps once (numba loads its cache on the first call) before going live."""
        run, p = self.run, self.run.plant
        tau = np.zeros((self.n, 6))
        measure(self.x, np.zeros_like(self.x))
        rec = np.empty((1, self.n, 6))
        plant_sample_into(self.x.copy(), tau, tau, self.traj, run.offsets, 0.0, self._ref, rec, rec, rec, rec, rec, 0,
                          DIVERGENCE_LIMIT, True, p.tau_max, self._limited, run.h / run.substeps, run.substeps,
                          p.m_diag, p.d_diag, p.restoring, self.dist, run.current, self._stages)

    def run_loop(self) -> int:
        self.started = False
        self.warm_up()
        self.s.liveliness().declare_token(keys.liveliness(run=self.rid, role="plant", ident=0))
        if not self.wait_start():
            return 1
        self.started = True
        run, n, h = self.run, self.n, self.run.h
        forever = self.opts.forever
        steps = run.steps
        pace = self.opts.pace
        paced = self.mode == "lockstep" and pace > 0
        pace_period = h / pace if paced else 0.0
        cap = steps  # with --forever: a ring buffer of the last t_end seconds
        rec = {k: np.full((cap, n, 6), np.nan) for k in ("eta", "nu", "tau", "v_hat", "eta_d")}
        rec_eta, rec_nu, rec_tau, rec_v_hat, rec_eta_d = rec["eta"], rec["nu"], rec["tau"], rec["v_hat"], rec["eta_d"]
        p = run.plant
        k = 0
        t_wall0 = time.perf_counter()
        next_tick = t_wall0
        diverged = False
        clock_every = max(1, int(round(run.control_hz / 20.0)))
        substeps = run.substeps
        h_sub = h / substeps  # (the same division as the engine's, once)
        while (forever or k < steps) and not self.stop:
            t = k * h
            if paced:  # a lockstep paced to at most `pace` x real time: the same steps, later
                next_tick += pace_period
                while not self.stop:
                    left = next_tick - time.perf_counter()
                    if left <= 0:
                        break
                    self._drain(timeout=min(left, 0.05))
                if time.perf_counter() - next_tick > pace_period:  # behind: slip, never burst
                    next_tick = time.perf_counter()
            noise = draw_fleet(self.noises)[0]
            meas = measure(self.x, noise)
            self.t_sim, self.k_now = t, k
            if self.outages:
                self._apply_outages(k)
            self._update_dead(rejoin=True)
            self.publish_states(k, t, meas)
            if k % clock_every == 0:
                self.clock_pub.put(wire.encode(wire.Clock(step=k, t=t, wall=time.time(), mode=self.mode, paused=self.paused)))
            if self.mode == "lockstep":
                tau, vhat = self._collect_lockstep(k)
                if tau is None:
                    break
            else:
                next_tick += h
                if time.perf_counter() - next_tick > h:  # overrun: slip instead of bursting to catch up
                    self.overruns += 1
                    next_tick = time.perf_counter()
                while not self.stop:  # (the taus are used at the tick: none wakes the loop before it)
                    left = next_tick - time.perf_counter()
                    if left <= 0:
                        break
                    self._drain(timeout=min(left, 0.05), want=UNTIL_TIMEOUT)
                self._drain(timeout=0.0)  # a late tick still takes the tau that has arrived
                # the controller tolerates no input delay (a tau applied one sample late diverges the
                # paper's case within 0.2 s), so wait up to REALTIME_GRACE periods for a live agent's
                # tau of this step and let the clock slip, rather than integrate with a stale input
                grace_end = time.perf_counter() + REALTIME_GRACE * h
                while not self.stop and time.perf_counter() < grace_end:
                    alive = self._update_dead()
                    late = [i for i in range(n) if (i + 1) in alive and i not in self.dead and self.tau_step[i] < k]
                    if not late:
                        break
                    self._drain(timeout=min(0.005, h))
                else:
                    if not self.stop:
                        self.late_taus += 1
                if time.perf_counter() > next_tick + h:
                    next_tick = time.perf_counter()
                self._update_dead()
                tau = self.latest_tau.copy()
                vhat = self.latest_vhat.copy()
            for i in (*self.dead, *self.out):
                tau[i] = 0.0
            tau = self.input_delay.push(k=k, tau=tau)  # --input-delay d: the tau of sample k - d acts
            # reference, record, divergence check, saturation and RK4 in one compiled call (in place)
            if plant_sample_into(self.x, tau, vhat, self.traj, run.offsets, t, self._ref, rec_eta, rec_nu, rec_tau,
                                 rec_v_hat, rec_eta_d, k % cap, DIVERGENCE_LIMIT, not self.paused, p.tau_max,
                                 self._limited, h_sub, substeps, p.m_diag, p.d_diag, p.restoring, self.dist,
                                 run.current, self._stages):
                diverged = True
                k += 1
                break
            k += 1
        wall = time.perf_counter() - t_wall0
        if self.resent:
            print(f"fleet plant: {self.resent} state(s) sent again after {RESEND_S:.0f} s without the agent's tau",
                  file=sys.stderr, flush=True)
        kk = min(k, cap)
        first = k - kk  # the oldest recorded step
        order = (np.arange(first, k) % cap) if cap else np.arange(0)
        if self.opts.result:  # written whole, then renamed: a reader never sees a partial file
            tmp = f"{self.opts.result}.part"
            with open(tmp, "wb") as f:
                np.savez(
                    f, t=np.arange(first, k) * h, eta=rec["eta"][order], nu=rec["nu"][order],
                    tau=rec["tau"][order], v_hat=rec["v_hat"][order], eta_d=rec["eta_d"][order],
                    diverged=diverged, wall_s=wall, steps=k,
                    dead=np.array(sorted(i + 1 for i in {*self.dead, *self.out}), dtype=int),
                    departures=np.array(self.departures, dtype=float).reshape(-1, 3),
                    dropped=self.ctrl_dec.dropped + self.cmd_dec.dropped, completed=(k >= steps) or diverged,
                    overruns=self.overruns, late_taus=self.late_taus, resent=self.resent,
                )
            os.replace(tmp, self.opts.result)
        return 0 if (k >= steps or diverged or forever) else (0 if self.stop else 1)


    def _resend(self, k: int, missing: list[int]) -> None:
        """Lockstep: send step k's state again to the live agents whose tau has not come (see RESEND_S)."""
        if not self.resent:
            print(f"fleet plant: no tau of step {k} from agent(s) {[i + 1 for i in missing]} after {RESEND_S:.0f} s: "
                  "their state sent again (a message lost, or a node starved of CPU; repeats are counted)",
                  file=sys.stderr, flush=True)
        again = []
        for i in missing:
            msg = self.sent_states.get(i)
            if msg is not None:  # none: taken back (rejoined) after this step's states went out
                self.pubs[i].put(wire.encode(msg))  # the same bytes: encoding is deterministic
                self.resent += 1
                again.append(msg)
        if again and self.state_sink is not None:
            self.state_sink(k, again, again=True)  # the pose again, as the agent repeats it: its bundle may be what was lost

    def _collect_lockstep(self, k: int):
        n = self.n
        resend_at = time.monotonic() + RESEND_S
        while not self.stop:
            got = self.pending.get(k, {})
            self._update_dead()
            missing = [i for i in range(n) if i not in got and i not in self.dead and i not in self.out]
            if not missing:
                break
            if time.monotonic() >= resend_at:
                self._resend(k, missing)
                resend_at = time.monotonic() + RESEND_S
            self._drain(timeout=0.05, want=len(missing))
        else:
            return None, None
        got = self.pending.pop(k, {})
        for old in [s for s in self.pending if s < k]:
            del self.pending[old]
        tau = np.zeros((n, 6))
        vhat = np.full((n, 6), np.nan)
        for i, msg in got.items():
            tau[i] = msg.tau
            if msg.v_hat is not None:
                vhat[i] = msg.v_hat
        return tau, vhat


def plant_inputs(args: argparse.Namespace):
    """(RunSpec, NodeOptions, RunInfo) of a plant's parsed command line (`fleet plant`, `fleet hub`).
    The scenario file is read once: its text is what the run is, and what the plant tells who asks.
    Raises ScenarioError or ValueError naming what is wrong."""
    text = read_scenario_text(args.scenario)
    sc = parse_scenario(text, source=str(args.scenario))
    run = run_spec_from_args(argparse.Namespace(**{**vars(args), "scenario": sc}))
    opts = NodeOptions.from_args(args)
    return run, opts, run_info_of(run=run, text=text, source=str(args.scenario), opts=opts)


def main(argv: list[str] | None = None) -> int:
    p = node_parser("fleet plant", "The plant node: every vessel's true dynamics.")
    p.add_argument("--result", default=None, metavar="FILE.npz", help="write the recorded run here at the end")
    args = p.parse_args(argv)
    stop = StopFlag()
    dump_stacks_on_signal()  # the launcher asks for the stacks of a node that does not stop
    try:
        run, opts, info = plant_inputs(args)
    except (ScenarioError, ValueError) as exc:
        print(f"fleet plant: {exc}", file=sys.stderr)
        return 2
    with open_session(config_from_args(args)) as s:
        return PlantNode(s, run, opts, stop, info=info).run_loop()


if __name__ == "__main__":
    sys.exit(main())
