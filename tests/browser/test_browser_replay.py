"""`fleet replay FILE.mcap` in a real browser (headless chromium): scrub, play, pause, speed (issue 8).

The module makes its own recording (`fleet sim scenarios/paper.toml --record`, 6 s at 100 Hz) and
serves it with `fleet replay` (a subprocess on a free 127.0.0.1 port, stopped by the fixture). The
page is driven like a user: the time slider (its number box, and a click on its track), the
"play / pause" button, the "speed" dropdown. What the page shows is checked against the recording
read back independently with `fleet.run.recording.read_recording` (the `/vessel/<i>/truth` channel):

- the readout (`t = ... s (step k of K), paused|playing xS`) and the slider's thumb, in the DOM;
- the vessels' poses the page received: viser's websocket frames as the browser got them (a 16-byte
  header, then zstd-compressed msgpack: ``messages`` and the server's ``timestampSec``), reduced to
  the ``/fleet/vessel/<i>`` positions. Each must be a recorded pose; the scene's step is the one
  whose poses all vessels have. The playback rate is measured on these frames' server timestamps,
  so a busy browser's late rendering does not bias it.

Every wait is on a condition, with the page's patience (`ViewerPage.patience_s`: ten times its
measured load) or that plus the wall time the requested playback needs; GUI actions are checked
by their effect (play / pause is a toggle: `ViewerPage.click` re-delivers a click only when its
effect never shows). The one hold (nothing moves while paused) lasts as long as the paused speed
would take to move HOLD_STEPS steps.
"""

from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

import fleetproc as fp
import numpy as np
import pytest
from browserutil import (
    GUI_READY_S,
    PATIENCE_FACTOR,
    PATIENCE_MAX_S,
    PATIENCE_MIN_S,
    VIEWPORT,
    ViewerPage,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(900)]  # a hang guard; the waits have derived deadlines

T_END = 6.0
RATE_HZ = 100.0
H = 1.0 / RATE_HZ
#: the pause check: no move for as long as the paused speed would take to move this many steps
HOLD_STEPS = 50
#: a measured playback rate (sim s per server s) within this factor of its speed
RATE_TOL = 0.35
READOUT = re.compile(r"t = (\d+\.\d+) s \(step (\d+) of (\d+)\), (playing|paused) x([\d.]+)")


class Recording:
    """The recording as `fleet.run.recording.read_recording` reads it: the truth channel's steps, times
    and poses (the independent expectation)."""

    def __init__(self, path: Path) -> None:
        from fleet.run.recording import read_recording

        rec = read_recording(path)
        assert rec.complete
        self.path = path
        n = 0
        while rec.json(f"/vessel/{n + 1}/truth"):
            n += 1
        self.n = n
        per = [{m["step"]: m for m in rec.json(f"/vessel/{i + 1}/truth")} for i in range(n)]
        steps = sorted(set.intersection(*(set(p) for p in per)))
        assert steps == list(range(steps[0], steps[0] + len(steps))), "gaps in the recorded steps"
        self.steps = np.array(steps)
        self.t = np.array([per[0][k]["t"] for k in steps], dtype=float)
        self.eta = np.array([[per[i][k]["eta"] for i in range(n)] for k in steps], dtype=float)  # (K, n, 6)
        #: per vessel: recorded position -> the indices (into steps) with that position
        self._where: list[dict[tuple, set[int]]] = [{} for _ in range(n)]
        for j in range(len(steps)):
            for i in range(n):
                self._where[i].setdefault(tuple(self.eta[j, i, :3].tolist()), set()).add(j)

    def index_at(self, t: float) -> int:
        """The recorded step a replay at time t shows: the newest whose time is at or before t."""
        j = int(np.searchsorted(self.t, t + 1e-9, side="right")) - 1
        return max(0, j)

    def indices_of(self, vessel: int, pos) -> set[int]:
        """The recorded steps at which ``vessel`` (1-based) was at ``pos`` (empty: not a recorded pose)."""
        return self._where[vessel - 1].get(tuple(float(x) for x in pos), set())


class WireLog:
    """The vessels' poses in the replay's websocket frames, as the browser received them."""

    NAME = re.compile(r"^/fleet/vessel/(\d+)$")

    def __init__(self, rec: Recording) -> None:
        import zstandard

        self.rec = rec
        self._zstd = zstandard.ZstdDecompressor()
        self.latest: dict[int, tuple] = {}
        #: (server timestamp, recorded step index the scene shows) each time it changes
        self.samples: list[tuple[float, int]] = []
        self.frames = 0
        self.poses = 0
        self.foreign: list[tuple[int, tuple]] = []  # poses that are no recorded pose of their vessel
        self.errors: list[str] = []

    def on_frame(self, payload) -> None:
        import msgspec

        if isinstance(payload, str):
            return
        try:
            size = int.from_bytes(payload[:8], "little")
            clen = int.from_bytes(payload[8:16], "little")
            inner = msgspec.msgpack.decode(self._zstd.decompress(payload[16:16 + clen], max_output_size=size))
            ts = float(inner["timestampSec"])
            moved = False
            for m in inner["messages"]:
                if m.get("type") != "SetPositionMessage":
                    continue
                g = self.NAME.match(m.get("name", ""))
                if g:
                    v, pos = int(g.group(1)), tuple(float(x) for x in m["position"])
                    self.latest[v] = pos
                    self.poses += 1
                    moved = True
                    if pos != (0.0, 0.0, 1e4) and not self.rec.indices_of(v, pos):  # (1e4: not drawn yet)
                        self.foreign.append((v, pos))
            self.frames += 1
        except Exception as exc:  # noqa: BLE001 - reported by the test (viser's wire format changed?)
            self.errors.append(repr(exc))
            return
        if moved:
            j = self.shown()
            if j is not None and (not self.samples or self.samples[-1][1] != j):
                self.samples.append((ts, j))

    def shown(self) -> int | None:
        """The recorded step whose poses every vessel of the page's scene has now (None: none)."""
        if len(self.latest) < self.rec.n:
            return None
        common = set.intersection(*(self.rec.indices_of(v, p) for v, p in self.latest.items()))
        return min(common) if common else None


class ReplayPage(ViewerPage):
    """A tab on `fleet replay`: `ViewerPage` (patience from the measured load, checked clicks and
    selects), ready when the replay's readout is shown (not the live viewer's "Delta x (m)"), with
    the websocket frames logged from the first one."""

    def __init__(self, browser, url: str, rec: Recording, viewport: dict | None = None) -> None:
        self.wire = WireLog(rec)
        self.ctx = browser.new_context(viewport=viewport or VIEWPORT)
        self.page = self.ctx.new_page()
        self.page.on("websocket", lambda ws: ws.on("framereceived", self.wire.on_frame))
        self.page.set_default_timeout(GUI_READY_S * 1000)
        t0 = time.monotonic()
        self.page.goto(url)
        self.page.add_style_tag(content="#webgl-software-rendering { display: none !important; }")
        self.readout_loc = self.page.get_by_text(READOUT)
        self.readout_loc.first.wait_for(timeout=GUI_READY_S * 1000)
        self.page.get_by_role("button", name="play / pause", exact=True).wait_for(timeout=GUI_READY_S * 1000)
        self.ready_s = time.monotonic() - t0
        self.patience_s = min(PATIENCE_MAX_S, max(PATIENCE_MIN_S, PATIENCE_FACTOR * self.ready_s))
        self.page.set_default_timeout(self.patience_s * 1000)
        print(f"[browser] replay GUI ready in {self.ready_s:.1f} s; waits on this page up to {self.patience_s:.0f} s")
        # the time slider: its label's `for` is the Mantine Slider's id; the number box is beside it
        fid = self.page.locator("label", has_text=re.compile(r"^time \(s\)$")).get_attribute("for")
        self.slider = self.page.locator(f"[id='{fid}']")
        self.thumb = self.slider.get_by_role("slider")
        self.track = self.slider.locator(".mantine-Slider-track")
        self.box = self.slider.locator("xpath=..").locator("input.mantine-NumberInput-input")

    def readout(self) -> tuple[float, int, int, str, float] | None:
        """(t, step, steps, 'playing'|'paused', speed) from the readout, None if not readable now."""
        try:
            m = READOUT.search(self.readout_loc.first.inner_text(timeout=self.patience_s * 1000))
        except Exception:  # noqa: BLE001 - re-rendered under our feet: look again
            return None
        return (float(m.group(1)), int(m.group(2)), int(m.group(3)), m.group(4), float(m.group(5))) if m else None

    def thumb_value(self) -> float:
        return float(self.thumb.get_attribute("aria-valuenow"))

    def until(self, pred, what: str, extra_s: float = 0.0):
        """Wait for ``pred()`` (the page's patience plus ``extra_s``: wall time the replay needs).
        Each poll lets Playwright run first: the websocket frames reach :attr:`wire` only then."""

        def pumped():
            self.page.wait_for_timeout(20)
            return pred()

        return self.wait_until(pumped, what, timeout=self.patience_s + extra_s)


def expect_shown(vp: ReplayPage, rec: Recording, t: float, state: str = "paused") -> int:
    """The page shows the recorded step of time t: the readout (its step and recorded time), the
    slider's thumb, and the poses of every vessel of the scene it received. Returns the index."""
    j = rec.index_at(t)
    want = (f"{rec.t[j]:.3f}", int(rec.steps[j]), len(rec.steps), state)

    def readout_ok():
        r = vp.readout()
        return r is not None and (f"{r[0]:.3f}", r[1], r[2], r[3]) == want

    vp.until(readout_ok, f"the readout of t = {t} s (recorded step {rec.steps[j]}, t = {rec.t[j]:.3f} s, {state})")
    vp.until(lambda: vp.wire.shown() == j, f"the scene's poses of recorded step {rec.steps[j]} (wire shows "
                                            f"{vp.wire.shown()})")
    np.testing.assert_array_equal(np.array([vp.wire.latest[v] for v in range(1, rec.n + 1)]), rec.eta[j, :, :3])
    vp.until(lambda: abs(vp.thumb_value() - rec.t[j]) < H / 2, f"the slider's thumb at {rec.t[j]:.2f}")
    return j


def scrub_box(vp: ReplayPage, value: str) -> None:
    """Type a time into the slider's number box (one input event: one value sent; typing the same
    value again would be harmless)."""
    from playwright.sync_api import expect

    vp.box.fill(value)
    expect(vp.box).to_have_value(value, timeout=vp.patience_s * 1000)


def check_wire(vp: ReplayPage) -> None:
    """Every frame the page got was decodable and every vessel pose in it a recorded one."""
    assert not vp.wire.errors, f"undecodable websocket frames (viser's wire format?): {vp.wire.errors[:3]}"
    assert not vp.wire.foreign, f"the page got poses that are not recorded ones: {vp.wire.foreign[:3]}"
    assert vp.wire.frames > 0 and vp.wire.poses >= vp.wire.rec.n


def rate(samples: list[tuple[float, int]], rec: Recording) -> float:
    """Least-squares slope of recorded time over server time (sim s per wall s)."""
    ts = np.array([s for s, _ in samples])
    tr = np.array([rec.t[j] for _, j in samples])
    return float(np.polyfit(ts - ts[0], tr, 1)[0])


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Recording:
    f = tmp_path_factory.mktemp("replay") / "paper.mcap"
    args = [fp.PY, "-m", "fleet", "sim", str(fp.PAPER), "--t-end", str(T_END), "--control-rate", str(RATE_HZ),
            "--record", str(f)]
    # a hang guard only (the run is seconds): start-up plus the simulated seconds at 0.1x real time
    r = subprocess.run(args, cwd=str(fp.ROOT), capture_output=True, text=True, check=False,
                       timeout=fp.START_S + T_END / 0.1)
    assert r.returncode == 0, r.stderr[-2000:]
    rec = Recording(f)
    assert len(rec.steps) == round(T_END * RATE_HZ) and rec.steps[0] == 0
    return rec


@pytest.fixture(scope="module")
def replay_url(recording):
    from fleet.transport.session import free_tcp_port

    port = free_tcp_port()
    p = fp.Proc([fp.PY, "-m", "fleet", "replay", str(recording.path), "--port", str(port)], name="replay")
    try:
        line = p.wait_line("fleet replay:", timeout=fp.START_S)
        url = line.rsplit(" at ", 1)[1].strip()
        assert url == f"http://127.0.0.1:{port}", line
        yield url
        assert p.alive(), f"fleet replay died: {p.stderr()}"
    finally:
        rc = p.stop()
        print(f"[replay] stopped, rc {rc}")


@pytest.fixture(scope="module")
def vp(browser, replay_url, recording):
    page = ReplayPage(browser, replay_url, recording)
    try:
        yield page
    finally:
        page.close()


def test_scrub_shows_the_recorded_step(vp, recording):
    rec = recording
    r = vp.readout()
    assert r is not None and r[1:] == (0, len(rec.steps), "paused", 1.0), r
    expect_shown(vp, rec, 0.0)
    # the number box: forwards, then backwards
    for value in ("4.37", "0.73"):
        scrub_box(vp, value)
        expect_shown(vp, rec, float(value))
    # a click on the slider's track (a mouse scrub): the thumb moves there, the replay follows it
    before = vp.thumb_value()
    vp.robust_click(vp.track, "the time slider's track", done=lambda: abs(vp.thumb_value() - before) > H / 2)
    # (no position= for robust_click: the centre of the track, t_end / 2)
    t = vp.thumb_value()
    assert abs(t - rec.t[-1] / 2) < 0.1 * rec.t[-1], (t, rec.t[-1])
    expect_shown(vp, rec, t)
    check_wire(vp)


def test_play_pause_and_speed(vp, recording):
    rec = recording
    # a known start: paused at 0.50 s, speed 0.5
    scrub_box(vp, "0.5")
    expect_shown(vp, rec, 0.5)
    vp.select("speed", "0.5")
    vp.until(lambda: (r := vp.readout()) is not None and r[3:] == ("paused", 0.5), "the readout 'paused x0.5'")
    j0 = rec.index_at(0.5)

    # play at x0.5: the time advances
    n0 = len(vp.wire.samples)
    vp.click("play / pause", done=lambda: (r := vp.readout()) is not None and r[3] == "playing")
    need = 25  # steps (0.25 s of the run, 0.5 s of wall time at x0.5)
    vp.until(lambda: vp.wire.samples[-1][1] >= j0 + need and len(vp.wire.samples) - n0 >= 6,
             f"the scene {need} steps on while playing at x0.5", extra_s=need * H / 0.5)
    vp.until(lambda: (r := vp.readout()) is not None and r[3] == "playing" and r[1] > rec.steps[j0],
             "the readout advancing while playing")

    # pause: the time stops (the readout, the slider and the scene stay at one recorded step)
    vp.click("play / pause", done=lambda: (r := vp.readout()) is not None and r[3] == "paused")
    slow = list(vp.wire.samples[n0:])
    tp = vp.readout()[0]
    jp = expect_shown(vp, rec, tp)
    assert rec.t[j0] < rec.t[jp] < rec.t[-1], (rec.t[j0], rec.t[jp])
    hold_s = HOLD_STEPS * H / 0.5
    t_hold = time.monotonic() + hold_s
    while time.monotonic() < t_hold:
        r = vp.readout()
        assert r is None or (r[0] == tp and r[3] == "paused"), f"moved while paused: {r} (paused at {tp})"
        time.sleep(0.1)
    # a speed change while paused: the replay's loop ran on (the readout re-rendered), the time did not move
    vp.select("speed", "5")
    vp.until(lambda: (r := vp.readout()) is not None and r[3:] == ("paused", 5.0), "the readout 'paused x5'")
    assert vp.readout()[0] == tp and vp.wire.shown() == jp and vp.wire.samples[-1][1] == jp

    # play at x5 to the end: faster, and it stops by itself at the last recorded step
    n1 = len(vp.wire.samples)
    vp.click("play / pause", done=lambda: (r := vp.readout()) is not None and (r[3] == "playing" or r[0] > tp))
    left_s = (rec.t[-1] - rec.t[jp]) / 5.0
    last = len(rec.steps) - 1
    vp.until(lambda: (r := vp.readout()) is not None and r[1] == rec.steps[last] and r[3] == "paused",
             "the replay stopped at the last recorded step", extra_s=left_s)
    expect_shown(vp, rec, rec.t[-1])
    fast = [s for s in vp.wire.samples[n1:] if s[1] < last]

    # the rates, on the server's frame timestamps: x0.5 and x5 (sim s per wall s)
    r_slow, r_fast = rate(slow, rec), rate(fast, rec)
    print(f"[replay] rate at x0.5: {r_slow:.3f} ({len(slow)} frames); at x5: {r_fast:.3f} ({len(fast)} frames)")
    assert len(slow) >= 4 and len(fast) >= 4, (len(slow), len(fast))
    assert abs(r_slow / 0.5 - 1) < RATE_TOL, r_slow
    assert abs(r_fast / 5.0 - 1) < RATE_TOL, r_fast
    check_wire(vp)
