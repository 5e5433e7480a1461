"""Process helpers shared by the viewer's process-level and browser tests.

Every child is started as a fresh interpreter in its own session (process group); ``stop()``
sends SIGTERM to the group, waits, then SIGKILLs it: nothing is left behind, also on failure.
Waits are on conditions with deadlines. A start deadline only bounds a process that hangs (one that
exits fails at once), so it is generous: START_S covers imports and a cold numba cache on a machine
several times slower than a quiet one, with a busy core.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
FAKE_FLEET = Path(__file__).resolve().parent / "fake_fleet.py"
PAPER = ROOT / "scenarios" / "paper.toml"
START_S = 180.0


class Proc:
    """A child process whose stdout lines are collected by a reader thread (stderr to a file)."""

    def __init__(self, args: list[str], *, name: str = "proc", env: dict | None = None) -> None:
        self.name = name
        self.args = args
        import tempfile

        self._err = tempfile.TemporaryFile()
        e = dict(os.environ)
        e.setdefault("PYTHONUNBUFFERED", "1")
        if env:
            e.update(env)
        self.p = subprocess.Popen(
            args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=self._err, text=True, bufsize=1,
            cwd=str(ROOT), env=e, start_new_session=True,
        )
        self.lines: list[str] = []
        self._q: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.p.stdout:  # type: ignore[union-attr]
            line = line.rstrip("\n")
            with self._lock:
                self.lines.append(line)
            self._q.put(line)

    def stderr(self) -> str:
        try:
            self._err.seek(0)
            return self._err.read().decode(errors="replace")[-4000:]
        except Exception:  # noqa: BLE001
            return ""

    def wait_line(self, pred: Callable[[str], bool] | str, timeout: float = 30.0) -> str:
        """The first stdout line (from now on, or already seen) matching ``pred`` (a prefix or a
        predicate)."""
        test = (lambda s: s.startswith(pred)) if isinstance(pred, str) else pred
        with self._lock:
            for line in self.lines:
                if test(line):
                    return line
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{self.name}: no matching line in {timeout} s; rc={self.p.poll()}\n"
                                   f"stdout tail: {self.lines[-10:]}\nstderr: {self.stderr()}")
            try:
                line = self._q.get(timeout=min(left, 0.1))
            except queue.Empty:
                if self.p.poll() is not None and self._q.empty():
                    time.sleep(0.05)
                    if self._q.empty():
                        raise RuntimeError(f"{self.name} exited rc={self.p.returncode}\nstdout tail: "
                                           f"{self.lines[-10:]}\nstderr: {self.stderr()}") from None
                continue
            if test(line):
                return line

    def events(self, kind: str | None = None) -> list[dict]:
        """The JSON lines printed so far (fake fleet records), optionally of one ``event``."""
        out = []
        with self._lock:
            lines = list(self.lines)
        for line in lines:
            if line.startswith("{"):
                try:
                    ev = json.loads(line)
                except ValueError:
                    continue
                if kind is None or ev.get("event") == kind:
                    out.append(ev)
        return out

    def wait_event(self, pred: Callable[[dict], bool], timeout: float = 20.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for ev in self.events():
                if pred(ev):
                    return ev
            if self.p.poll() is not None:
                raise RuntimeError(f"{self.name} exited rc={self.p.returncode}: {self.stderr()}")
            time.sleep(0.02)
        raise TimeoutError(f"{self.name}: no matching event in {timeout} s; events: {self.events()[-5:]}")

    def alive(self) -> bool:
        return self.p.poll() is None

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGTERM the process group, wait up to ``grace`` s, then SIGKILL. Returns the exit code."""
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.p.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                pass
        # whatever is left of the group (children of children), then the process itself
        try:
            os.killpg(self.p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.p.wait(timeout=5)
        except subprocess.TimeoutExpired:  # pragma: no cover
            pass
        return self.p.returncode


def start_router(run: str | None = None, port: int | None = None) -> tuple[Proc, str]:
    from fleet.transport.session import free_tcp_port

    port = port or free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    args = [PY, "-m", "fleet.transport.router", "--listen", ep] + (["--run", run] if run else [])
    p = Proc(args, name="router")
    try:
        p.wait_line("router listening on", timeout=START_S)
    except Exception:
        p.stop()
        raise
    return p, ep


def start_fake_fleet(endpoint: str, run: str, scenario: Path = PAPER, rate: float = 50.0) -> Proc:
    p = Proc([PY, str(FAKE_FLEET), "--connect", endpoint, "--run", run, "--scenario", str(scenario),
              "--rate", str(rate)], name="fake-fleet")
    try:
        p.wait_line("fake fleet ready", timeout=START_S)
    except Exception:
        p.stop()
        raise
    return p


def start_viewer(endpoint: str, run: str, port: int, scenario: Path | None = PAPER, extra: list[str] | None = None) -> tuple[Proc, str]:
    args = [PY, "-m", "fleet", "viewer", "--connect", endpoint, "--run", run, "--port", str(port)]
    if scenario is not None:
        args += ["--scenario", str(scenario)]
    args += extra or []
    p = Proc(args, name="viewer")
    try:
        url = wait_viewer_url(p)
    except Exception:
        p.stop()
        raise
    return p, url


def wait_viewer_url(p: Proc, timeout: float = START_S) -> str:
    """The page's URL from the "viewer ready url=..." line of ``p`` (`fleet viewer`, `fleet demo`)."""
    return p.wait_line("viewer ready", timeout=timeout).split("url=", 1)[1].split()[0]
