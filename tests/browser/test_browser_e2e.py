"""End to end: `fleet demo` (the real realtime fleet + the viewer) driven from a real browser.

The test reads the fleet's own traffic from zenoh (a client of the demo's router on 127.0.0.1):
VesselState for the shape error, Telemetry for the applied formation version, LinkStatsMsg for the
drops, Formation for what the viewer published. Deadlines are in simulated time where the claim is
about the fleet (the shape error falls below 0.5 within 20 s of simulated time after the edit) and
in wall time only as a guard.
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
from fleet import keys, wire
from fleet.formation import shape_error
from fleet.scenario import load_scenario
from fleet.session import free_tcp_port, make_config, open_session

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(900)]

SC = load_scenario(fp.PAPER)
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

    def until(self, pred, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not self.proc.alive():
                raise AssertionError(f"the demo exited (rc {self.proc.p.returncode}) while waiting for {what}:\n"
                                     f"{self.proc.stderr()}")
            self.poll()
            r = pred()
            if r:
                return r
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _start_demo(stack: contextlib.ExitStack) -> dict:
    port = free_tcp_port()
    proc = fp.Proc([fp.PY, "-m", "fleet.cli", "demo", "--port", str(port)], name="demo")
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
    line = proc.wait_line("viewer ready", timeout=240)
    url = line.split("url=", 1)[1].split()[0]
    ready = proc.wait_line(lambda s: "fleet ready" in s, timeout=5)
    run = info["run"] = ready.split("run=", 1)[1].split()[0]
    endpoint = ready.split("router=", 1)[1].split()[0]
    assert endpoint.startswith("tcp/127.0.0.1:") and url.startswith("http://127.0.0.1:")
    s = stack.enter_context(open_session(make_config(mode="client", connect=[endpoint])))
    info.update(url=url, endpoint=endpoint, watch=Watch(s, run, proc))
    return info


@pytest.fixture(scope="module")
def demo():
    """`fleet demo` with the fleet holding its initial square. A realtime fleet that diverges in
    its start transient (seen only on an overloaded machine: load average > 10) is restarted
    once, with a warning: this module tests the viewer's path, the fleet has its own tests."""
    with contextlib.ExitStack() as outer:
        for attempt in (1, 2):
            stack = outer.enter_context(contextlib.ExitStack())
            info = _start_demo(stack)
            try:
                converged(info["watch"])
                break
            except AssertionError as exc:
                if attempt == 2 or info["proc"].alive():
                    raise
                print(f"WARNING: the demo's fleet died before converging (load {os.getloadavg()}), "
                      f"restarting it once: {exc}")
                stack.close()
        yield info


def converged(w: Watch) -> None:
    w.until(lambda: w.shape(SC.delta) < 0.5, 120, "the initial formation (shape error < 0.5)")


def test_e2e_delta_edit_reaches_every_agent_and_the_fleet_takes_the_shape(demo, open_page, screenshot_path):
    w: Watch = demo["watch"]
    converged(w)
    vp = open_page(demo["url"])
    vp.select("Edge", "2-3")
    vp.fill("Delta x (m)", "-14")
    vp.fill("Delta y (m)", "3")
    vp.fill("Delta z (m)", "0")
    vp.click("Apply Delta")
    form = w.until(
        lambda: next((f for f in w.formations
                      if any((i, j) == (2, 3) and tuple(d[:3]) == (-14.0, 3.0, 0.0) for i, j, d in f.edges)), None),
        30, "the Formation message")
    t_pub = w.sim_t()
    assert form.reference == "slots"
    new = SC.delta.copy()
    new[1, 2, :3] = [-14.0, 3.0, 0.0]
    new[2, 1, :3] = [14.0, -3.0, 0.0]
    s_pub = w.shape(new)
    assert s_pub > 0.5, s_pub  # the fleet was not in the new shape when it was sent
    # every agent applies it (its telemetry), and the page says so
    w.until(lambda: bool(np.all(w.fv >= form.version)), 30, "every agent to report the version")
    vp.text_visible(rf"version {form.version} applied by 4/4 agents", timeout=30)
    # the fleet takes the new shape within 20 s of simulated time
    w.until(lambda: w.shape(new) < 0.5 or w.sim_t() - t_pub > 20.0, 180, "20 s of simulated time")
    t_done = w.sim_t()
    assert w.shape(new) < 0.5, f"shape error {w.shape(new):.3f} after {t_done - t_pub:.1f} s of simulated time"
    print(f"shape error {s_pub:.2f} -> {w.shape(new):.3f} (< 0.5) within {t_done - t_pub:.2f} s of simulated time")
    if screenshot_path is not None:
        from screenshot import readme_screenshot

        readme_screenshot(vp, screenshot_path)


def test_e2e_invalid_value_is_refused_and_nothing_is_published(demo, open_page):
    w: Watch = demo["watch"]
    vp = open_page(demo["url"])
    w.poll()
    n0 = len(w.formations)
    vp.select("Edge", "3-4")
    vp.fill("Delta z (m)", "-9999")
    vp.click("Apply Delta")
    vp.text_visible(r"refused: Delta_34 z = -9999 m is out of range", timeout=30)
    # sentinel: the next valid edit from the same viewer is the only new Formation
    vp.fill("Delta z (m)", "0")
    vp.click("Apply Delta")
    w.until(lambda: len(w.formations) > n0, 30, "the valid edit")
    time_ok = [f for f in w.formations[n0:]]
    assert len(time_ok) == 1
    assert all(abs(x) <= 500 for f in time_ok for _, _, d in f.edges for x in d)


def test_e2e_link_cut_shows_drops(demo, open_page):
    w: Watch = demo["watch"]
    vp = open_page(demo["url"])
    w.until(lambda: "3->4" in w.links, 30, "link statistics")
    d0 = w.links["3->4"].dropped
    vp.select("Link", "3->4")
    vp.check("Cut link")
    vp.click("Apply link")
    vp.text_visible(r"netem applied #\d+ '3->4: cut'", timeout=30)
    w.until(lambda: w.links["3->4"].dropped > d0 + 20, 30, "drops on the cut link 3->4")
    d43 = w.links["4->3"].dropped
    row = vp.page.locator("tr:not(.u-series)", has_text="3->4")
    from playwright.sync_api import expect

    expect(row).to_contain_text("cut", timeout=20_000)
    # heal it
    vp.check("Cut link", False)
    vp.click("Apply link")
    vp.text_visible(r"netem applied #\d+ '3->4: clear'", timeout=30)
    w.poll()
    assert w.links["4->3"].dropped == d43  # the reverse direction never dropped


def test_e2e_demo_stops_everything_on_ctrl_c(demo):
    proc: fp.Proc = demo["proc"]
    run = demo["run"]
    assert pids_with(run), "the fleet's processes should be running"
    proc.p.send_signal(signal.SIGINT)  # Ctrl-C (to the demo only: the fleet is in its own group)
    rc = proc.p.wait(timeout=30)
    assert rc == 0, proc.stderr()
    deadline = time.monotonic() + 15
    while pids_with(run) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert pids_with(run) == [], "processes left behind"
