"""Node processes forked from one warm interpreter (a fork server) instead of each starting cold.

A node that starts as a fresh interpreter spends 0.3-0.9 s importing numpy, numba, zenoh and the
project, and 0.3-0.8 s more in numba's first call (its code generator starts; loading a cached
function after that costs ~0.03 s): on a 2-core machine a 4-vessel fleet took ~5 s from launch to
ready, most of it these six cold starts side by side. The launcher forks a server first (before it
opens any zenoh session: a process with zenoh's runtime threads must not fork), which imports
everything and starts numba once, then forks one child per node on request: each node starts in
milliseconds with its own zenoh session, as a new process would.

Each child is a process of its own, as with ``subprocess.Popen``: its own session and process group
(``setsid``), its log as stdout and stderr, stdin from /dev/null, the environment it was given,
``PR_SET_PDEATHSIG`` (SIGKILL) to die with the server, which dies with the launcher the same way;
its process title (``ps``, ``/proc/PID/cmdline``) is the command line it stands for. The server
is in a session of its own too, so a signal to the launcher's process group reaches only the launcher. The launcher
holds a :class:`ServedProc` per child with Popen's ``pid``, ``returncode``, ``poll``, ``wait`` and
``send_signal``: the server reaps its children and reports each exit status over a pipe.

A command that is not ``[python, -m, fleet, ...]`` is exec'ed by the child instead (same
set-up). If the server cannot start, :meth:`ForkServer.spawn` raises :class:`ForkServerError` and
the launcher starts that node as a fresh interpreter.
"""

from __future__ import annotations

import gc
import json
import os
import select
import signal
import subprocess
import sys
import time
import traceback
from collections.abc import Sequence

#: what the server imports and warms before it serves (module names)
PRELOAD = ("agents.node", "plant.node", "netem.node", "fleet.nodes.record_node", "fleet.apps.cli")
#: how long a spawn waits for the server to be ready (its imports), s
READY_TIMEOUT_S = 60.0
#: how often the server looks for exited children, s, where it cannot wait for them (no pidfd:
#: Linux < 5.3); with pidfds it sleeps until a request or an exit
REAP_PERIOD_S = 0.02
PR_SET_PDEATHSIG = 1


class ForkServerError(RuntimeError):
    """The fork server is not running (it failed to start, or died)."""


def _pdeathsig(sig: int) -> None:
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux/glibc
        pass


def _set_title(title: str) -> None:
    try:
        import setproctitle
    except ImportError:  # the title is cosmetic: ps shows the launcher's command line then
        return
    setproctitle.setproctitle(title)


def _warm() -> None:
    """Import what the nodes import and start numba's code generator once (its first call)."""
    import importlib

    import numpy as np

    for name in PRELOAD:
        importlib.import_module(name)
    from fleet.foundation.kinematics import eta_dot

    # with arrays: numba's first typeof of an array imports numpy.ma (numpy loads it on first use), which
    # each child would import for itself (3 MiB of private memory each, measured)
    eta_dot(np.zeros(6), np.zeros(6))


def _send(fd: int, msg: dict) -> None:
    data = (json.dumps(msg) + "\n").encode()
    while data:
        data = data[os.write(fd, data):]


def _child(req: dict, *, server_pid: int) -> None:
    """In the forked child: set up as a new process would be, run the node, exit with its code."""
    code = 1
    try:
        os.setsid()
        _pdeathsig(signal.SIGKILL)
        if os.getppid() != server_pid:
            os.kill(os.getpid(), signal.SIGKILL)
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD, signal.SIGPIPE):
            signal.signal(s, signal.default_int_handler if s == signal.SIGINT else signal.SIG_DFL)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        log = os.open(req["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(log)
        os.close(devnull)
        os.closerange(3, 1 << 16)  # what the server and the launcher held (Popen's close_fds)
        # Python's streams on the new fds 0-2 (the parent's may be wrappers of other fds: pytest's capture)
        sys.stdin = sys.__stdin__ = open(0, closefd=False)
        sys.stdout = sys.__stdout__ = open(1, "w", buffering=1, closefd=False, errors="backslashreplace")
        sys.stderr = sys.__stderr__ = open(2, "w", buffering=1, closefd=False, errors="backslashreplace")
        env = dict(req["env"])
        from fleet.transport.nodeutil import LAUNCHER_ENV

        if LAUNCHER_ENV in env:  # the node watches its parent: this server
            env[LAUNCHER_ENV] = str(server_pid)
        os.environ.clear()
        os.environ.update(env)
        argv = list(req["argv"])
        if argv[:3] != [sys.executable, "-m", "fleet"]:
            os.execvpe(argv[0], argv, env)
        _set_title(" ".join(argv))
        sys.argv = ["fleet", *argv[3:]]
        from fleet.apps import cli

        try:
            rc = cli.main(argv[3:])
            code = rc if isinstance(rc, int) else (0 if rc is None else 1)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except KeyboardInterrupt:
            code = 130
    except BaseException:  # noqa: BLE001 - the child must never return into the server's loop
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code & 0xFF if code >= 0 else 1)


def _serve(req_r: int, resp_w: int, title: str, *, launcher_pid: int) -> None:
    """The server's loop: fork a child per request, report each child's exit; ends with the launcher."""
    os.setsid()  # a signal to the launcher's process group (Ctrl-C, a killpg) is not for the server:
    # it would take every node down with it (PDEATHSIG) before the launcher could stop them in order
    _pdeathsig(signal.SIGKILL)
    if os.getppid() != launcher_pid:  # the launcher died before the call
        os._exit(1)
    _set_title(title)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the launcher's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        signal.set_wakeup_fd(-1)  # the launcher's, if it set one
    except ValueError:
        pass
    try:
        _warm()
        # what is here now is shared with every child copy-on-write: kept out of the collector, whose
        # passes would otherwise write to every page of it in each child (RSS growth, not a leak)
        gc.collect()
        gc.freeze()
        _send(resp_w, {"ready": True})
    except BaseException as exc:  # noqa: BLE001
        _send(resp_w, {"error": f"{type(exc).__name__}: {exc}"})
        os._exit(1)
    me = os.getpid()
    buf = b""
    children: set[int] = set()
    pidfds: dict[int, int] = {}  # child pid -> its pidfd (readable once the child has exited)
    polled = False  # a child without a pidfd: look for exits every REAP_PERIOD_S
    open_ = True
    while open_ or children:
        fds = ([req_r] if open_ else []) + list(pidfds.values())
        timeout = REAP_PERIOD_S if polled or not fds else None
        ready, _, _ = select.select(fds, [], [], timeout) if fds else ([], [], [])
        if not fds:
            time.sleep(REAP_PERIOD_S)
        if req_r in ready:
            chunk = os.read(req_r, 65536)
            if not chunk:
                open_ = False  # the launcher is done: wait for the children it is stopping
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                req = json.loads(line)
                sys.stdout.flush()
                sys.stderr.flush()
                pid = os.fork()
                if pid == 0:
                    for fd in pidfds.values():
                        os.close(fd)
                    _child(req, server_pid=me)
                children.add(pid)
                try:
                    pidfds[pid] = os.pidfd_open(pid)
                except (AttributeError, OSError):  # (a kernel without pidfds)
                    polled = True
                _send(resp_w, {"id": req["id"], "pid": pid})
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                children.clear()
                break
            if pid == 0:
                break
            children.discard(pid)
            fd = pidfds.pop(pid, None)
            if fd is not None:
                os.close(fd)
            try:
                _send(resp_w, {"exit": pid, "code": os.waitstatus_to_exitcode(status)})
            except OSError:  # the launcher is gone
                pass
    os._exit(0)


class ServedProc:
    """A child of the fork server, with the part of ``subprocess.Popen`` the launcher uses."""

    def __init__(self, server: ForkServer, pid: int, args: list[str]) -> None:
        self._server, self.pid, self.args = server, pid, args
        self.returncode: int | None = None
        self.stdout = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self._server.pump(timeout=0.0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.returncode is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            self._server.pump(timeout=0.05 if left is None else min(0.05, left))
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """Start with :meth:`start` before the process opens any zenoh session; :meth:`spawn` a node;
    :meth:`close` when every child has been stopped (the server then exits)."""

    def __init__(self, *, title: str = "fleet fork-server") -> None:
        self.title = title
        self.pid: int | None = None
        self._req_w: int | None = None
        self._resp_r: int | None = None
        self._buf = b""
        self._ready = False
        self._error: str | None = None
        self._next_id = 0
        self._spawned: dict[int, int] = {}  # request id -> pid
        self._procs: dict[int, ServedProc] = {}
        self._exits: dict[int, int] = {}  # exits reported before their ServedProc existed

    def start(self) -> ForkServer:
        req_r, req_w = os.pipe()
        resp_r, resp_w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:
            try:
                os.close(req_w)
                os.close(resp_r)
                _serve(req_r, resp_w, self.title, launcher_pid=parent)
            finally:
                os._exit(1)
        os.close(req_r)
        os.close(resp_w)
        self.pid, self._req_w, self._resp_r = pid, req_w, resp_r
        return self

    def pump(self, *, timeout: float) -> None:
        """Read the server's reports (spawned pids, exits) for up to ``timeout`` s."""
        if self._resp_r is None:
            return
        ready, _, _ = select.select([self._resp_r], [], [], max(0.0, timeout))
        if not ready:
            return
        chunk = os.read(self._resp_r, 65536)
        if not chunk:  # the server died: its children died with it (PDEATHSIG)
            os.close(self._resp_r)
            self._resp_r = None
            self._error = self._error or "the fork server exited"
            for p in self._procs.values():
                if p.returncode is None:
                    p.returncode = -signal.SIGKILL
            return
        self._buf += chunk
        while b"\n" in self._buf:
            line, self._buf = self._buf.split(b"\n", 1)
            msg = json.loads(line)
            if "ready" in msg:
                self._ready = True
            elif "error" in msg:
                self._error = msg["error"]
            elif "pid" in msg:
                self._spawned[msg["id"]] = msg["pid"]
            elif "exit" in msg:
                p = self._procs.get(msg["exit"])
                if p is not None:
                    p.returncode = msg["code"]
                else:
                    self._exits[msg["exit"]] = msg["code"]

    def spawn(self, argv: Sequence[str], *, log: str, env: dict[str, str]) -> ServedProc:
        """Fork a child that runs ``argv`` (a ``[python, -m, fleet, ...]`` command line) with
        stdout and stderr appended to the file ``log``; raises ForkServerError if the server is not
        running (or not ready within READY_TIMEOUT_S)."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not self._ready:
            if self._error is not None or self._resp_r is None or time.monotonic() > deadline:
                raise ForkServerError(self._error or "the fork server is not ready")
            self.pump(timeout=0.05)
        self._next_id += 1
        rid = self._next_id
        try:
            _send(self._req_w, {"id": rid, "argv": list(argv), "log": str(log), "env": dict(env)})
        except OSError as exc:
            raise ForkServerError(f"the fork server is gone ({exc})") from exc
        while rid not in self._spawned:
            if self._resp_r is None:
                raise ForkServerError(self._error or "the fork server exited")
            self.pump(timeout=0.05)
        pid = self._spawned.pop(rid)
        proc = ServedProc(self, pid, list(argv))
        self._procs[pid] = proc
        if pid in self._exits:
            proc.returncode = self._exits.pop(pid)
        return proc

    def close(self) -> None:
        """No more spawns: the server exits once its children have (call after stopping them)."""
        if self._req_w is not None:
            os.close(self._req_w)
            self._req_w = None
        if self.pid is not None:
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                pid, _ = os.waitpid(self.pid, os.WNOHANG)
                if pid:
                    break
                self.pump(timeout=0.02)
            else:
                try:
                    os.kill(self.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                os.waitpid(self.pid, 0)
            self.pid = None
        if self._resp_r is not None:
            os.close(self._resp_r)
            self._resp_r = None
