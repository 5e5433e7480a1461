"""The README's screenshot of the viewer, taken with the browser tests' own machinery.

    python tests/browser/screenshot.py [--out docs/img/viewer.png]

starts ``fleet demo`` (the paper's four vessels, realtime, "slots" reference), opens it in headless
chromium (same flags as the tests), waits until the fleet holds its square, and saves a
screenshot. The end-to-end browser test saves the same picture when FLEET_VIEWER_SCREENSHOT=1.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fleetproc as fp  # noqa: E402
from browserutil import CHROMIUM, CHROMIUM_ARGS, ViewerPage, colourful_fraction, renice_browser  # noqa: E402

OUT = fp.ROOT / "docs" / "img" / "viewer.png"


def readme_screenshot(vp: ViewerPage, path: Path, *, settle_s: float = 1.5) -> Path:
    """Tidy the page (no toasts; Formation, Run info and the plots open, Links folded) and save
    a screenshot of the whole window."""
    page = vp.page
    vp.dismiss_notifications()
    for folder in ("Links", "Plots"):  # fold Links, open Plots
        try:
            vp.expand(folder)
        except Exception:  # noqa: BLE001 - cosmetic
            pass
    page.get_by_text("Formation", exact=True).first.scroll_into_view_if_needed()
    # let a few (software-rendered) frames and plot refreshes through
    page.wait_for_timeout(settle_s * 1000)
    page.get_by_text("Formation", exact=True).first.scroll_into_view_if_needed()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))
    return path


def _one(args) -> bool:
    from playwright.sync_api import sync_playwright

    from fleet.transport.session import free_tcp_port

    demo = fp.Proc([fp.PY, "-m", "fleet", "demo", "--port", str(free_tcp_port())], name="demo")
    try:
        url = fp.wait_viewer_url(demo, timeout=240)
        deadline = time.monotonic() + args.wait
        while time.monotonic() < deadline:
            if not demo.alive():
                print(f"the demo exited: {demo.stderr()}", file=sys.stderr)
                return False
            time.sleep(0.5)
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            renice_browser()
            try:
                vp = ViewerPage(b, url, viewport={"width": 1500, "height": 1000})
                vp.dismiss_notifications()
                # the scene is drawn (software WebGL is slow to start)
                deadline = time.monotonic() + 60
                while colourful_fraction(vp.canvas_png()) < 0.0005:
                    if time.monotonic() > deadline or not demo.alive():
                        print("no vessels on the canvas", file=sys.stderr)
                        return False
                    time.sleep(1.0)
                vp.page.wait_for_timeout(args.trail * 1000)
                # show the tools at work: a lossy, delayed link (its colour) and a new shape on
                # its way (the translucent slots lead the vessels)
                vp.select("Link", "3->4")
                vp.fill("Delay (ms)", "80")
                vp.fill("Loss (%)", "30")
                vp.click("Apply link")
                vp.text_visible(r"netem applied #\d+ '3->4: delay 80ms loss 30%'", timeout=30)
                vp.select("Preset", "diamond")
                vp.click("Apply preset")
                vp.text_visible(r"applied by 4/4 agents", timeout=30)
                vp.page.wait_for_timeout(args.settle * 1000)
                if not demo.alive():
                    print(f"the demo exited: {demo.stderr()}", file=sys.stderr)
                    return False
                out = readme_screenshot(vp, Path(args.out))
                print(f"saved {out}")
                return True
            finally:
                b.close()
    finally:
        demo.stop(grace=20)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--wait", type=float, default=20.0,
                    help="wall seconds to let the fleet converge before the browser opens")
    ap.add_argument("--trail", type=float, default=15.0, help="wall seconds of trail and plots after that")
    ap.add_argument("--settle", type=float, default=0.0,
                    help="wall seconds between the new shape and the picture (the slots lead the vessels)")
    ap.add_argument("--attempts", type=int, default=3)
    args = ap.parse_args(argv)
    for attempt in range(1, args.attempts + 1):
        if _one(args):
            return 0
        print(f"attempt {attempt} failed", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
