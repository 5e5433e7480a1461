"""The hosts file of `fleet run --hosts` (fleet/apps/hosts.py): validation with the field named, and the
commands it makes (printed for other machines, `ip netns exec` for namespaces here). No processes."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from fleet.apps.hosts import HostsError, load_hosts, parse_hosts, plan_run
from fleet.transport.session import is_loopback_endpoint

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "scenarios" / "paper.toml"

GOOD = """
[hosts.a]
address = "192.0.2.10"
nodes = ["router"]
[hosts.b]
address = "192.0.2.11"
nodes = ["plant", "netem", "agent:1"]
[hosts.c]
address = "192.0.2.12"
nodes = ["agent:2", "agent:3", "agent:4"]
"""


def parse(text: str):
    import tomllib

    return parse_hosts(tomllib.loads(text), source="h.toml")


def test_good_file():
    h = parse(GOOD)
    assert [x.name for x in h.hosts] == ["a", "b", "c"] and h.routers == "one" and h.port == 7447
    assert h.router_host.name == "a" and not h.local
    assert {i: x.name for i, x in h.agents().items()} == {1: "b", 2: "c", 3: "c", 4: "c"}
    h.check_vessels(n=4)


@pytest.mark.parametrize("text, field", [
    (GOOD.replace('"agent:2", ', ""), "no host runs agent:2"),
    (GOOD.replace('"agent:2"', '"agnt:2"'), "hosts.c.nodes[0]: unknown node 'agnt:2'"),
    (GOOD.replace('"agent:2"', '"agent:1"'), "hosts.c.nodes[0]: agent:1 is also on hosts.b"),
    (GOOD.replace('nodes = ["router"]', "nodes = []"), "hosts.*.nodes: no host runs the router"),
    (GOOD.replace('"plant", ', ""), "no host runs the plant"),
    (GOOD.replace('"192.0.2.11"', '"192.0.2.10"'), "hosts.b.address: 192.0.2.10 is also hosts.a's"),
    (GOOD.replace('"192.0.2.11"', '"0.0.0.0"'), "hosts.b.address: '0.0.0.0': a host's own address"),
    (GOOD.replace('"192.0.2.11"', '"hostname"'), "hosts.b.address: 'hostname' is not an IP address"),
    (GOOD.replace('address = "192.0.2.12"\n', ""), "hosts.c.address: missing"),
    (GOOD.replace('[hosts.a]\n', '[hosts.a]\nnetns = "ns-a"\n'), "hosts.b.netns: missing"),
    (GOOD.replace('[hosts.a]\n', '[hosts.a]\nnetns = "a b"\n'), "hosts.a.netns"),
    (GOOD.replace('[hosts.a]\n', '[hosts.a]\nport = 1\n'), "hosts.a.port: unknown field"),
    ('[run]\nrouters = "mesh"\n' + GOOD, "run.routers: 'mesh'"),
    ('[run]\nport = 70000\n' + GOOD, "run.port: 70000"),
    ("[nodes]\n" + GOOD, "nodes: unknown table"),
    ("", "hosts: expected at least one"),
])
def test_errors_name_the_field(text, field):
    with pytest.raises(HostsError) as ei:
        h = parse(text)
        h.check_vessels(n=4)
    assert str(ei.value).startswith("h.toml: ") and field in str(ei.value), str(ei.value)


def test_vessel_count_is_checked():
    with pytest.raises(HostsError, match="agent:4 but the scenario has 3 vessels"):
        parse(GOOD).check_vessels(n=3)
    with pytest.raises(HostsError, match="no host runs agent:5"):
        parse(GOOD).check_vessels(n=5)


def test_bad_toml_names_the_file(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("[hosts.a\n")
    with pytest.raises(HostsError, match=r"x.toml: not valid TOML"):
        load_hosts(p)
    with pytest.raises(HostsError, match=r"nope.toml: cannot read"):
        load_hosts(tmp_path / "nope.toml")


def _flag_values(argv, flag):
    return [argv[i + 1] for i, a in enumerate(argv) if a == flag]


@pytest.mark.parametrize("routers", ["one", "per-host"])
def test_plan_listen_only_routers_and_connect_explicitly(routers):
    h = parse(f'[run]\nrouters = "{routers}"\nport = 9000\n' + GOOD)
    plan = plan_run(h, n=4, run_id="r1", node_args=["s.toml", "--run", "r1"], prog=["fleet"], result="out.npz")
    assert [ln.name for ln in plan.nodes] == ["netem", "agent1", "agent2", "agent3", "agent4", "plant"]
    assert plan.router_endpoint == "tcp/192.0.2.10:9000"
    main = plan.routers[0]
    assert main.host.name == "a" and _flag_values(main.argv, "--listen")[0] == "tcp/192.0.2.10:9000"
    assert "--allow-nonlocal" in main.argv and _flag_values(main.argv, "--run") == ["r1"]
    if routers == "one":
        assert len(plan.routers) == 1
        for ln in plan.nodes:  # every node connects to the main router, listens nowhere
            assert _flag_values(ln.argv, "--connect") == ["tcp/192.0.2.10:9000"] and "--listen" not in ln.argv
    else:
        assert [r.host.name for r in plan.routers] == ["a", "b", "c"]
        for r in plan.routers[1:]:  # a host router listens on its own loopback only, connects to the main one
            assert _flag_values(r.argv, "--listen") == ["tcp/127.0.0.1:9000"]
            assert _flag_values(r.argv, "--connect") == ["tcp/192.0.2.10:9000"]
        for ln in plan.nodes:
            assert _flag_values(ln.argv, "--connect") == ["tcp/127.0.0.1:9000"] and "--allow-nonlocal" not in ln.argv
    for ln in plan.routers + plan.nodes:
        for ep in _flag_values(ln.argv, "--listen"):  # non-loopback listeners: the main router only
            assert is_loopback_endpoint(ep) or ln is main, (ln.name, ep)
    assert _flag_values(plan.nodes[-1].argv, "--result") == ["out.npz"]
    assert plan.nodes[1].argv[:4] == ("fleet", "agent", "--id", "1")


def test_plan_in_namespaces_and_monitor_socket():
    text = GOOD.replace("[hosts.a]\n", '[hosts.a]\nnetns = "ns-a"\n').replace(
        "[hosts.b]\n", '[hosts.b]\nnetns = "ns-b"\n').replace("[hosts.c]\n", '[hosts.c]\nnetns = "ns-c"\n')
    h = parse(text)
    assert h.local
    plan = plan_run(h, n=4, run_id="r1", node_args=[], prog=["py"], monitor_socket="/tmp/x/router.sock")
    assert plan.routers[0].local_argv()[:5] == ["ip", "netns", "exec", "ns-a", "py"]
    assert "unixsock-stream//tmp/x/router.sock" in _flag_values(plan.routers[0].argv, "--listen")
    assert plan.monitor_endpoint == "unixsock-stream//tmp/x/router.sock"
    assert plan.nodes[-1].local_argv()[:4] == ["ip", "netns", "exec", "ns-b"]


def test_fleet_run_print(tmp_path):
    """`fleet run --hosts FILE --print`: one block per host with the exact commands; nothing starts."""
    f = tmp_path / "hosts.toml"
    f.write_text(GOOD)
    r = subprocess.run([sys.executable, "-m", "fleet", "run", str(PAPER), "--hosts", str(f), "--print", "--run",
                        "demo", "--t-end", "5"], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 0, r.stderr
    blocks = [b for b in r.stdout.split("# host ")[1:]]
    assert [b.split(":")[0] for b in blocks] == ["a", "b", "c"]
    cmds = {b.split(":")[0]: [shlex.split(ln.rstrip(" &")) for ln in b.splitlines()[1:] if ln.strip()] for b in blocks}
    assert cmds["a"] == [["fleet", "router", "--listen", "tcp/192.0.2.10:7447", "--allow-nonlocal", "--run", "demo"]]
    assert [c[1] for c in cmds["b"]] == ["netem", "agent", "plant"]
    assert [c[3] for c in cmds["c"]] == ["2", "3", "4"]
    for c in cmds["b"] + cmds["c"]:
        assert c[c.index("--t-end") + 1] == "5.0"
        assert _flag_values(c, "--connect") == ["tcp/192.0.2.10:7447"] and _flag_values(c, "--run") == ["demo"]


def test_fleet_run_refuses_other_machines_without_print(tmp_path):
    f = tmp_path / "hosts.toml"
    f.write_text(GOOD)
    r = subprocess.run([sys.executable, "-m", "fleet", "run", str(PAPER), "--hosts", str(f)], capture_output=True,
                       text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "use --print" in r.stderr, r.stderr
    f.write_text(GOOD.replace('"agent:2", ', ""))
    r = subprocess.run([sys.executable, "-m", "fleet", "run", str(PAPER), "--hosts", str(f), "--print"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "no host runs agent:2" in r.stderr, r.stderr


def test_wire_stamps_are_compatible():
    """Pose.wall / Pose.plant_wall and Telemetry.link_delays / state_delay were appended with defaults:
    a payload without them (an older sender) still decodes; a negative or NaN stamp is refused."""
    import msgspec

    from fleet.transport import wire

    z6 = [0.0] * 6
    old = msgspec.msgpack.encode(["Pose", 1, 2, 5, 0.05, 5, z6, z6])
    p = wire.Decoder(wire.Pose).decode(old)
    assert p is not None and p.wall == 0.0 and p.plant_wall == 0.0
    new = wire.Pose(src=2, step=5, t=0.05, seq=5, eta=tuple(z6), nu=tuple(z6), wall=1.7e9, plant_wall=1.7e9 - 1e-3)
    assert wire.Decoder(wire.Pose).decode(wire.encode(new)) == new
    for bad in (-1.0, float("nan")):
        d = wire.Decoder(wire.Pose)
        assert d.decode(msgspec.msgpack.encode(["Pose", 1, 2, 5, 0.05, 5, z6, z6, bad])) is None and d.dropped == 1
    th = tuple([0.0] * 24)
    tm = wire.Telemetry(vessel=1, step=1, t=0.0, e=tuple(z6), z=tuple(z6), v_tilde=tuple(z6), theta=th,
                        vartheta=tuple(z6), tau=tuple(z6), link_delays={2: (1.5, 4.0, 100)}, state_delay=(0.5, 1.0, 100))
    assert wire.Decoder(wire.Telemetry).decode(wire.encode(tm)) == tm


def test_missing_namespace_is_named(tmp_path):
    text = "\n".join(ln for ln in GOOD.splitlines())
    for h in "abc":
        text = text.replace(f"[hosts.{h}]\n", f'[hosts.{h}]\nnetns = "fleet-none-{h}"\n')
    h = parse(text)
    (tmp_path / "fleet-none-a").touch()
    with pytest.raises(HostsError, match=r"hosts.b.netns: no network namespace 'fleet-none-b'"):
        h.check_netns(netns_dir=str(tmp_path))
