"""The viser GUI of the viewer: formation editor, link controls, plant commands, run info, plots.

GUI state lives on the server and is shared by every browser (a reconnecting browser gets the
current values). Callbacks run on viser's thread pool: they only read the inputs, call the
:class:`viewer.app.ViewerNode` handlers (which validate and publish) and show the result; anything
that touches the scene (the slot gizmo, visibility toggles) is requested through flags that the
update loop applies in :meth:`FleetGui.refresh`.

Typing into a viser number input fires one update per intermediate value, so nothing is sent
while typing: every group of inputs has its own Apply button.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np

from viewer import validate as V
from viewer.scene import vessel_colour

if TYPE_CHECKING:  # pragma: no cover
    from viewer.app import ViewerNode

__all__ = ["FleetGui", "LABELS"]

#: labels of the inputs (also what the browser tests look for)
LABELS = dict(
    edge="Edge",
    dx="Delta x (m)",
    dy="Delta y (m)",
    dz="Delta z (m)",
    apply_delta="Apply Delta",
    preset="Preset",
    spacing="Spacing (m)",
    apply_preset="Apply preset",
    drag_slot="Drag slot",
    link="Link",
    delay="Delay (ms)",
    jitter="Jitter (ms)",
    loss="Loss (%)",
    cut="Cut link",
    acoustic="Acoustic",
    acoustic_words="Acoustic words",
    show_range="Show acoustic range",
    apply_link="Apply link",
    disturbance="Disturbance",
    amplitude="Amplitude (N)",
    apply_disturbance="Apply disturbance",
    sigma="Noise sigma",
    apply_noise="Apply noise",
    pause="Pause",
    resume="Resume",
    reset="Reset",
    follow="Follow fleet",
)

_PLOT_EVERY = 10  # loop ticks between plot samples (0.5 s at 20 Hz)
_TEXT_EVERY = 5  # loop ticks between text refreshes


def _hex(rgb) -> str:
    return "#%02x%02x%02x" % tuple(int(c) for c in rgb)


def _ok(msg: str) -> str:
    return f"<span style='color:#1a7f37'>&#10003; {msg}</span>"


def _err(msg: str) -> str:
    return f"<span style='color:#cf222e'>&#10007; {msg}</span>"


class FleetGui:
    def __init__(self, server: Any, node: "ViewerNode", *, spacing: float = 10.0) -> None:
        self.server = server
        self.node = node
        self._lock = threading.Lock()
        self._gizmo_request: int | None = None  # vessel whose slot the gizmo should hold (0: none)
        self._gizmo_vessel = 0
        self._dragging = False
        self._last_texts: dict[str, str] = {}
        n, edges = node.n, node.edges
        gui = server.gui
        self.edge_labels = [V.edge_label(i, j) for i, j in edges] or ["-"]

        with gui.add_folder("Formation", expand_by_default=True):
            self.formation_md = gui.add_markdown("**formation:** waiting for the fleet")
            self.edge = gui.add_dropdown(LABELS["edge"], options=self.edge_labels, initial_value=self.edge_labels[0])
            self.dx = gui.add_number(LABELS["dx"], 0.0, step=0.01)
            self.dy = gui.add_number(LABELS["dy"], 0.0, step=0.01)
            self.dz = gui.add_number(LABELS["dz"], 0.0, step=0.01)
            self.apply_delta = gui.add_button(LABELS["apply_delta"], hint="Delta_ij = eta_i - eta_j (m); Delta_ji = -Delta_ij")
            self.formation_msg = gui.add_markdown(" ")
            self.preset = gui.add_dropdown(LABELS["preset"], options=V.PRESETS, initial_value="square")
            self.spacing = gui.add_slider(LABELS["spacing"], min=1.0, max=50.0, step=0.5, initial_value=float(min(50.0, max(1.0, round(spacing * 2) / 2))))
            self.apply_preset = gui.add_button(LABELS["apply_preset"])
            self.drag_slot = gui.add_dropdown(
                LABELS["drag_slot"], options=["none"] + [str(i) for i in range(1, n + 1)], initial_value="none",
                hint="show a gizmo on a vessel's slot (ghost); drag it to change the Delta_ij of its edges",
            )
        with gui.add_folder("Links", expand_by_default=True):
            self.link_names = node.link_names
            self.link = gui.add_dropdown(LABELS["link"], options=self.link_names, initial_value=self.link_names[0])
            self.delay = gui.add_number(LABELS["delay"], 0.0, step=0.1)
            self.jitter = gui.add_number(LABELS["jitter"], 0.0, step=0.1)
            self.loss = gui.add_number(LABELS["loss"], 0.0, step=0.1)
            self.cut = gui.add_checkbox(LABELS["cut"], False)
            self.acoustic = gui.add_checkbox(LABELS["acoustic"], False,
                                             hint="an underwater acoustic modem: delay, loss follow the true range")
            self.acoustic_words = gui.add_text(LABELS["acoustic_words"], "",
                                               hint="e.g. sl 130dB nl 70dB modulation fsk range 1km (README)")
            self.apply_link = gui.add_button(LABELS["apply_link"])
            self.link_msg = gui.add_markdown(" ")
            self.link_table = gui.add_markdown("*no link statistics yet*")
        with gui.add_folder("Plant", expand_by_default=False):
            self.disturbance = gui.add_checkbox(LABELS["disturbance"], False)
            self.amplitude = gui.add_number(LABELS["amplitude"], 110.0, step=0.1)
            self.apply_disturbance = gui.add_button(LABELS["apply_disturbance"])
            self.sigma = gui.add_number(LABELS["sigma"], 0.0, step=0.01)
            self.apply_noise = gui.add_button(LABELS["apply_noise"])
            self.pause_btn = gui.add_button(LABELS["pause"])
            self.resume_btn = gui.add_button(LABELS["resume"])
            self.reset_btn = gui.add_button(LABELS["reset"], color="red")
            self.plant_msg = gui.add_markdown(" ")
        with gui.add_folder("Run info", expand_by_default=True):
            self.info_md = gui.add_markdown("*waiting for the clock*")
        with gui.add_folder("Plots", expand_by_default=False):
            self._init_plots(gui, n)
        with gui.add_folder("View", expand_by_default=False):
            self.follow = gui.add_checkbox(LABELS["follow"], True)
            self.show_trails = gui.add_checkbox("Show trails", bool(getattr(node, "trails", True)))
            self.show_slots = gui.add_checkbox("Show slots", True)
            self.show_links = gui.add_checkbox("Show links", True)
            self.show_range = gui.add_checkbox(LABELS["show_range"], False,
                                               hint="each vessel's acoustic range (edges coloured by delivery probability)")
            self.show_axes = gui.add_checkbox("Show body axes", True)
            self.aim = gui.add_button("Reset camera")
        self._fill_delta_fields()
        self._fill_link_fields()
        self._wire()

    # ---------------------------------------------------------------- plots

    def _init_plots(self, gui: Any, n: int) -> None:
        self._plot_t: deque[float] = deque()
        self._plot_e: deque[np.ndarray] = deque()
        self._plot_tau: deque[np.ndarray] = deque()
        self._plot_links: deque[np.ndarray] = deque()
        names = self.node.link_names[1:]
        self._plot_link_names = [x for x in names if "<->" not in x]
        x0 = np.zeros(1)
        agent_series = [{"label": "t (s)"}] + [
            {"label": f"{i}", "stroke": _hex(vessel_colour(i)), "width": 1.5} for i in range(1, n + 1)
        ]
        scales = {"x": {"time": False}, "y": {"auto": True}}
        self.plot_e = gui.add_uplot(
            tuple([x0] + [np.zeros(1)] * n), tuple(agent_series), title="|e_i| (consensus error)",
            scales=scales, aspect=1.8,
        )
        self.plot_tau = gui.add_uplot(
            tuple([x0] + [np.zeros(1)] * n), tuple(agent_series), title="|tau_i| (N, N m)",
            scales=scales, aspect=1.8,
        )
        ln = max(1, len(self._plot_link_names))
        palette = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22"]
        link_series = [{"label": "t (s)"}] + [
            {"label": name, "stroke": palette[k % len(palette)], "width": 1.5}
            for k, name in enumerate(self._plot_link_names or ["-"])
        ]
        self.plot_links = gui.add_uplot(
            tuple([x0] + [np.zeros(1)] * ln), tuple(link_series), title="delivered ratio per link",
            scales={"x": {"time": False}, "y": {"auto": False, "range": (0.0, 1.05)}}, aspect=1.8,
        )

    def _sample_plots(self, t: float) -> None:
        node = self.node
        n = node.n
        if self._plot_t and t + 1e-9 < self._plot_t[-1]:
            for dq in (self._plot_t, self._plot_e, self._plot_tau, self._plot_links):
                dq.clear()  # the plant was reset
        if self._plot_t and t <= self._plot_t[-1]:
            return
        e = np.full(n, np.nan)
        tau = np.full(n, np.nan)
        with node._lock:
            for i in range(1, n + 1):
                v = node.vessels.get(i)
                if v is not None and v.tel is not None:
                    e[i - 1] = float(np.linalg.norm(v.tel.e))
                    tau[i - 1] = float(np.linalg.norm(v.tel.tau))
            ratios = np.array(
                [
                    (node.links[nm].ratio() if nm in node.links and node.links[nm].ratio() is not None else np.nan)
                    for nm in self._plot_link_names
                ]
                or [np.nan]
            )
        self._plot_t.append(t)
        self._plot_e.append(e)
        self._plot_tau.append(tau)
        self._plot_links.append(ratios)
        while self._plot_t and t - self._plot_t[0] > node.plot_window_s:
            for dq in (self._plot_t, self._plot_e, self._plot_tau, self._plot_links):
                dq.popleft()
        ts = np.array(self._plot_t)
        self.plot_e.data = tuple([ts] + list(np.array(self._plot_e).T))
        self.plot_tau.data = tuple([ts] + list(np.array(self._plot_tau).T))
        self.plot_links.data = tuple([ts] + list(np.array(self._plot_links).T))

    # ---------------------------------------------------------------- wiring

    def _selected_edge(self) -> tuple[int, int] | None:
        try:
            return V.parse_edge_label(self.edge.value)
        except V.InputError:
            return None

    def _fill_delta_fields(self) -> None:
        e = self._selected_edge()
        node = self.node
        if e is None or node.delta is None:
            return
        with node._lock:
            d = node.delta[e[0] - 1, e[1] - 1, :3].copy()
        self.dx.value, self.dy.value, self.dz.value = (round(float(x), 6) for x in d)

    def _fill_link_fields(self) -> None:
        f = self.node.link_fields(self.link.value)
        if f is None:
            return
        delay, jitter, loss, cut = f
        self.delay.value, self.jitter.value = round(delay, 6), round(jitter, 6)
        self.loss.value, self.cut.value = round(loss, 6), cut
        words = self.node.link_acoustic_words(self.link.value)
        self.acoustic.value = words is not None
        self.acoustic_words.value = words or ""

    @staticmethod
    def _show(md: Any, res) -> None:
        md.content = _ok(res.message) if res.ok else _err(res.message)

    def _wire(self) -> None:
        node = self.node

        @self.edge.on_update
        def _(_e) -> None:
            self._fill_delta_fields()

        @self.apply_delta.on_click
        def _(_e) -> None:
            e = self._selected_edge()
            if e is None:
                return
            res = node.on_formation_apply(e[0], e[1], (self.dx.value, self.dy.value, self.dz.value))
            self._show(self.formation_msg, res)

        @self.apply_preset.on_click
        def _(_e) -> None:
            res = node.on_preset(self.preset.value, self.spacing.value)
            self._show(self.formation_msg, res)
            self._fill_delta_fields()

        @self.drag_slot.on_update
        def _(_e) -> None:
            v = self.drag_slot.value
            with self._lock:
                self._gizmo_request = 0 if v == "none" else int(v)

        @self.link.on_update
        def _(_e) -> None:
            self._fill_link_fields()

        @self.apply_link.on_click
        def _(_e) -> None:
            res = node.on_link_apply(
                self.link.value, delay_ms=self.delay.value, jitter_ms=self.jitter.value,
                loss_pct=self.loss.value, cut=self.cut.value,
                acoustic=self.acoustic_words.value if self.acoustic.value else None,
            )
            self._show(self.link_msg, res)

        @self.apply_disturbance.on_click
        def _(_e) -> None:
            res = node.on_command("set_disturbance", enabled=bool(self.disturbance.value), amplitude=self.amplitude.value)
            self._show(self.plant_msg, res)

        @self.apply_noise.on_click
        def _(_e) -> None:
            self._show(self.plant_msg, node.on_command("set_noise", sigma=self.sigma.value))

        for btn, name in ((self.pause_btn, "pause"), (self.resume_btn, "resume"), (self.reset_btn, "reset")):
            def make(nm):
                def cb(_e) -> None:
                    self._show(self.plant_msg, node.on_command(nm))
                return cb
            btn.on_click(make(name))

        @self.aim.on_click
        def _(e) -> None:
            if e.client is not None and node.scene is not None:
                node.scene.aim_camera(e.client)

        gizmo = node.scene.gizmo if node.scene is not None else None
        if gizmo is not None:
            @gizmo.on_update
            def _(event) -> None:
                phase = getattr(event, "phase", "end")
                if phase == "start":
                    self._dragging = True
                    return
                if phase != "end":
                    return
                self._dragging = False
                vessel = self._gizmo_vessel
                if vessel <= 0:
                    return
                pos = tuple(float(x) for x in gizmo.position)
                res = node.on_slot_move(vessel, pos)
                self._show(self.formation_msg, res)
                self._fill_delta_fields()

    # ---------------------------------------------------------------- refresh (loop thread)

    def _set_md(self, key: str, handle: Any, text: str) -> None:
        if self._last_texts.get(key) != text:
            handle.content = text
            self._last_texts[key] = text

    def refresh(self, tick: int, frame) -> None:
        node = self.node
        scene = node.scene
        # visibility toggles and the gizmo (scene nodes: applied here, in the loop)
        if scene is not None:
            scene.follow = bool(self.follow.value)
            scene.show_trails = bool(self.show_trails.value)
            scene.show_slots = bool(self.show_slots.value)
            scene.show_links = bool(self.show_links.value)
            scene.show_range = bool(self.show_range.value)
            scene.show_axes = bool(self.show_axes.value)
            with self._lock:
                req, self._gizmo_request = self._gizmo_request, None
            formation_changed = node._formation_changed
            if req is not None:
                self._gizmo_vessel = req
            if (req is not None or formation_changed) and not self._dragging:
                k = self._gizmo_vessel
                if k > 0:
                    scene.gizmo.position = tuple(float(x) for x in node.offsets[k - 1, :3])
                scene.gizmo.visible = k > 0
        if node._formation_changed:
            node._formation_changed = False
            self._fill_delta_fields()
        if tick % _TEXT_EVERY == 0:
            self._set_md("formation", self.formation_md, f"**formation:** {node.formation_text()}")
            st = node.status
            if st.get("links"):
                text = st["links"]
                self._set_md("links", self.link_msg, _err(text) if "refused" in text else _ok(text))
            self._set_md("table", self.link_table, self._link_table())
            self._set_md("info", self.info_md, self._info())
        if tick % _PLOT_EVERY == 0:
            self._sample_plots(frame.t)

    def _link_table(self) -> str:
        node = self.node
        with node._lock:
            if not node.links:
                return "*no link statistics yet*"
            rows = ["| link | deliv. | dropped | delay ms | |", "|---|---:|---:|---:|---|"]
            health = node.link_health()
            for name in sorted(node.links, key=lambda s: tuple(int(x) for x in s.split("->"))):
                w = node.links[name]
                st = w.last
                r = w.ratio()
                a, b = (int(x) for x in name.split("->"))
                lh = health.get((a, b))
                cut = lh.cut if lh is not None else False
                delay = "-" if st is None or st.delay_mean_ms is None else f"{st.delay_mean_ms:.1f}"
                flag = "**cut**" if cut else ""
                if not cut and lh is not None and lh.p_deliver is not None and lh.snr_db is not None:
                    flag = f"SNR {lh.snr_db:.1f} dB, p {100 * lh.p_deliver:.0f}%"
                rows.append(
                    f"| {name} | {'-' if r is None else f'{100 * r:.0f}%'} | {0 if st is None else st.dropped} | {delay} | {flag} |"
                )
            spec = node.link_spec_text.strip()
            if spec in ("", "*:", "*: clear"):
                spec = "all links ideal"
        return "\n".join(rows) + f"\n\nnetem spec: `{spec}`"

    def _info(self) -> str:
        node = self.node
        with node._lock:
            c = node.clock_msg
            lines = []
            if c is None:
                lines.append("*no clock yet*")
            else:
                rtf = "-" if node.rtf is None else f"{node.rtf:.2f}x"
                paused = " **(paused)**" if c.paused else ""
                lines.append(f"mode **{c.mode}**, t = **{c.t:.2f} s**, step {c.step}, real-time factor {rtf}{paused}")
            se = node.shape_error()
            if se is not None:
                lines.append(f"shape error (RMS over edges) **{se:.3f}**")
            lines.append("")
            lines.append("| agent | state | law | \\|e\\| | ver. | jitter ms | drops |")
            lines.append("|---|---|---|---:|---:|---:|---:|")
            for i in range(1, node.n + 1):
                v = node.vessels.get(i)
                st = node.vessel_status(i)
                tel = v.tel if v is not None else None
                if tel is None:
                    lines.append(f"| {i} | {st} | - | - | - | - | - |")
                    continue
                jit = "-" if tel.period_jitter_ms is None else f"{tel.period_jitter_ms:.2f}"
                lines.append(
                    f"| {i} | {st} | {tel.controller or '-'} | {np.linalg.norm(tel.e):.3f} | "
                    f"{tel.formation_version} | {jit} | {tel.dropped} |"
                )
            dropped = sum(d.dropped for d in node._dec.values())
            link_drops = sum((w.last.dropped if w.last is not None else 0) for w in node.links.values())
            lines.append("")
            lines.append(f"link drops (netem) {link_drops}; malformed messages dropped by the viewer {dropped}")
        return "\n".join(lines)
