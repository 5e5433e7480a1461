"""The soak (issue 10): 16 realtime agents at 100 Hz for 120 s, 20 % loss on every link, one agent
restarted by the fault schedule at 20 s. No crash, the restarted agent back, no message dropped as
malformed by any node, and no process's memory growing steadily (`benchmarks/soak.py`: `check`; a
leak grows RSS in each of three windows over the last half of the run; a divergence of a starved
realtime fleet is reported, not failed).

A machine of this kind runs 16 realtime agents behind real time (issue 14), so the run is allowed to
slip (--allow-slip): the soak asks whether anything crashes, leaks or loses messages, not whether
the deadlines are kept. It takes about 5 minutes, so it is marked ``soak`` and left out of
``./scripts/test``'s default selection (the 15-minute suite); CI runs it after the suite
(``./scripts/test -m soak``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from soak import check, run_soak  # noqa: E402

pytestmark = [pytest.mark.soak, pytest.mark.slow, pytest.mark.timeout(1800)]


def test_soak_16_agents_120s_loss_and_a_restart(tmp_path):
    """Recorded too (issue 8: a 16-agent realtime run at 100 Hz for 60 s recorded, here 120 s): the recording has
    every vessel's state of every step (counted received vs published; the restarted vessel's while
    out aside), and the recorder's memory is bounded like every other process's."""
    fig = run_soak(agents=16, t_end=120.0, rate=100.0, loss=20.0, restart_at=20.0, record=True, tmp=tmp_path)
    rep = fig["report"]
    growth = sorted(((w[-1] - w[0], role) for role, w in fig["windows"].values()), reverse=True)[:3]
    print(f"\nsoak: exit {fig['rc']}, departures {rep.get('departures')}, realtime factor "
          f"{rep.get('realtime_factor')}, dropped {rep.get('dropped_messages')}, largest RSS growth over the "
          f"last half {[(r, round(g, 1)) for g, r in growth]} MiB")
    assert len(fig["windows"]) >= 16 + 3 + 1, f"RSS series of {len(fig['windows'])} processes only"
    assert any(role == "record" for role, _ in fig["windows"].values()), "the recorder's RSS was not sampled"
    bad = check(fig)
    assert not bad, bad
