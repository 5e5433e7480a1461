"""Recordings of a run in MCAP (Foxglove's native format), written through the Foxglove SDK.

One file holds one run. Log time = simulated time (ns since t = 0); every JSON record also carries
the wall clock (``wall``, time.time() s) of its publication (the SDK writes MCAP's publish time equal
to the log time). Channels (topics):

==============================  =====================  ==============================================
topic                           schema                 what, when
==============================  =====================  ==============================================
``/vessel/<i>/tf``              foxglove.FrameTransform vessel i's frame ``vessel<i>`` in ``world`` (the
                                                       scenario's Earth frame, NED, as the plant's eta);
                                                       at most VISUAL_HZ (sim time)
``/scene``                      foxglove.SceneEntity   the fleet: a box per vessel, a sphere per slot
                                                       eta_i^d; at most VISUAL_HZ
``/vessel/<i>/truth``           JSON ``Truth``          true eta, nu (and measured, from a fleet) at
                                                       every control step
``/vessel/<i>/control``         JSON ``ControlRec``     tau_i, v_hat_i (and z_i, from the engine) at
                                                       every control step
``/vessel/<i>/signals``         JSON ``Signals``        abs(e_i), |e_i|, tau_i, |tau_i| at the telemetry
                                                       rate (the agents' own e)
``/links``                      JSON ``Links``          per directed link: sent, delivered, delivered
                                                       ratio, delays
``/raw/<key below fleet/ID>``   JSON (msgspec schema)  `fleet record`: every other wire message as
                                                       received (tagged array, fleet.transport.wire's fields)
``/events/liveliness``          JSON ``Liveliness``     `fleet record`: a node joined / left
==============================  =====================  ==============================================

Metadata records: ``fleet.run`` (format, source, scenario text and path, resolved options, command
line), ``fleet.result`` (diverged, wall_s, ...; at close) and ``fleet.counts`` (messages written per
topic and, from a fleet, received vs published by step numbers; at close).

Loss bound after SIGKILL of a writer: the file is readable up to its last complete chunk; the
writer closes a chunk when it reaches ``chunk_bytes`` (uncompressed) or on ``flush()``, which
``fleet record`` calls every FLUSH_S of wall time (also inside a backlog, every 256 messages), so
what it wrote more than FLUSH_S before the kill is in the file: at most the last min(FLUSH_S of wall
time, chunk_bytes of records) of what it wrote is lost, plus what it had received but not yet
written (its backlog: ``written - wall`` of /vessel/<i>/truth shows the lag).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

FORMAT = "fleet-recording/1"
#: the rate (sim Hz) at most of the Foxglove scene channels (/vessel/<i>/tf, /scene)
VISUAL_HZ = 50.0
#: the rate (sim Hz) of /vessel/<i>/signals from the engine (a fleet's telemetry rate otherwise)
SIGNALS_HZ = 20.0
#: uncompressed bytes after which the writer closes a chunk
CHUNK_BYTES = 256 * 1024
#: `fleet record` closes a chunk at least this often (wall s): the SIGKILL loss bound
FLUSH_S = 1.0

__all__ = [
    "FORMAT", "VISUAL_HZ", "SIGNALS_HZ", "CHUNK_BYTES", "FLUSH_S", "RecordingError", "Truth", "ControlRec",
    "Signals", "LinkRec", "Links", "Liveliness", "RecordingWriter", "Recording", "read_recording",
    "quaternion_zyx", "record_sim", "topic_truth", "topic_control", "topic_signals", "topic_tf",
]


class RecordingError(Exception):
    """A recording that cannot be read (not MCAP, truncated, corrupt, not a fleet recording)."""


# ----------------------------------------------------------------------------------------------- records


class Truth(msgspec.Struct, kw_only=True):
    """The plant's state of one vessel at one control step."""

    step: int
    t: float
    """sim time, s"""
    wall: float
    """wall clock at publication, s since the epoch"""
    eta: list[float]
    """true pose (x, y, z m; phi, theta, psi rad), Earth frame (NED)"""
    nu: list[float]
    """true body velocity (u, v, w m/s; p, q, r rad/s)"""
    eta_meas: list[float] | None = None
    """measured pose (a fleet's plant; null from the engine)"""
    nu_meas: list[float] | None = None
    written: float | None = None
    """wall clock when the recorder wrote it (`fleet record`; null from the engine): its lag is
    written - wall"""


class ControlRec(msgspec.Struct, kw_only=True):
    """The agent's output for one vessel at one control step."""

    step: int
    t: float
    wall: float
    tau: list[float]
    """commanded input (N, N m)"""
    v_hat: list[float] | None = None
    """observer state (m/s, rad/s); null if the agent sent none"""
    z: list[float] | None = None
    """backstepping auxiliary variable (engine only)"""


class Signals(msgspec.Struct, kw_only=True):
    """The signals people plot for one vessel: abs(e_i) per DOF, |e_i|_2, tau_i, |tau_i|_2."""

    step: int
    t: float
    wall: float
    e_abs: list[float]
    e_norm: float
    tau: list[float]
    tau_norm: float


class LinkRec(msgspec.Struct, kw_only=True):
    link: str
    """"i->j": from vessel i to vessel j"""
    sent: int
    delivered: int
    dropped: int
    delivered_ratio: float | None
    """delivered / sent (null before anything was sent)"""
    delay_mean_ms: float | None = None
    delay_p50_ms: float | None = None
    delay_p99_ms: float | None = None


class Links(msgspec.Struct, kw_only=True):
    step: int
    t: float
    wall: float
    links: list[LinkRec] = []


class Liveliness(msgspec.Struct, kw_only=True):
    key: str
    role: str
    ident: str
    alive: bool
    wall: float


_RECORD_TYPES = {"Truth": Truth, "ControlRec": ControlRec, "Signals": Signals, "Links": Links,
                 "Liveliness": Liveliness}
_enc = msgspec.json.Encoder()


def _schema_of(tp: Any) -> dict:
    """The JSON schema of a record or wire type (msgspec's, its $ref resolved at the top)."""
    s = msgspec.json.schema(tp)
    ref = s.get("$ref", "")
    if ref.startswith("#/$defs/"):
        top = dict(s["$defs"][ref.rsplit("/", 1)[1]])
        top["$defs"] = s["$defs"]
        s = top
    s.setdefault("title", getattr(tp, "__name__", "record"))
    return s


def topic_tf(vessel: int) -> str:
    return f"/vessel/{vessel}/tf"


def topic_truth(vessel: int) -> str:
    return f"/vessel/{vessel}/truth"


def topic_control(vessel: int) -> str:
    return f"/vessel/{vessel}/control"


def topic_signals(vessel: int) -> str:
    return f"/vessel/{vessel}/signals"


def quaternion_zyx(*, phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of R_zyx(phi, theta, psi) (roll, pitch, yaw in rad; rotation to Earth from body)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def _ns(t: float) -> int:
    """Log time of sim time t (s): ns, never negative."""
    return max(0, int(round(t * 1e9)))


# ----------------------------------------------------------------------------------------------- writer


class RecordingWriter:
    """One MCAP file being written (its own foxglove.Context: no global channel registry).

    ``close()`` finalises the file (summary, indexes, statistics): use it as a context manager.
    Not thread-safe: call it from one thread.
    """

    def __init__(self, path: str | Path | None, *, n: int, run_meta: dict[str, str], visual_hz: float = VISUAL_HZ,
                 chunk_bytes: int = CHUNK_BYTES, live_port: int | None = None) -> None:
        """``live_port``: also serve every channel live on the Foxglove SDK's WebSocket server at
        ws://127.0.0.1:PORT (0: a free port, see :attr:`live_port`); None: file only.
        ``path`` None: no file, live only (then ``live_port`` is needed)."""
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        if n < 1:
            raise ValueError(f"n: a recording needs at least one vessel, got {n}")
        if not (visual_hz > 0 and math.isfinite(visual_hz)):
            raise ValueError(f"visual_hz: must be a finite rate > 0 Hz, got {visual_hz!r}")
        if path is None and live_port is None:
            raise ValueError("a recording needs a file, a live port, or both")
        self.path = None if path is None else Path(path)
        self.n = n
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=int(chunk_bytes),
                                profile="", compression_threads=0)
        self._w = None
        if self.path is not None:
            try:
                self._w = foxglove.open_mcap(str(self.path), allow_overwrite=True, context=self._ctx,
                                             writer_options=opts)
            except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
                raise RecordingError(f"{self.path}: cannot write: {exc}") from None
        self._channels: dict[str, Any] = {}
        self._logs: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self._visual_dt = 1.0 / visual_hz
        self._next_visual = 0.0
        self._closed = False
        if self._w is not None:
            self._w.write_metadata("fleet.run", {"format": FORMAT, **run_meta})
        self._server = None
        self.live_port: int | None = None
        if live_port is not None:
            try:  # loopback only (network safety); Foxglove connects to ws://127.0.0.1:PORT
                self._server = foxglove.start_server(name="fleet", host="127.0.0.1", port=int(live_port),
                                                     context=self._ctx)
            except Exception as exc:  # noqa: BLE001 - the SDK's own error types
                if self._w is not None:
                    self._w.close()
                raise RecordingError(f"foxglove server on 127.0.0.1:{live_port}: {exc}") from None
            self.live_port = int(self._server.port)

    # ---- channels
    def _json_channel(self, topic: str, tp: Any) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            import foxglove

            schema = foxglove.Schema(name=getattr(tp, "__name__", "record"), encoding="jsonschema",
                                     data=json.dumps(_schema_of(tp)).encode())
            ch = foxglove.Channel(topic, schema=schema, message_encoding="json", context=self._ctx)
            self._channels[topic] = ch
        return ch

    def _typed_channel(self, topic: str, cls_name: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            import foxglove.channels as fc

            ch = getattr(fc, cls_name)(topic, context=self._ctx)
            self._channels[topic] = ch
        return ch

    def _log_json(self, topic: str, rec: Any, t: float) -> None:
        log = self._logs.get(topic)
        if log is None:  # the SDK's BaseChannel.log(bytes, log_time): the wrapper's checks once, here
            log = self._logs[topic] = self._json_channel(topic, type(rec)).base.log
            self.counts[topic] = 0
        log(_enc.encode(rec), max(0, int(round(t * 1e9))))
        self.counts[topic] += 1

    # ---- records
    def truth(self, *, vessel: int, step: int, t: float, wall: float, eta: list[float], nu: list[float],
              eta_meas: list[float] | None = None, nu_meas: list[float] | None = None,
              written: float | None = None) -> None:
        """Vessel ``vessel``'s true state at control step ``step`` (sim time t, s)."""
        self._log_json(topic_truth(vessel), Truth(step=step, t=t, wall=wall, eta=eta, nu=nu, eta_meas=eta_meas,
                                                  nu_meas=nu_meas, written=written), t)

    def control(self, *, vessel: int, step: int, t: float, wall: float, tau: list[float],
                v_hat: list[float] | None = None, z: list[float] | None = None) -> None:
        """Agent ``vessel``'s tau (N, N m) and v_hat (m/s, rad/s) at control step ``step``."""
        self._log_json(topic_control(vessel), ControlRec(step=step, t=t, wall=wall, tau=tau, v_hat=v_hat, z=z), t)

    def signals(self, *, vessel: int, step: int, t: float, wall: float, e: list[float], tau: list[float]) -> None:
        """The plotted signals of one vessel: e_i (the agent's consensus error) and tau_i."""
        self._log_json(topic_signals(vessel), Signals(
            step=step, t=t, wall=wall, e_abs=[abs(x) for x in e], e_norm=math.sqrt(sum(x * x for x in e)),
            tau=tau, tau_norm=math.sqrt(sum(x * x for x in tau))), t)

    def links(self, *, step: int, t: float, wall: float, stats: dict[str, dict]) -> None:
        """Per-link statistics {"i->j": {"sent", "delivered", "dropped", "delay_*_ms"...}}."""
        recs = []
        for name, s in sorted(stats.items()):
            sent, dl = int(s.get("sent", 0)), int(s.get("delivered", 0))
            recs.append(LinkRec(link=name, sent=sent, delivered=dl, dropped=int(s.get("dropped", 0)),
                                delivered_ratio=(dl / sent) if sent else None,
                                delay_mean_ms=s.get("delay_mean_ms", s.get("mean_delay_ms")),
                                delay_p50_ms=s.get("delay_p50_ms"), delay_p99_ms=s.get("delay_p99_ms")))
        self._log_json("/links", Links(step=step, t=t, wall=wall, links=recs), t)

    def liveliness(self, *, key: str, role: str, ident: str, alive: bool, t: float, wall: float) -> None:
        self._log_json("/events/liveliness", Liveliness(key=key, role=role, ident=ident, alive=alive, wall=wall), t)

    def raw(self, *, topic: str, msg: msgspec.Struct, t: float) -> None:
        """A wire message as received, JSON (fleet.transport.wire's tagged array) with its msgspec JSON schema."""
        self._json_channel(topic, type(msg)).log(_enc.encode(msg), log_time=_ns(t))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def visual_due(self, t: float) -> bool:
        """True once per visual period (sim time): then call :meth:`scene`."""
        if t + 1e-9 >= self._next_visual:
            self._next_visual = (math.floor(t / self._visual_dt + 1e-9) + 1) * self._visual_dt
            return True
        return False

    def scene(self, *, t: float, eta: np.ndarray, eta_d: np.ndarray | None = None) -> None:
        """Foxglove channels at sim time t: each vessel's FrameTransform and the fleet's SceneEntity.
        eta (N, 6) poses (m, rad), eta_d (N, 6) the slots (None: not drawn)."""
        from foxglove.messages import (Color, CubePrimitive, FrameTransform, Pose, Quaternion, SceneEntity,
                                       SpherePrimitive, Timestamp, Vector3)

        ns = _ns(t)
        ts = Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
        cubes, spheres = [], []
        for i in range(eta.shape[0]):
            x, y, z, phi, th, psi = (float(v) for v in eta[i])
            qx, qy, qz, qw = quaternion_zyx(phi=phi, theta=th, psi=psi)
            q = Quaternion(x=qx, y=qy, z=qz, w=qw)
            tf = FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=f"vessel{i + 1}",
                                translation=Vector3(x=x, y=y, z=z), rotation=q)
            topic = topic_tf(i + 1)
            self._typed_channel(topic, "FrameTransformChannel").log(tf, log_time=ns)
            self.counts[topic] = self.counts.get(topic, 0) + 1
            cubes.append(CubePrimitive(pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=q),
                                       size=Vector3(x=1.6, y=0.6, z=0.5), color=Color(r=0.2, g=0.5, b=0.9, a=1.0)))
            if eta_d is not None:
                spheres.append(SpherePrimitive(
                    pose=Pose(position=Vector3(x=float(eta_d[i, 0]), y=float(eta_d[i, 1]), z=float(eta_d[i, 2])),
                              orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                    size=Vector3(x=0.5, y=0.5, z=0.5), color=Color(r=1.0, g=0.6, b=0.1, a=0.6)))
        ent = SceneEntity(timestamp=ts, frame_id="world", id="fleet", cubes=cubes, spheres=spheres)
        self._typed_channel("/scene", "SceneEntityChannel").log(ent, log_time=ns)
        self.counts["/scene"] = self.counts.get("/scene", 0) + 1

    # ---- end
    def metadata(self, name: str, values: dict[str, str]) -> None:
        if self._w is not None:
            self._w.write_metadata(name, values)

    def flush(self) -> None:
        """Close the current chunk and write it out (what a SIGKILL after this cannot lose)."""
        if self._w is not None:
            self._w.flush()

    def close(self, *, result: dict | None = None, counts: dict | None = None) -> None:
        """Write the result and the counts as metadata and finalise the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._w is not None:
            if result is not None:
                self._w.write_metadata("fleet.result", {"json": json.dumps(result)})
            self._w.write_metadata("fleet.counts", {"json": json.dumps({"written": self.counts, **(counts or {})})})
        for ch in self._channels.values():
            ch.close()
        if self._w is not None:
            self._w.close()
        if self._server is not None:
            self._server.stop()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_meta(*, source: str, scenario_path: str | None, scenario_text: str | None, options: dict,
             argv: list[str], run_id: str = "") -> dict[str, str]:
    """The ``fleet.run`` metadata: source ("sim", "record"), the scenario, resolved options, command line."""
    return {"source": source, "run_id": run_id, "scenario_path": scenario_path or "",
            "scenario_text": scenario_text or "", "options": json.dumps(options), "argv": json.dumps(argv)}


def options_of(run: Any, *, netem: str | None, mode: str) -> dict:
    """The resolved options of a RunSpec (what `fleet report` needs to rebuild it with `configure`)."""
    return {"controller": run.controller, "case": run.case, "reference": run.reference, "t_end": run.t_end,
            "control_hz": run.control_hz, "seed": run.seed, "netem": netem, "mode": mode,
            "input_delay": run.input_delay}


def record_sim(path: str | Path, *, res: Any, run: Any, meta: dict[str, str], visual_hz: float = VISUAL_HZ) -> dict:
    """Write an engine `SimResult` of `run` as a recording; returns the counts written per topic."""
    import time as _time

    k, n = res.t.shape[0], run.n
    h = run.h
    wall = _time.time()
    eta, nu, tau = res.eta.tolist(), res.nu.tolist(), res.tau.tolist()
    vh, z, e = res.v_hat.tolist(), res.z.tolist(), res.e.tolist()
    sig_every = max(1, int(round(run.control_hz / SIGNALS_HZ)))
    with RecordingWriter(path, n=n, run_meta=meta, visual_hz=visual_hz) as w:
        for s in range(k):
            t = s * h
            for i in range(n):
                w.truth(vessel=i + 1, step=s, t=t, wall=wall, eta=eta[s][i], nu=nu[s][i])
                w.control(vessel=i + 1, step=s, t=t, wall=wall, tau=tau[s][i], v_hat=vh[s][i], z=z[s][i])
                if s % sig_every == 0:
                    w.signals(vessel=i + 1, step=s, t=t, wall=wall, e=e[s][i], tau=tau[s][i])
            if w.visual_due(t):
                w.scene(t=t, eta=res.eta[s], eta_d=res.eta_d[s])
        if res.links:
            w.links(step=k, t=k * h, wall=wall, stats=res.links)
        w.close(result={"diverged": bool(res.diverged), "wall_s": float(res.wall_s), "reason": res.reason,
                        "steps": int(k)})
        return dict(w.counts)


# ----------------------------------------------------------------------------------------------- reader


@dataclass
class Recording:
    """A recording read back: messages per topic (decoded JSON; Foxglove channels as raw bytes)."""

    path: Path
    complete: bool
    """False: no summary (the writer was killed); what is here is every complete chunk"""
    chunks: int
    metadata: dict[str, dict[str, str]]
    schemas: dict[str, tuple[str, str, bytes]]
    """topic -> (schema name, schema encoding, schema data)"""
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    """topic -> [(log_time ns, data)] in file order"""

    def json(self, topic: str) -> list[dict]:
        return [json.loads(d) for _, d in self.messages.get(topic, [])]

    @property
    def run(self) -> dict[str, str]:
        return self.metadata.get("fleet.run", {})

    def meta_json(self, name: str) -> dict:
        m = self.metadata.get(name)
        return json.loads(m["json"]) if m and "json" in m else {}


def read_recording(path: str | Path, *, partial: bool = False) -> Recording:
    """Read a fleet recording. RecordingError (one line) if it is not an MCAP file, is corrupt, is
    not a fleet recording, or is truncated (unfinalised) and ``partial`` is False; with ``partial``
    a truncated file is read up to its last complete chunk."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    p = Path(path)
    try:
        size = os.path.getsize(p)
        fh = open(p, "rb")
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read: {exc.strerror or exc}") from None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    meta: dict[str, dict[str, str]] = {}
    msgs: dict[str, list[tuple[int, bytes]]] = {}
    chunks = 0
    complete = False
    bad: str | None = None
    with fh:
        head = fh.read(8)
        if head != b"\x89MCAP0\r\n":
            raise RecordingError(f"{p}: not an MCAP file (bad magic; {size} bytes)")
        fh.seek(0)
        try:
            for outer in StreamReader(fh, skip_magic=False, emit_chunks=True, validate_crcs=True).records:
                if isinstance(outer, Chunk):
                    inner = breakup_chunk(outer, validate_crc=True)
                    chunks += 1
                else:
                    inner = [outer]
                for rec in inner:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        channels[rec.id] = rec
                    elif isinstance(rec, Message):
                        ch = channels.get(rec.channel_id)
                        if ch is None:
                            raise RecordingError(f"{p}: corrupt: a message on unknown channel {rec.channel_id}")
                        msgs.setdefault(ch.topic, []).append((rec.log_time, bytes(rec.data)))
                    elif isinstance(rec, Metadata):
                        meta[rec.name] = dict(rec.metadata)
                    elif isinstance(rec, Footer):
                        complete = True
        except RecordingError:
            raise
        except (McapError, EOFError, ValueError, KeyError, IndexError, OSError, MemoryError) as exc:
            bad = f"{type(exc).__name__}: {exc}".strip()
        except Exception as exc:  # noqa: BLE001 - zstd/lz4/struct errors of a corrupt chunk
            bad = f"{type(exc).__name__}: {exc}".strip()
    if "fleet.run" not in meta or meta["fleet.run"].get("format") != FORMAT:
        why = f" ({bad})" if bad else ""
        raise RecordingError(f"{p}: not a fleet recording (no {FORMAT} metadata){why}")
    if not complete and not partial:
        why = bad.splitlines()[0][:120] if bad else "no footer"
        raise RecordingError(f"{p}: truncated or corrupt MCAP ({why}; the writer was killed or the file cut): "
                             f"use --partial to read what is complete")
    sch = {}
    for ch in channels.values():
        s = schemas.get(ch.schema_id)
        sch[ch.topic] = (s.name, s.encoding, bytes(s.data)) if s is not None else ("", "", b"")
    return Recording(path=p, complete=complete, chunks=chunks, metadata=meta, schemas=sch, messages=msgs)
