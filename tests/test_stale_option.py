"""`--stale POLICY` on `fleet sim` and `fleet run`: every node applies it, lockstep == engine.

Issue 10: the stale policy could only be set in the scenario's [stale] table, so the sweep's
`stale` axis was in-process only and `fleet run` could not be told.
"""

from __future__ import annotations

import pytest

from helpers_proc import PAPER, fleet_sim, run_to_end, trace_diff

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

COMMON = ["--t-end", "2", "--control-rate", "100", "--seed", "3", "--netem", "delay 30ms loss 95%"]


def test_stale_option_reaches_every_node_and_lockstep_equals_the_engine(tmp_path):
    for pol in ("drop", "hold"):
        fleet_sim([PAPER, *COMMON, "--stale", pol, "--trace", tmp_path / f"sim-{pol}.npz"], timeout=300)
    rc, fr = run_to_end([str(PAPER), *COMMON, "--stale", "drop", "--trace", str(tmp_path / "run.npz")],
                        tmp_path, tag="stale")
    assert rc == 0, fr.diagnostics()
    same = trace_diff(tmp_path / "run.npz", tmp_path / "sim-drop.npz")
    assert max(same.values()) == 0.0, same
    # the option changes what happens (95 % loss: runs of losses past the 0.5 s timeout, where hold and drop differ)
    other = trace_diff(tmp_path / "sim-hold.npz", tmp_path / "sim-drop.npz")
    assert other["tau"] > 0.0, other


def test_bad_stale_value_is_refused(capsys):
    from fleet.apps.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["sim", str(PAPER), "--stale", "maybe"])
    assert exc.value.code == 2
    assert "--stale" in capsys.readouterr().err
