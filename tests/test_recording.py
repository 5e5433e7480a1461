"""Recordings (fleet/run/recording.py, fleet/apps/report.py, fleet/nodes/record_node.py's Recorder) without processes.

- `fleet sim --record` then `fleet report`: the metrics are `fleet sim --json`'s, every key, equal;
- the recorder's message path (wire messages as a lockstep fleet publishes them, fed to the Recorder)
  reports the engine's metrics too (deterministic keys equal; the counts say nothing is missing);
- every channel is readable by the mcap library with its schema: each JSON message validates
  against its channel's JSON schema, each Foxglove channel's schema is the SDK's own and its
  messages parse with it (protobuf);
- a truncated, a corrupt and a foreign file give one line on stderr and exit 1 (no traceback);
  a truncated file is readable with --partial up to its last complete chunk.
"""

from __future__ import annotations

import json
import time
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fleet.run.metrics import METRIC_KEYS

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "scenarios" / "paper.toml"
FLEET = [sys.executable, "-m", "fleet"]
#: a short paper run (100 Hz control, 1.5 s: 150 steps; the engine takes well under a second)
SIM_ARGS = [str(PAPER), "--t-end", "1.5", "--control-rate", "100"]
DETERMINISTIC = tuple(k for k in METRIC_KEYS if k not in ("wall_s", "rtf"))


def _fleet(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(FLEET + list(args), capture_output=True, text=True, cwd=REPO, timeout=300)


@pytest.fixture(scope="module")
def sim_recording(tmp_path_factory) -> tuple[Path, dict]:
    d = tmp_path_factory.mktemp("rec")
    f = d / "sim.mcap"
    r = _fleet("sim", *SIM_ARGS, "--json", "--record", str(f))
    assert r.returncode == 0, r.stderr
    return f, json.loads(r.stdout.strip().splitlines()[-1])


def test_sim_record_report_equals_json(sim_recording, tmp_path):
    f, sim = sim_recording
    r = _fleet("report", str(f), "--out", str(tmp_path / "rep"), "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout.strip().splitlines()[-1])
    # every metric, printed as fleet sim --json prints it (json.dumps: shortest repr of the float)
    assert json.dumps({k: rep[k] for k in METRIC_KEYS}) == json.dumps({k: sim[k] for k in METRIC_KEYS})
    assert json.loads((tmp_path / "rep" / "metrics.json").read_text()) == rep
    figs = sorted(p.name for p in (tmp_path / "rep").glob("*.png"))
    assert figs == ["nominal_blc_auv1.png", "nominal_blc_fleet.png", "nominal_blc_motion3d.png"]


def test_metadata_holds_scenario_options_argv(sim_recording):
    from fleet.run.recording import read_recording

    rec = read_recording(sim_recording[0])
    run = rec.run
    assert run["scenario_text"] == PAPER.read_text()
    opts = json.loads(run["options"])
    assert opts["control_hz"] == 100.0 and opts["t_end"] == 1.5 and opts["controller"] == "blc"
    assert json.loads(run["argv"])[:2] == ["fleet", "sim"]
    counts = rec.meta_json("fleet.counts")["written"]
    assert counts["/vessel/1/truth"] == 150 and counts["/vessel/4/control"] == 150
    # written counts are what is in the file, per topic
    assert {t: len(m) for t, m in rec.messages.items()} == counts


def _validate_all(rec) -> int:
    """Every message of every channel against its schema; returns the number checked."""
    import jsonschema
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    checked = 0
    for topic, msgs in rec.messages.items():
        name, enc, data = rec.schemas[topic]
        if enc == "jsonschema":
            v = jsonschema.Draft202012Validator(json.loads(data))
            for _, m in msgs:
                v.validate(json.loads(m))
                checked += 1
        else:
            assert enc == "protobuf" and name.startswith("foxglove."), (topic, name, enc)
            fds = descriptor_pb2.FileDescriptorSet.FromString(data)
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
            for _, m in msgs:
                cls.FromString(m)
                checked += 1
    return checked


def test_every_channel_validates_with_its_schema(sim_recording):
    from fleet.run.recording import read_recording

    rec = read_recording(sim_recording[0])
    assert {"/vessel/1/tf", "/scene", "/vessel/1/truth", "/vessel/1/control", "/vessel/1/signals"} <= set(rec.messages)
    assert _validate_all(rec) == sum(len(m) for m in rec.messages.values())


def test_foxglove_channel_is_the_sdks_schema(sim_recording):
    import foxglove
    from foxglove.channels import FrameTransformChannel, SceneEntityChannel
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    from fleet.run.recording import quaternion_zyx, read_recording

    rec = read_recording(sim_recording[0])
    ctx = foxglove.Context()
    for topic, cls in (("/vessel/2/tf", FrameTransformChannel), ("/scene", SceneEntityChannel)):
        sdk = cls("/x" + topic, context=ctx).schema()
        assert rec.schemas[topic] == (sdk.name, sdk.encoding, bytes(sdk.data))
    # the transform is the vessel's recorded pose (translation; quaternion of R_zyx)
    name, _, data = rec.schemas["/vessel/2/tf"]
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(data).file:
        pool.Add(fd)
    ft = message_factory.GetMessageClass(pool.FindMessageTypeByName(name)).FromString(rec.messages["/vessel/2/tf"][5][1])
    ns = rec.messages["/vessel/2/tf"][5][0]
    truth = {m["step"]: m for m in rec.json("/vessel/2/truth")}
    eta = truth[round(ns / 1e9 * 100)]["eta"]
    assert (ft.parent_frame_id, ft.child_frame_id) == ("world", "vessel2")
    assert [ft.translation.x, ft.translation.y, ft.translation.z] == eta[:3]
    q = quaternion_zyx(phi=eta[3], theta=eta[4], psi=eta[5])
    assert np.allclose([ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w], q, atol=1e-15)
    assert ft.timestamp.seconds * 10**9 + ft.timestamp.nanos == ns


def test_quaternion_matches_rotation_matrix():
    from fleet.foundation.kinematics import rotation_zyx
    from fleet.run.recording import quaternion_zyx

    rng = np.random.default_rng(3)
    for phi, th, psi in rng.uniform(-1.4, 1.4, size=(20, 3)):
        x, y, z, w = quaternion_zyx(phi=phi, theta=th, psi=psi)
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        assert np.allclose(r, rotation_zyx(phi, th, psi), atol=1e-12)


def test_export_csv(sim_recording, tmp_path):
    r = _fleet("export", str(sim_recording[0]), "--csv", str(tmp_path / "csv"))
    assert r.returncode == 0, r.stderr
    import csv

    with open(tmp_path / "csv" / "vessel_3_truth.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 150
    assert rows[0]["step"] == "0" and "eta[5]" in rows[0] and "nu[0]" in rows[0]
    assert {p.name for p in (tmp_path / "csv").iterdir()} >= {"vessel_1_signals.csv", "vessel_4_control.csv"}


# --------------------------------------------------------------------------------------- bad files


def _one_line_error(r: subprocess.CompletedProcess, *words: str) -> None:
    assert r.returncode == 1, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_truncated_file_is_one_line_error_and_partial_reads(sim_recording, tmp_path):
    data = sim_recording[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    for cmd in (["report", str(cut), "--out", str(tmp_path / "r")], ["export", str(cut), "--csv", str(tmp_path / "c")]):
        _one_line_error(_fleet(*cmd), "truncated", "--partial")
    from fleet.run.recording import read_recording

    rec = read_recording(cut, partial=True)
    assert not rec.complete and rec.chunks >= 1
    steps = [m["step"] for m in rec.json("/vessel/1/truth")]
    assert steps == list(range(len(steps))) and 0 < len(steps) < 150
    r = _fleet("report", str(cut), "--out", str(tmp_path / "rp"), "--partial", "--no-figures", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["sim_s"] == pytest.approx(min(
        len(m) for t, m in rec.messages.items() if t.endswith("/truth")) / 100)


def test_corrupt_and_foreign_files_are_one_line_errors(sim_recording, tmp_path):
    data = bytearray(sim_recording[0].read_bytes())
    bad = tmp_path / "bad.mcap"
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(64)  # zeroed bytes inside a chunk: its CRC / compression fails
    bad.write_bytes(bytes(data))
    _one_line_error(_fleet("report", str(bad), "--out", str(tmp_path / "r")), str(bad))
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 10)
    _one_line_error(_fleet("report", str(junk), "--out", str(tmp_path / "r")), "not an MCAP file")
    _one_line_error(_fleet("report", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "r")), "cannot read")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    _one_line_error(_fleet("export", str(empty), "--csv", str(tmp_path / "c")), "not an MCAP file")


def test_foreign_mcap_is_refused(tmp_path):
    import foxglove

    from fleet.run.recording import RecordingError, read_recording

    f = tmp_path / "other.mcap"
    ctx = foxglove.Context()
    with foxglove.open_mcap(str(f), context=ctx):
        foxglove.Channel("/x", context=ctx).log({"a": 1})
    with pytest.raises(RecordingError, match="not a fleet recording"):
        read_recording(f)


# --------------------------------------------------------------------------------------- recorder path


def test_recorder_message_path_reports_engine_metrics(tmp_path):
    """The wire messages of a lockstep fleet (states, controls, telemetry, link stats, poses), as
    fleet record receives them, give the engine's metrics; the counts see every step."""
    from fleet.transport import keys, wire
    from fleet.apps.cli import run_spec_from_args
    from fleet.run.engine import simulate
    from fleet.run.metrics import metrics_of
    from fleet.nodes.record_node import Recorder
    from fleet.run.recording import RecordingWriter, options_of, read_recording, run_meta
    from fleet.apps.report import assemble, metrics_of_recording

    ns = type("A", (), {"scenario": str(PAPER), "controller": "blc", "case": "nominal", "reference": None,
                        "t_end": 1.0, "control_rate": 100.0, "seed": None})
    run = run_spec_from_args(ns)
    res = simulate(run)
    sim = metrics_of(res, run)
    meta = run_meta(source="record", scenario_path=str(PAPER), scenario_text=PAPER.read_text(),
                    options=options_of(run, netem=None, mode="lockstep"), argv=["test"], run_id="unit")
    f = tmp_path / "x.mcap"
    w = RecordingWriter(f, n=run.n, run_meta=meta)
    rec = Recorder(w, run_id="unit", n=run.n, run=run)
    rec.on_message("fleet/unit/vessel/1/state", b"\x00garbage")  # malformed: counted, not written
    for k in range(res.steps):
        t = k * run.h
        for i in range(run.n):
            v = i + 1
            st = wire.VesselState(vessel=v, step=k, t=t, eta=wire.vec(res.eta[k, i]), nu=wire.vec(res.nu[k, i]),
                                  eta_meas=wire.vec(res.eta[k, i]), nu_meas=wire.vec(res.nu[k, i]), wall=1000.0 + t)
            rec.on_message(keys.plant_state(run="unit", vessel=v), wire.encode(st))
        for i in range(run.n):
            v = i + 1
            pose = wire.Pose(src=v, step=k, t=t, seq=k, eta=wire.vec(res.eta[k, i]), nu=wire.vec(res.nu[k, i]))
            rec.on_message(keys.pose_tx(run="unit", vessel=v), wire.encode(pose))
            rec.on_message(keys.pose_rx(run="unit", vessel=v), wire.encode(wire.PoseBundle(dst=v, step=k, t=t)))
            c = wire.Control(vessel=v, step=k, t=t, tau=wire.vec(res.tau[k, i]), v_hat=wire.vec(res.v_hat[k, i]))
            rec.on_message(keys.control(run="unit", vessel=v), wire.encode(c))
        if k % 5 == 0:
            ls = wire.LinkStatsMsg(step=k, t=t, links={"1->2": wire.LinkStat(sent=k + 1, delivered=k)})
            rec.on_message(keys.link_stats(run="unit"), wire.encode(ls))
    rec.on_liveliness("fleet/unit/alive/agent/1", False)
    rec.on_message(keys.formation(run="unit"), wire.encode(wire.Formation(version=2, step=50, t=0.5)))
    rec.on_message(keys.netem_config(run="unit"), wire.encode(wire.NetemConfig(version=1, spec="2->3: cut", step=60,
                                                                              t=0.6)))
    counts = rec.counts()
    w.close(result={"wall_s": res.wall_s}, counts=counts)
    assert counts["dropped"] == {"fleet/unit/vessel/1/state": 1}
    for key, c in counts["per_step"].items():
        assert (c["received"], c["distinct_steps"], c["published"], c["missing"], c["gaps"]) == (100, 100, 100, 0, 0), key
    r = read_recording(f)
    got = metrics_of_recording(assemble(r))
    assert {k: got[k] for k in METRIC_KEYS} == {k: sim[k] for k in METRIC_KEYS}
    links = r.json("/links")
    assert links[-1]["links"][0]["delivered_ratio"] == 95 / 96
    assert r.json("/events/liveliness") == [{"key": "fleet/unit/alive/agent/1", "role": "agent", "ident": "1",
                                            "alive": False, "wall": r.json("/events/liveliness")[0]["wall"]}]
    assert len(r.messages["/raw/vessel/3/tx"]) == 100
    # formation and netem changes, as sent, at their sim time
    assert [(ns, json.loads(d)[:3]) for ns, d in r.messages["/raw/formation"]] == [(500_000_000, ["Formation", 1, 2])]
    assert json.loads(r.messages["/raw/netem/config"][0][1])[3] == "2->3: cut"
    assert _validate_all(r) == sum(len(m) for m in r.messages.values())
    assert len(r.messages["/scene"]) == 50  # VISUAL_HZ 50 at 100 Hz: every other step


def test_step_count_tells_duplicates_gaps_and_late_start():
    from fleet.nodes.record_node import StepCount

    c = StepCount()
    for s in [5, 6, 6, 8, 7, 10, 100_000]:
        c.add(s)
    d = c.as_dict()
    assert (d["received"], d["distinct_steps"], d["first_step"], d["last_step"]) == (7, 6, 5, 100_000)
    assert d["published"] == 100_001 and d["missing"] == 100_001 - 6
    assert d["gaps"] == (100_000 - 5 + 1) - 6
    full = StepCount()
    for s in range(1000):
        full.add(s)
    assert full.as_dict()["missing"] == 0 and full.as_dict()["gaps"] == 0


def test_live_foxglove_server_on_loopback_serves_the_channels(tmp_path):
    """--foxglove: the SDK's WebSocket server on 127.0.0.1 only advertises the recording's channels."""
    import psutil
    from websockets.sync.client import connect

    from fleet.run.recording import RecordingWriter

    w = RecordingWriter(tmp_path / "live.mcap", n=1, run_meta={"source": "test"}, live_port=0)
    try:
        port = w.live_port
        assert port
        listening = [c.laddr for c in psutil.Process().net_connections(kind="tcp")
                     if c.status == psutil.CONN_LISTEN and c.laddr.port == port]
        assert listening and all(a.ip == "127.0.0.1" for a in listening), listening
        w.truth(vessel=1, step=0, t=0.0, wall=0.0, eta=[0.0] * 6, nu=[0.0] * 6)
        w.scene(t=0.0, eta=np.zeros((1, 6)))
        topics: set[str] = set()
        # the subprotocol of foxglove-sdk 0.30 (older servers spoke "foxglove.websocket.v1")
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=30) as ws:
            deadline = time.monotonic() + 30
            while not {"/vessel/1/truth", "/vessel/1/tf", "/scene"} <= topics and time.monotonic() < deadline:
                msg = ws.recv(timeout=30)
                if isinstance(msg, str):
                    m = json.loads(msg)
                    if m.get("op") == "advertise":
                        topics |= {c["topic"] for c in m["channels"]}
        assert {"/vessel/1/truth", "/vessel/1/tf", "/scene"} <= topics
    finally:
        w.close()


def test_sweep_record_one_file_per_task_reports_its_row(tmp_path):
    """fleet sweep --record: DIR/recordings/<task>.mcap per task; each reports its row's metrics
    (a spacing cell too: the factor is in the recorded options)."""
    from fleet.run.recording import read_recording
    from fleet.apps.report import assemble, metrics_of_recording
    from fleet.apps.sweep import read_rows, recording_path

    out = tmp_path / "sw"
    r = _fleet("sweep", str(PAPER), "--grid", "loss=0,20%", "--grid", "spacing=1,2", "--t-end", "0.5",
               "--control-rate", "100", "--record", "--out", str(out), "--no-plots", "--no-progress")
    assert r.returncode == 0, r.stderr
    rows = read_rows(out)
    assert len(rows) == 4
    for row in rows:
        f = recording_path(out=out, task=row["task"])
        m = metrics_of_recording(assemble(read_recording(f)))
        assert {k: m[k] for k in METRIC_KEYS} == {k: row[k] for k in METRIC_KEYS}, row["task"]


def test_recorder_without_scenario_records_states_but_no_scene(tmp_path):
    from fleet.transport import keys, wire
    from fleet.nodes.record_node import Recorder
    from fleet.run.recording import RecordingError, RecordingWriter, read_recording
    from fleet.apps.report import assemble

    f = tmp_path / "noscen.mcap"
    w = RecordingWriter(f, n=64, run_meta={"source": "record"})
    rec = Recorder(w, run_id="u", n=64, run=None)
    for k in range(3):
        for v in (1, 2):
            st = wire.VesselState(vessel=v, step=k, t=k * 0.01, eta=(0.0,) * 6, nu=(0.0,) * 6, eta_meas=(0.0,) * 6,
                                  nu_meas=(0.0,) * 6)
            rec.on_message(keys.plant_state(run="u", vessel=v), wire.encode(st))
    w.close(counts=rec.counts())
    r = read_recording(f)
    assert len(r.messages["/vessel/2/truth"]) == 3 and "/scene" not in r.messages and "/vessel/1/tf" not in r.messages
    with pytest.raises(RecordingError, match="holds no scenario"):
        assemble(r)


def test_record_needs_a_file_or_a_live_port():
    r = _fleet("record", "--run", "x")
    assert r.returncode == 2 and "give FILE.mcap, --foxglove PORT, or both" in r.stderr and "Traceback" not in r.stderr


def test_unwritable_outputs_are_one_line_errors(sim_recording, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    _one_line_error(_fleet("report", str(sim_recording[0]), "--out", str(blocker / "sub")), "cannot write")
    _one_line_error(_fleet("export", str(sim_recording[0]), "--csv", str(blocker / "sub")), "cannot write")
    _one_line_error(_fleet("sim", *SIM_ARGS, "--record", str(blocker / "sub" / "x.mcap")), "cannot write")


def test_recorder_argv_takes_only_the_options_it_knows():
    """A launcher's node options (any, present or future) give a recorder command line it accepts."""
    from fleet.nodes.record_node import parser, recorder_argv

    node_args = [str(PAPER), "--controller", "lc", "--case", "nominal", "--run", "r1", "--time-mode", "lockstep",
                 "--telemetry-hz", "20.0", "--start-timeout", "120", "--stale", "drop", "--forever", "--pace", "2.0",
                 "--some-future-flag", "x", "--control-rate", "100"]
    argv = recorder_argv(py=["py"], file="f.mcap", node_args=node_args, endpoint="tcp/127.0.0.1:1", plant_result="r.npz")
    args = parser().parse_args(argv[2:])
    assert (args.controller, args.run, args.stale, args.control_rate, args.scenario) == ("lc", "r1", "drop", 100.0,
                                                                                         str(PAPER))
    assert args.connect == ["tcp/127.0.0.1:1"] and args.plant_result == "r.npz"
    assert args.nice == 0
    nice = recorder_argv(py=["py"], file="f.mcap", node_args=node_args, endpoint="tcp/127.0.0.1:1", nice=19)
    assert parser().parse_args(nice[2:]).nice == 19


def test_fleet_run_record_nice_reaches_its_recorder_and_is_checked():
    """`fleet run --record-nice N` is the recorder's `--nice N` (0..19); a value out of range is refused
    by the launcher's parser, naming the option."""
    import contextlib
    import io

    from fleet.apps import launcher

    assert launcher.build_parser().parse_args([str(PAPER), "--record", "x.mcap", "--record-nice", "19"]).record_nice == 19
    assert launcher.build_parser().parse_args([str(PAPER)]).record_nice == 0
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit):
        launcher.build_parser().parse_args([str(PAPER), "--record-nice", "20"])
    assert "--record-nice" in err.getvalue()


def test_the_launchers_recorder_resolves_the_run_as_its_nodes_do():
    """`fleet run --record`: the recorder gets every run option the nodes get (--input-delay, each
    --fault, --stale) and resolves the run with them, so the file's options are the run's."""
    from fleet.nodes import record_node
    from fleet.run.scenario import node_faults

    node_args = [str(PAPER), "--controller", "lc", "--run", "r1", "--input-delay", "2", "--stale", "drop",
                 "--fault", "1 agent2 stop", "--fault", "2 agent2 cont", "--lease-ms", "3000", "--t-end", "3"]
    argv = record_node.recorder_argv(py=["py"], file="x.mcap", node_args=node_args, endpoint="tcp/127.0.0.1:1")
    args = record_node.parser().parse_args(argv[2:])
    run = record_node.run_of(args, text=PAPER.read_text())
    assert (run.controller, run.input_delay, run.t_end) == ("lc", 2, 3.0)
    assert run.scenario.file.stale.policy == "drop"
    assert [(f.at, f.action) for f in node_faults(run.scenario)] == [(1.0, "stop"), (2.0, "cont")]
