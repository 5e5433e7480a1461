"""Opt-in TLS on every link (`fleet run --tls-ca CA --tls-cert CERT --tls-key KEY`, issue 10): the router
listens on tls/127.0.0.1 with its certificate, every node verifies it against the CA; traffic on the
wire is encrypted, a plain-tcp client or one without the CA cannot join, and the fleet itself runs as
without (lockstep == engine, max abs difference 0.0). The certificates are made here with the
openssl command line (Debian's ca-certificates depends on it): a throwaway CA and a router certificate
for 127.0.0.1 signed by it."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from fleet.transport.session import make_config


def make_certs(d: Path) -> tuple[Path, Path, Path]:
    """(ca.pem, router.pem, router.key) in ``d``: an EC P-256 CA and a router certificate for
    IP 127.0.0.1 / localhost, valid for a day."""
    if shutil.which("openssl") is None:
        pytest.skip("no openssl command to make the test certificates")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]

    def run(*argv: str) -> None:
        subprocess.run(["openssl", *argv], check=True, capture_output=True, cwd=d, timeout=60)

    run("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "1", "-subj", "/CN=fleet test CA")
    run("req", *ec, "-keyout", "router.key", "-out", "router.csr", "-subj", "/CN=localhost")
    (d / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    run("x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
        "-out", "router.pem", "-days", "1", "-extfile", "ext.cnf")
    return d / "ca.pem", d / "router.pem", d / "router.key"


def test_tls_options_go_to_zenoh_and_are_checked(tmp_path):
    ca, cert, key = (tmp_path / n for n in ("ca.pem", "r.pem", "r.key"))
    for f in (ca, cert, key):
        f.write_text("-----BEGIN CERTIFICATE-----\n")  # make_config checks presence, zenoh the content
    r = make_config(mode="router", listen=["tls/127.0.0.1:7999"], tls_cert=str(cert), tls_key=str(key))
    assert r.get_json("transport/link/tls/listen_certificate") == f'"{cert.resolve()}"'
    assert r.get_json("transport/link/tls/listen_private_key") == f'"{key.resolve()}"'
    c = make_config(mode="client", connect=["tls/127.0.0.1:7999"], tls_ca=str(ca))
    assert c.get_json("transport/link/tls/root_ca_certificate") == f'"{ca.resolve()}"'
    with pytest.raises(ValueError, match="go together"):
        make_config(mode="router", listen=["tls/127.0.0.1:7999"], tls_cert=str(cert))
    with pytest.raises(ValueError, match="--tls-ca .*no such file"):
        make_config(mode="client", connect=["tls/127.0.0.1:7999"], tls_ca=str(tmp_path / "missing.pem"))
    with pytest.raises(ValueError, match="non-loopback"):  # TLS does not lift the loopback rule
        make_config(mode="client", connect=["tls/10.0.0.1:7999"], tls_ca=str(ca))
    # mutual TLS: the client presents its certificate; both sides enable mtls; it needs the CA and a cert
    m = make_config(mode="client", connect=["tls/127.0.0.1:7999"], tls_ca=str(ca), tls_cert=str(cert),
                    tls_key=str(key), tls_mutual=True)
    assert m.get_json("transport/link/tls/connect_certificate") == f'"{cert.resolve()}"'
    assert m.get_json("transport/link/tls/enable_mtls") == "true"
    for kw in ({"tls_ca": str(ca)}, {"tls_cert": str(cert), "tls_key": str(key)}):
        with pytest.raises(ValueError, match="--tls-mutual needs"):
            make_config(mode="router", listen=["tls/127.0.0.1:7999"], tls_mutual=True, **kw)


def test_fleet_run_tls_options_are_checked(tmp_path, capsys):
    from fleet.apps.launcher import main

    ca = tmp_path / "ca.pem"
    ca.write_text("x")
    assert main(["scenarios/paper.toml", "--tls-ca", str(ca)]) == 2
    assert "go together" in capsys.readouterr().err
    assert main(["scenarios/paper.toml", "--tls-ca", str(ca), "--tls-cert", str(ca),
                 "--tls-key", str(tmp_path / "nokey.pem")]) == 2
    assert "--tls-key" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("mutual", [False, True], ids=["server-cert", "mutual"])
def test_fleet_over_tls_equals_the_engine_and_refuses_plain_clients(tmp_path, mutual):
    """Server certificate: a plain-tcp client and a client trusting another CA are refused, a client
    with the CA joins. Mutual (--tls-mutual; every node presents the fleet's certificate): a client
    with the CA but no certificate, or with a certificate another CA signed, is refused too."""
    import zenoh

    from helpers_proc import PAPER, fleet_run, fleet_sim, trace_diff

    ca, cert, key = make_certs(tmp_path)
    (tmp_path / "other").mkdir()
    other_ca, other_cert, other_key = make_certs(tmp_path / "other")
    common = ["--t-end", "1", "--control-rate", "100", "--seed", "4"]
    fleet_sim([PAPER, *common, "--trace", tmp_path / "sim.npz"], timeout=300)
    tls = ["--tls-ca", str(ca), "--tls-cert", str(cert), "--tls-key", str(key)] + (["--tls-mutual"] if mutual else [])
    with fleet_run([str(PAPER), *common, *tls, "--trace", str(tmp_path / "run.npz"), "--pace", "0.5"], tmp_path,
                   tag="tls") as fr:
        fr.wait_ready()
        assert f"router=tls/127.0.0.1:{fr.port}" in fr.stdout()
        tls_ep = f"tls/127.0.0.1:{fr.port}"
        tries = {"plain tcp": (fr.endpoint, {}), "tls, another CA": (tls_ep, {"tls_ca": str(other_ca)})}
        if mutual:
            tries["mtls, no certificate"] = (tls_ep, {"tls_ca": str(ca)})
            tries["mtls, another CA's certificate"] = (tls_ep, {"tls_ca": str(ca), "tls_cert": str(other_cert),
                                                                "tls_key": str(other_key), "tls_mutual": True})
        refused = {}
        for name, (ep, kw) in tries.items():
            try:
                zenoh.open(make_config(mode="client", connect=[ep], **kw)).close()
                refused[name] = False
            except Exception as exc:  # noqa: BLE001 - zenoh.ZError: no transport could be opened
                refused[name] = "Unable to connect" in str(exc)
        good = {"tls_ca": str(ca)} | ({"tls_cert": str(cert), "tls_key": str(key), "tls_mutual": True} if mutual else {})
        ok = zenoh.open(make_config(mode="client", connect=[tls_ep], **good))
        ok.close()
        rc = fr.wait()
    assert refused == {name: True for name in tries}, refused
    assert rc == 0, fr.diagnostics()
    diff = trace_diff(tmp_path / "run.npz", tmp_path / "sim.npz")
    assert max(diff.values()) == 0.0, diff
