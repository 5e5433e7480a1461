"""A scenario's node faults as agent outages on the control-sample grid: the one model of a lost,
frozen or restarted agent that the lockstep plant applies and the engine simulates (issue 10).

An outage of agent i over samples k_from <= k < k_to: the plant sends it no state and applies zero
thrust to its vessel; it publishes no pose, so its neighbours' stale policies see it go quiet; nothing
is delivered to it (what its links carry waits in the link model and is delivered at its first sample
back). At k_to it is back:
- ``restart`` (``reset``): a new process, so a fresh estimator and controller (the scenario's initial
  controller state) and an empty neighbour table; k_to = the first sample at or after ``at + down``;
- ``stop`` then ``cont`` (SIGSTOP/SIGCONT): the same process, with the state it had at k_from - 1;
- ``kill`` (and a ``stop`` with no ``cont`` after it): k_to = None, out for the rest of the run.

A fault at time t acts at the first sample k with k h >= t (the rule of the link faults,
`fleet.run.linkbus.ScheduledLinks`). A fault naming an agent that is out already is ignored (a ``cont``
is what ends a ``stop``; nothing ends a ``kill``). Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

#: two times closer than this (s) are the same instant (as ScheduledLinks compares them)
TIME_EPS = 1e-9


@dataclass(frozen=True)
class Outage:
    """Agent ``agent`` (0-based) is out over samples ``k_from <= k < k_to`` (k_to None: to the end)."""

    agent: int
    k_from: int
    k_to: int | None
    reset: bool
    """back as a new process (fresh estimator and neighbour table): a ``restart``"""
    at: float
    """the fault's scheduled time, s"""

    def covers(self, k: int) -> bool:
        """Is the agent out at sample k?"""
        return self.k_from <= k and (self.k_to is None or k < self.k_to)


def step_at(*, t: float, h: float) -> int:
    """The first control sample k (t_k = k h, h in s) with t_k >= t (t in s, within TIME_EPS)."""
    k = max(0, int(math.ceil(t / h)))
    while k > 0 and t <= (k - 1) * h + TIME_EPS:
        k -= 1
    while t > k * h + TIME_EPS:
        k += 1
    return k


def outages_of(*, faults, n: int, h: float) -> list[Outage]:
    """The outages of a node-fault schedule (`fleet.run.scenario.node_faults`: objects with ``at`` s,
    ``node`` "agent<i>", ``action`` and ``down`` s) for a fleet of n agents at control period h (s),
    ordered by k_from then agent."""
    # per agent, an outage not yet ended: ("stop" | "kill", k_from, at) or ("restart", k_back, at)
    state: dict[int, tuple[str, int, float]] = {}
    out: list[Outage] = []
    for ft in sorted(faults, key=lambda f: f.at):
        m = re.fullmatch(r"agent([0-9]+)", ft.node)
        if m is None or not 1 <= int(m.group(1)) <= n:
            continue
        i = int(m.group(1)) - 1
        k = step_at(t=ft.at, h=h)
        if i in state and state[i][0] == "restart" and state[i][1] <= k:
            del state[i]  # back from its restart
        if ft.action == "cont":
            if i in state and state[i][0] == "stop":
                _, k0, at = state.pop(i)
                out.append(Outage(agent=i, k_from=k0, k_to=max(k, k0 + 1), reset=False, at=at))
            continue
        if i in state:  # out already: nothing more happens to it until it is back
            continue
        if ft.action == "restart":
            k_back = max(step_at(t=ft.at + float(ft.down), h=h), k + 1)
            out.append(Outage(agent=i, k_from=k, k_to=k_back, reset=True, at=ft.at))
            state[i] = ("restart", k_back, ft.at)
        elif ft.action in ("kill", "stop"):
            state[i] = (ft.action, k, ft.at)
    for i, (action, k0, at) in state.items():
        if action in ("kill", "stop"):
            out.append(Outage(agent=i, k_from=k0, k_to=None, reset=False, at=at))
    return sorted(out, key=lambda o: (o.k_from, o.agent))


def out_at(outages: list[Outage], *, k: int) -> set[int]:
    """The agents (0-based) out at sample k."""
    return {o.agent for o in outages if o.covers(k)}
