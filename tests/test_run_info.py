"""The run's description from the fleet (issue 8): `fleet record` and `fleet viewer` without --scenario.

Real processes over zenoh on 127.0.0.1 (slow):

- a `fleet record FILE --connect ENDPOINT --run ID --wait S` started WITHOUT --scenario, before the
  fleet, from a directory and a temp dir where no run registry can help (TMPDIR elsewhere): it waits
  for the router, records from the first step, takes the scenario text and the options from the
  plant (``fleet/<run>/info``), and `fleet report` on its file gives the run's own --json metrics
  (the deterministic keys), as for a recording made with --scenario (tests/test_recording_proc.py);
- the viewer's scenario resolution (`viewer.app.fleet_scenario`) against a live fleet returns the
  fleet's scenario; a ViewerNode shows the live netem spec (from the link statistics) and, started
  after a live formation edit, the edited formation (the plant's formation queryable);
- no plant answering: a clear message, not a traceback (the function, `fleet record`, `fleet viewer`),
  and a `fleet record` with no router gives one line and exit 1.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest
from helpers_proc import (FLEET, PAPER, REPO, START_S, FleetRun, ProcGroup, free_port, new_run_id, run_deadline,
                          wait_until, zenoh_client)
from test_recording import DETERMINISTIC

from fleet.transport import keys, wire
from fleet.run.recording import RecordingError, read_recording

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]  # a hang guard; the waits have derived deadlines

RUN = [str(PAPER), "--control-rate", "100"]


def _report(f, out) -> dict:
    r = subprocess.run(FLEET + ["report", str(f), "--out", str(out), "--json", "--no-figures"],
                       capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def _steps(f, n: int = 4) -> int:
    """Steps of every vessel's truth in a (growing) recording, 0 while it is not readable."""
    try:
        rec = read_recording(f, partial=True)
    except RecordingError:
        return 0
    return min(len(rec.messages.get(f"/vessel/{i}/truth", [])) for i in range(1, n + 1))


def _text(path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def test_record_without_scenario_reports_the_runs_metrics(tmp_path):
    t_end = 3.0
    rid = new_run_id("info")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    f = tmp_path / "run.mcap"
    elsewhere = tmp_path / "elsewhere"  # no scenario file here, and a temp dir without the run registry
    (elsewhere / "tmp").mkdir(parents=True)
    env = {**os.environ, "TMPDIR": str(elsewhere / "tmp")}
    log = tmp_path / "record.log"
    group = ProcGroup(run_ids=[rid])
    try:
        rec = group.start(FLEET + ["record", str(f), "--connect", endpoint, "--run", rid, "--wait", str(START_S)],
                          log=log, env=env, cwd=elsewhere)
        # it is up and trying the router (not there yet) before the fleet starts: it misses no step
        wait_until(lambda: "waiting up to" in _text(log) or rec.poll() is not None, timeout=START_S,
                   what="the recorder waiting for the router")
        assert rec.poll() is None, _text(log)
        with FleetRun([*RUN, "--t-end", str(t_end), "--pace", "1", "--json"], tmp_path, run_id=rid, port=port) as fr:
            fr.wait_ready()
            assert fr.wait() == 0, fr.diagnostics()
            own = fr.json()
            # every step is in the file (a chunk closes every FLUSH_S), then SIGTERM finalises it
            wait_until(lambda: _steps(f) >= round(t_end * 100) or rec.poll() is not None,
                       timeout=run_deadline(t_end), interval=0.2, what="every step in the recording")
            rec.send_signal(signal.SIGTERM)
            assert rec.wait(timeout=START_S) == 0, _text(log)
    finally:
        group.cleanup()
    err = _text(log)
    assert "as its plant describes it" in err and "Traceback" not in err, err
    rec = read_recording(f)
    meta = rec.run
    assert meta["scenario_text"] == PAPER.read_text()
    opts = json.loads(meta["options"])
    assert (opts["controller"], opts["case"], opts["control_hz"], opts["t_end"], opts["mode"]) == \
        ("blc", "nominal", 100.0, t_end, "lockstep")
    for key, c in rec.meta_json("fleet.counts")["per_step"].items():
        assert (c["first_step"], c["missing"]) == (0, 0), (key, c)  # from the first step, none lost
    rep = _report(f, tmp_path / "rep")
    assert {k: rep[k] for k in DETERMINISTIC} == {k: own[k] for k in DETERMINISTIC}


def test_viewer_learns_the_fleets_scenario_formation_and_netem_spec(tmp_path):
    from fleet.run.scenario import load_scenario
    from viewer.app import ViewerNode, fleet_scenario

    spec = "delay 10ms"
    with FleetRun([*RUN, "--t-end", "120", "--pace", "1", "--netem", spec], tmp_path) as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s:
            got = fleet_scenario(s, run=fr.run_id, timeout=START_S)
            assert got.scenario is not None, got.note
            paper = load_scenario(PAPER)
            assert got.scenario.file == paper.file and got.scenario.n == 4
            for name in ("adjacency", "b", "delta", "eta0", "nu0"):
                np.testing.assert_array_equal(getattr(got.scenario, name), getattr(paper, name))
            assert got.reference == paper.file.reference and "4 vessels" in got.note
            node = ViewerNode(s, run=fr.run_id, scenario=got.scenario, reference=got.reference)
            # the live netem spec, from the netem node's link statistics
            assert node.wait_for(lambda: "delay 10ms" in node.link_spec_text and len(node.live_agents()) == 4,
                                 START_S), (node.link_spec_text, node.live_agents())
            assert node.link_fields("1->2") == (10.0, 0.0, 0.0, False)
            res = node.on_formation_apply(1, 2, (0.5, 11.0, 0.0))
            assert res.ok, res

            def plant_has_it() -> bool:  # the plant's formation queryable answers the edit
                dec = wire.Decoder(wire.Formation)
                for reply in s.get(keys.formation(run=fr.run_id), timeout=1.0):
                    m = dec.decode(reply.ok.payload) if reply.ok is not None else None
                    if m is not None and m.version == res.version:
                        return True
                return False

            wait_until(plant_has_it, timeout=START_S, interval=0.1, what="the plant's newest formation")
            with zenoh_client(fr.endpoint) as s2:  # a viewer that comes later shows the edit, not the scenario's
                late = ViewerNode(s2, run=fr.run_id, scenario=fleet_scenario(s2, run=fr.run_id, timeout=START_S).scenario)
                assert late.wait_for(lambda: late.formation_version == res.version, START_S), late.formation_version
                np.testing.assert_allclose(late.delta[0, 1, :3], [0.5, 11.0, 0.0])
                np.testing.assert_allclose(late.delta[1, 0, :3], [-0.5, -11.0, 0.0])

            # no plant answering (another run id on the same router): a note, soon, no exception
            t0 = time.monotonic()
            none = fleet_scenario(s, run="nobody", timeout=1.0)
            assert none.scenario is None and none.reference is None
            assert "no plant of run nobody answered on fleet/nobody/info within 1 s" in none.note
            assert time.monotonic() - t0 < 1.0 + 5.0  # (a loaded machine's slack)

        # the commands, with no plant answering: one clear line each, no traceback
        group = ProcGroup(run_ids=["nobody"])
        try:
            rlog, vlog, vout = tmp_path / "rec-nobody.log", tmp_path / "viewer.log", tmp_path / "viewer.out"
            recp = group.start(FLEET + ["record", str(tmp_path / "nobody.mcap"), "--connect", fr.endpoint, "--run",
                                        "nobody"], log=rlog)
            view = group.start(FLEET + ["viewer", "--connect", fr.endpoint, "--run", "nobody", "--port",
                                        str(free_port())], log=vlog, stdout=vout)
            wait_until(lambda: "recording run nobody" in _text(rlog) or recp.poll() is not None, timeout=START_S,
                       what="fleet record going on without the scenario")
            wait_until(lambda: "viewer ready" in _text(vout) or view.poll() is not None, timeout=START_S,
                       what="fleet viewer going on without the scenario")
            for p, path in ((recp, rlog), (view, vlog)):
                assert p.poll() is None, _text(path)
                p.send_signal(signal.SIGTERM)
                assert p.wait(timeout=START_S) == 0, _text(path)
                assert "no plant of run nobody answered on fleet/nobody/info" in _text(path), _text(path)
                assert "Traceback" not in _text(path), _text(path)
            # no router at all: one line, exit 1
            r = subprocess.run(FLEET + ["record", str(tmp_path / "x.mcap"), "--connect",
                                        f"tcp/127.0.0.1:{free_port()}", "--run", "nobody"],
                               capture_output=True, text=True, cwd=REPO, timeout=START_S)
            assert r.returncode == 1 and "cannot reach the fleet's router" in r.stderr, r.stderr
            assert "Traceback" not in r.stderr, r.stderr
        finally:
            group.cleanup()
