"""Check 3 of `pyclog validate` (full run only): the Chung & Ooi (2011) impact benchmarks: elastic
normal impacts against analytic Hertz (tests 1-2), normal impacts on a rigid plane at several e
(test 3), and oblique impacts against YADE (data/yade/oblique_impact.json), against pyclog's law
integrated by the NumPy reference, and against the rigid-body sliding limit (test 4)."""

from __future__ import annotations

import math

import numpy as np

from pyclog.core import materials as mat
from pyclog.core.backends import REFERENCE
from pyclog.core.constants import SPHERE_INERTIA, SQRT_5_6
from pyclog.core.impact import Impact, run_impacts
from pyclog.core.materials import Material
from pyclog.validation.common import Context, impacts_on, load_json, rows_of

# ---- 3. Chung & Ooi (2011) impact benchmarks ----------------------------------------------------------
# Materials of Chung & Ooi, Granular Matter 13, 643-656 (2011), tests 1-4 (as used by YADE's benchmark
# scripts of that paper). A "rigid" plane is the same material RIGID times stiffer.
CO_MATERIALS = {
    "glass": dict(young=4.8e10, poisson=0.20, density=2800.0),
    "limestone": dict(young=2.0e10, poisson=0.25, density=2500.0),
    "aluminium_alloy_t2": dict(young=7.0e10, poisson=0.30, density=2699.0),
    "magnesium_alloy": dict(young=4.0e10, poisson=0.35, density=1800.0),
    "aluminium_oxide": dict(young=3.8e11, poisson=0.23, density=4000.0),
    "cast_iron": dict(young=1.0e11, poisson=0.25, density=7000.0),
    "aluminium_alloy": dict(young=7.0e10, poisson=0.33, density=2700.0),
}
RIGID = 1e6
HERTZ_TIME = 2 * 0.4 * math.gamma(0.4) * math.gamma(0.5) / math.gamma(0.9)  # t_c = 2.94328 delta_max / v


def co_material(name, e=1.0, mu=0.0, rigid=False):
    m = dict(CO_MATERIALS[name])
    if rigid:
        m["young"] *= RIGID
    return Material(name + ("_plane" if rigid else ""), restitution=e, friction=mu, **m)


def hertz_exact(im: Impact):
    """Analytic elastic Hertz impact: (duration, peak overlap, peak force) with t_c = 2.94328 delta_m / v."""
    y, r, m = im.effective()
    d = (15 * m * im.v_n**2 / (16 * y * math.sqrt(r))) ** 0.4
    return HERTZ_TIME * d / im.v_n, d, 4 / 3 * y * math.sqrt(r) * d**1.5


def total_spring_reference(grain: Material, wall: Material, R, v_n, v_t, dt):
    """A sphere hitting a plane obliquely under docs/model.md's law (total spring, clamped normal force,
    calibrated damping), integrated by the float64 NumPy reference (pyclog.core.reference, through the impact
    harness) at the step dt. All spheres start at the height R + v_max dt / 2 above the plane.
    Returns arrays (e_n, e_t, omega, v_cp) after the impact."""
    v_n, v_t = np.asarray(v_n, float), np.asarray(v_t, float)
    ims = [Impact("sw", grain, R, float(a), wall=wall, v_t=float(b), phase=0.5 * float(v_n.max()) / float(a) - 2.0)
           for a, b in zip(v_n, v_t, strict=True)]
    res = run_impacts(ims, dt, "clamped", "calibrated", device=REFERENCE, max_speed=1e3)
    e_n = np.array([r["v_n_after"] / r_n for r, r_n in zip(res, v_n, strict=True)])
    vx = np.array([r["v_t_after"] for r in res])
    w = np.array([r["omega_after"] for r in res])
    with np.errstate(divide="ignore", invalid="ignore"):
        return e_n, np.where(v_t > 0, vx / v_t, np.nan), w, vx - R * w


def yade_law_reference(grain: Material, wall: Material, R, v_n, v_t, dt):
    """A sphere hitting a plane obliquely under YADE's Hertz-Mindlin law (validation/README.md items 5, 9),
    integrated in float64 NumPy with pyclog's scheme at the step dt (vectorised over the impacts): the
    normal force as pyclog's clamped one (the like-for-like setting), an incremental tangential spring
    dF_el = -k_t v_t dt capped at mu F_n, and no viscous shear while sliding (F_el - gamma_t v_t while
    sticking); lever arm R - delta/2 (YADE's facets). This is YADE's law, not pyclog's: pyclog's is
    total_spring_reference. Returns arrays (e_n, e_t, omega, v_cp) after the impact."""
    v_n, v_t = np.asarray(v_n, float), np.asarray(v_t, float)
    y, g = mat.effective_young(grain, wall), mat.effective_shear(grain, wall)
    e_pair, mu = mat.pair_restitution(grain, wall), mat.pair_friction(grain, wall)
    beta = mat.beta_calibrated(e_pair, True)
    m = grain.density * 4 / 3 * math.pi * R**3
    inertia = SPHERE_INERTIA * m * R**2
    z = np.full(v_n.shape, R + 0.5 * v_n.max() * dt)
    vz, vx, w = -v_n.copy(), v_t.copy(), np.zeros_like(v_n)
    f_el = np.zeros_like(v_n)  # the elastic shear force, N
    fz, fx, tq = np.zeros_like(v_n), np.zeros_like(v_n), np.zeros_like(v_n)
    started = np.zeros(v_n.shape, bool)
    done = np.zeros(v_n.shape, bool)
    s56 = SQRT_5_6
    for _ in range(10_000_000):
        ax, az, al = fx / m, fz / m, tq / inertia
        vx_h, vz_h, w_h = vx + 0.5 * dt * ax, vz + 0.5 * dt * az, w + 0.5 * dt * al
        z = z + dt * vz_h
        vxp, vzp, wp = vx_h + 0.5 * dt * ax, vz_h + 0.5 * dt * az, w_h + 0.5 * dt * al
        delta = R - z
        on = delta > 0
        dl = np.where(on, delta, 0.0)
        srd = np.sqrt(R * dl)
        k_n, k_t = 4 / 3 * y * srd, 8 * g * srd
        g_n = -2 * s56 * beta * np.sqrt(2 * y * m * srd)
        g_t = -2 * s56 * beta * np.sqrt(k_t * m)
        fn = np.maximum(k_n * dl - g_n * vzp, 0.0)
        arm = R - 0.5 * dl
        vcp = vxp - arm * wp
        f_el = f_el - k_t * vcp * dt
        lim = mu * fn
        over = np.abs(f_el) > lim
        f_el = np.where(over, np.sign(f_el) * lim, f_el)
        ft = np.where(over, f_el, f_el - g_t * vcp)
        f_el = np.where(on, f_el, 0.0)
        fz = np.where(on, fn, 0.0)
        fx = np.where(on, ft, 0.0)
        tq = np.where(on, -arm * ft, 0.0)
        vx = vx_h + 0.5 * dt * fx / m
        vz = vz_h + 0.5 * dt * fz / m
        w = w_h + 0.5 * dt * tq / inertia
        done |= started & ~on
        started |= on
        if done.all():
            break
    with np.errstate(divide="ignore", invalid="ignore"):
        return vz / v_n, np.where(v_t > 0, vx / v_t, np.nan), w, vx - R * w


def check_chung_ooi(ctx: Context):
    out = {}
    # -- tests 1 and 2: elastic normal impacts against analytic Hertz ------------------------------
    t12 = []
    for test, geom, name, R, v in (("1", "ss", "glass", 0.010, 20.0), ("1", "ss", "limestone", 0.010, 20.0),
                                   ("2", "sw", "aluminium_alloy_t2", 0.10, 0.2), ("2", "sw", "magnesium_alloy", 0.10, 0.2)):
        im = Impact(geom, co_material(name), R, v, wall=co_material(name, rigid=True) if geom == "sw" else None,
                    tag={"test": test, "material": name})
        t_c, d_m, f_m = hertz_exact(im)
        r = impacts_on(ctx, [im], t_c / 1000, "clamped", "calibrated")[0]
        r.update(analytic_duration=t_c, analytic_peak_overlap=d_m, analytic_peak_force=f_m)
        t12.append(r)
    err = {k: max(abs(r[a] - r[b]) / r[b] for r in t12) for k, a, b in (
        ("duration", "duration_free_flight", "analytic_duration"), ("peak overlap", "peak_overlap", "analytic_peak_overlap"),
        ("peak force", "peak_force", "analytic_peak_force"))}
    err["e"] = max(abs(r["e_measured"] - 1.0) for r in t12)
    ctx.add("3 Chung & Ooi", "tests 1-2: elastic normal impacts (2 sphere pairs, 2 spheres on a rigid plane) vs analytic Hertz",
            max(err.values()), 1e-4, "duration t_c = 2.9433 delta_m/v, peak overlap delta_m = (15 m* v^2/(16 Y* sqrt R*))^(2/5), "
            "peak force, e = 1; at t_H/1000: sampling error of the peaks < (pi/1000)^2/8 = 1.2e-6, velocity Verlet "
            "conserves energy to O(dt^2); largest: " + ", ".join(f"{k} {v:.1e}" for k, v in err.items()), 4 * len(t12))
    out["tests12"] = t12
    # -- test 3: normal impacts on a rigid plane at different e ----------------------------------
    t3 = []
    for name in ("aluminium_oxide", "cast_iron"):
        for variant, nforce, dmap in (("clamped+calibrated", "clamped", "calibrated"), ("clamped+paper", "clamped", "paper"),
                                      ("attractive+paper", "attractive", "paper")):
            ims = [Impact("sw", co_material(name, e), 2.5e-3, 3.9, wall=co_material(name, e, rigid=True),
                          tag={"material": name, "variant": variant, "e_target": e}) for e in (0.2, 0.4, 0.6, 0.8, 1.0)]
            t3 += impacts_on(ctx, ims, ims[0].hertz()[0] / 200, nforce, dmap)
    e3 = max(abs(r["e_measured"] - r["e_target"]) / r["e_target"] for r in t3 if r["variant"] != "clamped+paper")
    hi = max((r["e_measured"], r["e_target"]) for r in t3 if r["variant"] == "clamped+paper" and r["e_target"] == 0.2)
    ctx.add("3 Chung & Ooi", "test 3: e_out = e_in on a rigid plane (alumina, cast iron; clamped+calibrated and attractive+paper)",
            e3, 2e-3, "as check 2: pyclog's step error at t_H/200 (the clamped+paper variant is shown, not checked: "
            f"it gives e_out > e_in, {hi[0]:.3f} for e_in = 0.2)", sum(r["variant"] != "clamped+paper" for r in t3))
    out["test3"] = t3
    # -- test 4: oblique impacts -------------------------------------------------------------------
    ob = load_json("oblique_impact.json")
    P = ob["parameters"]
    yrows = rows_of(ob["rows"])
    t4 = {}
    worst = {"pyclog_vs_total": 0.0, "yade_vs_incremental": 0.0, "sliding_py_vs_yade": 0.0, "sliding_vs_analytic": 0.0,
             "stick_py_vs_yade": 0.0}
    crit = math.degrees(math.atan(3.5 * P["mu"] * (1 + P["e"])))
    for name, mp in P["materials"].items():
        g = co_material(name, P["e"], P["mu"])
        w = co_material(name, P["e"], P["mu"], rigid=True)
        R = P["R"]
        yf = [r for r in yrows if r["material"] == name and r["obstacle"] == "facet"]
        yw = [r for r in yrows if r["material"] == name and r["obstacle"] == "wall"]
        ims = [Impact("sw", g, R, r["v_n0"], wall=w, v_t=r["v_t0"], tag={"angle": r["angle_deg"]}) for r in yf]
        py_ = impacts_on(ctx, ims, mp["dt"], "clamped", "calibrated")
        vn = np.array([r["v_n0"] for r in yf])
        vt = np.array([r["v_t0"] for r in yf])
        dt_ref = mp["hertz_duration_full_speed"] / 10000
        refs = {"total": total_spring_reference(g, w, R, vn, vt, dt_ref),
                "incremental": yade_law_reference(g, w, R, vn, vt, dt_ref)}
        same_dt = total_spring_reference(g, w, R, vn, vt, mp["dt"])
        ang = np.array([r["angle_deg"] for r in yf])
        scale_w = vt / R  # spin normalised by v_t0 / R
        pe_n = np.array([p["e_measured"] for p in py_])
        pe_t = np.array([p["v_t_after"] for p in py_]) / vt
        pw = np.array([p["omega_after"] for p in py_])
        ye_t = np.array([r["e_t"] for r in yf])
        yw_ = np.array([r["omega_after"] for r in yf])
        ye_n = np.array([r["e_n"] for r in yf])

        def dev(e_n, e_t, om, ref, scale_w=scale_w):
            return np.maximum.reduce([np.abs(e_n - ref[0]), np.abs(e_t - ref[1]), np.abs(om - ref[2]) / scale_w])

        d_py = dev(pe_n, pe_t, pw, refs["total"])
        d_same = dev(pe_n, pe_t, pw, same_dt)
        d_y = dev(ye_n, ye_t, yw_, refs["incremental"])
        slide = ang >= crit + 2
        an_et = 1 - P["mu"] * (1 + pe_n) * vn / vt
        an_w = 2.5 * P["mu"] * (1 + pe_n) * vn / R
        worst["pyclog_vs_total"] = max(worst["pyclog_vs_total"], float(d_py.max()))
        worst["pyclog_vs_same_dt"] = max(worst.get("pyclog_vs_same_dt", 0.0), float(d_same.max()))
        worst["yade_vs_incremental"] = max(worst["yade_vs_incremental"], float(d_y.max()))
        worst["sliding_py_vs_yade"] = max(worst["sliding_py_vs_yade"], float(dev(pe_n, pe_t, pw, (ye_n, ye_t, yw_))[slide].max()))
        worst["sliding_vs_analytic"] = max(worst["sliding_vs_analytic"], float(np.maximum(
            np.abs(pe_t - an_et), np.abs(pw - an_w) / scale_w)[slide].max()))
        worst["peak_delta_over_R"] = max(worst.get("peak_delta_over_R", 0.0), max(p["peak_overlap"] for p in py_) / R)
        worst["stick_py_vs_yade"] = max(worst["stick_py_vs_yade"], float(np.abs(pe_t - ye_t)[~slide].max()))
        t4[name] = {"angle": ang.tolist(), "v_n0": vn.tolist(), "v_t0": vt.tolist(),
                    "pyclog": {"e_n": pe_n.tolist(), "e_t": pe_t.tolist(), "omega": pw.tolist(),
                               "v_cp": [p["v_t_after"] - R * p["omega_after"] for p in py_]},
                    "yade_facet": {"e_n": ye_n.tolist(), "e_t": ye_t.tolist(), "omega": yw_.tolist(),
                                   "v_cp": [r["v_cp_after"] for r in yf]},
                    "yade_wall": {"e_n": [r["e_n"] for r in yw], "e_t": [r["e_t"] for r in yw],
                                  "omega": [r["omega_after"] for r in yw], "v_cp": [r["v_cp_after"] for r in yw]},
                    **{f"ref_{law}": {"e_n": ref[0].tolist(), "e_t": ref[1].tolist(), "omega": ref[2].tolist(),
                                      "v_cp": ref[3].tolist()} for law, ref in refs.items()},
                    "analytic_sliding": {"e_t": an_et.tolist(), "omega": an_w.tolist()}, "R": R, "mu": P["mu"], "e": P["e"]}
    tol_ob = 2e-3
    ctx.add("3 Chung & Ooi", "test 4 oblique: pyclog vs the total-spring law integrated in NumPy with pyclog's scheme at the same step",
            worst["pyclog_vs_same_dt"], 1e-4, "e_n, e_t and omega R/v_t0, absolute, at YADE's step t_H/500 (40 impacts): the "
            "kernels implement docs/model.md's law as written (float64 rounding and the step at which stick turns to slip)", 2 * 20,
            "abs")
    ctx.add("3 Chung & Ooi", "test 4 oblique: pyclog (t_H/500) vs the continuous total-spring law (t_H/10000)",
            worst["pyclog_vs_total"], 2e-2, "the step error at t_H/500, first order in dt (largest on the spin after the most grazing "
            "impacts, whose "
            "omega R/v_t0 is the smallest); the reference, pyclog.core.reference through pyclog.core.impact, runs at t_H/10000; "
            "absolute", 2 * 20, "abs")
    ctx.add("3 Chung & Ooi", "test 4 oblique: YADE (hertzian facet, t_H/500) vs the continuous incremental-spring law",
            worst["yade_vs_incremental"], 2e-2, "YADE's law (README items 5, 9: incremental spring, no viscous part while "
            "sliding) integrated the same way at t_H/10000: YADE implements its law to a first-order step error of the "
            "size of pyclog's above", 2 * 20, "abs")
    ctx.add("3 Chung & Ooi", f"test 4 oblique, gross sliding (incidence >= {crit + 2:.0f} deg): pyclog vs YADE facet",
            worst["sliding_py_vs_yade"], tol_ob, "sliding throughout the contact, both laws give F_t = mu F_n: they coincide "
            f"(sliding limit tan(theta) > 7 mu (1+e)/2, theta > {crit:.1f} deg)", 2 * sum(1 for a in t4[name]["angle"] if a >= crit + 2),
            "abs")
    ctx.add("3 Chung & Ooi", "test 4 oblique, gross sliding: pyclog vs the rigid-body sliding solution",
            worst["sliding_vs_analytic"], 5e-3, "e_t = 1 - mu (1 + e_n) v_n/v_t, omega = 5 mu (1 + e_n) v_n / (2R) with pyclog's "
            f"measured e_n; pyclog's lever arm R - delta/2 (delta/R up to {worst['peak_delta_over_R']:.1e}) lowers the spin "
            f"by up to {0.5 * worst['peak_delta_over_R']:.1e} relative", 2 * 2 * 10,
            "abs")
    ctx.add("3 Chung & Ooi", "test 4 oblique, incidence below the sliding limit: pyclog vs YADE e_t", worst["stick_py_vs_yade"], None,
            "expected: docs/model.md's total spring (pyclog) and YADE's incremental spring differ while the contact sticks and "
            "the overlap changes (README item 5); each code matches its own law (the two checks above)", 2 * 10, "abs")
    out["test4"] = t4
    out["test4_critical_angle"] = crit
    return out
