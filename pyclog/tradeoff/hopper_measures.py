"""Hopper-level measures: the settled packing, the Beverloo discharge rate, and P(s).

They need whole hopper runs, so they use the soft CPU-sized scenes (the 'small' preset: 600 grains
of 7 MPa; the Beverloo hopper is the same material in a wider hopper), several replicas per batch
(pyclog.hopper.protocol.run_batch), and say how many runs stand behind each number. A 70 GPa hopper is
about 30x (dt) x 3 (grains) more work per run than these and is not run here.
"""

from __future__ import annotations

import math
import time

import numpy as np

from pyclog.core.constants import GRAVITY as G
from pyclog.hopper.config import HopperConfig
from pyclog.hopper.protocol import Hooks, run_batch


def packing_stats(x: np.ndarray, radii: np.ndarray, cfg: HopperConfig) -> dict:
    """Overlaps (grain-grain and grain-wall) and the bulk packing fraction of a settled flat hopper.

    The packing fraction counts the grains whose centres lie in a core cylinder (1.5 d from the
    wall, from 2 d above the floor to 2 d below the free surface, itself the 95th percentile of
    the heights), which is unbiased for a homogeneous packing.
    """
    from scipy.spatial import cKDTree

    d = cfg.d
    r0 = 0.5 * cfg["hopper"]["diameter"]
    if len(x) < 2:
        return {}
    pairs = cKDTree(x).query_pairs(2 * radii.max(), output_type="ndarray")
    dist = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    ov = radii[pairs[:, 0]] + radii[pairs[:, 1]] - dist
    gg = ov[ov > 0]
    floor = radii - x[:, 2]
    side = np.hypot(x[:, 0], x[:, 1]) + radii - r0
    walls = np.concatenate([floor[floor > 0], side[side > 0]])
    top = float(np.percentile(x[:, 2], 95))
    z_lo, z_hi, r_core = 2 * d, top - 2 * d, r0 - 1.5 * d
    core = (x[:, 2] > z_lo) & (x[:, 2] < z_hi) & (np.hypot(x[:, 0], x[:, 1]) < r_core)
    vol = math.pi * r_core**2 * max(z_hi - z_lo, 1e-30)
    phi = float((4 / 3 * math.pi * radii[core] ** 3).sum() / vol) if z_hi > z_lo else float("nan")
    n_contacts = np.bincount(pairs[ov > 0].ravel(), minlength=len(x))
    return {"mean_overlap_d": float(gg.mean() / d) if gg.size else 0.0,
            "max_overlap_d": float(max(gg.max() if gg.size else 0.0, walls.max() if walls.size else 0.0) / d),
            "mean_wall_overlap_d": float(walls.mean() / d) if walls.size else 0.0,
            "packing_fraction": phi, "coordination": float(n_contacts[core].mean()) if core.any() else float("nan"),
            "height_d": top / d, "n_core": int(core.sum())}


class SettledPacking(Hooks):
    """Records packing_stats of each replica when its plate opens (the settled packing)."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.stats: dict[int, dict] = {}

    def opened(self, sim, replica, seed):
        on = sim.active() & (sim.scene.replica == replica)
        self.stats[seed] = packing_stats(sim.positions()[on], sim.scene.radii[on], self.cfg)


def with_setting(cfg: HopperConfig, precision: str, dt_rayleigh: float, young: float | None = None) -> HopperConfig:
    changes = {"numerics.precision": precision, "numerics.dt": "auto", "numerics.dt_rayleigh": float(dt_rayleigh),
               "numerics.allow_large_dt": dt_rayleigh > 1.0}
    if young is not None:
        changes["material.young"] = float(young)
    return cfg.with_changes(changes)


def hopper_runs(cfg: HopperConfig, seeds, batch: int, device=None) -> dict:
    """Runs to the first clog, in batches; returns the results, the settled packings and the cost."""
    seeds = list(seeds)
    results, stats = [], {}
    t0 = time.perf_counter()
    steps = 0
    particle_steps = 0.0
    for k in range(0, len(seeds), batch):
        hook = SettledPacking(cfg)
        part = run_batch(cfg, seeds[k:k + batch], device=device, hooks=hook)
        results += part
        stats.update(hook.stats)
        steps += max(r.steps for r in part)
        particle_steps += sum(r.steps for r in part) * cfg["grains"]["count"]  # upper bound (grains leave)
    return {"results": results, "settled": stats, "wall_s": time.perf_counter() - t0, "batch_steps": steps,
            "particle_steps": particle_steps}


def settled_only(cfg: HopperConfig, seeds, device=None) -> dict:
    """Fill and settle only (the plate stays): the settled packing of each seed, in one batch."""
    closed = cfg.with_changes({"protocol.open_plate": False, "protocol.max_discharge_time": 1e-6})
    return hopper_runs(closed, seeds, batch=len(list(seeds)), device=device)


def avalanche_sizes(runs: dict) -> tuple[np.ndarray, int]:
    """Sizes of the clogged runs, and the number of censored runs (left out)."""
    res = runs["results"]
    s = np.array([r.avalanche_size for r in res if r.clogged])
    return s, sum(1 for r in res if not r.clogged)


def compare_distributions(s: np.ndarray, ref: np.ndarray, censored: int = 0, ref_censored: int = 0) -> dict:
    """Two-sample tests of avalanche sizes against the reference sample.

    Kolmogorov-Smirnov (exact where scipy can; conservative for discrete data), Anderson-Darling
    k-sample (more weight in the tails; p is floored/capped at 0.001/0.25 by scipy) and the mean
    with its standard error, all on the clogged runs; and the KS distance and p with the censored
    runs counted as s = infinity (their s is only a lower bound; a setting whose runs stop clogging
    differs from the reference there, which the clogged-only tests cannot see).
    """
    from scipy import stats

    s, ref = np.asarray(s, float), np.asarray(ref, float)
    big = 1e12
    ks_c = stats.ks_2samp(np.concatenate([s, np.full(censored, big)]), np.concatenate([ref, np.full(ref_censored, big)]))
    censored_part = {"censored": int(censored), "ref_censored": int(ref_censored),
                     "ks_censored_statistic": float(ks_c.statistic), "ks_censored_p": float(ks_c.pvalue)}
    if len(s) == 0 or len(ref) == 0:
        return {"n": int(len(s)), "n_ref": int(len(ref)), **censored_part}
    ks = stats.ks_2samp(s, ref)
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ad = stats.anderson_ksamp([s, ref])
        ad_p = float(ad.pvalue)
    except (ValueError, AttributeError, IndexError):
        ad_p = float("nan")
    mean, ref_mean = float(s.mean()), float(ref.mean())
    se = math.sqrt(s.var(ddof=1) / len(s) + ref.var(ddof=1) / len(ref)) if len(s) > 1 and len(ref) > 1 else float("nan")
    return {"n": int(len(s)), "n_ref": int(len(ref)), "mean_s": mean, "ref_mean_s": ref_mean,
            "err_mean_s": abs(mean - ref_mean) / ref_mean, "mean_diff_over_se": (mean - ref_mean) / se,
            "ks_statistic": float(ks.statistic), "ks_p": float(ks.pvalue), "ad_p": ad_p, **censored_part}


# ---- Beverloo ------------------------------------------------------------------------------------
def beverloo_scene(base: HopperConfig, outlet_d: float, grains: int, diameter_d: float, discharge_time: float) -> HopperConfig:
    return base.with_changes({"hopper.outlet": f"{outlet_d:g} d", "hopper.diameter": f"{diameter_d:g} d",
                              "grains.count": int(grains), "protocol.fill_fraction": 0.35,
                              "protocol.max_discharge_time": float(discharge_time)})


def discharge_rate(result, cfg: HopperConfig, lo: float = 0.1, hi: float = 0.5) -> dict:
    """Mass flow rate W (kg/s) from the exits between fractions lo and hi of the grains (steady
    flow, the bed still high), by a straight-line fit of the exit count against time; its error
    from the scatter of the rates of four sub-windows."""
    n = cfg["grains"]["count"]
    t = np.sort(np.asarray(result.exit_times_s, float))
    m = cfg["material"]["density"] * math.pi / 6 * cfg.d**3
    a, b = int(lo * n), int(hi * n)
    if len(t) < b + 1:
        return {"rate_kg_s": float("nan"), "rate_err": float("nan"), "exits": len(t)}
    k = np.arange(a, b)
    slope = np.polyfit(t[a:b], k, 1)[0]
    parts = np.array_split(np.arange(a, b), 4)
    sub = [np.polyfit(t[p], p, 1)[0] for p in parts if len(p) > 2]
    err = float(np.std(sub, ddof=1) / math.sqrt(len(sub))) if len(sub) > 1 else float("nan")
    return {"rate_kg_s": float(slope * m), "rate_err": err * m, "grains_per_s": float(slope), "exits": len(t)}


def fit_beverloo(outlets_d, rates, rho_bulk: float, d: float) -> dict:
    """W = C rho_b sqrt(g) (D - k d)^(5/2): a straight line through W^(2/5) against D gives C and k."""
    D = np.asarray(outlets_d, float) * d
    y = np.asarray(rates, float) ** 0.4
    slope, intercept = np.polyfit(D, y, 1)
    k = -intercept / slope / d
    c = slope**2.5 / (rho_bulk * math.sqrt(G))
    return {"C": float(c), "k": float(k)}
