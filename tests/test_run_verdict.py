"""The summary verdict of `fleet run`: a realtime run that did not keep real time says so.

Issue 10, finding 3: at the scenario's 1 kHz a realtime run simulated 5 s in 36 s with 68 % of its
deadlines missed, and said "ok". The verdict is a pure function of the report's figures.
"""

from __future__ import annotations

import pytest

from fleet.apps.launcher import REALTIME_MAX_MISSED, REALTIME_MIN_FACTOR, realtime_kept, run_status


@pytest.mark.parametrize(("sim_s", "wall_s", "late", "kept"), [
    (10.0, 10.05, 0.0, True),                        # a kept run
    (10.0, 10.0 / REALTIME_MIN_FACTOR, 0.0, True),   # just at the bound
    (10.0, 10.0 / REALTIME_MIN_FACTOR * 1.01, 0.0, False),
    (5.0, 36.0, 0.68, False),                        # the finding
    (10.0, 10.0, REALTIME_MAX_MISSED, True),
    (10.0, 10.0, REALTIME_MAX_MISSED + 0.01, False),  # on time on average, but late steps
    (10.0, 0.0, 0.0, True),                          # no wall time measured: not a slip
])
def test_realtime_kept(sim_s, wall_s, late, kept):
    assert realtime_kept(sim_s=sim_s, wall_s=wall_s, late_ratio=late) is kept


def test_status_words():
    base = {"diverged": False, "sim_s": 5.0, "wall_s": 36.0, "late_ratio": 0.68}
    assert run_status({**base, "realtime_kept": False}, interrupted=False).startswith("SLIPPED")
    assert "5.0 s simulated in 36.0 s" in run_status({**base, "realtime_kept": False}, interrupted=False)
    assert run_status({**base, "realtime_kept": True}, interrupted=False) == "ok"
    assert run_status(base, interrupted=False) == "ok"  # lockstep: no realtime figures
    assert run_status({**base, "diverged": True, "realtime_kept": False}, interrupted=False) == "DIVERGED"
    assert run_status({**base, "realtime_kept": False}, interrupted=True).startswith("interrupted")



def test_lost_agents_are_named_and_a_run_with_none_left_is_no_control():
    """Seen: a run whose plant lost every agent at t = 0 (its session's tokens dropped) ran to its end
    with zero thrust everywhere, rms |e| 45.8, and said "ok"."""
    base = {"diverged": False, "sim_s": 10.0, "wall_s": 3.0}
    assert run_status({**base, "dead_agents": []}, interrupted=False, agents=4) == "ok"
    assert run_status({**base, "dead_agents": [3]}, interrupted=False, agents=4) == \
        "ok, agent 3 lost (zero thrust from then on)"
    assert run_status({**base, "dead_agents": [4, 2]}, interrupted=False, agents=4).startswith("ok, agents 2, 4 lost")
    every = run_status({**base, "dead_agents": [1, 2, 3, 4]}, interrupted=False, agents=4)
    assert every.startswith("NO CONTROL (every agent lost: 1, 2, 3, 4")
    assert run_status({**base, "dead_agents": [1, 2, 3, 4], "diverged": True}, interrupted=False,
                      agents=4) == "DIVERGED"
    assert run_status({**base, "dead_agents": [1]}, interrupted=True, agents=1).startswith("interrupted")
