"""Survival of the flow in avalanche size s, with censored runs: Kaplan-Meier and its median.

S(s) = P(S > s) is the probability that the flow passes s grains without clogging. A clogged run is an
event at its size s; a censored run that ended after s grains (flow still on, hopper drained or emptied)
tells only S >= s: it is counted at risk for every size below s and not at s itself (it might have
clogged with no further exit). Discrete sizes, so no ties problem: at size u,

    n(u) = clogs with s >= u  +  censored runs with s > u,      d(u) = clogs with s = u,
    S(s) = prod_{u <= s} (1 - d(u) / n(u)).

Pointwise intervals: Greenwood's variance on the log(-log S) scale (Kalbfleisch & Prentice), which
keeps the band inside [0, 1]. The median's interval is Brookmeyer & Crowley's: the sizes where the band
contains 1/2; its upper end is unbounded (None) when the upper band never falls to 1/2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pyclog.analysis.distributions import LEVEL, z_value


@dataclass
class KaplanMeier:
    """Kaplan-Meier estimate at the clog sizes: S(sizes[j]) = survival[j] (S = 1 below sizes[0])."""

    sizes: np.ndarray
    survival: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    at_risk: np.ndarray
    events: np.ndarray
    n_runs: int
    n_censored: int
    largest_size: int  # largest s observed (clog or censored); S is known up to here

    def __call__(self, s):
        """S(s) = P(S > s) at any sizes s (grains); NaN beyond the largest size observed."""
        s = np.asarray(s)
        idx = np.searchsorted(self.sizes, s, side="right") - 1
        out = np.where(idx >= 0, self.survival[np.maximum(idx, 0)] if self.sizes.size else 1.0, 1.0)
        return np.where(s > self.largest_size, np.nan, out)

    def band(self, s):
        """(lower, upper) of the pointwise interval at sizes s."""
        s = np.asarray(s)
        idx = np.searchsorted(self.sizes, s, side="right") - 1
        if self.sizes.size == 0:
            one = np.ones(np.shape(s))
            return one, one
        lo = np.where(idx >= 0, self.lower[np.maximum(idx, 0)], 1.0)
        hi = np.where(idx >= 0, self.upper[np.maximum(idx, 0)], 1.0)
        return lo, hi

    def as_dict(self) -> dict:
        return {"s": self.sizes.tolist(), "S": self.survival.tolist(), "S_lower": self.lower.tolist(),
                "S_upper": self.upper.tolist(), "at_risk": self.at_risk.tolist(), "clogs": self.events.tolist(),
                "n_runs": self.n_runs, "n_censored": self.n_censored, "largest_size": self.largest_size}


def kaplan_meier(sizes, clogged, level: float = LEVEL) -> KaplanMeier:
    """Kaplan-Meier survival S(s) = P(S > s) of the flow, censored runs as lower bounds (module docstring)."""
    s = np.asarray(sizes, np.int64)
    c = np.asarray(clogged, bool)
    largest = int(s.max()) if s.size else -1
    u = np.unique(s[c])
    clog_sorted = np.sort(s[c])
    cens_sorted = np.sort(s[~c])
    n_clog_ge = clog_sorted.size - np.searchsorted(clog_sorted, u, side="left")
    n_cens_gt = cens_sorted.size - np.searchsorted(cens_sorted, u, side="right")
    n = n_clog_ge + n_cens_gt
    d = np.searchsorted(clog_sorted, u, side="right") - np.searchsorted(clog_sorted, u, side="left")
    surv = np.cumprod(1 - d / n) if u.size else np.zeros(0)
    z = z_value(level)
    with np.errstate(divide="ignore", invalid="ignore"):
        green = np.cumsum(np.where(n > d, d / (n * (n - d)), np.inf))
        loglog_se = np.sqrt(green) / np.abs(np.log(surv))
        lo = surv ** np.exp(z * loglog_se)
        hi = surv ** np.exp(-z * loglog_se)
    zero = surv <= 0
    lo = np.where(zero, 0.0, lo)
    hi = np.where(zero, 0.0, hi)  # S = 0 after the last run at risk clogged; no band defined there
    one = surv >= 1
    lo, hi = np.where(one, 1.0, lo), np.where(one, 1.0, hi)
    return KaplanMeier(u, surv, np.nan_to_num(lo, nan=0.0), np.nan_to_num(hi, nan=1.0), n, d, int(s.size),
                       int((~c).sum()), largest)


def km_median(km: KaplanMeier) -> dict:
    """Median avalanche size from a Kaplan-Meier estimate, with its interval (grains).

    {"median": smallest s with S(s) <= 1/2, or None when S stays above 1/2 up to the largest s observed
    (the median then exceeds it: "reached" False, "lower_bound" = largest s); "ci": [lower, upper],
    upper None when unbounded}.
    """
    def first_below(values):
        i = np.flatnonzero(values <= 0.5)
        return int(km.sizes[i[0]]) if i.size else None

    med = first_below(km.survival)
    return {"median": med, "reached": med is not None, "ci": [first_below(km.lower), first_below(km.upper)],
            "lower_bound": None if med is not None else max(km.largest_size, 0)}
