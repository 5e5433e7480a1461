"""End to end: `fleet demo` (the real fleet processes + the viewer) driven from a real browser.

The module's fleet is `fleet demo --mode lockstep --pace 0.5`: the real router, plant, netem node and
one agent process per vessel, in deterministic lockstep paced to at most half real time, with the
viewer at 2 Hz and no trails. What these tests claim (the GUI's edits reach every agent, the fleet
takes the new shape, refusals publish nothing, a cut drops on one direction only, Ctrl-C leaves
nothing) does not need realtime; a paced lockstep fleet gives the same numbers on a busy or slow
machine, only later, and leaves the browser most of the CPU. The default realtime `fleet demo` is
started by the Ctrl-C test (its own fleet: page served, fleet ready, nothing left behind).

The test reads the fleet's own traffic from zenoh (a client of the demo's router on 127.0.0.1):
VesselState for the shape error, Telemetry for the applied formation version, LinkStatsMsg for the
drops, Formation for what the viewer published. Claims about the fleet wait in simulated time
(`Watch.until_sim`: the shape error falls below 0.5 within 20 s of simulated time after the edit),
with a stall detector instead of a wall deadline: the wait fails when simulated time stops moving
for STALL_S. Waits on the page use its patience (`ViewerPage.patience_s`, from its measured load).
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import fleetproc as fp
from fleet.transport import keys, wire
from fleet.foundation.formation import shape_error
from fleet.run.scenario import load_scenario
from fleet.transport.session import free_tcp_port, make_config, open_session

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(900)]

SC = load_scenario(fp.PAPER)
#: the module's demo: deterministic lockstep at most at half real time, viewer at 2 Hz, no trails (each
#: scene update makes a page draw for 250 ms: in software WebGL every frame is dear)
DEMO_ARGS = ["--mode", "lockstep", "--pace", "0.5", "--rate", "2", "--no-trails"]
#: the simulated clock not moving for this long (wall s) means the fleet is wedged; generous: a
#: paced step is 20 ms of wall time, a 6x slower busy machine makes it ~0.5 s
STALL_S = 60.0
#: simulated seconds in which the paper's square forms from its initial conditions (about 6 s, see
#: docs/paper-results.md; 3x margin)
FORM_SIM_S = 20.0
#: the fleet's start: imports and compiled code loaded from the numba cache in 8 processes at once;
#: ~10 s quiet here, 240 s covers a cold cache on a slow, busy machine
START_S = 300.0
EDGES = SC.edges


def pids_with(text: str) -> list[int]:
    """Processes whose command line contains ``text`` (the demo's unique run id)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd and int(d.name) != os.getpid():
            out.append(int(d.name))
    return out


class Watch:
    """The test's own zenoh client on the demo's router."""

    def __init__(self, session, run: str, proc: fp.Proc) -> None:
        self.run = run
        self.proc = proc
        self.states = wire.LatestInbox()
        self.tel = wire.LatestInbox()
        self.stats = wire.LatestInbox()
        self.forms = wire.FifoInbox()
        session.declare_subscriber(keys.all_vessels(run=run, leaf="state"), self.states)
        session.declare_subscriber(keys.all_vessels(run=run, leaf="telemetry"), self.tel)
        session.declare_subscriber(keys.link_stats(run=run), self.stats)
        session.declare_subscriber(keys.formation(run=run), self.forms)
        self.dec_s = wire.Decoder(wire.VesselState)
        self.dec_t = wire.Decoder(wire.Telemetry)
        self.dec_l = wire.Decoder(wire.LinkStatsMsg)
        self.dec_f = wire.Decoder(wire.Formation)
        self.eta = np.full((SC.n, 6), np.nan)
        self.t = np.full(SC.n, np.nan)
        self.fv = np.zeros(SC.n, dtype=int)
        self.links: dict[str, wire.LinkStat] = {}
        self.formations: list[wire.Formation] = []

    def poll(self) -> None:
        for _, p in self.states.take().items():
            m = self.dec_s.decode(p)
            if m is not None:
                self.eta[m.vessel - 1] = m.eta
                self.t[m.vessel - 1] = m.t
        for _, p in self.tel.take().items():
            m = self.dec_t.decode(p)
            if m is not None:
                self.fv[m.vessel - 1] = m.formation_version
        for _, p in self.stats.take().items():
            m = self.dec_l.decode(p)
            if m is not None:
                self.links = dict(m.links)
        for _, p in self.forms.drain():
            m = self.dec_f.decode(p)
            if m is not None:
                self.formations.append(m)

    def sim_t(self) -> float:
        return float(np.nanmin(self.t)) if np.all(np.isfinite(self.t)) else float("nan")

    def shape(self, delta: np.ndarray) -> float:
        if not np.all(np.isfinite(self.eta)):
            return float("inf")
        return float(shape_error(eta=self.eta, delta=delta, edges=EDGES))

    def _check(self, pred, what: str):
        """``pred()`` on fresh messages; AssertionError if the demo has exited."""
        if not self.proc.alive():
            raise AssertionError(f"the demo exited (rc {self.proc.p.returncode}) while waiting for {what}:\n"
                                 f"{self.proc.stderr()}")
        self.poll()
        return pred()

    def until(self, pred, timeout: float, what: str):
        """Wait (wall time) for ``pred()``: for what the browser and the viewer do, ``timeout``
        being the page's patience."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            r = self._check(pred, what)
            if r:
                return r
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")

    def until_sim(self, pred, sim_s: float, what: str):
        """Wait for ``pred()`` within ``sim_s`` seconds of SIMULATED time from now; fails when the
        simulated clock stalls for STALL_S of wall time (a dead or wedged fleet), never because the
        machine is slow."""
        self.poll()
        t0 = self.sim_t()
        last_t, last_move = t0, time.monotonic()
        while True:
            r = self._check(pred, what)
            if r:
                return r
            t = self.sim_t()
            if np.isfinite(t) and not (t <= last_t):
                last_t, last_move = t, time.monotonic()
            if np.isfinite(t) and np.isfinite(t0) and t - t0 > sim_s:
                raise AssertionError(f"{what}: not within {sim_s} s of simulated time")
            if time.monotonic() - last_move > STALL_S:
                raise AssertionError(f"{what}: simulated time stalled at {last_t:.2f} s for {STALL_S:.0f} s")
            if not np.isfinite(t0):
                t0 = t
            time.sleep(0.05)


def _start_demo(stack: contextlib.ExitStack, extra: list[str] = DEMO_ARGS) -> dict:
    port = free_tcp_port()
    proc = fp.Proc([fp.PY, "-m", "fleet", "demo", "--port", str(port)] + extra, name="demo")
    info = dict(proc=proc, run=None)

    def cleanup() -> None:
        if proc.p.poll() not in (None, 0):
            print(f"demo exited with {proc.p.returncode}:\n{proc.stderr()}")
        proc.stop(grace=20)
        if info["run"]:  # belt and braces: the demo's children carry its run id
            for pid in pids_with(info["run"]):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass

    stack.callback(cleanup)
    url = fp.wait_viewer_url(proc, timeout=START_S)
    ready = proc.wait_line(lambda s: "fleet ready" in s, timeout=START_S)
    run = info["run"] = ready.split("run=", 1)[1].split()[0]
    endpoint = ready.split("router=", 1)[1].split()[0]
    assert endpoint.startswith("tcp/127.0.0.1:") and url.startswith("http://127.0.0.1:")
    s = stack.enter_context(open_session(make_config(mode="client", connect=[endpoint])))
    info.update(url=url, endpoint=endpoint, watch=Watch(s, run, proc))
    return info


@pytest.fixture(scope="module")
def demo():
    """`fleet demo` (paced lockstep, DEMO_ARGS) with the fleet holding its initial square."""
    with contextlib.ExitStack() as stack:
        info = _start_demo(stack)
        converged(info["watch"])
        yield info


def converged(w: Watch) -> None:
    w.until_sim(lambda: w.shape(SC.delta) < 0.5, FORM_SIM_S, "the initial formation (shape error < 0.5)")


def _formation_with(w: Watch, i: int, j: int, xyz: tuple[float, float, float], after: int = 0):
    return next((f for f in w.formations[after:]
                 if any((a, b) == (i, j) and tuple(d[:3]) == xyz for a, b, d in f.edges)), None)


def test_e2e_delta_edit_reaches_every_agent_and_the_fleet_takes_the_shape(demo, open_page, screenshot_path):
    w: Watch = demo["watch"]
    converged(w)
    vp = open_page(demo["url"])
    vp.select("Edge", "2-3")
    vp.fill("Delta x (m)", "-14")
    vp.fill("Delta y (m)", "3")
    vp.fill("Delta z (m)", "0")
    w.poll()
    n0 = len(w.formations)
    vp.click("Apply Delta", done=lambda: (w.poll(), _formation_with(w, 2, 3, (-14.0, 3.0, 0.0), n0))[1])
    form = w.until(lambda: _formation_with(w, 2, 3, (-14.0, 3.0, 0.0), n0), vp.patience_s, "the Formation message")
    t_pub = w.sim_t()
    assert form.reference == "slots"
    new = SC.delta.copy()
    new[1, 2, :3] = [-14.0, 3.0, 0.0]
    new[2, 1, :3] = [14.0, -3.0, 0.0]
    s_pub = w.shape(new)
    assert s_pub > 0.5, s_pub  # the fleet was not in the new shape when it was sent
    # every agent applies it (its telemetry) within a second of simulated time, and the page says so
    w.until_sim(lambda: bool(np.all(w.fv >= form.version)), 1.0, "every agent to report the version")
    vp.text_visible(rf"version {form.version} applied by 4/4 agents")
    # the fleet takes the new shape within 20 s of simulated time
    w.until_sim(lambda: w.shape(new) < 0.5, 20.0, "the new shape (shape error < 0.5)")
    t_done = w.sim_t()
    print(f"shape error {s_pub:.2f} -> {w.shape(new):.3f} (< 0.5) within {t_done - t_pub:.2f} s of simulated time")
    if screenshot_path is not None:
        from screenshot import readme_screenshot

        readme_screenshot(vp, screenshot_path)


def test_e2e_invalid_value_is_refused_and_nothing_is_published(demo, open_page):
    w: Watch = demo["watch"]
    vp = open_page(demo["url"])
    vp.select("Edge", "3-4")
    w.poll()
    n0 = len(w.formations)
    vp.fill("Delta z (m)", "-9999")
    refusal = r"refused: Delta_34 z = -9999 m is out of range"
    vp.click("Apply Delta", done=lambda: vp.has_text(refusal))
    vp.text_visible(refusal)
    # sentinel: the next valid edit from the same viewer is the only new Formation
    vp.fill("Delta z (m)", "0")
    vp.click("Apply Delta", done=lambda: (w.poll(), len(w.formations) > n0)[1])
    w.until(lambda: len(w.formations) > n0, vp.patience_s, "the valid edit")
    new = w.formations[n0:]
    assert len(new) == 1, [f.version for f in new]
    assert all(abs(x) <= 500 for f in new for _, _, d in f.edges for x in d)


def test_e2e_link_cut_shows_drops(demo, open_page):
    w: Watch = demo["watch"]
    vp = open_page(demo["url"])
    w.until_sim(lambda: "3->4" in w.links, 5.0, "link statistics")
    d0 = w.links["3->4"].dropped
    vp.select("Link", "3->4")
    vp.check("Cut link")
    applied = r"netem applied #\d+ '3->4: cut'"
    vp.click("Apply link", done=lambda: vp.has_text(applied))
    vp.text_visible(applied)
    # 20 drops at 100 Hz control are 0.2 s of simulated time; statistics come at ~2 Hz
    w.until_sim(lambda: w.links["3->4"].dropped > d0 + 20, 5.0, "drops on the cut link 3->4")
    d43 = w.links["4->3"].dropped
    row = vp.page.locator("tr:not(.u-series)", has_text="3->4")
    from playwright.sync_api import expect

    expect(row).to_contain_text("cut")
    # heal it
    vp.check("Cut link", False)
    healed = r"netem applied #\d+ '3->4: clear'"
    vp.click("Apply link", done=lambda: vp.has_text(healed))
    vp.text_visible(healed)
    w.poll()
    assert w.links["4->3"].dropped == d43  # the reverse direction never dropped


def test_e2e_demo_stops_everything_on_ctrl_c(demo):
    proc: fp.Proc = demo["proc"]
    run = demo["run"]
    _ctrl_c_leaves_nothing(proc, run)


def test_default_realtime_demo_serves_the_viewer_and_stops_on_ctrl_c():
    """The README's main job as a user starts it (`fleet demo`: realtime, 100 Hz): the page is
    served, the fleet reports ready and moves, and Ctrl-C leaves nothing behind."""
    import urllib.request

    with contextlib.ExitStack() as stack:
        info = _start_demo(stack, extra=[])
        with urllib.request.urlopen(info["url"], timeout=60) as r:  # 127.0.0.1 only (asserted above)
            assert r.status == 200 and b"<html" in r.read(2000).lower()
        w: Watch = info["watch"]
        w.until(lambda: np.isfinite(w.sim_t()) and w.sim_t() > 0.5, START_S, "the realtime fleet's states")
        _ctrl_c_leaves_nothing(info["proc"], info["run"])


def _ctrl_c_leaves_nothing(proc: fp.Proc, run: str) -> None:
    assert pids_with(run), "the fleet's processes should be running"
    proc.p.send_signal(signal.SIGINT)  # Ctrl-C (to the demo only: the fleet is in its own group)
    rc = proc.p.wait(timeout=60)
    assert rc == 0, proc.stderr()
    # the demo stops its fleet before it exits (SIGTERM, then SIGKILL of the group after 8 s)
    left = pids_with(run)
    deadline = time.monotonic() + 15
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = pids_with(run)
    assert left == [], f"processes left behind: {left}"
