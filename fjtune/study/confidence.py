"""Distribution-free confidence statements on Monte-Carlo figures: failure rates and quantiles.

A sweep draws N random plants per grid point and reports a failure rate and the median, p95 and
max of measures (ultimate bound, RMS error, peak torque). Those figures are estimates; this
module turns them into statements that hold with a stated confidence whatever the distribution
of the plants, in the sense of randomized robust control (Tempo, Calafiore & Dabbene,
*Randomized Algorithms for Analysis and Control of Uncertain Systems*, 2nd ed., 2013) and of
the scenario approach (Campi & Garatti, 2008; *Introduction to the Scenario Approach*, 2018):

* failure probability: :func:`clopper_pearson` (exact two-sided interval) and the one-sided
  :func:`failure_upper_bound` / :func:`failure_lower_bound`;
* a p-quantile of a measure: :func:`quantile_upper_bound` / :func:`quantile_lower_bound`, order
  statistics chosen by :func:`quantile_upper_rank` / :func:`quantile_lower_rank`;
* planning: :func:`samples_needed` (how many draws certify "failure probability <= eps");
* sequential studies: :func:`decide` and :func:`decide_quantile` (ABOVE / BELOW / UNDECIDED per
  grid point, corrected for repeated looks with :func:`bonferroni`).

Everything is a pure numpy/scipy function, vectorised over the grid points: counts, levels and
thresholds broadcast against each other (``*P`` is any batch shape, typically the grid), and
samples carry the draws on their last axis (``*P N``).

Failures and measures are accounted for separately. A failed run (diverged, non-finite) has no
meaningful measure; its probability is bounded with the failure functions, and the quantile
functions take the measure of the ok members only, NaN marking a missing value (a failed or
excluded member of that grid point), so that a rectangular ``(P, N)`` table serves grid points
with different numbers of ok members. Given their number, the ok members are an i.i.d. sample
of the measure's distribution conditional on "ok", so a quantile bound computed on them is a
statement about that conditional distribution. Alternatively the caller may pass +inf for the
failed runs: the statement is then about the unconditional distribution with a failure counted
as an infinite measure (and a finite upper bound on the p95 then also says that the failure
probability is at most 5 %). To combine two statements (e.g. "failure rate <= 1 %" and "p95 of
the ok members <= X"), ask each at :func:`bonferroni` ``(confidence, 2)``.

Bad input raises :class:`~fjtune.errors.FjtuneError` naming one of these keys: ``study.failures``
and ``study.n`` (counts), ``study.confidence``, ``study.p`` (quantile level), ``study.samples``,
``study.threshold``, ``study.looks``, ``sweep.plan.eps``, ``sweep.plan.delta`` and
``sweep.plan.failures`` (planning).
"""

from __future__ import annotations

import enum

import numpy as np
from jaxtyping import Bool, Float, Int
from numpy.typing import ArrayLike

from ..errors import FjtuneError

__all__ = [
    "Decision",
    "bonferroni",
    "clopper_pearson",
    "decide",
    "decide_quantile",
    "failure_lower_bound",
    "failure_upper_bound",
    "quantile_lower_bound",
    "quantile_lower_rank",
    "quantile_upper_bound",
    "quantile_upper_rank",
    "samples_needed",
]


# -- validation -------------------------------------------------------------------------------
def _first(values: np.ndarray, bad: Bool[np.ndarray, "..."]):
    """The first offending element, as a Python scalar (for the error message)."""
    return np.asarray(values)[bad].reshape(-1)[0].item()


def _level(value, key: str, *, low: float = 0.0, closed_low: bool = False) -> np.ndarray:
    """A probability strictly inside (low, 1) (or [low, 1) with ``closed_low``), as floats."""
    try:
        x = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FjtuneError(key, value, "must be a number in (0, 1)") from None
    ok = ((x >= low) if closed_low else (x > low)) & (x < 1)
    if not np.all(ok):
        interval = f"[{low:g}, 1)" if closed_low else f"({low:g}, 1)"
        raise FjtuneError(key, _first(x, ~ok), f"must be a number in {interval}")
    return x


def _count(value, key: str) -> np.ndarray:
    """Integer counts >= 0 (floats with integral values are accepted), as int64."""
    try:
        x = np.asarray(value)
        f = x.astype(float)
    except (TypeError, ValueError):
        raise FjtuneError(key, value, "must be an integer count >= 0") from None
    ok = np.isfinite(f) & (f >= 0) & (f == np.floor(f))
    if not np.all(ok):
        raise FjtuneError(key, _first(x, ~ok), "must be an integer count >= 0")
    return f.astype(np.int64)


def _counts(failures, n) -> tuple[np.ndarray, np.ndarray]:
    k, m = np.broadcast_arrays(_count(failures, "study.failures"), _count(n, "study.n"))
    bad = k > m
    if np.any(bad):
        raise FjtuneError("study.failures", _first(k, bad), f"must be <= n, the number of runs (n = {_first(m, bad)})")
    return k, m


def _looks(value) -> int:
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1
    if not ok:
        raise FjtuneError("study.looks", value, "must be an integer >= 1 (the planned number of looks)")
    return int(value)


def _threshold(value, *, probability: bool) -> np.ndarray:
    try:
        t = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FjtuneError("study.threshold", value, "must be a number") from None
    ok = (t >= 0) & (t <= 1) if probability else ~np.isnan(t)
    if not np.all(ok):
        allowed = "must be a probability in [0, 1]" if probability else "must be a number (not NaN)"
        raise FjtuneError("study.threshold", _first(t, ~ok), allowed)
    return t


def _samples(value) -> np.ndarray:
    try:
        x = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FjtuneError("study.samples", value, "must be an array of numbers, draws on the last axis") from None
    if x.ndim == 0:
        raise FjtuneError("study.samples", x.item(), "must be an array with the draws on its last axis")
    return x


def _scalar_or_array(x: np.ndarray):
    return x.item() if x.ndim == 0 else x


# -- failure probability: Clopper-Pearson -----------------------------------------------------
def failure_upper_bound(
    failures: Int[ArrayLike, "*P"], n: Int[ArrayLike, "*P"], confidence: Float[ArrayLike, "*P"] = 0.95
) -> Float[np.ndarray, "*P"]:
    """One-sided exact (Clopper-Pearson) upper confidence bound on a failure probability.

    With K ~ Binomial(n, q) failures, the bound U(K) is the largest q' with
    P(Binomial(n, q') <= K) >= 1 - confidence, i.e. the ``confidence`` quantile of
    Beta(K + 1, n - K); P(q <= U(K)) >= confidence for every q. U = 1 when K = n (and when
    n = 0); for K = 0 it is the closed form 1 - (1 - confidence)^(1/n).

    Args:
        failures: failure counts K (integers, 0 <= K <= n); broadcast against ``n``.
        n: numbers of runs.
        confidence: one-sided level in (0, 1).
    Returns:
        The bounds, in the broadcast shape (a float for scalar input).
    """
    from scipy import special  # imported where used: scipy takes a second to import

    k, m = _counts(failures, n)
    c = _level(confidence, "study.confidence")
    k, m, c = np.broadcast_arrays(k, m, c)
    top = k >= m
    with np.errstate(all="ignore"):
        u = special.betaincinv(k + 1.0, np.where(top, 1.0, m - k), c)
    return _scalar_or_array(np.where(top, 1.0, u))


def failure_lower_bound(
    failures: Int[ArrayLike, "*P"], n: Int[ArrayLike, "*P"], confidence: Float[ArrayLike, "*P"] = 0.95
) -> Float[np.ndarray, "*P"]:
    """One-sided exact (Clopper-Pearson) lower confidence bound on a failure probability.

    The smallest q' with P(Binomial(n, q') >= K) >= 1 - confidence, i.e. the
    ``1 - confidence`` quantile of Beta(K, n - K + 1); P(q >= L(K)) >= confidence for every q.
    L = 0 when K = 0 (and when n = 0); for K = n it is the closed form (1 - confidence)^(1/n).
    Arguments and result as in :func:`failure_upper_bound`.
    """
    from scipy import special  # imported where used: scipy takes a second to import

    k, m = _counts(failures, n)
    c = _level(confidence, "study.confidence")
    k, m, c = np.broadcast_arrays(k, m, c)
    none = k <= 0
    with np.errstate(all="ignore"):
        lo = special.betaincinv(np.where(none, 1.0, k), m - k + 1.0, 1.0 - c)
    return _scalar_or_array(np.where(none, 0.0, lo))


def clopper_pearson(
    failures: Int[ArrayLike, "*P"], n: Int[ArrayLike, "*P"], confidence: Float[ArrayLike, "*P"] = 0.95
) -> tuple[Float[np.ndarray, "*P"], Float[np.ndarray, "*P"]]:
    """The exact two-sided Clopper-Pearson interval (lo, hi) for a binomial proportion.

    The intersection of the one-sided bounds at level (1 + confidence)/2 each, i.e. with
    alpha = 1 - confidence,

        lo = Beta(K, n - K + 1).ppf(alpha/2)   (0 when K = 0),
        hi = Beta(K + 1, n - K).ppf(1 - alpha/2)   (1 when K = n),

    so that P(lo <= q <= hi) >= confidence for every true failure probability q (each tail
    misses with probability <= alpha/2; the interval is conservative, its coverage is at least
    nominal, never only on average). n = 0 gives (0, 1). For K = 0 the upper end is
    1 - (alpha/2)^(1/n) (about 3.7/n at 95 %, the "rule of three" with the two-sided alpha).

    Args:
        failures: failure counts K per grid point (integers, 0 <= K <= n).
        n: numbers of runs (broadcast against ``failures``).
        confidence: two-sided level in (0, 1).
    Returns:
        (lo, hi) in the broadcast shape (floats for scalar input).
    """
    c = _level(confidence, "study.confidence")
    one_sided = (1.0 + c) / 2.0
    return failure_lower_bound(failures, n, one_sided), failure_upper_bound(failures, n, one_sided)


# -- quantiles: order statistics --------------------------------------------------------------
def _search(pred, lo: np.ndarray, hi: np.ndarray, *, smallest: bool) -> np.ndarray:
    """Vectorised bisection for a monotone predicate on the integers in [lo, hi].

    ``smallest``: pred is false then true and pred(hi) holds by convention; returns the smallest
    r with pred(r). Otherwise pred is true then false, pred(lo) holds by convention; returns the
    largest r with pred(r). ``pred`` takes and returns arrays of the shape of lo and hi; its
    value where the search has already ended (lo == hi) is ignored.
    """
    lo, hi = lo.copy(), hi.copy()
    while np.any(lo < hi):
        active = lo < hi
        mid = (lo + hi) // 2 if smallest else (lo + hi + 1) // 2
        ok = active & pred(mid)
        if smallest:
            hi = np.where(ok, mid, hi)
            lo = np.where(active & ~ok, mid + 1, lo)
        else:
            lo = np.where(ok, mid, lo)
            hi = np.where(active & ~ok, mid - 1, hi)
    return lo


def quantile_upper_rank(
    n: Int[ArrayLike, "*P"], p: Float[ArrayLike, "*P"], confidence: Float[ArrayLike, "*P"] = 0.95
) -> Int[np.ndarray, "*P"]:
    """The rank r of the order statistic that bounds the p-quantile from above: r = n + 1 if none.

    Derivation. Let X_1..X_n be i.i.d. with distribution function F, q_p = inf{x : F(x) >= p}
    the (lower) p-quantile and X_(1) <= ... <= X_(n) the sorted sample. X_(r) < q_p holds iff at
    least r of the draws fall below q_p. The number B of draws below q_p is
    Binomial(n, F(q_p-)) with F(q_p-) <= p (F < p left of q_p), hence

        P(X_(r) >= q_p) = P(B <= r - 1) >= BinomCDF(r - 1; n, p)

    (the binomial CDF decreases in its success probability), with equality when F is continuous
    at q_p. So X_(r) is an upper confidence bound at level ``confidence`` for every distribution
    as soon as BinomCDF(r - 1; n, p) >= confidence, and the tightest such bound is the smallest
    r in 1..n with that property (the CDF increases in r). Note the direction: the CDF, not
    1 - CDF, of r - 1. None exists when even the maximum fails, 1 - p^n < confidence, i.e. when
    n < ln(1 - confidence)/ln(p) (= :func:`samples_needed` (1 - p, 1 - confidence); 59 draws for
    p95 at 95 %, whose bound is then the largest draw): r = n + 1 is returned, the rank of the
    conventional X_(n+1) = +inf.

    For tables: "p95 <= X_(r) with 95 % confidence, the r-th smallest of n".

    Args:
        n: sample sizes (integers >= 0).
        p: quantile levels in (0, 1).
        confidence: levels in (0, 1).
    Returns:
        int64 ranks in 1..n + 1, in the broadcast shape (an int for scalar input).
    """
    from scipy import stats  # imported where used: scipy takes a second to import

    m = _count(n, "study.n")
    pp = _level(p, "study.p")
    c = _level(confidence, "study.confidence")
    m, pp, c = np.broadcast_arrays(m, pp, c)
    r = _search(lambda r: (r <= m) & (stats.binom.cdf(r - 1, m, pp) >= c), np.ones_like(m), m + 1, smallest=True)
    return _scalar_or_array(r)


def quantile_lower_rank(
    n: Int[ArrayLike, "*P"], p: Float[ArrayLike, "*P"], confidence: Float[ArrayLike, "*P"] = 0.95
) -> Int[np.ndarray, "*P"]:
    """The rank s of the order statistic that bounds the p-quantile from below: s = 0 if none.

    Derivation (as in :func:`quantile_upper_rank`). X_(s) <= q_p holds iff at least s draws are
    <= q_p; their number is Binomial(n, F(q_p)) with F(q_p) >= p (F is right-continuous), so

        P(X_(s) <= q_p) = 1 - BinomCDF(s - 1; n, F(q_p)) >= 1 - BinomCDF(s - 1; n, p).

    The tightest lower bound at level ``confidence`` is X_(s) with s the largest rank in 1..n
    with BinomSF(s - 1; n, p) = 1 - BinomCDF(s - 1; n, p) >= confidence. None exists when
    even the minimum fails, 1 - (1 - p)^n < confidence: s = 0, the rank of X_(0) = -inf.
    Arguments as in :func:`quantile_upper_rank`; returns int64 ranks in 0..n.
    """
    from scipy import stats  # imported where used: scipy takes a second to import

    m = _count(n, "study.n")
    pp = _level(p, "study.p")
    c = _level(confidence, "study.confidence")
    m, pp, c = np.broadcast_arrays(m, pp, c)
    s = _search(lambda s: stats.binom.sf(s - 1, m, pp) >= c, np.zeros_like(m), m, smallest=False)
    return _scalar_or_array(s)


def _order_statistic(samples, p, confidence, upper: bool):
    x = _samples(samples)
    present = ~np.isnan(x)
    n = present.sum(axis=-1)
    rank = (quantile_upper_rank if upper else quantile_lower_rank)(n, p, confidence)
    rank = np.asarray(rank)
    lead = np.broadcast_shapes(x.shape[:-1], rank.shape)
    x = np.broadcast_to(x, (*lead, x.shape[-1]))
    n, rank = np.broadcast_to(n, lead), np.broadcast_to(rank, lead)
    ordered = np.sort(x, axis=-1)  # NaN (missing) last: the first n entries are the sample
    if ordered.shape[-1] == 0:
        value = np.full(lead, np.inf if upper else -np.inf)
    else:
        index = np.clip(rank - 1, 0, ordered.shape[-1] - 1)[..., None]
        value = np.take_along_axis(ordered, index, axis=-1)[..., 0]
        value = np.where(rank > n, np.inf, value) if upper else np.where(rank < 1, -np.inf, value)
    return _scalar_or_array(np.asarray(value, dtype=float))


def quantile_upper_bound(
    samples: Float[np.ndarray, "*P N"], p: Float[ArrayLike, "*P"] = 0.95, confidence: Float[ArrayLike, "*P"] = 0.95
) -> Float[np.ndarray, "*P"]:
    """Distribution-free upper confidence bound on the p-quantile of a measure: X_(r) or +inf.

    The order statistic X_(r) of each row with r = :func:`quantile_upper_rank` (n, p,
    confidence), so that P(q_p <= X_(r)) >= confidence whatever the distribution of the measure
    (continuous or not; q_p is the lower quantile inf{x : F(x) >= p}); +inf when n is too small
    for any order statistic to qualify (n < ln(1 - confidence)/ln(p)).

    The caller passes the measure of the ok members of each grid point: NaN marks a missing
    value (a failed run), n is the number of non-NaN entries of the row, and the statement is
    about the measure conditional on "ok"; failures are accounted for separately (with
    :func:`failure_upper_bound` / :func:`clopper_pearson`). A +inf entry is a draw like any
    other (pass +inf for failed runs to bound the quantile of the measure with failures counted
    as infinite).

    Args:
        samples: the measure per grid point, draws on the last axis (NaN: missing).
        p: quantile level in (0, 1), e.g. 0.5 for the median or 0.95 for p95.
        confidence: one-sided level in (0, 1).
    Returns:
        One bound per row (leading shape of ``samples`` broadcast with ``p``/``confidence``).
    """
    return _order_statistic(samples, p, confidence, upper=True)


def quantile_lower_bound(
    samples: Float[np.ndarray, "*P N"], p: Float[ArrayLike, "*P"] = 0.95, confidence: Float[ArrayLike, "*P"] = 0.95
) -> Float[np.ndarray, "*P"]:
    """Distribution-free lower confidence bound on the p-quantile of a measure: X_(s) or -inf.

    The order statistic X_(s) with s = :func:`quantile_lower_rank` (n, p, confidence), so that
    P(X_(s) <= q_p) >= confidence for every distribution; -inf when n is too small
    (n < ln(1 - confidence)/ln(1 - p)). Samples, missing values and failures as in
    :func:`quantile_upper_bound`.
    """
    return _order_statistic(samples, p, confidence, upper=False)


# -- planning ---------------------------------------------------------------------------------
def samples_needed(
    eps: Float[ArrayLike, "*P"], delta: Float[ArrayLike, "*P"], failures: Int[ArrayLike, "*P"] = 0
) -> Int[np.ndarray, "*P"]:
    """How many i.i.d. draws certify "failure probability <= eps" with confidence 1 - delta.

    ``failures = 0`` (the classical bound of randomized robust control, Tempo et al.): the
    smallest N with (1 - eps)^N <= delta, i.e. N = ceil(ln(delta)/ln(1 - eps)). If the true
    failure probability q exceeds eps, N draws are all failure-free with probability
    (1 - q)^N < (1 - eps)^N <= delta; so "N draws, no failure" certifies q <= eps (one-sided)
    with confidence 1 - delta. (eps = 1 %, delta = 5 %: 299 draws.)

    ``failures = k`` (for the record; the scenario approach with k discarded constraints,
    Campi & Garatti): the smallest N with BinomCDF(k; N, eps) <= delta. Planning N draws and
    declaring "q <= eps" when at most k of them fail is wrong with probability
    P(Binomial(N, q) <= k) <= BinomCDF(k; N, eps) <= delta for every q > eps. N grows like
    (ln(1/delta) + k)/eps; it is found by bisection, bracketed by the Chernoff-type sufficient
    size 2 (ln(1/delta) + k)/eps.

    The same numbers size quantile bounds: the maximum of N draws is an upper bound on the
    p-quantile at confidence c as soon as N >= samples_needed(1 - p, 1 - c).

    Args:
        eps: failure probabilities to certify, in (0, 1) (key ``sweep.plan.eps``).
        delta: risks, in (0, 1): 1 - confidence (``sweep.plan.delta``).
        failures: the number of failures k tolerated (``sweep.plan.failures``).
    Returns:
        int64 sample sizes in the broadcast shape (an int for scalar input).
    """
    from scipy import stats  # imported where used: scipy takes a second to import

    e = _level(eps, "sweep.plan.eps")
    d = _level(delta, "sweep.plan.delta")
    k = _count(failures, "sweep.plan.failures")
    e, d, k = np.broadcast_arrays(e, d, k)
    log_q, log_d = np.log1p(-e), np.log(d)
    # k = 0: the closed form, corrected by one where rounding put it on the wrong side.
    n0 = np.ceil(log_d / log_q)
    n0 = np.where(n0 * log_q > log_d, n0 + 1, n0)
    n0 = np.where((n0 > 1) & ((n0 - 1) * log_q <= log_d), n0 - 1, n0)
    n0 = np.maximum(n0, 1).astype(np.int64)
    if np.all(k == 0):
        return _scalar_or_array(n0)

    # k > 0: the binomial CDF at k decreases in N; bisection on [k + 1, hi].
    def fine(N):  # noqa: E306
        return stats.binom.cdf(k, N, e) <= d

    hi = np.ceil(2.0 * (-log_d + k) / e).astype(np.int64) + k + 1
    while not np.all(fine(hi)):  # the sufficient size is a theorem; this loop only guards it
        hi = np.where(fine(hi), hi, 2 * hi)
    n = _search(fine, k + 1, hi, smallest=True)
    return _scalar_or_array(np.where(k == 0, n0, n))


# -- sequential decisions ---------------------------------------------------------------------
class Decision(enum.IntEnum):
    """Per grid point: is the figure above or below the threshold, or not yet known?

    BELOW certifies "failure probability (or quantile) <= threshold", ABOVE certifies
    "> threshold"; for every true value at most one of them is wrong.
    """

    UNDECIDED = 0
    BELOW = 1
    ABOVE = 2

    @property
    def label(self) -> str:
        """The name written to tables: ``undecided``, ``below``, ``above``."""
        return self.name.lower()

    @classmethod
    def labels(cls, codes) -> list[str]:
        return [cls(int(c)).label for c in np.asarray(codes).reshape(-1)]


def bonferroni(confidence: Float[ArrayLike, "*P"], tests: int) -> Float[np.ndarray, "*P"]:
    """The level each of ``tests`` statements needs for all of them to hold at ``confidence``.

    1 - (1 - confidence)/tests: by the union bound the probability that any of them is wrong is
    at most tests * (1 - confidence)/tests, whatever their dependence. Used for the looks of a
    sequential study (:func:`decide`), and by callers for several grid points or figures at once.
    """
    c = _level(confidence, "study.confidence")
    m = _looks(tests)
    return _scalar_or_array(1.0 - (1.0 - c) / m)


def _decision(upper, lower, threshold) -> Int[np.ndarray, "*P"]:
    code = np.where(upper < threshold, Decision.BELOW, np.where(lower > threshold, Decision.ABOVE, Decision.UNDECIDED))
    return _scalar_or_array(np.asarray(code, dtype=np.int8))


def _decision_level(confidence, looks) -> np.ndarray:
    _level(confidence, "study.confidence", low=0.5, closed_low=True)
    return bonferroni(confidence, _looks(looks))


def decide(
    failures: Int[ArrayLike, "*P"],
    n: Int[ArrayLike, "*P"],
    threshold: Float[ArrayLike, "*P"],
    confidence: float = 0.95,
    looks: int = 1,
) -> Int[np.ndarray, "*P"]:
    """One look of a sequential study: is the failure probability below or above ``threshold``?

    At each look, per grid point, with the cumulative counts (failures of n runs so far) and
    c' = :func:`bonferroni` (confidence, looks) = 1 - (1 - confidence)/looks:

    * BELOW when the one-sided Clopper-Pearson upper bound at level c' is < threshold
      (certifies q <= threshold),
    * ABOVE when the one-sided lower bound at level c' is > threshold (certifies q > threshold),
    * UNDECIDED otherwise: draw more runs for that grid point and look again.

    A grid point stops at its first decision. Guarantee: for every true failure probability q
    only one of the claims can be wrong (BELOW if q > threshold, ABOVE if q <= threshold) and at
    each look it is made with probability <= 1 - c' (it requires the matching one-sided bound
    to miss q). Over at most ``looks`` looks the union bound gives P(wrong decision) <=
    looks (1 - c') = 1 - confidence, whatever the dependence between the looks and however the
    study stops. Requirements: ``looks`` is fixed before the study (no more looks than
    planned), and the sizes n at the looks do not depend on the outcomes (a pre-planned
    schedule such as fixed chunks; stopping a decided point is allowed). The guarantee is per
    grid point; for all P grid points at once pass ``looks * P`` or bonferroni(confidence, P).

    Why Bonferroni: its claim holds for any schedule and any dependence between the looks, it
    needs no assumption on their spacing and leaves each look an ordinary exact one-sided test.
    It is conservative: the cumulative counts of successive looks are strongly positively
    correlated, so the union bound counts nearly the same error event ``looks`` times; with
    ten equal looks of 50 runs and the true probability at the threshold the simulated wrong-
    decision rate is about 0.018 for a nominal 0.05 (and 0.14 without any correction, the
    reason a correction is needed at all). The price is paid in runs: a wrong decision's
    probability falls like exp(-n KL(threshold || q)), so the level 1 - (1 - confidence)/looks
    costs about ln(looks)/KL more runs than a single look would. Group-sequential boundaries
    (Pocock, O'Brien-Fleming, alpha spending) or anytime-valid confidence sequences would spend
    the error more efficiently, at the cost of a fixed look spacing or a mixture martingale;
    Bonferroni is the simple safe choice, and exact for a single look (``looks = 1``).

    Args:
        failures: cumulative failure counts per grid point (0 <= failures <= n).
        n: cumulative numbers of runs.
        threshold: the failure probability to compare with, in [0, 1].
        confidence: overall level of the study, in [0.5, 1).
        looks: the planned number of looks (>= 1).
    Returns:
        int8 :class:`Decision` codes in the broadcast shape (an int for scalar input).
    """
    c1 = _decision_level(confidence, looks)
    t = _threshold(threshold, probability=True)
    upper = failure_upper_bound(failures, n, c1)
    lower = failure_lower_bound(failures, n, c1)
    return _decision(upper, lower, t)


def decide_quantile(
    samples: Float[np.ndarray, "*P N"],
    p: float,
    threshold: Float[ArrayLike, "*P"],
    confidence: float = 0.95,
    looks: int = 1,
) -> Int[np.ndarray, "*P"]:
    """One look of a sequential study on a quantile: is the p-quantile below or above ``threshold``?

    E.g. "is the p95 of the ultimate bound below X?". With c' = 1 - (1 - confidence)/looks:
    BELOW when :func:`quantile_upper_bound` (samples, p, c') < threshold (certifies
    q_p <= threshold), ABOVE when :func:`quantile_lower_bound` (samples, p, c') > threshold
    (certifies q_p > threshold), else UNDECIDED. A wrong BELOW needs X_(r) < threshold < q_p
    and a wrong ABOVE X_(s) > threshold >= q_p, each of probability <= 1 - c' at a look for
    every distribution; the Bonferroni correction over the looks, its conditions and its
    conservativeness are those of :func:`decide`. ``samples`` are the draws so far (all of
    them, not only the new ones), NaN for missing values (failed runs, see
    :func:`quantile_upper_bound`).

    Args:
        samples: the measure per grid point, draws on the last axis.
        p: quantile level in (0, 1).
        threshold: value to compare with (any number, +-inf allowed; not NaN).
        confidence: overall level of the study, in [0.5, 1).
        looks: the planned number of looks (>= 1).
    Returns:
        int8 :class:`Decision` codes, one per row.
    """
    c1 = _decision_level(confidence, looks)
    t = _threshold(threshold, probability=False)
    upper = quantile_upper_bound(samples, p, c1)
    lower = quantile_lower_bound(samples, p, c1)
    return _decision(upper, lower, t)
