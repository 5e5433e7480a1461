"""``fleet hub``: the run's router, plant and netem node in one process (``fleet run --hub``).

    python -m fleet hub SCENARIO --run RUN --listen tcp/127.0.0.1:PORT --result R.npz [run options]

A lockstep step of three processes is a chain of four sequential hops (state -> agent, pose ->
netem, bundle -> agent, tau -> plant), each two network legs (client -> router -> client). Here the
plant and the netem node are the router's own session: every hop is one leg (agent <-> this process),
and the router forwards nothing of theirs.
The nodes are the same classes (`plant.node.PlantNode`, `netem.node.NetemNode`), on one session:
the plant in the main thread, the netem node in a thread. They declare their own liveliness tokens
(plant/0, netem/0, and router/0 as the router does). The agents stay one process each, started with
``--hub``.

One process buys more than the legs: an agent's pose is its vessel's measurement (`wire.pose_of`),
so the plant hands the netem node each step's states in process (`NetemNode.take_states`) and the
netem node makes the poses itself instead of reading the agents' tx keys. In lockstep each bundle
then carries its agent's state (`wire.PoseBundle.state`): a step is two legs, bundle -> agent and
tau -> hub, and the agents the plant serves at a step are its members. In realtime the poses enter
the links when the plant publishes, and the plant's thread runs that netem turn itself (the
bundles of the sample; `NetemNode.take_states`, under the netem node's turn lock), so no thread
wakes per sample to make them: the netem thread keeps what a link holds back (a delay) and the
time between runs. The agents' poses and the plant's states still go out, for the
viewer and the recorder, while one subscribes (`fleet.transport.session.MatchingFlag`).

When ready it prints ``router listening on ENDPOINT`` (flushed), as `fleet.transport.router` does,
then runs the plant to its end. The end of the run is the plant's result file (``--result``): the
process stays up after it, routing, as a separate router and netem node would,
until SIGTERM or SIGINT. It exits at once, non-zero, if the plant fails or the netem node raises.
What holds in lockstep holds unchanged: the result equals the engine's, and the three processes'
bit for bit (tests/test_emulator_lockstep.py).
"""

from __future__ import annotations

import argparse
import sys
import threading

from fleet.run.nodeoptions import node_parser
from fleet.run.runspec import netem_from_args
from fleet.run.scenario import ScenarioError
from fleet.transport import keys
from fleet.transport.nodeutil import StopFlag, dump_stacks_on_signal
from fleet.transport.session import config_from_args, open_session

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    p = node_parser("fleet hub", "The run's router, plant and netem node in one process.")
    p.add_argument("--result", default=None, metavar="FILE.npz", help="the plant writes the recorded run here")
    p.set_defaults(mode="router")
    return p


def main(argv: list[str] | None = None) -> int:
    from netem.node import NetemNode
    from plant.node import PlantNode, plant_inputs

    args = build_parser().parse_args(argv)
    if args.mode != "router":
        print("fleet hub: --mode must be router (the hub is the run's router)", file=sys.stderr)
        return 2
    if not args.listen:
        print("fleet hub: --listen ENDPOINT is required (the agents connect to it)", file=sys.stderr)
        return 2
    stop = StopFlag()
    dump_stacks_on_signal()  # the launcher asks for the stacks of a node that does not stop
    try:
        run, opts, info = plant_inputs(args)
        spec = netem_from_args(run, args.netem)
        config = config_from_args(args)
    except (ScenarioError, ValueError) as exc:
        print(f"fleet hub: {exc}", file=sys.stderr)
        return 2
    try:
        cm = open_session(config)
        s = cm.__enter__()
    except Exception as exc:  # zenoh.ZError: port in use, bad endpoint
        print(f"fleet hub: cannot open session: {exc}", file=sys.stderr)
        return 1
    netem_stop = StopFlag(install=False)
    errors: list[BaseException] = []
    try:
        s.liveliness().declare_token(keys.liveliness(run=opts.run, role="router", ident=0))
        print(f"router listening on {' '.join(args.listen)}", flush=True)
        netem = NetemNode(s, run, opts, netem_stop, spec, poses_in_process=True)
        plant = PlantNode(s, run, opts, stop, info=info)
        plant.state_sink = netem.take_states  # the agents' poses, in process (NetemNode.take_states)

        def netem_body() -> None:
            try:
                netem.start()
                if netem.mode == "lockstep":
                    netem.run_lockstep()
                else:
                    netem.run_realtime()
            except BaseException as exc:  # reported by the main thread, which then stops
                errors.append(exc)
                stop.set()

        th = threading.Thread(target=netem_body, name="netem", daemon=True)
        th.start()
        rc = plant.run_loop()
        if rc == 0 and not errors:  # the plant wrote its result: route (and carry poses) until told to stop,
            stop.wait()             # as the router and the netem node do in a run of three processes
        netem_stop.set()
        th.join(timeout=5.0)
        if netem.tx_in.shed:  # the lines `fleet netem` prints at its exit
            print(f"fleet hub: netem behind real time: {netem.tx_in.shed} pose(s) shed unread", file=sys.stderr,
                  flush=True)
        if netem.repeats or netem.late_members:
            print(f"fleet hub: netem: {netem.repeats} bundle(s) sent again for repeated poses, {netem.late_members} "
                  "empty bundle(s) for poses of steps closed without their agent", file=sys.stderr, flush=True)
    finally:
        netem_stop.set()
        cm.__exit__(None, None, None)
    if errors:
        import traceback

        print("fleet hub: the netem node failed (the plant stopped with it):\n"
              + "".join(traceback.format_exception(errors[0])).rstrip(), file=sys.stderr)
        return 1
    return rc


if __name__ == "__main__":
    sys.exit(main())
