"""The one owner of the wire format.

Every message is a frozen ``msgspec.Struct`` encoded with MessagePack as a *tagged array*
(``array_like=True, tag=True``): ``[tag, v, field1, field2, ...]``. The tag is the class name
(``"Pose"``, ``"VesselState"``, ...), so a valid payload of another message type is rejected at
decode time even if its shape happened to match. ``v`` is the wire format version
(:data:`WIRE_VERSION`); every message also carries ``step`` (step index) and ``t`` (sim time, s)
where it makes sense.

Arrays (eta, nu, tau, theta, ...) travel as fixed-length msgpack arrays of float64, typed as
``tuple[Finite, ...]`` of exact length. Measured here (msgspec 0.23, Python 3.11, one Pose):

=============================================  =========
strict decode of a Pose                        us / msg
=============================================  =========
tuple[float x6] + finite Meta (chosen)          0.34
tuple[float x6] + Python ``math.isfinite`` loop 0.64
48-byte float64 blobs + ``np.frombuffer`` +     2.69
``np.isfinite``
=============================================  =========

msgspec checks the length and the finiteness (``Meta(ge=-max, le=max)`` rejects NaN and +-inf)
inside its C decoder, so validation costs almost nothing; raw bytes would need two numpy calls per
array afterwards, which dominate at this size. (Encoding from ``ndarray.tolist()`` costs ~0.5 us
vs ~0.3 us from ``tobytes()``; decode is the hot side: every message is decoded by every receiver.)
The payload is a bit bigger (127 vs 117 bytes for a Pose), irrelevant on loopback. Use
:func:`vec` to turn a numpy array into a wire tuple and ``np.asarray(msg.eta)`` the other way.

Decoding never raises: :class:`Decoder` returns ``None`` for anything malformed and counts it
(``decoder.dropped`` and ``decoder.reasons``, a Counter of reason strings: ``"not-bytes"``,
``"malformed"``, ``"truncated"``, ``"wrong-type"``, ``"version"``, ``"nonfinite"``,
``"schema"``).

:class:`Inbox` is the hand-off from zenoh callbacks (which must not compute) to a node's own loop.
"""

from __future__ import annotations

import math
import sys
import threading
from collections import Counter, deque
from typing import Annotated, Any, Generic, Literal, TypeVar, Union

import msgspec

from fleet.transport.wake import Fifo, Wake

try:  # zenoh.ZBytes has no buffer protocol: Decoder converts it (zenoh is a dependency anyway)
    from zenoh import ZBytes as _ZBytes
except Exception:  # pragma: no cover - wire must stay importable without zenoh
    _ZBytes = None

__all__ = [
    "WIRE_VERSION",
    "Finite",
    "Vec6",
    "Vec24",
    "Msg",
    "VesselState",
    "Pose",
    "pose_of",
    "PoseBundle",
    "Control",
    "Telemetry",
    "Formation",
    "NetemConfig",
    "NetemAck",
    "LinkStat",
    "LinkStatsMsg",
    "Command",
    "COMMAND_NAMES",
    "Clock",
    "Hello",
    "Ready",
    "RunInfo",
    "MAX_TEXT",
    "MESSAGE_TYPES",
    "encode",
    "vec",
    "Decoder",
    "AnyDecoder",
    "Inbox",
    "LatestInbox",
    "FifoInbox",
    "CountingInbox",
]

WIRE_VERSION = 1

_MAX = sys.float_info.max
#: a finite float64 (NaN and +-inf are rejected by the decoder)
Finite = Annotated[float, msgspec.Meta(ge=-_MAX, le=_MAX)]
#: a finite non-negative float64
NonNegFinite = Annotated[float, msgspec.Meta(ge=0.0, le=_MAX)]
Vec6 = tuple[Finite, Finite, Finite, Finite, Finite, Finite]
Vec24 = tuple[(Finite,) * 24]  # type: ignore[misc]
#: vessel ids are 1-based
VesselId = Annotated[int, msgspec.Meta(ge=1)]
NonNegInt = Annotated[int, msgspec.Meta(ge=0)]
Step = Annotated[int, msgspec.Meta(ge=0)]
LinkName = Annotated[str, msgspec.Meta(pattern=r"^[1-9][0-9]*->[1-9][0-9]*$")]
#: longest text field of a message (characters): a scenario file is at most this many bytes
#: (fleet.run.scenario.MAX_FILE_BYTES; tests/test_wire.py checks the two agree)
MAX_TEXT = 1 << 20
Text = Annotated[str, msgspec.Meta(max_length=MAX_TEXT)]
#: a short name (a controller, a case, a file path)
Name = Annotated[str, msgspec.Meta(max_length=4096)]
PositiveFinite = Annotated[float, msgspec.Meta(gt=0.0, le=_MAX)]
Seed = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]


class Msg(msgspec.Struct, frozen=True, array_like=True, tag=True, kw_only=True):
    """Base of every wire message: ``v`` is the wire format version."""

    v: int = WIRE_VERSION


class VesselState(Msg, frozen=True, kw_only=True):
    """Plant -> agents/viewer (``keys.plant_state``): true and measured state of one vessel."""

    vessel: VesselId
    step: Step
    t: Finite
    eta: Vec6
    nu: Vec6
    eta_meas: Vec6
    nu_meas: Vec6
    paused: bool = False
    wall: Finite = 0.0
    """the plant's wall clock (time.time(), s) at publication: for latency figures on one host"""


class Pose(Msg, frozen=True, kw_only=True):
    """Agent -> netem (``keys.pose_tx``): what agent ``src`` tells its neighbours."""

    src: VesselId
    step: Step
    t: Finite
    seq: NonNegInt
    eta: Vec6
    nu: Vec6
    wall: NonNegFinite = 0.0
    """the sender's wall clock (time.time(), s) at publication, 0 = unknown: the receiver's one-way
    delay of link src->dst is its own clock minus this (hosts must share a clock: one machine, or
    NTP/PTP-synchronised machines)"""
    plant_wall: NonNegFinite = 0.0
    """the plant's wall stamp (VesselState.wall) of the state this pose was measured from"""


def pose_of(state: VesselState, *, wall: float) -> Pose:
    """The Pose an agent sends for ``state``, its vessel's sample: its measurement (``eta_meas``,
    ``nu_meas``), stamped with the sender's wall clock ``wall`` (time.time(), s). The one
    definition of what an agent tells its neighbours: the agent node builds its pose with it, and
    so does a hub's plant when it hands the netem node the poses of its step in process
    (`fleet.nodes.hub`): the two are the same message by construction."""
    return Pose(src=state.vessel, step=state.step, t=state.t, seq=state.step, eta=state.eta_meas, nu=state.nu_meas,
                wall=wall, plant_wall=max(0.0, state.wall))


class PoseBundle(Msg, frozen=True, kw_only=True):
    """Netem -> agent ``dst`` (``keys.pose_rx``): the poses delivered by sim time ``t``.

    In lockstep an empty ``poses`` is a barrier: "nothing arrived for step ``step``".
    """

    dst: VesselId
    step: Step
    t: Finite
    poses: tuple[Pose, ...] = ()
    state: VesselState | None = None
    """a hub's lockstep bundle (`fleet.nodes.hub`): also the VesselState of ``dst`` at ``step``, the
    same message the plant publishes on ``keys.plant_state``, so that an agent's one input of a step
    is one message (None: from a netem node of its own, whose agents read the plant's key)"""


class Control(Msg, frozen=True, kw_only=True):
    """Agent -> plant (``keys.control``): the control input of ``vessel`` for ``step``."""

    vessel: VesselId
    step: Step
    t: Finite
    tau: Vec6
    formation_version: NonNegInt = 0
    v_hat: Vec6 | None = None
    """the agent's observer state (for the run's recorded metrics)"""


class Telemetry(Msg, frozen=True, kw_only=True):
    """Agent -> viewer/logger (``keys.telemetry``): the controller's internal signals."""

    vessel: VesselId
    step: Step
    t: Finite
    e: Vec6
    z: Vec6
    v_tilde: Vec6
    theta: Vec24
    vartheta: Vec6
    tau: Vec6
    formation_version: NonNegInt = 0
    neighbour_ages: dict[VesselId, NonNegFinite] = {}
    active: tuple[VesselId, ...] = ()
    controller: str = ""
    period_jitter_ms: Finite | None = None
    state_to_tau_ms: Finite | None = None
    dropped: NonNegInt = 0
    samples: NonNegInt = 0
    """control samples computed so far (realtime)"""
    missed: NonNegInt = 0
    """control periods without a new sample (realtime deadline misses)"""
    link_delays: dict[VesselId, tuple[NonNegFinite, NonNegFinite, NonNegInt]] = {}
    """per neighbour j: (p50 ms, p99 ms, samples) of the wall one-way delay of link j->vessel
    (Pose.wall to receipt; recent window)"""
    state_delay: tuple[NonNegFinite, NonNegFinite, NonNegInt] | None = None
    """(p50 ms, p99 ms, samples) of the wall delay plant -> this agent (VesselState.wall to receipt)"""


class Formation(Msg, frozen=True, kw_only=True):
    """The formation (``keys.formation``), versioned.

    ``edges``: (i, j, Delta_ij); ``offsets``: (i, h_i) with h_i - h_j = Delta_ij.
    ``reference``: ``"shared"`` (one eta^d for all, as the paper's simulation) or ``"slots"``
    (eta_i^d = eta^d + h_i).
    """

    version: NonNegInt
    reference: Literal["shared", "slots"] = "slots"
    edges: tuple[tuple[VesselId, VesselId, Vec6], ...] = ()
    offsets: tuple[tuple[VesselId, Vec6], ...] = ()
    step: Step = 0
    t: Finite = 0.0


class NetemConfig(Msg, frozen=True, kw_only=True):
    """A netem configuration request (``keys.netem_config``), tc-netem text in ``spec``."""

    version: NonNegInt
    spec: str
    apply_at_step: Step | None = None
    step: Step = 0
    t: Finite = 0.0


class NetemAck(Msg, frozen=True, kw_only=True):
    """Netem's answer (``keys.netem_ack``) to the NetemConfig of the same ``version``."""

    version: NonNegInt
    ok: bool
    applied_at_step: Step | None = None
    error: str | None = None
    step: Step = 0
    t: Finite = 0.0


class LinkStat(msgspec.Struct, frozen=True, array_like=True, kw_only=True):
    """Statistics of one directed link (an element of :class:`LinkStatsMsg`).

    Delay figures are ``None`` when nothing was delivered yet (never NaN).
    """

    sent: NonNegInt = 0
    delivered: NonNegInt = 0
    dropped: NonNegInt = 0
    duplicated: NonNegInt = 0
    reordered: NonNegInt = 0
    delay_mean_ms: Finite | None = None
    delay_p50_ms: Finite | None = None
    delay_p99_ms: Finite | None = None
    ge_state: str | None = None


class LinkStatsMsg(Msg, frozen=True, kw_only=True):
    """Per-link statistics (``keys.link_stats``): ``links["i->j"]``."""

    step: Step
    t: Finite
    links: dict[LinkName, LinkStat] = {}
    spec: str = ""
    """the fleet's current netem spec as clauses ("*: delay 10ms; 2->3: cut")"""
    dropped_messages: NonNegInt = 0
    """malformed messages the netem node dropped (poses and configs)"""
    shed_messages: NonNegInt = 0
    """realtime: poses the netem node shed unread because it fell behind (its ingress backlog past
    ``netem.node.INGRESS_LIMIT``, oldest first): the emulator was overloaded, 0 when it kept up"""


COMMAND_NAMES = ("pause", "resume", "reset", "set_disturbance", "set_noise", "stop")
CommandName = Literal["pause", "resume", "reset", "set_disturbance", "set_noise", "stop"]
CommandArg = Union[bool, int, Finite, str]


class Command(Msg, frozen=True, kw_only=True):
    """A plant command (``keys.command``)."""

    name: CommandName
    args: dict[str, CommandArg] = {}
    step: Step = 0
    t: Finite = 0.0


class Clock(Msg, frozen=True, kw_only=True):
    """The plant's clock (``keys.clock``): sim step/time and the wall time it was published."""

    step: Step
    t: Finite
    wall: Finite = 0.0
    mode: Literal["lockstep", "realtime"] = "lockstep"
    paused: bool = False


class Membership(Msg, frozen=True, kw_only=True):
    """Who the plant serves from ``step`` on (``keys.membership``): published, before that step's
    states, when a lost agent rejoins, so a lockstep netem node waits for its pose from that step
    and not before (it never got the states of the steps in between)."""

    step: Step
    t: Finite
    members: tuple[VesselId, ...]
    #: per member: how many times the plant has seen its liveliness token go (an incarnation
    #: number, so a netem node that sees the departure later still matches the announcement)
    departures: tuple[NonNegInt, ...] = ()


class Hello(Msg, frozen=True, kw_only=True):
    """Start-up handshake (``keys.hello``): a node announces itself."""

    role: str
    ident: str
    pid: NonNegInt = 0
    step: Step = 0
    t: Finite = 0.0


class Ready(Msg, frozen=True, kw_only=True):
    """Start-up handshake (``keys.hello``): a node has declared all its subscribers."""

    role: str
    ident: str
    step: Step = 0
    t: Finite = 0.0


class RunInfo(Msg, frozen=True, kw_only=True):
    """What the run is (``keys.run_info``, the plant's queryable): the scenario's TOML text and the run's
    resolved options, enough to rebuild the run exactly (`fleet.run.runspec.run_spec_from_info`), so that
    `fleet viewer` and `fleet record` need no scenario file. ``controller`` and ``case`` are checked by
    `fleet.run.scenario.configure` on the receiving side (the one list of names); ``netem`` and ``stale``
    are the run's --netem/--stale options (None: the scenario's [netem]/[stale] tables), ``faults``
    its --fault entries.
    ``step``/``t``: 0 (a description of the run, not of a moment)."""

    scenario_text: Text
    scenario_source: Name = ""
    """the scenario's file name on the plant's host (for messages only)"""
    controller: Name
    case: Name
    reference: Literal["shared", "slots"]
    t_end: PositiveFinite
    control_hz: PositiveFinite
    seed: Seed
    input_delay: NonNegInt = 0
    netem: Text | None = None
    stale: Literal["hold", "predict", "drop"] | None = None
    faults: Annotated[tuple[Name, ...], msgspec.Meta(max_length=10000)] = ()
    """the run's --fault entries (added to the scenario's [[faults]])"""
    mode: Literal["lockstep", "realtime"] = "lockstep"
    pace: NonNegFinite = 0.0
    forever: bool = False
    step: Step = 0
    t: Finite = 0.0


MESSAGE_TYPES: tuple[type[Msg], ...] = (
    VesselState,
    Pose,
    PoseBundle,
    Control,
    Telemetry,
    Formation,
    NetemConfig,
    NetemAck,
    LinkStatsMsg,
    Command,
    Clock,
    Membership,
    Hello,
    Ready,
    RunInfo,
)

_encoder = msgspec.msgpack.Encoder()


def encode(msg: Msg) -> bytes:
    """Encode one message to bytes (tagged msgpack array)."""
    return _encoder.encode(msg)


def vec(a: Any) -> tuple[float, ...]:
    """A numpy array / sequence of numbers -> a tuple of Python floats for a wire field."""
    tolist = getattr(a, "tolist", None)
    if tolist is not None:
        return tuple(tolist())
    return tuple(float(x) for x in a)


M = TypeVar("M", bound=Msg)

# error path only: a permissive decoder used to explain why a payload was refused
_any_decoder = msgspec.msgpack.Decoder()


def _nonfinite(obj: Any) -> bool:
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, (list, tuple)):
        return any(_nonfinite(x) for x in obj)
    if isinstance(obj, dict):
        return any(_nonfinite(x) for x in obj.values())
    return False


def _classify(payload: Any, expected_tags: frozenset[str], err: Exception) -> str:
    """Reason string for a payload that failed strict decoding (off the hot path)."""
    if not isinstance(err, msgspec.ValidationError):
        return "truncated" if "truncated" in str(err) else "malformed"
    try:
        raw = _any_decoder.decode(payload)
    except Exception:
        return "malformed"
    if not isinstance(raw, list) or len(raw) < 2 or not isinstance(raw[0], str):
        return "wrong-type"
    if raw[0] not in expected_tags:
        return "wrong-type"
    if raw[1] != WIRE_VERSION or isinstance(raw[1], bool):
        return "version"
    if _nonfinite(raw):
        return "nonfinite"
    return "schema"


def _as_buffer(payload: Any) -> Any:
    """bytes-like passes through; zenoh.ZBytes (no buffer protocol) is converted."""
    if isinstance(payload, (bytes, bytearray, memoryview)):
        return payload
    if _ZBytes is not None and isinstance(payload, _ZBytes):
        return payload.to_bytes()
    return None


class Decoder(Generic[M]):
    """Strict decoder for one message type (or a union of several). Never raises.

    ``decode(payload)`` returns the message, or ``None`` if the payload is malformed (not
    msgpack, truncated, another message type, wrong array length, NaN/inf, unknown version,
    ...); then ``dropped`` is incremented and ``reasons[reason]`` too. ``payload`` may be
    bytes, bytearray, memoryview or a ``zenoh.ZBytes``.

    Use one Decoder per key or per type in the node loop. Not thread-safe (the counters are
    plain attributes): use it from one thread, i.e. the node loop, not zenoh callbacks.
    """

    __slots__ = ("types", "dropped", "decoded", "reasons", "_dec", "_tags", "_decode")

    def __init__(self, *types: type[M]) -> None:
        if not types:
            raise TypeError("Decoder needs at least one message type")
        for t in types:
            if not (isinstance(t, type) and issubclass(t, Msg)):
                raise TypeError(f"{t!r} is not a wire message type")
        self.types = types
        target: Any = types[0] if len(types) == 1 else Union[types]  # type: ignore[valid-type]
        self._dec = msgspec.msgpack.Decoder(target)
        self._decode = self._dec.decode
        self._tags = frozenset(t.__struct_config__.tag for t in types)  # type: ignore[attr-defined]
        self.dropped = 0
        self.decoded = 0
        self.reasons: Counter[str] = Counter()

    def _drop(self, reason: str) -> None:
        self.dropped += 1
        self.reasons[reason] += 1

    def decode(self, payload: Any) -> M | None:
        try:
            msg = self._decode(payload)
        except Exception as err:  # noqa: BLE001 - never raise, by contract
            try:
                buf = _as_buffer(payload)
                if buf is None:
                    self._drop("not-bytes")
                    return None
                if buf is not payload:
                    return self.decode(buf)
                self._drop(_classify(buf, self._tags, err))
            except Exception:  # pragma: no cover - defensive
                self._drop("malformed")
            return None
        if msg.v != WIRE_VERSION:
            self._drop("version")
            return None
        self.decoded += 1
        return msg

    def __repr__(self) -> str:
        names = ",".join(t.__name__ for t in self.types)
        return f"Decoder({names}, decoded={self.decoded}, dropped={self.dropped})"


def AnyDecoder() -> Decoder[Msg]:
    """A Decoder accepting any wire message (for loggers and recorders)."""
    return Decoder(*MESSAGE_TYPES)


# --------------------------------------------------------------------------------------------
# Inbox: the hand-off from zenoh callbacks to the node's own loop
# --------------------------------------------------------------------------------------------


def _key_and_bytes(sample: Any) -> tuple[str, bytes]:
    return str(sample.key_expr), sample.payload.to_bytes()


class LatestInbox:
    """Keep-latest per key (a ring of 1 per key). Use the instance as the zenoh handler::

        inbox = Inbox.latest()
        sub = session.declare_subscriber(keys.all_vessels(run=r, leaf="state"), inbox)
        ...
        if inbox.wait(timeout=0.1):
            for key, payload in inbox.take().items():
                msg = decoder.decode(payload)

    The callback only copies the key string and the payload bytes under a lock (~1 us); decode
    in the node loop. Thread-safety: ``__call__`` may run concurrently on several zenoh
    threads (one per subscriber); ``take``/``get``/``wait`` are meant for one consumer thread.
    All shared state is guarded by one lock, and ``wait`` uses a Condition on that lock, so a
    payload put after ``take`` returns is never lost: the next ``wait`` returns at once.
    ``overwritten`` counts payloads replaced before they were taken.
    """

    __slots__ = ("_slots", "_cond", "received", "overwritten")

    def __init__(self) -> None:
        self._slots: dict[str, bytes] = {}
        self._cond = threading.Condition(threading.Lock())
        self.received = 0
        self.overwritten = 0

    def __call__(self, sample: Any) -> None:
        key, payload = _key_and_bytes(sample)
        self.put(key, payload)

    def put(self, key: str, payload: bytes) -> None:
        with self._cond:
            if key in self._slots:
                self.overwritten += 1
            self._slots[key] = payload
            self.received += 1
            self._cond.notify()

    def take(self) -> dict[str, bytes]:
        """Remove and return the newest payload of every key that has one."""
        with self._cond:
            slots, self._slots = self._slots, {}
        return slots

    def get(self, key: str) -> bytes | None:
        """Remove and return the newest payload of ``key`` (or None)."""
        with self._cond:
            return self._slots.pop(key, None)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until at least one payload is pending (True) or the timeout passes (False)."""
        with self._cond:
            if self._slots:
                return True
            self._cond.wait(timeout)
            return bool(self._slots)

    def __len__(self) -> int:
        return len(self._slots)


class CountingInbox:
    """Every payload in arrival order, for a consumer that knows how many it waits for: the plant,
    for the taus of a lockstep step. ``take(want=m, timeout=s)`` sleeps until m payloads are
    pending (or s pass), so a step's taus wake the plant once, not once per agent (it had woken
    2.3 times a step for 4 agents, each wake-up a GIL hand-over in the hub's busiest thread). Use
    the instance as the zenoh handler; the callback appends to a deque and wakes the consumer only
    when the count is reached (a `fleet.transport.wake.Wake`: never blocks zenoh's thread, and a
    signal cannot turn the wait into a hang). A wake-up that comes early (one left from an earlier
    take, or a payload the consumer does not count) returns what is there: the consumer checks and
    takes again, as with `FifoInbox`.
    """

    __slots__ = ("_items", "_wake", "want", "received")

    def __init__(self) -> None:
        self._items: deque[tuple[str, bytes]] = deque()
        self._wake = Wake()
        self.want = 1
        self.received = 0

    def __call__(self, sample: Any) -> None:
        self.put(*_key_and_bytes(sample))

    def put(self, key: str, payload: bytes) -> None:
        self._items.append((key, payload))
        self.received += 1  # approximate under concurrent callbacks; informational only
        if len(self._items) >= self.want:
            self._wake.set()

    def take(self, *, want: int = 1, timeout: float = 0.0) -> list[tuple[str, bytes]]:
        """Everything pending, oldest first, once ``want`` payloads are (or after ``timeout`` s;
        0: at once, without waiting)."""
        self.want = max(1, want)
        if timeout > 0 and len(self._items) < self.want:
            self._wake.wait(timeout=timeout)
        self.want = 1
        self._wake.clear()
        out = []
        items = self._items
        pop = items.popleft
        while items:
            out.append(pop())
        return out


class FifoInbox:
    """Every payload in arrival order (an unbounded `fleet.transport.wake.Fifo` of (key, bytes)).

    Use for traffic where each message matters (lockstep tx/tau/rx, commands). The callback
    only enqueues (``Fifo.put`` is thread-safe and never blocks, so zenoh's threads are never
    held up); ``get``/``drain`` are for the node loop, and a signal cannot turn ``get``'s timeout
    into a hang (``queue.SimpleQueue`` can: see `fleet.transport.wake`). Unbounded: the consumer
    must keep up (in lockstep the barrier bounds it).
    """

    __slots__ = ("_q", "received", "shed")

    def __init__(self) -> None:
        self._q: Fifo[tuple[str, bytes]] = Fifo()
        self.received = 0
        self.shed = 0  # payloads `drain(limit=...)` dropped, oldest first

    def __call__(self, sample: Any) -> None:
        self._q.put(_key_and_bytes(sample))
        self.received += 1  # approximate under concurrent callbacks; informational only

    def put(self, key: str, payload: bytes) -> None:
        self._q.put((key, payload))

    def get(self, timeout: float | None = None) -> tuple[str, bytes] | None:
        """Next (key, payload), blocking up to ``timeout`` s (None: forever); None on timeout."""
        return self._q.get(timeout=timeout)

    def get_nowait(self) -> tuple[str, bytes] | None:
        return self._q.get_nowait()

    def pending(self) -> int:
        """How many payloads wait (approximate while callbacks put)."""
        return len(self._q)

    def drain(self, *, limit: int | None = None) -> list[tuple[str, bytes]]:
        """Everything pending now, without blocking, oldest first. ``limit``: keep only the newest
        ``limit`` of them and count the others in ``shed`` (a consumer that fell behind sheds its
        oldest backlog, as a full router queue drops, instead of growing without bound)."""
        out = self._q.drain()
        if limit is not None and len(out) > limit:
            self.shed += len(out) - limit
            del out[: len(out) - limit]
        return out

    def __len__(self) -> int:
        return len(self._q)


class Inbox:
    """Factory namespace: ``Inbox.latest()`` -> :class:`LatestInbox`, ``Inbox.fifo()`` ->
    :class:`FifoInbox`."""

    latest = LatestInbox
    fifo = FifoInbox
