"""The netem node (`fleet netem`): carries poses between agents through the fleet's link model.

lockstep: once it holds every live agent's Pose for step k, it feeds them to the links at t_k and
delivers to each live agent one PoseBundle of what has arrived by t_k (possibly empty: a barrier).
A NetemConfig takes effect at its apply_at_step (or the next step it processes) and is acknowledged
with the step it applied at. realtime: poses enter the links at wall time and are forwarded as soon
as they arrive; a config applies at once. Per-link statistics are published ~5 times a second.

Acoustic links follow the vessels' TRUE positions, which the node takes from the plant's VesselState
(``eta``, not the agents' possibly noisy poses): in lockstep it also waits for the states of step k of
every live agent, so the links see exactly the positions the single-process engine uses for step k;
in realtime it uses the newest state of each vessel. The node subscribes to the states only while it
needs them (from the start if a link is acoustic; else when a config would make one acoustic: such a
config, and any after it, then waits for the first step whose true positions it holds, which is the
step its acknowledgement reports), so runs without acoustic links carry no extra traffic.
"""

from __future__ import annotations

import sys
import threading
import time


from fleet.transport import keys, wire
from fleet.run.linkbus import LinkBus, merge_update
from fleet.transport.nodeutil import LiveSet, StopFlag, dump_stacks_on_signal, lose_once_from_env, wait_matching
from fleet.run.nodeoptions import NodeOptions, node_parser
from fleet.run.runspec import netem_from_args, run_spec_from_args
from fleet.run.scenario import ScenarioError, link_schedule
from fleet.transport.session import CONTROL_PRIORITY, config_from_args, declare_lockstep_publisher, open_session
from netem.spec import SpecError, format_link_spec

STATS_PERIOD_S = 0.2
#: realtime: s the loop sleeps at most while no delivery is due (a stop, a config, the link stats
#: wait that long at most); poses and hand-overs wake it as they come
IDLE_WAIT_S = 0.05
#: the same in a realtime hub, where the plant's thread runs a turn at every sample (`take_states`):
#: the loop is left the deliveries a link holds back (it is woken for them) and the time between runs
HUB_IDLE_WAIT_S = 0.25
#: lockstep: how long the node waits for the plant's states of a step before using the last known positions
STATE_WAIT_S = 5.0


def spec_text(spec) -> str:
    """The fleet spec as clauses: "*: ...; i->j: ..."."""
    parts = [f"*: {format_link_spec(spec.default)}"]
    parts += [f"{i}->{j}: {format_link_spec(s)}" for (i, j), s in spec.links.items()]
    return "; ".join(parts)


#: realtime: the most poses (and plant states) one pass of the loop takes; a backlog past it (the
#: node fell behind: more poses arrive than it can carry) is shed oldest first and counted
#: (`wire.LinkStatsMsg.shed_messages`), as tc's queue ``limit`` (default 1000 packets) drops, so the
#: node's memory stays bounded under overload instead of growing with the backlog. Lockstep never
#: sheds (its barrier bounds the backlog to one step's messages).
INGRESS_LIMIT = 1000


class NetemNode:
    def __init__(self, session, run, opts: NodeOptions, stop: StopFlag, spec, *, poses_in_process: bool = False) -> None:
        """``run``: the `RunSpec`; ``opts``: the node's options; ``spec``: the fleet's link model.
        ``poses_in_process`` (in a hub, beside the plant): the agents' poses, and the true positions,
        come from the plant in this process (`take_states`), not from the agents' tx keys, which
        this node then does not read."""
        self.s, self.run, self.opts, self.stop = session, run, opts, stop
        self.rid, self.mode = opts.run, opts.time_mode
        self.poses_in_process = poses_in_process
        # poses_in_process: step -> agent index -> its VesselState, carried in its bundle (one message)
        self.step_states: dict[int, dict[int, wire.VesselState]] = {}
        self.n = run.n
        self.bus = LinkBus(spec=spec, n=run.n, adjacency=run.scenario.adjacency, seed=run.seed,
                           positions=run.scenario.eta0[:, :3])
        self.positions = [tuple(float(v) for v in p[:3]) for p in run.scenario.eta0]
        self.state_in = wire.FifoInbox()
        self.state_dec = wire.Decoder(wire.VesselState)
        self.states: dict[int, dict[int, tuple[float, float, float]]] = {}
        self.state_sub = None
        self.fresh: set[int] = set()  # realtime: vessels whose state arrived since the subscription
        self.state_wait_since: float | None = None
        self.tx_in = wire.FifoInbox()
        self.cfg_in = wire.FifoInbox()
        self.tx_dec = wire.Decoder(wire.Pose)
        self.cfg_dec = wire.Decoder(wire.NetemConfig)
        if not self.poses_in_process:
            session.declare_subscriber(keys.all_vessels(run=self.rid, leaf="tx"), self.tx_in)
        session.declare_subscriber(keys.netem_config(run=self.rid), self.cfg_in)
        self.live = LiveSet(session, run=self.rid)
        # lockstep membership: an agent whose token went away is waited for again only from the step
        # the plant announces (wire.Membership), matched by its departure count
        self.members_in = wire.FifoInbox()
        self.members_dec = wire.Decoder(wire.Membership)
        if not self.poses_in_process:  # in process, the plant's served agents are each step's members
            session.declare_subscriber(keys.membership(run=self.rid), self.members_in)
        self._seen_departures = 0
        self.departure_count = [0] * self.n
        self.announced: dict[int, tuple[int, int]] = {}  # agent index -> (departure count, from step)
        # agent index -> [[from step, to step or None], ...]: steps the plant announced it does not serve
        self.excluded: dict[int, list[list]] = {}
        self.rx_pubs = [declare_lockstep_publisher(session, keys.pose_rx(run=self.rid, vessel=i + 1)) for i in range(self.n)]
        self.stats_pub = session.declare_publisher(keys.link_stats(run=self.rid))
        # an ack is rare and awaited (the viewer's status, `fleet netem set`): never dropped, and queued
        # apart from the streams of states and stats (with a default put, very likely dropped under load
        # by a slow viewer's full queue, a CI run's viewer said "waiting for netem..." with the cut applied)
        self.ack_pub = declare_lockstep_publisher(session, keys.netem_ack(run=self.rid), priority=CONTROL_PRIORITY)
        # lockstep: each agent's last PoseBundle, (step, payload), sent again when that agent repeats
        # its pose of that step (its bundle was lost: plant.node.RESEND_S)
        self.sent_bundles: dict[int, tuple[int, bytes]] = {}
        self.repeats = 0
        self.late_members = 0  # lockstep: empty bundles for poses of steps closed without their agent
        self.lose = lose_once_from_env(role="netem")
        self.pending_cfg: list[wire.NetemConfig] = []
        self.last_stats = 0.0
        # realtime: the bus's clock (time.monotonic() s at its 0), set by `start`; and the lock of a
        # turn (the links, the bundles), which a hub's plant thread takes too (`take_states`)
        self._t0: float | None = None
        self._turn_lock = threading.Lock()
        # lockstep: step -> agent index -> its pose, held until the step closes; and (poses_in_process)
        # step -> the agents the plant served at it
        self._held: dict[int, dict[int, wire.Pose]] = {}
        self._served: dict[int, set[int]] = {}
        self.k = 0
        self.t = 0.0
        # the scenario's [[faults]] link entries, applied as the engine's ScheduledLinks does: before
        # the first pose published at a sample time >= t (lockstep: exactly; realtime: the newest step)
        self.faults = link_schedule(run.scenario)
        if self.bus.acoustic or any(self._makes_acoustic(text) for _, text in self.faults):
            self._subscribe_states()

    def _members(self, k: int) -> set[int]:
        """Lockstep: the agents (0-based) whose pose of step ``k`` to wait for: not left out by the
        plant's announcement in force at step k (a scheduled outage), and never lost with its token
        alive, or announced by the plant as a member again from a step <= k after its latest loss (a
        rejoined agent gets no state before that step, so it sends no pose)."""
        for _, payload in self.members_in.drain():
            m = self.members_dec.decode(payload)
            if m is None:
                continue
            for a, c in zip(m.members, m.departures or (0,) * len(m.members)):
                if 1 <= a <= self.n and c >= self.announced.get(a - 1, (-1, 0))[0]:
                    self.announced[a - 1] = (c, m.step)
            for a in range(self.n):  # left out: not served from m.step until an announcement names it
                win = self.excluded.setdefault(a, [])
                if a + 1 in m.members:
                    if win and win[-1][1] is None:
                        win[-1][1] = m.step
                elif not win or win[-1][1] is not None:
                    win.append([m.step, None])
        for role, ident, _ in self.live.departed[self._seen_departures:]:
            self._seen_departures += 1
            if role == "agent" and ident.isdigit() and 1 <= int(ident) <= self.n:
                self.departure_count[int(ident) - 1] += 1
        out = set()
        alive = self.live.agents()
        for a in range(self.n):
            if any(k0 <= k and (k1 is None or k < k1) for k0, k1 in self.excluded.get(a, ())):
                continue  # the plant serves it no state at step k (a scheduled outage, or lost)
            lost = self.departure_count[a]
            if lost == 0:
                if a + 1 in alive:
                    out.add(a)
                continue
            # once lost, the plant's announcement decides, not this node's view of the token: the plant
            # may see a returning token first and send that agent this step's state, and a step closed
            # without its pose would leave it waiting for a bundle that never comes (a deadlock); a new
            # loss counts one departure more than any announcement so far
            count, step = self.announced.get(a, (-1, 0))
            if count >= lost and step <= k:
                out.add(a)
        return out

    def _faults_due(self, *, sim_t: float, bus_t: float) -> None:
        """Apply the scheduled link faults due at simulated time ``sim_t`` (s), at bus time ``bus_t`` (s)."""
        while self.faults and self.faults[0][0] <= sim_t + 1e-9:
            at, text = self.faults.pop(0)
            self.bus.apply_update(text, t=bus_t)
            print(f"fleet netem: fault at t={at:g} s: {text}", file=sys.stderr, flush=True)

    def _subscribe_states(self) -> None:
        if self.state_sub is None:
            if self.poses_in_process:  # the plant hands them over (take_states): nothing to declare
                self.state_sub = True
            else:
                self.state_sub = self.s.declare_subscriber(keys.all_vessels(run=self.rid, leaf="state"), self.state_in)

    def take_states(self, step: int, states: list[wire.VesselState], *, again: bool = False) -> None:
        """(the plant's thread, ``poses_in_process``) The VesselStates of step ``step`` the plant has
        just published (every agent it serves at that step, maybe none), or sent again (``again``:
        some of them, their tau has not come). Each is its agent's pose of that step, ``wire.pose_of``
        its state: exactly what the agent sends on its tx key, which this node then does not read.
        An agent's pose is its vessel's measurement: taking it here skips a network leg (agent ->
        this process) without changing a message. In lockstep the agents served are the step's
        members (the plant decides who is in, as its Membership messages tell a netem node of its
        own), and a pose sent again is a repeat (its agent's bundle is sent again, as for a repeated
        pose). In realtime the poses enter the links at the wall time of the hand-over: the
        vessel's measurement goes out when it is made, as long as the plant serves the vessel; and
        each served agent's state goes out in the bundle of what its links deliver then (one message
        per agent and sample, `run_realtime`). Either way the turn runs here, in the plant's thread,
        under the turn lock (`_turn_lockstep`, `_turn_realtime`): no thread wakes per step to make
        the bundles."""
        wall = time.time()
        poses = [wire.pose_of(st, wall=wall) for st in states]
        if self.mode == "lockstep":  # the turn in this thread, in the order the plant calls (a pose sent
            # again must be taken before the next step closes): a thread wake-up less per step
            with self._turn_lock:
                self._turn_lockstep([("", p) for p in poses] if again else [("", (step, poses, states))])
            return
        if again:  # (the plant sends states again in lockstep only)
            for p in poses:
                self.tx_in.put("", p)
            return
        if self.state_sub is not None:  # the newest positions (acoustic)
            for st in states:
                self.state_in.put("", st)
        # realtime: the turn in this thread too, a thread wake-up and GIL hand-overs less per sample;
        # the netem thread keeps the deliveries that a link holds back (a delay): woken when any is
        # in flight, it waits for the earliest
        if self._t0 is None:  # (never here: start() has run, the plant waits for this node's token)
            self._t0 = time.monotonic()
        with self._turn_lock:
            self._turn_realtime([("", (step, poses, states))], now=time.monotonic() - self._t0)
            held = self.bus.next_arrival() is not None
        if held:
            self.tx_in.put("", None)

    def _makes_acoustic(self, text: str) -> bool:
        """Would the live update ``text`` make a link acoustic (while none is now)?"""
        if self.bus.acoustic:
            return False
        try:
            new = merge_update(self.bus.spec, text)
        except (SpecError, ValueError):
            return False
        return any(new.for_link(src=j + 1, dst=i + 1).acoustic is not None for (j, i) in self.bus.links)

    def _configs(self, *, step: int | None, t: float, positions_ok: bool = True) -> None:
        """Apply the due configs in order. ``positions_ok``: the true positions of this step are known;
        a config that would make a link acoustic before they are waits (and every config after it)."""
        for _, payload in self.cfg_in.drain():
            c = self.cfg_dec.decode(payload)
            if c is not None:
                self.pending_cfg.append(c)
        keep = []
        blocked = False
        for c in self.pending_cfg:
            if blocked:  # behind a config that waits for the positions: keep the order
                keep.append(c)
                continue
            if step is not None and c.apply_at_step is not None and c.apply_at_step > step:
                if self._makes_acoustic(c.spec):
                    self._subscribe_states()  # so that the positions are there at its step
                keep.append(c)
                continue
            if self._makes_acoustic(c.spec):
                self._subscribe_states()
                if not positions_ok:
                    keep.append(c)
                    blocked = True
                    continue
            try:
                self.bus.apply_update(c.spec, t=t)
                ack = wire.NetemAck(version=c.version, ok=True, applied_at_step=step, step=step or 0, t=t)
            except (SpecError, ValueError) as exc:
                ack = wire.NetemAck(version=c.version, ok=False, error=str(exc), step=step or 0, t=t)
            self.ack_pub.put(wire.encode(ack))
        self.pending_cfg = keep

    def _drain_states(self, *, lockstep: bool) -> None:
        """True positions from the plant's states: by step (lockstep) or the newest (realtime)."""
        for _, payload in self.state_in.drain(limit=None if lockstep else INGRESS_LIMIT):
            st = payload if isinstance(payload, wire.VesselState) else self.state_dec.decode(payload)
            if st is None or not 1 <= st.vessel <= self.n:
                continue
            pos = (st.eta[0], st.eta[1], st.eta[2])
            if lockstep:
                if st.step >= self.k:
                    self.states.setdefault(st.step, {})[st.vessel - 1] = pos
            else:
                self.positions[st.vessel - 1] = pos
                self.fresh.add(st.vessel - 1)

    def _positions_of_step(self, k: int) -> None:
        """Lockstep: set the links' positions to the states of step k (older ones where none came)."""
        got = self.states.pop(k, {})
        for i, pos in got.items():
            self.positions[i] = pos
        for old in [s for s in self.states if s < k]:
            del self.states[old]
        self.bus.set_positions(positions=self.positions)

    def _stats(self, *, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last_stats < STATS_PERIOD_S:
            return
        self.last_stats = now
        links = {name: wire.LinkStat(**st) for name, st in self.bus.stats().items()}
        self.stats_pub.put(wire.encode(wire.LinkStatsMsg(
            step=self.k, t=max(0.0, self.t), links=links, spec=spec_text(self.bus.spec),
            dropped_messages=self.tx_dec.dropped + self.cfg_dec.dropped + self.state_dec.dropped,
            shed_messages=self.tx_in.shed)))

    def start(self) -> bool:
        ok = wait_matching(self.rx_pubs, timeout=self.opts.start_timeout, stop=self.stop)
        self._t0 = time.monotonic()  # (before the token: a hub's plant starts when it sees it)
        self.s.liveliness().declare_token(keys.liveliness(run=self.rid, role="netem", ident=0))
        return ok

    def _bundle(self, dst: int, step: int, t: float) -> None:
        poses = tuple(d.payload[2] for d in self.bus.deliver(dst=dst, t=t))
        state = self.step_states.get(step, {}).get(dst) if self.poses_in_process else None
        payload = wire.encode(wire.PoseBundle(dst=dst + 1, step=step, t=t, poses=poses, state=state))
        self.sent_bundles[dst] = (step, payload)
        if self.lose.pending and self.lose.take(f"bundle{dst + 1}", step):
            return
        self.rx_pubs[dst].put(payload)

    def _late_member(self, a: int, step: int) -> None:
        """Lockstep: a pose of a step this node closed without agent ``a``. The plant took the agent
        back at that step (a rejoin after a crash or a freeze) and announced it, but the other agents'
        poses of the step came here before the announcement (they travel by other paths). Their
        poses of that step are delivered; ``a`` gets an empty bundle for it, so it answers and the
        barrier moves on (seen: a restarted agent waiting for that bundle, the plant for its tau, for
        good). An unscheduled rejoin is not exact anyway; ``a`` is a member from the next step."""
        if not self.late_members:
            print(f"fleet netem: agent {a + 1}'s pose of step {step} came after the step was closed without it "
                  "(taken back by the plant before its announcement came here): an empty bundle for it",
                  file=sys.stderr, flush=True)
        self.late_members += 1
        payload = wire.encode(wire.PoseBundle(dst=a + 1, step=step, t=step * self.run.h, poses=()))
        self.sent_bundles[a] = (step, payload)
        self.rx_pubs[a].put(payload)

    def run_lockstep(self) -> int:
        """The lockstep loop: a turn per batch of what came (`_turn_lockstep`). In a hub the plant's
        thread runs the turns itself (`take_states`) and this loop only keeps the statistics going."""
        while not self.stop:
            item = self.tx_in.get(timeout=0.05)
            items = ([item] if item is not None else []) + self.tx_in.drain()
            with self._turn_lock:
                self._turn_lockstep(items)
        self._stats(force=True)
        return 0

    def _turn_lockstep(self, items: list) -> None:
        """Lockstep: take ``items`` ((key, payload) of the tx inbox: a Pose's bytes, a hub's Pose or
        (step, poses, states)), then close every step whose poses (and, for acoustic links, true
        positions) are all here: its links deliver and each member gets its bundle. Under the turn lock."""
        h = self.run.h
        held, served = self._held, self._served
        for _, payload in items:
            if isinstance(payload, tuple):  # in process (take_states): a step, its served agents' poses
                step, poses, states = payload
                served[step] = {p.src - 1 for p in poses}
                held[step] = {p.src - 1: p for p in poses}
                self.step_states[step] = {st.vessel - 1: st for st in states}
                if self.state_sub is not None and step >= self.k:  # true positions (acoustic links)
                    self.states[step] = {st.vessel - 1: (st.eta[0], st.eta[1], st.eta[2]) for st in states}
                continue
            p = payload if isinstance(payload, wire.Pose) else self.tx_dec.decode(payload)
            if p is None or not 1 <= p.src <= self.n:
                continue
            if p.step >= self.k:
                held.setdefault(p.step, {})[p.src - 1] = p
            elif (sent := self.sent_bundles.get(p.src - 1)) is not None and sent[0] == p.step:
                # a pose repeated for a step already delivered: the agent never got its bundle (lost)
                self.rx_pubs[p.src - 1].put(sent[1])
                self.repeats += 1
            else:
                self._late_member(p.src - 1, p.step)
        self._drain_states(lockstep=True)
        while not self.stop:
            got = held.get(self.k, {})
            if self.poses_in_process:
                if self.k not in served:
                    break
                live = served.pop(self.k)  # maybe none: every agent lost, the plant steps on
            else:
                live = self._members(self.k)
                if not live or not live <= set(got):
                    break
            have = self.state_sub is not None and live <= set(self.states.get(self.k, {}))
            if self.state_sub is not None and not have:
                self._drain_states(lockstep=True)  # the plant published them before the agents answered
                have = live <= set(self.states.get(self.k, {}))
                if not have and not self._give_up_waiting_for_states():
                    if self.poses_in_process:
                        served[self.k] = live  # still this step's members when it closes
                    break
            self.state_wait_since = None
            t = self.k * h
            self.t = t
            if self.state_sub is not None:
                self._positions_of_step(self.k)
            self._configs(step=self.k, t=t, positions_ok=have)
            self._faults_due(sim_t=t, bus_t=t)
            for src in sorted(got):
                p = got[src]
                self.bus.publish(src=src, t=p.t, payload=(None, None, p))  # (a bundle carries the Pose)
            for dst in sorted(live):
                self._bundle(dst, self.k, t)
            held.pop(self.k, None)
            self.step_states.pop(self.k, None)
            self.k += 1
            if self.k == self.run.steps:
                self._stats(force=True)
        self._stats()

    def _give_up_waiting_for_states(self) -> bool:
        """Lockstep: true (carry on with the last known positions, and say so) after STATE_WAIT_S
        without the plant's states of a step whose poses are all here; never a stall."""
        now = time.monotonic()
        if self.state_wait_since is None:
            self.state_wait_since = now
            return False
        if now - self.state_wait_since < STATE_WAIT_S:
            return False
        print(f"fleet netem: no plant state of step {self.k} after {STATE_WAIT_S:.0f} s: acoustic links use the "
              "last known positions for it", file=sys.stderr)
        return True

    def run_realtime(self) -> int:
        """The realtime loop: each turn takes the poses that came (or, in a hub, the plant's states
        handed over), delivers what the links let through by now, and sleeps until the earliest
        message a link holds back (IDLE_WAIT_S at most: configs, statistics; HUB_IDLE_WAIT_S in a hub)."""
        if self._t0 is None:
            self._t0 = time.monotonic()
        t0 = self._t0
        idle = HUB_IDLE_WAIT_S if self.poses_in_process else IDLE_WAIT_S
        while not self.stop:
            with self._turn_lock:
                nxt = self.bus.next_arrival()
            now = time.monotonic() - t0
            timeout = idle if nxt is None else min(idle, max(0.0, nxt - now))
            item = self.tx_in.get(timeout=timeout)
            items = ([item] if item is not None else []) + self.tx_in.drain(limit=INGRESS_LIMIT)
            if len(items) > INGRESS_LIMIT:  # (the one taken before the drain)
                self.tx_in.shed += 1
                del items[0]
            with self._turn_lock:
                self._turn_realtime(items, now=time.monotonic() - t0)
        self._stats(force=True)
        return 0

    def _turn_realtime(self, items: list, *, now: float) -> None:
        """One realtime turn at bus time ``now`` (s): ``items`` are (key, payload) of the tx inbox,
        a payload a Pose's bytes, a hub's (step, poses, states) or None (a wake-up). Under the turn lock."""
        self.t = now
        if self.state_sub is not None:
            self._drain_states(lockstep=False)
            self.bus.set_positions(positions=self.positions)
        served: list[wire.VesselState] = []  # the hub's agents' states handed over since the last turn
        for _, payload in items:
            if payload is None:
                continue
            if isinstance(payload, tuple):  # (step, poses, states) from the plant (take_states)
                batch = payload[1]
                served.extend(st for st in payload[2] if 1 <= st.vessel <= self.n)
            else:
                p = payload if isinstance(payload, wire.Pose) else self.tx_dec.decode(payload)
                batch = [] if p is None else [p]
            for p in batch:
                if 1 <= p.src <= self.n:
                    self.k = max(self.k, p.step)
                    self._faults_due(sim_t=self.k * self.run.h, bus_t=now)
                    self.bus.publish(src=p.src - 1, t=now, payload=(None, None, p))
        positions_ok = self.state_sub is not None and {a - 1 for a in self.live.agents()} <= self.fresh
        self._configs(step=None, t=now, positions_ok=positions_ok)
        for st in served:  # every state its own bundle (two of one agent if this turn came late:
            dst = st.vessel - 1  # the agent, not this node, keeps the newest, as from the plant's key)
            poses = tuple(d.payload[2] for d in self.bus.deliver(dst=dst, t=now))
            self.rx_pubs[dst].put(wire.encode(wire.PoseBundle(dst=st.vessel, step=st.step, t=st.t, poses=poses,
                                                              state=st)))
        bundled = {st.vessel - 1 for st in served}  # (their links have delivered everything due by now)
        for dst in range(self.n):
            if dst in bundled:
                continue
            ds = self.bus.deliver(dst=dst, t=now)
            if ds:
                poses = tuple(d.payload[2] for d in ds)
                self.rx_pubs[dst].put(wire.encode(wire.PoseBundle(
                    dst=dst + 1, step=max(p.step for p in poses), t=max(p.t for p in poses), poses=poses)))
        self._stats()


def main(argv: list[str] | None = None) -> int:
    p = node_parser("fleet netem", "The netem node: per-link delay, jitter, loss, ... between agents.")
    args = p.parse_args(argv)
    stop = StopFlag()
    dump_stacks_on_signal()  # the launcher asks for the stacks of a node that does not stop
    try:
        run = run_spec_from_args(args)
        spec = netem_from_args(run, args.netem)
    except (ScenarioError, ValueError) as exc:
        print(f"fleet netem: {exc}", file=sys.stderr)
        return 2
    with open_session(config_from_args(args)) as s:
        node = NetemNode(s, run, NodeOptions.from_args(args), stop, spec)
        node.start()
        rc = node.run_lockstep() if node.mode == "lockstep" else node.run_realtime()
        if node.tx_in.shed:
            print(f"fleet netem: behind real time: {node.tx_in.shed} pose(s) shed unread (backlog past "
                  f"{INGRESS_LIMIT}, oldest first)", file=sys.stderr, flush=True)
        if node.repeats or node.late_members:
            print(f"fleet netem: {node.repeats} bundle(s) sent again for repeated poses, {node.late_members} "
                  "empty bundle(s) for poses of steps closed without their agent", file=sys.stderr, flush=True)
        return rc


if __name__ == "__main__":
    sys.exit(main())
