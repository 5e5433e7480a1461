"""The fleets running on this machine: a launcher registers its run id and router endpoint, and the
attaching commands (`fleet netem`, `fleet viewer`, `fleet record`) find them when no --run/--connect
is given.

One small JSON file per run in ``<temp dir>/fleet-runs-<uid>/<run>.json``: ``{"run", "endpoint",
"pid", "mode", "scenario", "started", "auth", "tls"}`` (the paths of its auth file and of its TLS
files, never a password or a key's content); written when the fleet is ready, removed when the launcher
ends. A file whose launcher is gone (SIGKILL) is ignored and removed by the next lookup.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path


class RunLookupError(ValueError):
    """No fleet, or several, match what the command was given."""


def registry_dir() -> Path:
    """``<temp dir>/fleet-runs-<uid>``: per user, so one user's runs never answer another's command."""
    return Path(tempfile.gettempdir()) / f"fleet-runs-{os.getuid()}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def registered(*, run: str, endpoint: str, mode: str, scenario: str, auth: str | None = None,
               tls: dict | None = None) -> Iterator[Path]:
    """Register a running fleet for the lifetime of the ``with`` block."""
    d = registry_dir()
    d.mkdir(mode=0o700, exist_ok=True)
    path = d / f"{run}.json"
    tmp = d / f".{run}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps({"run": run, "endpoint": endpoint, "pid": os.getpid(), "mode": mode,
                               "scenario": scenario, "started": time.time(), "auth": auth,
                               "tls": tls or {}}))
    os.replace(tmp, path)  # atomic: a reader sees the whole file or none
    try:
        yield path
    finally:
        with contextlib.suppress(OSError):
            if json.loads(path.read_text()).get("pid") == os.getpid():
                path.unlink()


def live_runs() -> list[dict]:
    """The registered runs whose launcher still lives, oldest first (stale files are removed)."""
    out = []
    d = registry_dir()
    if not d.is_dir():
        return out
    for f in d.glob("*.json"):
        try:
            rec = json.loads(f.read_text())
            pid = int(rec["pid"])
            str(rec["run"]), str(rec["endpoint"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if _alive(pid):
            out.append(rec)
        else:
            with contextlib.suppress(OSError):
                f.unlink()
    return sorted(out, key=lambda r: r.get("started", 0.0))


def resolve_run(*, run: str | None, connect: list[str] | None) -> tuple[str, list[str] | None]:
    """(run id, connect endpoints) for an attaching command. Given both: as given. Given a run id
    only: that run's registered endpoint (or the given id with the default endpoint, if it is not
    registered here). Given neither: the one fleet running here; an error naming them if there are
    several, and ("default", None) (the defaults) if there is none."""
    if run is not None and connect:
        return run, connect
    runs = live_runs()
    if run is not None:
        for r in runs:
            if r["run"] == run:
                return run, [r["endpoint"]]
        return run, connect
    if connect:
        return "default", connect
    if len(runs) == 1:
        return runs[0]["run"], [runs[0]["endpoint"]]
    if len(runs) > 1:
        listing = "; ".join(f"--run {r['run']} ({r['mode']}, {Path(r['scenario']).name}, router {r['endpoint']})"
                            for r in runs)
        raise RunLookupError(f"{len(runs)} fleets are running here: pass one of: {listing}")
    return "default", None


def resolve_args(args: argparse.Namespace) -> None:
    """Fill ``args.run`` and ``args.connect`` in place (see :func:`resolve_run`); a --config file
    is taken as the user's own choice of endpoints."""
    if getattr(args, "config", None):
        if args.run is None:
            args.run = "default"
        return
    given = bool(args.connect)
    args.run, args.connect = resolve_run(run=args.run, connect=args.connect)
    if not given and getattr(args, "auth", None) is None:  # found here: its auth file too, if any
        rec = next((r for r in live_runs() if r["run"] == args.run), None)
        if rec is not None and rec.get("auth"):
            args.auth = rec["auth"]
    if not given and getattr(args, "tls_ca", None) is None:  # and its TLS settings, if the run uses TLS
        rec = next((r for r in live_runs() if r["run"] == args.run), None)
        for key, value in ((rec or {}).get("tls") or {}).items():  # make_config keywords = the flags' dests
            setattr(args, key, value)
