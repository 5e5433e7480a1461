"""`fleet demo [SCENARIO]`: a realtime fleet and the web viewer, one command.

    fleet demo [SCENARIO] [--port 8080] [--host 127.0.0.1] [--controller blc|lc|lsmc]
               [--reference shared|slots] [--case nominal|disturbance|noise]
               [--mode realtime|lockstep] [--pace X] [--rate HZ] [--no-trails] [--no-hub]

Picks a free router port on 127.0.0.1, starts ``fleet run SCENARIO --mode realtime --reference
slots --forever --run demo-<pid> --port <router port> --control-rate 100 --hub`` as a child (a fresh
interpreter; ``--hub``: the router, the plant and the netem node in one process, the agents one
process each; ``--no-hub`` leaves it out), waits for
its ``fleet ready`` line, then runs the viewer in this process, connected to that router, and prints
the URL to open. ``--mode lockstep --pace X`` runs the deterministic lockstep fleet instead, paced
to at most X times real time (default 1): the same fleet whatever the machine's load, only slower
on a busy one (the browser tests use it). Ctrl-C or SIGTERM stops the viewer, then the fleet (SIGTERM, wait, SIGKILL of its
process group): nothing is left behind. If the fleet dies, the demo says so and exits non-zero.

The default scenario is the paper's (``scenarios/paper.toml`` in the repository).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from fleet.transport.nodeutil import StopFlag, child_env, die_with_parent
from fleet.transport.options import pace_value, port_value, positive_seconds, rate_hz
from fleet.transport.session import free_tcp_port, make_config
from fleet.transport.wake import Fifo
from viewer.lighting import add_environment_arg

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = ROOT / "scenarios" / "paper.toml"
READY_TIMEOUT_S = 180.0
STOP_GRACE_S = 8.0
DEMO_CONTROL_HZ = 100.0

__all__ = ["main", "build_parser", "FleetChild"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet demo", description="Start a realtime fleet and the web viewer.")
    p.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO), help="scenario TOML (default: the paper's)")
    p.add_argument("--port", type=port_value, default=8080, help="HTTP port of the viewer (default 8080)")
    p.add_argument("--host", default="127.0.0.1", help="interface the viewer serves on (default 127.0.0.1 only)")
    p.add_argument("--controller", default="blc", choices=("blc", "lc", "lsmc"))
    p.add_argument("--case", default="nominal", choices=("nominal", "disturbance", "noise"))
    p.add_argument("--reference", default="slots", choices=("shared", "slots"),
                   help="slots (default): eta_i^d = eta^d + h_i, the fleet takes the Delta shape")
    p.add_argument("--control-rate", type=rate_hz, default=DEMO_CONTROL_HZ,
                   help=f"control rate, Hz (default {DEMO_CONTROL_HZ:g}: a realtime rate a laptop keeps with "
                        "one process per agent; the paper's 1 kHz is for lockstep and `fleet sim`)")
    p.add_argument("--mode", default="realtime", choices=("realtime", "lockstep"),
                   help="realtime (default) or lockstep: deterministic, paced by --pace")
    p.add_argument("--pace", type=pace_value, default=1.0, metavar="X",
                   help="lockstep: at most X times real time (default 1; 0 = as fast as possible)")
    p.add_argument("--rate", type=rate_hz, default=20.0, help="scene update rate of the viewer, Hz (default 20)")
    p.add_argument("--no-trails", dest="trails", action="store_false", help="start with the trails hidden")
    add_environment_arg(p)
    p.add_argument("--router-port", type=port_value, default=None, help="router port on 127.0.0.1 (default: a free one)")
    p.add_argument("--record", default=None, metavar="FILE.mcap",
                   help="record the fleet to an MCAP file (fleet run --record: finalised when the demo stops)")
    p.add_argument("--foxglove", type=port_value, nargs="?", const=8765, default=None, metavar="PORT",
                   help="also serve the fleet live to Foxglove at ws://127.0.0.1:PORT (default 8765; a fleet record "
                        "node with the Foxglove SDK's WebSocket server, loopback only)")
    p.add_argument("--no-hub", action="store_true",
                   help="run the router, the plant and the netem node as three processes (`fleet run`'s default) "
                        "instead of one hub process (`fleet run --hub`: about 1.5x less CPU in all, "
                        "benchmarks/bench_demo.py)")
    p.add_argument("--ready-timeout", type=positive_seconds, default=READY_TIMEOUT_S, help="seconds to wait for the fleet")
    return p


class FleetChild:
    """``fleet run ... --forever`` as a child process in its own process group."""

    def __init__(self, argv: list[str]) -> None:
        self.argv = argv
        self.p = subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            bufsize=1, start_new_session=True, cwd=str(ROOT), env=child_env(), preexec_fn=die_with_parent(),
        )
        self.lines: Fifo[str] = Fifo()  # not queue.SimpleQueue: a Ctrl-C could hang its get (fleet.transport.wake)
        self.err_tail: list[str] = []
        threading.Thread(target=self._out, daemon=True).start()
        threading.Thread(target=self._err, daemon=True).start()

    def _out(self) -> None:
        for line in self.p.stdout:  # type: ignore[union-attr]
            self.lines.put(line.rstrip("\n"))

    def _err(self) -> None:
        for line in self.p.stderr:  # type: ignore[union-attr]
            # the launcher's status line is rewritten with \r: keep the last version of it
            self.err_tail = (self.err_tail + [line.rstrip("\n").split("\r")[-1]])[-30:]

    def wait_ready(self, timeout: float, stop: threading.Event) -> str:
        """The ``fleet ready ...`` line; RuntimeError if the fleet exits or the deadline passes."""
        deadline = time.monotonic() + timeout
        while not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                raise RuntimeError(f"the fleet was not ready after {timeout:.0f} s")
            line = self.lines.get(timeout=min(0.2, left))
            if line is None:
                if self.p.poll() is not None:
                    raise RuntimeError(f"the fleet exited with code {self.p.returncode} before it was ready")
                continue
            if line.startswith("fleet ready"):
                return line
        raise KeyboardInterrupt

    def stop(self, grace: float = STOP_GRACE_S) -> int | None:
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.p.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(self.p.pid, signal.SIGKILL)  # anything left in its group
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.p.wait(timeout=5)
        except subprocess.TimeoutExpired:  # pragma: no cover
            pass
        return self.p.returncode


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from fleet.run.scenario import ScenarioError, load_scenario
    from viewer.app import ingress_downsampling, run_viewer, start_viser, warm_up

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"fleet demo: {exc}", file=sys.stderr)
        return 2
    rport = args.router_port or free_tcp_port()
    rid = f"demo-{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{rport}"
    fleet_argv = [
        sys.executable, "-m", "fleet", "run", str(args.scenario), "--mode", args.mode, "--reference",
        args.reference, "--forever", "--run", rid, "--port", str(rport), "--controller", args.controller,
        "--case", args.case,
    ] + ([] if args.no_hub else ["--hub"])
    if args.control_rate is not None:
        fleet_argv += ["--control-rate", str(args.control_rate)]
    if args.mode == "lockstep" and args.pace:
        fleet_argv += ["--pace", repr(args.pace)]
    if args.record:
        fleet_argv += ["--record", str(Path(args.record).resolve())]

    # the viewer's one-off work (imports, compiled trajectory, meshes, the web server) before the
    # fleet starts: a realtime fleet must not be starved of CPU in its first seconds
    warm_up(scenario)
    try:
        server = start_viser(args.host, args.port, environment=args.environment)
    except Exception as exc:  # noqa: BLE001
        print(f"fleet demo: cannot start the web server on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    stop = StopFlag()  # SIGTERM/SIGINT; safe against repeated signals
    print(f"fleet demo: starting the fleet ({Path(args.scenario).name}, {args.controller}, "
          f"reference {args.reference}) on router {endpoint} ...", flush=True)
    child = FleetChild(fleet_argv)
    live = None
    rc = 0
    try:
        try:
            ready = child.wait_ready(args.ready_timeout, stop)
        except RuntimeError as exc:
            tail = "\n".join(child.err_tail[-15:])
            print(f"fleet demo: {exc}\n{tail}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            return 0
        print(f"fleet demo: {ready}", flush=True)
        if args.foxglove is not None:
            from fleet.nodes.record_node import start_live_recorder

            live = start_live_recorder(port=args.foxglove, endpoint=endpoint, run_id=rid, scenario=str(args.scenario),
                                       node_args=["--controller", args.controller, "--case", args.case,
                                                  "--reference", args.reference, "--time-mode", args.mode]
                                       + ([] if args.control_rate is None else ["--control-rate", str(args.control_rate)]))
            print(f"fleet demo: live in Foxglove at ws://127.0.0.1:{args.foxglove}", flush=True)
        config = make_config(mode="client", connect=[endpoint])
        config.insert_json5("downsampling", json.dumps(ingress_downsampling(rid)))

        def watch() -> None:  # the fleet dying ends the demo
            while not stop.is_set():
                if child.p.poll() is not None:
                    print(f"fleet demo: the fleet exited with code {child.p.returncode}:\n"
                          + "\n".join(child.err_tail[-15:]), file=sys.stderr)
                    watch.died = True  # type: ignore[attr-defined]
                    stop.set()
                    return
                stop.wait(0.2)

        watch.died = False  # type: ignore[attr-defined]
        threading.Thread(target=watch, daemon=True).start()
        rc = run_viewer(config=config, run=rid, scenario=scenario, reference=args.reference, host=args.host,
                        port=args.port, rate=args.rate, trails=args.trails, prog="fleet demo", stop=stop,
                        server=server)
        if watch.died:  # type: ignore[attr-defined]
            rc = 1
    finally:
        stop.restore()
        try:
            server.stop()  # (run_viewer stops it too; a second stop is harmless)
        except Exception:  # noqa: BLE001
            pass
        if live is not None:
            from fleet.nodes.record_node import stop_recorder

            if stop_recorder(live, timeout=10.0) is None:
                live.kill()
                live.wait()
        code = child.stop()
        print(f"fleet demo: stopped (fleet exit code {code})", file=sys.stderr, flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
