"""Check 2 of `pyclog validate`: restitution against YADE (data/yade/restitution.json): head-on
sphere-sphere and sphere-wall impacts, e in {0.1, 0.3, 0.5, 0.8, 0.95}, speeds {0.01, 0.1, 1, 5} m/s,
at a fine step (t_H/200) and at the paper's 5e-7 s: measured e, contact duration, peak overlap;
pyclog's "clamped" force (YADE's) first, then the paper's "attractive" one; and each variant against
the continuous solution of its own law."""

from __future__ import annotations

import math

import numpy as np

from pyclog.core import materials as mat
from pyclog.core.constants import SQRT_5_6
from pyclog.core.impact import Impact
from pyclog.validation.common import EPS32, Context, glass, impacts_on, load_json, rows_of

# ---- 2. restitution ----------------------------------------------------------------------------------
GEOM_CODE = {"sphere_sphere": "ss", "sphere_wall": "sw"}


def check_restitution(ctx: Context):
    rs = load_json("restitution.json")
    P = rs["parameters"]
    R, mu = P["R"], P["mu"]
    rows = rows_of(rs["rows"])
    conv = rows_of(rs["step_convergence"])
    calib = rs["calibration"]
    out = {"parameters": P, "calibration": calib}

    # calibration: pyclog's beta_calibrated (ODE) vs YADE's bisected betan (leapfrog at t_H/10000)
    cal_err, unsupported = {}, []
    for c in calib:
        try:
            b_py = -mat.beta_calibrated(c["e"], True) * SQRT_5_6
        except ValueError as exc:  # pyclog's root bracket stops at beta = -1 (e = 0.135 when clamped)
            unsupported.append((c["e"], str(exc)))
            c["betan_pyclog"] = None
            continue
        cal_err[c["e"]] = abs(b_py - c["betan"]) / c["betan"]
        c["betan_pyclog"] = b_py
    ctx.add("2 restitution", "pyclog clamped+calibrated can represent every e of the reference (0.1 ... 0.95)",
            float(len(unsupported)), 0.0,
            "count of e values for which pyclog.core.materials.beta_calibrated(e, clamped=True) raises: "
            + ("; ".join(f"e = {e}: {m}" for e, m in unsupported) if unsupported else "none")
            + f". Below e = exp(-2) = {math.exp(-2):.4f} the clamped law needs beta < -1 (YADE's bisected betan at "
            f"e = {calib[0]['e']:g} is {calib[0]['betan']:.4g}, beta = {-calib[0]['betan'] / SQRT_5_6:.4g}); an e "
            "that raises is left out of the clamped+calibrated checks below", len(calib), "count")
    bad_e = {e for e, _ in unsupported}
    ctx.add("2 restitution", "clamped calibration: pyclog beta_calibrated(e) vs YADE's bisected betan", max(cal_err.values()), 5e-4,
            "YADE's betan is bisected to |e - e_target| < 1e-7 with leapfrog at t_H/10000 (first-order step error "
            "~1e-5 in e, README item 10); pyclog solves the continuous ODE (DOP853, rtol 1e-11): the two agree "
            "to the YADE step error, largest where de/dbeta is smallest: "
            + ", ".join(f"{err:.1e} at e = {e:g}" for e, err in sorted(cal_err.items())), len(calib))

    def impacts_for(sel):
        ims = []
        for r in sel:
            g = GEOM_CODE[r["geom"]]
            ims.append(Impact(g, glass(r["e_target"], mu), R, r["v"], wall=glass(r["e_target"], mu) if g == "sw" else None,
                              phase=r["phase"], tag={"mode": r["mode"], "geom": r["geom"], "e_target": r["e_target"],
                                                      "v": r["v"], "phase": r["phase"]}))
        return ims

    def run_by_step(sel, nforce, dmap, precision=None):
        """(YADE row, pyclog result) pairs: one batch of replicas per (geometry, speed, step)."""
        groups = {}
        for r in sel:
            groups.setdefault((r["geom"], r["v"], r["dt"]), []).append(r)
        out = []
        for (_g, _v, dt), group in groups.items():
            out += list(zip(group, impacts_on(ctx, impacts_for(group), dt, nforce, dmap, precision=precision), strict=True))
        return out

    py = {}  # (pyclog variant, dt_kind) -> list of results, aligned with the YADE rows of that mode
    for variant, nforce, dmap, ymode in (("clamped+paper", "clamped", "paper", "paper"),
                                         ("clamped+calibrated", "clamped", "calibrated", "calibrated"),
                                         ("attractive+paper", "attractive", "paper", "paper")):
        skip = bad_e if dmap == "calibrated" and nforce == "clamped" else set()
        fine = [r for r in rows if r["mode"] == ymode and r["dt_kind"] == "fine" and r["e_target"] not in skip]
        py[(variant, "fine")] = run_by_step(fine, nforce, dmap)
        coarse = [r for r in rows if r["mode"] == ymode and r["dt_kind"] == "coarse" and r["e_target"] not in skip]
        py[(variant, "coarse")] = list(zip(coarse, impacts_on(ctx, impacts_for(coarse), P["coarse_dt"], nforce, dmap),
                                           strict=True))
    # float32, where cheap: the fine step, clamped + calibrated, v >= 0.1 m/s
    if ctx.float32:
        selmx = [r for r in rows if r["mode"] == "calibrated" and r["dt_kind"] == "fine" and r["e_target"] not in bad_e]
        sel32 = [r for r in selmx if r["v"] >= 0.1]
        py[("clamped+calibrated/float32", "fine")] = run_by_step(sel32, "clamped", "calibrated", "float32")
        py[("clamped+calibrated/mixed", "fine")] = run_by_step(selmx, "clamped", "calibrated", "mixed")

    # fine step: every variant against the continuous solution of its own law (pyclog alone)
    cont = {}
    for variant in ("clamped+paper", "clamped+calibrated", "attractive+paper"):
        clamped = variant.startswith("clamped")
        worst = {"e": 0.0, "duration": 0.0, "peak": 0.0}
        worst_at = {}  # e_target -> the largest of the three errors there
        for y, p in py[(variant, "fine")]:
            e_t = y["e_target"]
            beta = mat.beta_calibrated(e_t, True) if variant == "clamped+calibrated" else mat.beta_paper(e_t)
            key = (variant, e_t)
            if key not in cont:
                cont[key] = continuous_impact(beta, clamped)
            ce, cd, cp = cont[key]
            t0, d0 = hertz_scales(Impact(GEOM_CODE[y["geom"]], glass(e_t, mu), R, y["v"], wall=glass(e_t, mu)))
            p["continuous"] = {"e": ce, "duration": cd * t0, "peak_overlap": cp * d0}
            worst["e"] = max(worst["e"], abs(p["e_measured"] - ce) / ce)
            worst["duration"] = max(worst["duration"], abs(p["duration_free_flight"] - cd * t0) / (cd * t0))
            worst["peak"] = max(worst["peak"], abs(p["peak_overlap"] - cp * d0) / (cp * d0))
            here = max(abs(p["e_measured"] - ce) / ce, abs(p["duration_free_flight"] - cd * t0) / (cd * t0),
                       abs(p["peak_overlap"] - cp * d0) / (cp * d0))
            worst_at[e_t] = max(worst_at.get(e_t, 0.0), here)
        npts = len(py[(variant, "fine")])
        ctx.add("2 restitution", f"{variant}: pyclog at t_H/200 vs the continuous law (e, duration, peak overlap)",
                max(worst.values()), 2e-3,
                "the continuous solution of the same law (scaled ODE, DOP853, rtol 1e-11); e equals the target for "
                "clamped+calibrated and attractive+paper. What remains is pyclog's step error at t_H/200: "
                f"e {worst['e']:.1e}, duration {worst['duration']:.1e}, peak {worst['peak']:.1e} (tolerance 2e-3 "
                f"relative; the largest at e = {max(worst_at, key=worst_at.get):g})", npts)
    # fine step: like with like (clamped), pyclog vs YADE
    for variant in ("clamped+paper", "clamped+calibrated"):
        pairs = py[(variant, "fine")]
        de = np.array([abs(p["e_measured"] - y["e_measured"]) for y, p in pairs])
        rel = de / np.array([y["e_measured"] for y, _ in pairs])
        yerr = max(abs(y["e_measured"] - p["continuous"]["e"]) / p["continuous"]["e"] for y, p in pairs)
        ctx.add("2 restitution", f"e at the fine step t_H/200, {variant} vs YADE (2 geometries x 5 e x 4 speeds)",
                float(rel.max()), 1.5e-2,
                "both schemes carry a step error for the velocity-dependent force, with different constants "
                "(YADE: leapfrog, force from the half-step-old velocity, README item 10; pyclog: velocity Verlet with a "
                f"predicted velocity). YADE's own error against the continuous law here is up to {yerr:.1e} relative; "
                "tolerance 1.5% relative; "
                f"largest absolute difference {de.max():.2e}", len(pairs))
        dur = np.array([abs(p["duration_free_flight"] - y["duration_free_flight"]) / y["duration_free_flight"]
                        for y, p in pairs])
        pk = np.array([abs(p["peak_overlap"] - y["peak_overlap"]) / y["peak_overlap"] for y, p in pairs])
        ydur = max(abs(y["duration_free_flight"] - p["continuous"]["duration"]) / p["continuous"]["duration"] for y, p in pairs)
        ypk = max(abs(y["peak_overlap"] - p["continuous"]["peak_overlap"]) / p["continuous"]["peak_overlap"] for y, p in pairs)
        ctx.add("2 restitution", f"contact duration at t_H/200, {variant} vs YADE", float(dur.max()), 1e-2,
                f"t_out - t_in from the free flights; YADE's step error against the continuous law is up to {ydur:.1e}; "
                "1% relative", len(pairs))
        bound = np.array([3 * y["betan_used"] * y["dt"] / y["hertz_duration"] + 1e-3 for y, _ in pairs])
        ctx.add("2 restitution", f"peak overlap at t_H/200, {variant} vs YADE", float((pk / bound).max()), 1.0,
                "sampled maximum (sampling error < (pi/200)^2/8 = 3e-5); YADE's damping force lags half a step, "
                f"which shifts its peak by about betan dt/t_H (up to {ypk:.1e} from the continuous law, at betan = "
                f"{max(y['betan_used'] for y, _ in pairs):.3g}); each point's bound is 3 betan dt/t_H + 1e-3 relative "
                f"({100 * bound.max():.2g}% at betan {max(y['betan_used'] for y, _ in pairs):.3g}, {100 * bound.min():.2g}% "
                f"at {min(y['betan_used'] for y, _ in pairs):.2g}); largest relative difference {pk.max():.1e}", len(pairs),
                "scaled")
        py[(variant, "fine_err")] = {"de": de.tolist(), "dur": dur.tolist(), "peak": pk.tolist()}
    if ctx.float32:
        pairs32 = py[("clamped+calibrated/float32", "fine")]
        base = {(y["geom"], y["e_target"], y["v"]): p for y, p in py[("clamped+calibrated", "fine")]}
        d32 = []
        for y, p in pairs32:
            b = base[(y["geom"], y["e_target"], y["v"])]
            d32.append(abs(p["e_measured"] - b["e_measured"]) / (EPS32 * 2 * R / b["peak_overlap"]))
        dmx = max(abs(p["e_measured"] - base[(y["geom"], y["e_target"], y["v"])]["e_measured"])
                  for y, p in py[("clamped+calibrated/mixed", "fine")])
        ctx.add("2 restitution", "mixed precision vs float64 e at t_H/200, clamped+calibrated, all speeds", dmx, 1e-5,
                "float64 positions keep the overlap exact to 1e-16 m; the float32 contact force adds ~1e-7 relative "
                "per step, accumulated over ~200-300 steps with random signs (~2e-6); 1e-5 absolute",
                len(py[("clamped+calibrated/mixed", "fine")]), "abs")
        v32 = min(y["v"] for y, _ in pairs32)
        res32 = max(EPS32 * 2 * R / base[(y["geom"], y["e_target"], y["v"])]["peak_overlap"] for y, _ in pairs32)
        slow = [p["peak_overlap"] for y, p in py[("clamped+calibrated", "fine")] if y["v"] < v32]
        ctx.add("2 restitution", "float32 vs float64 e at t_H/200, clamped+calibrated, v >= 0.1 m/s",
                float(max(d32)), 10.0, "|e32 - e64| in units of eps32 x 2R / peak overlap (the float32 resolution of the "
                f"overlap at its peak, up to {res32:.1e} at {v32:g} m/s); pass below 10 units"
                + (f". Slower impacts are left out: their peak overlap, down to {min(slow) / R:.1e} R, is "
                   f"{min(slow) / (EPS32 * 2 * R):.0f} float32 ulps of the centre distance" if slow else ""),
                len(d32), "scaled")
    # coarse step (the paper's 5e-7 s): like with like, wider
    refused = [(v, y, p) for v in ("clamped+paper", "clamped+calibrated", "attractive+paper")
               for y, p in py[(v, "coarse")] if p.get("refused")]
    ctx.add("2 restitution", "impacts at dt = 5e-7 s that pyclog refuses (InstabilityError), of the YADE reference's",
            float(len(refused)), None,
            "expected: pyclog stops a run when gamma_n dt / m* > 1 (its explicit damping would turn unstable) or when "
            "a contact's omega dt > max_omega_dt = 1.25 (the step cannot follow the Hertz oscillation: fewer than ~3 "
            "steps per contact); YADE runs them"
            + (f" and returns e up to {max(y['e_measured'] for _, y, _ in refused):.3g}" if refused else "")
            + ". Refused: " + (", ".join(sorted(
                {f"{v} e = {y['e_target']} at {y['v']} m/s ({y['geom'].replace('sphere_', 's-')})" for v, y, _ in refused}))
                or "none"), sum(len(py[(v, "coarse")]) for v in ("clamped+paper", "clamped+calibrated", "attractive+paper")),
            "count")
    for variant in ("clamped+paper", "clamped+calibrated"):
        pairs = [(y, p) for y, p in py[(variant, "coarse")] if not p.get("refused")]
        big = [(y, p) for y, p in pairs if y["contact_steps"] >= 10]
        de = max(abs(p["e_measured"] - y["e_measured"]) for y, p in big)
        by_case = {}
        for y, _ in big:
            by_case.setdefault((y["geom"], y["e_target"], y["v"]), []).append(y["e_measured"])
        spread_case = max(by_case, key=lambda c: max(by_case[c]) - min(by_case[c]))
        lo, hi = min(by_case[spread_case]), max(by_case[spread_case])
        steps = [y["contact_steps"] for y, _ in big]
        ctx.add("2 restitution", f"e at dt = 5e-7 s, {variant} vs YADE, contacts of >= 10 steps", de, 5e-2,
                f"at {min(steps)}-{max(steps)} steps per contact both schemes carry their first-order error (YADE alone "
                f"spans {lo:.3f}-{hi:.3f} over the contact phase at e = {spread_case[1]:g}, {spread_case[2]:g} m/s); "
                "0.05 absolute", len(big), "abs")
        short = [(y, p) for y, p in pairs if y["contact_steps"] < 10]
        if not short:
            continue  # every contact of fewer than 10 steps was refused (see the count above)
        de_s = max(abs(p["e_measured"] - y["e_measured"]) for y, p in short)
        ctx.add("2 restitution", f"e at dt = 5e-7 s, {variant} vs YADE, contacts of < 10 steps", de_s, None,
                "expected: with 1-9 steps per contact e is set by where the contact starts on the step grid and by each "
                f"integrator's treatment of the damping (YADE alone: {min(y['e_measured'] for y, _ in short):.2f}-"
                f"{max(y['e_measured'] for y, _ in short):.2f}); shown, not compared",
                len(short), "abs")
    out["py"] = {f"{k[0]}|{k[1]}": v for k, v in py.items()}
    out["yade_rows"] = rows
    out["step_convergence"] = conv
    return out


def continuous_impact(beta: float, clamped: bool):
    """The head-on impact of docs/model.md's law in the continuous limit, scaled by delta_0 = (m* v0^2/K)^(2/5)
    and t_0 = delta_0/v0 (K = 4/3 Y* sqrt(R*)): x'' = -(x^(3/2) + sqrt(5)|beta| x^(1/4) x'), as in
    pyclog.core.materials.restitution_of_beta. Returns (e, duration, peak overlap), the duration measured as
    the YADE script does (from first touch to the zero of the post-impact free-flight gap, so a clamped
    contact's force-free tail counts), in units of t_0 and delta_0."""
    sol = mat.scaled_hertz_impact(float(beta), bool(clamped))
    e = sol.restitution
    return e, sol.separation_time + sol.separation_overlap / e, sol.peak_overlap


def hertz_scales(im: Impact):
    y, r, m = im.effective()
    k = 4 / 3 * y * math.sqrt(r)
    d0 = (m * im.v_n**2 / k) ** 0.4
    return d0 / im.v_n, d0
