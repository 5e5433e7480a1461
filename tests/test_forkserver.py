"""fleet.apps.forkserver: nodes forked from one warm process behave as the fresh interpreters they replace
(exit codes, signals, logs, environment, process title, death with the server)."""

from __future__ import annotations

import os
import signal
import sys
import time

import psutil
import pytest

from fleet.apps.forkserver import ForkServer, ForkServerError
from fleet.transport.nodeutil import LAUNCHER_ENV
from helpers_proc import argv_of, free_port, wait_until

PY = [sys.executable, "-m", "fleet"]


@pytest.fixture()
def server():
    fs = ForkServer(title="fleet fork-server --run test").start()
    yield fs
    fs.close()


def test_a_fleet_command_runs_in_the_child_with_its_exit_code_and_log(server, tmp_path):
    log = tmp_path / "sim.log"
    p = server.spawn([*PY, "sim", str(tmp_path / "missing.toml")], log=str(log), env=dict(os.environ))
    assert p.wait(timeout=60) == 2  # a missing scenario file: the CLI's usage error
    text = log.read_text()
    assert "missing.toml" in text and "Traceback" not in text, text


def test_another_command_is_executed_with_the_environment_given(server, tmp_path):
    log = tmp_path / "exec.log"
    code = ("import os, sys; print(os.environ['FLEET_TEST_VALUE'], os.environ['%s'], os.getppid()); sys.exit(7)"
            % LAUNCHER_ENV)
    env = {**os.environ, "FLEET_TEST_VALUE": "seen", LAUNCHER_ENV: "1"}
    p = server.spawn([sys.executable, "-c", code], log=str(log), env=env)
    assert p.wait(timeout=60) == 7
    value, launcher, parent = log.read_text().split()
    # the node watches its parent, which is the server (fleet.transport.nodeutil.launcher_gone)
    assert value == "seen" and launcher == parent == str(server.pid)


def test_a_served_node_has_its_title_session_and_signals(server, tmp_path):
    port = free_port()
    argv = [*PY, "router", "--listen", f"tcp/127.0.0.1:{port}", "--run", "fs-test"]
    p = server.spawn(argv, log=str(tmp_path / "router.log"), env=dict(os.environ))
    proc = psutil.Process(p.pid)
    wait_until(lambda: argv_of(proc.cmdline()) == argv, timeout=30, what="the child's process title")
    assert os.getsid(p.pid) == p.pid != os.getsid(0)  # a session of its own, as Popen(start_new_session)
    assert proc.ppid() == server.pid
    assert p.poll() is None
    p.send_signal(signal.SIGKILL)
    assert p.wait(timeout=30) == -signal.SIGKILL  # Popen's convention for a signal
    with pytest.raises(psutil.NoSuchProcess):
        psutil.Process(p.pid).status()


def test_children_die_with_the_server_and_report_it(tmp_path):
    fs = ForkServer().start()
    try:
        p = fs.spawn([sys.executable, "-c", "import time; time.sleep(120)"], log=str(tmp_path / "s.log"),
                     env=dict(os.environ))
        assert p.poll() is None
        os.kill(fs.pid, signal.SIGKILL)
        assert p.wait(timeout=30) == -signal.SIGKILL  # the server's pipe closed: its children are gone
        wait_until(lambda: not psutil.pid_exists(p.pid) or psutil.Process(p.pid).status() == psutil.STATUS_ZOMBIE,
                   timeout=30, what="the child to die with its server (PR_SET_PDEATHSIG)")
        with pytest.raises(ForkServerError):
            fs.spawn([sys.executable, "-c", "pass"], log=str(tmp_path / "t.log"), env=dict(os.environ))
    finally:
        fs.close()


def test_wait_times_out_like_popen(server, tmp_path):
    import subprocess

    p = server.spawn([sys.executable, "-c", "import time; time.sleep(120)"], log=str(tmp_path / "s.log"),
                     env=dict(os.environ))
    t0 = time.monotonic()
    with pytest.raises(subprocess.TimeoutExpired):
        p.wait(timeout=0.2)
    assert time.monotonic() - t0 < 30
    p.kill()
    assert p.wait(timeout=30) == -signal.SIGKILL
