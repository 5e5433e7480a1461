"""The agent node (`fleet agent --id I`): one vessel's controller in its own process.

A thin adapter around agents.controllers.controller_step (called with n = 1, the same compiled code
the single-process engine runs for all vessels) and agents.neighbours.NeighbourTable.
lockstep: VesselState k -> publish Pose k (tx) -> PoseBundle k (rx, possibly empty) -> Control k.
realtime: a periodic loop at the control rate on the newest state; it measures its period jitter
(lateness of each tick) and the state-to-tau latency (plant publication to tau publication, same
host clock) and reports p99 / p50 in its telemetry.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from agents.controllers import THETA, VARTHETA, VHAT
from agents.neighbours import POLICY_CODE, NeighbourTable
from agents.sample import SampleBuffers, agent_sample_into
from fleet.transport import keys, wire
from fleet.transport.nodeutil import StopFlag, dump_stacks_on_signal, lose_once_from_env, wait_matching
from fleet.run.nodeoptions import NodeOptions, node_parser
from fleet.foundation.reference import pack
from fleet.foundation.window import DelayWindow
from fleet.run.runspec import run_spec_from_args, stale_from_run
from fleet.run.scenario import ScenarioError
from fleet.transport.session import (ChannelInbox, MatchingFlag, config_from_args, declare_lockstep_publisher, open_session,
                                     use_one_link_runtime)

#: realtime: samples behind the reported jitter/latency percentiles (20 s at 100 Hz). np.percentile on a
#: 20000-sample deque cost 0.87 ms per call, twice per telemetry message at 20 Hz: 3.5 % of a core per
#: agent, on the process that is CPU-bound in realtime; 2000 samples cost 0.09 ms.
TIMING_WINDOW = 2000

#: realtime: how long (in control periods) an agent waits for its neighbours' poses of the same sample
FRESH_WAIT = 0.4

#: s of wall time the percentiles in the telemetry's timing fields (link delays, state delay, period
#: jitter, latency) are reused for before they are computed again; the sample counts beside them are
#: always the current ones, and a window's first percentiles are computed at once. Computed for every
#: message (20 Hz), their four to six partial sorts of 2000 samples were ~40 us of an agent's 180 us
#: lockstep step (thread CPU, 4 agents at 100 Hz with the hub); a display's figures need no more
#: than two updates a second
TIMING_REFRESH_S = 0.5

#: s of wall time between two telemetry messages on the ``report`` key (the launcher's status line
#: and its ``--json`` figures), whoever listens, plus one at the run's last step. The telemetry key
#: carries the same message at ``--telemetry-hz``, but only while a subscriber matches (a watched
#: viewer, a recorder): in a demo no one watches, it was 80 messages a second built and sent for the
#: launcher alone, which reads each agent's newest at 20 Hz
REPORT_PERIOD_S = 0.5

#: at start: how long to wait for the plant's reply with the run's newest Formation, s (it answers in
#: milliseconds; with no plant up yet, or no Formation, the query ends at once with no reply)
FORMATION_FETCH_S = 5.0


class AgentNode:
    def __init__(self, session, run, opts: NodeOptions, stop: StopFlag) -> None:
        """``run``: the `RunSpec`; ``opts``: the node's options (``opts.ident``: its vessel, 1-based)."""
        if not 1 <= opts.ident <= run.n:
            raise ValueError(f"ident: a vessel of 1..{run.n}, got {opts.ident}")
        self.s, self.run, self.opts, self.stop = session, run, opts, stop
        self.rid, self.mode = opts.run, opts.time_mode
        n = run.n
        self.n = n
        self.me = opts.ident - 1
        i = self.me
        sc = run.scenario
        self.state = run.state0[i : i + 1].copy()
        self.gains = run.gains[i : i + 1].copy()
        self.table = NeighbourTable(n=n, me=i)
        self.base_w = sc.adjacency[i].copy()
        self.nbrs = np.nonzero(self.base_w > 0)[0]  # this agent's neighbours (0-based): the graph is fixed
        self.nbr_ids = [int(j) + 1 for j in self.nbrs]  # the same, as vessel ids
        self._nbr_list = [int(j) for j in self.nbrs]  # the same, as a list (the per-sample freshness check)
        self.delta = sc.delta[i : i + 1].copy()
        self.offsets = run.offsets[i : i + 1].copy()
        self.b = sc.b[i : i + 1].astype(float)
        self.policy = stale_from_run(run).for_agent(i)
        self.traj = pack(sc.trajectory)
        self._kind = POLICY_CODE[self.policy.kind]
        self._b = float(self.b[0])
        self._buf = SampleBuffers(n=n)  # agent_sample_into's scratch and outputs
        self.formation_version = 0
        self.state_in = wire.FifoInbox() if self.mode == "lockstep" else wire.LatestInbox()
        self._ahead: wire.VesselState | None = None  # lockstep: a later state seen while waiting for a bundle
        # lockstep: the last Pose and Control sent, (step, payload): a repeated state (plant.node.RESEND_S)
        # is answered with them, never computed again
        self._sent_pose: tuple[int, bytes] | None = None
        self._sent_tau: tuple[int, bytes] | None = None
        self.repeats = 0
        self.lose = lose_once_from_env(role="agent", ident=i + 1)
        self.rx_in = wire.FifoInbox()
        self.form_in = wire.LatestInbox()
        self.state_dec = wire.Decoder(wire.VesselState)
        self.rx_dec = wire.Decoder(wire.PoseBundle)
        self.form_dec = wire.Decoder(wire.Formation)
        me1 = i + 1
        self.state_key = keys.plant_state(run=self.rid, vessel=me1)
        # with a hub each sample's state comes in a bundle (wire.PoseBundle.state) with what the links
        # deliver then: one message per sample; the plant's own key is for the viewer and the recorder
        self.hub = opts.hub
        self._rt_ahead: wire.VesselState | None = None  # realtime hub: a state seen while awaiting poses
        if not self.hub:
            session.declare_subscriber(self.state_key, self.state_in)
        rx_key = keys.pose_rx(run=self.rid, vessel=me1)
        # with a hub the bundles (one a sample, with this vessel's state) wait in zenoh's own FIFO
        # and the loop blocks there (ChannelInbox: no Python thread per message)
        self.rx_channel = ChannelInbox(session, rx_key) if self.hub else None
        if self.rx_channel is None:
            session.declare_subscriber(rx_key, self.rx_in)
        else:
            stop.on_set(self.rx_channel.wake)
        self.form_key = keys.formation(run=self.rid)  # read at every step: built once
        session.declare_subscriber(self.form_key, self.form_in)
        self.tx_pub = declare_lockstep_publisher(session, keys.pose_tx(run=self.rid, vessel=me1))
        self.tau_pub = declare_lockstep_publisher(session, keys.control(run=self.rid, vessel=me1))
        self.tel_pub = session.declare_publisher(keys.telemetry(run=self.rid, vessel=me1))
        self._tel_heard = MatchingFlag(self.tel_pub)
        # lockstep: telemetry every this many samples (--telemetry-hz in sim Hz)
        self._tel_every = max(1, int(round(run.control_hz / max(opts.telemetry_hz, 1e-9))))
        self.report_pub = session.declare_publisher(keys.report(run=self.rid, vessel=me1))
        self._last_step = None if opts.forever else run.steps - 1  # the run's last sample: reported
        self.last_report = -math.inf
        # with the hub no one in the loop reads this agent's pose (the hub makes it from the plant's
        # state): it is encoded and sent only while someone (a recorder, say) subscribes to it
        self._pose_heard = MatchingFlag(self.tx_pub) if self.hub else True
        self._pct: dict = {}  # window name -> its percentiles (s) as last computed (TIMING_REFRESH_S)
        self._pct_at = -math.inf  # time.monotonic() when they were
        self.lateness = DelayWindow(TIMING_WINDOW)  # realtime: |interval between samples - k h|, s
        self.latency = DelayWindow(TIMING_WINDOW)  # realtime: plant's state publication -> this tau, s
        self.missed = 0
        self.ticks = 0
        self.last_tel = 0.0
        self.link_delay = {j: DelayWindow(TIMING_WINDOW) for j in range(n) if j != i}  # j -> wall delay of link j->me
        self.state_delay = DelayWindow(TIMING_WINDOW)  # plant -> me

    @property
    def dropped(self) -> int:
        return self.state_dec.dropped + self.rx_dec.dropped + self.form_dec.dropped

    # ---- formation -----------------------------------------------------------------------------
    def _fetch_formation(self) -> None:
        """At start: the run's newest Formation from the plant (``keys.formation`` queryable), so that
        an agent started late (``--restart on-failure``) flies the live-edited shape, not the
        scenario's. At a fleet's start the plant has none (or is not up yet): nothing changes."""
        try:
            for reply in self.s.get(keys.formation(run=self.rid), timeout=FORMATION_FETCH_S):
                if reply.ok is not None:
                    self._apply_formation(reply.ok.payload.to_bytes())
        except Exception as exc:  # a query failing must not stop the agent: it flies the scenario's shape
            print(f"fleet agent {self.me + 1}: could not fetch the run's formation ({exc})", file=sys.stderr)

    def _formation(self) -> None:
        if not len(self.form_in):  # the usual case, read without the inbox's lock
            return
        payload = self.form_in.get(self.form_key)
        if payload is not None:
            self._apply_formation(payload)

    def _apply_formation(self, payload: bytes) -> None:
        f = self.form_dec.decode(payload)
        if f is None or f.version <= self.formation_version:
            return
        me1 = self.me + 1
        delta = self.delta.copy()
        for i, j, d in f.edges:
            if not (1 <= i <= self.n and 1 <= j <= self.n):
                continue
            if i == me1:
                delta[0, j - 1] = d
            elif j == me1:
                delta[0, i - 1] = -np.asarray(d)
        offsets = np.zeros((1, 6))
        if f.reference == "slots":
            for i, h in f.offsets:
                if i == me1:
                    offsets[0] = h
        self.delta, self.offsets = delta, offsets
        self.formation_version = f.version

    # ---- one control sample ----------------------------------------------------------------------
    def _rx(self, payload: bytes) -> None:
        b = self.rx_dec.decode(payload)
        if b is not None and b.dst == self.me + 1:
            self._bundle(b)
            st = b.state  # a hub's realtime bundle: this vessel's state of a sample, the newest kept
            if (self.hub and self.mode == "realtime" and st is not None and st.vessel == self.me + 1
                    and (self._rt_ahead is None or st.step > self._rt_ahead.step)):
                self._rt_ahead = st

    def _bundle(self, bundle: wire.PoseBundle) -> None:
        now = time.time()
        for p in bundle.poses:
            if 1 <= p.src <= self.n and p.src - 1 != self.me:
                if p.wall > 0:
                    self.link_delay[p.src - 1].add(now - p.wall)
                self.table.update(src=p.src - 1, t_sent=p.t, eta=p.eta, nu=p.nu)

    def _control(self, st: wire.VesselState) -> None:
        t = st.t
        buf = self._buf
        buf.meas[:6] = st.eta_meas
        buf.meas[6:] = st.nu_meas
        self._sample(self.state[0], self.table, buf, t)
        tau, diag, w = buf.tau, buf.diag, buf.w
        payload = wire.encode(wire.Control(
            vessel=self.me + 1, step=st.step, t=t, tau=wire.vec(tau), formation_version=self.formation_version,
            v_hat=wire.vec(self.state[0, VHAT]),
        ))
        self._sent_tau = (st.step, payload)
        if not self.lose.take("tau", st.step):
            self.tau_pub.put(payload)
        if self.mode == "realtime" and st.wall > 0:
            self.latency.add(time.time() - st.wall)
        self._telemetry(st, tau, diag, w)

    def _sample(self, state: np.ndarray, table: NeighbourTable, buf: SampleBuffers, t: float) -> None:
        """This agent's control sample at t (s) on its measurement in ``buf.meas``: state advanced in
        place, the outputs in ``buf`` (`agents.sample.agent_sample_into`)."""
        agent_sample_into(state, self.gains[0], buf.meas, table.eta, table.nu, table.t_sent, self.base_w, self._kind,
                          self.policy.timeout, self.delta[0], self._b, self.traj, self.offsets[0], t, self.run.h,
                          buf.ke, buf.kn, buf.w, buf.ref, buf.tau, buf.diag, buf.work)

    def _telemetry(self, st, tau, diag, w) -> None:
        """This sample's Telemetry: on the telemetry key at ``--telemetry-hz`` (sim Hz in lockstep,
        wall Hz in realtime) while a subscriber matches, on the report key every REPORT_PERIOD_S of
        wall time and at the run's last sample. Built once when both are due."""
        now = time.monotonic()
        if self.mode == "lockstep":
            tel = not st.step % self._tel_every
        else:
            tel = now - self.last_tel >= 1.0 / self.opts.telemetry_hz
        tel = tel and bool(self._tel_heard)
        last = st.step == self._last_step
        report = last or now - self.last_report >= REPORT_PERIOD_S
        if not (tel or report):
            return
        if tel and self.mode != "lockstep":
            self.last_tel = now
        if report:
            self.last_report = now
        refresh = last or now - self._pct_at >= TIMING_REFRESH_S
        if refresh:
            self._pct_at = now
        ages = self.table.ages(t=st.t)[self.nbrs].tolist()
        msg = wire.Telemetry(
            vessel=self.me + 1, step=st.step, t=st.t, e=wire.vec(diag[0:6]), z=wire.vec(diag[6:12]),
            v_tilde=wire.vec(self.state[0, VHAT] - np.asarray(st.nu_meas)), theta=wire.vec(self.state[0, THETA]),
            vartheta=wire.vec(self.state[0, VARTHETA]), tau=wire.vec(tau), formation_version=self.formation_version,
            neighbour_ages={j: max(0.0, a) for j, a in zip(self.nbr_ids, ages) if math.isfinite(a)},
            active=tuple((np.flatnonzero(w > 0) + 1).tolist()), controller=self.run.controller,
            dropped=self.dropped, samples=self.ticks, missed=self.missed, **self._timing_fields(refresh=refresh),
        )
        payload = wire.encode(msg)
        if tel:
            self.tel_pub.put(payload)
        if report:
            self.report_pub.put(payload)

    def _timing_fields(self, *, refresh: bool) -> dict:
        """The telemetry's timing fields (wall clock, ms): period jitter p99 and state-to-tau p50
        (realtime), (p50, p99, samples) of every incoming link's delay and of the plant's state. The
        percentiles are those last computed unless ``refresh`` (or a window has none yet); the
        sample counts are the current ones."""
        def pct(name: str, d: DelayWindow, percents: tuple[float, ...]) -> tuple[float, ...] | None:
            if not d.count:
                return None
            got = self._pct.get(name)
            if got is None or refresh:
                got = self._pct[name] = d.quantiles(percents=percents)
            return got

        def summary(name: str, d: DelayWindow) -> tuple[float, float, int] | None:
            q = pct(name, d, (50.0, 99.0))
            return None if q is None else (q[0] * 1e3, q[1] * 1e3, d.count)

        jit = pct("lateness", self.lateness, (99.0,))
        lat = pct("latency", self.latency, (50.0,))
        return dict(
            period_jitter_ms=None if jit is None else jit[0] * 1e3,
            state_to_tau_ms=None if lat is None else lat[0] * 1e3,
            link_delays={j + 1: s for j, d in self.link_delay.items() if (s := summary(f"link{j}", d)) is not None},
            state_delay=summary("state", self.state_delay),
        )

    # ---- loops -----------------------------------------------------------------------------------
    def warm_up(self) -> None:
        """Run the compiled step once on copies (numba loads its cache on the first call, 0.3-1 s):
        done before the liveliness token, so the plant never starts while an agent is still loading."""
        sc = self.run.scenario
        buf = SampleBuffers(n=self.n)
        buf.meas[:6] = sc.eta0[self.me]
        buf.meas[6:] = sc.nu0[self.me]
        self._sample(self.state[0].copy(), NeighbourTable(n=self.n, me=self.me), buf, 0.0)

    def start(self) -> bool:
        self.warm_up()
        # with the hub nobody in the loop reads the pose (its netem node takes it from the plant,
        # fleet.nodes.hub): it still goes out while someone listens (a recorder), see _pose_heard
        pubs = [self.tau_pub] if self.opts.hub else [self.tx_pub, self.tau_pub]
        ok = wait_matching(pubs, timeout=self.opts.start_timeout, stop=self.stop)
        self._fetch_formation()
        self.s.liveliness().declare_token(keys.liveliness(run=self.rid, role="agent", ident=self.me + 1))
        return ok

    def _next_state(self, step: int) -> wire.VesselState | None:
        if self._ahead is not None:  # a newer state seen while waiting for a bundle (a rejoin)
            st, self._ahead = self._ahead, None
            if st.step >= step:
                return st
        while not self.stop:
            item = self.state_in.get(timeout=0.05)
            if item is None:
                continue
            st = self.state_dec.decode(item[1])
            if st is None or st.vessel != self.me + 1:
                continue
            if st.step < step:
                if self._sent_tau is not None and st.step == self._sent_tau[0]:
                    self.tau_pub.put(self._sent_tau[1])  # the plant asks again: our tau was lost
                    self.repeats += 1
                continue
            if st.wall > 0:
                self.state_delay.add(time.time() - st.wall)
            return st
        return None

    def _next_bundle(self, step: int) -> wire.PoseBundle | None:
        """The bundle of ``step``; None if stopped or if a state of a later step arrives first: this
        agent was lost (frozen past its lease) and the plant has taken it back at that later step,
        where the netem node waits for its pose (it never gets a bundle of ``step``)."""
        while not self.stop:
            item = self.rx_in.get(timeout=0.05)
            if item is None:
                for _, payload in self.state_in.drain():
                    st = self.state_dec.decode(payload)
                    if st is not None and st.vessel == self.me + 1 and st.step > step:
                        self._ahead = st
                    elif st is not None and st.vessel == self.me + 1 and self._sent_pose is not None \
                            and st.step == self._sent_pose[0] == step:
                        # the plant asks again: our pose, or the netem node's bundle, was lost
                        self.tx_pub.put(self._sent_pose[1])
                        self.repeats += 1
                if self._ahead is not None:
                    return None
                continue
            b = self.rx_dec.decode(item[1])
            if b is None or b.dst != self.me + 1:
                continue
            if b.step >= step:
                return b
        return None

    def _send_pose(self, st: wire.VesselState) -> None:
        """Lockstep: this sample's pose out, kept (step, payload) for the repeat protocol. With the hub
        only while someone subscribes to it: the hub takes the pose from the plant, never from here."""
        if self.hub and not self._pose_heard:
            return
        pose = wire.encode(wire.pose_of(st, wall=time.time()))
        self._sent_pose = (st.step, pose)
        if not self.lose.take("pose", st.step):
            self.tx_pub.put(pose)

    def run_lockstep_hub(self) -> int:
        """Lockstep with the hub (``--hub``): the input of step k is one bundle, which carries this
        vessel's state. A bundle of a step already answered is the plant asking again (its tau, or
        this bundle, was lost): answered with the tau sent, never computed again. A bundle of a later
        step than expected (taken back after a loss) is answered as it comes."""
        k = 0
        me1 = self.me + 1
        while not self.stop:
            payload = self.rx_channel.get()
            if payload is None:  # woken: stopped
                continue
            b = self.rx_dec.decode(payload)
            if b is None or b.dst != me1 or b.state is None or b.state.vessel != me1 or b.state.step != b.step:
                continue
            if b.step < k:
                if self._sent_tau is not None and b.step == self._sent_tau[0]:
                    self.tau_pub.put(self._sent_tau[1])
                    self.repeats += 1
                continue
            st = b.state
            k = st.step
            if st.wall > 0:
                self.state_delay.add(time.time() - st.wall)
            self._send_pose(st)  # for who listens: the hub has it
            self._bundle(b)
            self._formation()
            self._control(st)
            k += 1
        return 0

    def run_lockstep(self) -> int:
        if self.hub:
            return self.run_lockstep_hub()
        k = 0
        while not self.stop:
            st = self._next_state(k)
            if st is None:
                break
            k = st.step
            self._send_pose(st)
            b = self._next_bundle(k)
            if b is None:
                if self._ahead is not None:
                    continue  # taken back at a later step: answer that one
                break
            self._bundle(b)
            self._formation()
            self._control(st)
            k += 1
        return 0

    def _next_state_rt(self, *, timeout: float) -> tuple[int, wire.VesselState | None]:
        """Realtime: (how many whole ``timeout`` s passed with nothing, the newest state that came),
        the neighbours' poses that came with it taken in. Without a hub the plant's state key,
        waited for ``timeout`` s at most; with one, the bundles (a state comes in the bundle of what
        the links deliver at its sample), waited for with no deadline (a bundle comes every sample,
        and an alarm per sample would cost two thread wake-ups): the silence is measured instead,
        so both count the same timeouts. A wake-up (a stop) returns (timeouts so far, None)."""
        if not self.hub:
            if not self.state_in.wait(timeout=timeout):
                return 1, None
            payload = self.state_in.get(self.state_key)
            for _, p in self.rx_in.drain():
                self._rx(p)
            return 0, None if payload is None else self.state_dec.decode(payload)
        st, self._rt_ahead = self._rt_ahead, None
        if st is not None:
            return 0, st
        t0 = time.perf_counter()
        payload = self.rx_channel.get()
        silent = int((time.perf_counter() - t0) // timeout)
        if payload is None:  # woken (stopped, or an alarm of _await_neighbours that came late)
            return silent, None
        for p in (payload, *self.rx_channel.drain()):
            self._rx(p)  # keeps the newest state in _rt_ahead
        st, self._rt_ahead = self._rt_ahead, None
        return silent, st

    def run_realtime(self) -> int:
        """Paced by the plant's clock: each new VesselState (one per control period) is answered at
        once, so tau_k reaches the plant within the period it is meant for. Period jitter is the
        deviation of the interval between samples from h; a sample skipped is missed, and so is each
        1.5 h in which no state came."""
        h = self.run.h
        last_step = -1
        last_t = None
        while not self.stop:
            silent, st = self._next_state_rt(timeout=1.5 * h)
            if silent and last_t is not None:
                self.missed += silent
            if st is None or st.step <= last_step:
                continue
            if st.wall > 0:
                self.state_delay.add(time.time() - st.wall)
            now = time.perf_counter()
            if last_t is not None:
                gap = st.step - last_step
                self.missed += max(0, gap - 1)
                self.lateness.add(abs((now - last_t) - gap * h))
            last_t = now
            self.ticks += 1
            last_step = st.step
            if self._pose_heard:  # (without the hub always: the netem node takes it)
                self.tx_pub.put(wire.encode(wire.pose_of(st, wall=time.time())))
            self._await_neighbours(st.t, deadline=now + FRESH_WAIT * h)
            self._formation()
            self._control(st)
        return 0

    def _await_neighbours(self, t: float, *, deadline: float) -> None:
        """Wait (until the deadline) for the neighbours' poses of the same sample: they travel
        plant -> agent j -> netem -> here, a millisecond or so behind this agent's own state. Without
        the wait every neighbour is one period stale, which under 'hold' biases e_i by deg_i h eta^d'.
        Poses that the network delays beyond the deadline are used as stale (the stale policy decides)."""
        nbrs, t_sent = self._nbr_list, self.table.t_sent
        while True:
            if self.hub:
                for p in self.rx_channel.drain():
                    self._rx(p)
            else:
                for _, p in self.rx_in.drain():
                    self._rx(p)
            for j in nbrs:  # (np.all over an index array costs more than the loop: a per-sample wake is cold)
                if not t_sent[j] >= t:
                    break
            else:
                return
            left = deadline - time.perf_counter()
            if left <= 0 or self.stop:
                return
            if self.hub:
                payload = self.rx_channel.get_until(time.monotonic() + left)
                if payload is not None:
                    self._rx(payload)
                continue
            item = self.rx_in.get(timeout=left)
            if item is not None:
                self._rx(item[1])


def main(argv: list[str] | None = None) -> int:
    p = node_parser("fleet agent", "One vessel's controller (estimator + consensus backstepping + shunting).")
    p.add_argument("--id", type=int, required=True, help="vessel id, 1-based")
    p.add_argument("--hub", action="store_true",
                   help="the run's plant and netem node are one process (fleet hub), which takes this agent's pose "
                        "from the plant: no pose subscriber is waited for (the pose still goes out); in lockstep "
                        "each bundle carries this vessel's state")
    args = p.parse_args(argv)
    stop = StopFlag()
    dump_stacks_on_signal()  # the launcher asks for the stacks of a node that does not stop
    try:
        run = run_spec_from_args(args)
    except (ScenarioError, ValueError) as exc:
        print(f"fleet agent: {exc}", file=sys.stderr)
        return 2
    if not 1 <= args.id <= run.n:
        print(f"fleet agent: --id must be in 1..{run.n}", file=sys.stderr)
        return 2
    use_one_link_runtime()  # a client with one link (before the session: zenoh reads it once)
    with open_session(config_from_args(args)) as s:
        node = AgentNode(s, run, NodeOptions.from_args(args), stop)
        if not node.start():
            print("fleet agent: plant/netem subscribers not found", file=sys.stderr)
        rc = node.run_lockstep() if node.mode == "lockstep" else node.run_realtime()
        if node.repeats:  # the plant's repeat protocol (plant.node.RESEND_S): counted there too
            print(f"fleet agent {args.id}: {node.repeats} repeated state(s) answered with what it had sent",
                  file=sys.stderr, flush=True)
        return rc


if __name__ == "__main__":
    sys.exit(main())
