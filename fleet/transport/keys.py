"""The one place that builds Zenoh key expressions (and viser scene names).

Every key lives under ``fleet/<run>/...`` so that two runs sharing one router never
see each other's traffic. Vessel ids are 1-based integers. All functions are
keyword-only so call sites read unambiguously::

    keys.pose_tx(run="demo", vessel=3)      # 'fleet/demo/vessel/3/tx'
    keys.all_vessels(run="demo", leaf="tx") # 'fleet/demo/vessel/*/tx'
    keys.parse_vessel('fleet/demo/vessel/3/tx')  # 3

Layout::

    fleet/<run>/vessel/<i>/state       plant -> agents, viewer   (wire.VesselState)
    fleet/<run>/vessel/<i>/tx          agent i -> netem          (wire.Pose)
    fleet/<run>/vessel/<i>/rx          netem -> agent i          (wire.PoseBundle)
    fleet/<run>/vessel/<i>/tau         agent i -> plant          (wire.Control)
    fleet/<run>/vessel/<i>/telemetry   agent i -> viewer, logger (wire.Telemetry, while one listens)
    fleet/<run>/vessel/<i>/report      agent i -> launcher       (wire.Telemetry, 2 Hz and the last step)
    fleet/<run>/formation              viewer/cli -> agents      (wire.Formation)
    fleet/<run>/netem/config           viewer/cli -> netem       (wire.NetemConfig)
    fleet/<run>/netem/ack              netem -> viewer/cli       (wire.NetemAck)
    fleet/<run>/netem/stats            netem -> viewer           (wire.LinkStatsMsg)
    fleet/<run>/clock                  plant -> all              (wire.Clock)
    fleet/<run>/info                   plant's queryable         (wire.RunInfo: scenario text + options)
    fleet/<run>/command                cli/viewer -> plant       (wire.Command)
    fleet/<run>/hello                  any node -> launcher      (wire.Hello / wire.Ready)
    fleet/<run>/alive/<role>/<ident>   liveliness tokens
"""

from __future__ import annotations

import re

__all__ = [
    "ROOT",
    "VESSEL_LEAVES",
    "ROLES",
    "validate_run",
    "plant_state",
    "pose_tx",
    "pose_rx",
    "control",
    "telemetry",
    "report",
    "formation",
    "netem_config",
    "netem_ack",
    "link_stats",
    "clock",
    "run_info",
    "command",
    "hello",
    "liveliness",
    "all_liveliness",
    "run_prefix",
    "run_all",
    "all_vessels",
    "parse_vessel",
    "parse_liveliness",
    "scene_name",
]

ROOT = "fleet"
#: leaf names used under ``fleet/<run>/vessel/<i>/``
VESSEL_LEAVES = ("state", "tx", "rx", "tau", "telemetry", "report")
#: node roles that declare liveliness tokens (others are accepted if they match _IDENT_RE)
ROLES = ("router", "plant", "agent", "netem", "viewer", "launcher", "logger", "cli")

_RUN_RE = re.compile(r"[A-Za-z0-9_-]+")
_IDENT_RE = re.compile(r"[A-Za-z0-9_-]+")
_VESSEL_KEY_RE = re.compile(r"^fleet/[A-Za-z0-9_-]+/vessel/([1-9][0-9]*)(?:/.*)?$")
_ALIVE_KEY_RE = re.compile(r"^fleet/([A-Za-z0-9_-]+)/alive/([A-Za-z0-9_-]+)/([A-Za-z0-9_-]+)$")


def validate_run(run: str) -> str:
    """Return ``run`` if it is a valid run id (``[A-Za-z0-9_-]+``), else raise ValueError."""
    if not isinstance(run, str) or _RUN_RE.fullmatch(run) is None:
        raise ValueError(f"invalid run id {run!r}: must match [A-Za-z0-9_-]+")
    return run


def _vessel(vessel: int) -> int:
    # bool is an int subclass: refuse it explicitly (vessel=True is a bug, not vessel 1)
    if isinstance(vessel, bool) or not isinstance(vessel, int) or vessel < 1:
        raise ValueError(f"invalid vessel id {vessel!r}: vessel ids are integers >= 1")
    return vessel


def _ident(kind: str, value: str | int) -> str:
    s = str(value)
    if isinstance(value, bool) or _IDENT_RE.fullmatch(s) is None:
        raise ValueError(f"invalid {kind} {value!r}: must match [A-Za-z0-9_-]+")
    return s


def run_prefix(*, run: str) -> str:
    """``fleet/<run>``."""
    return f"{ROOT}/{validate_run(run)}"


def run_all(*, run: str) -> str:
    """``fleet/<run>/**``: everything of one run (for loggers/recorders)."""
    return f"{run_prefix(run=run)}/**"


def _vessel_key(run: str, vessel: int, leaf: str) -> str:
    return f"{ROOT}/{validate_run(run)}/vessel/{_vessel(vessel)}/{leaf}"


def plant_state(*, run: str, vessel: int) -> str:
    """``fleet/<run>/vessel/<i>/state``: the plant's state of vessel i (true + measured)."""
    return _vessel_key(run, vessel, "state")


def pose_tx(*, run: str, vessel: int) -> str:
    """``fleet/<run>/vessel/<i>/tx``: the pose agent i sends towards its neighbours (to netem)."""
    return _vessel_key(run, vessel, "tx")


def pose_rx(*, run: str, vessel: int) -> str:
    """``fleet/<run>/vessel/<i>/rx``: what netem delivers to agent i (a PoseBundle)."""
    return _vessel_key(run, vessel, "rx")


def control(*, run: str, vessel: int) -> str:
    """``fleet/<run>/vessel/<i>/tau``: agent i's control input for the plant."""
    return _vessel_key(run, vessel, "tau")


def telemetry(*, run: str, vessel: int) -> str:
    """``fleet/<run>/vessel/<i>/telemetry``: agent i's internal signals."""
    return _vessel_key(run, vessel, "telemetry")


def report(*, run: str, vessel: int) -> str:
    """``fleet/<run>/vessel/<i>/report``: agent i's telemetry for the launcher's report and status
    line, at a low rate whoever listens (the ``telemetry`` key carries it at the telemetry rate, but
    only while someone subscribes there)."""
    return _vessel_key(run, vessel, "report")


def formation(*, run: str) -> str:
    """``fleet/<run>/formation``: the versioned formation (Delta_ij, h_i)."""
    return f"{run_prefix(run=run)}/formation"


def netem_config(*, run: str) -> str:
    """``fleet/<run>/netem/config``: netem configuration requests."""
    return f"{run_prefix(run=run)}/netem/config"


def netem_ack(*, run: str) -> str:
    """``fleet/<run>/netem/ack``: netem's answer to a configuration request."""
    return f"{run_prefix(run=run)}/netem/ack"


def link_stats(*, run: str) -> str:
    """``fleet/<run>/netem/stats``: per-link statistics."""
    return f"{run_prefix(run=run)}/netem/stats"


def clock(*, run: str) -> str:
    """``fleet/<run>/clock``: the plant's sim clock."""
    return f"{run_prefix(run=run)}/clock"


def run_info(*, run: str) -> str:
    """``fleet/<run>/info``: the run's description (scenario text and options), a queryable of the plant."""
    return f"{run_prefix(run=run)}/info"


def membership(*, run: str) -> str:
    """``fleet/<run>/membership``: the agents the plant serves from a step on (wire.Membership)."""
    return f"{run_prefix(run=run)}/membership"


def command(*, run: str) -> str:
    """``fleet/<run>/command``: plant commands (pause/resume/reset/disturbance/noise/stop)."""
    return f"{run_prefix(run=run)}/command"


def hello(*, run: str) -> str:
    """``fleet/<run>/hello``: start-up handshake (wire.Hello / wire.Ready)."""
    return f"{run_prefix(run=run)}/hello"


def liveliness(*, run: str, role: str, ident: str | int) -> str:
    """``fleet/<run>/alive/<role>/<ident>``: a node's liveliness token."""
    return f"{run_prefix(run=run)}/alive/{_ident('role', role)}/{_ident('ident', ident)}"


def all_liveliness(*, run: str, role: str | None = None) -> str:
    """``fleet/<run>/alive/**`` or ``fleet/<run>/alive/<role>/*``."""
    if role is None:
        return f"{run_prefix(run=run)}/alive/**"
    return f"{run_prefix(run=run)}/alive/{_ident('role', role)}/*"


def parse_liveliness(key: str) -> tuple[str, str, str]:
    """``'fleet/r/alive/agent/3'`` -> ``('r', 'agent', '3')``; ValueError if not a token key."""
    m = _ALIVE_KEY_RE.match(str(key))
    if m is None:
        raise ValueError(f"not a liveliness key: {key!r}")
    return m.group(1), m.group(2), m.group(3)


def all_vessels(*, run: str, leaf: str) -> str:
    """``fleet/<run>/vessel/*/<leaf>``: one leaf of every vessel (a wildcard subscription)."""
    if leaf not in VESSEL_LEAVES:
        raise ValueError(f"unknown vessel leaf {leaf!r}; expected one of {VESSEL_LEAVES}")
    return f"{ROOT}/{validate_run(run)}/vessel/*/{leaf}"


def parse_vessel(key: object) -> int:
    """Vessel id from a key such as ``fleet/<run>/vessel/<i>/tx`` (str or zenoh.KeyExpr).

    Raises ValueError if the key is not a vessel key.
    """
    m = _VESSEL_KEY_RE.match(str(key))
    if m is None:
        raise ValueError(f"not a vessel key: {key!r}")
    return int(m.group(1))


def scene_name(vessel: int) -> str:
    """viser scene node of vessel i: ``/fleet/vessel/<i>`` (same hierarchy as the keys)."""
    return f"/{ROOT}/vessel/{_vessel(vessel)}"
