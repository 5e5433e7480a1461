"""Statistical properties of netem links against independent expectations.

Every tolerance is derived from the sample size and written next to the test. The general rule:
an estimator with (asymptotic) standard deviation s is accepted within 5 s. With the fixed seeds
used here each test is deterministic; the 5-sigma margin is what makes the expectation, not the
seed, the thing being tested (a false alarm would need a 5-sigma event, p ~ 6e-7).

Sources of the expectations (computed here, not taken from the implementation):
* Bernoulli: the binomial variance p (1 - p) / n.
* Correlated streams (Gaussian AR(1) with coefficient a, the documented copula): by Lancaster's
  theorem the maximal correlation between functions of z[k] and of z[k+j] is a^j, so for a
  function g of z[k] alone var(mean) <= var(g) / n * (1 + 2 sum_j a^j) = var(g) / n * (1 + a)/(1 - a);
  for g of the pair (z[k], z[k+1]), blocks j >= 2 apart are separated by lag j - 1, so
  var(mean) <= var(g) / n * (1 + 2 (1 + sum_{j>=2} a^(j-1))) = var(g) / n * (3 + 2 a / (1 - a)).
* Markov loss models: the stationary distribution from the transition matrix (numpy.linalg), and the
  asymptotic covariance of additive functionals of a finite Markov chain through the fundamental
  matrix Z = (I - P + 1 pi^T)^-1:  Sigma = C0 + C1 + C1^T with C0 = Fc^T D Fc, C1 = Fc^T D (Z - I) Fc
  (D = diag(pi), Fc the centred functions). The mean burst length is a ratio of two such means;
  its variance comes from the delta method.
* Delay distributions: moments by quadrature of the documented quantile functions, re-implemented
  here from their definitions with scipy.special; variance of the sample variance (mu4 - s^4) / n.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, special, stats

from netem import Delivery, Link, parse_link_spec
from netem.models import BlockRandom, CorrelatedBernoulli, CorrelatedNormal, FourStateMarkov, GilbertElliott, TcCorrelatedUniform

N = 100_000  # messages per statistical case (>= 1e5)
N_AR = 200_000  # for the Bartlett test, whose power check needs the larger sample
DT = 0.01  # s between sends
K = 5.0  # sigmas


def run(text: str, *, n: int = N, seed: int = 1, size_bytes: int = 128, dt: float = DT) -> tuple[Link, list[Delivery]]:
    link = Link(parse_link_spec(text), seed=seed)
    send = link.send
    for k in range(n):
        send(t=k * dt, payload=k, size_bytes=size_bytes)
    return link, link.deliver(t=1e12)


def lost(deliveries: list[Delivery], n: int) -> np.ndarray:
    got = np.zeros(n, dtype=bool)
    got[[d.payload for d in deliveries if not d.duplicate]] = True
    return ~got


def delays_in_send_order(deliveries: list[Delivery], n: int) -> np.ndarray:
    d = np.full(n, np.nan)
    for x in deliveries:
        d[x.payload] = x.t_arrival - x.t_sent
    return d


def copula_a(rho: float) -> float:
    """The documented AR(1) coefficient for a lag-1 uniform correlation rho."""
    return 2.0 * math.sin(math.pi * rho / 6.0)


# ------------------------------------------------------------------------------------ Bernoulli


@pytest.mark.parametrize("p", [0.01, 0.1, 0.5])
def test_bernoulli_loss_rate(p: float) -> None:
    link, out = run(f"loss {100 * p}%")
    # binomial: sd of the observed rate = sqrt(p (1 - p) / n)
    tol = K * math.sqrt(p * (1 - p) / N)
    rate = link.stats.dropped / N
    assert abs(rate - p) < tol
    assert link.stats.delivered == len(out) == N - link.stats.dropped


def test_correlated_loss_keeps_rate_and_makes_runs() -> None:
    p, rho = 0.1, 0.5
    link, out = run(f"loss {100 * p}% {100 * rho}%")
    L = lost(out, N)
    a = copula_a(rho)
    # marginal rate stays p (tc's recurrence would lower it); Lancaster bound (1 + a) / (1 - a)
    tol_rate = K * math.sqrt(p * (1 - p) / N * (1 + a) / (1 - a))
    assert abs(L.mean() - p) < tol_rate
    # P(lost k and lost k+1) = bivariate normal cdf at (c, c), corr a, c = Phi^-1(p)
    c = special.ndtri(p)
    q = stats.multivariate_normal(mean=[0, 0], cov=[[1, a], [a, 1]]).cdf([c, c])
    tol_q = K * math.sqrt(q * (1 - q) / (N - 1) * (3 + 2 * a / (1 - a)))
    q_hat = np.mean(L[:-1] & L[1:])
    assert abs(q_hat - q) < tol_q
    # the test has power: independence (p^2) would be far outside the tolerance
    assert abs(q - p * p) > 3 * tol_q


def test_uncorrelated_loss_has_no_runs() -> None:
    p = 0.2
    _, out = run(f"loss {100 * p}%")
    L = lost(out, N)
    # pairs (k, k+1): g = L_k L_{k+1} has mean p^2; g_k and g_{k+1} share L_{k+1}:
    # var(sum g)/n = v + 2 cov = p^2(1-p^2) + 2 (p^3 - p^4)
    v = p**2 * (1 - p**2) + 2 * (p**3 - p**4)
    assert abs(np.mean(L[:-1] & L[1:]) - p * p) < K * math.sqrt(v / (N - 1))


# ------------------------------------------------------------------------------- Markov models


def stationary(P: np.ndarray) -> np.ndarray:
    """Left eigenvector of P for eigenvalue 1, normalised to sum 1."""
    w, v = np.linalg.eig(P.T)
    i = int(np.argmin(np.abs(w - 1.0)))
    pi = np.real(v[:, i])
    return pi / pi.sum()


def asymptotic_cov(P: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Means pi^T F and asymptotic covariance of sqrt(n) (sample means - means) for a chain P."""
    m = P.shape[0]
    pi = stationary(P)
    Z = np.linalg.inv(np.eye(m) - P + np.outer(np.ones(m), pi))
    Fc = F - pi @ F
    D = np.diag(pi)
    C0 = Fc.T @ D @ Fc
    C1 = Fc.T @ D @ (Z - np.eye(m)) @ Fc
    return pi @ F, C0 + C1 + C1.T


def pair_chain(Q: np.ndarray) -> np.ndarray:
    """Transition matrix of (X[k-1], X[k]) for a chain Q on m states (index x * m + y)."""
    m = Q.shape[0]
    R = np.zeros((m * m, m * m))
    for x in range(m):
        for y in range(m):
            R[x * m + y, y * m : (y + 1) * m] = Q[y]
    return R


def loss_run_expectations(Q: np.ndarray, lossy: np.ndarray, n: int) -> tuple[float, float, float, float]:
    """(loss rate, its tolerance, mean burst length, its tolerance) for a chain Q whose state says lost or not."""
    m = Q.shape[0]
    R = pair_chain(Q)
    f_loss = np.array([lossy[y] for x in range(m) for y in range(m)], dtype=float)
    f_start = np.array([(1 - lossy[x]) * lossy[y] for x in range(m) for y in range(m)], dtype=float)
    mean, cov = asymptotic_cov(R, np.column_stack([f_loss, f_start]))
    A, B = mean
    grad = np.array([1 / B, -A / B**2])  # delta method for A / B
    return A, K * math.sqrt(cov[0, 0] / n), A / B, K * math.sqrt(grad @ cov @ grad / n)


def observed_runs(L: np.ndarray) -> tuple[float, float]:
    starts = np.count_nonzero(~L[:-1] & L[1:])
    return float(L.mean()), float(np.count_nonzero(L[1:]) / starts)


def ge_augmented(p: float, r: float, h1: float, k1: float) -> tuple[np.ndarray, np.ndarray]:
    """The chain (state, lost) of Gilbert-Elliott: states G0, G1, B0, B1."""
    T = np.array([[1 - p, p], [r, 1 - r]])
    e = np.array([k1, h1])  # loss probability in G, B
    Q = np.zeros((4, 4))
    for s in range(2):
        for l in range(2):
            for s2 in range(2):
                Q[2 * s + l, 2 * s2 + 1] = T[s, s2] * e[s2]
                Q[2 * s + l, 2 * s2 + 0] = T[s, s2] * (1 - e[s2])
    return Q, np.array([0, 1, 0, 1])


def test_gilbert_simple_closed_form() -> None:
    p, r = 0.05, 0.30
    link, out = run(f"loss gemodel {100 * p}% {100 * r}%")
    L = lost(out, N)
    Q, lossy = ge_augmented(p, r, 1.0, 0.0)
    rate, tol_rate, burst, tol_burst = loss_run_expectations(Q, lossy, N)
    # the closed form of the simple Gilbert model: loss = p / (p + r), bursts geometric of mean 1/r
    assert rate == pytest.approx(p / (p + r), rel=1e-12) and burst == pytest.approx(1 / r, rel=1e-12)
    got_rate, got_burst = observed_runs(L)
    assert abs(got_rate - p / (p + r)) < tol_rate
    assert abs(got_burst - 1 / r) < tol_burst
    assert link.stats.ge_state in ("good", "bad")


def test_gilbert_elliott_general() -> None:
    p, r, h1, k1 = 0.02, 0.20, 0.70, 0.01
    _, out = run(f"loss gemodel {100 * p}% {100 * r}% {100 * h1}% {100 * k1}%")
    L = lost(out, N)
    Q, lossy = ge_augmented(p, r, h1, k1)
    rate, tol_rate, burst, tol_burst = loss_run_expectations(Q, lossy, N)
    # closed form of the stationary loss rate: (r (1-k) + p (1-h)) / (p + r)
    assert rate == pytest.approx((r * k1 + p * h1) / (p + r), rel=1e-12)
    # mean burst = P(L=1) / P(L_prev=0, L=1), with P(0, 1) = sum pi_s (1 - e_s) T_ss' e_s'
    T = np.array([[1 - p, p], [r, 1 - r]])
    e = np.array([k1, h1])
    pi = np.array([r, p]) / (p + r)
    p01 = float(np.sum(pi[:, None] * (1 - e)[:, None] * T * e[None, :]))
    assert burst == pytest.approx(rate / p01, rel=1e-9)
    got_rate, got_burst = observed_runs(L)
    assert abs(got_rate - rate) < tol_rate
    assert abs(got_burst - burst) < tol_burst


def test_four_state_markov() -> None:
    p13, p31, p32, p23, p14 = 0.02, 0.30, 0.10, 0.20, 0.01
    link, out = run(f"loss state {100 * p13}% {100 * p31}% {100 * p32}% {100 * p23}% {100 * p14}%")
    L = lost(out, N)
    # states 1..4 -> index 0..3; the transition matrix of man tc-netem's model
    P = np.array(
        [
            [1 - p13 - p14, 0.0, p13, p14],
            [0.0, 1 - p23, p23, 0.0],
            [p31, p32, 1 - p31 - p32, 0.0],
            [1.0, 0.0, 0.0, 0.0],
        ]
    )
    lossy = np.array([0, 0, 1, 1])
    pi = stationary(P)
    assert np.allclose(pi @ P, pi)
    rate, tol_rate, burst, tol_burst = loss_run_expectations(P, lossy, N)
    assert rate == pytest.approx(pi[2] + pi[3], rel=1e-9)
    # mean burst = (pi3 + pi4) / sum_{s in 1,2} pi_s sum_{s' in 3,4} P_ss'
    assert burst == pytest.approx((pi[2] + pi[3]) / (pi[0] * (p13 + p14) + pi[1] * p23), rel=1e-9)
    got_rate, got_burst = observed_runs(L)
    assert abs(got_rate - rate) < tol_rate
    assert abs(got_burst - burst) < tol_burst
    assert link.stats.ge_state in ("gap_tx", "burst_tx", "burst_loss", "gap_loss")


def test_four_state_defaults_are_bernoulli() -> None:
    # loss state P13 alone = Bernoulli(p13) (p31 = 1 - p13 makes the chain memoryless)
    p = 0.07
    _, out = run(f"loss state {100 * p}%")
    L = lost(out, N)
    assert abs(L.mean() - p) < K * math.sqrt(p * (1 - p) / N)
    v = p**2 * (1 - p**2) + 2 * (p**3 - p**4)  # as in test_uncorrelated_loss_has_no_runs
    assert abs(np.mean(L[:-1] & L[1:]) - p * p) < K * math.sqrt(v / (N - 1))


@pytest.mark.parametrize(
    "make",
    [
        lambda r: CorrelatedBernoulli(probability=0.1, correlation=0.6, rng=r),
        lambda r: GilbertElliott(p=0.02, r=0.2, one_minus_h=0.7, one_minus_k=0.01, rng=r),
        lambda r: FourStateMarkov(p13=0.02, p31=0.3, p32=0.1, p23=0.2, p14=0.01, rng=r),
    ],
    ids=["correlated-bernoulli", "gemodel", "4-state"],
)
def test_next_probability_predicts_the_next_loss(make) -> None:
    # q_k = next_probability() before step k is P(L_k = 1 | past), so M = sum (L_k - q_k) is a martingale
    # with var(M) = E sum q_k (1 - q_k): |M| < 5 sqrt(sum q_k (1 - q_k)). Conditioned on the runs (q_k large
    # inside bursts), this is far sharper than comparing with the stationary rate.
    model = make(np.random.default_rng(17))
    step = model.draw if isinstance(model, CorrelatedBernoulli) else model.lost
    q = np.empty(N)
    L = np.empty(N, dtype=bool)
    for k in range(N):
        q[k] = model.next_probability()
        L[k] = step()
    assert abs((L - q).sum()) < K * math.sqrt(np.sum(q * (1 - q)))
    # power: q varies with the state, and inside runs it predicts far better than the mean rate
    assert q.std() > 0.05
    assert abs((L[q > 0.3] - L.mean()).sum()) > 10 * math.sqrt(np.sum(q[q > 0.3] * (1 - q[q > 0.3])))


# --------------------------------------------------------------------------- delay distributions

CLIP = 32767 / 8192  # tc's int16 table limit / NETEM_DIST_SCALE


def _pareto_raw(p: np.ndarray | float) -> np.ndarray:
    return np.minimum((4 / 3) * ((1 - np.asarray(p)) ** (-1 / 3) - 1.5), CLIP)


P_KINK = 1 - (1.5 + 0.75 * CLIP) ** -3  # the quantile level where tc's pareto table saturates
PARETO_M = integrate.quad(lambda p: float(_pareto_raw(p)), 0, 1, points=[P_KINK], limit=200)[0]


def quantile(name: str, p: np.ndarray | float) -> np.ndarray:
    """The documented standardised quantile functions (netem.models docstring)."""
    if name == "uniform":
        return 2 * np.asarray(p) - 1
    if name == "normal":
        return special.ndtri(p)
    if name == "pareto":
        return _pareto_raw(p) - PARETO_M
    if name == "paretonormal":
        return 0.25 * special.ndtri(p) + 0.75 * (_pareto_raw(p) - PARETO_M)
    raise AssertionError(name)


def moments(name: str) -> tuple[float, float, float]:
    """(mean, variance, 4th central moment) of the standardised variable, by quadrature."""
    q = lambda p, k=1, c=0.0: float((quantile(name, p) - c) ** k)  # noqa: E731
    kw = dict(points=[P_KINK, 0.5], limit=400)
    m = integrate.quad(q, 0, 1, **kw)[0]
    v = integrate.quad(lambda p: q(p, 2, m), 0, 1, **kw)[0]
    m4 = integrate.quad(lambda p: q(p, 4, m), 0, 1, **kw)[0]
    return m, v, m4


def cdf(name: str):
    if name == "uniform":
        return lambda x: np.clip((x + 1) / 2, 0, 1)
    if name == "normal":
        return special.ndtr
    if name == "paretonormal":  # no closed form: invert the (strictly increasing) quantile on a fine grid
        z = np.linspace(-9, 9, 400_001)
        qx = 0.25 * z + 0.75 * (np.minimum((4 / 3) * (special.ndtr(-z) ** (-1 / 3) - 1.5), CLIP) - PARETO_M)
        return lambda x: np.interp(x, qx, special.ndtr(z))
    raise AssertionError(name)


MU, SIGMA = 1.0, 0.1  # s; the delay never comes near 0, so clamping plays no part
N_DELAY = 100_000


@pytest.mark.parametrize("name", ["uniform", "normal", "pareto", "paretonormal"])
def test_delay_distribution(name: str) -> None:
    _, out = run(f"delay {MU}s {SIGMA}s distribution {name}", n=N_DELAY)
    x = (np.array([d.t_arrival - d.t_sent for d in out]) - MU) / SIGMA
    assert len(x) == N_DELAY
    m, v, m4 = moments(name)
    assert abs(m) < 1e-9  # the definitions are centred: mean delay = delay
    # mean: sd sqrt(v / n); variance: sd of the sample variance sqrt((mu4 - v^2) / n)
    assert abs(x.mean() - 0.0) < K * math.sqrt(v / N_DELAY)
    assert abs(x.var() - v) < K * math.sqrt((m4 - v * v) / N_DELAY)
    if name == "pareto":
        # tc's table saturates: an atom of mass 1 - P_KINK at CLIP - M; KS on the continuous part
        atom = x > CLIP - PARETO_M - 1e-9
        w = 1 - P_KINK
        assert abs(atom.mean() - w) < K * math.sqrt(w * (1 - w) / N_DELAY)
        F = lambda y: (1 - (1.5 + 0.75 * (y + PARETO_M)) ** -3) / P_KINK  # noqa: E731
        assert stats.kstest(x[~atom], F).pvalue > 1e-3
    else:
        assert stats.kstest(x, cdf(name)).pvalue > 1e-3
    if name == "normal":  # the KS test has power: normal delays are not uniform of the same std
        s3 = math.sqrt(3)
        assert stats.kstest(x, lambda y: np.clip((y + s3) / (2 * s3), 0, 1)).pvalue < 1e-6


def test_std_factors_documented_in_models() -> None:
    from netem.models import DELAY_STD_FACTOR

    for name in ("uniform", "normal", "pareto", "paretonormal"):
        assert DELAY_STD_FACTOR[name] == pytest.approx(math.sqrt(moments(name)[1]), rel=2e-3 if name == "normal" else 1e-6)


def test_negative_delays_are_clamped_to_zero() -> None:
    _, out = run("delay 1ms 10ms distribution normal", n=10_000)
    d = np.array([x.t_arrival - x.t_sent for x in out])
    assert d.min() == 0.0 and np.mean(d == 0.0) > 0.4  # P(1ms + 10ms Z < 0) = Phi(-0.1) = 0.46


# --------------------------------------------------------------------------------- correlation


@pytest.mark.parametrize("name", ["uniform", "normal"])
@pytest.mark.parametrize("rho", [0.0, 0.5, 0.9])
def test_delay_correlation_is_lag1_correlation_of_the_uniforms(name: str, rho: float) -> None:
    _, out = run(f"delay {MU}s {SIGMA}s {100 * rho}% distribution {name}")
    x = (delays_in_send_order(out, N) - MU) / SIGMA
    u = (x + 1) / 2 if name == "uniform" else special.ndtr(x)
    c = u - 0.5
    g = 12 * c[:-1] * c[1:]  # E[g] = corr(u_k, u_k+1) since E u = 1/2, var u = 1/12
    if rho == 0.0:
        # iid: E[g^2] = 144 E[c^2]^2 = 1 and consecutive g are uncorrelated -> sd 1/sqrt(n)
        tol = K / math.sqrt(N - 1)
    else:
        # E[g^2] <= 144 sqrt(E c^4 E c^4) = 144 / 80 = 1.8; pair-function Lancaster bound
        a = copula_a(rho)
        tol = K * math.sqrt(1.8 * (3 + 2 * a / (1 - a)) / (N - 1))
    assert abs(g.mean() - rho) < tol
    if name == "uniform":  # for uniform delays it is also the Pearson autocorrelation of the delays
        assert abs(np.corrcoef(x[:-1], x[1:])[0, 1] - rho) < tol + 1e-3


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_normal_delays_are_the_gaussian_ar1_with_the_copula_coefficient(rho: float) -> None:
    # For 'normal' the standardised delay is z itself, a Gaussian AR(1) of coefficient a = 2 sin(pi rho / 6);
    # the lag-1 sample autocorrelation of a Gaussian AR(1) has asymptotic variance (1 - a^2) / n (Bartlett).
    # This separates a from the naive choice a = rho (0.518 vs 0.5 at rho = 0.5: ~9 sd apart).
    _, out = run(f"delay {MU}s {SIGMA}s {100 * rho}% distribution normal", n=N_AR)
    x = (delays_in_send_order(out, N_AR) - MU) / SIGMA
    a = copula_a(rho)
    r1 = np.corrcoef(x[:-1], x[1:])[0, 1]
    tol = K * math.sqrt((1 - a * a) / N_AR)
    assert abs(r1 - a) < tol
    assert abs(rho - a) > 1.5 * tol  # power against a = rho


def test_copula_keeps_the_uniform_marginal_tc_does_not() -> None:
    rho, n, thin = 0.5, 100_000, 10  # thinning: residual correlation a^10 ~ 1e-3, negligible for KS
    cop = CorrelatedNormal(correlation=rho, rng=BlockRandom(np.random.default_rng(5)))
    u = np.array([cop.next_uniform() for _ in range(n * thin)])[::thin]
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    tc = TcCorrelatedUniform(correlation=rho, rng=np.random.default_rng(5))
    v = np.array([tc.next() for _ in range(n * thin)])
    # tc's recurrence: var = (1 - rho) / (12 (1 + rho)) = 1/36, not 1/12, and KS rejects uniformity
    assert v.var() == pytest.approx((1 - rho) / (12 * (1 + rho)), rel=0.02)
    assert stats.kstest(v[::thin], "uniform").pvalue < 1e-6
    # ... while both have the intended lag-1 autocorrelation
    assert np.corrcoef(v[:-1], v[1:])[0, 1] == pytest.approx(rho, abs=0.01)


# ------------------------------------------------------------------------- duplicate, reorder


@pytest.mark.parametrize("corr", [0.0, 0.5])
def test_duplicate_rate(corr: float) -> None:
    p = 0.05
    link, out = run(f"duplicate {100 * p}% {100 * corr}%")
    a = copula_a(corr)
    tol = K * math.sqrt(p * (1 - p) / N * (1 + a) / (1 - a))  # binomial, Lancaster-inflated if correlated
    s = link.stats
    assert abs(s.duplicated / N - p) < tol
    assert sum(d.duplicate for d in out) == s.duplicated and len(out) == N + s.duplicated
    # a duplicate carries the same payload object as its original
    originals = {d.payload: d for d in out if not d.duplicate}
    assert all(d.payload in originals for d in out if d.duplicate)


def test_duplicate_copies_meet_the_loss() -> None:
    # under Bernoulli loss p a duplicate copy is lost with probability p, independently of its original
    p, d = 0.2, 0.5
    link, out = run(f"loss {100 * p}% duplicate {100 * d}%")
    s = link.stats
    copies_delivered = sum(x.duplicate for x in out)
    copies_lost = s.duplicated - copies_delivered
    assert abs(copies_lost / s.duplicated - p) < K * math.sqrt(p * (1 - p) / s.duplicated)  # binomial
    originals_lost = s.dropped - copies_lost
    assert abs(originals_lost / N - p) < K * math.sqrt(p * (1 - p) / N)
    # a channel in a state that loses everything loses the copies too
    link, out = run("loss gemodel 100% 0% duplicate 50%", n=1000)
    assert out == [] and link.stats.dropped == 1000 + link.stats.duplicated


def test_reorder_rate_gap_1() -> None:
    p = 0.25
    link, out = run(f"delay 100ms reorder {100 * p}%")
    immediate = np.array([d.t_arrival == d.t_sent for d in out])
    assert abs(immediate.mean() - p) < K * math.sqrt(p * (1 - p) / N)  # binomial
    # messages sent at once overtake the ~10 still in flight: RFC 4737 counts those as reordered
    assert link.stats.reordered > 0


def test_reorder_rate_with_gap() -> None:
    p, gap = 0.25, 5
    _, out = run(f"delay 100ms reorder {100 * p}% gap {gap}")
    imm = np.zeros(N, dtype=bool)
    for d in out:
        imm[d.payload] = d.t_arrival == d.t_sent
    assert not imm[: gap - 1].any()  # tc: the first gap-1 messages are always delayed
    # renewal: a cycle is gap-1 forced delays plus a geometric number of trials (mean 1/p, var (1-p)/p^2);
    # rate = 1/mu, sd of the rate sqrt(var / (mu^3 n)) (renewal CLT)
    mu, var = gap - 1 + 1 / p, (1 - p) / p**2
    assert abs(imm.mean() - 1 / mu) < K * math.sqrt(var / (mu**3 * N))
    # and between two reordered messages there are always >= gap - 1 delayed ones
    idx = np.flatnonzero(imm)
    assert np.diff(idx).min() >= gap


# ------------------------------------------------------------------------------------- rate


@pytest.mark.parametrize(
    "text, sizes",
    [("rate 1mbit", "fixed"), ("delay 20ms 5ms rate 1mbit", "random"), ("delay 20ms loss 1% rate 250kbit", "random")],
)
def test_rate_limits_throughput_under_saturating_load(text: str, sizes: str) -> None:
    n, dt = 100_000, 0.001  # mean size >= 760 B every 1 ms: >= 6 Mbit/s offered, far above the rate
    rng = np.random.default_rng(3)
    size = np.full(n, 1000) if sizes == "fixed" else rng.integers(64, 1500, n)
    link = Link(parse_link_spec(text), seed=2)
    for k in range(n):
        link.send(t=k * dt, payload=k, size_bytes=int(size[k]))
    out = link.deliver(t=1e12)
    rate = parse_link_spec(text).rate_bit_s
    # throughput of the delivered bits over the saturated period (skip the first 1000 arrivals)
    t = np.array([d.t_arrival for d in out])
    bits = np.array([size[d.payload] * 8 for d in out])
    assert np.all(np.diff(t) > 0)  # FIFO and one at a time
    throughput = bits[1001:].sum() / (t[-1] - t[1000])
    assert throughput == pytest.approx(rate, rel=0.02)
    # and queueing delay accumulated: the last message waited ~ (offered - rate)/rate of the run
    assert out[-1].t_arrival - out[-1].t_sent > 0.5 * n * dt


def test_rate_below_capacity_adds_only_serialisation() -> None:
    link, out = run("delay 20ms rate 1mbit", n=1000, size_bytes=100)  # 0.8 ms per 100 B message, every 10 ms
    assert all(abs((d.t_arrival - d.t_sent) - (0.020 + 800 / 1e6)) < 1e-12 for d in out)


def test_rate_packet_overhead_and_cells() -> None:
    # 100 B + 20 B overhead = 120 B -> 3 cells of 48 B, each 48 + 5 B on the wire = 159 B
    link, out = run("rate 1mbit 20 48 5", n=10, size_bytes=100, dt=1.0)
    assert all(abs((d.t_arrival - d.t_sent) - 159 * 8 / 1e6) < 1e-12 for d in out)
