"""The fault schedule `[[faults]]` (issue 10): link changes at given simulated times, the same in the
engine and the lockstep emulator (max abs difference 0.0), and node actions applied by `fleet run`.
"""

from __future__ import annotations


import pytest

from fleet.run.scenario import ScenarioError, link_schedule, node_faults, parse_scenario
from helpers_proc import PAPER, fleet_sim, run_to_end, trace_diff

LINK_FAULTS = """
[[faults]]
at = 0.5
link = "2<->3"
netem = "cut"
[[faults]]
at = 1.2
link = "all"
netem = "clear"
"""


def _with(text: str) -> str:
    return PAPER.read_text() + text


def test_schedule_is_parsed_in_time_order():
    sc = parse_scenario(_with(LINK_FAULTS + '[[faults]]\nat = 0.1\nnode = "agent3"\naction = "stop"\n'), source="t")
    assert link_schedule(sc) == [(0.5, "2<->3: cut"), (1.2, "*: clear")]
    assert [(f.at, f.node, f.action) for f in node_faults(sc)] == [(0.1, "agent3", "stop")]


@pytest.mark.parametrize(("entry", "field"), [
    ('at = -1.0\nlink = "2->3"\nnetem = "cut"', "faults[0].at"),
    ('at = nan\nlink = "2->3"\nnetem = "cut"', "faults[0].at"),
    ('at = 1.0\nlink = "2->3"\nnetem = "lose 5%"', "faults[0]"),
    ('at = 1.0\nlink = "2->9"\nnetem = "cut"', "faults[0]"),
    ('at = 1.0\nlink = "2->3"', "faults[0].netem"),
    ('at = 1.0\nnode = "agent9"\naction = "kill"', "faults[0].node"),
    ('at = 1.0\nnode = "plant"\naction = "kill"', "faults[0].node"),
    ('at = 1.0\nnode = "agent2"\naction = "explode"', "faults[0].action"),
    ('at = 1.0\nnode = "agent2"\naction = "kill"\nlink = "2->3"\nnetem = "cut"', "faults[0]"),
    ('at = 1.0', "faults[0]"),
])
def test_bad_fault_names_the_field(entry, field):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(_with(f"\n[[faults]]\n{entry}\n"), source="s.toml")
    assert f"s.toml: {field}" in str(exc.value), str(exc.value)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_link_faults_lockstep_equals_engine(tmp_path):
    scen = tmp_path / "faults.toml"
    scen.write_text(_with(LINK_FAULTS))
    common = ["--t-end", "2", "--control-rate", "100", "--seed", "5", "--netem", "delay 20ms loss 5%"]
    fleet_sim([scen, *common, "--trace", tmp_path / "sim.npz"], timeout=300)
    fleet_sim([PAPER, *common, "--trace", tmp_path / "plain.npz"], timeout=300)
    rc, fr = run_to_end([str(scen), *common, "--trace", str(tmp_path / "run.npz")], tmp_path, tag="faults")
    assert rc == 0, fr.diagnostics()
    same = trace_diff(tmp_path / "run.npz", tmp_path / "sim.npz")
    assert max(same.values()) == 0.0, same
    assert trace_diff(tmp_path / "sim.npz", tmp_path / "plain.npz")["tau"] > 0.0, "the faults change the run"


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_node_faults_stop_and_resume_an_agent_realtime(tmp_path):
    """A scheduled SIGSTOP of agent 2 at 1 s and SIGCONT at 3 s: lost after its lease, rejoined after
    the resume, both listed in the report (the same path as the hand-made freeze test)."""
    scen = tmp_path / "freeze.toml"
    scen.write_text(_with('\n[[faults]]\nat = 1.0\nnode = "agent2"\naction = "stop"\n'
                          '[[faults]]\nat = 3.0\nnode = "agent2"\naction = "cont"\n'))
    rc, fr = run_to_end([str(scen), "--mode", "realtime", "--control-rate", "100", "--t-end", "12", "--json",
                         "--allow-slip"], tmp_path, tag="nodefaults")
    assert rc == 0, fr.diagnostics()
    rep = fr.json()
    assert [(f["node"], f["action"]) for f in rep["faults"]] == [("agent2", "stop"), ("agent2", "cont")], rep["faults"]
    assert all(f["applied_t"] >= f["at"] for f in rep["faults"])
    dep = [d for d in rep["departures"] if d["agent"] == 2]
    assert len(dep) == 1 and dep[0]["rejoined_t"] is not None and dep[0]["rejoined_t"] >= 3.0, rep["departures"]
    print(f"\nscheduled freeze of agent 2: {rep['faults']}; departures {rep['departures']}")



@pytest.mark.slow
@pytest.mark.timeout(900)
def test_node_faults_stop_and_resume_an_agent_lockstep(tmp_path):
    """The same schedule in lockstep is an outage the plant owns (`fleet.run.outages`): agent 2 gets no
    state from sample 100 (1 s) and is taken back at sample 200 (2 s), whenever the launcher's
    SIGSTOP and SIGCONT land; the netem node follows the plant's announcements (wire.Membership).
    The run equals the engine given the same schedule bit for bit, and vessel 2 is controlled at
    every step after its return (the frozen process resumes with the state it had at sample 99)."""
    scen = tmp_path / "freeze.toml"
    scen.write_text(_with('\n[[faults]]\nat = 1.0\nnode = "agent2"\naction = "stop"\n'
                          '[[faults]]\nat = 2.0\nnode = "agent2"\naction = "cont"\n'))
    common = ["--control-rate", "100", "--t-end", "6"]
    fleet_sim([scen, *common, "--trace", tmp_path / "sim.npz"], timeout=300)
    rc, fr = run_to_end([str(scen), *common, "--pace", "1", "--json", "--trace", str(tmp_path / "ls.npz")], tmp_path,
                        tag="ls-freeze")
    assert rc == 0, fr.diagnostics()
    rep = fr.json()
    assert rep["departures"] == [{"agent": 2, "lost_t": 1.0, "rejoined_t": 2.0}], rep["departures"]
    assert rep["dead_agents"] == []
    same = trace_diff(tmp_path / "ls.npz", tmp_path / "sim.npz")
    assert max(same.values()) == 0.0, same
    import numpy as np

    from helpers_proc import load_trace

    tr = load_trace(tmp_path / "ls.npz")
    assert np.all(tr["tau"][100:200, 1] == 0.0)
    assert np.all(np.abs(tr["tau"][200:, 1]).sum(axis=1) > 0), "vessel 2 is controlled at every step after its return"
