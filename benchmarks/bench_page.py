"""How soon a viewer page in a browser without a GPU takes its first click, per ``--environment``.

    .venv/bin/python benchmarks/bench_page.py [--pages 3] [--baseline warehouse] [--demo]

Starts a router, the browser tests' fake fleet (4 vessels; tests/browser/fake_fleet.py) and two
`fleet viewer`s on it: one with ``--environment none`` (the default) and one with the baseline
(``--environment warehouse``: the map viser's page uses when the viewer says nothing, the viewer's
default before stop 28). Headless Debian chromium (Playwright, /usr/bin/chromium, software WebGL)
opens --pages fresh pages on each, in turn. Per page:

- ``gui``: from ``goto`` until the Formation panel's "Delta x (m)" field is visible, s;
- ``clicks``: from then until CLICKS clicks on the "Edge" dropdown (opening and closing it) have
  gone through, s: a user's first interactions. Playwright waits for the page to take each event,
  and a page busy drawing a frame takes it after that frame;
- ``frozen``: the time the page spent in frames longer than FROZEN_FRAME_S until then, s, and
  ``frame``, the longest frame, s (a script counts ``requestAnimationFrame`` from the page's
  first line).

With ``--demo`` each page is the page of a `fleet demo --environment ENV` of its own instead (the
default realtime fleet of the paper's four vessels, its viewer at 20 Hz: the fleet and the browser
share the machine), started for that page and stopped after it.

Printed: each page's figures, the medians per viewer, and the ratios none / baseline.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "browser"))

import fleetproc as fp  # noqa: E402
from browserutil import CHROMIUM, CHROMIUM_ARGS, VIEWPORT  # noqa: E402

from fleet.transport.session import free_tcp_port  # noqa: E402

#: clicks of a page's first interactions
CLICKS = 10
#: a frame longer than this is a frozen page, s
FROZEN_FRAME_S = 0.5
#: counts animation frames from the page's first line: window.__frames (ms, performance.now)
FRAMES = "window.__frames = []; (function f() { window.__frames.push(performance.now()); requestAnimationFrame(f); })();"


def one_page(browser, url: str) -> dict[str, float]:
    ctx = browser.new_context(viewport=VIEWPORT)
    try:
        ctx.add_init_script(FRAMES)
        page = ctx.new_page()
        page.set_default_timeout(300_000)
        t0 = time.monotonic()
        page.goto(url)
        page.get_by_label("Delta x (m)").wait_for()
        t1 = time.monotonic()
        edge = page.get_by_label("Edge", exact=True)
        for _ in range(CLICKS):
            edge.click()
        t2 = time.monotonic()
        frames = page.evaluate("window.__frames")
        gaps = [(b - a) / 1000.0 for a, b in zip(frames, frames[1:])]
        return {"gui": t1 - t0, "clicks": t2 - t1, "frozen": sum(g for g in gaps if g > FROZEN_FRAME_S),
                "frame": max(gaps, default=0.0)}
    finally:
        ctx.close()


def demo_page(browser, env: str) -> dict[str, float]:
    """One page of a `fleet demo --environment env` started for it (stopped after)."""
    demo = fp.Proc([fp.PY, "-m", "fleet", "demo", "--port", str(free_tcp_port()), "--environment", env], name="demo")
    try:
        return one_page(browser, fp.wait_viewer_url(demo))
    finally:
        demo.stop(grace=20)


def line(r: dict[str, float]) -> str:
    return (f"gui {r['gui']:5.2f} s, {CLICKS} clicks {r['clicks']:5.2f} s, frozen {r['frozen']:5.2f} s, "
            f"longest frame {r['frame']:5.2f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pages", type=int, default=3, help="pages per viewer (default 3)")
    ap.add_argument("--baseline", default="warehouse", help="the baseline viewer's --environment (default warehouse)")
    ap.add_argument("--demo", action="store_true", help="each page a realtime `fleet demo` of its own")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    run = f"bpage{os.getpid()}"
    procs = []
    try:
        urls: dict[str, str | None] = {"none": None, args.baseline: None}
        if not args.demo:
            router, ep = fp.start_router(run)
            procs.append(router)
            procs.append(fp.start_fake_fleet(ep, run))
            for env in urls:
                v, urls[env] = fp.start_viewer(ep, run, free_tcp_port(), extra=[
                    "--reference", "slots", "--rate", "5", "--no-trails", "--environment", env])
                procs.append(v)
        got: dict[str, list[dict[str, float]]] = {env: [] for env in urls}
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            try:
                for k in range(args.pages):
                    for env in (urls if k % 2 == 0 else list(urls)[::-1]):  # (alternate which goes first)
                        r = demo_page(browser, env) if args.demo else one_page(browser, urls[env])
                        got[env].append(r)
                        print(f"page {k + 1}, --environment {env:9s}: {line(r)}", flush=True)
            finally:
                browser.close()
    finally:
        for pr in reversed(procs):
            pr.stop()
    med = {env: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for env, rs in got.items()}
    for env, m in med.items():
        print(f"median, --environment {env:9s}: {line(m)}")
    b, n = med[args.baseline], med["none"]
    print(f"ratio none / {args.baseline}: {CLICKS} clicks {n['clicks'] / b['clicks']:.2f}x, gui + clicks "
          f"{(n['gui'] + n['clicks']) / (b['gui'] + b['clicks']):.2f}x, frozen {n['frozen']:.2f} s against "
          f"{b['frozen']:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
