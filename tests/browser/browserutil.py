"""Browser helpers for the viewer tests and the screenshot script (viser GUI via Playwright)."""

from __future__ import annotations

import os
from pathlib import Path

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
#: wide enough for viser to show its control panel
VIEWPORT = {"width": 1400, "height": 860}  # viser folds its panel away below ~1200 px
#: niceness given to the browser's processes, so that a realtime fleet keeps its deadlines
BROWSER_NICE = 10
GUI_READY_S = 60.0


def descendants(root: int) -> list[int]:
    """PIDs of every descendant of ``root`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def renice_browser(nice: int = BROWSER_NICE) -> int:
    """Tame the chromium processes this test process started (found by pid, as descendants):
    every thread gets niceness ``nice`` and, on a machine with more than one CPU, is pinned to
    the last CPU. Software WebGL (SwiftShader) otherwise renders as many frames as it can on
    every core, and a realtime fleet next to it misses its deadlines. Threads created later
    inherit both from their creator. Returns the number of threads changed."""
    ncpu = os.cpu_count() or 1
    cpus = {ncpu - 1} if ncpu > 1 else None
    count = 0
    for pid in descendants(os.getpid()):
        try:
            if b"chromium" not in Path(f"/proc/{pid}/cmdline").read_bytes():
                continue
            tids = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
        except OSError:
            continue
        for tid in tids:
            try:
                if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                    os.setpriority(os.PRIO_PROCESS, tid, nice)  # per thread on Linux
                if cpus is not None and os.sched_getaffinity(tid) != cpus:
                    os.sched_setaffinity(tid, cpus)
                count += 1
            except (OSError, PermissionError):
                continue
    return count


class ViewerPage:
    """One browser tab on the viewer, with helpers for viser's GUI."""

    def __init__(self, browser, url: str, viewport: dict | None = None) -> None:
        self.ctx = browser.new_context(viewport=viewport or VIEWPORT)
        self.page = self.ctx.new_page()
        renice_browser()
        self.page.goto(url)
        # viser's "Software WebGL rendering detected" toast covers part of the scene (and its
        # container has caught clicks meant for the panel): hide it
        self.page.add_style_tag(content="#webgl-software-rendering { display: none !important; }")
        renice_browser()  # (a navigation may start a new renderer process)
        self.page.get_by_label("Delta x (m)").wait_for(timeout=GUI_READY_S * 1000)

    def close(self) -> None:
        self.ctx.close()

    # -- viser widgets
    def robust_click(self, locator, what: str) -> None:
        """Click like a user; if something keeps covering the element (seen rarely on a loaded
        machine: an anonymous <div> over viser's panel), report what covers it and deliver
        the click event to the element directly."""
        try:
            locator.click(timeout=15_000)
            return
        except Exception as exc:  # noqa: BLE001
            try:  # a slow page: the click did land (the dropdown opened) but "stable" timed out
                if locator.get_attribute("aria-expanded", timeout=2000) == "true":
                    return
            except Exception:  # noqa: BLE001
                pass
            js = """e => { const r = e.getBoundingClientRect();
                const t = document.elementFromPoint(r.x + r.width / 2, r.y + r.height / 2);
                return JSON.stringify(r) + " covered by " + (t ? t.outerHTML.slice(0, 300) : "nothing"); }"""
            try:
                info = locator.evaluate(js)
            except Exception:  # noqa: BLE001
                info = "?"
            print(f"[browser] click on {what} intercepted ({type(exc).__name__}); {info}; dispatching the event")
        locator.dispatch_event("click")

    def select(self, label: str, option: str) -> None:
        """Choose ``option`` in the dropdown labelled ``label`` (a Mantine Select)."""
        from playwright.sync_api import expect

        box = self.page.get_by_label(label, exact=True)
        self.robust_click(box, f"dropdown {label!r}")
        self.robust_click(self.page.get_by_role("option", name=option, exact=True), f"option {option!r}")
        expect(box).to_have_value(option, timeout=10_000)

    def fill(self, label: str, value: str) -> None:
        inp = self.page.get_by_label(label, exact=True)
        inp.fill(value)
        inp.press("Enter")

    def click(self, name: str) -> None:
        self.robust_click(self.page.get_by_role("button", name=name, exact=True), f"button {name!r}")

    def check(self, label: str, on: bool = True) -> None:
        box = self.page.get_by_label(label, exact=True)
        if box.is_checked() != on:
            self.robust_click(box, f"checkbox {label!r}")
        from playwright.sync_api import expect

        (expect(box).to_be_checked if on else expect(box).not_to_be_checked)(timeout=10_000)

    def expand(self, folder: str) -> None:
        self.page.get_by_text(folder, exact=True).first.click()

    def text_visible(self, pattern, timeout: float = 30.0) -> None:
        import re

        from playwright.sync_api import expect

        rx = re.compile(pattern) if isinstance(pattern, str) else pattern
        expect(self.page.get_by_text(rx).first).to_be_visible(timeout=timeout * 1000)

    def dismiss_notifications(self) -> None:
        """Hide every toast (viser's 'Software WebGL rendering detected' covers the scene)."""
        self.page.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")

    def canvas_png(self) -> bytes:
        return self.page.locator("canvas").first.screenshot()


def colourful_fraction(png: bytes, threshold: int = 80) -> float:
    """Fraction of pixels with a strong colour (max - min channel > threshold): the hulls, links
    and trails are saturated, the background, the grid and the translucent slots are not."""
    import imageio.v3 as iio

    img = np.asarray(iio.imread(png))[..., :3].astype(int)
    sat = img.max(axis=-1) - img.min(axis=-1)
    return float((sat > threshold).mean())


