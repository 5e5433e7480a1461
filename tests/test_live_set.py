"""fleet.transport.nodeutil.LiveSet: the run's live nodes from liveliness samples.

The plant and the netem node ask `agents()` at every step; it is kept between changes, so each
test here changes the tokens and checks that the answer follows at once."""

from __future__ import annotations

from types import SimpleNamespace

import zenoh

from fleet.transport import keys
from fleet.transport.nodeutil import LiveSet


class _FakeSession:
    """Just enough of a zenoh session: LiveSet declares one liveliness subscriber."""

    def __init__(self) -> None:
        self.callback = None

    def liveliness(self):
        return self

    def declare_subscriber(self, key_expr, handler, history=False):
        self.callback = handler
        return object()


def _sample(run: str, role: str, ident: int, kind):
    return SimpleNamespace(key_expr=keys.liveliness(run=run, role=role, ident=ident), kind=kind)


def test_agents_follow_every_token_change():
    s = _FakeSession()
    live = LiveSet(s, run="r1")
    put, delete = zenoh.SampleKind.PUT, zenoh.SampleKind.DELETE
    assert live.agents() == frozenset()
    s.callback(_sample("r1", "agent", 1, put))
    s.callback(_sample("r1", "agent", 2, put))
    s.callback(_sample("r1", "plant", 0, put))
    first = live.agents()
    assert first == {1, 2}
    assert live.agents() is first  # nothing changed: the same answer, not rebuilt
    s.callback(_sample("r1", "agent", 1, delete))
    assert live.agents() == {2} and live.has("plant", 0)
    assert [d[:2] for d in live.departed] == [("agent", "1")]
    s.callback(_sample("r1", "agent", 1, put))  # back (a restarted agent)
    assert live.agents() == {1, 2}
    s.callback(_sample("r1", "agent", 3, delete))  # never seen: no departure, no change
    assert live.agents() == {1, 2} and len(live.departed) == 1
