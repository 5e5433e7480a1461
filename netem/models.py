"""The pieces of a netem link: seeded, pure, time-free random models (tc-netem semantics).

Every class takes its randomness explicitly, as a :class:`BlockRandom` (or a numpy
``Generator``, which is wrapped in one). Nothing here reads a clock or does I/O; nothing is global.

Randomness in blocks
    :class:`BlockRandom` draws uniforms and standard normals from a numpy ``Generator`` 1024 at a time
    and hands them out one by one (a numpy call per value costs ~0.3-1 us; a list index ~30 ns).
    The blocks are always the same size and are drawn when the previous one is used up, so the
    values handed out depend only on how many were asked for, never on when: blocks do not change
    determinism.

Correlation: a Gaussian copula, not tc's recurrence
    tc makes a correlated uniform as ``next = (1 - rho) * U + rho * last``. That has lag-1
    autocorrelation rho but it is no longer uniform: its variance shrinks to
    ``(1 - rho) / (12 (1 + rho))`` (a third of the uniform's at rho = 0.5), so a correlated
    ``loss 10% 50%`` loses far fewer than 10 % of the messages and a correlated delay has a narrower
    spread than asked for. (:class:`TcCorrelatedUniform` reproduces it, for comparison.)
    Here a correlated stream is a stationary Gaussian AR(1) process
    ``z[k] = a z[k-1] + sqrt(1 - a^2) e[k]`` (``e`` iid standard normal, ``z[0] = e[0]``), and the
    uniform it stands for is ``u[k] = Phi(z[k])``: exactly uniform for every correlation. The
    coefficient is ``a = 2 sin(pi rho / 6)``, for which the Pearson correlation of ``u[k]`` and
    ``u[k+1]`` (equal to their Spearman rank correlation) is exactly ``rho``
    (``rho_S = (6/pi) arcsin(a/2)`` for a Gaussian pair). Since every model below is a monotone
    function of ``u``, CORRELATION is the lag-1 rank autocorrelation of what it drives: the delays
    (for ``uniform`` also their Pearson autocorrelation), the loss, duplicate and reorder draws.
    A correlated Bernoulli event of probability p is ``z < Phi^-1(p)``: its rate stays exactly p and
    correlation only makes the events come in runs. With correlation 0 the draws are plain iid
    uniforms or normals.

Delay distributions (``mu`` = delay, ``sigma`` = jitter; delay = ``max(0, mu + sigma * x)``)
    ``x`` is a standardised variable with mean 0, defined by its quantile function of
    ``p = Phi(z)`` in (0, 1), following tc's tables (iproute2 ``netem/*.c``, NETEM_DIST_SCALE = 8192):

    * ``uniform`` (tc's default, no table): ``x = 2 p - 1``, uniform on [-1, 1]; std(x) = 1/sqrt(3).
    * ``normal``: ``x = Phi^-1(p)`` (= z); std 1.
    * ``pareto``: ``x = min(P(p), C) - m``, with ``P(p) = (4/3) ((1 - p)^(-1/3) - 3/2)`` (tc's table: a
      Pareto of shape 3 and scale 1, centred, times 4/3), ``C = 32767/8192`` (tc's int16 table
      saturates there, at the quantile p = 1 - (3/2 + 3C/4)^-3 ~ 0.989, so ~1.1 % of the draws sit
      exactly at C) and ``m = E[min(P, C)] = -(2/3) (3/2 + 3C/4)^-2 ~ -0.0329``, subtracted so that the
      mean delay is exactly ``mu``; std(x) ~ 0.8209 (the clipped tail is what keeps it finite to
      all orders).
    * ``paretonormal``: ``x = Phi^-1(p)/4 + (3/4) (min(P(p), C) - m)``: tc's table adds the normal and
      the Pareto quantiles at the same p, weights 1/4 and 3/4; std(x) ~ 0.8349.

    Negative delays are clamped to 0 (tc does the same), which raises the mean when the jitter is not
    small against the delay; and the ``normal`` tails are not cut at tc's table limit (~3.8 sigma).

Loss models
    * :class:`CorrelatedBernoulli` (``loss random P [CORR]``, also duplication and reordering draws).
    * :class:`GilbertElliott` (``loss gemodel p r 1-h 1-k``): states good/bad; for each message the
      chain first moves (G->B with probability p, B->G with probability r), then the message is lost
      with probability ``1-k`` in G or ``1-h`` in B, drawn from the new state. (The kernel decides the
      loss from the state before the move; the loss process has the same law either way, it is an
      index shift. Here the exposed ``state`` is the one that decided the last message.)
    * :class:`FourStateMarkov` (``loss state p13 p31 p32 p23 p14``): states 1 (delivered, gap),
      2 (delivered, burst), 3 (lost, burst), 4 (isolated loss, gap); per message one transition
      (1->3 p13, 1->4 p14, 2->3 p23, 3->1 p31, 3->2 p32, 4->1 always, otherwise stay), and the message
      is lost iff the new state is 3 or 4, which is the model of ``man tc-netem`` and of the kernel.
      Both chains start in the good/gap state.
    * Every loss model also has ``next_probability()``: the probability that a message sent next
      would be lost given the current state, without advancing the state (the link uses it for
      a duplicate copy, which meets the same channel state as its original).

Reordering (:class:`Reorderer`, tc semantics)
    ``reorder P [CORR] gap G``: the first ``G - 1`` messages after a reordered one (and the first
    ``G - 1`` of all) are always delayed; each later one is sent immediately (no delay) with
    probability P, which restarts the count. With G = 1 (tc's default) every message is sent
    immediately with probability P. Messages sent immediately overtake those still delayed.

Rate (:class:`RateLimiter`, tc semantics)
    A message's serialisation time is ``len * 8 / rate`` with ``len = size + packet_overhead`` (rounded
    up to whole cells of ``cell_size + cell_overhead`` bytes if ``cell_size`` > 0). As in tc, a
    message delayed by d and sent at t is scheduled at ``max(t + d, tail) + serialisation`` where
    ``tail`` is the scheduled arrival of the latest message on the link: the link is busy until
    then, so queueing delay accumulates under load, the throughput never exceeds the rate and
    order is FIFO.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

__all__ = [
    "BLOCK",
    "BlockRandom",
    "copula_coefficient",
    "CorrelatedNormal",
    "TcCorrelatedUniform",
    "CorrelatedBernoulli",
    "DelayModel",
    "standard_delay",
    "DELAY_STD_FACTOR",
    "PARETO_CLIP",
    "PARETO_MEAN",
    "GilbertElliott",
    "FourStateMarkov",
    "Reorderer",
    "RateLimiter",
    "stream_generator",
]

BLOCK = 1024
"""Number of values drawn from the Generator at a time."""

_SQRT1_2 = math.sqrt(0.5)
_INV_CDF = NormalDist().inv_cdf

PARETO_CLIP = 32767 / 8192
"""Where tc's int16 pareto table saturates (standardised units)."""
_Y0 = 1.5 + 0.75 * PARETO_CLIP
PARETO_MEAN = -(2.0 / 3.0) / (_Y0 * _Y0)
"""E[min(P, PARETO_CLIP)] for tc's standardised Pareto P; subtracted so the mean delay is the delay."""

DELAY_STD_FACTOR: dict[str, float] = {
    "uniform": 1.0 / math.sqrt(3.0),
    "normal": 1.0,
    "pareto": 0.8208547183363049,
    "paretonormal": 0.8349483907513101,
}
"""std(delay) / jitter for each distribution (before clamping at 0); the last two by quadrature."""


def _check_p(name: str, v: float) -> float:
    v = float(v)
    if not (0.0 <= v <= 1.0):
        raise ValueError(f"{name}: expected a probability in [0, 1], got {v!r}")
    return v


def stream_generator(*, seed: int, stream: int) -> np.random.Generator:
    """Stream `stream` of seed `seed`: the Generator (PCG64) of ``SeedSequence(seed).spawn(n)[stream]``
    (for any n > stream), made without spawning the others."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(int(stream),))))


class BlockRandom:
    """Uniforms in [0, 1) and standard normals from a numpy Generator, drawn in blocks.

    Args:
        rng: the Generator (owned by this object from now on), or ``(seed, stream)``: the Generator of
            `stream_generator`, made at the first draw (a stream that is never drawn from costs nothing).
        block: values per block (the same for every refill; part of the stream's definition).
    """

    __slots__ = ("_rng", "_block", "_u", "_ui", "_n", "_ni")

    def __init__(self, rng: np.random.Generator | tuple[int, int], *, block: int = BLOCK) -> None:
        if not isinstance(rng, (np.random.Generator, tuple)):
            raise TypeError(f"rng: expected a numpy Generator or (seed, stream), got {type(rng).__name__}")
        self._rng = rng
        self._block = int(block)
        self._u: list[float] = []
        self._ui = 0
        self._n: list[float] = []
        self._ni = 0

    def _generator(self) -> np.random.Generator:
        rng = self._rng
        if isinstance(rng, tuple):
            rng = self._rng = stream_generator(seed=rng[0], stream=rng[1])
        return rng

    def uniform(self) -> float:
        """The next uniform in [0, 1)."""
        i = self._ui
        if i == len(self._u):
            self._u = self._generator().random(self._block).tolist()
            i = 0
        self._ui = i + 1
        return self._u[i]

    def normal(self) -> float:
        """The next standard normal."""
        i = self._ni
        if i == len(self._n):
            self._n = self._generator().standard_normal(self._block).tolist()
            i = 0
        self._ni = i + 1
        return self._n[i]


def _block_random(rng: BlockRandom | np.random.Generator) -> BlockRandom:
    return rng if isinstance(rng, BlockRandom) else BlockRandom(rng)


def copula_coefficient(correlation: float) -> float:
    """The AR(1) coefficient ``a = 2 sin(pi rho / 6)`` giving uniforms of lag-1 correlation ``rho``."""
    return 2.0 * math.sin(math.pi * _check_p("correlation", correlation) / 6.0)


class CorrelatedNormal:
    """Stationary Gaussian AR(1) stream; ``Phi(next())`` is uniform with lag-1 correlation ``correlation``.

    Args:
        correlation: lag-1 correlation of the uniforms ``Phi(z)``, in [0, 1] (0: iid normals).
        rng: the randomness.
    """

    __slots__ = ("_r", "_a", "_b", "_z", "_rho")

    def __init__(self, *, correlation: float, rng: BlockRandom | np.random.Generator) -> None:
        self._r = _block_random(rng)
        self._z: float | None = None
        self.set_correlation(correlation=correlation)

    @property
    def correlation(self) -> float:
        """Lag-1 correlation of the uniforms, in [0, 1]."""
        return self._rho

    def set_correlation(self, *, correlation: float) -> None:
        """Change the correlation; the process continues from its last value."""
        self._rho = _check_p("correlation", correlation)
        self._a = copula_coefficient(self._rho)
        self._b = math.sqrt(max(0.0, 1.0 - self._a * self._a))

    def next(self) -> float:
        """The next value z (standard normal marginal)."""
        e = self._r.normal()
        z = self._z
        if z is None or self._a == 0.0:
            z = e
        else:
            z = self._a * z + self._b * e
        self._z = z
        return z

    def next_uniform(self) -> float:
        """The next uniform ``Phi(z)`` in (0, 1)."""
        return 0.5 * math.erfc(-self.next() * _SQRT1_2)


class TcCorrelatedUniform:
    """tc's correlated uniform ``next = (1 - rho) U + rho last`` (kernel ``get_crandom``), for comparison.

    Its lag-1 autocorrelation is rho but its marginal is not uniform (variance
    ``(1 - rho) / (12 (1 + rho))``); the link does not use it.

    Args:
        correlation: rho in [0, 1].
        rng: the randomness.
    """

    __slots__ = ("_r", "_rho", "_last")

    def __init__(self, *, correlation: float, rng: BlockRandom | np.random.Generator) -> None:
        self._r = _block_random(rng)
        self._rho = _check_p("correlation", correlation)
        self._last = self._r.uniform()  # tc: init_crandom seeds ``last`` with a random value

    def next(self) -> float:
        """The next value in [0, 1)."""
        u = self._r.uniform()
        if self._rho:
            u = (1.0 - self._rho) * u + self._rho * self._last
            self._last = u
        return u


class CorrelatedBernoulli:
    """Events of probability ``probability``, optionally correlated (Gaussian copula).

    ``draw()`` is ``u < p`` for iid uniforms u when ``correlation == 0``, else ``z < Phi^-1(p)`` on a
    :class:`CorrelatedNormal` stream: the event rate is p either way.

    Args:
        probability: p in [0, 1].
        correlation: lag-1 correlation of the underlying uniforms, in [0, 1].
        rng: the randomness.
    """

    __slots__ = ("_r", "_p", "_thr", "_z")

    def __init__(self, *, probability: float, correlation: float = 0.0, rng: BlockRandom | np.random.Generator) -> None:
        self._r = _block_random(rng)
        self._z = CorrelatedNormal(correlation=correlation, rng=self._r)
        self.set_params(probability=probability, correlation=correlation)

    @property
    def probability(self) -> float:
        """p in [0, 1]."""
        return self._p

    @property
    def correlation(self) -> float:
        """Lag-1 correlation of the underlying uniforms, in [0, 1]."""
        return self._z.correlation

    def set_params(self, *, probability: float, correlation: float) -> None:
        """Change p and the correlation; a correlated stream continues from its last value."""
        self._p = _check_p("probability", probability)
        self._z.set_correlation(correlation=correlation)
        if self._p <= 0.0:
            self._thr = -math.inf
        elif self._p >= 1.0:
            self._thr = math.inf
        else:
            self._thr = _INV_CDF(self._p)

    def draw(self) -> bool:
        """True with probability p (one random draw, always)."""
        if self._z._a == 0.0:
            return self._r.uniform() < self._p
        return self._z.next() < self._thr

    def next_probability(self) -> float:
        """P(the next draw is True | the stream so far), without drawing: p, or for a correlated
        stream ``Phi((Phi^-1(p) - a z) / sqrt(1 - a^2))`` given the last value z."""
        z = self._z._z
        a, b = self._z._a, self._z._b
        if a == 0.0 or z is None or self._p <= 0.0 or self._p >= 1.0:
            return self._p
        if b == 0.0:
            return 1.0 if z < self._thr else 0.0
        return 0.5 * math.erfc(-((self._thr - a * z) / b) * _SQRT1_2)


def _x_uniform(z: float) -> float:
    return math.erf(z * _SQRT1_2)  # 2 Phi(z) - 1


def _x_normal(z: float) -> float:
    return z


def _pareto_raw(z: float) -> float:
    q = 0.5 * math.erfc(z * _SQRT1_2)  # 1 - Phi(z), accurate in the upper tail
    if q <= 0.0:
        return PARETO_CLIP
    v = (4.0 / 3.0) * (q ** (-1.0 / 3.0) - 1.5)
    return v if v < PARETO_CLIP else PARETO_CLIP


def _x_pareto(z: float) -> float:
    return _pareto_raw(z) - PARETO_MEAN


def _x_paretonormal(z: float) -> float:
    return 0.25 * z + 0.75 * (_pareto_raw(z) - PARETO_MEAN)


_STANDARD = {"uniform": _x_uniform, "normal": _x_normal, "pareto": _x_pareto, "paretonormal": _x_paretonormal}


def standard_delay(*, distribution: str, z: float) -> float:
    """The standardised delay x (mean 0) of ``distribution`` at ``p = Phi(z)`` (see the module docstring).

    Args:
        distribution: ``uniform``, ``normal``, ``pareto`` or ``paretonormal``.
        z: a standard normal value (the quantile level is ``Phi(z)``).
    """
    try:
        f = _STANDARD[distribution]
    except KeyError:
        raise ValueError(f"distribution: expected one of {', '.join(_STANDARD)}, got {distribution!r}") from None
    return f(z)


class DelayModel:
    """Delay draws: ``max(0, delay + jitter * x)`` with x from ``distribution`` (module docstring).

    Args:
        delay_s: mean delay mu (s), >= 0.
        jitter_s: scale sigma (s), >= 0; 0 gives the constant ``delay_s`` and draws nothing.
        correlation: lag-1 rank correlation of successive delays, in [0, 1].
        distribution: ``uniform``, ``normal``, ``pareto`` or ``paretonormal``.
        rng: the randomness.
    """

    __slots__ = ("_z", "_mu", "_sigma", "_f", "_distribution")

    def __init__(
        self,
        *,
        delay_s: float,
        jitter_s: float,
        correlation: float = 0.0,
        distribution: str = "uniform",
        rng: BlockRandom | np.random.Generator,
    ) -> None:
        self._z = CorrelatedNormal(correlation=correlation, rng=rng)
        self.set_params(delay_s=delay_s, jitter_s=jitter_s, correlation=correlation, distribution=distribution)

    def set_params(self, *, delay_s: float, jitter_s: float, correlation: float, distribution: str) -> None:
        """Change the parameters; a correlated stream continues from its last value."""
        if not (math.isfinite(delay_s) and delay_s >= 0 and math.isfinite(jitter_s) and jitter_s >= 0):
            raise ValueError(f"delay_s, jitter_s: expected finite times >= 0 (s), got {delay_s!r}, {jitter_s!r}")
        if distribution not in _STANDARD:
            raise ValueError(f"distribution: expected one of {', '.join(_STANDARD)}, got {distribution!r}")
        self._mu = float(delay_s)
        self._sigma = float(jitter_s)
        self._distribution = distribution
        self._f = _STANDARD[distribution]
        self._z.set_correlation(correlation=correlation)

    @property
    def distribution(self) -> str:
        """The distribution's name."""
        return self._distribution

    def draw(self) -> float:
        """The next delay (s), >= 0."""
        if self._sigma == 0.0:
            return self._mu
        d = self._mu + self._sigma * self._f(self._z.next())
        return d if d > 0.0 else 0.0


class GilbertElliott:
    """Gilbert-Elliott loss (tc ``loss gemodel p r 1-h 1-k``): move first, then lose from the new state.

    Args:
        p: G -> B probability per message, in [0, 1].
        r: B -> G probability per message, in [0, 1].
        one_minus_h: loss probability in B, in [0, 1].
        one_minus_k: loss probability in G, in [0, 1].
        rng: the randomness (one uniform per message for the move, one for the loss unless that
            state's loss probability is 0 or 1).
    """

    __slots__ = ("_r", "_p", "_rr", "_lb", "_lg", "_bad")

    def __init__(
        self,
        *,
        p: float,
        r: float,
        one_minus_h: float = 1.0,
        one_minus_k: float = 0.0,
        rng: BlockRandom | np.random.Generator,
    ) -> None:
        self._r = _block_random(rng)
        self._bad = False
        self.set_params(p=p, r=r, one_minus_h=one_minus_h, one_minus_k=one_minus_k)

    def set_params(self, *, p: float, r: float, one_minus_h: float, one_minus_k: float) -> None:
        """Change the parameters, keeping the current state."""
        self._p = _check_p("p", p)
        self._rr = _check_p("r", r)
        self._lb = _check_p("one_minus_h", one_minus_h)
        self._lg = _check_p("one_minus_k", one_minus_k)

    @property
    def state(self) -> str:
        """``"good"`` or ``"bad"``: the state that decided the last message (``"good"`` at start)."""
        return "bad" if self._bad else "good"

    def lost(self) -> bool:
        """Advance one message; True if it is lost."""
        u = self._r.uniform()
        if self._bad:
            if u < self._rr:
                self._bad = False
        elif u < self._p:
            self._bad = True
        q = self._lb if self._bad else self._lg
        if q <= 0.0:
            return False
        if q >= 1.0:
            return True
        return self._r.uniform() < q

    def next_probability(self) -> float:
        """P(the next message is lost | the current state), without advancing the chain."""
        if self._bad:
            return self._rr * self._lg + (1.0 - self._rr) * self._lb
        return self._p * self._lb + (1.0 - self._p) * self._lg


_STATE_NAMES = {1: "gap_tx", 2: "burst_tx", 3: "burst_loss", 4: "gap_loss"}


class FourStateMarkov:
    """tc's 4-state Markov loss (``loss state p13 p31 p32 p23 p14``); lost iff the new state is 3 or 4.

    Args:
        p13, p31, p32, p23, p14: transition probabilities in [0, 1], ``p13 + p14 <= 1``,
            ``p31 + p32 <= 1``.
        rng: the randomness (one uniform per message).
    """

    __slots__ = ("_r", "_s", "_p13", "_p13_14", "_p23", "_p31", "_p31_32")

    def __init__(
        self,
        *,
        p13: float,
        p31: float,
        p32: float = 0.0,
        p23: float = 1.0,
        p14: float = 0.0,
        rng: BlockRandom | np.random.Generator,
    ) -> None:
        self._r = _block_random(rng)
        self._s = 1
        self.set_params(p13=p13, p31=p31, p32=p32, p23=p23, p14=p14)

    def set_params(self, *, p13: float, p31: float, p32: float, p23: float, p14: float) -> None:
        """Change the parameters, keeping the current state."""
        p13, p31, p32, p23, p14 = (_check_p(n, v) for n, v in zip(("p13", "p31", "p32", "p23", "p14"), (p13, p31, p32, p23, p14)))
        if p13 + p14 > 1.0 or p31 + p32 > 1.0:
            raise ValueError(f"need p13 + p14 <= 1 and p31 + p32 <= 1, got {p13}+{p14}, {p31}+{p32}")
        self._p13, self._p13_14, self._p23 = p13, p13 + p14, p23
        self._p31, self._p31_32 = p31, p31 + p32

    @property
    def state(self) -> int:
        """The current state, 1..4 (1 at start)."""
        return self._s

    @property
    def state_name(self) -> str:
        """``gap_tx`` (1), ``burst_tx`` (2), ``burst_loss`` (3) or ``gap_loss`` (4)."""
        return _STATE_NAMES[self._s]

    def lost(self) -> bool:
        """Advance one message; True if it is lost."""
        u = self._r.uniform()
        s = self._s
        if s == 1:
            s = 3 if u < self._p13 else (4 if u < self._p13_14 else 1)
        elif s == 2:
            s = 3 if u < self._p23 else 2
        elif s == 3:
            s = 1 if u < self._p31 else (2 if u < self._p31_32 else 3)
        else:
            s = 1
        self._s = s
        return s >= 3

    def next_probability(self) -> float:
        """P(the next message is lost | the current state), without advancing the chain."""
        s = self._s
        if s == 1:
            return self._p13_14
        if s == 2:
            return self._p23
        if s == 3:
            return 1.0 - self._p31_32
        return 0.0


class Reorderer:
    """tc's reordering: after ``gap - 1`` delayed messages, each is sent at once with probability p.

    Args:
        probability: p in [0, 1].
        correlation: lag-1 correlation of the draws, in [0, 1].
        gap: >= 1 (tc's default 1: every message is a candidate).
        rng: the randomness (one draw per candidate message only, as in the kernel).
    """

    __slots__ = ("_b", "_gap", "_counter")

    def __init__(self, *, probability: float, correlation: float = 0.0, gap: int = 1, rng: BlockRandom | np.random.Generator) -> None:
        self._b = CorrelatedBernoulli(probability=probability, correlation=correlation, rng=rng)
        self._counter = 0
        self.set_params(probability=probability, correlation=correlation, gap=gap)

    def set_params(self, *, probability: float, correlation: float, gap: int) -> None:
        """Change the parameters, keeping the count since the last reordered message."""
        if int(gap) != gap or gap < 1:
            raise ValueError(f"gap: expected an integer >= 1, got {gap!r}")
        self._gap = int(gap)
        self._b.set_params(probability=probability, correlation=correlation)

    def immediate(self) -> bool:
        """Advance one (not lost) message; True if it skips the delay."""
        if self._counter < self._gap - 1 or not self._b.draw():
            self._counter += 1
            return False
        self._counter = 0
        return True


class RateLimiter:
    """tc's rate: serialisation time and the busy link (stateless; the caller keeps the tail time).

    Args:
        rate_bit_s: link rate (bit/s), > 0.
        packet_overhead: bytes added to each message (may be negative).
        cell_size: if > 0, round the length up to whole cells of this many bytes.
        cell_overhead: bytes added to each cell (may be negative).
    """

    __slots__ = ("_rate", "_overhead", "_cell", "_cell_overhead")

    def __init__(self, *, rate_bit_s: float, packet_overhead: int = 0, cell_size: int = 0, cell_overhead: int = 0) -> None:
        if not (math.isfinite(rate_bit_s) and rate_bit_s > 0):
            raise ValueError(f"rate_bit_s: expected a finite rate > 0 (bit/s), got {rate_bit_s!r}")
        if cell_size < 0:
            raise ValueError(f"cell_size: expected >= 0 bytes, got {cell_size!r}")
        self._rate = float(rate_bit_s)
        self._overhead = int(packet_overhead)
        self._cell = int(cell_size)
        self._cell_overhead = int(cell_overhead)

    @property
    def rate_bit_s(self) -> float:
        """The rate (bit/s)."""
        return self._rate

    def wire_bytes(self, *, size_bytes: int) -> int:
        """Bytes the message occupies on the wire (overheads and cells applied), >= 0."""
        n = size_bytes + self._overhead
        if self._cell > 0:
            cells = -(-n // self._cell) if n > 0 else 0
            n = cells * (self._cell + self._cell_overhead)
        return n if n > 0 else 0

    def serialization_s(self, *, size_bytes: int) -> float:
        """Time (s) the message occupies the link: ``wire_bytes * 8 / rate``."""
        return self.wire_bytes(size_bytes=size_bytes) * 8.0 / self._rate

    def schedule(self, *, t_ready: float, size_bytes: int, tail: float) -> float:
        """Arrival time (s) ``max(t_ready, tail) + serialisation``.

        Args:
            t_ready: send time plus the drawn delay (s).
            size_bytes: message size (bytes).
            tail: scheduled arrival of the latest message on the link (s), ``-inf`` if none.
        """
        start = t_ready if t_ready > tail else tail
        return start + self.serialization_s(size_bytes=size_bytes)
