"""`fleet replay FILE.mcap`: the viewer's scene and plots from a recording, with a time slider.

The recording is read once (fleet.run.recording, fleet.apps.report.assemble: the true poses of every control
step, the plotted signals, the link statistics); the 3D scene is the live viewer's own
`viewer.scene.FleetScene`, the plots the same three (|e_i|, |tau_i|, delivered ratio per link, over
the last ``window_s`` of the replayed time). GUI: a time slider (scrub), play/pause, speed.
viser binds 127.0.0.1 unless ``--host`` says otherwise.

:class:`Playback` (the replay clock) and :meth:`ReplayApp.frame_at` are pure: no server, no clock.
"""

from __future__ import annotations

import argparse
import bisect
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SPEEDS = ("0.1", "0.25", "0.5", "1", "2", "5", "10")


@dataclass
class Playback:
    """The replay position ``t`` (sim s, in [0, t_end]); ``advance`` moves it by wall time x speed
    while playing and stops at the end."""

    t_end: float
    t: float = 0.0
    playing: bool = False
    speed: float = 1.0
    t_start: float = 0.0
    """the first recorded time (> 0 for a recorder that joined a running fleet)"""

    def seek(self, t: float) -> float:
        """Jump to sim time t (clamped to [t_start, t_end]); returns the new position."""
        if not math.isfinite(t):
            raise ValueError(f"seek: time must be finite, got {t!r}")
        self.t = min(max(self.t_start, float(t)), self.t_end)
        return self.t

    def advance(self, dt_wall: float) -> float:
        """Move by dt_wall (s of wall time) x speed if playing; at t_end, stop."""
        if self.playing and dt_wall > 0:
            self.t = min(self.t_end, self.t + dt_wall * self.speed)
            if self.t >= self.t_end:
                self.playing = False
        return self.t


@dataclass
class Series:
    """Samples of one plotted signal family: t (K,), values (K, M)."""

    t: np.ndarray
    values: np.ndarray
    names: list[str] = field(default_factory=list)

    def window(self, *, t: float, width: float) -> tuple[np.ndarray, np.ndarray]:
        """The samples in [t - width, t]."""
        lo = int(np.searchsorted(self.t, t - width, side="left"))
        hi = int(np.searchsorted(self.t, t + 1e-9, side="right"))
        return self.t[lo:hi], self.values[lo:hi]


def _signals(rec, n: int) -> tuple[Series, Series]:
    """|e_i| and |tau_i| per vessel at the signals' instants (NaN where a vessel has none)."""
    per = [{r["t"]: r for r in rec.json(f"/vessel/{i + 1}/signals")} for i in range(n)]
    ts = np.array(sorted({t for p in per for t in p}), dtype=float)
    e = np.full((ts.size, n), np.nan)
    tau = np.full((ts.size, n), np.nan)
    for i, p in enumerate(per):
        for k, t in enumerate(ts):
            r = p.get(float(t))
            if r is not None:
                e[k, i], tau[k, i] = r["e_norm"], r["tau_norm"]
    names = [str(i + 1) for i in range(n)]
    return Series(ts, e, names), Series(ts, tau, names)


def _links(rec) -> tuple[Series, list[dict]]:
    """The delivered ratio per directed link (cumulative, as recorded) and the raw records."""
    recs = rec.json("/links")
    names = sorted({lk["link"] for r in recs for lk in r["links"]})
    ts = np.array([r["t"] for r in recs], dtype=float)
    vals = np.full((len(recs), max(1, len(names))), np.nan)
    for k, r in enumerate(recs):
        for lk in r["links"]:
            if lk["delivered_ratio"] is not None:
                vals[k, names.index(lk["link"])] = lk["delivered_ratio"]
    return Series(ts, vals, names or ["-"]), recs


class ReplayApp:
    """The replay of one recording: data, playback clock, and (once attached) scene and GUI."""

    def __init__(self, rec, *, window_s: float = 30.0) -> None:
        from fleet.apps.report import assemble

        self.rec = rec
        self.rr = assemble(rec)
        self.run = self.rr.run
        self.n = self.run.n
        self.h = self.run.h
        self.window_s = float(window_s)
        self.t0 = float(self.rr.t[0])
        self.playback = Playback(t_end=float(self.rr.t[-1]), t=self.t0, t_start=self.t0)
        self.e_series, self.tau_series = _signals(rec, self.n)
        self.link_series, self._link_recs = _links(rec)
        self._link_t = [r["t"] for r in self._link_recs]
        self._lock = threading.Lock()
        self._pending_seek: float | None = None
        self.server: Any = None
        self.scene: Any = None
        self._tick = 0
        self._last_slider: float | None = None

    # ---- pure
    def index_at(self, t: float) -> int:
        """The control step shown at sim time t: the newest at or before t."""
        return int(min(self.rr.t.size - 1, max(0, math.floor((t - self.t0) / self.h + 1e-9))))

    def frame_at(self, t: float):
        """The scene frame at sim time t (s): the recorded poses of the step at or before t."""
        from viewer.state import LinkHealth, SceneFrame

        k = self.index_at(t)
        tk = float(self.rr.t[k])
        links: dict[tuple[int, int], LinkHealth] = {}
        j = bisect.bisect_right(self._link_t, tk + 1e-9) - 1
        if j >= 0:
            for lk in self._link_recs[j]["links"]:
                a, b = (int(x) for x in lk["link"].split("->"))
                links[(a, b)] = LinkHealth(delivered_ratio=lk["delivered_ratio"], delay_ms=lk.get("delay_mean_ms"))
        ref = np.asarray(self.run.scenario.trajectory(tk)[0], dtype=float)
        return SceneFrame(t=tk, eta=self.rr.eta[k].copy(), status=["ok"] * self.n, offsets=self.run.offsets.copy(),
                          reference_mode=self.run.reference, ref=ref, links=links)

    # ---- server
    def attach(self, server: Any) -> None:
        """Build the scene and the GUI on a viser server."""
        from viewer.scene import FleetScene

        self.server = server
        sc = self.run.scenario
        lens = [float(np.linalg.norm(sc.delta[i - 1, j - 1, :3])) for i, j in sc.edges]
        spacing = float(np.median([x for x in lens if x > 0])) if any(x > 0 for x in lens) else 10.0
        self.scene = FleetScene(server, self.n, sc.edges, trajectory=sc.trajectory, spacing=spacing)
        g = server.gui
        self.slider = g.add_slider("time (s)", min=self.t0, max=max(self.playback.t_end, self.t0 + self.h),
                                   step=self.h, initial_value=self.t0)
        self.play = g.add_button("play / pause")
        self.speed = g.add_dropdown("speed", options=SPEEDS, initial_value="1")
        self.info = g.add_markdown("")

        @self.slider.on_update
        def _(_e) -> None:
            with self._lock:
                v = float(self.slider.value)
                if self._last_slider is None or abs(v - self._last_slider) > self.h / 2:
                    self._pending_seek = v

        @self.play.on_click
        def _(_e) -> None:
            with self._lock:
                self.playback.playing = not self.playback.playing
                if self.playback.playing and self.playback.t >= self.playback.t_end:
                    self.playback.seek(self.t0)

        @self.speed.on_update
        def _(_e) -> None:
            with self._lock:
                self.playback.speed = float(self.speed.value)

        @server.on_client_connect
        def _(client) -> None:  # noqa: ANN001 - viser callback
            try:
                self.scene.aim_camera(client)
            except Exception:  # noqa: BLE001
                pass

        self._init_plots(g)

    def _init_plots(self, g: Any) -> None:
        from viewer.gui import _hex
        from viewer.scene import vessel_colour

        x0 = np.zeros(1)
        vs = [{"label": "t (s)"}] + [{"label": f"{i}", "stroke": _hex(vessel_colour(i)), "width": 1.5}
                                     for i in range(1, self.n + 1)]
        sc = {"x": {"time": False}, "y": {"auto": True}}
        self.plot_e = g.add_uplot(tuple([x0] + [np.zeros(1)] * self.n), tuple(vs), title="|e_i| (consensus error)",
                                  scales=sc, aspect=1.8)
        self.plot_tau = g.add_uplot(tuple([x0] + [np.zeros(1)] * self.n), tuple(vs), title="|tau_i| (N, N m)",
                                    scales=sc, aspect=1.8)
        ls = [{"label": "t (s)"}] + [{"label": nm, "width": 1.5} for nm in self.link_series.names]
        self.plot_links = g.add_uplot(tuple([x0] + [np.zeros(1)] * len(self.link_series.names)), tuple(ls),
                                      title="delivered ratio per link",
                                      scales={"x": {"time": False}, "y": {"auto": False, "range": (0.0, 1.05)}},
                                      aspect=1.8)

    def _plots(self, t: float) -> None:
        for series, plot in ((self.e_series, self.plot_e), (self.tau_series, self.plot_tau),
                             (self.link_series, self.plot_links)):
            ts, vals = series.window(t=t, width=self.window_s)
            if ts.size == 0:
                ts, vals = np.zeros(1), np.full((1, series.values.shape[1]), np.nan)
            plot.data = tuple([ts] + list(vals.T))

    def seek(self, t: float) -> None:
        """Jump to sim time t (as the slider does)."""
        with self._lock:
            self._pending_seek = float(t)

    def step(self, dt_wall: float) -> None:
        """One update: apply a seek or advance the playback, then draw the frame of the new time."""
        with self._lock:
            if self.server is not None and self._pending_seek is None and self._last_slider is not None:
                # a scrub whose on_update has not run yet (viser runs it later, in a thread pool;
                # by then our next write below would have replaced the browser's value: lost)
                v = float(self.slider.value)
                if abs(v - self._last_slider) > self.h / 2:
                    self._pending_seek = v
            if self._pending_seek is not None:
                self.playback.seek(self._pending_seek)
                self._pending_seek = None
            t = self.playback.advance(dt_wall)
            playing = self.playback.playing
        if self.server is None:
            return
        fr = self.frame_at(t)
        self._tick += 1
        self.scene.update(fr)
        clients = list(self.server.get_clients().values())
        if clients and self._tick % 2 == 0:
            self.scene.follow_camera(clients, fr.eta)
        # the slider shows the time of the step the scene shows (the newest at or before t), not t
        # rounded: t = 2.046 showed 2.05 beside step 204's poses (2.04)
        # (written only when it changes: a paused replay never overwrites a scrub in flight)
        with self._lock:
            moved, self._last_slider = fr.t != self._last_slider, fr.t
        if moved:
            self.slider.value = fr.t
        if self._tick % 2 == 0 or not playing:
            self._plots(fr.t)
            k = self.index_at(t)
            self.info.content = (f"**{self.rec.path.name}**: t = {fr.t:.3f} s (step {k} of {self.rr.t.size}), "
                                 f"{'playing' if playing else 'paused'} x{self.playback.speed:g}"
                                 + ("" if self.rec.complete else " (partial recording)"))

    def run_loop(self, stop: threading.Event, *, rate_hz: float = 20.0) -> None:
        period = 1.0 / rate_hz
        last = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            try:
                self.step(now - last)
            except Exception as exc:  # noqa: BLE001 - a drawing error must not kill the replay
                print(f"fleet replay: update error: {exc!r}", file=sys.stderr)
            last = now
            stop.wait(max(0.0, period - (time.monotonic() - now)))


def main(argv: list[str] | None = None) -> int:
    from fleet.transport.options import port_value
    from fleet.run.recording import RecordingError, read_recording
    from viewer.lighting import add_environment_arg, configure_environment

    p = argparse.ArgumentParser(prog="fleet replay", description="Replay a recording in the viewer (scrub, play, speed).")
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--port", type=port_value, default=8080, help="viser port (default 8080)")
    p.add_argument("--host", default="127.0.0.1", help="viser host (default 127.0.0.1: this machine only)")
    p.add_argument("--partial", action="store_true", help="replay an unfinalised (killed) recording")
    p.add_argument("--window", type=float, default=30.0, help="seconds of the plots (default 30)")
    add_environment_arg(p)
    args = p.parse_args(argv)
    try:
        app = ReplayApp(read_recording(args.file, partial=args.partial), window_s=args.window)
    except RecordingError as exc:
        print(f"fleet replay: {exc}", file=sys.stderr)
        return 1
    import signal

    import viser

    server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    configure_environment(server, environment=args.environment)
    app.attach(server)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    print(f"fleet replay: {args.file} ({app.playback.t_end:.2f} s) at http://{args.host}:{args.port}", flush=True)
    try:
        app.run_loop(stop)
    finally:
        server.stop()
    return 0
