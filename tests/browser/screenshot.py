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
from browserutil import CHROMIUM, CHROMIUM_ARGS, ViewerPage  # noqa: E402

OUT = fp.ROOT / "docs" / "img" / "viewer.png"


def readme_screenshot(vp: ViewerPage, path: Path, *, settle_s: float = 6.0) -> Path:
    """Tidy the page (close the software-WebGL toast, open the plots) and save a screenshot."""
    page = vp.page
    vp.dismiss_notifications()
    try:
        vp.expand("Plots")
    except Exception:  # noqa: BLE001 - cosmetic
        pass
    # let a few (software-rendered) frames and a plot refresh through
    deadline = time.monotonic() + settle_s
    while time.monotonic() < deadline:
        page.wait_for_timeout(500)
    vp.dismiss_notifications()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--wait", type=float, default=25.0, help="wall seconds to let the fleet converge")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    from fleet.session import free_tcp_port

    demo = fp.Proc([fp.PY, "-m", "fleet.cli", "demo", "--port", str(free_tcp_port())], name="demo")
    try:
        line = demo.wait_line("viewer ready", timeout=240)
        url = line.split("url=", 1)[1].split()[0]
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            try:
                vp = ViewerPage(b, url, viewport={"width": 1500, "height": 940})
                vp.page.wait_for_timeout(args.wait * 1000)
                out = readme_screenshot(vp, Path(args.out))
                print(f"saved {out}")
            finally:
                b.close()
    finally:
        demo.stop(grace=20)
    return 0


if __name__ == "__main__":
    sys.exit(main())
