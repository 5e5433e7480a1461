"""fleet/apps/runs.py: the registry of fleets running on this machine, and `fleet netem` without flags.

Issue 10, finding 9: `fleet netem`'s defaults (`--run default`, port 7447) never matched what
`fleet run` starts (`run-<pid>`, a random port). Now the launcher registers its run and the
attaching commands find the one fleet running here.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile

import pytest

from fleet.apps import runs


@pytest.fixture
def registry(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    return runs.registry_dir()


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_one_registered_run_is_found_and_forgotten_at_the_end(registry):
    assert runs.resolve_run(run=None, connect=None) == ("default", None)  # nothing running: the defaults
    with runs.registered(run="r1", endpoint="tcp/127.0.0.1:41000", mode="lockstep", scenario="/x/paper.toml") as f:
        assert f.parent == registry and f.exists()
        assert [r["run"] for r in runs.live_runs()] == ["r1"]
        assert runs.resolve_run(run=None, connect=None) == ("r1", ["tcp/127.0.0.1:41000"])
        assert runs.resolve_run(run="r1", connect=None) == ("r1", ["tcp/127.0.0.1:41000"])
        assert runs.resolve_run(run="other", connect=None) == ("other", None)  # not here: the defaults
        given = ["tcp/127.0.0.1:7447"]
        assert runs.resolve_run(run="r9", connect=given) == ("r9", given)  # given: as given
    assert not f.exists() and runs.live_runs() == []


def test_a_dead_launchers_file_is_ignored_and_removed(registry):
    registry.mkdir()
    stale = registry / "gone.json"
    stale.write_text(json.dumps({"run": "gone", "endpoint": "tcp/127.0.0.1:1", "pid": _dead_pid(), "mode": "x",
                                 "scenario": "s", "started": 0.0}))
    (registry / "junk.json").write_text("{not json")
    assert runs.live_runs() == []
    assert not stale.exists()


def test_two_runs_need_a_choice_and_the_error_names_both(registry):
    with runs.registered(run="a", endpoint="tcp/127.0.0.1:41001", mode="lockstep", scenario="/s/paper.toml"), \
            runs.registered(run="b", endpoint="tcp/127.0.0.1:41002", mode="realtime", scenario="/s/ring.toml"):
        with pytest.raises(runs.RunLookupError, match="2 fleets") as exc:
            runs.resolve_run(run=None, connect=None)
        assert "--run a" in str(exc.value) and "--run b" in str(exc.value)
        assert runs.resolve_run(run="b", connect=None) == ("b", ["tcp/127.0.0.1:41002"])


@pytest.mark.slow
def test_fleet_netem_without_flags_reaches_the_running_fleet(tmp_path):
    from helpers_proc import FLEET, PAPER, REPO, fleet_run, wait_until

    env = {**os.environ, "TMPDIR": str(tmp_path)}  # a registry of this test's own
    reg = tmp_path / f"fleet-runs-{os.getuid()}"
    args = [str(PAPER), "--control-rate", "100", "--t-end", "600", "--pace", "1"]
    with fleet_run(args, tmp_path / "run", tag="reg", env=env) as fr:
        fr.wait_ready()
        wait_until(lambda: list(reg.glob("*.json")), timeout=30, what="the launcher to register its run")
        show = subprocess.run(FLEET + ["netem", "show"], cwd=str(REPO), env=env, capture_output=True, text=True,
                              timeout=120)
        assert show.returncode == 0, show.stderr
        assert "spec:" in show.stdout
        put = subprocess.run(FLEET + ["netem", "set", "all", "delay", "5ms"], cwd=str(REPO), env=env,
                             capture_output=True, text=True, timeout=120)
        assert put.returncode == 0, put.stderr
        assert "applied" in put.stdout + put.stderr
        fr.proc.send_signal(signal.SIGTERM)
        fr.wait(timeout=60)
        assert not list(reg.glob("*.json")), "the run is unregistered at its end"
