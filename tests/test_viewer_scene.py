"""The viewer's scene on a real viser server (127.0.0.1, no browser): geometry, colours, speed."""

from __future__ import annotations

import time

import numpy as np
import pytest

from fleet.foundation.kinematics import rotation_zyx
from fleet.transport.session import free_tcp_port
from viewer import scene as S
from viewer import validate as V


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def test_quaternion_matches_the_fleet_rotation():
    rng = np.random.default_rng(3)
    att = rng.uniform([-np.pi, -1.4, -np.pi], [np.pi, 1.4, np.pi], (200, 3))
    qs = S.quats_wxyz_zyx(att)
    np.testing.assert_allclose(np.linalg.norm(qs, axis=1), 1.0, atol=1e-12)
    for a, q in zip(att, qs):
        np.testing.assert_allclose(quat_to_matrix(q), rotation_zyx(*a), atol=1e-12)


def test_hull_points_forward_and_has_fins():
    hull, fins = S.hull_mesh(2.0), S.fin_mesh(2.0)
    lo, hi = hull.bounds
    assert hi[0] - lo[0] == pytest.approx(2.0, rel=0.05)  # ~length along body x
    assert hi[0] > -lo[0]  # the rounded nose (longer than the tail cone) is at +x
    assert hi[1] - lo[1] < 0.5
    assert fins.bounds[0][0] < -0.6  # fins at the tail
    assert fins.bounds[0][2] < lo[2]  # sail above the hull (body z is down)


def test_link_colours():
    assert S.link_colour(1.0, 0.0) == (40, 200, 80)
    assert S.link_colour(None, None) == S.UNKNOWN_LINK
    assert S.link_colour(1.0, 0.0, cut=True) == S.CUT_RED
    red = S.link_colour(0.2, 5.0)
    assert red[0] > 200 and red[1] < 100
    mid = S.link_colour(0.99, 120.0)
    assert mid[0] > 150 and mid[1] > 100  # delay alone turns it yellow-orange


def test_dashes_cover_the_segment():
    d = S._dashes(np.zeros(3), np.array([10.0, 0.0, 0.0]))
    assert d.shape[1:] == (2, 3) and len(d) >= 5
    assert d[0, 0, 0] == 0 and d[-1, 1, 0] <= 10.0


@pytest.fixture()
def server():
    import viser

    s = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    try:
        yield s
    finally:
        s.stop()


def frame_for(n: int, t: float, offsets: np.ndarray, cut=(1, 2)) -> S.SceneFrame:
    rng = np.random.default_rng(int(t * 10))
    eta = np.zeros((n, 6))
    eta[:, :3] = offsets[:, :3] + [t, 2 * t, 0.5 * t] + rng.normal(0, 0.1, (n, 3))
    eta[:, 5] = 0.3
    links = {}
    for i in range(1, n):
        links[(i, i + 1)] = S.LinkHealth(0.9, 20.0, cut=(i, i + 1) == cut)
        links[(i + 1, i)] = S.LinkHealth(1.0, 2.0)
    status = ["ok"] * n
    status[-1] = "silent"
    return S.SceneFrame(t=t, eta=eta, status=status, offsets=offsets, ref=np.array([t, 2 * t, 0.5 * t, 0, 0, 0.3]),
                        links=links)


def test_scene_keeps_up_with_16_vessels_at_20_hz(server):
    n = 16
    adj = np.zeros((n, n))
    for i in range(n - 1):
        adj[i, i + 1] = adj[i + 1, i] = 1
    edit = V.preset_delta("square", adj, 8.0)
    traj = lambda t: np.array([[t, 2 * t, 0.5 * t, 0, 0, 0.3], [1, 2, 0.5, 0, 0, 0], [0] * 6])  # noqa: E731
    sc = S.FleetScene(server, n, [(i, i + 1) for i in range(1, n)], trajectory=traj, spacing=8.0)
    for k in range(5):  # warm-up
        sc.update(frame_for(n, 0.05 * k, edit.offsets))
    times = []
    for k in range(5, 105):
        fr = frame_for(n, 0.05 * k, edit.offsets)
        t0 = time.perf_counter()
        sc.update(fr)
        sc.follow_camera([], fr.eta)
        times.append(time.perf_counter() - t0)
    mean = float(np.mean(times))
    p95 = float(np.percentile(times, 95))
    print(f"scene update, 16 vessels: mean {1e3 * mean:.2f} ms, p95 {1e3 * p95:.2f} ms")
    # (speed is a benchmark's claim; this guard only catches a gross regression, 20x the 20 Hz budget)
    assert mean < 1.0, f"mean frame {1e3 * mean:.1f} ms"
    # trails were collected (sim-time sampled) and the follow shift is minus the centroid
    assert all(len(tr) > 10 for tr in sc._trails)
    np.testing.assert_allclose(np.asarray(sc.root.position), -sc.centroid(fr.eta), atol=1e-4)


def test_scene_state_after_updates(server):
    n = 4
    adj = np.zeros((n, n))
    for i in range(n - 1):
        adj[i, i + 1] = adj[i + 1, i] = 1
    edit = V.preset_delta("square", adj, 10.0)
    sc = S.FleetScene(server, n, [(1, 2), (2, 3), (3, 4)])
    fr = frame_for(n, 1.0, edit.offsets, cut=(1, 2))
    sc.update(fr)
    # hulls at the vessels, oriented by their attitude; the silent vessel greyed
    # (one pose per vessel frame; hull, fins, axes and label are its children, so they move together)
    np.testing.assert_allclose([vf.position for vf in sc.vessel_frames], fr.eta[:, :3], atol=1e-4)
    np.testing.assert_allclose(sc.vessel_frames[0].wxyz, S.quat_wxyz_zyx(0, 0, 0.3), atol=1e-6)
    assert tuple(sc.hull_meshes[-1].color) == S.GREY
    assert tuple(sc.hull_meshes[0].color) == S.vessel_colour(1)
    for k, vf in enumerate(sc.vessel_frames):
        name = vf.name
        assert sc.hull_meshes[k].name == f"{name}/hull" and sc.labels[k].name == f"{name}/label"
    # the cut half-link 1->2 is drawn dashed in red, the five others in colour
    assert sc.links_cut.visible and len(sc.links_cut.points) >= 3
    assert len(sc.links.points) == 5
    # ghosts at eta^d + h_i
    np.testing.assert_allclose(np.asarray(sc.slot_frame.position)[None, :] + sc.ghosts.batched_positions,
                               fr.ref[None, :3] + edit.offsets[:, :3], atol=1e-4)
    # time going back (a reset) clears the trails
    sc.update(frame_for(n, 1.2, edit.offsets))
    sc.update(frame_for(n, 0.0, edit.offsets))
    assert all(len(tr) <= 1 for tr in sc._trails)
