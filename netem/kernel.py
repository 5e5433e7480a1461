"""A compiled (numba) twin of :class:`netem.link.Link`'s ``send`` for the single-process engine.

The engine publishes every vessel's pose on every link at every control sample, and a non-acoustic
link's schedule does not depend on what it carries: so the engine can run each link's sends for a
whole run (or up to a live change) in one compiled call and read off when each copy arrives.
:class:`LinkKernel` does that, with exactly the arithmetic and the random draws of
``netem.link.Link.send`` (the pure-Python model stays the reference: ``tests/test_netem_kernel.py``
checks the two bit for bit on the same seeds, over every feature and live changes).

Randomness: the same six streams as ``Link`` (``SeedSequence(seed).spawn(6)``, PCG64, each made at
its first draw: ``netem.models.stream_generator``), handed out in the same blocks of
``netem.models.BLOCK`` values (``Generator.random`` / ``standard_normal``, drawn in Python when the
compiled sends run dry, at the same points as ``BlockRandom``'s refills, so interleaved uniform and
normal blocks on one stream come out the same).

Per send at ``t = k * h`` (s) the kernel writes the arrival time (s) of the original and of the
duplicate (``inf``: no such copy, or lost), a flag word (``DROP_ORIG``, ``DUP_MADE``, ``DROP_DUP``)
and the loss model's state after the send (``LOSS_STATE_*``).

Not covered (the engine keeps the per-sample ``Link`` path for them): acoustic links (their loss
depends on the true positions, i.e. on the closed loop) and ``revoke`` (shared medium).
Pure: no I/O, no clock.
"""

from __future__ import annotations

from fleet._numba_cache import NO_REFCOUNT, njit  # (before numba is imported)

import math

import numpy as np

from .link import _STREAMS
from .models import BLOCK, PARETO_CLIP, PARETO_MEAN, _INV_CDF, copula_coefficient, stream_generator
from .spec import GilbertElliottLoss, LinkSpec, RandomLoss, StateLoss

__all__ = ["LinkKernel", "DROP_ORIG", "DUP_MADE", "DROP_DUP", "loss_state_name", "kernel_supports"]

DROP_ORIG = 1
"""Flag: the original copy was lost (loss model or cut)."""
DUP_MADE = 2
"""Flag: a duplicate was made."""
DROP_DUP = 4
"""Flag: the duplicate was lost."""

_DIST = {"uniform": 0, "normal": 1, "pareto": 2, "paretonormal": 3}
_LOSS_NONE, _LOSS_RANDOM, _LOSS_GE, _LOSS_STATE = 0, 1, 2, 3
_S_DELAY, _S_LOSS, _S_DUP, _S_REORDER, _S_COPY = 0, 1, 2, 3, 4
_SQRT1_2 = math.sqrt(0.5)
_AHEAD = 15
"""Blocks of uniforms drawn at once for a stream whose spec draws no normals from it (see `LinkKernel.run`)."""
_URING = (_AHEAD + 1) * BLOCK
"""Uniforms held per stream: a ring (a send being rolled back keeps its values while blocks are drawn)."""
_NRING = 2 * BLOCK
"""Normals held per stream: a ring of two blocks."""

# parameter vector P (float64)
(P_IDEAL, P_CUT, P_MU, P_SIGMA, P_DIST, P_DA, P_DB, P_LKIND, P_LP, P_LTHR, P_LA, P_LB, P_GP, P_GR, P_GLB, P_GLG,
 P_P13, P_P1314, P_P23, P_P31, P_P3132, P_DUPON, P_DUPP, P_DUPTHR, P_DUPA, P_DUPB, P_ROON, P_ROP, P_ROTHR, P_ROA,
 P_ROB, P_GAP, P_RATEON, P_RATE, P_OVH, P_CELL, P_CELLOVH, P_FIFO, P_SIZE, P_USE0) = range(40)
# P_USE0 + 2 stream + kind (0 uniform, 1 normal): 1.0 if the spec may draw that kind from that stream
# (a superset; a send draws at most 2 values of a kind from one stream: see `_send_run`)
# state vector S (float64)
(S_TAIL, S_DZ, S_DHAS, S_CZ, S_CHAS, S_LZ, S_LHAS, S_BAD, S_STATE, S_DUPZ, S_DUPHAS, S_ROZ, S_ROHAS,
 S_ROCOUNT) = range(14)


def kernel_supports(spec: LinkSpec) -> bool:
    """True when :class:`LinkKernel` reproduces ``Link`` for ``spec`` (everything but acoustic links)."""
    return spec.acoustic is None


def _threshold(p: float) -> float:
    return -math.inf if p <= 0.0 else (math.inf if p >= 1.0 else _INV_CDF(p))


def _ab(correlation: float) -> tuple[float, float]:
    a = copula_coefficient(correlation)
    return a, math.sqrt(max(0.0, 1.0 - a * a))


def loss_state_name(code: int) -> str | None:
    """``LinkStats.ge_state`` from the kernel's loss-state code (0 none, 1/2 good/bad, 11..14 4-state)."""
    return {1: "good", 2: "bad", 11: "gap_tx", 12: "burst_tx", 13: "burst_loss", 14: "gap_loss"}.get(int(code))


class LinkKernel:
    """One directed link's compiled sender state (see the module docstring).

    Args:
        spec: the impairment (not acoustic).
        seed: the link's seed (as ``Link``'s).
        size_bytes: every message's size (bytes) for the rate limit (the engine's 128).
    """

    def __init__(self, spec: LinkSpec, *, seed: int, size_bytes: int = 128) -> None:
        self.seed = int(seed)
        #: stream m's Generator (`netem.models.stream_generator`, as `Link`'s), made at its first block
        self.gens: list[np.random.Generator | None] = [None] * len(_STREAMS)
        # per stream rings of uniforms and of normals; cnt = [u used, u drawn, n used, n drawn]
        self.ub = np.empty((len(_STREAMS), _URING))  # (a value is read only after it is drawn)
        self.nb = np.empty((len(_STREAMS), _NRING))
        #: per stream, while uniforms are drawn ahead: (its bit generator's state, u drawn) before them
        self._ahead: list[tuple[dict, int] | None] = [None] * len(_STREAMS)
        self.cnt = np.zeros((len(_STREAMS), 4), dtype=np.int64)
        self.p = np.zeros(40 + 2 * len(_STREAMS))
        self.s = np.zeros(14)
        self.s[S_TAIL] = -math.inf
        self.s[S_STATE] = 1.0
        self.size_bytes = int(size_bytes)
        self._work = np.zeros(1, np.int64)  # _send_run's scratch (it allocates nothing: see there)
        self._s0 = np.empty(self.s.shape[0])
        self._used0 = np.empty((len(_STREAMS), 2), np.int64)
        self._loss_kind = _LOSS_NONE
        self.spec = spec
        self.set_spec(spec)

    def set_spec(self, spec: LinkSpec) -> None:
        """The live-change semantics of ``Link.set_spec`` (state kept; a new loss kind starts afresh)."""
        if not kernel_supports(spec):
            raise ValueError("LinkKernel: acoustic links are not compiled (use netem.link.Link)")
        p, s = self.p, self.s
        self.spec = spec
        p[P_IDEAL] = float(spec.is_ideal)
        p[P_CUT] = float(spec.cut)
        p[P_MU], p[P_SIGMA] = spec.delay_s, spec.jitter_s
        p[P_DIST] = _DIST[spec.distribution]
        p[P_DA], p[P_DB] = _ab(spec.delay_correlation)
        loss = spec.loss
        kind = (_LOSS_NONE if loss is None else _LOSS_RANDOM if isinstance(loss, RandomLoss)
                else _LOSS_GE if isinstance(loss, GilbertElliottLoss) else _LOSS_STATE)
        if kind != self._loss_kind or kind == _LOSS_NONE:  # Link makes a new model: its initial state
            s[S_LZ], s[S_LHAS], s[S_BAD], s[S_STATE] = 0.0, 0.0, 0.0, 1.0
        self._loss_kind = kind
        p[P_LKIND] = kind
        if isinstance(loss, RandomLoss):
            p[P_LP] = float(loss.probability)
            p[P_LTHR] = _threshold(p[P_LP])
            p[P_LA], p[P_LB] = _ab(loss.correlation)
        elif isinstance(loss, GilbertElliottLoss):
            assert loss.r is not None
            p[P_GP], p[P_GR], p[P_GLB], p[P_GLG] = loss.p, loss.r, loss.one_minus_h, loss.one_minus_k
        elif isinstance(loss, StateLoss):
            assert loss.p31 is not None
            p[P_P13], p[P_P1314], p[P_P23] = loss.p13, loss.p13 + loss.p14, loss.p23
            p[P_P31], p[P_P3132] = loss.p31, loss.p31 + loss.p32
        p[P_DUPON] = float(spec.duplicate_prob > 0.0)
        p[P_DUPP] = spec.duplicate_prob
        p[P_DUPTHR] = _threshold(spec.duplicate_prob)
        p[P_DUPA], p[P_DUPB] = _ab(spec.duplicate_correlation)
        p[P_ROON] = float(spec.reorder_prob > 0.0)
        p[P_ROP] = spec.reorder_prob
        p[P_ROTHR] = _threshold(spec.reorder_prob)
        p[P_ROA], p[P_ROB] = _ab(spec.reorder_correlation)
        p[P_GAP] = spec.reorder_gap
        p[P_RATEON] = float(spec.rate_bit_s is not None)
        p[P_RATE] = spec.rate_bit_s if spec.rate_bit_s is not None else 1.0
        p[P_OVH], p[P_CELL], p[P_CELLOVH] = spec.packet_overhead, spec.cell_size, spec.cell_overhead
        p[P_FIFO] = float(spec.fifo)
        p[P_SIZE] = self.size_bytes
        live = not spec.is_ideal and not spec.cut
        dup = spec.duplicate_prob > 0.0
        uses = {  # (stream, kind): may draw; correlated Bernoulli draws normals, else uniforms
            (_S_DELAY, 1): spec.jitter_s > 0.0,
            (_S_LOSS, 0): kind != _LOSS_NONE and (kind != _LOSS_RANDOM or p[P_LA] == 0.0),
            (_S_LOSS, 1): kind == _LOSS_RANDOM and p[P_LA] != 0.0,
            (_S_DUP, 0): dup and p[P_DUPA] == 0.0, (_S_DUP, 1): dup and p[P_DUPA] != 0.0,
            (_S_REORDER, 0): spec.reorder_prob > 0.0 and p[P_ROA] == 0.0,
            (_S_REORDER, 1): spec.reorder_prob > 0.0 and p[P_ROA] != 0.0,
            (_S_COPY, 0): dup and kind != _LOSS_NONE, (_S_COPY, 1): dup and spec.jitter_s > 0.0,
        }
        for st in range(len(_STREAMS)):
            for kd in (0, 1):
                p[P_USE0 + 2 * st + kd] = float(live and uses.get((st, kd), False))
            if self._ahead[st] is not None and p[P_USE0 + 2 * st + 1] != 0.0:
                self._give_back(st)

    def _give_back(self, st: int) -> None:
        """Stream st may draw normals from now on: un-draw the uniforms drawn ahead beyond the blocks
        `BlockRandom` would have drawn by now (ceil(used / BLOCK) of them), so that its next normal
        block comes from the same place in the stream (a uniform is one 64-bit output of PCG64)."""
        state, base = self._ahead[st]
        self._ahead[st] = None
        want = -(-int(self.cnt[st, 0]) // BLOCK) * BLOCK
        if want < self.cnt[st, 1]:
            bits = self.gens[st].bit_generator
            bits.state = state
            bits.advance(want - base)
            self.cnt[st, 1] = want

    def run(self, *, k0: int, k1: int, h: float, arr0: np.ndarray, arr1: np.ndarray, flags: np.ndarray,
            loss_state: np.ndarray) -> None:
        """Send one message at every ``t = k h`` (s), k = k0..k1-1, writing index k of the outputs:
        arr0/arr1 (float64, s) the original's and the duplicate's arrival (inf: none or lost),
        flags (int8) and loss_state (int8, see ``loss_state_name``).

        A block is drawn when the compiled sends run dry, as `BlockRandom` draws it. A stream from which
        the spec draws only uniforms gets `_AHEAD` blocks at once (the same values: ``Generator.random``
        reads the stream in order); should a later spec draw normals from it, `set_spec` gives back the
        blocks drawn ahead first."""
        block = BLOCK
        k = int(k0)
        while k < k1:  # the compiled sends stop where a stream runs dry; its block is drawn here
            k, code = _send_run(self.p, self.s, self.ub, self.nb, self.cnt, self._work, self._s0, self._used0, k,
                                int(k1), h, arr0, arr1, flags, loss_state)
            if code < 0:
                continue
            st, cnt = code // 2, self.cnt
            gen = self.gens[st]
            if gen is None:
                gen = self.gens[st] = stream_generator(seed=self.seed, stream=st)
            if code % 2 == 0:
                if self.p[P_USE0 + 2 * st + 1] == 0.0:  # no normals from this stream: blocks ahead
                    self._ahead[st] = (gen.bit_generator.state, int(cnt[st, 1]))
                    vals = gen.random(_AHEAD * block)
                else:
                    vals = gen.random(block)
                pos = int(cnt[st, 1] % _URING)
                first = min(vals.size, _URING - pos)
                self.ub[st, pos:pos + first] = vals[:first]
                self.ub[st, :vals.size - first] = vals[first:]
                cnt[st, 1] += vals.size
            else:
                if self._ahead[st] is not None:  # (the spec's flags would be wrong)
                    raise AssertionError("netem.kernel: normals drawn from a stream its spec draws none from")
                pos = cnt[st, 3] % _NRING
                self.nb[st, pos:pos + block] = gen.standard_normal(block)
                cnt[st, 3] += block


@njit(cache=True, inline="always")
def _uniform(ub, bi, need, st):
    """The stream's next uniform; if its blocks are used up, flag the refill in `need` (the send is
    then rolled back, the block drawn, and the send done again: `_send_run`)."""
    used = bi[st, 0]
    if used == bi[st, 1]:
        if need[0] == 0:
            need[0] = 1 + 2 * st
        return 0.5
    bi[st, 0] = used + 1
    return ub[st, used % _URING]  # (a constant divisor: a mask, not a division)


@njit(cache=True, inline="always")
def _normal(nb, bi, need, st):
    """The stream's next standard normal (see `_uniform`)."""
    used = bi[st, 2]
    if used == bi[st, 3]:
        if need[0] == 0:
            need[0] = 2 + 2 * st
        return 0.0
    bi[st, 2] = used + 1
    return nb[st, used % _NRING]


@njit(cache=True, inline="always")
def _corr_next(s, iz, ihas, a, b, nb, bi, need, st):
    """CorrelatedNormal.next: state z at s[iz], "has a value" at s[ihas]."""
    e = _normal(nb, bi, need, st)
    if s[ihas] == 0.0 or a == 0.0:
        z = e
    else:
        z = a * s[iz] + b * e
    s[iz] = z
    s[ihas] = 1.0
    return z


@njit(cache=True, inline="always")
def _bernoulli(s, iz, ihas, prob, thr, a, b, ub, nb, bi, need, st):
    """CorrelatedBernoulli.draw."""
    if a == 0.0:
        return _uniform(ub, bi, need, st) < prob
    return _corr_next(s, iz, ihas, a, b, nb, bi, need, st) < thr


@njit(cache=True, inline="always")
def _pareto_raw(z):
    q = 0.5 * math.erfc(z * _SQRT1_2)
    if q <= 0.0:
        return PARETO_CLIP
    v = (4.0 / 3.0) * (q ** (-1.0 / 3.0) - 1.5)
    return v if v < PARETO_CLIP else PARETO_CLIP


@njit(cache=True, inline="always")
def _standard(dist, z):
    if dist == 0:
        return math.erf(z * _SQRT1_2)
    if dist == 1:
        return z
    if dist == 2:
        return _pareto_raw(z) - PARETO_MEAN
    return 0.25 * z + 0.75 * (_pareto_raw(z) - PARETO_MEAN)


@njit(cache=True, inline="always")
def _delay(p, s, iz, ihas, nb, bi, need, st):
    """DelayModel.draw (Link uses the constant delay, no draw, when the jitter is 0)."""
    sigma = p[P_SIGMA]
    if sigma == 0.0:
        return p[P_MU]
    d = p[P_MU] + sigma * _standard(int(p[P_DIST]), _corr_next(s, iz, ihas, p[P_DA], p[P_DB], nb, bi, need, st))
    return d if d > 0.0 else 0.0


@njit(cache=True, inline="always")
def _lost(p, s, ub, nb, bi, need):
    """The loss model's draw for the original (CorrelatedBernoulli.draw / GilbertElliott.lost / FourStateMarkov.lost)."""
    kind = int(p[P_LKIND])
    if kind == 1:
        return _bernoulli(s, S_LZ, S_LHAS, p[P_LP], p[P_LTHR], p[P_LA], p[P_LB], ub, nb, bi, need, _S_LOSS)
    if kind == 2:
        u = _uniform(ub, bi, need, _S_LOSS)
        if s[S_BAD] != 0.0:
            if u < p[P_GR]:
                s[S_BAD] = 0.0
        elif u < p[P_GP]:
            s[S_BAD] = 1.0
        q = p[P_GLB] if s[S_BAD] != 0.0 else p[P_GLG]
        if q <= 0.0:
            return False
        if q >= 1.0:
            return True
        return _uniform(ub, bi, need, _S_LOSS) < q
    u = _uniform(ub, bi, need, _S_LOSS)
    st = int(s[S_STATE])
    if st == 1:
        st = 3 if u < p[P_P13] else (4 if u < p[P_P1314] else 1)
    elif st == 2:
        st = 3 if u < p[P_P23] else 2
    elif st == 3:
        st = 1 if u < p[P_P31] else (2 if u < p[P_P3132] else 3)
    else:
        st = 1
    s[S_STATE] = st
    return st >= 3


@njit(cache=True, inline="always")
def _next_probability(p, s):
    """The loss model's next_probability() (for the duplicate copy)."""
    kind = int(p[P_LKIND])
    if kind == 0:
        return 0.0
    if kind == 1:
        prob = p[P_LP]
        a, b = p[P_LA], p[P_LB]
        if a == 0.0 or s[S_LHAS] == 0.0 or prob <= 0.0 or prob >= 1.0:
            return prob
        z = s[S_LZ]
        if b == 0.0:
            return 1.0 if z < p[P_LTHR] else 0.0
        return 0.5 * math.erfc(-((p[P_LTHR] - a * z) / b) * _SQRT1_2)
    if kind == 2:
        if s[S_BAD] != 0.0:
            return p[P_GR] * p[P_GLG] + (1.0 - p[P_GR]) * p[P_GLB]
        return p[P_GP] * p[P_GLB] + (1.0 - p[P_GP]) * p[P_GLG]
    st = int(s[S_STATE])
    if st == 1:
        return p[P_P1314]
    if st == 2:
        return p[P_P23]
    if st == 3:
        return 1.0 - p[P_P3132]
    return 0.0


@njit(cache=True, inline="always")
def _schedule(p, s, t, d, ub, nb, bi, need):
    """Link._schedule: the arrival time (s) of a copy that survived."""
    if p[P_ROON] != 0.0:
        gap = int(p[P_GAP])
        if s[S_ROCOUNT] < gap - 1 or not _bernoulli(s, S_ROZ, S_ROHAS, p[P_ROP], p[P_ROTHR], p[P_ROA], p[P_ROB],
                                                   ub, nb, bi, need, _S_REORDER):
            s[S_ROCOUNT] += 1.0
        else:
            s[S_ROCOUNT] = 0.0
            return t
    arrival = t + d
    tail = s[S_TAIL]
    if p[P_RATEON] != 0.0:
        n = int(p[P_SIZE]) + int(p[P_OVH])
        cell = int(p[P_CELL])
        if cell > 0:
            cells = -(-n // cell) if n > 0 else 0
            n = cells * (cell + int(p[P_CELLOVH]))
        if n < 0:
            n = 0
        start = arrival if arrival > tail else tail
        arrival = start + n * 8.0 / p[P_RATE]
    elif p[P_FIFO] != 0.0 and arrival < tail:
        arrival = tail
    if arrival > tail:
        s[S_TAIL] = arrival
    return arrival


@njit(cache=True, inline="always")
def _loss_code(p, s):
    kind = int(p[P_LKIND])
    if kind == 2:
        return 2 if s[S_BAD] != 0.0 else 1
    if kind == 3:
        return 10 + int(s[S_STATE])
    return 0


@njit(cache=True, inline="always")
def _send_one(p, s, ub, nb, bi, need, k, h, arr0, arr1, flags, loss_state):
    """Link.send of one message at t = k h (s), writing index k of the outputs."""
    inf = math.inf
    t = k * h
    arr0[k] = inf
    arr1[k] = inf
    f = 0
    if p[P_IDEAL] != 0.0:
        arr0[k] = t
    elif p[P_CUT] != 0.0:
        f = DROP_ORIG
    else:
        dup = p[P_DUPON] != 0.0 and _bernoulli(s, S_DUPZ, S_DUPHAS, p[P_DUPP], p[P_DUPTHR], p[P_DUPA],
                                               p[P_DUPB], ub, nb, bi, need, _S_DUP)
        d = _delay(p, s, S_DZ, S_DHAS, nb, bi, need, _S_DELAY)
        if p[P_LKIND] != 0.0 and _lost(p, s, ub, nb, bi, need):
            f |= DROP_ORIG
        else:
            arr0[k] = _schedule(p, s, t, d, ub, nb, bi, need)
        if dup:
            f |= DUP_MADE
            d = _delay(p, s, S_CZ, S_CHAS, nb, bi, need, _S_COPY)
            q = _next_probability(p, s)
            if q > 0.0 and (q >= 1.0 or _uniform(ub, bi, need, _S_COPY) < q):
                f |= DROP_DUP
            else:
                arr1[k] = _schedule(p, s, t, d, ub, nb, bi, need)
    flags[k] = f
    loss_state[k] = _loss_code(p, s)


@njit(cache=True, **NO_REFCOUNT)
def _send_run(p, s, ub, nb, bi, need, s0, used0, k0, k1, h, arr0, arr1, flags, loss_state):
    """Sends k0..k1-1, up to the first that runs out of random values: that send is rolled back
    (state and counters) and (its k, the block it needs: 2 stream + kind) returned, for the caller to
    draw the block from the stream's Generator and call again; (k1, -1) when all are done. So every
    block is drawn at the moment `BlockRandom` would draw it (after the same earlier blocks). The
    Generators stay in Python: handing numba a tuple of them costs ~0.1 ms per call.

    need, s0, used0: scratch (1,) int64, like s, (streams, 2) int64. Compiled without numba's
    reference counting (`fleet._numba_cache.NO_REFCOUNT`: it allocates nothing): with it, every array
    handed to the inlined helpers costs an atomic increment and decrement per send (55 ns of an ideal
    send's 57)."""
    k = k0
    while k < k1:
        # sends that surely find their values (at most 2 of a kind per stream per send): no saving
        sure = k1 - k
        for st in range(bi.shape[0]):
            for kd in range(2):
                if p[P_USE0 + 2 * st + kd] != 0.0:
                    left = (bi[st, 2 * kd + 1] - bi[st, 2 * kd]) // 2
                    if left < sure:
                        sure = left
        if sure > 0:
            need[0] = 0
            for kk in range(k, k + sure):
                _send_one(p, s, ub, nb, bi, need, kk, h, arr0, arr1, flags, loss_state)
            if need[0] != 0:
                raise AssertionError("netem.kernel: a stream drew values its spec does not use")
            k += sure
            continue
        for c in range(s.shape[0]):
            s0[c] = s[c]
        for st in range(bi.shape[0]):
            used0[st, 0] = bi[st, 0]
            used0[st, 1] = bi[st, 2]
        need[0] = 0
        _send_one(p, s, ub, nb, bi, need, k, h, arr0, arr1, flags, loss_state)
        if need[0] == 0:
            k += 1
            continue
        for c in range(s.shape[0]):
            s[c] = s0[c]
        for st in range(bi.shape[0]):
            bi[st, 0] = used0[st, 0]
            bi[st, 2] = used0[st, 1]
        return k, need[0] - 1
    return k1, -1
