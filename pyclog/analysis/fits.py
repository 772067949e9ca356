"""Fits: the geometric tail, the power law left of the peak, <s>(D), and the critical cone angle.
(Just over 400 lines: four fits, each with its likelihood, interval and the reasons it can refuse.)

Every fit returns a plain dict: the estimate, its interval at confidence `level` (default 0.95), the
numbers of runs or points behind it, and a "status" that is "ok" or says why there is no estimate.
Nothing is invented: a quantity the data cannot fix is None and the status says why.

- Geometric law (Janda et al. 2008): each grain escapes independently with probability p, so
  n(s) = p^s (1 - p) and <s> = p / (1 - p). Conditional on S >= s0 the excess S - s0 has the same law
  (no memory), so the tail right of the peak gives p by maximum likelihood; a censored run at s >= s0
  contributes P(S >= s) = p^(s - s0). The estimate is p = a / (a + b), a = sum of (s - s0), b = number
  of clogs; interval from the likelihood ratio. The decay size s_c = -1 / ln p (grains) is the scale of
  P(s) ~ exp(-s / s_c).
- Power law left of the peak: P(s) ~ s^alpha on s_min <= s <= s_peak (a truncated discrete power law),
  maximum likelihood with a likelihood-ratio interval.
- <s>(D): the divergent form <s> = A / (D_c - D)^gamma (fitted with D_c above every D measured: the
  approach to the critical outlet from below) and the non-divergent form <s> = C exp(k D^2) (Thomas &
  Durian, PRL 114, 178001 (2015): the clogging probability per grain falls like exp(-D^2) in 3D), both
  by weighted least squares on ln <s> with the bootstrap standard error of ln <s> at each D as the
  known error. Compared by AIC = 2 k - 2 ln L and BIC = k ln n - 2 ln L (Gaussian likelihood with
  those errors; k = 3 and 2 parameters, n = number of outlet sizes).
- Critical angle: logistic P(no clog | theta) = 1 / (1 + exp(-(theta - theta_c) / w)) fitted to the
  runs by maximum likelihood, profile-likelihood interval on theta_c; perfectly separated data have no
  finite fit and give the bracket between the two tested angles instead.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq, minimize, minimize_scalar
from scipy.special import expit, log_expit, logsumexp
from scipy.stats import chi2 as chi2_dist

from pyclog.analysis.distributions import LEVEL


def _half_chi2(level: float) -> float:
    return 0.5 * float(chi2_dist.ppf(level, 1))


def _lr_interval(loglike, x_hat: float, lo: float, hi: float, level: float) -> list:
    """{x in [lo, hi] : 2 [l(x_hat) - l(x)] <= chi2_1(level)}; a side that never drops returns its bound."""
    target = loglike(x_hat) - _half_chi2(level)

    def f(x):
        return loglike(x) - target

    left = lo if (x_hat <= lo or f(lo) >= 0) else brentq(f, lo, x_hat)
    right = hi if (x_hat >= hi or f(hi) >= 0) else brentq(f, x_hat, hi)
    return [float(left), float(right)]


def pooled_chi2(observed, expected, n_fitted: int, min_expected: float = 5.0) -> dict | None:
    """Pearson chi-square after merging adjacent bins (left to right) until each expects >= min_expected.

    Returns {chi2, dof, p_value, bins} or None where fewer than n_fitted + 2 bins remain.
    """
    obs_bins, exp_bins = [], []
    o_acc = e_acc = 0.0
    for o, e in zip(observed, expected, strict=True):
        o_acc += o
        e_acc += e
        if e_acc >= min_expected:
            obs_bins.append(o_acc)
            exp_bins.append(e_acc)
            o_acc = e_acc = 0.0
    if e_acc > 0 or o_acc > 0:
        if obs_bins:
            obs_bins[-1] += o_acc
            exp_bins[-1] += e_acc
        else:
            obs_bins.append(o_acc)
            exp_bins.append(e_acc)
    dof = len(obs_bins) - 1 - n_fitted
    if dof < 1:
        return None
    o, e = np.array(obs_bins), np.array(exp_bins)
    stat = float(((o - e) ** 2 / e).sum())
    return {"chi2": stat, "dof": int(dof), "p_value": float(chi2_dist.sf(stat, dof)), "bins": len(obs_bins)}


# ---- the geometric law ----------------------------------------------------------------------------


def decay_size(p):
    """s_c = -1 / ln p (grains): P(s) ~ exp(-s / s_c) for the geometric law; inf at p = 1, 0 at p = 0."""
    if p is None:
        return None
    if p >= 1:
        return math.inf
    if p <= 0:
        return 0.0
    return -1.0 / math.log(p)


def geometric_fit(sizes, clogged, s_start: int = 0, level: float = LEVEL) -> dict:
    """Escape probability p of n(s) ~ p^s (1 - p) from the runs with s >= s_start (maximum likelihood).

    Returns {status, p, p_ci, decay_size (grains), decay_size_ci, mean_excess = p / (1 - p), s_start,
    n_runs (used), n_clogged (used), n_censored (used), n_censored_dropped (censored below s_start:
    unknown whether they reach it), gof (Pearson chi-square of the clog counts when no used run is
    censored)}.
    """
    s = np.asarray(sizes, np.int64)
    c = np.asarray(clogged, bool)
    use = s >= s_start
    a = int((s[use] - s_start).sum())
    b = int(c[use].sum())
    out = {"s_start": int(s_start), "n_runs": int(use.sum()), "n_clogged": b, "n_censored": int((use & ~c).sum()),
           "n_censored_dropped": int((~use & ~c).sum()), "p": None, "p_ci": [None, None], "decay_size": None,
           "decay_size_ci": [None, None], "mean_excess": None, "gof": None}
    if out["n_runs"] == 0:
        return {**out, "status": f"no run with s >= {s_start}"}
    q = _half_chi2(level)
    if b == 0:
        # no clog at all: p = 1 is the estimate; the data only bound p from below
        lo = math.exp(-q / a) if a > 0 else 0.0
        return {**out, "status": "no clog with s >= s_start: only a lower bound on p", "p_ci": [lo, 1.0],
                "decay_size_ci": [decay_size(lo), None]}
    if a == 0:
        p_hat, ci = 0.0, [0.0, 1.0 - math.exp(-q / b)]
    else:
        p_hat = a / (a + b)

        def ll(p):
            return a * math.log(p) + b * math.log1p(-p)

        ci = _lr_interval(ll, p_hat, 1e-300, 1.0 - 1e-15, level)
    out.update(status="ok", p=p_hat, p_ci=ci, decay_size=decay_size(p_hat),
               decay_size_ci=[decay_size(ci[0]), decay_size(ci[1])], mean_excess=p_hat / (1 - p_hat))
    if out["n_censored"] == 0 and 0 < p_hat < 1 and b >= 10:
        k = s[use & c] - s_start
        kmax = int(k.max())
        obs = np.bincount(k, minlength=kmax + 2).astype(float)
        obs[-1] = 0.0  # open last bin: k > kmax (none observed)
        ks = np.arange(kmax + 1)
        exp_ = np.append(b * p_hat ** ks * (1 - p_hat), b * p_hat ** (kmax + 1))
        out["gof"] = pooled_chi2(obs, exp_, 1)
    return out


def p_from_mean(mean_size, mean_ci) -> dict:
    """Escape probability p = <s> / (1 + <s>) of the geometric law with mean <s>, the interval mapped."""
    def f(m):
        if m is None:
            return None
        return 1.0 if math.isinf(m) else m / (1 + m)

    return {"p": f(mean_size), "p_ci": [f(mean_ci[0]), f(mean_ci[1]) if mean_ci[1] is not None else 1.0]}


# ---- power law left of the peak -------------------------------------------------------------------


def power_law_fit(sizes, clogged, s_max: int, s_min: int = 1, level: float = LEVEL,
                  min_runs: int = 5) -> dict:
    """Exponent alpha of P(s) ~ s^alpha on s_min <= s <= s_max (clogs only), maximum likelihood.

    The law is normalised on those integers (a truncated discrete power law), so alpha > 0 is the growth
    left of the peak. Returns {status, alpha, alpha_ci, alpha_se (from the Fisher information), s_min,
    s_max, n_clogged (used), n_censored_dropped (censored runs inside the range), gof}.
    """
    s = np.asarray(sizes, np.int64)
    c = np.asarray(clogged, bool)
    inside = (s >= s_min) & (s <= s_max)
    x = s[inside & c]
    out = {"s_min": int(s_min), "s_max": int(s_max), "n_clogged": int(x.size),
           "n_censored_dropped": int((inside & ~c).sum()), "alpha": None, "alpha_ci": [None, None],
           "alpha_se": None, "gof": None}
    support = np.arange(s_min, s_max + 1)
    if support.size < 3:
        return {**out, "status": f"fewer than 3 sizes between s = {s_min} and the peak s = {s_max}"}
    if x.size < min_runs:
        return {**out, "status": f"fewer than {min_runs} clogs between s = {s_min} and s = {s_max}"}
    ls = np.log(support)
    total = float(np.log(x).sum())
    n = x.size

    def ll(alpha):
        return alpha * total - n * float(logsumexp(alpha * ls))

    bound = 30.0
    res = minimize_scalar(lambda a: -ll(a), bounds=(-bound, bound), method="bounded", options={"xatol": 1e-9})
    alpha = float(res.x)
    if abs(alpha) > bound - 1e-3:
        return {**out, "status": "no finite maximum (all clogs at one end of the range)"}
    w = np.exp(alpha * ls - logsumexp(alpha * ls))
    var_log = float((w * ls**2).sum() - (w * ls).sum() ** 2)
    obs = np.bincount(x - s_min, minlength=support.size).astype(float)
    out.update(status="ok", alpha=alpha, alpha_ci=_lr_interval(ll, alpha, -bound, bound, level),
               alpha_se=1 / math.sqrt(n * var_log) if var_log > 0 else None, gof=pooled_chi2(obs, n * w, 1))
    return out


# ---- <s>(D) ---------------------------------------------------------------------------------------


def _wls_line(x, y, w, max_slope: float | None = None):
    """Weighted least squares y = a + b x along the last axis (broadcast): (a, b, chi2).

    With max_slope, b is constrained to b <= max_slope (the optimum of a convex quadratic then lies on
    the boundary wherever the free slope exceeds it)."""
    sw = w.sum(-1)
    sx = (w * x).sum(-1)
    sy = (w * y).sum(-1)
    sxx = (w * x * x).sum(-1)
    sxy = (w * x * y).sum(-1)
    det = sw * sxx - sx * sx
    with np.errstate(divide="ignore", invalid="ignore"):
        b = (sw * sxy - sx * sy) / det
        if max_slope is not None:
            b = np.minimum(b, max_slope)
        a = (sy - b * sx) / sw
    r = y - a[..., None] - b[..., None] * x
    return a, b, (w * r * r).sum(-1)


def _delta_grid(outlet_d, n: int = 601):
    span = max(float(np.ptp(outlet_d)), 0.1)
    return np.geomspace(1e-4 * span, 100 * span, n)


def fit_divergent(outlet_d, mean_size, sigma_log, delta_grid=None) -> dict:
    """<s> = A / (D_c - D)^gamma by weighted least squares on ln <s>, D_c > max D.

    For each D_c the problem is linear in (ln A, gamma), with gamma >= 0 (a divergence, not a decay);
    D_c is found on a log grid of D_c - max D and refined. Returns {status, A, D_c, gamma, chi2, dof,
    p_value, at_bound (D_c on the edge of the search: the data locate no divergence), n_points}.
    """
    d = np.asarray(outlet_d, float)
    y = np.log(np.asarray(mean_size, float))
    w = 1 / np.asarray(sigma_log, float) ** 2
    n = d.size
    out = {"n_points": int(n), "n_params": 3, "A": None, "D_c": None, "gamma": None, "chi2": None, "dof": n - 3,
           "p_value": None, "at_bound": None}
    if n < 4:
        return {**out, "status": f"{n} outlet sizes: the 3-parameter fit needs at least 4"}
    delta = _delta_grid(d) if delta_grid is None else delta_grid
    dmax = d.max()

    def profile(log_delta):
        x = np.log(dmax + np.exp(log_delta) - d)
        return _wls_line(x, y, w, max_slope=0.0)

    _, _, chi = profile(np.log(delta)[:, None])
    i = int(np.nanargmin(chi))
    lo, hi = np.log(delta[max(i - 1, 0)]), np.log(delta[min(i + 1, delta.size - 1)])
    res = minimize_scalar(lambda t: float(profile(np.array(t))[2]), bounds=(lo, hi), method="bounded")
    best = float(res.x) if res.fun <= chi[i] else float(np.log(delta[i]))
    a, b, c2 = (float(v) for v in profile(np.array(best)))
    out.update(status="ok", A=math.exp(a), D_c=float(dmax + math.exp(best)), gamma=-b, chi2=c2,
               p_value=float(chi2_dist.sf(c2, n - 3)), at_bound=bool(i in (0, delta.size - 1)))
    if out["gamma"] <= 1e-12:  # a constant <s>: every D_c fits the same, so none is reported
        out.update(gamma=0.0, D_c=None, at_bound=None,
                   status="ok (gamma = 0 at its bound: <s> does not grow with D, no divergence)")
    elif out["at_bound"]:
        out["status"] = "ok (D_c at the edge of the search range: the data locate no divergence)"
    return out


def fit_exponential_square(outlet_d, mean_size, sigma_log) -> dict:
    """<s> = C exp(k D^2) by weighted least squares on ln <s>. Returns {status, C, k, chi2, dof, p_value}."""
    d = np.asarray(outlet_d, float)
    y = np.log(np.asarray(mean_size, float))
    w = 1 / np.asarray(sigma_log, float) ** 2
    n = d.size
    out = {"n_points": int(n), "n_params": 2, "C": None, "k": None, "chi2": None, "dof": n - 2, "p_value": None}
    if n < 3:
        return {**out, "status": f"{n} outlet sizes: the 2-parameter fit needs at least 3"}
    a, b, c2 = (float(v) for v in _wls_line(d * d, y, w))
    return {**out, "status": "ok", "C": math.exp(a), "k": b, "chi2": c2, "p_value": float(chi2_dist.sf(c2, n - 2))}


def information_criteria(chi2: float, sigma_log, n_params: int) -> dict:
    """AIC and BIC of a least-squares fit with known Gaussian errors sigma_log on ln <s>."""
    sig = np.asarray(sigma_log, float)
    n = sig.size
    loglike = -0.5 * chi2 - float(np.log(np.sqrt(2 * np.pi) * sig).sum())
    return {"log_likelihood": loglike, "AIC": 2 * n_params - 2 * loglike, "BIC": n_params * math.log(n) - 2 * loglike,
            "n_points": int(n), "n_params": int(n_params)}


def _verdict(delta: float, threshold: float = 2.0) -> str:
    """delta = criterion(exponential) - criterion(divergent)."""
    if delta > threshold:
        return "divergent"
    if delta < -threshold:
        return "exponential"
    return "undecided"


def compare_mean_size_models(outlet_d, mean_size, sigma_log) -> dict:
    """Fit both forms of <s>(D) and compare them by AIC and BIC.

    Returns {divergent, exponential (the fits, each with its "criteria"), delta_AIC, delta_BIC (exponential
    minus divergent: > 0 favours the divergent form), akaike_weight_divergent, favoured_by_AIC,
    favoured_by_BIC ("divergent", "exponential" or "undecided" when |delta| <= 2), favoured, and
    caveat where the divergent form wins without locating a divergence}.
    """
    div = fit_divergent(outlet_d, mean_size, sigma_log)
    expo = fit_exponential_square(outlet_d, mean_size, sigma_log)
    out = {"divergent": div, "exponential": expo, "delta_AIC": None, "delta_BIC": None,
           "akaike_weight_divergent": None, "favoured_by_AIC": None, "favoured_by_BIC": None, "favoured": None}
    for fit in (div, expo):
        fit["criteria"] = (information_criteria(fit["chi2"], sigma_log, fit["n_params"])
                           if fit["status"].startswith("ok") else None)
    if div["criteria"] and expo["criteria"]:
        da = expo["criteria"]["AIC"] - div["criteria"]["AIC"]
        db = expo["criteria"]["BIC"] - div["criteria"]["BIC"]
        va, vb = _verdict(da), _verdict(db)
        out.update(delta_AIC=da, delta_BIC=db, akaike_weight_divergent=float(expit(da / 2)),
                   favoured_by_AIC=va, favoured_by_BIC=vb, favoured=va if va == vb else "undecided")
        if "divergent" in (va, vb) and div["status"] != "ok":
            out["caveat"] = "the divergent form wins, but " + div["status"][4:-1]
    return out


def bootstrap_mean_size_fits(outlet_d, mean_boot, sigma_log, level: float = LEVEL) -> dict:
    """Percentile intervals of (A, D_c, gamma) and (C, k) refitted to bootstrap replicas of <s>(D).

    mean_boot: array (n_boot, n_points) of bootstrap <s> at each D; replicas with an infinite or
    missing <s> (no clog resampled at some D) are dropped. The weights stay those of the data.
    """
    from pyclog.analysis.distributions import percentile_interval

    d = np.asarray(outlet_d, float)
    m = np.asarray(mean_boot, float)
    good = np.all(np.isfinite(m) & (m > 0), axis=1)
    y = np.log(m[good])
    w = 1 / np.asarray(sigma_log, float) ** 2
    out = {"n_boot": int(m.shape[0]), "n_used": int(good.sum())}
    if good.sum() < 10:
        return {**out, "status": "fewer than 10 usable bootstrap replicas"}
    ci = {}
    if d.size >= 4:
        delta = _delta_grid(d)
        x = np.log(d.max() + delta[:, None] - d[None, :])  # (G, n)
        a, b, c2 = _wls_line(x[None, :, :], y[:, None, :], w, max_slope=0.0)  # (B, G)
        i = np.nanargmin(c2, axis=1)
        rows = np.arange(y.shape[0])
        gamma = -b[rows, i]
        flat = gamma <= 1e-12  # constant <s>: D_c undefined in that replica
        ci["A"] = percentile_interval(np.exp(a[rows, i]), level)
        ci["D_c"] = percentile_interval(np.where(flat, np.nan, d.max() + delta[i]), level)
        ci["gamma"] = percentile_interval(gamma, level)
        out["fraction_D_c_at_bound"] = float(np.mean(~flat & ((i == 0) | (i == delta.size - 1))))
        out["fraction_gamma_zero"] = float(np.mean(flat))
    if d.size >= 3:
        a, b, _ = _wls_line(d * d, y, w)
        ci["C"] = percentile_interval(np.exp(a), level)
        ci["k"] = percentile_interval(b, level)
    return {**out, "status": "ok", "ci": ci}


# ---- critical angle -------------------------------------------------------------------------------


def logistic_threshold_fit(theta_deg, event, level: float = LEVEL) -> dict:
    """Angle theta_c where P(event | theta) = 1/2, for P = 1 / (1 + exp(-(theta - theta_c) / w)).

    event: per run, True where the flow did not clog (see report.py for the definition used). Returns
    {status, theta_c, theta_c_ci (profile likelihood; a side None when the likelihood does not fall
    enough inside twice the tested range), width (w, degrees), bracket ([highest angle below the switch,
    lowest angle above it] for separated data), n_runs, n_events, angles}.
    """
    th = np.asarray(theta_deg, float)
    ev = np.asarray(event, bool)
    angles = np.unique(th)
    out = {"n_runs": int(th.size), "n_events": int(ev.sum()), "angles": angles.tolist(), "theta_c": None,
           "theta_c_ci": [None, None], "width": None, "bracket": None}
    if angles.size < 2:
        return {**out, "status": "fewer than 2 cone angles"}
    if not ev.any():
        return {**out, "status": f"every run clogged: theta_c above the largest angle tested ({angles.max():g} deg)",
                "bracket": [float(angles.max()), None]}
    if ev.all():
        return {**out, "status": f"no run clogged: theta_c below the smallest angle tested ({angles.min():g} deg)",
                "bracket": [None, float(angles.min())]}
    top_non, low_ev = th[~ev].max(), th[ev].min()
    if top_non < low_ev:
        return {**out, "status": "separated: every run below the bracket clogged, none above it; no finite width",
                "bracket": [float(top_non), float(low_ev)]}
    if top_non == low_ev:
        below, above = angles[angles < top_non], angles[angles > top_non]
        return {**out, "status": f"separated except at {top_non:g} deg: theta_c there, no finite width",
                "theta_c": float(top_non), "bracket": [float(below.max()) if below.size else None,
                                                       float(above.min()) if above.size else None]}
    centre, scale = float(th.mean()), float(max(th.std(), 1e-6))
    u = (th - centre) / scale
    sgn = np.where(ev, 1.0, -1.0)

    def nll(beta):
        return -float(log_expit(sgn * (beta[0] + beta[1] * u)).sum())

    res = minimize(nll, np.zeros(2), method="BFGS")
    b0, b1 = res.x
    if b1 <= 0:
        return {**out, "status": "the fraction of runs that do not clog does not increase with theta"}
    theta_c = centre - scale * b0 / b1
    width = scale / b1
    ll_max = -res.fun

    def profile(tc):
        v = (th - tc) / scale
        r = minimize_scalar(lambda lb: -float(log_expit(sgn * math.exp(lb) * v).sum()), bounds=(-12.0, 8.0),
                            method="bounded")
        return -float(r.fun)

    span = float(np.ptp(th))
    lo_lim, hi_lim = float(th.min() - 2 * span), float(th.max() + 2 * span)
    target = ll_max - _half_chi2(level)

    def side(bound):
        if profile(bound) >= target:
            return None
        return float(brentq(lambda t: profile(t) - target, bound, theta_c) if bound < theta_c
                     else brentq(lambda t: profile(t) - target, theta_c, bound))

    out.update(status="ok", theta_c=float(theta_c), width=float(width), theta_c_ci=[side(lo_lim), side(hi_lim)])
    return out
