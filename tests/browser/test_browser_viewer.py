"""The viewer in a real browser (headless chromium) against the fake fleet over loopback zenoh.

The fake fleet records every Formation / NetemConfig / Command it receives (its stdout), so the
tests assert what reached the fleet; the page is checked through its DOM (viser's GUI), the scene
through pixel statistics of the canvas against a viewer of an empty run. The viewer runs at 2 Hz
without trails and the pages are small (software WebGL); every wait is the page's patience
(`ViewerPage.patience_s`, from its measured load), and an "Apply" is clicked once, checked.
"""

from __future__ import annotations

import time

import pytest

import fleetproc as fp
from browserutil import colourful_fraction

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(900)]  # a hang guard; the waits have derived deadlines


def formation_events(fake, after: int = 0) -> list[dict]:
    return fake.events("formation")[after:]


def test_page_loads_and_gui_is_ready(fake_setup, open_page):
    _, _, fake, url = fake_setup
    vp = open_page(url)
    page = vp.page
    for label in ("Edge", "Delta x (m)", "Delta y (m)", "Delta z (m)", "Link", "Delay (ms)", "Loss (%)"):
        assert page.get_by_label(label, exact=True).count() == 1, label
    vp.text_visible(r"applied by 4/4 agents")  # the fleet is seen (telemetry of every agent)
    vp.text_visible(r"mode realtime")
    # the current formation is in the fields: Delta_12 of the paper's square
    assert page.get_by_label("Delta y (m)", exact=True).input_value() == "10"


def test_screenshot_shows_the_vessels(fake_setup, open_page, tmp_path):
    ep, run, _, url = fake_setup
    from fleet.transport.session import free_tcp_port

    # the same viewer on a run without any fleet: grid, background, no vessels
    empty, empty_url = fp.start_viewer(ep, f"{run}-empty", free_tcp_port(), extra=["--reference", "slots"])
    try:
        from browserutil import SMALL_VIEWPORT

        ve = open_page(empty_url, viewport=SMALL_VIEWPORT)
        vf = open_page(url, viewport=SMALL_VIEWPORT)
        for vp in (ve, vf):
            vp.dismiss_notifications()
        # software WebGL: poll the canvas until the vessels are drawn (or the page's patience)
        deadline = time.monotonic() + vf.patience_s
        full = 0.0
        while time.monotonic() < deadline:
            png = vf.canvas_png()
            full = colourful_fraction(png)
            if full > 0.0005:
                break
            time.sleep(1.0)
        (tmp_path / "fleet.png").write_bytes(png)
        png_e = ve.canvas_png()
        (tmp_path / "empty.png").write_bytes(png_e)
        empty_frac = colourful_fraction(png_e)
        print(f"colourful pixels: fleet {full:.4%}, empty {empty_frac:.4%}")
        assert full > 0.0005, f"no vessels drawn (colourful fraction {full:.4%}); see {tmp_path}"
        assert full > 5 * empty_frac + 0.0003
    finally:
        empty.stop()


def test_delta_edit_through_the_gui_reaches_every_agent(fake_setup, open_page):
    _, _, fake, url = fake_setup
    vp = open_page(url)
    n0 = len(formation_events(fake))
    vp.select("Edge", "2-3")
    vp.fill("Delta x (m)", "-14")
    vp.fill("Delta y (m)", "2.5")
    vp.fill("Delta z (m)", "0")
    def is_edit(e: dict) -> bool:
        return e.get("event") == "formation" and any(i == 2 and j == 3 and d[:3] == [-14.0, 2.5, 0.0]
                                                     for i, j, d in e["edges"])

    vp.click("Apply Delta", done=lambda: any(is_edit(e) for e in formation_events(fake, n0)))
    ev = fake.wait_event(is_edit, timeout=vp.patience_s)
    assert len(formation_events(fake)) == n0 + 1  # one edit, one message (not one per keystroke)
    # every agent reports the version, and the page says so
    vp.text_visible(rf"version {ev['version']} applied by 4/4 agents", timeout=30)
    # a second browser (or a reconnecting one) shows the current formation
    vp2 = open_page(url)
    assert vp2.page.get_by_label("Edge", exact=True).input_value() == "2-3"
    assert vp2.page.get_by_label("Delta x (m)", exact=True).input_value() == "-14"
    vp2.text_visible(rf"version {ev['version']} applied by 4/4 agents", timeout=30)


def test_invalid_value_is_refused_and_nothing_is_published(fake_setup, open_page):
    _, _, fake, url = fake_setup
    vp = open_page(url)
    n0 = len(formation_events(fake))
    vp.select("Edge", "1-2")
    vp.fill("Delta x (m)", "9999")
    refusal = r"refused: Delta_12 x = 9999 m is out of range"
    vp.click("Apply Delta", done=lambda: vp.has_text(refusal))
    vp.text_visible(refusal)
    # sentinel: a valid edit through the same viewer; it must be the only new formation
    vp.fill("Delta x (m)", "0.5")
    vp.click("Apply Delta", done=lambda: len(formation_events(fake, n0)) > 0)
    fake.wait_event(lambda e: e.get("event") == "formation"
                    and any(i == 1 and j == 2 and d[0] == 0.5 for i, j, d in e["edges"]), timeout=vp.patience_s)
    new = formation_events(fake, n0)
    assert len(new) == 1, new
    assert all(abs(d[0]) <= 500 for e in new for _, _, d in e["edges"])


def test_link_cut_through_the_gui_shows_drops(fake_setup, open_page):
    _, _, fake, url = fake_setup
    vp = open_page(url)
    page = vp.page
    vp.select("Link", "2->3")
    vp.check("Cut link")
    n0 = len(fake.events("netem_config"))
    vp.click("Apply link", done=lambda: len(fake.events("netem_config")) > n0)
    ev = fake.wait_event(lambda e: e.get("event") == "netem_config" and e["spec"] == "2->3: cut", timeout=vp.patience_s)
    vp.text_visible(rf"netem applied #{ev['version']} '2->3: cut'", timeout=20)
    # the link table shows the cut and the drops growing on 2->3 (not on 3->2)
    row = page.locator("tr:not(.u-series)", has_text="2->3")  # (the plot legends are tables too)

    def dropped() -> int:
        return int(row.locator("td").nth(2).inner_text())

    from playwright.sync_api import expect

    expect(row).to_contain_text("cut")
    d1 = dropped()
    vp.wait_until(lambda: dropped() > d1 + 5, "drops on the cut link")
    assert "cut" not in page.locator("tr:not(.u-series)", has_text="3->2").inner_text()
    # heal it again (the module's fleet is shared by the other tests)
    vp.check("Cut link", False)
    n1 = len(fake.events("netem_config"))
    vp.click("Apply link", done=lambda: len(fake.events("netem_config")) > n1)
    fake.wait_event(lambda e: e.get("event") == "netem_config" and e["spec"] == "2->3: clear", timeout=vp.patience_s)
    expect(row).not_to_contain_text("cut")


def test_invalid_link_value_is_refused(fake_setup, open_page):
    _, _, fake, url = fake_setup
    vp = open_page(url)
    n0 = len(fake.events("netem_config"))
    vp.select("Link", "1->2")
    vp.fill("Loss (%)", "150")
    refusal = r"refused: loss must be a percentage in \[0, 100\]"
    vp.click("Apply link", done=lambda: vp.has_text(refusal))
    vp.text_visible(refusal)
    vp.fill("Loss (%)", "1")
    vp.click("Apply link", done=lambda: len(fake.events("netem_config")) > n0)
    fake.wait_event(lambda e: e.get("event") == "netem_config" and e["spec"] == "1->2: loss 1%", timeout=vp.patience_s)
    assert [e["spec"] for e in fake.events("netem_config")[n0:]] == ["1->2: loss 1%"]
    vp.fill("Loss (%)", "0")
    vp.click("Apply link", done=lambda: len(fake.events("netem_config")) > n0 + 1)
    fake.wait_event(lambda e: e.get("event") == "netem_config" and e["spec"] == "1->2: clear", timeout=vp.patience_s)


def test_plant_buttons(fake_setup, open_page):
    _, _, fake, url = fake_setup
    vp = open_page(url)
    vp.expand("Plant")

    def command(name: str, args: dict | None = None):
        return lambda: any(e["name"] == name and (args is None or e["args"] == args) for e in fake.events("command"))

    vp.click("Pause", done=command("pause"))
    fake.wait_event(lambda e: e.get("event") == "command" and e["name"] == "pause", timeout=vp.patience_s)
    vp.text_visible(r"\(paused\)")
    vp.click("Resume", done=command("resume"))
    fake.wait_event(lambda e: e.get("event") == "command" and e["name"] == "resume", timeout=vp.patience_s)
    vp.check("Disturbance")
    vp.fill("Amplitude (N)", "80")
    vp.click("Apply disturbance", done=command("set_disturbance", {"enabled": True, "amplitude": 80.0}))
    fake.wait_event(lambda e: e.get("event") == "command" and e["name"] == "set_disturbance"
                    and e["args"] == {"enabled": True, "amplitude": 80.0}, timeout=vp.patience_s)


def test_a_page_opened_while_unwatched_brings_the_streams_back(fake_setup, open_page):
    """Issue 14: a `fleet viewer` with no page connected for UNWATCHED_AFTER_S stops subscribing to
    the vessels' states and telemetry (probe publishers on those keys, in a session of the test's
    own, see no subscriber); a page that connects then brings them back (the probes see the
    viewer's subscribers again), and once the fleet's clock on the page has run two silence
    timeouts past that moment, every agent's row still says 'ok': what the page shows is fed by
    samples that came after the page did, not by the grace the viewer gives a resumed stream."""
    import re

    from helpers_proc import wait_until, zenoh_client

    from fleet.transport import keys
    from viewer.state import SILENT_AFTER_S

    ep, run, _, url = fake_setup
    with zenoh_client(ep) as s:
        pubs = [s.declare_publisher(key(run=run, vessel=9)) for key in (keys.plant_state, keys.telemetry)]

        def heard() -> list[bool]:
            return [p.matching_status.matching for p in pubs]

        # (an earlier test's page may have just closed: UNWATCHED_AFTER_S, then the undeclaration)
        wait_until(lambda: not any(heard()), timeout=120, what="the viewer to stop subscribing while unwatched")
        vp = open_page(url)
        vp.wait_until(lambda: all(heard()), "the viewer's state and telemetry subscriptions back")
        clock = re.compile(r"t = ([0-9.]+) s")

        def page_t() -> float | None:
            loc = vp.page.get_by_text(clock)
            if not loc.count():
                return None
            m = clock.search(loc.first.inner_text())
            return float(m.group(1)) if m else None

        t0 = vp.wait_until(page_t, "the fleet's clock on the page")
        vp.wait_until(lambda: (page_t() or 0.0) >= t0 + 2 * SILENT_AFTER_S, "the fleet's clock past the grace")
        vp.text_visible(r"mode realtime")
        assert not vp.has_text(re.compile(r"\bsilent\b")), "an agent shown silent: its samples did not come back"
        ok_cells = vp.page.get_by_text(re.compile(r"^\s*ok\s*$"))  # (the state column of the agents' table)
        assert ok_cells.count() == 4, [ok_cells.nth(k).inner_text() for k in range(ok_cells.count())]
