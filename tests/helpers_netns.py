"""Hosts made on this machine: network namespaces joined by veth pairs to a bridge (tests, benchmarks).

Layout (every address exists only inside namespaces this helper creates; the root namespace gets no
address, no interface and no route):

    <prefix>sw     the "switch": a bridge br0, one veth end pK per host (no address)
    <prefix><h>    one namespace per host: lo up, eth0 (the other veth end) with 10.213.0.(k+2)/24,
                   no default route (nothing leaves the /24)

The prefix is ``fleett<pid>-``: a leftover check at start deletes namespaces of a previous test process
that is gone (same prefix pattern, dead pid), never those of a live one. :meth:`NetnsHosts.close`
kills every process inside each namespace (``ip netns pids``) and deletes the namespaces, also when the
test failed (use it as a context manager / fixture with finally).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import time
from collections.abc import Sequence

import psutil

SUBNET = "10.213.0"
PREFIX_RE = re.compile(r"^fleett(\d+)-")


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


def _oper_up(ns: str, dev: str) -> bool:
    r = _ip("-n", ns, "-j", "link", "show", dev, check=False)
    try:
        return r.returncode == 0 and json.loads(r.stdout)[0].get("operstate") == "UP"
    except (ValueError, IndexError):
        return False


def netns_unavailable() -> str | None:
    """Why namespaces cannot be made here (None if they can): not root, no `ip`, or the kernel refuses."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) on this machine"
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    name = f"fleett{os.getpid()}-probe"
    r = _ip("netns", "add", name, check=False)
    if r.returncode != 0:
        return f"`ip netns add` failed: {r.stderr.strip()}"
    _ip("netns", "del", name, check=False)
    return None


def list_netns() -> list[str]:
    r = _ip("netns", "list", check=False)
    return [ln.split()[0] for ln in r.stdout.splitlines() if ln.strip()]


def netns_pids(ns: str) -> list[int]:
    r = _ip("netns", "pids", ns, check=False)
    return [int(x) for x in r.stdout.split() if x.isdigit()]


def kill_netns_processes(ns: str, sig: int = signal.SIGKILL) -> list[int]:
    """Send ``sig`` to every process inside namespace ``ns``; returns their pids."""
    pids = netns_pids(ns)
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, sig)
    return pids


def remove_stale() -> list[str]:
    """Delete namespaces left by earlier test processes that are gone (prefix fleett<dead pid>-)."""
    gone = []
    for ns in list_netns():
        m = PREFIX_RE.match(ns)
        if m and not psutil.pid_exists(int(m.group(1))):
            kill_netns_processes(ns)
            _ip("netns", "del", ns, check=False)
            gone.append(ns)
    return gone


def tc_netem_unavailable(ns: str, dev: str) -> str | None:
    """Try a netem qdisc on ``dev`` in ``ns`` (removed again); None if it works, else the kernel's answer."""
    r = _ip("netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem", "delay", "1ms", check=False)
    if r.returncode != 0:
        return f"`tc qdisc add ... netem` fails here: {r.stderr.strip() or r.returncode} (no sch_netem in this kernel)"
    _ip("netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root", check=False)
    return None


class NetnsHosts:
    """Namespaces ``<prefix><name>`` for each host name, on one /24 behind a bridge in ``<prefix>sw``."""

    def __init__(self, names: Sequence[str], *, tag: str = "") -> None:
        self.prefix = f"fleett{os.getpid()}-{tag}"
        self.names = list(names)
        self.switch = self.prefix + "sw"
        self.netns = {h: self.prefix + h for h in self.names}
        self.address = {h: f"{SUBNET}.{k + 2}" for k, h in enumerate(self.names)}
        self.created: list[str] = []

    def __enter__(self) -> NetnsHosts:
        try:
            self.create()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def create(self) -> None:
        remove_stale()
        for ns in [self.switch, *self.netns.values()]:
            if ns in list_netns():  # ours from an earlier fixture of this process that failed to close
                kill_netns_processes(ns)
                _ip("netns", "del", ns, check=False)
            _ip("netns", "add", ns)
            self.created.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        for k, h in enumerate(self.names):
            ns, port = self.netns[h], f"p{k}"
            _ip("link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name", port, "netns", self.switch)
            _ip("-n", self.switch, "link", "set", port, "master", "br0")
            _ip("-n", self.switch, "link", "set", port, "up")
            _ip("-n", ns, "addr", "add", f"{self.address[h]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
        # wait until every link is up (a bridge without STP forwards as soon as its ports are up)
        deadline = time.monotonic() + 30
        for h in self.names:
            while not (_oper_up(self.netns[h], "eth0") and _oper_up(self.switch, f"p{self.names.index(h)}")):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"veth of host {h} not up: {_ip('-n', self.netns[h], 'link', check=False).stdout}")
                time.sleep(0.01)

    def exec_argv(self, host: str, argv: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", self.netns[host], *argv]

    def kill_host(self, host: str, sig: int = signal.SIGKILL) -> list[int]:
        return kill_netns_processes(self.netns[host], sig)

    def close(self) -> None:
        """Kill every process inside our namespaces, then delete them (idempotent)."""
        for ns in self.created:
            kill_netns_processes(ns)
        for ns in self.created:
            deadline = time.monotonic() + 10
            while netns_pids(ns) and time.monotonic() < deadline:
                kill_netns_processes(ns)
                time.sleep(0.02)
            _ip("netns", "del", ns, check=False)
        self.created = []

    def hosts_toml(self, nodes: dict[str, Sequence[str]], *, routers: str = "one", port: int = 7447) -> str:
        """A `fleet run --hosts` file placing ``nodes[host]`` on each host."""
        lines = ["[run]", f'routers = "{routers}"', f"port = {port}", ""]
        for h in self.names:
            if h not in nodes:
                continue
            lst = ", ".join(f'"{n}"' for n in nodes[h])
            lines += [f"[hosts.{h}]", f'address = "{self.address[h]}"', f'netns = "{self.netns[h]}"',
                      f"nodes = [{lst}]", ""]
        return "\n".join(lines)
