"""What an agent knows of its neighbours, and what it does with stale data.

Each agent keeps, per vessel j, the newest pose it has received (eta_j, nu_j and the sim time it was
sampled). A neighbour it has never heard from is left out of its error (a_ij -> 0) under every policy.
Policies for a neighbour heard `age` seconds ago:
- hold:    use the last value as it is;
- predict: extrapolate the pose with the neighbour's last velocity, eta_j + age * J(eta_j) nu_j;
- drop:    like hold, but after `timeout` seconds without news set a_ij -> 0 until j is heard again
           (a switching topology; the degree in e_i changes with it).
A message older than the one held (reordered by the network) is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fleet._numba_cache import njit
from fleet.foundation.kinematics import eta_dot, eta_dot_tuple

POLICIES = ("hold", "predict", "drop")
#: the policies as the compiled loops take them (the engine's, `agents.sample.agent_sample_into`)
POLICY_CODE = {"hold": 0, "predict": 1, "drop": 2}


@njit(cache=True, inline="always")
def stale_weight_into(kind: int, timeout: float, age: float, weight: float, eta: np.ndarray, nu: np.ndarray,
                      known_eta: np.ndarray) -> float:
    """The compiled loops' `NeighbourTable.view` of one heard neighbour: its pose sampled ``age``
    s ago (eta, nu), its weight a_ij, the policy ``kind`` (`POLICY_CODE`) with its ``timeout`` (s).
    known_eta (6,) holds eta already; under predict (age > 0, a_ij > 0) it is moved to
    eta + age J(eta) nu. Returns the weight to use (0 under drop once age > timeout)."""
    if kind == 1 and age > 0.0 and weight > 0:
        ed = eta_dot_tuple(eta, nu)
        for a in range(6):
            known_eta[a] = eta[a] + age * ed[a]
    elif kind == 2 and age > timeout:
        return 0.0
    return weight


@dataclass(frozen=True)
class AgentPolicy:
    """One agent's stale-neighbour policy."""

    kind: str = "hold"
    timeout: float = float("inf")
    """s; used by 'drop'"""


@dataclass(frozen=True)
class StalePolicy:
    """Fleet-wide stale-neighbour policy with per-agent overrides (0-based agent index)."""

    default: AgentPolicy = AgentPolicy()
    per_agent: dict[int, AgentPolicy] = field(default_factory=dict)

    def for_agent(self, i: int) -> AgentPolicy:
        return self.per_agent.get(i, self.default)

    @staticmethod
    def latest(*, n: int) -> "StalePolicy":
        """Always use the newest value (what ideal links amount to)."""
        return StalePolicy()

    @staticmethod
    def from_table(*, policy: str, timeout: float, per_agent: dict[str, str] | None = None) -> "StalePolicy":
        """From a scenario's [stale] table (per_agent keys are 1-based vessel ids)."""
        if policy not in POLICIES:
            raise ValueError(f"stale.policy: must be one of {', '.join(POLICIES)}, got {policy!r}")
        per = {int(k) - 1: AgentPolicy(kind=v, timeout=timeout) for k, v in (per_agent or {}).items()}
        return StalePolicy(default=AgentPolicy(kind=policy, timeout=timeout), per_agent=per)


class NeighbourTable:
    """Agent `me`'s newest knowledge of every vessel (0-based indices)."""

    def __init__(self, *, n: int, me: int) -> None:
        self.me = me
        self.eta = np.zeros((n, 6))
        self.nu = np.zeros((n, 6))
        self.t_sent = np.full(n, -np.inf)

    def update(self, *, src: int, t_sent: float, eta: np.ndarray, nu: np.ndarray) -> bool:
        """Take a pose of vessel `src` sampled at t_sent (s); returns False if it is older than the one held."""
        if not t_sent > self.t_sent[src]:
            return False
        self.eta[src] = eta
        self.nu[src] = nu
        self.t_sent[src] = t_sent
        return True

    def ages(self, *, t: float) -> np.ndarray:
        """Age (s) of the newest value of every vessel at time t (inf = never heard)."""
        return t - self.t_sent

    def view(self, *, t: float, base_weights: np.ndarray, policy: AgentPolicy) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(known_eta (N x 6), known_nu (N x 6), weights (N,)) as the controller should use them at t."""
        heard = np.isfinite(self.t_sent)
        w = np.where(heard, base_weights, 0.0)
        eta = self.eta.copy()
        if policy.kind == "predict":
            age = t - self.t_sent
            for j in np.nonzero(heard & (age > 0.0) & (base_weights > 0))[0]:
                eta[j] = self.eta[j] + age[j] * eta_dot(self.eta[j], self.nu[j])
        elif policy.kind == "drop":
            age = t - self.t_sent
            w = np.where(age > policy.timeout, 0.0, w)
        return eta, self.nu.copy(), w

    def active(self, *, t: float, base_weights: np.ndarray, policy: AgentPolicy) -> list[int]:
        """0-based ids of the neighbours in use at t."""
        _, _, w = self.view(t=t, base_weights=base_weights, policy=policy)
        return [int(j) for j in np.nonzero(w > 0)[0]]
