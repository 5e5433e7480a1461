"""Graph and formation algebra: Laplacian, Delta_ij, slot offsets h_i, the 'shared' equilibrium.

Vessels are numbered 1..N in files and messages and 0..N-1 in arrays. Delta is an (N x N x 6) array
with Delta[j, i] = -Delta[i, j]; Delta[i, j] is the desired eta_i - eta_j.
"""

from __future__ import annotations

import numpy as np


def laplacian(*, adjacency: np.ndarray) -> np.ndarray:
    """L = D - A for the weighted adjacency A (N x N, a_ii = 0)."""
    a = np.asarray(adjacency, dtype=float)
    return np.diag(a.sum(axis=1)) - a


def is_connected(*, adjacency: np.ndarray) -> bool:
    """Whether the undirected graph of A + A^T is connected (breadth-first search)."""
    a = (np.asarray(adjacency) + np.asarray(adjacency).T) > 0
    n = a.shape[0]
    seen = {0}
    todo = [0]
    while todo:
        i = todo.pop()
        for j in np.nonzero(a[i])[0]:
            if int(j) not in seen:
                seen.add(int(j))
                todo.append(int(j))
    return len(seen) == n


def undirected_edges(*, adjacency: np.ndarray) -> list[tuple[int, int]]:
    """(i, j) with i < j and a_ij > 0 or a_ji > 0 (0-based)."""
    a = np.asarray(adjacency)
    n = a.shape[0]
    return [(i, j) for i in range(n) for j in range(i + 1, n) if a[i, j] > 0 or a[j, i] > 0]


def slot_offsets(*, delta: np.ndarray, adjacency: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Centred offsets h (N x 6) with h_i - h_j = Delta_ij on every edge (least squares).

    Raises ValueError if the Delta_ij are inconsistent around a cycle (residual above tol, m).
    """
    edges = undirected_edges(adjacency=adjacency)
    n = delta.shape[0]
    inc = np.zeros((len(edges) + 1, n))
    rhs = np.zeros((len(edges) + 1, 6))
    for r, (i, j) in enumerate(edges):
        inc[r, i], inc[r, j] = 1.0, -1.0
        rhs[r] = delta[i, j]
    inc[-1, :] = 1.0  # centring: sum h = 0
    h, *_ = np.linalg.lstsq(inc, rhs, rcond=None)
    resid = np.abs(inc @ h - rhs).max() if len(edges) else 0.0
    if resid > tol:
        raise ValueError(f"formation offsets Delta_ij are inconsistent around a cycle (residual {resid:.3g} m)")
    return h


def shared_equilibrium(*, delta: np.ndarray, adjacency: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Offsets x_i = eta_i - eta^d (N x 6) at e = 0 with one shared eta^d for all vessels.

    Solves (L + B) x = sum_j a_ij Delta_ij (per component); L + B must be non-singular.
    """
    a = np.asarray(adjacency, dtype=float)
    lb = laplacian(adjacency=a) + np.diag(b)
    rhs = np.einsum("ij,ijk->ik", a, delta)
    return np.linalg.solve(lb, rhs)


def shape_error(*, eta: np.ndarray, delta: np.ndarray, edges: list[tuple[int, int]]) -> np.ndarray:
    """sqrt(mean over undirected edges of |eta_i - eta_j - Delta_ij|^2); eta (..., N, 6) -> (...)."""
    if not edges:
        return np.zeros(eta.shape[:-2])
    ii = np.array([e[0] for e in edges])
    jj = np.array([e[1] for e in edges])
    diff = eta[..., ii, :] - eta[..., jj, :] - delta[ii, jj]
    return np.sqrt(np.mean(np.sum(diff * diff, axis=-1), axis=-1))


def consensus_error_true(
    *, eta: np.ndarray, eta_d: np.ndarray, delta: np.ndarray, adjacency: np.ndarray, b: np.ndarray
) -> np.ndarray:
    """Stacked e (..., N, 6) of eq. (24) from true poses: eta (..., N, 6), eta_d (..., N, 6)."""
    a = np.asarray(adjacency, dtype=float)
    deg = a.sum(axis=1)
    e = deg[:, None] * eta - np.einsum("ij,...jk->...ik", a, eta) - np.einsum("ij,ijk->ik", a, delta)
    return e + b[:, None] * (eta - eta_d)
