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


def paired_difference(a: np.ndarray, b: np.ndarray, confidence: float = 0.95) -> dict:
    """Difference of two methods' mean outcome on the same pairs, with an interval over seeds and pairs.

    ``a`` (n_a, P) and ``b`` (n_b, P): one row per training seed (a deterministic baseline has one
    row), one column per test pair, the same pairs in the same order for both; values 0/1 (success) or
    any per-pair score. The estimate is D = mean(a) − mean(b) (per-pair differences d_p of the
    seed means, averaged over the pairs). Its variance has three parts, estimated separately:

    - the spread between training runs of each method, s² / n over its per-seed means (none for a
      method with one row: a deterministic baseline has no training seed; an agent with one seed then
      covers the pairs only);
    - the sampling of the pairs, the variance of d_p over the P pairs / P.

    The interval is D ± t_ν √V with ν from Welch–Satterthwaite over the parts: a normal-theory interval
    whose coverage is near nominal for seed effects that are roughly normal (checked by simulation in
    ``tests/test_stats.py``; the pair part counts the seed-by-pair noise a second time, so it errs wide).
    Returns ``{"difference", "low", "high", "se", "dof", "n_a", "n_b", "n_pairs"}`` in the units of the
    inputs (× 100 for points of a success rate).
    """
    a, b = np.atleast_2d(np.asarray(a, np.float64)), np.atleast_2d(np.asarray(b, np.float64))
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or a.shape[1] < 2:
        raise ValueError(f"outcomes must be (seeds, pairs) arrays over the same >= 2 pairs, got {a.shape} and {b.shape}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    pairs = a.shape[1]
    d = a.mean(axis=0) - b.mean(axis=0)
    parts = [(float(np.var(d, ddof=1)) / pairs, pairs - 1)]
    for x in (a, b):
        if x.shape[0] > 1:
            parts.append((float(np.var(x.mean(axis=1), ddof=1)) / x.shape[0], x.shape[0] - 1))
    variance = sum(v for v, _ in parts)
    if variance > 0:
        dof = variance ** 2 / sum(v ** 2 / k for v, k in parts if v > 0)
        half = float(_st.t.ppf(0.5 + 0.5 * confidence, dof)) * variance ** 0.5
    else:
        dof, half = float("inf"), 0.0
    diff = float(d.mean())
    return {"difference": diff, "low": diff - half, "high": diff + half, "se": variance ** 0.5, "dof": float(dof),
            "n_a": a.shape[0], "n_b": b.shape[0], "n_pairs": pairs}


def mean_interval(a: np.ndarray, confidence: float = 0.95) -> dict:
    """One method's mean outcome over seeds and pairs with the interval of :func:`paired_difference`
    (the same variance model: the spread between its training runs, s² / n over the per-seed means,
    plus the sampling of the pairs; Welch–Satterthwaite t), as its difference from a method that
    scores 0 on every pair. ``a`` (n_seeds, P). Returns ``{"mean", "low", "high", "se", "dof",
    "n_seeds", "n_pairs"}``; with 3 seeds the seed part has 2 degrees of freedom, so the interval is
    honest about how little 3 training runs say (a percentile bootstrap over 3 seeds is the range of
    the seeds, which covers about 75 %)."""
    a = np.atleast_2d(np.asarray(a, np.float64))
    d = paired_difference(a, np.zeros((1, a.shape[1])), confidence)
    return {"mean": d["difference"], "low": d["low"], "high": d["high"], "se": d["se"], "dof": d["dof"],
            "n_seeds": d["n_a"], "n_pairs": d["n_pairs"]}


def difference_verdict(low: float, high: float, claimed: float | None = None) -> str:
    """A difference's verdict from its interval [low, high]: "A above B" (the interval lies above 0),
    "B above A" (below 0), else "not resolved"; with ``claimed`` (an effect size someone reports), a
    claimed effect outside the interval is also named: "...; the claimed +x excluded"."""
    text = "A above B" if low > 0 else "B above A" if high < 0 else "not resolved"
    if claimed is not None and not low <= claimed <= high:
        text += f"; the claimed {claimed:+.1f} excluded"
    return text


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of ``p_values`` (one family of tests): adjusted p-values, in the
    input order, each ≤ 1; reject where the adjusted value is below the family-wise level."""
    p = np.asarray(p_values, dtype=np.float64)
    m = p.size
    order = np.argsort(p, kind="stable")
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adjusted[i] = running
    return adjusted.tolist()
