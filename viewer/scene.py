"""The viser 3D scene of the fleet: hulls, labels, body axes, trails, reference, slots, links.

World frame = the fleet's earth frame, north-east-down (x north, y east, z down, metres); the
scene's up direction is -z so depth grows downwards on screen. A vessel's body frame is x forward,
y starboard, z down (Fossen), its attitude the zyx Euler angles (phi, theta, psi) of eta.

Only the viewer's update loop calls :meth:`FleetScene.update` (it owns the scene); every frame
is sent inside one ``server.atomic()`` block.

One consistent frame, also in a slow browser: each vessel is a frame node ``/fleet/vessel/<i>``
(its body axes) whose hull, fins and label are children, and per frame only that node's pose
(position, wxyz) is sent. viser's client applies pose updates to the three.js objects in its render
loop, but prop updates (e.g. the instance positions of a batched mesh) through a React re-render,
which a starved browser runs seconds late: with batched hulls and pose-positioned labels a busy
page drew each label metres ahead of its hull. Now hull, fins, axes and label move together by
construction, and the page shows the newest pose it has (the server's buffer coalesces unsent
updates per node and property, so a slow client skips frames instead of queueing them). The ghost
slots are one batched mesh under the slot frame ``/fleet/slots/frame`` (moved by its pose), with the
offsets h_i as instance positions, re-sent only when the formation or the reference attitude
changes. Links and trails are one line-segment node each (props: they may lag a slow page).
Pure helpers (:func:`quat_wxyz_zyx`, :func:`link_colour`, :func:`hull_mesh`, ...) are importable
without a server.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np
import trimesh

from fleet.transport import keys
from viewer.state import LinkHealth, SceneFrame, VesselStatus  # (defined with the state model)

__all__ = [
    "VesselStatus",
    "LinkHealth",
    "SceneFrame",
    "FleetScene",
    "quat_wxyz_zyx",
    "quats_wxyz_zyx",
    "link_colour",
    "delivery_colour",
    "range_circles",
    "hull_mesh",
    "fin_mesh",
    "vessel_colour",
    "GREY",
]

#: colour of a dead or silent vessel
GREY = (128, 132, 140)
CUT_RED = (235, 40, 40)
UNKNOWN_LINK = (150, 160, 175)
PALETTE = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (23, 190, 207), (188, 189, 34), (127, 127, 127),
)
FIN_COLOUR = (70, 74, 84)
HULL_MATERIAL = "toon5"



def vessel_colour(vessel: int) -> tuple[int, int, int]:
    """Colour of vessel i (1-based); vessel 10 is not grey like the dead ones (skip index 9)."""
    pal = PALETTE[:9] + PALETTE[10:]
    return pal[(vessel - 1) % len(pal)]


# ------------------------------------------------------------------------------ geometry


def quat_wxyz_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of R = Rz(psi) Ry(theta) Rx(phi) (earth from body)."""
    return quats_wxyz_zyx(np.array([[phi, theta, psi]]))[0]


def quats_wxyz_zyx(att: np.ndarray) -> np.ndarray:
    """Vectorised :func:`quat_wxyz_zyx`: att (N x 3) of (phi, theta, psi) -> (N x 4)."""
    a = np.asarray(att, dtype=float) * 0.5
    cr, sr = np.cos(a[:, 0]), np.sin(a[:, 0])
    cp, sp = np.cos(a[:, 1]), np.sin(a[:, 1])
    cy, sy = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=1,
    )


def _to_x(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Rotate a z-axis primitive so that its axis is +x."""
    mesh.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    return mesh


def hull_mesh(length: float = 2.0) -> trimesh.Trimesh:
    """A torpedo-shaped AUV hull along body +x (nose forward), centred at the origin.

    Cylinder body, rounded nose cone, tapered tail cone; ``length`` overall (m)."""
    r = 0.085 * length
    body_len = 0.6 * length
    body = _to_x(trimesh.creation.cylinder(radius=r, height=body_len, sections=24))
    # nose: a half ellipsoid (sphere scaled along x)
    nose = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    nose.vertices = nose.vertices[:, :] * [0.22 * length, r, r]
    keep = nose.vertices[:, 0] >= -1e-9
    nose.update_vertices(keep)
    nose.apply_translation([body_len / 2, 0, 0])
    # tail: a cone pointing backwards
    tail = trimesh.creation.cone(radius=r, height=0.18 * length, sections=24)
    tail.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, [0, 1, 0]))
    tail.apply_translation([-body_len / 2, 0, 0])
    mesh = trimesh.util.concatenate([body, nose, tail])
    return mesh


def fin_mesh(length: float = 2.0) -> trimesh.Trimesh:
    """Cruciform tail fins and a small sail on top (body -z is up), same frame as the hull."""
    r = 0.085 * length
    x_tail = -0.3 * length - 0.05 * length
    chord, span, thick = 0.16 * length, 0.16 * length, 0.012 * length
    parts = []
    for axis in (1, 2):  # y fins and z fins
        for sign in (-1, 1):
            ext = [chord, thick, thick]
            ext[axis] = span
            b = trimesh.creation.box(extents=ext)
            off = [x_tail, 0.0, 0.0]
            off[axis] = sign * (r * 0.6 + span / 2)
            b.apply_translation(off)
            parts.append(b)
    sail = trimesh.creation.box(extents=[0.14 * length, thick * 1.5, 0.09 * length])
    sail.apply_translation([0.12 * length, 0, -(r + 0.04 * length)])  # on top (z up is -z)
    parts.append(sail)
    return trimesh.util.concatenate(parts)


def link_colour(delivered_ratio: float | None, delay_ms: float | None, *, cut: bool = False) -> tuple[int, int, int]:
    """Link health colour: green (all delivered, small delay) -> yellow -> red (lossy or slow).

    ``None`` (no statistics yet) is a neutral grey-blue; a cut link is red."""
    if cut:
        return CUT_RED
    if delivered_ratio is None:
        return UNKNOWN_LINK
    r = min(1.0, max(0.0, float(delivered_ratio)))
    loss_badness = min(1.0, (1.0 - r) / 0.5)  # 50 % loss or worse: fully bad
    d = 0.0 if delay_ms is None else max(0.0, float(delay_ms))
    delay_badness = min(1.0, d / 200.0)  # 200 ms or more: fully bad
    bad = max(loss_badness, delay_badness)
    # green (40, 200, 80) -> yellow (240, 200, 40) -> red (230, 60, 40)
    if bad < 0.5:
        f = bad / 0.5
        c = (40 + f * 200, 200, 80 - f * 40)
    else:
        f = (bad - 0.5) / 0.5
        c = (240 - f * 10, 200 - f * 140, 40)
    return tuple(int(round(x)) for x in c)  # type: ignore[return-value]


def delivery_colour(p_deliver: float) -> tuple[int, int, int]:
    """Acoustic link colour from its delivery probability at the current range: green (1) -> yellow
    (0.5) -> red (0), the same ramp as :func:`link_colour`."""
    p = min(1.0, max(0.0, float(p_deliver))) if math.isfinite(p_deliver) else 0.0
    return link_colour(1.0 - 0.5 * (1.0 - p), None)


def range_circles(centres: np.ndarray, radii: Sequence[float | None], *, segments: int = 48) -> np.ndarray:
    """Line segments (K x 2 x 3) of a horizontal circle of radius ``radii[k]`` (m) around each centre
    (N x 3); ``None``, non-finite or non-positive radii (and non-finite centres) draw nothing."""
    a = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    out = []
    for c, r in zip(np.asarray(centres, dtype=float), radii):
        if r is None or not (math.isfinite(r) and r > 0) or not np.all(np.isfinite(c)):
            continue
        p = c[None, :] + r * ring
        out.append(np.stack([p[:-1], p[1:]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2, 3))


def _dashes(p0: np.ndarray, p1: np.ndarray, dash: float = 0.6, gap: float = 0.5) -> np.ndarray:
    """Segments (K x 2 x 3) of a dashed line from p0 to p1."""
    v = p1 - p0
    length = float(np.linalg.norm(v))
    if length < 1e-9:
        return np.zeros((0, 2, 3))
    u = v / length
    starts = np.arange(0.0, length, dash + gap)
    ends = np.minimum(starts + dash, length)
    return np.stack([p0 + starts[:, None] * u, p0 + ends[:, None] * u], axis=1)


# ------------------------------------------------------------------------------ the scene


class FleetScene:
    """The fleet's scene nodes on a viser server (see the module docstring)."""

    def __init__(
        self,
        server,
        n: int,
        edges: Sequence[tuple[int, int]],
        *,
        hull_length: float = 2.5,
        trail_seconds: float = 20.0,
        trail_dt: float = 0.1,
        spacing: float = 10.0,
        trajectory: Callable[[float], np.ndarray] | None = None,
    ) -> None:
        self.server = server
        self.n = int(n)
        self.edges = [tuple(e) for e in edges]  # undirected, 1-based (i < j)
        self.trail_seconds = float(trail_seconds)
        self.trail_dt = float(trail_dt)
        self.trajectory = trajectory
        self.hull_length = hull_length
        self.follow = True
        self.show_trails = True
        self.show_slots = True
        self.show_links = True
        self.show_range = False
        self.show_axes = True
        self._vis_cache: dict[int, bool] = {}
        self.anchor: np.ndarray | None = None
        self._aimed: set[int] = set()
        self.view_distance = max(14.0, 1.7 * float(spacing))
        self._trails: list[deque[tuple[float, np.ndarray]]] = [deque() for _ in range(self.n)]
        self._last_t: float | None = None
        self._last_trail_send = -math.inf
        self._last_ref_send = -math.inf
        self._last_centroid: np.ndarray | None = None
        self._labels_text = [""] * self.n
        self._status = ["unknown"] * self.n
        self._axes_shown = True
        self._frame_count = 0
        self._build(spacing)

    # ---------------------------------------------------------------- creation

    def _build(self, spacing: float) -> None:
        sc = self.server.scene
        n = self.n
        sc.set_up_direction("-z")
        sc.configure_default_lights(enabled=True, cast_shadow=False)
        # everything of the fleet hangs under /fleet, shifted by -centroid to follow the fleet
        self.root = sc.add_frame("/fleet", show_axes=False)
        off = self._default_offset_for(spacing)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self.server.initial_camera.position = tuple(off)
        self.server.initial_camera.up = (0.0, 0.0, -1.0)
        L = self.hull_length
        hull, fins = hull_mesh(L), fin_mesh(L)
        ident = np.tile([[1.0, 0.0, 0.0, 0.0]], (n, 1))
        colours = np.array([vessel_colour(i + 1) for i in range(n)], dtype=np.uint8)
        self._colours = colours
        self.vessel_frames = []
        self.hull_meshes = []
        self.labels = []
        for i in range(1, n + 1):
            base = keys.scene_name(i)
            self.vessel_frames.append(sc.add_frame(
                base, show_axes=True, axes_length=0.55 * L, axes_radius=0.02 * L, origin_radius=0.001,
                position=(0.0, 0.0, 1e4),
            ))
            self.hull_meshes.append(sc.add_mesh_simple(
                f"{base}/hull", hull.vertices, hull.faces, color=vessel_colour(i), material=HULL_MATERIAL,
                flat_shading=False, cast_shadow=False, receive_shadow=False,
            ))
            sc.add_mesh_simple(f"{base}/fins", fins.vertices, fins.faces, color=FIN_COLOUR,
                               cast_shadow=False, receive_shadow=False)
            self.labels.append(sc.add_label(
                f"{base}/label", f"{i}", position=(0.0, 0.0, -0.35 * L),
                font_size_mode="screen", font_screen_scale=1.1, anchor="bottom-center",
            ))
        self.slot_frame = sc.add_frame("/fleet/slots/frame", show_axes=False, position=(0.0, 0.0, 1e4))
        self.ghosts = sc.add_batched_meshes_simple(
            "/fleet/slots/frame/ghosts", hull.vertices, hull.faces, batched_wxyzs=ident,
            batched_positions=np.zeros((n, 3)), batched_colors=colours, opacity=0.28, lod="off",
            cast_shadow=False, receive_shadow=False,
        )
        self._ghost_key: tuple[bytes, bytes] | None = None
        self._labels_text = [f"{i}" for i in range(1, n + 1)]
        empty = np.zeros((1, 2, 3), dtype=np.float32)
        self.links = sc.add_line_segments("/fleet/links/health", empty, (0, 0, 0), thickness=0.09)
        self.links_cut = sc.add_line_segments("/fleet/links/cut", empty, CUT_RED, thickness=0.12)
        self.links_cut.visible = False
        self.trails = sc.add_line_segments("/fleet/trails", empty, (0, 0, 0), thickness=0.05)
        self.trails.visible = False
        self.range_rings = sc.add_line_segments("/fleet/links/range", empty, (70, 130, 200), thickness=0.05)
        self.range_rings.visible = False
        self._range_key: bytes | None = None
        self.ref_path = sc.add_line_segments("/fleet/foundation/reference/path", empty, (90, 90, 110), thickness=0.06)
        self.ref_path.visible = False
        self.ref_point = sc.add_icosphere(
            "/fleet/foundation/reference/point", radius=0.25, color=(60, 60, 70), position=(0.0, 0.0, 1e4)
        )
        self.gizmo = sc.add_transform_controls(
            "/fleet/slots/frame/gizmo", scale=2.5, disable_rotations=True, depth_test=False,
            visible=False,
        )
        self._grid_section = self._nice(spacing)
        gs = self._grid_section
        self.grid = sc.add_grid(
            "/fleet/grid", width=16 * gs, height=16 * gs, plane="xy", cell_size=gs / 2, section_size=gs,
            cell_color=(205, 215, 228), section_color=(120, 140, 170), cell_thickness=0.8,
            section_thickness=1.2, position=(0.0, 0.0, 0.0), fade_distance=14 * gs, fade_from="origin",
            plane_color=(200, 215, 232), plane_opacity=0.25, shadow_opacity=0.0,
        )
        self._set_background()

    def _set_background(self) -> None:
        """A light sea-blue vertical gradient behind the scene (screen space)."""
        h = 64
        top = np.array([246, 250, 253], dtype=float)
        bottom = np.array([196, 218, 236], dtype=float)
        f = np.linspace(0.0, 1.0, h)[:, None]
        col = (top * (1 - f) + bottom * f).astype(np.uint8)
        img = np.repeat(col[:, None, :], 4, axis=1)
        try:
            self.server.scene.set_background_image(img, format="png")
        except Exception:  # noqa: BLE001 - cosmetic
            pass

    @staticmethod
    def _nice(x: float) -> float:
        """1, 2 or 5 times a power of ten, close to x (grid section size)."""
        x = max(float(x), 1e-3)
        e = 10.0 ** math.floor(math.log10(x))
        for m in (1.0, 2.0, 5.0, 10.0):
            if x <= m * e * 1.5:
                return m * e
        return 10.0 * e

    # ---------------------------------------------------------------- per frame

    def _vis(self, handle, flag: bool) -> None:
        """Set a node's visibility only when it changes (each assignment is a message)."""
        flag = bool(flag)
        if self._vis_cache.get(id(handle)) != flag:
            handle.visible = flag
            self._vis_cache[id(handle)] = flag

    def reset_trails(self) -> None:
        for tr in self._trails:
            tr.clear()

    def centroid(self, eta: np.ndarray, status: Sequence[VesselStatus] | None = None) -> np.ndarray | None:
        pos = np.asarray(eta)[:, :3]
        ok = np.all(np.isfinite(pos), axis=1)
        if not ok.any():
            return None
        return pos[ok].mean(axis=0)

    def collect(self, frame: SceneFrame) -> None:
        """Keep the frame's history (trails, sim-time sampled; a time going back clears them)
        without drawing: the viewer calls this while no browser is connected and the states still come."""
        eta = np.asarray(frame.eta, dtype=float)
        known = np.all(np.isfinite(eta), axis=1)
        if self._last_t is not None and frame.t + 1e-9 < self._last_t:
            self.reset_trails()  # reset of the plant: time went back
        self._last_t = frame.t
        for k in range(self.n):
            if known[k]:
                tr = self._trails[k]
                if not tr or frame.t - tr[-1][0] >= self.trail_dt:
                    tr.append((frame.t, eta[k, :3].copy()))
                while tr and frame.t - tr[0][0] > self.trail_seconds:
                    tr.popleft()

    def update(self, frame: SceneFrame) -> None:
        """Draw one frame (inside ``server.atomic()``): one pose per vessel, see the module docstring."""
        self.collect(frame)
        eta = np.asarray(frame.eta, dtype=float)
        n = self.n
        known = np.all(np.isfinite(eta), axis=1)
        pos = np.where(known[:, None], eta[:, :3], np.array([0.0, 0.0, 1e4]))
        att = np.where(known[:, None], eta[:, 3:6], 0.0)
        wxyz = quats_wxyz_zyx(att)
        status = list(frame.status)
        h = np.asarray(frame.offsets, dtype=float)
        centre = None
        if frame.ref is not None:
            centre = np.asarray(frame.ref[:3], dtype=float)
        else:
            c = self.centroid(eta)
            centre = c if c is not None else None
        self._frame_count += 1
        with self.server.atomic():
            for k in range(n):
                vf = self.vessel_frames[k]
                vf.position = tuple(pos[k])
                vf.wxyz = tuple(wxyz[k])
            if status != self._status:
                for k, st in enumerate(status):
                    if st != self._status[k]:
                        self.hull_meshes[k].color = GREY if st in ("silent", "dead") else vessel_colour(k + 1)
                self._status = status
            labels = list(frame.labels) if frame.labels is not None else [f"{k + 1}" for k in range(n)]
            for k in range(n):
                if labels[k] != self._labels_text[k]:
                    self.labels[k].text = labels[k]
                    self._labels_text[k] = labels[k]
            if self._axes_shown != bool(self.show_axes):
                self._axes_shown = bool(self.show_axes)
                for vf in self.vessel_frames:
                    vf.show_axes = self._axes_shown
            if self.show_links:
                self._draw_links(pos, known, frame.links)
            else:
                self._vis(self.links, False)
                self._vis(self.links_cut, False)
            self._draw_ranges(pos, known, frame.ranges)
            # slots: in "slots" mode eta_i^d = eta^d + h_i (the ghost); without the trajectory
            # the ghosts show the desired shape around the fleet's centroid
            if centre is not None and h.shape == (n, 6):
                ref_att = np.asarray(frame.ref[3:6]) if frame.ref is not None else np.zeros(3)
                gpos = h[:, :3].astype(np.float32)
                gw = np.tile(quat_wxyz_zyx(*ref_att), (n, 1)).astype(np.float32)
                key = (gpos.tobytes(), np.round(gw, 4).tobytes())
                if key != self._ghost_key:  # props: sent only when the shape or the attitude changes
                    self.ghosts.batched_positions = gpos
                    self.ghosts.batched_wxyzs = gw
                    self._ghost_key = key
                self._vis(self.ghosts, self.show_slots and (frame.reference_mode == "slots" or frame.ref is None))
                self.slot_frame.position = tuple(centre)
            if frame.ref is not None:
                self.ref_point.position = tuple(np.asarray(frame.ref[:3], dtype=float))
            # slower-changing geometry: trails 5 Hz, reference path 1 Hz (of wall updates)
            if not self.show_trails:
                self._vis(self.trails, False)
            elif self._frame_count % 4 == 1:
                self._draw_trails()
            if self.trajectory is not None and (self._frame_count % 20 == 1 or abs(frame.t - self._last_ref_send) > 2.0):
                self._draw_reference(frame.t)
            c = self.centroid(eta)
            if c is not None:
                gs = self._grid_section
                depth = float(np.nanmax(eta[known, 2])) if known.any() else 0.0
                snap = np.round(c[:2] / gs) * gs
                self.grid.position = (float(snap[0]), float(snap[1]), depth + 1.5 * self.hull_length + gs / 2)

    def _draw_links(self, pos: np.ndarray, known: np.ndarray, links: dict[tuple[int, int], LinkHealth]) -> None:
        segs, cols, cut_segs = [], [], []
        for i, j in self.edges:
            a, b = i - 1, j - 1
            if not (known[a] and known[b]):
                continue
            mid = 0.5 * (pos[a] + pos[b])
            # each half shows the link leaving that vessel: i -> mid is i->j, j -> mid is j->i
            for src, dst, p0 in ((i, j, pos[a]), (j, i, pos[b])):
                lh = links.get((src, dst), LinkHealth())
                if lh.cut:
                    cut_segs.append(_dashes(p0, mid))
                else:
                    if lh.p_deliver is not None:  # acoustic: what the channel gives at this range now
                        c = delivery_colour(lh.p_deliver)
                    else:
                        c = link_colour(lh.delivered_ratio, lh.delay_ms)
                    segs.append([p0, mid])
                    cols.append([c, c])
        if segs:
            self.links.points = np.asarray(segs, dtype=np.float32)
            self.links.colors = np.asarray(cols, dtype=np.uint8)
        self._vis(self.links, bool(segs))
        pts = np.concatenate(cut_segs, axis=0) if cut_segs else np.zeros((0, 2, 3))
        if len(pts):
            self.links_cut.points = pts.astype(np.float32)
        self._vis(self.links_cut, len(pts) > 0)

    def _draw_ranges(self, pos: np.ndarray, known: np.ndarray, ranges) -> None:
        """Each vessel's acoustic range as a horizontal circle (View: "Show acoustic range"); sent at
        ~5 Hz of frames, and only when it changed."""
        if not self.show_range or not ranges:
            self._vis(self.range_rings, False)
            return
        if self._frame_count % 4 != 1 and self._vis_cache.get(id(self.range_rings)):
            return
        centres = np.where(known[:, None], pos, np.nan)
        segs = range_circles(centres, list(ranges))
        key = np.round(segs, 1).tobytes()
        if len(segs) and key != self._range_key:
            self.range_rings.points = segs.astype(np.float32)
            self._range_key = key
        self._vis(self.range_rings, len(segs) > 0)

    def _draw_trails(self) -> None:
        segs, cols = [], []
        for k, tr in enumerate(self._trails):
            if len(tr) < 2:
                continue
            p = np.array([q for _, q in tr])
            m = len(p) - 1
            base = np.array(vessel_colour(k + 1), dtype=float)
            fade = np.linspace(0.15, 1.0, m)[:, None]  # old -> new
            c = (base[None] * fade + 235.0 * (1 - fade)).astype(np.uint8)
            segs.append(np.stack([p[:-1], p[1:]], axis=1))
            cols.append(np.stack([c, c], axis=1))
        if segs:
            self.trails.points = np.concatenate(segs).astype(np.float32)
            self.trails.colors = np.concatenate(cols)
        self._vis(self.trails, bool(segs))

    def _draw_reference(self, t: float) -> None:
        ts = np.linspace(max(0.0, t - self.trail_seconds), t + 10.0, 121)
        pts = np.array([self.trajectory(float(s))[0, :3] for s in ts])
        segs = np.stack([pts[:-1], pts[1:]], axis=1)[::2]  # every other: a dashed look
        self.ref_path.points = segs.astype(np.float32)
        self._vis(self.ref_path, True)
        self._last_ref_send = t

    # ---------------------------------------------------------------- camera

    def follow_camera(self, clients, eta: np.ndarray) -> None:
        """Follow the fleet: shift the whole ``/fleet`` subtree by minus the fleet's centroid, so
        the fleet stays at the origin of every client's view (the grid scrolls past it).

        Moving the world instead of every client's camera leaves orbit, zoom and pan to the user
        and does not fight a slow client (a camera command round-trips through the browser, and
        with software WebGL the reported camera lags by seconds). With follow off the shift is
        frozen and the fleet moves away through the scene.
        """
        for client in clients:  # aim each new client once its camera state has arrived
            cid = client.client_id
            if cid not in self._aimed:
                try:
                    if client.camera.update_timestamp > 0:
                        self.aim_camera(client)
                        self._aimed.add(cid)
                except Exception:  # noqa: BLE001 - not ready yet, or gone
                    pass
        c = self.centroid(eta)
        if c is None:
            return
        self._last_centroid = c
        if self.follow or self.anchor is None:
            self.anchor = c.copy()
            self.root.position = tuple(-self.anchor)

    def _default_offset_for(self, spacing: float) -> np.ndarray:
        return self._default_offset(max(14.0, 1.7 * float(spacing)))

    def _default_offset(self, distance: float | None = None) -> np.ndarray:
        dist = distance or self.view_distance
        d = np.array([-0.75, -0.55, -0.6])
        return d / np.linalg.norm(d) * dist

    def aim_camera(self, client, distance: float | None = None) -> None:
        """Point a client's camera at the fleet from above, behind and to the side."""
        target = np.zeros(3)
        if self.anchor is not None and self._last_centroid is not None:
            target = self._last_centroid - self.anchor  # the fleet in the shifted frame
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, -1.0)
            client.camera.look_at = tuple(target)
            client.camera.position = tuple(target + self._default_offset(distance))
