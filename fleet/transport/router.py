"""``fleet router``: a Zenoh router in a Python process (the pip package has no zenohd).

    python -m fleet.transport.router [--listen tcp/127.0.0.1:7447] [--run RUN] [--connect EP ...]

Listens on 127.0.0.1 only unless ``--allow-nonlocal``; multicast scouting off. When ready it
prints exactly one line ``router listening on tcp/127.0.0.1:PORT`` (flushed). SIGTERM or SIGINT
closes the session and exits 0 (in a few ms). A ``:0`` tcp port is replaced by a free port.
With ``--run RUN`` it declares the liveliness token ``fleet/RUN/alive/router/0``.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import sys
from collections.abc import Sequence

from fleet.transport import keys
from fleet.transport.nodeutil import LAUNCHER_ENV, PARENT_POLL_S, launcher_gone
from fleet.transport.session import (
    DEFAULT_ROUTER_PORT,
    add_zenoh_args,
    free_tcp_port,
    is_loopback_endpoint,
    make_config,
    open_session,
    router_endpoint,
)

__all__ = ["main", "build_parser"]

_STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
_PORT0_RE = re.compile(r"^(tcp/(?:127(?:\.\d{1,3}){3}|localhost|\[::1\])):0$")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet router", description="Run a Zenoh router for the fleet.")
    add_zenoh_args(p, default_mode="router", default_connect=False)
    p.add_argument("--run", default=None, help="run id: declare fleet/<run>/alive/router/0")
    return p


def _resolve_port0(endpoints: Sequence[str]) -> list[str]:
    out = []
    for ep in endpoints:
        m = _PORT0_RE.match(ep)
        out.append(f"{m.group(1)}:{free_tcp_port()}" if m else ep)
    return out


def _noop(signum: int, frame: object) -> None:  # pragma: no cover - never runs while blocked
    pass


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.mode != "router":
        print("fleet router: --mode must be router", file=sys.stderr)
        return 2
    if args.run is not None:
        try:
            keys.validate_run(args.run)
        except ValueError as e:
            print(f"fleet router: {e}", file=sys.stderr)
            return 2
    listen = _resolve_port0(args.listen or [router_endpoint(DEFAULT_ROUTER_PORT)])
    try:
        config = make_config(
            mode="router",
            connect=args.connect or [],
            listen=listen,
            config_file=args.config,
            lease_ms=args.lease_ms,
            allow_nonlocal=args.allow_nonlocal,
            auth_file=args.auth,
            tls_ca=args.tls_ca,
            tls_cert=args.tls_cert,
            tls_key=args.tls_key,
            tls_mutual=args.tls_mutual,
        )
    except (ValueError, TypeError) as e:
        print(f"fleet router: {e}", file=sys.stderr)
        return 2
    if args.auth is None and not all(is_loopback_endpoint(ep) for ep in listen):
        print(f"fleet router: WARNING: listening on {' '.join(listen)} without --auth: anyone who can reach "
              "this address can read the fleet and publish Formation and netem changes to it", file=sys.stderr)

    # Block SIGTERM/SIGINT before zenoh starts its threads (they inherit the mask), so the
    # signal stays pending for sigwait in this thread. A handler (instead of SIG_IGN, which a
    # background shell sets for SIGINT) makes sure the signal is not discarded.
    old_handlers = {s: signal.signal(s, _noop) for s in _STOP_SIGNALS}
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        try:
            cm = open_session(config)
            session = cm.__enter__()
        except Exception as e:  # zenoh.ZError: port in use, bad endpoint...
            print(f"fleet router: cannot open session: {e}", file=sys.stderr)
            return 1
        try:
            if args.run is not None:
                session.liveliness().declare_token(keys.liveliness(run=args.run, role="router", ident=0))
            print(f"router listening on {' '.join(listen)}", flush=True)
            if LAUNCHER_ENV in os.environ:  # started by a launcher: also end when orphaned
                while signal.sigtimedwait(_STOP_SIGNALS, PARENT_POLL_S) is None and not launcher_gone():
                    pass
            else:
                signal.sigwait(_STOP_SIGNALS)
        finally:
            cm.__exit__(None, None, None)
    finally:
        while signal.sigtimedwait(_STOP_SIGNALS, 0) is not None:  # drain repeats (TERM, TERM)
            pass
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        for s, h in old_handlers.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
    return 0


if __name__ == "__main__":
    sys.exit(main())
