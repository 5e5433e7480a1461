"""Nodes take typed options (fleet.run.nodeoptions.NodeOptions), read once off their command line."""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path

import pytest

from fleet.run.nodeoptions import NodeOptions, node_parser

PAPER = str(Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml")


def test_from_args_reads_every_option_of_the_command_line():
    p = node_parser("fleet agent", "test")
    p.add_argument("--id", type=int, required=True)
    args = p.parse_args([PAPER, "--id", "3", "--run", "r7", "--time-mode", "realtime", "--forever", "--pace", "2",
                         "--telemetry-hz", "5", "--start-timeout", "9", "--netem", "delay 5ms", "--stale", "drop",
                         "--fault", "1 2->3 cut", "--fault", "2 2->3 restore"])
    assert NodeOptions.from_args(args) == NodeOptions(
        run="r7", time_mode="realtime", forever=True, pace=2.0, telemetry_hz=5.0, start_timeout=9.0,
        netem="delay 5ms", stale="drop", faults=("1 2->3 cut", "2 2->3 restore"), ident=3, result=None)


def test_defaults_are_the_command_lines():
    """One source of defaults: a bare command line gives NodeOptions() (but the node's own id)."""
    args = node_parser("fleet netem", "test").parse_args([PAPER])
    assert NodeOptions.from_args(args) == NodeOptions()


@pytest.mark.parametrize("field,value", [("time_mode", "fast"), ("start_timeout", 0.0), ("telemetry_hz", -1.0)])
def test_bad_values_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        NodeOptions(**{field: value})
    with pytest.raises(dataclasses.FrozenInstanceError):
        NodeOptions().run = "x"


def test_nodes_take_options_not_a_namespace():
    from agents.node import AgentNode
    from netem.node import NetemNode
    from plant.node import PlantNode

    for cls in (PlantNode, AgentNode, NetemNode):
        params = inspect.signature(cls.__init__).parameters
        assert "opts" in params and "args" not in params, cls.__name__
        assert params["opts"].annotation in ("NodeOptions", NodeOptions), cls.__name__
