"""The fleet's links: one seeded `netem.link.Link` per directed graph edge, in sim or wall time.

Used by the single-process engine (sim time) and the netem node (sim time in lockstep, wall time in
realtime), so both carry poses through the same link model. Vessel indices are 0-based here and
1-based in specs and messages ("i->j").

Live updates (`apply_update`): a text of tc-netem clauses; a clause `i->j: words` replaces that link's
spec, a clause `*: words` (or words with no selector) sets the default for every link AND clears the
per-link overrides (so "all links" means all of them). Messages already in flight keep their schedule.

Acoustic links (`acoustic ...` in a spec) need the TRUE positions of the vessels: the owner calls
`set_positions` with every vessel's true (x, y, z) (m) of the current sample before publishing
(the engine with its true state, the netem node with the plant's VesselState.eta of the same step),
and each acoustic link gets the sender-receiver distance at the send time. Until the first call
the positions are the ones given to the constructor (the scenario's eta0), or none: publishing on an
acoustic link without positions raises ValueError.

Shared medium (`acoustic ... medium shared`): the bus keeps, per receiver, the reception intervals of
the shared-medium packets heading to it (first bit to last bit, decoded or not, within range); a new
one that overlaps a reception from ANOTHER sender collides, and both packets are lost (revoked from
their links: counted as dropped, never delivered). No capture effect, no carrier sensing, no
half-duplex: a pure collision channel (ALOHA-like). The outcome does not depend on the order in which
the senders of one sample publish (a collision removes both), and a packet can only collide with
one sent before it is due, so the engine and the netem node (both drive this bus) agree exactly.
"""

from __future__ import annotations

import math
import re
from typing import Any, NamedTuple

import numpy as np

from netem.link import Link, link_seed
from netem.spec import NetemSpec, parse_netem_spec


class Delivered(NamedTuple):
    """A pose as it reaches its receiver (sim or wall seconds). A NamedTuple, as `netem.link.Delivery`
    is: one is made per delivered copy, and a frozen dataclass's ``__init__`` (``object.__setattr__``
    per field) was a tenth of a hub's netem thread with 16 agents."""

    src: int
    t_sent: float
    t_arrival: float
    payload: Any
    duplicate: bool

    @property
    def eta(self) -> np.ndarray:
        return self.payload[0]

    @property
    def nu(self) -> np.ndarray:
        return self.payload[1]


def merge_update(base: NetemSpec, text: str) -> NetemSpec:
    """`base` with the clauses of `text` applied (see the module docstring). Raises SpecError."""
    upd = parse_netem_spec(text)
    has_default = any(
        c.strip() and (":" not in c or c.partition(":")[0].strip() == "*") for c in re.split(r"[;\n]", text)
    )
    if has_default:
        return NetemSpec(default=upd.default, links=dict(upd.links))
    links = dict(base.links)
    links.update(upd.links)
    return NetemSpec(default=base.default, links=links)


class LinkBus:
    """Directed links j -> i for every graph edge (a_ij > 0), each seeded from (seed, j, i)."""

    def __init__(self, *, spec: NetemSpec | None, n: int, adjacency: np.ndarray, seed: int,
                 positions: np.ndarray | None = None) -> None:
        self.n = n
        #: every vessel's true (x, y, z) (m) as tuples of floats, for acoustic links; None until known
        self.positions: list[tuple[float, float, float]] | None = None
        if positions is not None:
            self.set_positions(positions=positions)
        self.spec = spec if spec is not None else NetemSpec()
        self.spec.check_vessels(n_vessels=n)
        self.seed = int(seed)
        adj = np.asarray(adjacency)
        #: senders of each receiver, in index order
        self.sources = [[j for j in range(n) if adj[i, j] > 0 or adj[j, i] > 0] for i in range(n)]
        #: receivers of each sender
        self.targets = [[i for i in range(n) if j in self.sources[i]] for j in range(n)]
        self.links: dict[tuple[int, int], Link] = {}
        #: shared-medium receptions per receiver: [first bit, last bit, src, ticket or None]
        self._rx: list[list[tuple[float, float, int, int | None]]] = [[] for _ in range(n)]
        #: shared-medium collisions per receiver (0-based), each counted once per packet lost to it
        self.collisions = [0] * n
        for i in range(n):
            for j in self.sources[i]:
                self.links[(j, i)] = Link(
                    self.spec.for_link(src=j + 1, dst=i + 1), seed=link_seed(run_seed=self.seed, src=j + 1, dst=i + 1)
                )

    def set_positions(self, *, positions) -> None:
        """Every vessel's TRUE position (N x >= 3, m; only x, y, z are used) for the acoustic links."""
        pos = [(float(p[0]), float(p[1]), float(p[2])) for p in positions]
        if len(pos) != self.n:
            raise ValueError(f"positions: expected {self.n} vessels, got {len(pos)}")
        self.positions = pos

    def distance(self, *, src: int, dst: int) -> float:
        """True distance (m) between vessels src and dst (0-based) at the last `set_positions`."""
        if self.positions is None:
            raise ValueError("acoustic links need the vessels' true positions: call set_positions first")
        return math.dist(self.positions[src], self.positions[dst])

    @property
    def acoustic(self) -> bool:
        """True when some link is acoustic now."""
        return any(lk.is_acoustic for lk in self.links.values())

    def publish(self, *, src: int, t: float, payload: Any = None, eta=None, nu=None, step: int = 0,
                size_bytes: int = 128) -> None:
        """Vessel `src` sends one pose at time t (s) to every neighbour (payload, or (eta, nu) copies)."""
        if payload is None:
            payload = (np.array(eta, dtype=float), np.array(nu, dtype=float))
        for i in self.targets[src]:
            lk = self.links[(src, i)]
            if lk.is_acoustic:
                lk.send(t=t, payload=payload, size_bytes=size_bytes, distance_m=self.distance(src=src, dst=i))
                rx = lk.take_receptions()
                if rx:
                    self._collide(src=src, dst=i, t=t, receptions=rx)
            else:
                lk.send(t=t, payload=payload, size_bytes=size_bytes)

    def _collide(self, *, src: int, dst: int, t: float, receptions) -> None:
        """Shared medium: new receptions at `dst` against those of other senders (module docstring)."""
        log = self._rx[dst]
        if log:  # a reception that ended by t cannot overlap one that starts at or after t
            log[:] = [e for e in log if e[1] > t]
        for start, end, ticket in receptions:
            hit = False
            for k, (s0, e0, other, tk) in enumerate(log):
                if other != src and s0 < end and start < e0:
                    hit = True
                    if tk is not None and self.links[(other, dst)].revoke(tk):
                        self.collisions[dst] += 1
            if hit and ticket is not None and self.links[(src, dst)].revoke(ticket):
                self.collisions[dst] += 1
            log.append((start, end, src, ticket))

    def deliver(self, *, dst: int, t: float) -> list[Delivered]:
        """Everything that reached `dst` by time t (s), by sender index then arrival order."""
        out: list[Delivered] = []
        for j in self.sources[dst]:
            for d in self.links[(j, dst)].deliver(t=t):
                out.append(Delivered(src=j, t_sent=d.t_sent, t_arrival=d.t_arrival, payload=d.payload,
                                     duplicate=d.duplicate))
        return out

    def next_arrival(self) -> float | None:
        """Earliest pending arrival time over all links (s), None if nothing is in flight."""
        times = [a for a in (lk.next_arrival() for lk in self.links.values()) if a is not None]
        return min(times) if times else None

    def set_spec(self, spec: NetemSpec, *, t: float) -> None:
        """Replace the whole fleet spec at time t (links keep their RNG streams and queues)."""
        spec.check_vessels(n_vessels=self.n)
        self.spec = spec
        for (j, i), lk in self.links.items():
            new = spec.for_link(src=j + 1, dst=i + 1)
            if new != lk.spec:
                lk.set_spec(new, t=t)

    def apply_update(self, text: str, *, t: float) -> NetemSpec:
        """Apply a live update (module docstring); returns the new fleet spec. Raises SpecError
        (nothing changes) on a bad spec."""
        new = merge_update(self.spec, text)
        new.check_vessels(n_vessels=self.n)
        self.set_spec(new, t=t)
        return new

    def stats(self) -> dict[str, dict]:
        """Per directed link "i->j" (1-based): the link's statistics as a dict."""
        return {f"{j + 1}->{i + 1}": lk.stats.as_dict() for (j, i), lk in sorted(self.links.items())}


# timed link changes for the engine (no engine change needed)


class ScheduledLinks:
    """A `LinkBus` whose spec changes at given sim times, for `fleet.run.engine.simulate(links=...)`
    (`fleet.run.runspec.engine_links` builds one for a scenario's [[faults]] link entries).

    schedule: [(t, text), ...], each text a live update as `LinkBus.apply_update` takes it
    ("2<->3: cut" replaces that link's spec; "*: delay 20ms" sets every link and clears overrides).
    An update at time t takes effect before the first pose published at a sample time >= t (the same
    "defined step" as a lockstep live change). Messages in flight keep their schedule.
    """

    def __init__(self, bus, schedule: list[tuple[float, str]]) -> None:
        self.bus = bus
        self.pending = sorted(schedule, key=lambda p: p[0])
        self.applied: list[tuple[float, float, str]] = []
        """(scheduled t, sample t it took effect, text)"""

    def _advance(self, t: float) -> None:
        while self.pending and self.pending[0][0] <= t + 1e-9:
            ts, text = self.pending.pop(0)
            self.bus.apply_update(text, t=t)
            self.applied.append((ts, t, text))

    def publish(self, *, src: int, t: float, **kw) -> None:
        self._advance(t)
        self.bus.publish(src=src, t=t, **kw)

    def deliver(self, *, dst: int, t: float):
        self._advance(t)
        return self.bus.deliver(dst=dst, t=t)

    def __getattr__(self, name: str):
        return getattr(self.bus, name)
