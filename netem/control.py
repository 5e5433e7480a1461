"""`fleet netem set [--run ID] LINK SPEC` and `fleet netem show [--run ID]`: live link control.

`set` validates the spec locally (a bad word is refused before anything is sent), publishes a
versioned NetemConfig ("LINK: SPEC"; LINK is i->j, i<->j or all/*), and waits for the netem node's
acknowledgement (lockstep: the step it applied at). `show` prints the current spec and per-link
statistics from the next LinkStatsMsg.
"""

from __future__ import annotations

import argparse
import sys
import time

from fleet.transport import keys, wire
from fleet.transport.options import nonneg_int, positive_seconds, run_id
from fleet.apps.runs import RunLookupError, resolve_args
from fleet.transport.session import add_zenoh_args, config_from_args, declare_lockstep_publisher, open_session


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet netem", description="Change or show a running fleet's links.")
    sub = p.add_subparsers(dest="verb", required=True)
    s = sub.add_parser("set", help="set one link (i->j, i<->j) or all links (all, *)")
    s.add_argument("link")
    s.add_argument("spec", nargs="+", help='tc-netem words, e.g. "delay 100ms 10ms loss 5%%" or "cut" or "clear"')
    s.add_argument("--apply-at-step", type=nonneg_int, default=None, help="lockstep: the step to apply at")
    sh = sub.add_parser("show", help="print the current spec and link statistics")
    for q in (s, sh):
        q.add_argument("--run", type=run_id, default=None,
                       help="run id, [A-Za-z0-9_-]+ (default: the one fleet running on this machine)")
        q.add_argument("--timeout", type=positive_seconds, default=5.0)
        add_zenoh_args(q)
    return p


def format_stats(msg: wire.LinkStatsMsg) -> str:
    lines = [f"spec: {msg.spec or '(ideal)'}", f"at step {msg.step}, t = {msg.t:.3f} s",
             f"{'link':>6} {'sent':>8} {'deliv':>8} {'drop':>7} {'dup':>5} {'reord':>6} {'mean':>8} {'p50':>8} {'p99':>8}  state"]
    for name, s in msg.links.items():
        def ms(x):
            return "-" if x is None else f"{x:.2f}"
        lines.append(f"{name:>6} {s.sent:>8} {s.delivered:>8} {s.dropped:>7} {s.duplicated:>5} {s.reordered:>6} "
                     f"{ms(s.delay_mean_ms):>8} {ms(s.delay_p50_ms):>8} {ms(s.delay_p99_ms):>8}  {s.ge_state or ''}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.verb == "set":
        from netem.spec import SpecError, parse_link_spec

        words = " ".join(args.spec)
        link = "*" if args.link in ("all", "*") else args.link
        try:
            parse_link_spec(words)
            from netem.spec import parse_netem_spec

            parse_netem_spec(f"{link}: {words}")
        except SpecError as exc:
            print(f"fleet netem set: refused: {exc}", file=sys.stderr)
            return 2
    else:
        link = words = ""
    prog = f"fleet netem {args.verb}"
    try:
        resolve_args(args)  # no --run/--connect: the fleet this machine runs (fleet/apps/runs.py)
    except RunLookupError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    try:
        config = config_from_args(args)
    except Exception as exc:  # noqa: BLE001 - a bad endpoint, a non-loopback one without --allow-nonlocal, a bad --config
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    cm = open_session(config)
    try:
        s = cm.__enter__()
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError: no router at the endpoints
        where = ", ".join(args.connect or []) or (f"--config {args.config}" if args.config else "tcp/127.0.0.1:7447")
        why = str(exc).split("  at ")[0].strip()
        print(f"{prog}: cannot reach a fleet router at {where} ({why}); is the fleet running? "
              "Pass its router with --connect ENDPOINT (and the run id with --run)", file=sys.stderr)
        return 1
    try:
        return _talk(args, s, link, words)
    finally:
        cm.__exit__(None, None, None)


def _talk(args, s, link: str, words: str) -> int:
    """Show the stats or send the config and wait for its acknowledgement, on an open session."""
    if args.verb == "show":
        inbox = wire.LatestInbox()
        s.declare_subscriber(keys.link_stats(run=args.run), inbox)
        dec = wire.Decoder(wire.LinkStatsMsg)
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            if inbox.wait(timeout=0.1):
                for _, p in inbox.take().items():
                    m = dec.decode(p)
                    if m is not None:
                        print(format_stats(m))
                        return 0
        print(f"fleet netem show: no link statistics from run {args.run!r} within {args.timeout} s", file=sys.stderr)
        return 1
    acks = wire.FifoInbox()
    s.declare_subscriber(keys.netem_ack(run=args.run), acks)
    pub = declare_lockstep_publisher(s, keys.netem_config(run=args.run))  # must arrive, as the viewer's
    version = time.time_ns() // 1000
    deadline = time.monotonic() + args.timeout
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    pub.put(wire.encode(wire.NetemConfig(version=version, spec=f"{link}: {words}", apply_at_step=args.apply_at_step)))
    dec = wire.Decoder(wire.NetemAck)
    while time.monotonic() < deadline:
        item = acks.get(timeout=0.1)
        if item is None:
            continue
        ack = dec.decode(item[1])
        if ack is None or ack.version != version:
            continue
        if ack.ok:
            at = "" if ack.applied_at_step is None else f" at step {ack.applied_at_step}"
            print(f"applied {link}: {words}{at}")
            return 0
        print(f"fleet netem set: refused by the netem node: {ack.error}", file=sys.stderr)
        return 2
    print(f"fleet netem set: no acknowledgement from run {args.run!r} within {args.timeout} s", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
