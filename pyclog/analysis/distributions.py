"""The avalanche-size distribution P(s): histograms with Wilson intervals, its peak, fractions, bootstrap.

Conventions (used throughout pyclog.analysis):

- s is the avalanche size in grains (an integer). A clogged run has avalanche size exactly s; a
  censored run (the flow had not clogged when the run ended) only tells S >= s.
- P(s) is the probability, per unit s, that a run of the configuration ends in a clog of size s. It is
  normalised by *all* runs, censored ones included, so its sum is the fraction of runs that clogged; a
  censored run is never counted as a clog. (Where censored runs end below the largest clog size this
  histogram is biased low beyond them; the Kaplan-Meier estimate in survival.py is not.)
- Intervals are two-sided at confidence `level` (default 0.95). Bin probabilities use the Wilson score
  interval, which stays inside [0, 1] and behaves for empty bins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

LEVEL = 0.95


def z_value(level: float = LEVEL) -> float:
    return float(norm.ppf(0.5 + level / 2))


def wilson_interval(k, n, level: float = LEVEL):
    """Wilson score interval for a binomial proportion k / n (k successes in n trials); NaN where n = 0."""
    k = np.asarray(k, float)
    n = np.asarray(n, float)
    z = z_value(level)
    with np.errstate(invalid="ignore", divide="ignore"):
        phat = k / n
        denom = 1 + z * z / n
        centre = (phat + z * z / (2 * n)) / denom
        half = z * np.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n)) / denom
        lo = np.clip(centre - half, 0.0, 1.0)
        hi = np.clip(centre + half, 0.0, 1.0)
    lo = np.where(k <= 0, 0.0, lo)
    hi = np.where(k >= n, 1.0, hi)
    bad = n <= 0
    return np.where(bad, np.nan, lo), np.where(bad, np.nan, hi)


def proportion(k: int, n: int, level: float = LEVEL) -> dict:
    """{k, n, value, ci}: the fraction k / n with its Wilson interval (value and ci None where n = 0)."""
    if n <= 0:
        return {"k": int(k), "n": int(n), "value": None, "ci": [None, None]}
    lo, hi = wilson_interval(k, n, level)
    return {"k": int(k), "n": int(n), "value": k / n, "ci": [float(lo), float(hi)]}


def fraction_above(sizes, clogged, threshold: int, level: float = LEVEL) -> dict:
    """Fraction of runs with avalanche size s > threshold (grains), with its Wilson interval.

    A clogged run counts by its s; a censored run with s > threshold counts as above (S >= s > threshold);
    a censored run with s <= threshold is undetermined and left out of the denominator (n_undetermined).
    """
    s, c = np.asarray(sizes), np.asarray(clogged, bool)
    above = s > threshold
    known = c | above
    out = proportion(int(above[known].sum()), int(known.sum()), level)
    out["threshold"] = int(threshold)
    out["n_undetermined"] = int((~known).sum())
    return out


def fraction_clogged_below(sizes, clogged, threshold: int, level: float = LEVEL) -> dict:
    """Fraction of runs that clogged with s < threshold (e.g. threshold 3: clogged without flowing).

    A censored run with s >= threshold counts as not below; one with s < threshold is undetermined.
    """
    s, c = np.asarray(sizes), np.asarray(clogged, bool)
    below = c & (s < threshold)
    known = c | (s >= threshold)
    out = proportion(int(below.sum()), int(known.sum()), level)
    out["threshold"] = int(threshold)
    out["n_undetermined"] = int((~known).sum())
    return out


def default_bin_width(sizes) -> int:
    """Bin width in grains for P(s): the Freedman-Diaconis width 2 IQR / n^(1/3) of the sizes, rounded to
    an integer >= 1 (unit bins for a narrow distribution such as the paper's D = 3 d)."""
    s = np.asarray(sizes, float)
    if s.size < 2:
        return 1
    q1, q3 = np.quantile(s, [0.25, 0.75])
    return max(1, int(round(2 * (q3 - q1) / s.size ** (1 / 3))))


@dataclass
class Histogram:
    """P(s) in bins of `width` grains: bin k holds the integers left[k] ... left[k] + width - 1.

    s: bin centre (mean of its integers); count: clogs in the bin; density: count / (n_runs * width),
    the probability per unit s; lower / upper: its Wilson interval; n_runs: all runs of the sample
    (clogged and censored).
    """

    left: np.ndarray
    width: int
    s: np.ndarray
    count: np.ndarray
    density: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    n_runs: int

    def as_dict(self) -> dict:
        return {"bin_width": self.width, "s": self.s.tolist(), "count": self.count.tolist(),
                "P": self.density.tolist(), "P_lower": self.lower.tolist(), "P_upper": self.upper.tolist(),
                "n_runs": self.n_runs}

    def scaled(self, mean_size: float) -> dict:
        """P(s / <s>) = <s> P(s) against x = s / <s> (the collapse of figure 4)."""
        m = float(mean_size)
        return {"x": self.s / m, "P": self.density * m, "P_lower": self.lower * m, "P_upper": self.upper * m}


def size_histogram(sizes, clogged, width: int | None = None, level: float = LEVEL) -> Histogram:
    """P(s) of the clogs of a sample, normalised by all its runs (see the module conventions)."""
    s = np.asarray(sizes, np.int64)
    c = np.asarray(clogged, bool)
    n = int(s.size)
    sc = s[c]
    width = int(width or default_bin_width(sc))
    if sc.size == 0:
        empty = np.zeros(0)
        return Histogram(empty.astype(np.int64), width, empty, empty.astype(np.int64), empty, empty, empty, n)
    nbins = int(sc.max()) // width + 1
    count = np.bincount(sc // width, minlength=nbins)
    left = np.arange(nbins) * width
    lo, hi = wilson_interval(count, n, level)
    return Histogram(left, width, left + (width - 1) / 2, count, count / (n * width), lo / width, hi / width, n)


def peak_size(sizes, clogged, s_min: int = 0, width: int = 1) -> int | None:
    """The peak of P(s) over s >= s_min (grains): the most frequent size inside the fullest bin of
    `width` grains (bins start at s_min; the lowest on ties). The bins keep a broad distribution's peak
    from jumping with the noise of single sizes; the integer inside them keeps the peak of a narrow or
    decreasing one (a geometric law peaks at s = 0). None without such clogs."""
    sc = np.asarray(sizes)[np.asarray(clogged, bool)]
    sc = sc[sc >= s_min]
    if sc.size == 0:
        return None
    k = int(np.argmax(np.bincount((sc - s_min) // width)))
    inside = sc[(sc - s_min) // width == k]
    return int(np.argmax(np.bincount(inside - inside.min()))) + int(inside.min())


# ---- bootstrap ----------------------------------------------------------------------------------


def categories(sizes, clogged):
    """Distinct (s, clogged) pairs sorted by s, and how many runs have each: (s, clogged, counts)."""
    keys = np.stack([np.asarray(sizes, np.int64), np.asarray(clogged, bool).astype(np.int64)], axis=1)
    if keys.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, bool), np.zeros(0, np.int64)
    uniq, counts = np.unique(keys, axis=0, return_counts=True)
    return uniq[:, 0], uniq[:, 1].astype(bool), counts


def resampled_counts(counts, n_boot: int, rng, max_cells: int = 2_000_000):
    """Bootstrap resamples of runs as multinomial counts of the categories, in chunks of rows.

    Resampling n runs with replacement is the same as drawing Multinomial(n, counts / n) category counts.
    """
    counts = np.asarray(counts)
    n = int(counts.sum())
    if n == 0 or n_boot <= 0:
        return
    p = counts / n
    chunk = max(1, max_cells // max(1, counts.size))
    for start in range(0, n_boot, chunk):
        yield rng.multinomial(n, p, size=min(chunk, n_boot - start))


def bootstrap_summaries(sizes, clogged, n_boot: int, rng, tail_start: int | None = None,
                        peak_min: int = 0, peak_width: int = 1) -> dict:
    """Bootstrap (resampling runs) distributions of the mean size, the peak and the tail escape probability.

    Returns arrays of length n_boot: "mean" (sum of s over all runs / number of clogs, inf without a
    clog), "peak" (peak_size with peak_min and peak_width, NaN without a clog) and, when tail_start is given,
    "p_tail" (the geometric maximum-likelihood escape probability of the runs with s >= tail_start).
    """
    s, c, counts = categories(sizes, clogged)
    means, peaks, tails = [], [], []
    clog_cols = np.flatnonzero(c & (s >= peak_min))
    bin_of = (s[clog_cols] - peak_min) // peak_width  # ascending: the columns of one bin are contiguous
    starts = np.flatnonzero(np.r_[True, np.diff(bin_of) > 0]) if clog_cols.size else np.zeros(0, int)
    bin_rank = np.cumsum(np.r_[True, np.diff(bin_of) > 0]) - 1 if clog_cols.size else np.zeros(0, int)
    for m in resampled_counts(counts, n_boot, rng):
        total = m @ s
        n_clog = m @ c.astype(np.int64)
        with np.errstate(divide="ignore", invalid="ignore"):
            means.append(np.where(n_clog > 0, total / np.maximum(n_clog, 1), np.inf))
        if clog_cols.size:
            sub = m[:, clog_cols]
            binned = np.add.reduceat(sub, starts, axis=1)
            best = np.argmax(binned, axis=1)
            inside = np.where(bin_rank[None, :] == best[:, None], sub, -1)
            pk = s[clog_cols][np.argmax(inside, axis=1)].astype(float)
            peaks.append(np.where(binned.max(axis=1) > 0, pk, np.nan))
        else:
            peaks.append(np.full(m.shape[0], np.nan))
        if tail_start is not None:
            use = s >= tail_start
            a = m @ np.where(use, s - tail_start, 0)
            b = m @ (use & c).astype(np.int64)
            with np.errstate(divide="ignore", invalid="ignore"):
                tails.append(np.where(a + b > 0, a / (a + b), np.nan))

    def cat(xs):
        return np.concatenate(xs) if xs else np.zeros(0)

    out = {"mean": cat(means), "peak": cat(peaks)}
    if tail_start is not None:
        out["p_tail"] = cat(tails)
    return out


def percentile_interval(values, level: float = LEVEL) -> list:
    """[lower, upper] percentile interval of the finite-or-infinite bootstrap values (NaN dropped).

    An infinite upper end is returned as None (unbounded)."""
    v = np.asarray(values, float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return [None, None]
    lo, hi = np.quantile(v, [0.5 - level / 2, 0.5 + level / 2], method="nearest")  # no inf - inf
    return [None if not np.isfinite(lo) else float(lo), None if not np.isfinite(hi) else float(hi)]
