"""Process helpers for the process-level emulator tests (tests/test_emulator*.py) and benchmarks.

Everything here starts real OS processes (`fleet run`, `fleet sim`, single nodes) talking zenoh on
127.0.0.1 only, and guarantees they are gone afterwards, even when a test fails:

- every process is started in its own session (its own process group);
- the launcher's node processes live in sessions of their own (the launcher starts them with
  ``start_new_session``), so killing the launcher's group is not enough: the helpers remember every
  descendant they have seen (psutil) and, as a last resort, every process whose command line holds
  the run id (run ids made by :func:`new_run_id` are unique to this test process);
- waiting is always on a condition with a deadline (:func:`wait_until`), never a fixed sleep; a
  deadline for a run is derived from its simulated length (:func:`run_deadline`: start-up plus the
  simulated seconds at the slowest real-time factor a healthy run may show, MIN_RTF).

Typical use::

    with FleetRun(["scenarios/paper.toml", "--t-end", "3"], tmp_path) as fr:
        fr.wait_ready()
        rc = fr.wait()
        report = fr.json()
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
import psutil

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "scenarios" / "paper.toml"
PY = sys.executable
FLEET = [PY, "-m", "fleet"]
TRACE_KEYS = ("t", "eta", "nu", "tau")

_counter = itertools.count(1)

#: the slowest real-time factor a healthy process-level run may show before its test calls it stuck:
#: lockstep measured 1.4-3.5x real time on 2-core machines of this kind (README), realtime 1x (its
#: clock slips when starved); 0.1x leaves a factor 10 for a machine slower than those with a core busy
MIN_RTF = 0.1
#: start-up of a fleet (router + 6 fresh interpreters loading imports and the numba cache): ~5-10 s
#: on a quiet machine here; a cold cache on a 6x slower, busy machine is the bound
START_S = 180.0


def run_deadline(sim_s: float) -> float:
    """Wall seconds a run of ``sim_s`` simulated seconds may take after it is ready (see MIN_RTF)."""
    return START_S + float(sim_s) / MIN_RTF


def sim_seconds(argv: Sequence[str], default: float = 20.0) -> float:
    """The ``--t-end`` of a command line (the scenario's default, 20 s for the shipped ones, else)."""
    args = list(map(str, argv))
    for i, a in enumerate(args[:-1]):
        if a == "--t-end":
            return float(args[i + 1])
    return default


def new_run_id(tag: str = "t") -> str:
    """A run id unique to this process: ``<tag>-<pid>-<n>`` (matches [A-Za-z0-9_-]+)."""
    return f"{tag}-{os.getpid()}-{next(_counter)}"


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_is_free(port: int) -> bool:
    """True if 127.0.0.1:port can be bound (nobody listens on it any more)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def wait_until(pred: Callable[[], object], *, timeout: float, interval: float = 0.02, what: str = "condition"):
    """Poll ``pred`` until it returns something truthy (returned) or raise TimeoutError after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() >= deadline:
            raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
        time.sleep(interval)


def argv_of(cmdline: Sequence[str] | None) -> list[str]:
    """A process's arguments from psutil's ``cmdline()``: a node forked by the launcher's fork server
    (fleet.apps.forkserver) carries its command line as one process title padded with NULs, which psutil
    returns as one string and empty ones; split on spaces as ps shows it."""
    cl = list(cmdline or [])
    while cl and cl[-1] == "":
        cl.pop()
    return cl[0].split() if len(cl) == 1 and " " in cl[0] else cl


def thread_names(proc: psutil.Process) -> list[str]:
    """The names of a process's threads (Linux: /proc/PID/task/*/comm), sorted; zenoh names its own
    after their runtime pool ("rx-0", "tx-0", "app-0", ...)."""
    names = []
    for tid in os.listdir(f"/proc/{proc.pid}/task"):
        with contextlib.suppress(OSError):
            names.append(Path(f"/proc/{proc.pid}/task/{tid}/comm").read_text().strip())
    return sorted(names)


def is_fork_server(cmdline: Sequence[str] | None) -> bool:
    return argv_of(cmdline)[:2] == ["fleet", "fork-server"]


def procs_with(text: str) -> list[psutil.Process]:
    """Live processes whose command line contains ``text`` as one argument (zombies excluded)."""
    out = []
    me = os.getpid()
    for p in psutil.process_iter(["pid", "cmdline", "status"]):
        try:
            if p.info["pid"] == me or p.info["status"] == psutil.STATUS_ZOMBIE:
                continue
            if text in argv_of(p.info["cmdline"]):
                out.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return out


def _kill_all(procs: Sequence[psutil.Process], sig: int = signal.SIGKILL) -> None:
    for p in procs:
        with contextlib.suppress(psutil.NoSuchProcess, psutil.AccessDenied, ProcessLookupError):
            p.send_signal(sig)
    psutil.wait_procs(list(procs), timeout=5)


class ProcGroup:
    """Processes started by a test; :meth:`cleanup` SIGTERMs, then SIGKILLs all of them and every
    descendant ever seen, and any process carrying one of ``run_ids`` in its command line."""

    def __init__(self, *, run_ids: Sequence[str] = ()) -> None:
        self.popens: list[subprocess.Popen] = []
        self.seen: dict[int, psutil.Process] = {}
        self.run_ids = list(run_ids)
        self.files: list = []

    def start(self, argv: Sequence[str], *, log: Path, env: dict | None = None, cwd: Path | None = None,
              stdout: Path | None = None) -> subprocess.Popen:
        err = open(log, "wb")
        out = open(stdout, "wb") if stdout is not None else err
        self.files += [err, out]
        p = subprocess.Popen(list(argv), stdout=out, stderr=err, stdin=subprocess.DEVNULL, start_new_session=True,
                             cwd=str(cwd or REPO), env=env)
        self.popens.append(p)
        self.track()
        return p

    def track(self) -> None:
        """Remember every live descendant of the processes started here."""
        for p in self.popens:
            try:
                pp = psutil.Process(p.pid)
                self.seen.setdefault(p.pid, pp)
                for c in pp.children(recursive=True):
                    self.seen.setdefault(c.pid, c)
            except psutil.NoSuchProcess:
                continue

    def descendants(self, popen: subprocess.Popen) -> list[psutil.Process]:
        try:
            return psutil.Process(popen.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return []

    def leftovers(self) -> list[psutil.Process]:
        """Processes of this group still alive (started, seen, or carrying a run id)."""
        self.track()
        alive: dict[int, psutil.Process] = {}
        for pid, p in self.seen.items():
            with contextlib.suppress(psutil.NoSuchProcess, psutil.AccessDenied):
                if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                    alive[pid] = p
        for rid in self.run_ids:
            for p in procs_with(rid):
                alive.setdefault(p.pid, p)
        return list(alive.values())

    def cleanup(self, grace: float = 5.0) -> list[int]:
        """Stop everything; returns the pids that had to be killed after the grace period."""
        self.track()
        for p in self.popens:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace
        for p in self.popens:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
        rest = self.leftovers()
        killed = [p.pid for p in rest]
        _kill_all(rest)
        for p in self.popens:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for f in self.files:
            with contextlib.suppress(Exception):
                f.close()
        return killed


class FleetRun:
    """One ``fleet run`` launcher (plus its router and nodes) with a known run id and port.

    ``args`` are everything after ``fleet run`` except ``--run``/``--port`` (added here). stdout and
    stderr go to files in ``tmp``. Use as a context manager: leaving it kills whatever is left.
    """

    def __init__(self, args: Sequence[str], tmp: Path, *, run_id: str | None = None, port: int | None = None,
                 tag: str = "run", env: dict | None = None) -> None:
        self.env = env
        self.run_id = run_id or new_run_id(tag)
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.tmp = Path(tmp)
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.out_path = self.tmp / f"{self.run_id}.stdout"
        self.err_path = self.tmp / f"{self.run_id}.stderr"
        self.argv = FLEET + ["run", *map(str, args), "--run", self.run_id, "--port", str(self.port)]
        self.group = ProcGroup(run_ids=[self.run_id])
        self.proc: subprocess.Popen | None = None
        self.t_ready: float | None = None

    # ---- life cycle -----------------------------------------------------------------------
    def start(self) -> FleetRun:
        self.proc = self.group.start(self.argv, log=self.err_path, stdout=self.out_path, env=self.env)
        return self

    def __enter__(self) -> FleetRun:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.cleanup()

    def cleanup(self) -> list[int]:
        return self.group.cleanup()

    # ---- output ------------------------------------------------------------------------------
    def stdout(self) -> str:
        return self.out_path.read_text(errors="replace") if self.out_path.exists() else ""

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace") if self.err_path.exists() else ""

    def json(self) -> dict:
        """The ``--json`` object (the last non-empty stdout line)."""
        lines = [ln for ln in self.stdout().splitlines() if ln.strip()]
        if not lines:
            raise AssertionError(f"no stdout from fleet run; stderr:\n{self.diagnostics()}")
        try:
            return json.loads(lines[-1])
        except json.JSONDecodeError:  # no report (the launcher says why on stderr, the nodes in their logs)
            raise AssertionError(f"no JSON report from fleet run (last line {lines[-1]!r}):\n"
                                 f"{self.diagnostics()}") from None

    def logdir(self) -> Path | None:
        """The launcher's node-log directory /tmp/fleet-<run>-*/."""
        import glob
        import tempfile

        hits = sorted(glob.glob(os.path.join(tempfile.gettempdir(), f"fleet-{self.run_id}-*")))
        return Path(hits[-1]) if hits else None

    def node_logs(self, lines: int = 12) -> str:
        d = self.logdir()
        if d is None:
            return "(no log dir)"
        out = []
        for f in sorted(d.glob("*.log")):
            text = f.read_text(errors="replace").splitlines()[-lines:]
            if text:
                out.append(f"--- {f.name}\n" + "\n".join(text))
        return "\n".join(out)

    def diagnostics(self) -> str:
        return f"argv: {' '.join(self.argv)}\n--- stderr\n{self.stderr()[-3000:]}\n{self.node_logs()}"

    # ---- waiting -----------------------------------------------------------------------------
    def wait_ready(self, timeout: float = START_S) -> None:
        """Until the launcher prints ``fleet ready run=<id> ...``; fails if it exits first."""
        assert self.proc is not None

        def ready():
            self.group.track()
            if "fleet ready run=" + self.run_id in self.stdout():
                return True
            if self.proc.poll() is not None:
                raise AssertionError(f"fleet run exited ({self.proc.returncode}) before ready\n{self.diagnostics()}")
            return False

        wait_until(ready, timeout=timeout, interval=0.02, what=f"fleet ready ({self.run_id})")
        self.t_ready = time.monotonic()
        self.group.track()

    def wait(self, timeout: float | None = None) -> int:
        """Until the launcher exits (tracking its descendants meanwhile); returns its exit code.
        Default deadline: :func:`run_deadline` of the run's ``--t-end``."""
        assert self.proc is not None
        if timeout is None:
            timeout = run_deadline(sim_seconds(self.argv))
        deadline = time.monotonic() + timeout
        while self.proc.poll() is None:
            if time.monotonic() >= deadline:
                raise TimeoutError(f"fleet run did not finish in {timeout:.0f} s\n{self.diagnostics()}")
            self.group.track()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=0.1)
        return self.proc.returncode

    def nodes(self) -> list[psutil.Process]:
        """The launcher's live descendant processes that are the router and nodes (not its fork server)."""
        assert self.proc is not None
        out = []
        for p in self.group.descendants(self.proc):
            with contextlib.suppress(psutil.NoSuchProcess):
                if not is_fork_server(p.cmdline()):
                    out.append(p)
        return out

    def node(self, *words: str) -> psutil.Process:
        """The launcher's child whose command line contains ``words`` consecutively (e.g. "agent", "--id", "3")."""
        n = len(words)
        for p in self.nodes():
            with contextlib.suppress(psutil.NoSuchProcess):
                cl = argv_of(p.cmdline())
                if any(tuple(cl[i:i + n]) == words for i in range(len(cl) - n + 1)):
                    return p
        raise LookupError(f"no child with {' '.join(words)!r} in {[argv_of(p.cmdline()) for p in self.nodes()]}")


@contextlib.contextmanager
def fleet_run(args: Sequence[str], tmp: Path, **kw) -> Iterator[FleetRun]:
    fr = FleetRun(args, tmp, **kw)
    try:
        yield fr.start()
    finally:
        fr.cleanup()


def run_to_end(args: Sequence[str], tmp: Path, *, timeout: float | None = None, **kw) -> tuple[int, FleetRun]:
    """Start ``fleet run``, wait for ready and for the end; (exit code, FleetRun) after cleanup."""
    with fleet_run(args, tmp, **kw) as fr:
        fr.wait_ready()
        rc = fr.wait(timeout=timeout)
    return rc, fr


def fleet_sim(args: Sequence[str], *, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """``fleet sim ARGS`` as a subprocess (its own session; killed on timeout)."""
    p = subprocess.Popen(FLEET + ["sim", *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         stdin=subprocess.DEVNULL, start_new_session=True, cwd=str(REPO), text=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        raise
    finally:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    if p.returncode != 0:
        raise AssertionError(f"fleet sim {' '.join(map(str, args))} failed ({p.returncode}):\n{err}")
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


# ---- traces --------------------------------------------------------------------------------------


def load_trace(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k].copy() for k in z.files}


def trace_diff(a: Path | dict, b: Path | dict) -> dict[str, float]:
    """Max abs difference per trace key (t, eta, nu, tau); shapes must match."""
    ta = a if isinstance(a, dict) else load_trace(a)
    tb = b if isinstance(b, dict) else load_trace(b)
    out = {}
    for k in TRACE_KEYS:
        assert ta[k].shape == tb[k].shape, f"{k}: shape {ta[k].shape} != {tb[k].shape}"
        assert np.all(np.isfinite(ta[k])) and np.all(np.isfinite(tb[k])), f"{k}: non-finite values"
        out[k] = float(np.max(np.abs(ta[k] - tb[k]))) if ta[k].size else 0.0
    return out


# ---- zenoh ---------------------------------------------------------------------------------------


@contextlib.contextmanager
def zenoh_client(endpoint: str):
    """A zenoh client session connected to ``endpoint`` (loopback only), always closed."""
    from fleet.transport.session import make_config, open_session

    with open_session(make_config(mode="client", connect=[endpoint])) as s:
        yield s


def node_argv(role: str, scenario: Path | str, *, run_id: str, endpoint: str, extra: Sequence[str] = ()) -> list[str]:
    """The command line of one node as the launcher builds it (for runs assembled by hand)."""
    return FLEET + [role, str(scenario), *map(str, extra), "--run", run_id, "--connect", endpoint]
