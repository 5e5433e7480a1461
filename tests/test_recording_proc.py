"""Process-level recording tests (slow): real `fleet run` fleets over zenoh on 127.0.0.1.

- `fleet run --record` (lockstep) then `fleet report`: every metric of the run's own --json line,
  equal as printed; the recorder received every per-step message (counted by step number); every
  channel validates with its schema.
- SIGKILL of the launcher's recorder mid-run and SIGTERM of a second `fleet record`: the fleet runs
  to its end, its metrics are the engine's (unaffected); the SIGTERMed file is complete, with no gap
  in its steps; the SIGKILLed file is refused without --partial (one line) and, with it, holds every
  step up to at most FLUSH_S (+ the recorder's backlog) of wall time before the kill.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest
from helpers_proc import FLEET, PAPER, REPO, START_S, FleetRun, run_deadline, wait_until
from test_recording import DETERMINISTIC, _validate_all

from fleet.run.metrics import METRIC_KEYS
from fleet.run.recording import FLUSH_S, RecordingError, read_recording

pytestmark = pytest.mark.slow

RUN = [str(PAPER), "--control-rate", "100"]


def _report(f, out, *extra: str) -> dict:
    r = subprocess.run(FLEET + ["report", str(f), "--out", str(out), "--json", "--no-figures", *extra],
                       capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("layout", [[], ["--hub"]], ids=["three", "hub"])
def test_run_record_report_equals_its_json(tmp_path, layout):
    """The recorder misses nothing with `--hub` too, where the plant and the netem node start with
    the router, before the recorder (the plant's first step waits for the agents, started after it)."""
    f = tmp_path / "run.mcap"
    with FleetRun([*RUN, "--t-end", "2", "--json", "--record", str(f), *layout], tmp_path) as fr:
        fr.wait_ready()
        assert fr.wait() == 0, fr.diagnostics()
        own = fr.json()
    rep = _report(f, tmp_path / "rep")
    assert json.dumps({k: rep[k] for k in METRIC_KEYS}) == json.dumps({k: own[k] for k in METRIC_KEYS})
    rec = read_recording(f)
    counts = rec.meta_json("fleet.counts")
    per_step = counts["per_step"]
    assert len(per_step) == 4 * 4  # state, tau, tx, rx of each vessel
    for key, c in per_step.items():
        assert (c["received"], c["published"], c["missing"]) == (200, 200, 0), (key, c)
    assert counts["dropped"] == {}
    assert counts["received"]["netem/stats"] >= 1 and counts["received"]["vessel/1/telemetry"] >= 1
    assert rec.meta_json("fleet.result")["wall_s_source"] == "plant"
    alive = rec.json("/events/liveliness")
    assert {(a["role"], a["ident"]) for a in alive if a["alive"]} >= {("plant", "0"), ("netem", "0"), ("agent", "4")}
    assert _validate_all(rec) == sum(len(m) for m in rec.messages.values())


def _steps(f) -> int:
    """Complete steps of every vessel in a (possibly growing) recording, 0 if not readable yet."""
    try:
        rec = read_recording(f, partial=True)
    except RecordingError:
        return 0
    return min((len(rec.messages.get(f"/vessel/{i}/truth", [])) for i in range(1, 5)), default=0)


def test_recorder_sigkill_sigterm_fleet_unaffected(tmp_path):
    # 12 s paced at 1x: the second recorder (a fresh interpreter) joins the running fleet; on a loaded
    # machine its start took most of a 4 s run (seen in a proof run: it never got 150 steps)
    t_end = 12.0
    f0, f1 = tmp_path / "killed.mcap", tmp_path / "stopped.mcap"
    sim = subprocess.run(FLEET + ["sim", *RUN, "--t-end", str(t_end), "--json"], capture_output=True, text=True,
                         cwd=REPO, timeout=300)
    assert sim.returncode == 0, sim.stderr
    sim_m = json.loads(sim.stdout.strip().splitlines()[-1])
    with FleetRun([*RUN, "--t-end", str(t_end), "--pace", "1", "--json", "--record", str(f0)], tmp_path) as fr:
        fr.wait_ready()
        second = fr.group.start(FLEET + ["record", str(f1), "--connect", fr.endpoint, "--run", fr.run_id, "--scenario",
                                         str(PAPER), "--control-rate", "100", "--t-end", str(t_end), "--ident", "1"],
                                log=tmp_path / "second.log")
        budget = run_deadline(t_end)
        # the launcher's recorder has flushed a second of the run (paced at 1x real time), and the
        # second recorder records (its first chunk is in its file)
        wait_until(lambda: _steps(f0) >= 50, timeout=budget, interval=0.2, what="first chunks of the recording")
        wait_until(lambda: _steps(f1) >= 1, timeout=budget, interval=0.2, what="the second recorder's first chunk")
        victim = fr.node("record", str(f0.resolve()))
        t_kill = time.time()
        os.kill(victim.pid, signal.SIGKILL)
        wait_until(lambda: _steps(f1) >= 150, timeout=budget, interval=0.2, what="second recorder's chunks")
        second.send_signal(signal.SIGTERM)
        assert second.wait(timeout=START_S) == 0, (tmp_path / "second.log").read_text()
        assert fr.wait() == 0, fr.diagnostics()
        own = fr.json()
        assert "the recorder failed" in fr.stderr()
    # the fleet is unaffected: its metrics are the engine's
    assert {k: own[k] for k in DETERMINISTIC} == {k: sim_m[k] for k in DETERMINISTIC}
    # SIGTERM: a complete file, every step from the first received on, with its schemas
    rec1 = read_recording(f1)
    for key, c in rec1.meta_json("fleet.counts")["per_step"].items():
        assert c["gaps"] == 0 and c["received"] >= 150, (key, c)
    assert _validate_all(rec1) == sum(len(m) for m in rec1.messages.values())
    late = _report(f1, tmp_path / "r1")  # it joined the running fleet: reported from its first step
    per_step = rec1.meta_json("fleet.counts")["per_step"]
    st = per_step["vessel/1/state"]
    # the report ends at the last step with every vessel's state (SIGTERM may land between a step's
    # states: seen in CI, vessel 1 had step 347 and the report ended at 346); no state key has gaps
    last_all = min(c["last_step"] for k, c in per_step.items() if k.endswith("/state"))
    assert late["sim_s"] == pytest.approx((last_all + 1) / 100)
    assert json.loads((tmp_path / "r1" / "recording.json").read_text())["first_step"] >= st["first_step"] > 0
    # SIGKILL: refused as truncated without --partial; with it, every step up to close to the kill
    r = subprocess.run(FLEET + ["report", str(f0), "--out", str(tmp_path / "r0")], capture_output=True, text=True,
                       cwd=REPO, timeout=300)
    assert r.returncode == 1 and "truncated" in r.stderr and "Traceback" not in r.stderr, r.stderr
    rec0 = read_recording(f0, partial=True)
    assert not rec0.complete
    truth = rec0.json("/vessel/1/truth")
    assert [m["step"] for m in truth] == list(range(len(truth)))
    # the bound: what the recorder wrote more than FLUSH_S before the kill is in the file (a chunk
    # closes at least that often); 0.5 s for its loop's turn on a busy machine. Its backlog (what
    # it had received, not yet written) comes on top: written - wall, reported here.
    lost_wall = t_kill - truth[-1]["written"]
    lag = max(m["written"] - m["wall"] for m in truth)
    assert lost_wall <= FLUSH_S + 0.5, (lost_wall, lag, len(truth))
    part = _report(f0, tmp_path / "p0", "--partial")
    assert part["sim_s"] == pytest.approx(min(len(rec0.messages[f"/vessel/{i}/truth"]) for i in range(1, 5)) / 100)


def test_demo_record_and_foxglove(tmp_path):
    """fleet demo --record FILE --foxglove PORT (realtime fleet + viewer): the Foxglove SDK's WebSocket
    server on 127.0.0.1 only advertises the fleet's channels and streams its frames; SIGTERM to the
    demo stops everything and finalises the recording."""
    import psutil
    from helpers_proc import ProcGroup, free_port
    from websockets.sync.client import connect

    port = free_port()
    group = ProcGroup()
    log = tmp_path / "demo.log"
    try:
        f = tmp_path / "demo.mcap"
        demo = group.start(FLEET + ["demo", "--port", str(free_port()), "--foxglove", str(port), "--record", str(f)],
                           log=log)

        def listening():
            group.track()
            if demo.poll() is not None:
                raise AssertionError(log.read_text()[-3000:])
            return [c.laddr for c in psutil.net_connections(kind="tcp")
                    if c.status == psutil.CONN_LISTEN and c.laddr.port == port]

        addrs = wait_until(listening, timeout=run_deadline(5.0), interval=0.2, what="the Foxglove server")
        assert all(a.ip == "127.0.0.1" for a in addrs), addrs
        topics: dict[int, str] = {}
        got_binary = False
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=30) as ws:
            deadline = time.monotonic() + run_deadline(5.0)
            while not ({"/vessel/1/tf", "/scene"} <= set(topics.values())) and time.monotonic() < deadline:
                m = json.loads(ws.recv(timeout=60))
                if m.get("op") == "advertise":
                    topics.update({c["id"]: c["topic"] for c in m["channels"]})
            tf = next(i for i, t in topics.items() if t == "/vessel/1/tf")
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": tf}]}))
            while not got_binary and time.monotonic() < deadline:
                got_binary = isinstance(ws.recv(timeout=60), bytes)
        assert got_binary, "no frame transform streamed"
        demo.send_signal(signal.SIGTERM)
        assert demo.wait(timeout=START_S) == 0, log.read_text()[-3000:]
        wait_until(lambda: not group.leftovers(), timeout=30, what="the demo's children to exit")
    finally:
        group.cleanup()
    rec = read_recording(f)
    assert rec.complete and len(rec.messages["/vessel/1/truth"]) >= 1
    assert json.loads(rec.run["options"])["mode"] == "realtime"
