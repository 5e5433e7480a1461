"""Opt-in zenoh user/password authentication (`--auth FILE`, issue 10): with it on, a client without
the credentials cannot join the fleet, so it can neither read it nor publish a Formation or netem
change to it; the fleet itself runs as without (lockstep == engine, max abs difference 0.0)."""

from __future__ import annotations

import pytest

from fleet.transport.session import make_config, read_credentials


def test_credentials_file_is_checked(tmp_path):
    good = tmp_path / "c.txt"
    good.write_text("# the fleet\nfleet:s3cret\n\nviewer:pw:with:colons\n")
    assert read_credentials(good) == [("fleet", "s3cret"), ("viewer", "pw:with:colons")]
    for text, what in (("fleet\n", "line 1"), ("\n# nothing\n", "no user:password"), ("a b:c\n", "line 1"),
                       (":pw\n", "line 1")):
        bad = tmp_path / "bad.txt"
        bad.write_text(text)
        with pytest.raises(ValueError, match=what):
            read_credentials(bad)
    with pytest.raises(ValueError, match="cannot read"):
        read_credentials(tmp_path / "missing.txt")


def test_router_gets_the_dictionary_and_clients_the_first_line(tmp_path):
    f = tmp_path / "c.txt"
    f.write_text("fleet:s3cret\nother:x\n")
    r = make_config(mode="router", listen=["tcp/127.0.0.1:7999"], auth_file=str(f))
    assert '"dictionary_file":"' + str(f) + '"' in r.get_json("transport/auth/usrpwd")
    c = make_config(mode="client", connect=["tcp/127.0.0.1:7999"], auth_file=str(f))
    assert '"user":"fleet"' in c.get_json("transport/auth/usrpwd")


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_fleet_with_auth_runs_and_refuses_a_client_without_it(tmp_path):
    import zenoh

    from helpers_proc import PAPER, fleet_run, fleet_sim, trace_diff

    cred = tmp_path / "cred.txt"
    cred.write_text("fleet:s3cret-test\n")
    wrong = tmp_path / "wrong.txt"
    wrong.write_text("fleet:guess\n")
    common = ["--t-end", "2", "--control-rate", "100", "--seed", "4"]
    fleet_sim([PAPER, *common, "--trace", tmp_path / "sim.npz"], timeout=300)
    with fleet_run([str(PAPER), *common, "--auth", str(cred), "--trace", str(tmp_path / "run.npz"), "--pace", "0.5"],
                   tmp_path, tag="auth") as fr:
        fr.wait_ready()
        refused = {}
        for name, f in (("none", None), ("wrong", str(wrong))):
            try:
                zenoh.open(make_config(mode="client", connect=[fr.endpoint], auth_file=f)).close()
                refused[name] = False
            except Exception as exc:  # noqa: BLE001 - zenoh.ZError: the router refused the transport
                refused[name] = "Unable to connect" in str(exc)
        ok = zenoh.open(make_config(mode="client", connect=[fr.endpoint], auth_file=str(cred)))
        ok.close()
        rc = fr.wait()
    assert refused == {"none": True, "wrong": True}, refused
    assert rc == 0, fr.diagnostics()
    diff = trace_diff(tmp_path / "run.npz", tmp_path / "sim.npz")
    assert max(diff.values()) == 0.0, diff


def test_bad_auth_file_is_a_clear_error(tmp_path, capsys):
    from fleet.apps.launcher import main

    bad = tmp_path / "c.txt"
    bad.write_text("no colon here\n")
    assert main(["scenarios/paper.toml", "--auth", str(bad)]) == 2
    assert "line 1: expected user:password" in capsys.readouterr().err
