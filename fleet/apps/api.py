"""The public Python API, for notebooks and scripts: `fleet sim` as a function.

    from fleet import load_scenario, simulate

    sc = load_scenario("scenarios/paper.toml")
    r = simulate(scenario=sc, controller="blc", t_end=10.0, netem="delay 50ms loss 10%")
    r.metrics["rms_shape_error"], r.t, r.eta          # the metrics of `fleet sim --json`, the trace

`simulate` takes the run options of `fleet sim` (keyword-only, same names with ``_`` for ``-``,
same defaults, same checks: each value goes through the option's own argparse type and choices
from `fleet.run.runspec.add_run_options`) and goes through the same code path as `fleet sim`
(`fleet.run.runspec.run_spec_from_args`, `netem_from_args`, `run_engine`), so for the same options it
returns the same trace arrays and metrics as ``fleet sim --json --trace FILE.npz`` (wall-clock
fields `wall_s` and `rtf` aside). The output options of `fleet sim` (``--json``, ``--trace``,
``--out``, ``--record``) are not arguments: the result is returned (`fleet.run.metrics.write_trace`
writes a trace file, `fleet.apps.figures.run_figures(result.result, result.run, out=DIR)` the figures).
A bad option raises `fleet.run.scenario.ScenarioError` whose message starts with the option's name.
"""

from __future__ import annotations

import argparse
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from fleet.run.scenario import Scenario, ScenarioError, load_scenario

if TYPE_CHECKING:
    import numpy as np

    from fleet.run.engine import SimResult
    from fleet.run.scenario import RunSpec

__all__ = ["Scenario", "ScenarioError", "SimulationResult", "load_scenario", "simulate"]


@dataclass(frozen=True)
class SimulationResult:
    """One engine run: its trace at the control instants (K samples, N vessels) and its metrics.

    The arrays are those `fleet sim --trace FILE.npz` writes (t, eta, nu, tau)."""

    t: np.ndarray
    """(K,) time of each control sample, s"""
    eta: np.ndarray
    """(K, N, 6) true pose in the Earth frame: x, y, z (m), roll, pitch, yaw (rad)"""
    nu: np.ndarray
    """(K, N, 6) true body-frame velocity: u, v, w (m/s), p, q, r (rad/s)"""
    tau: np.ndarray
    """(K, N, 6) commanded input: forces (N) and moments (N m), body frame"""
    metrics: dict
    """the object `fleet sim --json` prints (keys `fleet.run.metrics.METRIC_KEYS`)"""
    result: SimResult
    """the engine's full result (`fleet.run.engine.SimResult`: e, z, v_hat, eta_d, theta, link statistics)"""
    run: RunSpec
    """the resolved run (`fleet.run.scenario.RunSpec`: scenario, controller, case, rates, seed, gains)"""


#: simulate's keyword -> its `fleet sim` option (the argparse dest is the keyword)
OPTIONS = {
    "controller": "--controller", "case": "--case", "reference": "--reference", "t_end": "--t-end",
    "control_rate": "--control-rate", "seed": "--seed", "netem": "--netem", "stale": "--stale",
    "input_delay": "--input-delay", "fault": "--fault",
}


def _parser() -> argparse.ArgumentParser:
    """A parser with `fleet sim`'s run options (`fleet.run.runspec.add_run_options`): their defaults,
    types and choices are `simulate`'s."""
    from fleet.run.runspec import add_run_options

    p = argparse.ArgumentParser(prog="fleet.simulate", add_help=False)
    add_run_options(p)
    return p


def _checked(parser: argparse.ArgumentParser, name: str, value: object) -> object:
    """``value`` for keyword ``name`` through its option's argparse type and choices, as the command
    line would take its text (a float's str round-trips); ScenarioError naming ``name`` if refused."""
    if value is None:
        return None
    action = next(a for a in parser._actions if a.dest == name)
    if action.type is not None:
        try:
            value = action.type(str(value))
        except argparse.ArgumentTypeError as exc:
            raise ScenarioError(f"{name}: {exc}") from None
    elif not isinstance(value, str):
        raise ScenarioError(f"{name}: expected a string, got {value!r}")
    if action.choices is not None and value not in action.choices:
        raise ScenarioError(f"{name}: must be one of {', '.join(map(str, action.choices))}, got {value!r}")
    return value


def simulate(
    *,
    scenario: str | os.PathLike[str] | Scenario,
    controller: Literal["blc", "lc", "lsmc"] = "blc",
    case: Literal["nominal", "disturbance", "noise"] = "nominal",
    reference: Literal["shared", "slots"] | None = None,
    t_end: float | None = None,
    control_rate: float | None = None,
    seed: int | None = None,
    netem: str | None = None,
    stale: Literal["hold", "predict", "drop"] | None = None,
    input_delay: int | None = None,
    fault: Sequence[str] | None = None,
) -> SimulationResult:
    """Run a scenario in the single-process engine, as `fleet sim` does; keyword arguments only.

    scenario: a scenario TOML file, or a `Scenario` from `load_scenario` (`fleet sim SCENARIO`).
    controller: the control law, "blc", "lc" or "lsmc" (``--controller``).
    case: "nominal", "disturbance" or "noise", a case of the scenario (``--case``).
    reference: "shared" (one reference for all) or "slots" (per-vessel offsets); None = the
        scenario's (``--reference``).
    t_end: simulated time, s, finite and > 0; None = the scenario's ``t_end`` (``--t-end``).
    control_rate: control rate, Hz, a divisor of the scenario's plant rate; None = the scenario's
        ``rates.control_hz`` (``--control-rate``).
    seed: random seed, an integer in 0..2**63-1 (noise, link randomness); None = the scenario's
        (``--seed``).
    netem: tc-netem-like link words for all links ("delay 50ms loss 10%") or per link
        ("2->3: loss 100%"), replacing the scenario's [netem] table; None or "" = the table
        (``--netem``). Times with their unit (10ms, 1.5s, 200us), loss and other probabilities
        in %, rates as in tc (1mbit); the words are listed in `netem.spec`.
    stale: what an agent does with a neighbour pose older than the [stale] timeout, "hold",
        "predict" or "drop", for every agent; None = the scenario's [stale] policy (``--stale``).
    input_delay: the control loop's own delay, in control samples (an integer >= 0): the tau
        computed at t_k acts on the plant from t_{k+d}; None = the scenario's ``rates.input_delay``
        (``--input-delay``).

    fault: entries added to the scenario's fault schedule, each "AT TARGET WORDS" as ``--fault``
        takes them: "5 agent3 restart down=1" (at 5 s, restart agent 3, back 1 s later),
        "2.5 2<->3 cut", "9 all clear"; None = the scenario's [[faults]] only (``--fault``).

    Returns a `SimulationResult` (t, eta, nu, tau, metrics, the engine's result, the run).
    Raises `fleet.run.scenario.ScenarioError` for a bad option, the message starting with its name
    (e.g. ``t_end: expected a finite number of seconds > 0, got '-1'``), or a bad scenario file.
    A scenario's node faults ([[faults]] node = "agent<i>") are agent outages, as in `fleet sim`
    and a lockstep `fleet run` (`fleet.run.outages`): zero thrust, no poses, a restart's fresh estimator.
    """
    from fleet.run.runspec import netem_from_args, run_engine, run_spec_from_args

    parser = _parser()
    args = parser.parse_args(["scenario"])  # every run option at its `fleet sim` default
    if isinstance(scenario, Scenario):
        args.scenario = scenario
    elif isinstance(scenario, (str, os.PathLike)):
        args.scenario = os.fspath(scenario)
    else:
        raise ScenarioError(f"scenario: expected a file path or a Scenario, got {scenario!r}")
    given = {"controller": controller, "case": case, "reference": reference, "t_end": t_end,
             "control_rate": control_rate, "seed": seed, "netem": netem, "stale": stale,
             "input_delay": input_delay}
    for name, value in given.items():
        setattr(args, name, _checked(parser, name, value))
    if fault is not None:
        if isinstance(fault, str) or not all(isinstance(f, str) for f in fault):
            raise ScenarioError(f"fault: expected a sequence of strings, got {fault!r}")
        args.fault = list(fault)
    try:
        run = run_spec_from_args(args)
    except ScenarioError as exc:
        raise _renamed(exc) from None
    try:
        spec = netem_from_args(run, args.netem)
    except ScenarioError:
        raise
    except ValueError as exc:  # netem.spec.SpecError: the link words
        raise ScenarioError(f"netem: {exc}") from None
    res, metrics = run_engine(run, spec, note=lambda text: warnings.warn(text, stacklevel=4))
    return SimulationResult(t=res.t, eta=res.eta, nu=res.nu, tau=res.tau, metrics=metrics, result=res, run=run)


def _renamed(exc: ScenarioError) -> ScenarioError:
    """A ScenarioError of the command line's option (``--t-end: ...``) named by keyword (``t_end: ...``)."""
    text = str(exc)
    for name, opt in OPTIONS.items():
        if text.startswith((opt + ":", opt + " ")):
            return ScenarioError(name + text[len(opt):])
    return exc
