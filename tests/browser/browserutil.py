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
#: wide enough for viser to show its control panel (it folds the panel away below ~1200 px); low
#: enough that software WebGL (SwiftShader) has few pixels to fill on every frame
VIEWPORT = {"width": 1220, "height": 720}
#: a scene-only page (no GUI needed): a quarter of the pixels again
SMALL_VIEWPORT = {"width": 800, "height": 520}
#: niceness given to the browser's processes by :func:`renice_browser` (the README screenshot
#: script, next to a realtime fleet; the tests run the browser at normal priority)
BROWSER_NICE = 10
#: deadline for the first page's GUI: a page build is seconds on a quiet machine (DESIGN.md: 2-5 s);
#: 180 s covers a machine 6x slower with a busy core and a fleet starting beside it
GUI_READY_S = 180.0
#: a GUI round trip (browser -> viewer -> fleet -> viewer -> browser) is a few page updates: each
#: later wait on this page gets PATIENCE_FACTOR times the time the page took to build its GUI,
#: within [PATIENCE_MIN_S, PATIENCE_MAX_S]
PATIENCE_FACTOR = 10.0
PATIENCE_MIN_S = 30.0
PATIENCE_MAX_S = 300.0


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
    """One browser tab on the viewer, with helpers for viser's GUI.

    Every wait is on a condition. Its deadline is :attr:`patience_s`, derived from how long this
    page took to build its GUI (:attr:`ready_s`, measured here): a slow or busy machine gets
    proportionally longer, a quiet one fails fast. GUI actions are checked, never blindly retried:
    a click whose effect cannot be seen is retried only when the caller's ``done`` says it did not
    happen (a retried "Apply" that had in fact gone through would publish twice).
    """

    def __init__(self, browser, url: str, viewport: dict | None = None) -> None:
        import time

        self.ctx = browser.new_context(viewport=viewport or VIEWPORT)
        self.page = self.ctx.new_page()
        self.page.set_default_timeout(GUI_READY_S * 1000)
        t0 = time.monotonic()
        self.page.goto(url)
        # viser's "Software WebGL rendering detected" toast covers part of the scene (and its
        # container has caught clicks meant for the panel): hide it
        self.page.add_style_tag(content="#webgl-software-rendering { display: none !important; }")
        self.page.get_by_label("Delta x (m)").wait_for(timeout=GUI_READY_S * 1000)
        self.ready_s = time.monotonic() - t0
        self.patience_s = min(PATIENCE_MAX_S, max(PATIENCE_MIN_S, PATIENCE_FACTOR * self.ready_s))
        self.page.set_default_timeout(self.patience_s * 1000)
        print(f"[browser] GUI ready in {self.ready_s:.1f} s; waits on this page up to {self.patience_s:.0f} s")

    def close(self) -> None:
        self.ctx.close()

    def wait_until(self, predicate, what: str, timeout: float | None = None) -> object:
        """Poll ``predicate()`` until it is truthy; AssertionError after ``timeout`` (default: the
        page's patience)."""
        import time

        deadline = time.monotonic() + (self.patience_s if timeout is None else timeout)
        while True:
            r = predicate()
            if r:
                return r
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {self.patience_s:.0f} s waiting for {what}")
            time.sleep(0.1)

    # -- viser widgets
    def robust_click(self, locator, what: str, done=None) -> None:
        """Click like a user. If Playwright gives up (a loaded page: the element never "stable",
        or covered for a moment), the click may still have landed: with ``done`` (a predicate of
        the click's effect) wait for it before anything else, and deliver the event directly only
        if the effect never shows; without ``done`` deliver it only if ``locator`` is not
        expanded (a dropdown that did open)."""
        try:
            locator.click(timeout=self.patience_s * 1000)
            return
        except Exception as exc:  # noqa: BLE001
            if done is not None:
                try:
                    self.wait_until(done, f"the effect of the click on {what}", timeout=self.patience_s / 2)
                    return
                except AssertionError:
                    pass
            else:
                try:
                    if locator.get_attribute("aria-expanded", timeout=2000) == "true":
                        return
                except Exception:  # noqa: BLE001
                    pass
            js = """e => { const r = e.getBoundingClientRect();
                const t = document.elementFromPoint(r.x + r.width / 2, r.y + r.height / 2);
                return JSON.stringify(r) + " covered by " + (t ? t.outerHTML.slice(0, 300) : "nothing"); }"""
            try:
                info = locator.evaluate(js, timeout=5000)
            except Exception:  # noqa: BLE001
                info = "?"
            print(f"[browser] click on {what} failed ({type(exc).__name__}); {info}; dispatching the event")
        locator.dispatch_event("click")

    def select(self, label: str, option: str) -> None:
        """Choose ``option`` in the dropdown labelled ``label`` (a Mantine Select), checked: open
        the list when it is closed, click the option when it is shown, until the box shows it
        (choosing the same option twice is harmless)."""
        import time

        box = self.page.get_by_label(label, exact=True)
        opt = self.page.get_by_role("option", name=option, exact=True)
        deadline = time.monotonic() + self.patience_s
        while box.input_value() != option:
            if time.monotonic() > deadline:
                raise AssertionError(f"dropdown {label!r} never showed {option!r} (shows {box.input_value()!r})")
            step_ms = self.patience_s * 1000 / 3
            try:
                if opt.count() and opt.first.is_visible():
                    opt.first.click(timeout=step_ms)
                elif box.get_attribute("aria-expanded") != "true":  # (a second click would close it)
                    box.click(timeout=step_ms)
                    opt.first.wait_for(state="visible", timeout=step_ms)
                else:
                    opt.first.wait_for(state="visible", timeout=step_ms)
            except Exception as exc:  # noqa: BLE001 - a slow page: look again
                print(f"[browser] select {label!r}={option!r}: {type(exc).__name__}, retrying")
            self.page.wait_for_timeout(100)

    def fill(self, label: str, value: str) -> None:
        """Type ``value`` into the input labelled ``label`` and press Enter (checked)."""
        from playwright.sync_api import expect

        inp = self.page.get_by_label(label, exact=True)
        inp.fill(value)
        expect(inp).to_have_value(value)
        inp.press("Enter")

    def click(self, name: str, done=None) -> None:
        """Click the button ``name``; ``done``: a predicate of its effect (see :meth:`robust_click`)."""
        self.robust_click(self.page.get_by_role("button", name=name, exact=True), f"button {name!r}", done=done)

    def check(self, label: str, on: bool = True) -> None:
        from playwright.sync_api import expect

        box = self.page.get_by_label(label, exact=True)
        if box.is_checked() != on:
            self.robust_click(box, f"checkbox {label!r}", done=lambda: box.is_checked() == on)
        (expect(box).to_be_checked if on else expect(box).not_to_be_checked)()

    def expand(self, folder: str) -> None:
        self.page.get_by_text(folder, exact=True).first.click()

    def text_visible(self, pattern, timeout: float | None = None) -> None:
        """Wait until a text matching ``pattern`` is visible (deadline: the page's patience, or
        ``timeout`` s if that is longer)."""
        import re

        from playwright.sync_api import expect

        rx = re.compile(pattern) if isinstance(pattern, str) else pattern
        t = max(self.patience_s, timeout or 0.0)
        expect(self.page.get_by_text(rx).first).to_be_visible(timeout=t * 1000)

    def has_text(self, pattern) -> bool:
        """Whether a text matching ``pattern`` is visible now."""
        import re

        rx = re.compile(pattern) if isinstance(pattern, str) else pattern
        loc = self.page.get_by_text(rx)
        try:
            return loc.count() > 0 and loc.first.is_visible()
        except Exception:  # noqa: BLE001
            return False

    def dismiss_notifications(self) -> None:
        """Hide every toast (viser's 'Software WebGL rendering detected' covers the scene)."""
        self.page.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")

    def canvas_png(self) -> bytes:
        return self.page.locator("canvas").first.screenshot(animations="disabled", caret="initial")


def colourful_fraction(png: bytes, threshold: int = 80) -> float:
    """Fraction of pixels with a strong colour (max - min channel > threshold): the hulls, links
    and trails are saturated, the background, the grid and the translucent slots are not."""
    import imageio.v3 as iio

    img = np.asarray(iio.imread(png))[..., :3].astype(int)
    sat = img.max(axis=-1) - img.min(axis=-1)
    return float((sat > threshold).mean())


