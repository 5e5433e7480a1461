"""The suite stays stoppable: a SIGTERM to pytest ends it even after a test ran a node's main
in-process (that main installs its StopFlag handlers in pytest's process; tests/conftest.py puts
pytest's back after each test).

Checked in a pytest of its own (a subprocess): its first test runs `fleet plant` in-process with no
router to reach (it exits 1 at once), its second test signals its own process with SIGTERM and
then waits. With the handlers put back the SIGTERM ends that pytest at once; without, the flag is
set, nothing reads it, and the wait runs out (the child prints "still running")."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

TESTS = Path(__file__).resolve().parent

INNER = textwrap.dedent(
    """
    import os, signal, socket, time

    from fleet.apps import cli

    PAPER = {paper!r}


    def test_a_node_main_in_process():
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        s.close()  # (nothing listens there: the node cannot connect and says so)
        assert cli.main(["plant", PAPER, "--t-end", "0.1", "--connect", f"tcp/127.0.0.1:{{port}}"]) == 1


    def test_then_a_sigterm_stops_the_suite():
        os.kill(os.getpid(), signal.SIGTERM)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            time.sleep(0.05)
        print("still running", flush=True)
    """
)


def test_a_sigterm_stops_the_suite_after_a_node_main_ran_in_process(tmp_path):
    (tmp_path / "conftest.py").write_text((TESTS / "conftest.py").read_text())
    (tmp_path / "test_inner.py").write_text(INNER.format(paper=str(TESTS.parent / "scenarios" / "paper.toml")))
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", "-p", "no:randomly",
                        str(tmp_path / "test_inner.py")], cwd=str(TESTS.parent), capture_output=True, text=True,
                       timeout=300)
    assert "still running" not in p.stdout, p.stdout[-2000:]
    assert p.returncode == -signal.SIGTERM, (p.returncode, p.stdout[-2000:], p.stderr[-2000:])
