"""The recorder runs behind the fleet (fleet.transport.nodeutil.BackgroundPriority, record_node.Recorder.late).

Linux schedules each session as one group (autogroup): the group's nice, /proc/<pid>/autogroup, is
what other sessions feel. The helper is run in a child in its own session, so this test process's
own group is never touched; what the kernel reports there is the independent check.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from fleet.transport.nodeutil import BackgroundPriority
from fleet.nodes.record_node import LATE_PENDING, LATE_S, Recorder

CHILD = r"""
import json, time
from fleet.transport.nodeutil import BackgroundPriority
def group():
    return int(open("/proc/self/autogroup").read().split("nice")[1])
out = {}
p = BackgroundPriority(nice=7)
out["start"] = [p.how, p.current, group()]
deadline = time.monotonic() + 5.0  # an unprivileged caller may be refused (EAGAIN) for 0.1 s: retried
while p.current != 0 and time.monotonic() < deadline:
    p.behind(late=True)
    time.sleep(0.02)
out["late"] = [p.current, group()]
while p.current != 7 and time.monotonic() < deadline:
    p.behind(late=False)
    time.sleep(0.02)
out["caught_up"] = [p.current, group(), p.changes]
print(json.dumps(out))
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/autogroup"), reason="this kernel has no autogroup")
def test_group_nice_follows_the_backlog():
    r = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=60,
                       start_new_session=True)  # its own session: its own group, not this test's
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["start"] == ["autogroup", 7, 7]
    assert out["late"] == [0, 0]
    assert out["caught_up"] == [7, 7, 3]


def test_nice_out_of_range_is_refused():
    with pytest.raises(ValueError, match="nice"):
        BackgroundPriority(nice=20)
    with pytest.raises(ValueError, match="nice"):
        BackgroundPriority(nice=-1)


def test_late_has_hysteresis():
    rec = Recorder.__new__(Recorder)  # only the backlog rule: no writer needed
    rec.late_spells = 0
    rec.lag = 0.0
    low = LATE_PENDING // 10
    assert not rec.late(LATE_PENDING, fair=False)  # at the bound: still keeping up
    assert rec.late(LATE_PENDING + 1, fair=False)  # past it: behind (one spell)
    assert rec.late(low + 1, fair=True)  # with its fair share: behind until below a tenth
    assert not rec.late(low, fair=True)
    assert not rec.late(low + 1, fair=False)  # in the background again: the upper bound rules
    assert rec.late(LATE_PENDING + 1, fair=True)  # already fair: not a new spell
    assert rec.late_spells == 1


def test_late_by_lag_has_hysteresis_and_is_reset():
    rec = Recorder.__new__(Recorder)
    rec.late_spells = 0
    rec.lag = LATE_S * 1.01  # a state written after its bound: a backlog somewhere on its way
    assert rec.late(0, fair=False)
    assert rec.lag == 0.0  # each call judges the lag seen since the one before
    rec.lag = LATE_S / 5
    assert rec.late(0, fair=True)  # fair until below a tenth
    rec.lag = LATE_S / 20
    assert not rec.late(0, fair=True)
    rec.lag = LATE_S / 2
    assert not rec.late(0, fair=False)  # in the background again: the upper bound rules
    assert rec.late_spells == 1


SHARED = r"""
import json
from fleet.transport.nodeutil import BackgroundPriority
before = open("/proc/self/autogroup").read()
p = BackgroundPriority(nice=19)
p.behind(late=False)
print(json.dumps([p.how, p.changes, before == open("/proc/self/autogroup").read()]))
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/autogroup"), reason="this kernel has no autogroup")
def test_a_shared_group_is_left_alone():
    """A recorder started from a shell shares the shell's group: renicing it would renice the shell."""
    r = subprocess.run([sys.executable, "-c", SHARED], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    how, changes, same = json.loads(r.stdout)
    assert how.startswith("none (not its own session") and changes == 0 and same
