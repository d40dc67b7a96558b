"""Statistics for comparing methods over seeds and paired episodes (used by evaluate and report).

In the style of rliable (Agarwal et al., 2021, *Deep RL at the Edge of the Statistical Precipice*):
point estimates over runs come with stratified-bootstrap confidence intervals, the interquartile
mean (IQM) is offered beside the mean, and a ranking only separates methods whose intervals do not
overlap. Paired per-episode comparisons (the same fixed test pairs flown by two methods) use the
exact McNemar test. Binomial fractions (e.g. "outcome changed on k of n pairs") use the Wilson
score interval.

Shapes: ``scores`` is ``(n_runs, n_tasks)``: one row per seed, one column per task (a task is any
stratum the runs are scored on, e.g. the test split; one column is the common case). Stratified
bootstrap resamples the runs independently within each task, as rliable does.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy import stats as _st


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of all values (the mean of the middle 50 %, scipy's 25 % trimmed mean)."""
    values = np.asarray(scores, dtype=np.float64).ravel()
    return float(_st.trim_mean(values, 0.25))


def mean(scores: np.ndarray) -> float:
    """Mean of all values."""
    return float(np.mean(np.asarray(scores, dtype=np.float64)))


def stratified_bootstrap_ci(scores: np.ndarray, statistic: Callable[[np.ndarray], float] = mean,
                            n_boot: int = 2000, confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """(point, low, high): ``statistic`` of ``scores`` and its percentile bootstrap interval.

    ``scores``: (n_runs,) or (n_runs, n_tasks). Each bootstrap replicate draws ``n_runs`` runs with
    replacement, independently for every task column (stratified over tasks), and applies
    ``statistic`` to the resampled (n_runs, n_tasks) array. With one run the interval is the point.
    Deterministic for a given ``seed``.
    """
    x = np.asarray(scores, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"scores must be (n_runs,) or (n_runs, n_tasks) with n_runs >= 1, got shape {x.shape}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    point = statistic(x)
    n_runs, n_tasks = x.shape
    if n_runs == 1:
        return point, point, point
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n_runs, size=(n_boot, n_runs, n_tasks))
    cols = np.arange(n_tasks)[None, None, :]
    if statistic is iqm:  # one vectorised call instead of n_boot scipy calls (the same trimmed means to rounding)
        replicates = _st.trim_mean(x[idx, cols].reshape(n_boot, -1), 0.25, axis=1)
    else:
        replicates = np.array([statistic(x[idx[b], cols[0]]) for b in range(n_boot)])
    alpha = 0.5 * (1.0 - confidence)
    low, high = np.quantile(replicates, [alpha, 1.0 - alpha])
    return point, float(low), float(high)


def normal_quantile(confidence: float = 0.95) -> float:
    """z of the two-sided normal interval at ``confidence`` (1.959963984540054 at 0.95)."""
    return float(_st.norm.ppf(0.5 + 0.5 * confidence))


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval (low, high) for a binomial proportion k / n; (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    z = normal_quantile(confidence)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low = 0.0 if k == 0 else max(0.0, centre - half)  # exact bounds at the edges (no rounding residue)
    high = 1.0 if k == n else min(1.0, centre + half)
    return float(low), float(high)


def mcnemar(a: np.ndarray, b: np.ndarray) -> dict:
    """Exact McNemar test on paired binary outcomes (e.g. success of two methods on the same pairs).

    Returns ``{"a_only", "b_only", "p_value"}``: the discordant counts (a true and b false, and the
    reverse) and the two-sided exact binomial p-value of a_only against Binomial(a_only + b_only, ½).
    """
    a = np.asarray(a).astype(bool)
    b = np.asarray(b).astype(bool)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired outcomes must be two 1-D arrays of one length, got {a.shape} and {b.shape}")
    a_only = int(np.sum(a & ~b))
    b_only = int(np.sum(~a & b))
    n = a_only + b_only
    p = 1.0 if n == 0 else float(_st.binomtest(a_only, n, 0.5).pvalue)
    return {"a_only": a_only, "b_only": b_only, "p_value": p}


def rank_with_ties(names: Sequence[str], intervals: Sequence[tuple[float, float]],
                   points: Sequence[float], higher_is_better: bool = True) -> list[tuple[int, str]]:
    """Ranks (1 = best) that declare ties where confidence intervals overlap.

    A method's rank is 1 + the number of methods whose interval lies wholly on the better side of its
    own (disjoint from it): methods whose intervals overlap share a rank unless a third method separates
    them. Ties do not chain: one wide interval overlapping a good and a poor method does not give the poor
    one the good one's rank. Returns ``[(rank, name), ...]`` sorted by rank, then point estimate.
    """
    if not (len(names) == len(intervals) == len(points)):
        raise ValueError("names, intervals and points must have one length")

    def better(j: int, i: int) -> bool:  # j's interval wholly on the better side of i's
        return intervals[j][0] > intervals[i][1] if higher_is_better else intervals[j][1] < intervals[i][0]

    ranks = [1 + sum(better(j, i) for j in range(len(names)) if j != i) for i in range(len(names))]
    sign = -1.0 if higher_is_better else 1.0
    order = sorted(range(len(names)), key=lambda i: (ranks[i], sign * points[i]))
    return [(ranks[i], names[i]) for i in order]
