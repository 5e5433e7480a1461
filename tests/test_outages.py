"""Node faults as agent outages on the sample grid (`fleet.run.outages`), and the engine's model of them
(issue 10: a lost, frozen or restarted agent, the same in the engine and a lockstep `fleet run`;
the process-level equality is `test_emulator_faults.py::test_scheduled_restart_lockstep_equals_engine`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from fleet.run.engine import simulate
from fleet.run.outages import Outage, out_at, outages_of, step_at
from fleet.run.scenario import Fault, ScenarioError, configure, fault_from_text, parse_scenario, with_faults


def _f(at, node, action, down=1.0):
    return SimpleNamespace(at=at, node=node, action=action, down=down)


@pytest.mark.parametrize(("t", "h", "k"), [(0.0, 0.01, 0), (0.05, 0.01, 5), (0.051, 0.01, 6), (0.3, 0.1, 3),
                                         (0.7, 0.1, 7), (1e-12, 0.01, 0), (0.0100001, 0.01, 2)])
def test_step_at_is_the_first_sample_at_or_after_t(t, h, k):
    assert step_at(t=t, h=h) == k
    # the rule of ScheduledLinks: applied before the first pose at a sample time >= t (within 1e-9)
    assert t <= k * h + 1e-9 and (k == 0 or t > (k - 1) * h + 1e-9)


def test_outages_of_a_schedule():
    h = 0.01
    got = outages_of(faults=[
        _f(1.0, "agent3", "restart", down=0.5),
        _f(2.0, "agent2", "stop"), _f(3.0, "agent2", "cont"),
        _f(4.0, "agent1", "kill"),
        _f(1.2, "agent3", "kill"),      # while agent 3 restarts: ignored
        _f(5.0, "agent3", "restart", down=0.0),  # after it is back: a second restart, one sample long
        _f(6.0, "agent4", "stop"),      # never resumed: out to the end
        _f(6.5, "agent4", "kill"),      # out already: ignored
        _f(7.0, "agent1", "cont"),      # a cont ends a stop only
    ], n=4, h=h)
    assert got == [
        Outage(agent=2, k_from=100, k_to=150, reset=True, at=1.0),
        Outage(agent=1, k_from=200, k_to=300, reset=False, at=2.0),
        Outage(agent=0, k_from=400, k_to=None, reset=False, at=4.0),
        Outage(agent=2, k_from=500, k_to=501, reset=True, at=5.0),
        Outage(agent=3, k_from=600, k_to=None, reset=False, at=6.0),
    ]
    assert out_at(got, k=99) == set() and out_at(got, k=100) == {2} and out_at(got, k=150) == set()
    assert out_at(got, k=450) == {0} and out_at(got, k=10**6) == {0, 3}


@pytest.mark.parametrize(("entry", "field"), [
    ('at = 1.0\nnode = "agent2"\naction = "restart"\ndown = -1.0', "faults[0].down"),
    ('at = 1.0\nnode = "agent2"\naction = "restart"\ndown = inf', "faults[0].down"),
    ('at = 1.0\nnode = "agent2"\naction = "kill"\ndown = 2.0', "faults[0].down"),
])
def test_bad_downtime_names_the_field(paper_text, entry, field):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(paper_text + f"\n[[faults]]\n{entry}\n", source="s.toml")
    assert f"s.toml: {field}" in str(exc.value), str(exc.value)


def _run(text: str, *, t_end: float):
    return configure(parse_scenario(text, source="t.toml"), control_hz=100.0, t_end=t_end)


def test_engine_outage_zero_thrust_then_rejoin(paper_text):
    """Restart of agent 3 at 0.5 s, down 0.3 s (100 Hz): the run is the plain one up to sample 49
    (bit for bit), vessel 3 has exactly zero thrust and no observer state (NaN) over samples 50-79,
    and is controlled again from sample 80; the other vessels are controlled throughout."""
    plain = simulate(_run(paper_text, t_end=1.5))
    r = simulate(_run(paper_text + '\n[[faults]]\nat = 0.5\nnode = "agent3"\naction = "restart"\ndown = 0.3\n',
                      t_end=1.5))
    assert np.array_equal(r.tau[:50], plain.tau[:50]) and np.array_equal(r.eta[:51], plain.eta[:51])
    assert np.all(r.tau[50:80, 2] == 0.0) and np.all(np.isnan(r.v_hat[50:80, 2]))
    assert np.all(np.abs(r.tau[80:, 2]).sum(axis=1) > 0) and np.all(np.isfinite(r.v_hat[80:, 2]))
    others = np.abs(r.tau[:, [0, 1, 3]]).sum(axis=2)
    assert np.all(others > 0)
    assert not np.array_equal(r.tau[50:, [0, 1, 3]], plain.tau[50:, [0, 1, 3]]), "the neighbours see it go quiet"


def test_engine_restart_at_zero_is_a_late_start(paper_text):
    """A restart at t = 0 (down d) and a stop at 0 resumed at d are the same run: before it ever ran,
    the frozen state is the initial one and the neighbour table is empty, as a fresh process's."""
    sched = '\n[[faults]]\nat = 0.0\nnode = "agent2"\naction = "{}"\n'
    a = simulate(_run(paper_text + sched.format("restart") + "down = 0.2\n", t_end=0.6))
    b = simulate(_run(paper_text + sched.format("stop") + '[[faults]]\nat = 0.2\nnode = "agent2"\naction = "cont"\n',
                      t_end=0.6))
    assert np.array_equal(a.tau, b.tau) and np.array_equal(a.eta, b.eta)
    assert np.all(a.tau[:20, 1] == 0.0) and np.all(np.abs(a.tau[20:, 1]).sum(axis=1) > 0)


def test_engine_with_outages_takes_the_stepwise_path_and_equals_it(paper_text):
    """compiled=True with node faults is the per-sample path (the one the lockstep nodes mirror)."""
    run = _run(paper_text + '\n[[faults]]\nat = 0.3\nnode = "agent1"\naction = "stop"\n'
               '[[faults]]\nat = 0.6\nnode = "agent1"\naction = "cont"\n', t_end=1.0)
    a, b = simulate(run), simulate(run, compiled=False)
    assert np.array_equal(a.tau, b.tau) and np.array_equal(a.eta, b.eta)



@pytest.mark.parametrize(("text", "fault"), [
    ("5 agent3 restart down=1", Fault(at=5.0, node="agent3", action="restart", down=1.0)),
    ("5s agent3 restart down=0.5s", Fault(at=5.0, node="agent3", action="restart", down=0.5)),
    ("6 agent2 stop", Fault(at=6.0, node="agent2", action="stop")),
    ("2.5 2<->3 cut", Fault(at=2.5, link="2<->3", netem="cut")),
    ("9 all clear", Fault(at=9.0, link="all", netem="clear")),
    ("1 2->3 loss 30% delay 20ms", Fault(at=1.0, link="2->3", netem="loss 30% delay 20ms")),
])
def test_fault_from_text(text, fault):
    assert fault_from_text(text) == fault


@pytest.mark.parametrize(("text", "named"), [
    ("5 agent3", "expected"), ("x agent3 kill", "at: a time"), ("5 agent3 restart down=y", "down: a downtime"),
    ("5 agent3 kill now", "after agent3"), ("5 agent9 kill", "node:"), ("5 agent3 explode", "action:"),
    ("-1 agent3 kill", "at:"), ("5 agent3 kill down=2", "down:"), ("5 2->9 cut", "2->9"),
    ("5 2->3 lose 5%", "unknown word 'lose'"),
])
def test_bad_fault_text_is_named(paper_text, text, named):
    sc = parse_scenario(paper_text, source="p.toml")
    with pytest.raises(ScenarioError) as exc:
        with_faults(sc, texts=[text])
    msg = str(exc.value)
    assert msg.startswith(f"--fault {text!r}") and named in msg, msg


def test_command_line_faults_are_the_scenario_schedule(paper_text):
    """--fault entries and the same [[faults]] in the file make the same run, bit for bit."""
    entry = '\n[[faults]]\nat = 0.5\nnode = "agent3"\naction = "restart"\ndown = 0.3\n'
    a = simulate(_run(paper_text + entry, t_end=1.2))
    sc = with_faults(parse_scenario(paper_text, source="p.toml"), texts=["0.5 agent3 restart down=0.3"])
    b = simulate(configure(sc, control_hz=100.0, t_end=1.2))
    assert np.array_equal(a.tau, b.tau) and np.array_equal(a.eta, b.eta)
