"""A small fake fleet for the viewer's tests: plausible traffic over real zenoh, no dynamics.

    python tests/browser/fake_fleet.py --connect tcp/127.0.0.1:PORT --run RUN --scenario FILE

It publishes, under fleet/<run>/, what the real nodes publish for the viewer: VesselState per vessel
(each vessel relaxes towards its slot eta^d(t) + h_i with a 1 s time constant, so the shape follows
the formation), Telemetry (20 Hz, with the formation version it applied), Clock, LinkStatsMsg (5 Hz;
a cut link or a lossy one counts drops), and liveliness tokens (plant/0, agent/i, netem/0). It applies
Formation messages (newer versions only), answers NetemConfig with NetemAck (the spec is checked and
merged with the project's own netem parser, so a bad one gets ok=False), obeys pause/resume/reset.

Everything it receives is printed on stdout as one JSON object per line, so a test can assert what
was (and was not) published: {"event": "formation"|"netem_config"|"command", ...}. The first line
is ``fake fleet ready run=<run>``. SIGTERM/SIGINT: clean exit (sessions closed).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fleet.transport import keys, wire  # noqa: E402
from fleet.foundation.formation import slot_offsets  # noqa: E402
from fleet.run.scenario import load_scenario  # noqa: E402
from fleet.transport.session import add_zenoh_args, config_from_args, open_session  # noqa: E402


def emit(obj: dict) -> None:
    print(json.dumps(obj), flush=True)


class FakeFleet:
    def __init__(self, session, args) -> None:
        self.s = session
        self.run = args.run
        sc = load_scenario(args.scenario)
        self.sc = sc
        self.n = sc.n
        self.adj = sc.adjacency
        self.edges = [(i + 1, j + 1) for i, j in sc.edges]
        self.links = [(a, b) for i, j in self.edges for a, b in ((i, j), (j, i))]
        self.delta = sc.delta.copy()
        self.h = slot_offsets(delta=self.delta, adjacency=self.adj)
        self.version = 0
        self.rate = args.rate
        self.t = 0.0
        self.step = 0
        self.paused = False
        self.eta0 = sc.eta0.copy()
        self.eta = sc.eta0.copy()
        self.tau = np.zeros((self.n, 6))
        self.lock = threading.Lock()
        self.rng = np.random.default_rng(1)
        self.counts = {lk: [0, 0, 0] for lk in self.links}  # sent, delivered, dropped
        self.link_state = {lk: (0.0, 0.0, False) for lk in self.links}  # delay ms, loss, cut
        try:
            from netem.spec import NetemSpec

            self.spec = NetemSpec()
        except Exception:  # pragma: no cover
            self.spec = None
        r = self.run
        self.state_pubs = [session.declare_publisher(keys.plant_state(run=r, vessel=i)) for i in range(1, self.n + 1)]
        self.tel_pubs = [session.declare_publisher(keys.telemetry(run=r, vessel=i)) for i in range(1, self.n + 1)]
        self.clock_pub = session.declare_publisher(keys.clock(run=r))
        self.stats_pub = session.declare_publisher(keys.link_stats(run=r))
        self.ack_pub = session.declare_publisher(keys.netem_ack(run=r))
        self.inbox = wire.FifoInbox()
        for k in (keys.formation(run=r), keys.netem_config(run=r), keys.command(run=r)):
            session.declare_subscriber(k, self.inbox)
        self.dec = wire.Decoder(wire.Formation, wire.NetemConfig, wire.Command)
        lv = session.liveliness()
        lv.declare_token(keys.liveliness(run=r, role="plant", ident=0))
        lv.declare_token(keys.liveliness(run=r, role="netem", ident=0))
        for i in range(1, self.n + 1):
            lv.declare_token(keys.liveliness(run=r, role="agent", ident=i))

    # ------------------------------------------------------------------ requests

    def handle(self, key: str, payload: bytes) -> None:
        m = self.dec.decode(payload)
        if m is None:
            emit({"event": "malformed", "key": key})
            return
        if isinstance(m, wire.Formation):
            emit({"event": "formation", "version": m.version, "reference": m.reference,
                  "edges": [[i, j, list(d)] for i, j, d in m.edges], "offsets": [[i, list(h)] for i, h in m.offsets]})
            if m.version > self.version:
                d = np.zeros_like(self.delta)
                for i, j, vec in m.edges:
                    d[i - 1, j - 1] = vec
                    d[j - 1, i - 1] = -np.asarray(vec)
                self.delta = d
                self.h = np.zeros((self.n, 6))
                for i, h in m.offsets:
                    self.h[i - 1] = h
                self.version = m.version
        elif isinstance(m, wire.NetemConfig):
            emit({"event": "netem_config", "version": m.version, "spec": m.spec})
            ok, err = True, None
            if self.spec is not None:
                try:
                    from fleet.run.linkbus import merge_update

                    new = merge_update(self.spec, m.spec)
                    new.check_vessels(n_vessels=self.n)
                    self.spec = new
                    for a, b in self.links:
                        ls = new.for_link(src=a, dst=b)
                        loss = getattr(ls.loss, "probability", 0.0) if ls.loss is not None else 0.0
                        self.link_state[(a, b)] = (ls.delay_s * 1e3, loss, ls.cut)
                except ValueError as exc:
                    ok, err = False, str(exc)
            self.ack_pub.put(wire.encode(wire.NetemAck(version=m.version, ok=ok, error=err, step=self.step, t=self.t)))
        elif isinstance(m, wire.Command):
            emit({"event": "command", "name": m.name, "args": dict(m.args)})
            if m.name == "pause":
                self.paused = True
            elif m.name == "resume":
                self.paused = False
            elif m.name == "reset":
                self.eta = self.eta0.copy()
                self.t = 0.0
                self.step = 0

    # ------------------------------------------------------------------ traffic

    def spec_text(self) -> str:
        if self.spec is None:
            return ""
        from netem.spec import format_link_spec

        parts = [f"*: {format_link_spec(self.spec.default)}"]
        parts += [f"{i}->{j}: {format_link_spec(s)}" for (i, j), s in self.spec.links.items()]
        return "; ".join(parts)

    def tick(self, dt: float, k: int) -> None:
        for key, payload in self.inbox.drain():
            self.handle(key, payload)
        if not self.paused:
            self.t += dt
            self.step += 1
            ref = self.sc.trajectory(self.t)
            target = ref[0][None, :] + self.h
            err = target - self.eta
            self.eta = self.eta + (dt / 1.0) * err + ref[1][None, :] * dt
            self.eta[:, 3:] = 0.0
            vel = ref[1][:3]
            self.eta[:, 5] = math.atan2(vel[1], vel[0])
            self.tau = 30.0 * err
        wall = time.time()
        for i in range(self.n):
            self.state_pubs[i].put(wire.encode(wire.VesselState(
                vessel=i + 1, step=self.step, t=self.t, eta=wire.vec(self.eta[i]), nu=(0.0,) * 6,
                eta_meas=wire.vec(self.eta[i]), nu_meas=(0.0,) * 6, paused=self.paused)))
        # links: every tick each directed link carries one pose
        for lk in self.links:
            delay, loss, cut = self.link_state[lk]
            c = self.counts[lk]
            c[0] += 1
            if cut or self.rng.random() < loss:
                c[2] += 1
            else:
                c[1] += 1
        if k % max(1, int(self.rate / 20)) == 0:
            target = self.sc.trajectory(self.t)[0][None, :] + self.h
            for i in range(self.n):
                e = target[i] - self.eta[i]
                self.tel_pubs[i].put(wire.encode(wire.Telemetry(
                    vessel=i + 1, step=self.step, t=self.t, e=wire.vec(e), z=wire.vec(e), v_tilde=(0.0,) * 6,
                    theta=(0.02,) * 24, vartheta=(0.0,) * 6, tau=wire.vec(self.tau[i]),
                    formation_version=self.version, controller="fake", dropped=0,
                    neighbour_ages={j: 0.01 for j in range(1, self.n + 1) if self.adj[i, j - 1] > 0},
                    active=tuple(j for j in range(1, self.n + 1) if self.adj[i, j - 1] > 0),
                    period_jitter_ms=0.1)))
            self.clock_pub.put(wire.encode(wire.Clock(step=self.step, t=self.t, wall=wall, mode="realtime",
                                                      paused=self.paused)))
        if k % max(1, int(self.rate / 5)) == 0:
            links = {}
            for (a, b), (sent, deliv, drop) in self.counts.items():
                delay = self.link_state[(a, b)][0]
                links[f"{a}->{b}"] = wire.LinkStat(sent=sent, delivered=deliv, dropped=drop,
                                                   delay_mean_ms=delay + 0.2 if deliv else None)
            self.stats_pub.put(wire.encode(wire.LinkStatsMsg(step=self.step, t=self.t, links=links,
                                                             spec=self.spec_text())))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="fake fleet for viewer tests")
    p.add_argument("--run", required=True)
    p.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    p.add_argument("--rate", type=float, default=50.0)
    add_zenoh_args(p)
    args = p.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with open_session(config_from_args(args)) as s:
        fleet = FakeFleet(s, args)
        print(f"fake fleet ready run={args.run}", flush=True)
        dt = 1.0 / args.rate
        nxt = time.monotonic()
        k = 0
        while not stop.is_set():
            fleet.tick(dt, k)
            k += 1
            nxt += dt
            stop.wait(max(0.0, nxt - time.monotonic()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
