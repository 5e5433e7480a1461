"""Pure validation for the viewer's controls: formation edits, presets, link specs.

Nothing here touches zenoh, viser or the clock. Every refusal raises :class:`InputError` (a
``ValueError``) whose message is meant to be shown as-is in the GUI; the caller publishes nothing
when one is raised.

Conventions: vessel ids are 1-based in every argument and message (as on the wire and in the
GUI); arrays are 0-based (``delta[i - 1, j - 1]``). ``delta`` is (N x N x 6) with
``delta[i, j]`` the desired ``eta_i - eta_j`` and ``delta[j, i] = -delta[i, j]``; the attitude
offsets (components 3..5) stay 0, as in the paper. Positions are in the fleet's earth frame
(north-east-down, metres).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from fleet.foundation.formation import slot_offsets, undirected_edges

__all__ = [
    "InputError",
    "MAX_OFFSET_M",
    "MAX_DELAY_MS",
    "PRESETS",
    "FormationEdit",
    "parse_number",
    "validate_vector",
    "validate_delta",
    "edit_edge",
    "move_slot",
    "preset_positions",
    "preset_delta",
    "delta_from_positions",
    "edge_label",
    "parse_edge_label",
    "link_choices",
    "build_link_spec",
]

#: largest |component| of a formation offset Delta_ij or of a slot position h_i (m)
MAX_OFFSET_M = 500.0
#: largest delay or jitter accepted from the GUI (ms)
MAX_DELAY_MS = 60_000.0

PRESETS = ("square", "line", "column", "wedge", "diamond", "tetrahedron")
"""Preset shapes. ``line``: abreast along y (east); ``column``: in trail along x (north);
``wedge``: a V with vessel 1 at the apex pointing north; ``diamond``: on a diamond (a square turned
45 degrees); ``tetrahedron``: a regular tetrahedron for up to 4 vessels, a stack of alternately
turned triangles (a helix of tetrahedra) for more. ``square`` for 4 vessels is the paper's square
(vessels 1-2-3-4 around it); for other N a serpentine grid."""


class InputError(ValueError):
    """A refused input; the message is shown in the GUI (nothing is sent)."""


@dataclass(frozen=True)
class FormationEdit:
    """An accepted formation: ``delta`` (N x N x 6) and the centred slot offsets ``offsets``
    (N x 6, h_i - h_j = Delta_ij on every edge, sum h_i = 0)."""

    delta: np.ndarray
    offsets: np.ndarray


# ------------------------------------------------------------------------------ numbers


def parse_number(value: object, *, name: str = "value") -> float:
    """A finite float from a number or numeric text; InputError otherwise."""
    if isinstance(value, bool):
        raise InputError(f"{name}: expected a number, got {value!r}")
    if isinstance(value, str):
        text = value.strip()
        if not text:
            raise InputError(f"{name}: empty")
        try:
            x = float(text)
        except ValueError:
            raise InputError(f"{name}: not a number: {value!r}") from None
    elif isinstance(value, (int, float, np.integer, np.floating)):
        x = float(value)
    else:
        raise InputError(f"{name}: expected a number, got {value!r}")
    if not math.isfinite(x):
        raise InputError(f"{name}: must be finite, got {x}")
    return x


def validate_vector(values: Sequence[object], *, name: str = "Delta", max_abs: float = MAX_OFFSET_M) -> np.ndarray:
    """(x, y, z) -> a finite float array with every |component| <= ``max_abs`` metres."""
    if len(values) != 3:
        raise InputError(f"{name}: expected 3 components (x, y, z), got {len(values)}")
    out = np.empty(3)
    for k, (axis, v) in enumerate(zip("xyz", values)):
        x = parse_number(v, name=f"{name} {axis}")
        if abs(x) > max_abs:
            raise InputError(f"{name} {axis} = {x:g} m is out of range (|{axis}| <= {max_abs:g} m)")
        out[k] = x
    return out


# ------------------------------------------------------------------------------ formation


def _check_ids(n: int, i: int, j: int) -> None:
    for v in (i, j):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= n:
            raise InputError(f"vessel ids must be in 1..{n}, got {v!r}")
    if i == j:
        raise InputError(f"an edge joins two different vessels, got {i}-{j}")


def validate_delta(
    delta: np.ndarray, adjacency: np.ndarray, *, max_abs: float = MAX_OFFSET_M
) -> FormationEdit:
    """Check a full Delta: shape, finite, in range, antisymmetric, attitude offsets 0, and
    consistent around every cycle of the graph (via ``fleet.foundation.formation.slot_offsets``)."""
    d = np.asarray(delta, dtype=float)
    a = np.asarray(adjacency, dtype=float)
    n = a.shape[0]
    if d.shape != (n, n, 6):
        raise InputError(f"Delta must have shape ({n}, {n}, 6), got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise InputError("Delta: every component must be finite")
    if np.abs(d[..., :3]).max(initial=0.0) > max_abs:
        raise InputError(f"Delta: a component is out of range (|x| <= {max_abs:g} m)")
    if np.abs(d[..., 3:]).max(initial=0.0) != 0.0:
        raise InputError("Delta: the attitude offsets stay 0")
    if not np.allclose(d, -np.swapaxes(d, 0, 1), atol=1e-9):
        raise InputError("Delta: Delta_ji must equal -Delta_ij")
    try:
        h = slot_offsets(delta=d, adjacency=a)
    except ValueError as exc:
        raise InputError(
            f"refused: {exc}; edit the edges of the cycle together (a preset or dragging a slot "
            "keeps the cycle consistent)"
        ) from None
    if np.abs(h[:, :3]).max(initial=0.0) > max_abs:
        raise InputError(f"refused: a slot lies more than {max_abs:g} m from the formation centre")
    return FormationEdit(delta=d, offsets=h)


def edit_edge(
    delta: np.ndarray,
    adjacency: np.ndarray,
    i: int,
    j: int,
    xyz: Sequence[object],
    *,
    max_abs: float = MAX_OFFSET_M,
) -> FormationEdit:
    """Set Delta_ij = xyz (and Delta_ji = -xyz) on the graph edge i-j (1-based); validate all."""
    a = np.asarray(adjacency, dtype=float)
    n = a.shape[0]
    _check_ids(n, i, j)
    if not (a[i - 1, j - 1] > 0 or a[j - 1, i - 1] > 0):
        raise InputError(f"{i}-{j} is not an edge of the communication graph")
    vec = validate_vector(xyz, name=f"Delta_{i}{j}", max_abs=max_abs)
    d = np.array(delta, dtype=float, copy=True)
    d[i - 1, j - 1, :] = 0.0
    d[j - 1, i - 1, :] = 0.0
    d[i - 1, j - 1, :3] = vec
    d[j - 1, i - 1, :3] = -vec
    return validate_delta(d, a, max_abs=max_abs)


def delta_from_positions(positions: np.ndarray, adjacency: np.ndarray) -> np.ndarray:
    """Delta on the graph's edges from slot positions (N x 3): Delta_ij = p_i - p_j (0 elsewhere).

    Consistent around every cycle by construction."""
    p = np.asarray(positions, dtype=float)
    a = np.asarray(adjacency, dtype=float)
    n = a.shape[0]
    d = np.zeros((n, n, 6))
    for i, j in undirected_edges(adjacency=a):
        d[i, j, :3] = p[i] - p[j]
        d[j, i, :3] = p[j] - p[i]
    return d


def move_slot(
    offsets: np.ndarray,
    adjacency: np.ndarray,
    vessel: int,
    position: Sequence[object],
    *,
    max_abs: float = MAX_OFFSET_M,
) -> FormationEdit:
    """Move vessel's slot (1-based) to ``position`` (relative to the formation centre, m),
    keep the other slots, and re-derive Delta on the vessel's edges (all edges, in fact)."""
    h = np.array(offsets, dtype=float, copy=True)
    n = h.shape[0]
    if isinstance(vessel, bool) or not isinstance(vessel, (int, np.integer)) or not 1 <= vessel <= n:
        raise InputError(f"vessel id must be in 1..{n}, got {vessel!r}")
    h[vessel - 1, :3] = validate_vector(position, name=f"slot of vessel {vessel}", max_abs=max_abs)
    return validate_delta(delta_from_positions(h[:, :3], adjacency), adjacency, max_abs=max_abs)


def _centred(p: np.ndarray) -> np.ndarray:
    return p - p.mean(axis=0, keepdims=True)


def preset_positions(name: str, n: int, spacing: float) -> np.ndarray:
    """Centred slot positions (N x 3, m) of a preset shape with neighbours ``spacing`` apart."""
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r} (one of {', '.join(PRESETS)})")
    s = parse_number(spacing, name="spacing")
    if not s > 0:
        raise InputError(f"spacing must be > 0, got {s:g} m")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"number of vessels must be >= 1, got {n!r}")
    p = np.zeros((n, 3))
    k = np.arange(n, dtype=float)
    if name == "square":
        if n == 4:  # the paper's square: 1 (0, s), 2 (0, 0), 3 (s, 0), 4 (s, s)
            p[:, :2] = [[0, s], [0, 0], [s, 0], [s, s]]
        else:  # serpentine grid: consecutive vessels are neighbours
            cols = max(1, math.ceil(math.sqrt(n)))
            for m in range(n):
                r, c = divmod(m, cols)
                c = c if r % 2 == 0 else cols - 1 - c
                p[m, :2] = [r * s, c * s]
    elif name == "line":
        p[:, 1] = k * s
    elif name == "column":
        p[:, 0] = -k * s
    elif name == "wedge":
        for m in range(1, n):
            rank, side = (m + 1) // 2, (1 if m % 2 else -1)
            half = math.pi / 4  # 45 deg half-angle: vessels on a leg are s apart
            p[m, :2] = [-rank * s * math.cos(half), side * rank * s * math.sin(half)]
    elif name == "diamond":
        if n == 1:
            pass
        else:
            # evenly along the perimeter of a diamond whose sides are (n / 4) * s long
            side = max(1.0, n / 4.0) * s
            r = side / math.sqrt(2.0)  # half-diagonal
            corners = np.array([[r, 0.0], [0.0, r], [-r, 0.0], [0.0, -r]])
            for m in range(n):
                u = 4.0 * m / n
                c0 = int(u) % 4
                f = u - int(u)
                p[m, :2] = (1 - f) * corners[c0] + f * corners[(c0 + 1) % 4]
    elif name == "tetrahedron":
        if n <= 4:
            # regular tetrahedron with edge s: a triangle on top, the 4th vessel below (z down)
            tri = s / math.sqrt(3.0)
            verts = np.array(
                [
                    [tri, 0.0, 0.0],
                    [-tri / 2, s / 2, 0.0],
                    [-tri / 2, -s / 2, 0.0],
                    [0.0, 0.0, s * math.sqrt(2.0 / 3.0)],
                ]
            )
            p[:] = verts[:n]
        else:
            # stacked triangles, each turned 60 deg: every vessel has its neighbours s apart
            rad = s / math.sqrt(3.0)
            dz = s * math.sqrt(2.0 / 3.0)
            for m in range(n):
                layer, q = divmod(m, 3)
                ang = 2 * math.pi * q / 3 + layer * math.pi / 3
                p[m] = [rad * math.cos(ang), rad * math.sin(ang), layer * dz]
    return _centred(p)


def preset_delta(
    name: str, adjacency: np.ndarray, spacing: float, *, max_abs: float = MAX_OFFSET_M
) -> FormationEdit:
    """A preset shape on the scenario's graph edges (validated like any edit)."""
    a = np.asarray(adjacency, dtype=float)
    pos = preset_positions(name, a.shape[0], spacing)
    return validate_delta(delta_from_positions(pos, a), a, max_abs=max_abs)


def edge_label(i: int, j: int) -> str:
    """GUI label of the undirected edge i-j (1-based): ``"1-2"``."""
    return f"{i}-{j}"


def parse_edge_label(label: str) -> tuple[int, int]:
    """``"1-2"`` -> (1, 2)."""
    try:
        a, b = label.split("-")
        return int(a), int(b)
    except (ValueError, AttributeError):
        raise InputError(f"not an edge: {label!r}") from None


# ------------------------------------------------------------------------------ links

LINK_ALL = "all"


def link_choices(edges: Iterable[tuple[int, int]]) -> list[str]:
    """Dropdown entries: ``"all"``, then for every undirected edge (1-based) ``i<->j``,
    ``i->j`` and ``j->i``."""
    out = [LINK_ALL]
    for i, j in edges:
        out += [f"{i}<->{j}", f"{i}->{j}", f"{j}->{i}"]
    return out


def _fmt(x: float) -> str:
    if x == int(x) and abs(x) < 1e15:
        return str(int(x))
    return repr(float(x))


def _check_link(link: str, allowed: Sequence[str] | None) -> str:
    link = str(link).strip()
    if link in (LINK_ALL, "*"):
        return "*"
    if allowed is not None and link not in allowed:
        raise InputError(f"unknown link {link!r}")
    sep = "<->" if "<->" in link else "->"
    parts = link.split(sep)
    if len(parts) != 2 or not all(p.isdigit() and int(p) >= 1 for p in parts) or parts[0] == parts[1]:
        raise InputError(f"a link is written i->j or i<->j with vessel ids >= 1, got {link!r}")
    return link


def build_link_spec(
    link: str,
    *,
    delay_ms: object = 0.0,
    jitter_ms: object = 0.0,
    loss_pct: object = 0.0,
    cut: bool = False,
    allowed: Sequence[str] | None = None,
    acoustic: str | None = None,
) -> str:
    """tc-netem text with a link prefix from the GUI's fields, e.g.
    ``"2->3: delay 50ms 10ms loss 5%"``, ``"2->3: cut"``, ``"*: delay 20ms"``, ``"1->2: clear"``.

    ``acoustic`` (None: not acoustic) is the acoustic sub-words, e.g. ``"sl 130dB modulation fsk"``
    ("" for the defaults; a leading ``acoustic`` is accepted): the link becomes an acoustic channel,
    with the delay and loss added to it (``"*: acoustic sl 130dB delay 5ms"``).

    ``link`` is ``"all"`` (or ``"*"``), ``"i->j"`` or ``"i<->j"``; ``allowed`` optionally lists
    the links of the graph. Delay and jitter are non-negative and at most :data:`MAX_DELAY_MS`;
    loss is a percentage in [0, 100]; a jitter needs a delay (as in tc). ``cut`` drops everything
    on the link (the other fields are then not sent). All zero gives ``clear`` (an ideal link).
    """
    sel = _check_link(link, allowed)
    if cut:
        return f"{sel}: cut"
    delay = parse_number(delay_ms, name="delay (ms)")
    jitter = parse_number(jitter_ms, name="jitter (ms)")
    loss = parse_number(loss_pct, name="loss (%)")
    for nm, v in (("delay", delay), ("jitter", jitter)):
        if v < 0:
            raise InputError(f"{nm} must be >= 0 ms, got {v:g}")
        if v > MAX_DELAY_MS:
            raise InputError(f"{nm} must be <= {MAX_DELAY_MS:g} ms, got {v:g}")
    if not 0.0 <= loss <= 100.0:
        raise InputError(f"loss must be a percentage in [0, 100], got {loss:g}")
    if jitter > 0 and delay == 0:
        raise InputError("a jitter needs a delay (as in tc netem): set delay > 0")
    words = []
    if acoustic is not None:
        if not isinstance(acoustic, str):
            raise InputError(f"acoustic words must be text, got {type(acoustic).__name__}")
        sub = acoustic.split()
        if sub and sub[0].lower() == "acoustic":
            sub = sub[1:]
        words.append(" ".join(["acoustic", *sub]))
    if delay > 0:
        words.append(f"delay {_fmt(delay)}ms" + (f" {_fmt(jitter)}ms" if jitter > 0 else ""))
    if loss > 0:
        words.append(f"loss {_fmt(loss)}%")
    text = f"{sel}: {' '.join(words) if words else 'clear'}"
    _check_with_netem(text)
    return text


def _check_with_netem(text: str) -> None:
    """Cross-check with the netem package's parser when it is available (same words)."""
    try:
        from netem.spec import parse_netem_spec
    except Exception:  # pragma: no cover - netem not importable (yet)
        return
    try:
        parse_netem_spec(text)
    except ValueError as exc:
        raise InputError(f"refused by the netem parser: {exc}") from None
