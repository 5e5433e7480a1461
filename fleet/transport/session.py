"""The Zenoh session factory: safe configs, CLI flags, and sessions that always close.

Network safety (DESIGN.md): every default binds to 127.0.0.1 only, multicast scouting and gossip
are off, and endpoints are explicit. A listen (or connect) endpoint that is not loopback is refused
unless ``allow_nonlocal=True`` (``--allow-nonlocal``), the explicit multi-host option.

Liveliness: ``transport/link/tx/lease`` is short (500 ms, keep-alive every lease/4 = 125 ms) so a
frozen (SIGSTOP) node is dropped by its router within ~0.5-1 s (the lease that matters is the
frozen node's own config). A killed node's token disappears within milliseconds (socket closes).

Lockstep traffic must be published reliable with ``CongestionControl.BLOCK``: with the default
DROP, bursts (a bundle fanned out to >= 12 clients through one router) are dropped silently and a
lockstep barrier waits forever. Use :func:`declare_lockstep_publisher`.

zenoh's runtime pools (the ``ZENOH_RUNTIME`` environment variable, read once, when the process
opens its first session): an agent is a client with one link, and :func:`use_one_link_runtime`
gives it one rx worker with the app pool handed over to it (:data:`ONE_LINK_RUNTIME`), unless the
user has set the variable.

Typical node::

    parser = argparse.ArgumentParser(); add_zenoh_args(parser)
    args = parser.parse_args()
    with open_session(config_from_args(args)) as s:
        pub = declare_lockstep_publisher(s, keys.pose_tx(run=run, vessel=i))
        sub = s.declare_subscriber(keys.pose_rx(run=run, vessel=i), inbox)
        ...
    # on exit: subscribers undeclared first, then the session is closed
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import ipaddress
import json
import os
import re
import socket
import threading
import time
import weakref
from collections.abc import Iterator, MutableMapping, Sequence
from pathlib import Path
from typing import Any

import zenoh

from fleet.transport.wake import Wake

__all__ = [
    "DEFAULT_ROUTER_PORT",
    "DEFAULT_LEASE_MS",
    "MODES",
    "make_config",
    "add_zenoh_args",
    "config_from_args",
    "open_session",
    "ManagedSession",
    "declare_lockstep_publisher",
    "NewestSubscription",
    "ChannelInbox",
    "wait_matching",
    "alive_tokens",
    "wait_tokens",
    "free_tcp_port",
    "ONE_LINK_RUNTIME",
    "use_one_link_runtime",
    "router_endpoint",
    "is_loopback_endpoint",
]

DEFAULT_ROUTER_PORT = 7447
DEFAULT_LEASE_MS = 500
#: keep-alive messages per lease (zenoh's ``transport/link/tx/keep_alive`` is a divisor)
KEEP_ALIVE_PER_LEASE = 4
MODES = ("client", "peer", "router")
LOOPBACK_HOST = "127.0.0.1"

# proto/address[?config][#metadata]; tcp/udp/tls/quic/ws carry host:port
_ENDPOINT_RE = re.compile(r"^(?P<proto>[A-Za-z0-9_-]+)/(?P<addr>[^?#]*)(?P<rest>[?#].*)?$")
_HOSTPORT_PROTOS = {"tcp", "udp", "tls", "quic", "ws", "wss"}
_LOCAL_PROTOS = {"unixsock-stream", "unixpipe", "vsock"}


#: zenoh's runtime pools (RON, as the ``ZENOH_RUNTIME`` environment variable takes them) for a
#: process whose one session is a client with one link: one rx worker (zenoh's default is two) and
#: the app pool handed over to it (its own thread by default); tx keeps its thread. Per lockstep step
#: an agent's bundle was read by one of two rx workers that took turns, and zenoh's app tasks woke a
#: third thread. With this, 16 agents with the hub ran 3.55-3.73x real time against 2.42-3.23x
#: (3 pairs, same session) and 4 agents 11.2-11.6x against 10.9-11.2x; the demo's agents used
#: ~0.9x the CPU. README "Performance", issue 14, stop 24.
ONE_LINK_RUNTIME = "(rx: (worker_threads: 1), app: (handover: rx))"


def use_one_link_runtime(*, environ: MutableMapping[str, str] | None = None) -> str:
    """Give this process :data:`ONE_LINK_RUNTIME` unless ``ZENOH_RUNTIME`` is already set (the user's
    choice stands; the launcher passes its environment to every node). Call it before the process
    opens its first zenoh session: zenoh reads the variable once, when it starts its runtimes.
    ``environ``: the environment to read and write (default ``os.environ``). Returns the value in effect."""
    env = os.environ if environ is None else environ
    return env.setdefault("ZENOH_RUNTIME", ONE_LINK_RUNTIME)


def router_endpoint(port: int = DEFAULT_ROUTER_PORT, host: str = LOOPBACK_HOST) -> str:
    """``tcp/<host>:<port>`` (host defaults to 127.0.0.1)."""
    return f"tcp/{host}:{int(port)}"


def _split_host(addr: str) -> str:
    """Host part of ``host:port`` / ``[v6]:port``."""
    if addr.startswith("["):
        end = addr.find("]")
        return addr[1:end] if end > 0 else addr
    if addr.count(":") == 1:
        return addr.rsplit(":", 1)[0]
    return addr  # bare host or malformed: judged as-is


def is_loopback_endpoint(endpoint: str) -> bool:
    """True if ``endpoint`` can only reach this host (127.0.0.0/8, ::1, localhost, unix socket)."""
    m = _ENDPOINT_RE.match(endpoint.strip())
    if m is None:
        return False
    proto = m.group("proto").lower()
    if proto in _LOCAL_PROTOS:
        return True
    if proto not in _HOSTPORT_PROTOS:
        return False
    host = _split_host(m.group("addr"))
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost: could resolve anywhere


def _check_endpoints(kind: str, endpoints: Sequence[str], allow_nonlocal: bool) -> list[str]:
    out = []
    for ep in endpoints:
        if not isinstance(ep, str) or _ENDPOINT_RE.match(ep.strip()) is None:
            raise ValueError(f"invalid zenoh {kind} endpoint {ep!r}; expected e.g. tcp/127.0.0.1:7447")
        ep = ep.strip()
        if not allow_nonlocal and not is_loopback_endpoint(ep):
            raise ValueError(
                f"refusing non-loopback {kind} endpoint {ep!r}: by default fleet only uses "
                f"127.0.0.1 (use e.g. tcp/127.0.0.1:PORT); pass allow_nonlocal=True "
                f"(--allow-nonlocal) to {kind} on other interfaces for a multi-host run"
            )
        out.append(ep)
    return out


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    config.insert_json5(key, json.dumps(value))


def _get(config: zenoh.Config, key: str) -> Any:
    try:
        raw = config.get_json(key)
    except Exception:
        return None
    return json.loads(raw) if isinstance(raw, str) else raw


def make_config(
    *,
    mode: str = "client",
    connect: Sequence[str] = (),
    listen: Sequence[str] | None = None,
    config_file: str | None = None,
    lease_ms: int = DEFAULT_LEASE_MS,
    port: int | None = None,
    allow_nonlocal: bool = False,
    auth_file: str | None = None,
    tls_ca: str | None = None,
    tls_cert: str | None = None,
    tls_key: str | None = None,
    tls_mutual: bool = False,
) -> zenoh.Config:
    """A zenoh.Config that is safe by default.

    - ``mode``: ``"client"`` (default; needs ``connect``), ``"peer"`` or ``"router"``.
    - ``connect``: explicit endpoints to connect to (e.g. ``["tcp/127.0.0.1:7447"]``).
    - ``listen``: endpoints to listen on. Default (None): nothing for client and peer, and
      ``tcp/127.0.0.1:<port>`` for router (``port`` defaults to 7447). Zenoh's own defaults
      (every interface) are always overridden.
    - ``config_file``: a zenoh JSON5 config to start from; the arguments above override it, and
      the safety checks apply to the result (its listen/connect endpoints too).
    - ``lease_ms``: ``transport/link/tx/lease`` (keep-alive every lease/4).
    - ``allow_nonlocal``: permit non-loopback endpoints (multi-host runs). Without it a listen
      or connect endpoint that is not loopback raises ValueError, and multicast scouting enabled
      by a config file is refused.

    - ``auth_file``: zenoh user/password authentication (:func:`read_credentials`): a router
      accepts only the ``user:password`` lines of the file (its dictionary); a client or peer
      authenticates as the file's first line.

    - ``tls_ca``: a PEM CA certificate file: ``tls/`` endpoints verify the router's certificate
      against it (zenoh ``transport/link/tls/root_ca_certificate``); ``tls_cert`` + ``tls_key`` (PEM
      files, both or neither): this node's certificate and private key, for a router listening on a
      ``tls/`` endpoint (``listen_certificate``/``listen_private_key``), also presented when this
      node connects (``connect_certificate``/``connect_private_key``). ``tls_mutual``: mutual TLS
      (``enable_mtls``): a router then accepts only clients whose certificate the CA signed, and a
      client presents its own (needs ``tls_ca`` and ``tls_cert``/``tls_key``). TLS encrypts every
      link; ``auth_file`` on top of it authenticates the clients by password.

    Multicast scouting and gossip are off unless a config file turns them on explicitly (which
    needs ``allow_nonlocal`` for multicast).
    """
    if mode not in MODES:
        raise ValueError(f"invalid zenoh mode {mode!r}; expected one of {MODES}")
    if isinstance(lease_ms, bool) or not isinstance(lease_ms, int) or lease_ms < 50:
        raise ValueError(f"lease_ms must be an int >= 50, got {lease_ms!r}")
    if isinstance(connect, str) or (listen is not None and isinstance(listen, str)):
        raise TypeError("connect/listen take a list of endpoints, not a string")

    config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    _insert(config, "mode", mode)

    # connect: explicit argument wins; else whatever the file says (checked below)
    if connect:
        connect_eps = list(connect)
    else:
        connect_eps = _get(config, "connect/endpoints") if config_file else []
        connect_eps = _flatten_endpoints(connect_eps, mode)
    connect_eps = _check_endpoints("connect", connect_eps, allow_nonlocal)
    _insert(config, "connect/endpoints", connect_eps)

    # listen: explicit argument wins; else the file's, if it set any; else our loopback default
    if listen is not None:
        listen_eps = list(listen)
    else:
        listen_eps = []
        if config_file:
            listen_eps = _flatten_endpoints(_get(config, "listen/endpoints"), mode)
            if _is_zenoh_default_listen(listen_eps, mode):
                listen_eps = []
        if not listen_eps and mode == "router":
            listen_eps = [router_endpoint(DEFAULT_ROUTER_PORT if port is None else port)]
    if mode == "client" and listen_eps:
        raise ValueError("a client does not listen: drop --listen or use --mode peer/router")
    listen_eps = _check_endpoints("listen", listen_eps, allow_nonlocal)
    _insert(config, "listen/endpoints", listen_eps)

    if mode == "client" and not connect_eps:
        raise ValueError(
            "client mode needs at least one connect endpoint (e.g. --connect tcp/127.0.0.1:7447); "
            "multicast scouting is disabled"
        )

    # scouting: multicast off (refuse a file turning it on unless allow_nonlocal); gossip off
    multicast = _get(config, "scouting/multicast/enabled") if config_file else None
    if multicast and not allow_nonlocal:
        raise ValueError("refusing multicast scouting from the config file without allow_nonlocal")
    _insert(config, "scouting/multicast/enabled", bool(multicast))
    gossip = _get(config, "scouting/gossip/enabled") if config_file else None
    _insert(config, "scouting/gossip/enabled", bool(gossip))

    if auth_file is not None:
        user, password = read_credentials(auth_file)[0]
        usrpwd = {"user": user, "password": password}
        if mode == "router":
            usrpwd["dictionary_file"] = str(Path(auth_file).resolve())
        _insert(config, "transport/auth/usrpwd", usrpwd)

    if (tls_cert is None) != (tls_key is None):
        raise ValueError("--tls-cert and --tls-key go together (a certificate and its private key)")
    for flag, path in (("--tls-ca", tls_ca), ("--tls-cert", tls_cert), ("--tls-key", tls_key)):
        if path is not None and not Path(path).is_file():
            raise ValueError(f"{flag} {path}: no such file")
    if tls_ca is not None:
        _insert(config, "transport/link/tls/root_ca_certificate", str(Path(tls_ca).resolve()))
    if tls_cert is not None:
        for side in ("listen", "connect"):
            _insert(config, f"transport/link/tls/{side}_certificate", str(Path(tls_cert).resolve()))
            _insert(config, f"transport/link/tls/{side}_private_key", str(Path(tls_key).resolve()))
    if tls_mutual:
        if tls_ca is None or tls_cert is None:
            raise ValueError("--tls-mutual needs --tls-ca (to verify the other side) and --tls-cert/--tls-key "
                             "(this node's certificate, signed by that CA)")
        _insert(config, "transport/link/tls/enable_mtls", True)

    # short lease, keep-alive matched, so a frozen node is noticed within ~1 s
    _insert(config, "transport/link/tx/lease", lease_ms)
    _insert(config, "transport/link/tx/keep_alive", KEEP_ALIVE_PER_LEASE)
    return config


def read_credentials(path: str | Path) -> list[tuple[str, str]]:
    """The ``user:password`` lines of an auth file (blank lines and ``#`` comments skipped), the
    format of zenoh's usrpwd ``dictionary_file``; ValueError naming the file and line otherwise."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"--auth {path}: cannot read it ({exc})") from None
    out = []
    for no, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password or any(c.isspace() for c in user):
            raise ValueError(f"--auth {path}: line {no}: expected user:password")
        out.append((user, password))
    if not out:
        raise ValueError(f"--auth {path}: no user:password line")
    return out


def _flatten_endpoints(value: Any, mode: str) -> list[str]:
    """zenoh endpoints may be a list or a per-mode dict ``{"router": [...], "peer": [...]}``."""
    if value is None:
        return []
    if isinstance(value, dict):
        value = value.get(mode, [])
    if isinstance(value, str):
        return [value]
    return [str(v) for v in value]


def _is_zenoh_default_listen(endpoints: list[str], mode: str) -> bool:
    """True if ``endpoints`` are zenoh's built-in defaults (every interface): never used."""
    return endpoints == _flatten_endpoints(_get(zenoh.Config(), "listen/endpoints"), mode)


# ------------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------------


def add_zenoh_args(
    parser: argparse.ArgumentParser, *, default_mode: str = "client", default_connect: bool = True
) -> argparse.ArgumentParser:
    """Add zenoh-python-style flags: ``--connect/-e`` (repeatable), ``--listen/-l``
    (repeatable), ``--config/-c FILE``, ``--mode/-m``, ``--allow-nonlocal``, ``--lease-ms``.

    If ``default_connect`` and no ``--connect`` is given, clients connect to
    ``tcp/127.0.0.1:7447``.
    """
    from fleet.transport.options import positive_int

    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", "-m", choices=MODES, default=default_mode, help="zenoh session mode")
    g.add_argument(
        "--connect", "-e", action="append", default=None, metavar="ENDPOINT",
        help="endpoint to connect to, repeatable (default for clients: tcp/127.0.0.1:7447)",
    )
    g.add_argument(
        "--listen", "-l", action="append", default=None, metavar="ENDPOINT",
        help="endpoint to listen on, repeatable (default: none; routers tcp/127.0.0.1:7447)",
    )
    g.add_argument("--config", "-c", default=None, metavar="FILE", help="zenoh JSON5 config file")
    g.add_argument(
        "--allow-nonlocal", action="store_true",
        help="allow non-loopback endpoints (multi-host runs); off by default",
    )
    g.add_argument(
        "--auth", default=None, metavar="FILE",
        help="user:password authentication: a router accepts the file's lines, a client uses its first",
    )
    g.add_argument("--tls-ca", default=None, metavar="FILE",
                   help="PEM CA certificate: tls/ endpoints verify the router's certificate against it")
    g.add_argument("--tls-cert", default=None, metavar="FILE",
                   help="PEM certificate of this node (a router listening on a tls/ endpoint); with --tls-key")
    g.add_argument("--tls-key", default=None, metavar="FILE", help="PEM private key of --tls-cert")
    g.add_argument("--tls-mutual", action="store_true",
                   help="mutual TLS: a router accepts only clients with a certificate signed by --tls-ca; a "
                        "client presents --tls-cert")
    g.add_argument(
        "--lease-ms", type=positive_int, default=DEFAULT_LEASE_MS,
        help=f"transport lease in ms (default {DEFAULT_LEASE_MS}: a frozen node is noticed in <1 s)",
    )
    parser.set_defaults(_zenoh_default_connect=default_connect)
    return parser


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """Build the config from flags added by :func:`add_zenoh_args`."""
    mode = getattr(args, "mode", None) or "client"
    connect = list(getattr(args, "connect", None) or [])
    if (
        not connect
        and mode == "client"
        and not getattr(args, "config", None)
        and getattr(args, "_zenoh_default_connect", True)
    ):
        connect = [router_endpoint()]
    listen = getattr(args, "listen", None)
    return make_config(
        mode=mode,
        connect=connect,
        listen=list(listen) if listen else None,
        config_file=getattr(args, "config", None),
        lease_ms=getattr(args, "lease_ms", DEFAULT_LEASE_MS),
        allow_nonlocal=bool(getattr(args, "allow_nonlocal", False)),
        auth_file=getattr(args, "auth", None),
        tls_ca=getattr(args, "tls_ca", None),
        tls_cert=getattr(args, "tls_cert", None),
        tls_key=getattr(args, "tls_key", None),
        tls_mutual=bool(getattr(args, "tls_mutual", False)),
    )


# ------------------------------------------------------------------------------------------
# Sessions
# ------------------------------------------------------------------------------------------


class _ManagedLiveliness:
    """``session.liveliness()`` whose tokens and subscribers are tracked for orderly close."""

    __slots__ = ("_owner", "_raw")

    def __init__(self, owner: ManagedSession, raw: Any) -> None:
        self._owner = owner
        self._raw = raw

    def declare_token(self, key_expr: Any) -> zenoh.LivelinessToken:
        tok = self._raw.declare_token(key_expr)
        self._owner._tokens.append(tok)
        return tok

    def declare_subscriber(self, key_expr: Any, handler: Any = None, **kw: Any) -> Any:
        sub = self._raw.declare_subscriber(key_expr, handler, **kw)
        self._owner._subscribers.append(sub)
        return sub

    def __getattr__(self, name: str) -> Any:
        return getattr(self._raw, name)


class ManagedSession:
    """A thin wrapper around ``zenoh.Session`` (attribute access is forwarded) that tracks the
    subscribers, queryables, publishers and liveliness tokens it declares, so that
    :meth:`close` undeclares subscribers first (then the rest) and closes the session.

    ``raw`` is the underlying ``zenoh.Session``. Closing is idempotent and thread-safe.
    """

    def __init__(self, raw: zenoh.Session) -> None:
        self.raw = raw
        self._subscribers: list[Any] = []
        self._queryables: list[Any] = []
        self._publishers: list[Any] = []
        self._tokens: list[Any] = []
        self._lock = threading.Lock()
        self._closed = False

    def declare_subscriber(self, key_expr: Any, handler: Any = None, **kw: Any) -> Any:
        sub = self.raw.declare_subscriber(key_expr, handler, **kw)
        self._subscribers.append(sub)
        return sub

    def declare_queryable(self, key_expr: Any, handler: Any = None, **kw: Any) -> Any:
        q = self.raw.declare_queryable(key_expr, handler, **kw)
        self._queryables.append(q)
        return q

    def declare_publisher(self, key_expr: Any, **kw: Any) -> zenoh.Publisher:
        pub = self.raw.declare_publisher(key_expr, **kw)
        self._publishers.append(pub)
        return pub

    def liveliness(self) -> _ManagedLiveliness:
        return _ManagedLiveliness(self, self.raw.liveliness())

    def __getattr__(self, name: str) -> Any:
        return getattr(self.raw, name)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Undeclare subscribers and queryables, then publishers and tokens, then close."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for group in (self._subscribers, self._queryables, self._publishers, self._tokens):
            while group:
                obj = group.pop()
                with contextlib.suppress(Exception):
                    obj.undeclare()
        with contextlib.suppress(Exception):
            self.raw.close()
        _open_sessions.discard(self)

    def __enter__(self) -> ManagedSession:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# Safety net for sessions still open when the main thread ends. zenoh-python runs each callback
# subscriber in a NON-daemon Python thread ("pyo3-closure"), and the interpreter's
# threading._shutdown joins non-daemon threads BEFORE atexit handlers run: an unclosed session
# with a callback subscriber therefore hangs the exit forever (measured here). Hooks registered
# with threading._register_atexit run at the start of threading._shutdown, before that join.
_open_sessions: weakref.WeakSet[ManagedSession] = weakref.WeakSet()


def _close_all() -> None:
    for s in list(_open_sessions):
        s.close()


try:
    threading._register_atexit(_close_all)  # type: ignore[attr-defined]
except (AttributeError, RuntimeError):  # pragma: no cover - other interpreters
    pass
atexit.register(_close_all)  # second line of defence (e.g. if the above is unavailable)


@contextlib.contextmanager
def open_session(config: zenoh.Config) -> Iterator[ManagedSession]:
    """Open a zenoh session; always close it on exit (subscribers undeclared first).

    Yields a :class:`ManagedSession` (forwards to ``zenoh.Session``; ``.raw`` is the session).
    """
    session = ManagedSession(zenoh.open(config))
    _open_sessions.add(session)
    try:
        yield session
    finally:
        session.close()


class NewestSubscription:
    """The newest payload of every key a subscriber hears, kept in zenoh's own ring
    (``zenoh.handlers.RingChannel``): no Python runs per message, unlike a callback handler
    (a thread wake-up and the GIL for each sample). For a reader that only wants the latest
    values now and then (a status line, a summary at the end) of a frequent stream. ``capacity``
    samples are kept between two `take` calls, oldest dropped first: make it larger than the
    number of keys times the samples each gets between calls, or a key's newest may be lost."""

    def __init__(self, session: Any, key: str, *, capacity: int) -> None:
        self.sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))

    def take(self) -> dict[str, bytes]:
        """Every key heard since the last call, with its newest payload (drains the ring)."""
        out: dict[str, bytes] = {}
        while (sample := self.sub.try_recv()) is not None:
            out[str(sample.key_expr)] = sample.payload.to_bytes()
        return out


class ChannelInbox:
    """The samples of one key expression, in order, waiting in zenoh's own FIFO
    (``zenoh.handlers.FifoChannel``) for one consumer thread, which blocks in zenoh with the GIL
    released: zenoh's rx thread hands each sample to it directly. A callable handler
    (`fleet.transport.wire.FifoInbox`) runs in a Python thread of its own that then wakes the
    consumer, a thread wake-up and a GIL hand-over more per message. For a loop that waits for one
    message at a time and has nothing else to wait for (a lockstep agent of a hub, its bundles).

    zenoh's ``recv`` has no timeout, so :meth:`get` blocks until a sample comes or :meth:`wake` (any
    thread; a `StopFlag` hook, say) puts a wake-up on the key for this session alone
    (``Locality.SESSION_LOCAL``: no other session sees it). zenoh's FIFO blocks zenoh's rx thread
    when full: ``capacity`` samples must cover what can arrive between two gets."""

    #: the attachment of a wake-up (the wake-ups never leave the session; a remote sample that
    #: carried it would only make the loop look at its stop flag once more)
    WAKE = b"fleet-wake"
    #: the attachment of the wake-up :meth:`get_until` puts at its deadline
    ALARM = b"fleet-alarm"

    def __init__(self, session: Any, key: str, *, capacity: int = 256, ring: bool = False,
                 wake_key: str | None = None) -> None:
        """``ring``: a ``zenoh.handlers.RingChannel`` instead, which never blocks zenoh's rx thread
        and, full, drops the oldest sample for a new one (for traffic where the newest matters: a
        realtime plant's taus). ``wake_key``: a key without wildcards that ``key`` matches, for the
        wake-ups, when ``key`` has wildcards (zenoh puts on no wildcard key)."""
        self._session = session
        self._key = key if wake_key is None else wake_key
        handler = zenoh.handlers.RingChannel(capacity) if ring else zenoh.handlers.FifoChannel(capacity)
        self.sub = session.declare_subscriber(key, handler)
        self._alarm: _Alarm | None = None

    def get(self) -> bytes | None:
        """The next sample's payload, waiting as long as it takes; None for a wake-up."""
        return self._payload(self.sub.recv())

    def get_until(self, deadline: float) -> bytes | None:
        """The next sample's payload, waiting until ``deadline`` (``time.monotonic()`` s) at most;
        None once it has passed, or for a :meth:`wake` (the caller looks at its stop flag). zenoh's
        ``recv`` has no timeout: a thread of this inbox's own (started at the first call) puts a
        wake-up at the deadline, so a loop that rarely needs one (a sample usually comes first)
        pays a thread wake-up only when it does."""
        if deadline <= time.monotonic():
            return self.get_nowait()
        if self._alarm is None:
            self._alarm = _Alarm(self._alarm_fired)
        self._alarm.arm(deadline)
        while True:
            sample = self.sub.recv()
            payload = self._payload(sample)
            if payload is not None or not self._is_alarm(sample) or time.monotonic() >= deadline:
                return payload
            # an alarm armed for an earlier deadline (the thread cannot take one back): wait on

    def get_nowait(self) -> bytes | None:
        """The oldest sample's payload now waiting, or None (wake-ups skipped)."""
        while True:
            sample = self.sub.try_recv()
            if sample is None:
                return None
            payload = self._payload(sample)
            if payload is not None:
                return payload

    def drain(self) -> list[bytes]:
        """Every sample's payload now waiting, oldest first, without waiting (wake-ups skipped)."""
        out = []
        while (payload := self.get_nowait()) is not None:
            out.append(payload)
        return out

    def wake(self) -> None:
        """Make a blocked (or the next) :meth:`get` return None. Nothing to wake once the session is closed."""
        self._put_wake(self.WAKE)

    def _put_wake(self, attachment: bytes) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._session.put(self._key, b"", attachment=attachment, allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def _payload(self, sample: Any) -> bytes | None:
        att = sample.attachment
        if att is not None and att.to_bytes() in (self.WAKE, self.ALARM):
            return None
        return sample.payload.to_bytes()

    def _is_alarm(self, sample: Any) -> bool:
        att = sample.attachment
        return att is not None and att.to_bytes() == self.ALARM

    def _alarm_fired(self) -> None:
        self._put_wake(self.ALARM)


class _Alarm:
    """One thread that calls ``fire()`` at the deadline last armed (``time.monotonic()`` s). Arming
    again moves the deadline; a deadline that has passed fires once."""

    def __init__(self, fire: Any) -> None:
        self._fire = fire
        self._lock = threading.Lock()
        self._deadline: float | None = None
        self._sleeping_until: float | None = None  # the deadline the thread waits for (None: none)
        self._wake = Wake()
        threading.Thread(target=self._run, name="inbox-alarm", daemon=True).start()

    def arm(self, deadline: float) -> None:
        with self._lock:
            self._deadline = deadline
            # the thread sleeps until an earlier deadline: it finds this one when it wakes
            early = self._sleeping_until is not None and self._sleeping_until <= deadline
        if not early:
            self._wake.set()

    def _run(self) -> None:
        while True:
            with self._lock:
                d = self._deadline
                self._sleeping_until = d
            if d is None:
                self._wake.wait()
                continue
            left = d - time.monotonic()
            if left > 0:
                self._wake.wait(timeout=left)
                continue
            with self._lock:
                if self._deadline != d:
                    continue  # armed again meanwhile
                self._deadline = None
            self._fire()


#: zenoh priority of rare, awaited answers (the netem node's acks): a queue of their own on every link,
#: above the DATA of the 100 Hz streams (states, poses, stats), so a full stream queue neither drops
#: nor holds them
CONTROL_PRIORITY = zenoh.Priority.DATA_HIGH


def declare_lockstep_publisher(
    session: Any, key: str, *, express: bool = True, priority: zenoh.Priority | None = None
) -> zenoh.Publisher:
    """A publisher for lockstep traffic: reliable and ``CongestionControl.BLOCK``.

    The default (DROP) silently loses messages under bursts and a lockstep barrier then waits
    forever. ``express=True`` (the default here) skips zenoh's batching: the raw hop benchmark showed
    no difference, but a full lockstep step (4 sequential legs through the router) went from
    7.9 to 4.8 ms per step with it (4 agents, 100 Hz, both measured under the same load).
    """
    kw: dict[str, Any] = dict(
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
        express=express,
    )
    if priority is not None:
        kw["priority"] = priority
    return session.declare_publisher(key, **kw)


class MatchingFlag:
    """Whether ``publisher`` has a matching subscriber now (truthy). zenoh's matching listener keeps
    the newest status in its own ring (``RingChannel(1)``): a test is one ``try_recv`` (~0.1 us
    here, against ~1.4 us for ``publisher.matching_status``) and no Python thread runs per change.
    For messages that cost more to build than to skip (``if heard: pub.put(wire.encode(msg))``)
    and that no one in the loop needs, such as the pose an agent of a hub sends for recorders. A put
    with no matching subscriber goes nowhere, so skipping it changes nothing a subscriber sees (the
    first samples after a subscriber appears may be missed either way)."""

    __slots__ = ("matching", "_listener")

    def __init__(self, publisher: Any) -> None:
        self._listener = publisher.declare_matching_listener(zenoh.handlers.RingChannel(1))
        self.matching = bool(publisher.matching_status.matching)  # changes from now on: in the ring

    def __bool__(self) -> bool:
        status = self._listener.try_recv()
        if status is not None:
            self.matching = bool(status.matching)
        return self.matching


def wait_matching(publisher: Any, timeout: float) -> bool:
    """Wait until ``publisher`` has at least one matching subscriber (True) or ``timeout`` s pass.

    A sample published before the subscriber is known is lost: gate step 0 on this (or on
    liveliness tokens, :func:`wait_tokens`).
    """
    deadline = time.monotonic() + timeout
    while not publisher.matching_status.matching:
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.001)
    return True


def alive_tokens(session: Any, key_expr: str, *, timeout: float = 1.0) -> set[str]:
    """Keys of the liveliness tokens matching ``key_expr`` alive now (a liveliness query)."""
    out: set[str] = set()
    for reply in session.liveliness().get(key_expr, timeout=timeout):
        ok = reply.ok
        if ok is not None:
            out.add(str(ok.key_expr))
    return out


def wait_tokens(session: Any, key_expr: str, expected: set[str] | int, timeout: float) -> set[str]:
    """Poll liveliness until the tokens matching ``key_expr`` include ``expected`` (a set of
    keys) or number at least ``expected`` (an int). Returns the tokens seen; raises
    TimeoutError (with what was seen) after ``timeout`` s.
    """
    deadline = time.monotonic() + timeout
    while True:
        seen = alive_tokens(session, key_expr, timeout=max(0.05, min(1.0, deadline - time.monotonic())))
        if (len(seen) >= expected) if isinstance(expected, int) else set(expected) <= seen:
            return seen
        if time.monotonic() >= deadline:
            raise TimeoutError(f"liveliness {key_expr}: expected {expected!r}, saw {sorted(seen)}")
        time.sleep(0.005)


def free_tcp_port() -> int:
    """A TCP port free on 127.0.0.1 right now (bind to port 0 and release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK_HOST, 0))
        return s.getsockname()[1]
