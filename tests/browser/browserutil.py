"""Browser helpers for the viewer tests and the screenshot script (viser GUI via Playwright)."""

from __future__ import annotations

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1400, "height": 900}
GUI_READY_S = 60.0


class ViewerPage:
    """One browser tab on the viewer, with helpers for viser's GUI."""

    def __init__(self, browser, url: str) -> None:
        self.ctx = browser.new_context(viewport=VIEWPORT)
        self.page = self.ctx.new_page()
        self.page.goto(url)
        self.page.get_by_label("Delta x (m)").wait_for(timeout=GUI_READY_S * 1000)

    def close(self) -> None:
        self.ctx.close()

    # -- viser widgets
    def select(self, label: str, option: str) -> None:
        """Choose ``option`` in the dropdown labelled ``label`` (a Mantine Select)."""
        self.page.get_by_label(label, exact=True).click()
        self.page.get_by_role("option", name=option, exact=True).click()
        from playwright.sync_api import expect

        expect(self.page.get_by_label(label, exact=True)).to_have_value(option, timeout=10_000)

    def fill(self, label: str, value: str) -> None:
        inp = self.page.get_by_label(label, exact=True)
        inp.fill(value)
        inp.press("Enter")

    def click(self, name: str) -> None:
        self.page.get_by_role("button", name=name, exact=True).click()

    def expand(self, folder: str) -> None:
        self.page.get_by_text(folder, exact=True).first.click()

    def text_visible(self, pattern, timeout: float = 30.0) -> None:
        import re

        from playwright.sync_api import expect

        rx = re.compile(pattern) if isinstance(pattern, str) else pattern
        expect(self.page.get_by_text(rx).first).to_be_visible(timeout=timeout * 1000)

    def dismiss_notifications(self) -> None:
        """Close viser's 'Software WebGL rendering detected' toast (it covers the scene)."""
        for btn in self.page.locator(".mantine-Notification-root button").all():
            try:
                btn.click(timeout=2000)
            except Exception:  # noqa: BLE001
                pass

    def canvas_png(self) -> bytes:
        return self.page.locator("canvas").first.screenshot()


def colourful_fraction(png: bytes, threshold: int = 80) -> float:
    """Fraction of pixels with a strong colour (max - min channel > threshold): the hulls, links
    and trails are saturated, the background, the grid and the translucent slots are not."""
    import imageio.v3 as iio

    img = np.asarray(iio.imread(png))[..., :3].astype(int)
    sat = img.max(axis=-1) - img.min(axis=-1)
    return float((sat > threshold).mean())


