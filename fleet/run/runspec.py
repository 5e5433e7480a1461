"""One run's options resolved: the scenario with the run options, its link model and its stale policy.

The "one run" level (see docs/architecture.md): used by the applications (`fleet sim`, `fleet run`,
`fleet sweep`) and by the nodes (plant, agent, netem), which must not import an application module.

- `add_run_options`: those options on an argparse parser (`fleet sim`, `fleet run`, every node);
- `run_spec_from_args`: load the scenario and apply the run options (`--controller`, `--case`,
  `--reference`, `--t-end`, `--control-rate`, `--seed`, `--stale`, `--fault`) -> `fleet.run.scenario.RunSpec`;
- `netem_from_args`: the fleet link model (`NetemSpec`) of a run, the scenario's [netem] table or the
  `--netem` text that replaces it;
- `engine_links` / `engine_stale`: what the single-process engine gets as ``links`` and ``stale``
  (`fleet sim` and the in-process sweep alike);
- `stale_from_run`: the scenario's [stale] table (after `--stale`) as a `StalePolicy`.
- `run_engine`: `fleet sim`'s run in the engine (links, stale policy, simulate, metrics), shared by
  `fleet sim` and the Python API (`fleet.apps.api.simulate`).
- `run_info_of` / `run_spec_from_info`: a run as its plant describes it on the wire (`fleet.transport.wire.RunInfo`:
  the scenario's text and the resolved options) and the RunSpec rebuilt from that description.

``args`` is anything with the attributes `add_run_options` gives (an argparse Namespace).
The heavy imports stay inside the functions: every node process imports this module at start.
"""

from __future__ import annotations

import argparse

from fleet.transport.options import nonneg_int, positive_seconds, rate_hz, seed_value


def add_run_options(p: argparse.ArgumentParser) -> None:
    """The options shared by `fleet sim`, `fleet run` and the nodes (same names, same meaning)."""
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--controller", default="blc", choices=("blc", "lc", "lsmc"))
    p.add_argument("--case", default="nominal", choices=("nominal", "disturbance", "noise"))
    p.add_argument("--reference", default=None, choices=("shared", "slots"), help="default: the scenario's")
    p.add_argument("--t-end", type=positive_seconds, default=None, help="simulated seconds (default: the scenario's)")
    p.add_argument("--control-rate", type=rate_hz, default=None,
                   help="control rate, Hz, a divisor of the scenario's plant rate (default: the scenario's)")
    p.add_argument("--seed", type=seed_value, default=None, help="0..2**63-1 (default: the scenario's)")
    p.add_argument("--input-delay", type=nonneg_int, default=None, metavar="SAMPLES",
                   help="control samples between a measurement and the tau it makes acting on the plant "
                        "(the control loop's own delay; default: the scenario's rates.input_delay, 0)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object on the last line")
    p.add_argument("--trace", default=None, metavar="FILE.npz", help="write t, eta, nu, tau at the control instants")
    p.add_argument("--netem", default=None, metavar="SPEC",
                   help='tc-netem-like words for all links ("delay 50ms loss 10%%") or per link ("2->3: loss 100%%"); '
                        "replaces the scenario's [netem] table")
    p.add_argument("--fault", action="append", default=None, metavar="'AT TARGET WORDS'",
                   help="add an entry to the scenario's fault schedule [[faults]] (repeatable): "
                        "'5 agent3 restart down=1', '6 agent2 stop', '8 agent2 cont', '2.5 2<->3 cut', '9 all clear'")
    p.add_argument("--stale", default=None, choices=("hold", "predict", "drop"),
                   help="what an agent does with a neighbour pose older than [stale] timeout (default: the "
                        "scenario's [stale] policy; per_agent entries still apply)")


def run_spec_from_args(args):
    """Load the scenario (or take ``args.scenario`` as it is when it is a `Scenario` already) and resolve
    the run options (raises ScenarioError with the field named)."""
    from fleet.run.scenario import Scenario, ScenarioError, configure, load_scenario

    for name in ("t_end", "control_rate", "seed", "input_delay"):  # Python 3.11's argparse gives [] for `--seed=--`
        if isinstance(getattr(args, name, None), list):
            raise ScenarioError(f"--{name.replace('_', '-')}: expected a value, got '--'")
    # args.scenario: a file (the command line) or a loaded `Scenario` (fleet.apps.api.simulate)
    sc = args.scenario if isinstance(args.scenario, Scenario) else load_scenario(args.scenario)
    if getattr(args, "fault", None):  # --fault entries join the scenario's [[faults]]
        from fleet.run.scenario import with_faults

        sc = with_faults(sc, texts=args.fault)
    if getattr(args, "stale", None) is not None:  # --stale overrides [stale] policy for every node alike
        import dataclasses

        import msgspec

        sc = dataclasses.replace(sc, file=msgspec.structs.replace(
            sc.file, stale=msgspec.structs.replace(sc.file.stale, policy=args.stale)))
    return configure(
        sc, controller=args.controller, case=args.case, reference=args.reference, t_end=args.t_end,
        control_hz=args.control_rate, seed=args.seed, input_delay=getattr(args, "input_delay", None),
    )


def netem_from_args(run, text: str | None):
    """The fleet link model for a run: the scenario's [netem] table, overridden by --netem text."""
    f = run.scenario.file.netem
    if not (f.default or f.links or text):
        return None
    from netem.spec import NetemSpec, parse_netem_spec

    if text:  # --netem replaces the scenario's [netem] table
        spec = parse_netem_spec(text)
    else:
        spec = NetemSpec.from_toml_dict({"default": f.default, "links": dict(f.links)})
    spec.check_vessels(n_vessels=run.n)
    return spec


def engine_links(run, spec):
    """The engine's link model for a run (`fleet sim` and the in-process sweep alike): None (ideal
    links), a `LinkBus` of ``spec``, or, when the scenario has link entries in ``[[faults]]``, a
    `ScheduledLinks` around one (an ideal bus when there is no spec) applying them at their times."""
    from fleet.run.scenario import link_schedule

    schedule = link_schedule(run.scenario)
    if spec is None and not schedule:
        return None
    from fleet.run.linkbus import LinkBus, ScheduledLinks
    from netem.spec import parse_netem_spec

    bus = LinkBus(spec=spec if spec is not None else parse_netem_spec(""), n=run.n,
                  adjacency=run.scenario.adjacency, seed=run.seed)
    if not schedule:
        return bus
    return ScheduledLinks(bus, schedule)


def stale_from_run(run):
    """The run's [stale] table (policy, timeout, per_agent entries) as an `agents.neighbours.StalePolicy`."""
    from agents.neighbours import StalePolicy

    st = run.scenario.file.stale
    return StalePolicy.from_table(policy=st.policy, timeout=st.timeout, per_agent=dict(st.per_agent))


def engine_stale(run, links, *, policy: str | None = None):
    """The engine's stale policy for a run with ``links`` (from `engine_links`): None (the latest pose,
    as ideal links give) when the links are ideal and the [stale] table is plain `hold`, else the
    table's policy (`stale_from_run`).

    policy: a sweep's `stale` axis value; when given it is every agent's policy, with the table's
    timeout (the table's per_agent entries do not apply)."""
    st = run.scenario.file.stale
    if policy:
        from agents.neighbours import StalePolicy

        return StalePolicy.from_table(policy=policy, timeout=st.timeout)
    if links is not None or st.policy != "hold" or st.per_agent:  # (st: after --stale)
        return stale_from_run(run)
    return None


def run_engine(run, spec, *, note=None):
    """`fleet sim`'s run in the single-process engine, shared by `fleet sim` and `fleet.apps.api.simulate`
    (so the two cannot drift): the link model (`engine_links`), the stale policy (`engine_stale`),
    `fleet.run.engine.simulate` and the metrics of `fleet sim --json` (`fleet.run.metrics.metrics_of`).

    spec: the run's `NetemSpec` or None (`netem_from_args`). The scenario's node faults are agent
    outages, as a lockstep `fleet run` applies them (`fleet.run.outages`). note(text) is kept for
    callers that print what the run does not apply (today nothing). Returns ``(SimResult, metrics)``."""
    from fleet.run.engine import simulate
    from fleet.run.metrics import metrics_of

    links = engine_links(run, spec)
    stale = engine_stale(run, links)
    res = simulate(run, links=links, stale=stale)
    return res, metrics_of(res, run)


def run_info_of(*, run, text: str, source: str, opts):
    """The run's description for the wire (`fleet.transport.wire.RunInfo`, the plant's ``keys.run_info`` answer):
    the scenario's text and the resolved options of ``run`` (a RunSpec) with the node options ``opts``
    (a `fleet.run.nodeoptions.NodeOptions`: netem, stale, faults, time_mode, pace, forever)."""
    from fleet.transport import wire

    return wire.RunInfo(
        scenario_text=text, scenario_source=str(source), controller=run.controller, case=run.case,
        reference=run.reference, t_end=float(run.t_end), control_hz=float(run.control_hz), seed=int(run.seed),
        input_delay=int(run.input_delay), netem=opts.netem or None, stale=opts.stale, faults=tuple(opts.faults),
        mode=opts.time_mode, pace=float(opts.pace), forever=bool(opts.forever),
    )


def run_spec_from_info(info):
    """The RunSpec a `fleet.transport.wire.RunInfo` describes: its scenario text parsed and its options applied
    as `run_spec_from_args` applies a node's (ScenarioError, the field named, if it is unusable)."""
    from fleet.run.scenario import parse_scenario

    sc = parse_scenario(info.scenario_text, source=info.scenario_source or "<the fleet's scenario>")
    return run_spec_from_args(argparse.Namespace(
        scenario=sc, controller=info.controller, case=info.case, reference=info.reference, t_end=info.t_end,
        control_rate=info.control_hz, seed=info.seed, input_delay=info.input_delay, stale=info.stale,
        fault=list(info.faults) or None))
