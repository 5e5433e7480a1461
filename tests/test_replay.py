"""`fleet replay` (viewer/replay.py): the playback clock, and on a real viser server (127.0.0.1, no
browser) scrubbing to a time puts every vessel of the scene at its recorded pose of that time."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from viewer.replay import Playback

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "scenarios" / "paper.toml"


def test_playback_advances_with_speed_and_stops_at_the_end():
    pb = Playback(t_end=2.0)
    assert pb.advance(1.0) == 0.0  # paused: no move
    pb.playing, pb.speed = True, 0.5
    assert pb.advance(1.0) == pytest.approx(0.5)
    pb.speed = 10.0
    assert pb.advance(1.0) == 2.0 and not pb.playing
    assert pb.seek(-3.0) == 0.0 and pb.seek(7.0) == 2.0 and pb.seek(1.25) == 1.25
    with pytest.raises(ValueError, match="finite"):
        pb.seek(float("nan"))


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    from fleet.apps.cli import run_spec_from_args
    from fleet.run.engine import simulate
    from fleet.run.recording import options_of, record_sim, run_meta

    ns = argparse.Namespace(scenario=str(PAPER), controller="blc", case="nominal", reference=None, t_end=2.0,
                            control_rate=100.0, seed=None)
    run = run_spec_from_args(ns)
    f = tmp_path_factory.mktemp("replay") / "r.mcap"
    meta = run_meta(source="sim", scenario_path=str(PAPER), scenario_text=PAPER.read_text(),
                    options=options_of(run, netem=None, mode="engine"), argv=["test"])
    record_sim(f, res=simulate(run), run=run, meta=meta)
    return f


def test_frame_at_is_the_recorded_step(recording):
    from fleet.run.recording import read_recording
    from viewer.replay import ReplayApp

    app = ReplayApp(read_recording(recording))
    truth = {m["step"]: m["eta"] for m in read_recording(recording).json("/vessel/3/truth")}
    for t, k in ((0.0, 0), (0.015, 1), (1.234, 123), (1.99, 199), (5.0, 199)):
        fr = app.frame_at(t)
        assert app.index_at(t) == k and fr.t == pytest.approx(k * 0.01)
        assert list(fr.eta[2]) == truth[k]


def test_scrub_moves_the_scene_to_the_recorded_poses(recording):
    import viser

    from fleet.run.recording import read_recording
    from fleet.transport.session import free_tcp_port
    from viewer.replay import ReplayApp

    app = ReplayApp(read_recording(recording))
    server = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    try:
        app.attach(server)
        for t in (1.5, 0.3, 1.99):
            app.seek(t)
            app.step(0.0)
            k = app.index_at(t)
            pos = np.array([vf.position for vf in app.scene.vessel_frames])
            np.testing.assert_allclose(pos, app.rr.eta[k, :, :3], atol=1e-4)
            assert app.slider.value == pytest.approx(k * 0.01)
        app.playback.playing, app.playback.speed = True, 2.0
        app.seek(0.5)
        app.step(0.25)  # 0.25 s of wall time at 2x: 0.5 s of the run
        assert app.playback.t == pytest.approx(1.0)
        pos = np.array([vf.position for vf in app.scene.vessel_frames])
        np.testing.assert_allclose(pos, app.rr.eta[100, :, :3], atol=1e-4)
    finally:
        server.stop()


def test_replay_of_a_bad_file_is_one_line(tmp_path):
    f = tmp_path / "x.mcap"
    f.write_bytes(b"junk")
    r = subprocess.run([sys.executable, "-m", "fleet", "replay", str(f)], capture_output=True, text=True,
                       cwd=REPO, timeout=120)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [f"fleet replay: {f}: not an MCAP file (bad magic; 4 bytes)"]


def test_late_start_recording_replays_from_its_first_step(tmp_path):
    """A recorder that joined a running fleet: the replay (and report) starts at its first step."""
    from fleet.transport import keys, wire
    from fleet.apps.cli import run_spec_from_args
    from fleet.nodes.record_node import Recorder
    from fleet.run.recording import RecordingWriter, options_of, read_recording, run_meta
    from viewer.replay import ReplayApp

    ns = argparse.Namespace(scenario=str(PAPER), controller="blc", case="nominal", reference=None, t_end=1.0,
                            control_rate=100.0, seed=None)
    run = run_spec_from_args(ns)
    meta = run_meta(source="record", scenario_path=str(PAPER), scenario_text=PAPER.read_text(),
                    options=options_of(run, netem=None, mode="lockstep"), argv=["test"])
    f = tmp_path / "late.mcap"
    w = RecordingWriter(f, n=run.n, run_meta=meta)
    rec = Recorder(w, run_id="u", n=run.n, run=run)
    for k in range(40, 60):
        for v in range(1, run.n + 1):
            st = wire.VesselState(vessel=v, step=k, t=k * 0.01, eta=(float(k), float(v), 0.0, 0.0, 0.0, 0.0),
                                  nu=(0.0,) * 6, eta_meas=(0.0,) * 6, nu_meas=(0.0,) * 6)
            rec.on_message(keys.plant_state(run="u", vessel=v), wire.encode(st))
    w.close(counts=rec.counts())
    app = ReplayApp(read_recording(f))
    assert app.playback.t == pytest.approx(0.4) and app.playback.t_end == pytest.approx(0.59)
    assert app.playback.seek(0.0) == pytest.approx(0.4)
    assert app.frame_at(0.455).eta[1, :2].tolist() == [45.0, 2.0]
