"""Real-browser fixtures: Debian chromium driven by Playwright (from PyPI), headless.

Nothing is installed at run time: the tests skip if /usr/bin/chromium or playwright is missing.
The browser runs with a fresh profile (``launch`` makes a temporary user-data dir) and flags that
keep it off the network (no QUIC, no background networking, no component updates, no sync); the
pages it opens are the viewer's, on 127.0.0.1.

WebGL renders in software here (SwiftShader, a few frames per second): assert on the DOM and on
what the fleet reports, never on animation timing.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fleetproc as fp  # noqa: E402

from browserutil import CHROMIUM, CHROMIUM_ARGS, ViewerPage  # noqa: E402,F401

#: where the README's screenshot goes when FLEET_VIEWER_SCREENSHOT=1 (or a path) is set
DOCS_SHOT = fp.ROOT / "docs" / "img" / "viewer.png"


@pytest.fixture(scope="session")
def browser():
    if not (os.path.exists(CHROMIUM) or shutil.which("chromium")):
        pytest.skip("chromium is not installed (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    exe = CHROMIUM if os.path.exists(CHROMIUM) else shutil.which("chromium")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, headless=True, args=CHROMIUM_ARGS)
        # (normal priority: no realtime fleet runs beside the tests' browser; the e2e fleet is a
        # paced lockstep one, see test_browser_e2e)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture()
def open_page(browser):
    pages: list[ViewerPage] = []

    def _open(url: str, viewport: dict | None = None) -> ViewerPage:
        vp = ViewerPage(browser, url, viewport=viewport)
        pages.append(vp)
        return vp

    try:
        yield _open
    finally:
        for vp in pages:
            vp.close()


@pytest.fixture(scope="module")
def fake_setup():
    """Router + fake fleet + `fleet viewer` (a subprocess) on loopback: (endpoint, run, fake, url)."""
    from fleet.transport.session import free_tcp_port

    run = f"brw{os.getpid()}"
    procs = []
    try:
        router, ep = fp.start_router(run)
        procs.append(router)
        fake = fp.start_fake_fleet(ep, run)
        procs.append(fake)
        viewer, url = fp.start_viewer(ep, run, free_tcp_port(), extra=["--reference", "slots", "--rate", "2", "--no-trails"])
        procs.append(viewer)
        yield ep, run, fake, url
    finally:
        for p in reversed(procs):
            p.stop()


@pytest.fixture()
def screenshot_path():
    """docs/img/viewer.png if FLEET_VIEWER_SCREENSHOT is set (1 or a path), else None."""
    v = os.environ.get("FLEET_VIEWER_SCREENSHOT")
    if not v:
        return None
    return DOCS_SHOT if v in ("1", "yes", "true") else Path(v)
