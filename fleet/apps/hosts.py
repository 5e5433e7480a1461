"""Which fleet nodes run on which host: the TOML file of `fleet run --hosts FILE`.

```toml
[run]                      # optional
routers = "one"            # "one": every node connects to the one router (default);
                           # "per-host": a router on every host (on its 127.0.0.1), linked to the main one
port = 7447                # the routers' TCP port on every host (default 7447)

[hosts.a]
address = "10.213.0.2"     # the host's address on the fleet's network (the main router listens here)
netns = "fleet-a"          # optional: this "host" is a network namespace on this machine
nodes = ["router"]

[hosts.b]
address = "10.213.0.3"
netns = "fleet-b"
nodes = ["plant", "netem"]

[hosts.c]
address = "10.213.0.4"
netns = "fleet-c"
nodes = ["agent:1", "agent:2"]
```

Nodes: ``router`` (exactly one host), ``plant``, ``netem`` (once each) and ``agent:I`` (every vessel
1..N exactly once, N from the scenario). When every host has a ``netns``, `fleet run --hosts FILE`
starts each node here with ``ip netns exec NETNS`` (as root; the namespaces must exist, with their
addresses and their ``lo`` up). Without ``netns`` (or with ``--print``) it prints the command to run
on each machine instead. A file with errors is refused before anything starts, the field named
(``hosts.c.nodes[1]: unknown node 'agnt:2' ...``).

Network safety: the routers are the only listeners on a non-loopback address (the host's
``address``, with ``--allow-nonlocal``: the explicit multi-host option); nodes only connect. With
``per-host`` routers the nodes connect to their own host's 127.0.0.1 and only the routers cross hosts.
"""

from __future__ import annotations

import ipaddress
import re
import shlex
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["HostsError", "Host", "HostsFile", "Launch", "Plan", "load_hosts", "parse_hosts", "plan_run", "ROUTERS"]

ROUTERS = ("one", "per-host")
DEFAULT_PORT = 7447
_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,40}$")
_NETNS_RE = re.compile(r"^[A-Za-z0-9_.-]{1,40}$")
_NODE_RE = re.compile(r"^(router|plant|netem|agent:([1-9][0-9]*))$")
_NODE_HELP = "expected router, plant, netem or agent:I (I = 1, 2, ...)"


class HostsError(ValueError):
    """A hosts file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Host:
    name: str
    address: str
    netns: str | None
    nodes: tuple[str, ...]


@dataclass(frozen=True)
class HostsFile:
    source: str
    hosts: tuple[Host, ...]
    routers: str = "one"
    port: int = DEFAULT_PORT

    @property
    def router_host(self) -> Host:
        return next(h for h in self.hosts if "router" in h.nodes)

    @property
    def local(self) -> bool:
        """Every host is a network namespace on this machine (so the launcher can start them)."""
        return all(h.netns for h in self.hosts)

    def check_netns(self, *, netns_dir: str = "/run/netns") -> None:
        """Every host's namespace exists here (``ip netns add`` makes ``/run/netns/NAME``)."""
        for h in self.hosts:
            if h.netns and not (Path(netns_dir) / h.netns).exists():
                raise HostsError(f"{self.source}: hosts.{h.name}.netns: no network namespace {h.netns!r} on this "
                                 f"machine (`ip netns add {h.netns}`, as root, with {h.address} on an interface "
                                 f"inside it and its lo up)")

    def agents(self) -> dict[int, Host]:
        return {int(nd.split(":")[1]): h for h in self.hosts for nd in h.nodes if nd.startswith("agent:")}

    def check_vessels(self, *, n: int) -> None:
        """Every vessel 1..n has exactly one agent (raises HostsError naming what is missing/extra)."""
        ids = set(self.agents())
        missing = sorted(set(range(1, n + 1)) - ids)
        extra = sorted(ids - set(range(1, n + 1)))
        if missing:
            raise HostsError(f"{self.source}: hosts.*.nodes: no host runs agent:{missing[0]} "
                             f"(the scenario has {n} vessels: agent:1 .. agent:{n})")
        if extra:
            raise HostsError(f"{self.source}: hosts.{self.agents()[extra[0]].name}.nodes: agent:{extra[0]} "
                             f"but the scenario has {n} vessels")


def _err(source: str, where: str, what: str) -> HostsError:
    return HostsError(f"{source}: {where}: {what}")


def parse_hosts(data: dict[str, Any], *, source: str = "<hosts>") -> HostsFile:
    """Validate a parsed hosts TOML (see the module docstring); raises HostsError naming the field."""
    if not isinstance(data, dict):
        raise _err(source, "(top level)", "expected a table")
    unknown = sorted(set(data) - {"run", "hosts"})
    if unknown:
        raise _err(source, unknown[0], "unknown table (expected [run] and [hosts.NAME])")
    run = data.get("run", {})
    if not isinstance(run, dict):
        raise _err(source, "run", "expected a table")
    bad = sorted(set(run) - {"routers", "port"})
    if bad:
        raise _err(source, f"run.{bad[0]}", "unknown field (expected routers, port)")
    routers = run.get("routers", "one")
    if routers not in ROUTERS:
        raise _err(source, "run.routers", f"{routers!r}: expected one of {', '.join(ROUTERS)}")
    port = run.get("port", DEFAULT_PORT)
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise _err(source, "run.port", f"{port!r}: expected an integer 1..65535")
    hosts_t = data.get("hosts")
    if not isinstance(hosts_t, dict) or not hosts_t:
        raise _err(source, "hosts", "expected at least one [hosts.NAME] table")
    hosts: list[Host] = []
    seen_nodes: dict[str, str] = {}
    seen_addr: dict[str, str] = {}
    seen_ns: dict[str, str] = {}
    for name, t in hosts_t.items():
        where = f"hosts.{name}"
        if not _NAME_RE.match(name):
            raise _err(source, where, "a host name is letters, digits, '_' or '-'")
        if not isinstance(t, dict):
            raise _err(source, where, "expected a table")
        bad = sorted(set(t) - {"address", "netns", "nodes"})
        if bad:
            raise _err(source, f"{where}.{bad[0]}", "unknown field (expected address, netns, nodes)")
        addr = t.get("address")
        if not isinstance(addr, str):
            raise _err(source, f"{where}.address", "missing (the host's IP address, e.g. \"10.213.0.2\")")
        try:
            ip = ipaddress.ip_address(addr)
        except ValueError:
            raise _err(source, f"{where}.address", f"{addr!r} is not an IP address") from None
        if ip.is_unspecified or ip.is_multicast:
            raise _err(source, f"{where}.address", f"{addr!r}: a host's own address, not a wildcard or multicast")
        if addr in seen_addr:
            raise _err(source, f"{where}.address", f"{addr} is also hosts.{seen_addr[addr]}'s")
        seen_addr[addr] = name
        netns = t.get("netns")
        if netns is not None:
            if not isinstance(netns, str) or not _NETNS_RE.match(netns):
                raise _err(source, f"{where}.netns", f"{netns!r}: a namespace name (letters, digits, '_.-')")
            if netns in seen_ns:
                raise _err(source, f"{where}.netns", f"{netns} is also hosts.{seen_ns[netns]}'s")
            seen_ns[netns] = name
        nodes = t.get("nodes", [])
        if not isinstance(nodes, list):
            raise _err(source, f"{where}.nodes", "expected a list of node names")
        for k, nd in enumerate(nodes):
            if not isinstance(nd, str) or not _NODE_RE.match(nd):
                raise _err(source, f"{where}.nodes[{k}]", f"unknown node {nd!r} ({_NODE_HELP})")
            if nd in seen_nodes:
                raise _err(source, f"{where}.nodes[{k}]", f"{nd} is also on hosts.{seen_nodes[nd]}")
            seen_nodes[nd] = name
        hosts.append(Host(name=name, address=addr, netns=netns, nodes=tuple(nodes)))
    for role in ("router", "plant", "netem"):
        if role not in seen_nodes:
            raise _err(source, "hosts.*.nodes", f"no host runs the {role}")
    if seen_ns and len(seen_ns) != len(hosts):
        without = next(h.name for h in hosts if not h.netns)
        raise _err(source, f"hosts.{without}.netns", "missing: either every host is a namespace here or none is")
    return HostsFile(source=source, hosts=tuple(hosts), routers=routers, port=port)


def load_hosts(path: str | Path) -> HostsFile:
    """Read and validate a hosts TOML file (raises HostsError with the file and field named)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise HostsError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise HostsError(f"{p}: not valid TOML: {exc}") from None
    return parse_hosts(data, source=str(p))


# ------------------------------------------------------------------------------------------------
# the commands of a run


@dataclass(frozen=True)
class Launch:
    """One process of the run: ``argv`` as run on its host; ``netns`` when that host is a namespace here."""

    name: str
    host: Host
    argv: tuple[str, ...]
    netns: str | None = None

    def local_argv(self) -> list[str]:
        """The command that starts it from this machine (``ip netns exec NETNS ...`` for a namespace)."""
        return (["ip", "netns", "exec", self.netns] if self.netns else []) + list(self.argv)


@dataclass(frozen=True)
class Plan:
    routers: tuple[Launch, ...]
    """main router first, then per-host routers"""
    nodes: tuple[Launch, ...]
    """netem, agents by id, plant last"""
    router_endpoint: str
    """the main router's endpoint on the fleet's network"""
    monitor_endpoint: str | None = None
    """where the launcher's own client connects (a unix socket of the main router), if launched here"""
    notes: tuple[str, ...] = field(default=())

    def text(self, *, netns_prefix: bool = True) -> str:
        """The commands per host, in start order within each host (routers before nodes)."""
        out: list[str] = []
        for note in self.notes:
            out.append(f"# {note}")
        by_host: dict[str, list[Launch]] = {}
        for ln in self.routers + self.nodes:
            by_host.setdefault(ln.host.name, []).append(ln)
        for name, lns in by_host.items():
            h = lns[0].host
            where = f" (netns {h.netns})" if h.netns else ""
            out.append(f"# host {name}: {h.address}{where}")
            for ln in lns:
                argv = ln.local_argv() if netns_prefix else list(ln.argv)
                out.append(shlex.join(argv) + (" &" if ln is not lns[-1] else ""))
        return "\n".join(out)


def plan_run(
    hosts: HostsFile, *, n: int, run_id: str, node_args: list[str], prog: list[str], result: str | None = None,
    monitor_socket: str | None = None, port: int | None = None,
) -> Plan:
    """The processes of one run over ``hosts``.

    ``node_args``: what every node gets (scenario path, --controller, --run, --time-mode, ...), without
    zenoh endpoints; ``prog``: the fleet command (``["fleet"]`` to print, ``[python, "-m", "fleet"]``
    to start here); ``result``: the plant's ``--result`` file; ``monitor_socket``: a unix socket path on
    which the main router also listens, for a launcher on this machine; ``port`` overrides ``run.port``.
    """
    hosts.check_vessels(n=n)
    port = hosts.port if port is None else int(port)
    main = hosts.router_host
    main_ep = f"tcp/{_host_for_endpoint(main.address)}:{port}"
    local_ep = f"tcp/127.0.0.1:{port}"
    routers: list[Launch] = []
    listen = ["--listen", main_ep] + (["--listen", f"unixsock-stream/{monitor_socket}"] if monitor_socket else [])
    if hosts.routers == "per-host":
        listen += ["--listen", local_ep]
    routers.append(Launch("router", main, tuple(prog + ["router", *listen, "--allow-nonlocal", "--run", run_id]),
                          main.netns))
    if hosts.routers == "per-host":
        for h in hosts.hosts:
            if h is main:
                continue
            routers.append(Launch(f"router-{h.name}", h, tuple(prog + [
                "router", "--listen", local_ep, "--connect", main_ep, "--allow-nonlocal"]), h.netns))

    def connect(h: Host) -> list[str]:
        if hosts.routers == "per-host":
            return ["--connect", local_ep]
        return ["--connect", main_ep, "--allow-nonlocal"]

    nodes: list[Launch] = []
    where = {nd: h for h in hosts.hosts for nd in h.nodes}
    h = where["netem"]
    nodes.append(Launch("netem", h, tuple(prog + ["netem", *node_args, *connect(h)]), h.netns))
    for i in range(1, n + 1):
        h = where[f"agent:{i}"]
        nodes.append(Launch(f"agent{i}", h, tuple(prog + ["agent", "--id", str(i), *node_args, *connect(h)]), h.netns))
    h = where["plant"]
    res = ["--result", result] if result else []
    nodes.append(Launch("plant", h, tuple(prog + ["plant", *node_args, *connect(h), *res]), h.netns))
    notes = ()
    if not hosts.local:
        notes = (f"run id {run_id}: start the routers first, the plant last; every machine needs the scenario "
                 f"file at the same path and the fleet installed",)
    return Plan(routers=tuple(routers), nodes=tuple(nodes), router_endpoint=main_ep,
                monitor_endpoint=f"unixsock-stream/{monitor_socket}" if monitor_socket else None, notes=notes)


def _host_for_endpoint(address: str) -> str:
    return f"[{address}]" if ":" in address else address
