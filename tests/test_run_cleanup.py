"""`fleet run`'s temp folder and its ending (issue 10, findings 8 and 10): a successful run removes its
fleet-<run>-* folder (unless --keep-logs), a failed run keeps it and prints its path, a stopped run
says "interrupted", not "ok". Starts real fleets: slow."""

from __future__ import annotations

import glob
import os
import signal
import tempfile
from pathlib import Path

import pytest
from helpers_proc import FleetRun, run_to_end, wait_until

pytestmark = pytest.mark.slow

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
SHORT = [str(PAPER), "--t-end", "0.3", "--control-rate", "100"]


def _folders(run_id: str) -> list[str]:
    return glob.glob(os.path.join(tempfile.gettempdir(), f"fleet-{run_id}-*"))


def test_successful_run_leaves_no_folder(tmp_path):
    rc, fr = run_to_end(SHORT, tmp_path, tag="clean")
    assert rc == 0, fr.diagnostics()
    assert _folders(fr.run_id) == [], "the node-log folder of a successful run was left behind"


def test_keep_logs_keeps_the_folder(tmp_path):
    rc, fr = run_to_end([*SHORT, "--keep-logs"], tmp_path, tag="keep")
    assert rc == 0, fr.diagnostics()
    (d,) = _folders(fr.run_id)
    try:
        assert (Path(d) / "result.npz").exists() and (Path(d) / "plant.log").exists()
        assert d in fr.stderr()
    finally:
        import shutil

        shutil.rmtree(d, ignore_errors=True)


def test_failed_run_keeps_the_folder_and_prints_it(tmp_path):
    fr = FleetRun([*SHORT, "--start-timeout", "0.01"], tmp_path, tag="fail")
    try:
        fr.start()
        rc = fr.wait(timeout=120)
    finally:
        fr.cleanup()
    assert rc == 1, fr.diagnostics()
    (d,) = _folders(fr.run_id)
    try:
        assert f"node logs kept in {d}" in fr.stderr()
        assert "(no log dir)" not in fr.node_logs()  # helpers_proc still finds the logs of a failed run
    finally:
        import shutil

        shutil.rmtree(d, ignore_errors=True)


def test_stopped_run_says_interrupted(tmp_path):
    fr = FleetRun([str(PAPER), "--t-end", "60", "--control-rate", "100", "--pace", "1"], tmp_path, tag="stop")
    try:
        fr.start()
        fr.wait_ready()
        import time

        time.sleep(1.0)
        fr.proc.send_signal(signal.SIGTERM)
        rc = fr.wait(timeout=60)
    finally:
        fr.cleanup()
    assert rc == 130, fr.diagnostics()
    out = fr.stdout()
    assert "interrupted (partial metrics)" in out and ": ok," not in out, out
    assert _folders(fr.run_id) == []  # a clean stop is not a failure: nothing left behind


def test_a_node_that_does_not_stop_prints_its_threads_stacks(tmp_path, capsys):
    """`Child.report_stuck` (the launcher, when a node has not stopped in time): the node answers
    `STACKS_SIGNAL` from `dump_stacks_on_signal` with every thread's stack in its log, and the
    launcher prints it, so a hang says where it is (here: a thread blocked in `stuck_in_here`)."""
    import sys

    from fleet.apps.launcher import Child

    code = (
        "import sys, threading, time\n"
        "from fleet.transport.nodeutil import dump_stacks_on_signal\n"
        "dump_stacks_on_signal()\n"
        "def stuck_in_here():\n"
        "    threading.Event().wait(120)\n"
        "threading.Thread(target=stuck_in_here, daemon=True).start()\n"
        "print('ready', file=sys.stderr, flush=True)\n"
        "time.sleep(120)\n"
    )
    c = Child("plant", [sys.executable, "-c", code], tmp_path)
    try:
        wait_until(lambda: "ready" in c.tail() or c.proc.poll() is not None, timeout=60, what="the node to start")
        assert "ready" in c.tail(), c.tail()
        c.report_stuck("did not stop within 20 s of SIGTERM")
        err = capsys.readouterr().err
        assert "fleet run: plant did not stop within 20 s of SIGTERM; its threads' stacks" in err, err
        assert "stuck_in_here" in err and "most recent call first" in err, err
        assert c.proc.poll() is None  # a stack dump, not a stop
    finally:
        c.proc.kill()
        c.proc.wait(timeout=30)
        c.log.close()
