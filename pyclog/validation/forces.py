"""Check 1 of `pyclog validate`: contact forces against YADE (data/yade/normal_force.json): the normal
force over four decades of overlap, the damping force at imposed approach/separation speeds, the
lever arms, the tangential force along a path past the Coulomb limit, and an overlap change at
fixed tangential displacement."""

from __future__ import annotations

import math

import numpy as np

from pyclog.core import materials as mat
from pyclog.core.scene import Scene
from pyclog.core.walls import Plane
from pyclog.validation.common import EPS32, EPS64, HEAVY, YADE_HERTZ_FAC, ZPAIR, Context, _simulation, glass, load_json, rel_err, rows_of


# ---- 1. contact forces ----------------------------------------------------------------------------
def _tol64(delta, R, ops=64):
    """float64 tolerance of a force computed from positions: the overlap R_i + R_j - |r| loses
    |r|/delta of its digits (cancellation; the same arithmetic in both codes, but not necessarily
    the same rounding), a Hertz force amplifies that by 3/2; plus ~ops roundings of the law itself."""
    return 1.5 * 4 * EPS64 * (2 * R / delta) + ops * EPS64


def check_contact_forces(ctx: Context):
    nf = load_json("normal_force.json")
    P = nf["parameters"]
    R, mu, e = P["R"], P["mu"], P["e"]
    out = {"parameters": P}
    md = []

    # -- elastic normal force: every overlap of both geometries as replicas of one scene ---------
    el = nf["elastic"]
    ss, sw = el["sphere_sphere"], el["sphere_wall"]
    results = {}
    for prec in ["float64"] + (["float32", "mixed"] if ctx.float32 else []):
        pos, rep = [], []
        for k, r in enumerate(ss):
            pos += [[0.0, 0.0, ZPAIR], [2 * R - r["delta_imposed"], 0.0, ZPAIR]]
            rep += [k, k]
        n_ss = len(ss)
        for k, r in enumerate(sw):
            pos.append([0.0, 0.0, R - r["delta_imposed"]])
            rep.append(n_ss + k)
        scene = Scene(positions=pos, radii=R, materials=(glass(1.0, mu),), replica=rep, walls=(Plane(),),
                      gravity=(0, 0, 0), dt=1e-9, precision=prec)
        f = _simulation(scene, ctx, prec).forces()  # forces at the imposed state, computed at construction
        f_ss = f[1 : 2 * n_ss : 2, 0]
        f_sw = f[2 * n_ss :, 2]
        results[prec] = (f_ss, f_sw)
    dr = np.array([r["delta_over_R"] for r in ss])
    y_ss = np.array([r["Fn_yade"] for r in ss])
    y_sw = np.array([r["Fn_yade"] for r in sw])
    f_ss, f_sw = results["float64"]
    tol = np.array([_tol64(d * R, R) for d in dr])
    err_ss = np.abs(f_ss - y_ss) / y_ss
    ctx.add("1 forces", "normal force vs overlap, sphere-sphere, float64 (delta/R 1e-6..1e-2)", float(np.max(err_ss / tol)),
            1.0, "max over the points of |F_pyclog - F_yade|/F_yade divided by the point's float64 bound "
            "(4 eps 2R/delta x 3/2 for the overlap's cancellation + 64 eps: 1e-9 at delta/R = 1e-6, 1.4e-14 at 1e-2); "
            f"largest relative difference {err_ss.max():.2e}", len(dr), "scaled")
    hz = math.sqrt(YADE_HERTZ_FAC / (1 + YADE_HERTZ_FAC))
    err_sw = np.abs(f_sw * hz - y_sw) / y_sw
    ctx.add("1 forces", "normal force vs overlap, sphere-wall, float64", float(np.max(err_sw / tol)), 1.0,
            "as above, with pyclog's force times sqrt(R*_yade/R) = (1 + 1e-8)^-1/2: YADE's hertzian wall is a sphere "
            f"of radius 1e8 R (its raw forces are 5.0e-9 low); largest relative difference {err_sw.max():.2e} "
            f"(uncorrected {rel_err(f_sw, y_sw):.2e})", len(dr), "scaled")
    if "float32" in results:
        g_ss, g_sw = results["float32"]
        ok = dr >= 1e-4
        tol32 = np.array([1.5 * 4 * EPS32 * (2 / d) + 64 * EPS32 for d in dr])
        e32 = max(float(np.max((np.abs(g_ss - y_ss) / y_ss / tol32)[ok])),
                  float(np.max((np.abs(g_sw * hz - y_sw) / y_sw / tol32)[ok])))
        ctx.add("1 forces", "normal force vs overlap, both geometries, float32 (delta/R >= 1e-4)", e32, 1.0,
                "max ratio of |F32 - F_yade|/F_yade to the float32 bound 6 eps32 2R/delta + 64 eps32 (= 1.1e-2 at "
                "delta/R = 1e-4, 7e-6 at 1e-2): the overlap is a difference of float32 positions; below 1e-4 R "
                f"the overlap has fewer than ~3 significant float32 digits; largest relative difference "
                f"{max(rel_err(g_ss[ok], y_ss[ok]), rel_err(g_sw[ok], y_sw[ok])):.2e}", int(2 * ok.sum()), "scaled")
    if "mixed" in results:
        m_ss, m_sw = results["mixed"]
        e_mx = max(rel_err(m_ss, y_ss), rel_err(m_sw * hz, y_sw)) / EPS32
        ctx.add("1 forces", "normal force vs overlap, both geometries, mixed precision (all overlaps)", e_mx, 16.0,
                "float64 positions and overlap, float32 contact arithmetic: the force carries a few float32 roundings "
                "(in units of eps32 = 1.2e-7), whatever the overlap", int(2 * len(dr)), "eps32")
    out["elastic"] = {"delta_over_R": dr.tolist(), "ss_yade": y_ss.tolist(), "sw_yade": y_sw.tolist(),
                      "ss_pyclog": f_ss.tolist(), "sw_pyclog": f_sw.tolist(),
                      "sw_yade_default": [r["Fn_yade"] for r in el["sphere_wall_default"]],
                      "facet_yade_default": [r["Fn_yade"] for r in el["sphere_facet_default"]],
                      "box_yade": [r["Fn_yade"] for r in el["sphere_box"]],
                      "facet_yade": [r["Fn_yade"] for r in el["sphere_facet"]]}
    if "mixed" in results:
        out["elastic"]["ss_pyclog_mixed"] = results["mixed"][0].tolist()
    if "float32" in results:
        out["elastic"]["ss_pyclog32"] = results["float32"][0].tolist()
        out["elastic"]["sw_pyclog32"] = results["float32"][1].tolist()

    # -- damping: normal force at imposed normal speeds, tangential viscous force -----------------
    damp = nf["damping"]
    dss, dsw = damp["betan/sphere_sphere"], damp["betan/sphere_wall"]
    tss, tsw = damp["tangential_betan/sphere_sphere"], damp["tangential_betan/sphere_wall"]
    dres = {}
    for nforce in ("clamped", "attractive"):
        pos, vel, rep = [], [], []
        k = 0
        for r in dss:
            v = r["v_approach"]
            pos += [[0, 0, ZPAIR], [2 * R - r["delta_over_R"] * R, 0, ZPAIR]]
            vel += [[0.5 * v, 0, 0], [-0.5 * v, 0, 0]]
            rep += [k, k]
            k += 1
        for r in tss:
            pos += [[0, 0, ZPAIR], [2 * R - r["delta_over_R"] * R, 0, ZPAIR]]
            vel += [[0, 0, -0.5 * r["v_t_rel"]], [0, 0, 0.5 * r["v_t_rel"]]]
            rep += [k, k]
            k += 1
        n_pair = len(pos)
        for r in dsw:
            pos.append([0, 0, R - r["delta_over_R"] * R])
            vel.append([0, 0, -r["v_approach"]])
            rep.append(k)
            k += 1
        for r in tsw:
            pos.append([0, 0, R - r["delta_over_R"] * R])
            vel.append([r["v_t_rel"], 0, 0])
            rep.append(k)
            k += 1
        scene = Scene(positions=pos, radii=R, velocities=vel, materials=(glass(e, mu),), replica=rep,
                      walls=(Plane(),), gravity=(0, 0, 0), dt=1e-9, normal_force=nforce,
                      damping_map="paper")
        sim = _simulation(scene, ctx)
        f, t = sim.forces(), sim.torques()
        nd = len(dss)
        dres[nforce] = {
            "ss_n": f[1 : 2 * nd : 2, 0], "ss_t": np.linalg.norm(f[2 * nd + 1 : n_pair : 2][:, [1, 2]], axis=1),
            "ss_torque": np.linalg.norm(t[2 * nd + 1 : n_pair : 2], axis=1),
            "sw_n": f[n_pair : n_pair + len(dsw), 2],
            "sw_t": np.linalg.norm(f[n_pair + len(dsw) :, :2], axis=1),
            "sw_torque": np.linalg.norm(t[n_pair + len(dsw) :], axis=1),
        }
    cl = dres["clamped"]
    # relative to the elastic force of the row (the clamped total is often exactly 0)
    errs = []
    for rows, fp in ((dss, cl["ss_n"]), (dsw, cl["sw_n"])):
        y = np.array([r["Fn_total_yade"] for r in rows])
        scale = np.array([max(abs(r["Fn_total_yade"]), abs(r["Fn_damp_model"]), r["Fn_elastic_model"]) for r in rows])
        errs.append(np.abs(fp - y) / scale)
    e_ss, e_sw = float(errs[0].max()), float(errs[1].max())
    ctx.add("1 forces", "damping: clamped normal force at approach/separation speeds +-0.01..5 m/s, sphere-sphere",
            e_ss, 1e-12, "same law (YADE betan = betas = sqrt(5/6)|beta|, clamp at 0); relative to the larger of the elastic "
            "and viscous parts; float64 rounding of ~30 operations on inputs exact to the last bit",
            len(dss))
    ctx.add("1 forces", "damping: clamped normal force, sphere-wall", e_sw, 2e-8,
            "YADE's hertzian wall radius 1e8 R makes its elastic part 5e-9 and its viscous part 2.5e-9 low "
            "(R* = R/(1 + 1e-8)); the rest is float64 rounding", len(dsw))
    at = dres["attractive"]
    e_att = 0.0
    for rows, fp in ((dss, at["ss_n"]), (dsw, at["sw_n"])):
        for r, f_n in zip(rows, fp, strict=True):
            scale = max(abs(r["Fn_damp_model"]), r["Fn_elastic_model"])
            bound = _tol64(r["delta_over_R"] * R, R)
            e_att = max(e_att, abs(f_n - r["Fn_total_model_attractive"]) / scale / bound)
    ctx.add("1 forces", "damping: attractive normal force = docs/model.md (no YADE equivalent)", e_att, 1.0,
            "pyclog's `attractive` variant against docs/model.md's formula as evaluated by the YADE script from the imposed "
            "overlap (pyclog takes it from the positions, so each point gets the float64 bound of its overlap, as the "
            "elastic check)", len(dss) + len(dsw), "scaled")
    # tangential viscous force: pyclog caps the total at mu Fn, YADE does not
    t_err, t_cap = {"ss": [], "sw": []}, {"ss": [], "sw": []}
    for g, rows, fp in (("ss", tss, cl["ss_t"]), ("sw", tsw, cl["sw_t"])):
        for r, f_t in zip(rows, fp, strict=True):
            visc = r["shearViscous_norm"]
            cap = r["mu_Fn"]
            if visc < cap:
                t_err[g].append(abs(f_t - visc) / visc)
            else:
                t_cap[g].append((abs(f_t - cap) / cap, visc / cap))
    ctx.add("1 forces", "tangential viscous force below the Coulomb limit (fresh contact, delta/R = 1e-3), sphere-sphere",
            max(t_err["ss"]), 1e-12, "same gamma_t; compared with YADE's shearViscous, the viscous part of its shear "
            "force (its elastic part is k_t v_t dt of the one imposed step)", len(t_err["ss"]))
    ctx.add("1 forces", "tangential viscous force below the Coulomb limit, sphere-wall",
            max(t_err["sw"]), 1e-8, "as above; YADE's 1e8 R wall radius makes its gamma_t 2.5e-9 low", len(t_err["sw"]))
    caps = t_cap["ss"] + t_cap["sw"]
    ctx.add("1 forces", "tangential viscous force above the Coulomb limit: pyclog = mu Fn_yade", max(c[0] for c in caps), 1e-8,
            "pyclog caps the total tangential force (spring + viscous) at mu |Fn| (docs/model.md); YADE does not cap the "
            f"viscous part (validation/README.md item 9): YADE's force is {min(c[1] for c in caps):.2f}-"
            f"{max(c[1] for c in caps):.2f} x mu Fn there. Tolerance: the 1e8 R wall's Fn is 5e-9 low", len(caps))
    out["damping"] = {"dss": dss, "dsw": dsw, "tss": tss, "tsw": tsw,
                      **{f"{k}_{m}": v.tolist() for m, d in dres.items() for k, v in d.items()}}

    # -- lever arms: torque / tangential force on a fresh contact ---------------------------------
    la = nf["lever_arm"]
    arms_py = {}
    pos, vel, rep = [], [], []
    drs = [r["delta_over_R"] for r in la["sphere_sphere"]]
    for k, d in enumerate(drs):
        pos += [[0, 0, ZPAIR], [2 * R - d * R, 0, ZPAIR]]
        vel += [[0, 0, -5e-4], [0, 0, 5e-4]]
        rep += [k, k]
    for k, d in enumerate(drs):
        pos.append([0, 0, R - d * R])
        vel.append([1e-3, 0, 0])
        rep.append(len(drs) + k)
    scene = Scene(positions=pos, radii=R, velocities=vel, materials=(glass(e, mu),), replica=rep,
                  walls=(Plane(),), gravity=(0, 0, 0), dt=1e-9, normal_force="clamped")
    sim = _simulation(scene, ctx)
    f, t = sim.forces(), sim.torques()
    n2 = 2 * len(drs)
    arms_py["sphere_sphere"] = [float(np.linalg.norm(t[2 * k + 1]) / np.linalg.norm(f[2 * k + 1, 1:]) / R) for k in range(len(drs))]
    arms_py["wall"] = [float(np.linalg.norm(t[n2 + k]) / np.linalg.norm(f[n2 + k, :2]) / R) for k in range(len(drs))]
    arm_expected = [1 - 0.5 * d for d in drs]
    e_arm = max(rel_err(arms_py["sphere_sphere"], [r["torque_arm_over_R"] for r in la["sphere_sphere"]]),
                rel_err(arms_py["wall"], [r["torque_arm_over_R"] for r in la["sphere_facet"]]))
    ctx.add("1 forces", "torque lever arm = R - delta/2: pyclog vs YADE sphere-sphere and hertzian facet", e_arm, 1e-9,
            "the same contact point; YADE's facet arm is measured through its contact point, 1e-9 of R from R - delta/2",
            2 * len(drs))
    e_wall_arm = rel_err(arms_py["wall"], [r["torque_arm_over_R"] for r in la["sphere_wall"]])
    ctx.add("1 forces", "torque lever arm, pyclog wall vs YADE utils.wall (R - delta)", e_wall_arm, None,
            "expected: YADE's Ig2_Wall_Sphere_ScGeom puts the contact point on the wall plane (arm R - delta), pyclog at "
            "R - delta/2 as for any contact (README item 8): difference delta/(2R)", 2 * len(drs))
    out["lever_arm"] = {"delta_over_R": drs, "pyclog": arms_py, "expected": arm_expected,
                        "yade": {g: [r["torque_arm_over_R"] for r in rows] for g, rows in la.items()}}

    # -- tangential force vs displacement past the Coulomb limit ---------------------------------
    tg = nf["tangential"]
    tres = _tangential_path(ctx, tg, R, mu, P["dt_one_step"], P["tang_steps_per_uc"])
    e_t = []
    for g in ("sphere_sphere", "sphere_wall"):
        rows = rows_of(tg[g]["rows"])
        y = np.array([r["Ft_yade"] for r in rows])
        e_t.append(np.abs(tres[g]["Ft"] - y).max() / tg[g]["mu_Fn_model"])
    ctx.add("1 forces", "tangential force vs displacement 0 -> 3u_c -> -3u_c -> 3u_c at delta/R = 1e-3, sphere-sphere",
            float(e_t[0]), 1e-9, "constant overlap: YADE's incremental spring equals the total spring; relative to mu Fn; "
            "1e-9 covers 1500 accumulated shear increments (YADE's are rotated each step by the spin, "
            "README item 7, a 1e-19 effect here)", len(tres["sphere_sphere"]["Ft"]))
    ctx.add("1 forces", "tangential force vs displacement, sphere-wall", float(e_t[1]), 2e-8,
            "as above; plus YADE's 1e8 R wall radius (k_t and F_n 5e-9 low)", len(tres["sphere_wall"]["Ft"]))
    out["tangential"] = {g: {"u_yade": [r["u_t_yade"] for r in rows_of(tg[g]["rows"])],
                             "Ft_yade": [r["Ft_yade"] for r in rows_of(tg[g]["rows"])],
                             "u_pyclog": tres[g]["u"].tolist(), "Ft_pyclog": tres[g]["Ft"].tolist(),
                             "u_c": tg[g]["u_c_model"], "mu_Fn": tg[g]["mu_Fn_model"]} for g in tg}

    # -- overlap change at fixed tangential displacement: total vs incremental spring ------------
    oc = nf["overlap_change"]
    ocr = _overlap_change(ctx, oc, R, mu, P["dt_one_step"])
    ctx.add("1 forces", "overlap change at fixed u_t: pyclog F_t = k_t(delta) u_t (docs/model.md total spring)",
            ocr["law_err"], 1e-12, "pyclog against docs/model.md at its own overlaps (float64)", 3)
    ctx.add("1 forces", "overlap change: pyclog vs YADE before the overlap changes", ocr["same_err"], 2e-8,
            "equal while the overlap has not changed; 1e8 R wall radius", 1)
    ctx.add("1 forces", "overlap change: pyclog vs YADE after the overlap changed", ocr["diff"], None,
            "expected: YADE's incremental spring keeps F_t when only the overlap changes, docs/model.md's total spring "
            "scales it with k_t ~ sqrt(delta) (README item 5); pyclog/YADE = "
            + ", ".join(f"{x:.4f}" for x in ocr["ratios"]), 2)
    out["overlap_change"] = ocr
    ctx.sections.append(("1. Contact forces", md))
    return out


def _tangential_path(ctx, tg, R, mu, dt, steps_per_uc):
    """Both geometries in one scene of HEAVY grains (no damping): sphere-sphere with grain 0 spinning
    (positions fixed), sphere-wall with the sphere sliding parallel to the wall; the legs of the YADE
    script, recorded every 10 steps."""
    g_ss, g_sw = tg["sphere_sphere"], tg["sphere_wall"]
    d_ss, d_sw = g_ss["delta_over_R"] * R, g_sw["delta_over_R"] * R
    pos = [[0, 0, ZPAIR], [2 * R - d_ss, 0, ZPAIR], [0, 0, R - d_sw]]
    scene = Scene(positions=pos, radii=R, masses=HEAVY, materials=(glass(1.0, mu),), replica=[0, 0, 1],
                  walls=(Plane(),), gravity=(0, 0, 0), dt=dt, normal_force="clamped", allow_large_dt=True)
    sim = _simulation(scene, ctx)
    arm = R - 0.5 * d_ss
    out = {"sphere_sphere": {"u": [], "Ft": []}, "sphere_wall": {"u": [], "Ft": []}}
    for sign, n_uc in [(+1, 3), (-1, 6), (+1, 6)]:
        v = np.zeros((3, 3))
        w = np.zeros((3, 3))
        w[0, 1] = sign * g_ss["v_t"] / arm
        v[2, 0] = sign * g_sw["v_t"]
        sim.set_velocities(v, w)
        for k in range(n_uc * steps_per_uc):
            sim.step(1)
            if k % 10 == 9:
                f = sim.forces()
                _cnt, _idx, shear = sim.neighbour_lists()
                u_ss = float(shear[1, 0, 2])  # grain 1's only neighbour is grain 0: u of 1 relative to 0
                u_sw = float(sim.wall_history()[2, 0, 0])
                out["sphere_sphere"]["u"].append(u_ss)
                out["sphere_sphere"]["Ft"].append(float(f[1, 2]))
                out["sphere_wall"]["u"].append(u_sw)
                out["sphere_wall"]["Ft"].append(float(f[2, 0]))
    return {g: {k: np.array(v) for k, v in d.items()} for g, d in out.items()}


def _overlap_change(ctx, oc, R, mu, dt, nsteps=200):
    rows = oc["rows"]
    d1, d2, d3 = oc["dr1"] * R, oc["dr2"] * R, oc["dr3"] * R
    u0 = oc["u0"]
    scene = Scene(positions=[[0, 0, R - d1]], radii=R, masses=HEAVY, materials=(glass(1.0, mu),),
                  walls=(Plane(),), gravity=(0, 0, 0), dt=dt, normal_force="clamped", allow_large_dt=True)
    sim = _simulation(scene, ctx)
    young, shear = mat.effective_young(glass(), glass()), mat.effective_shear(glass(), glass())
    rec = []

    def record():
        x = sim.positions()[0]
        f = sim.forces()[0]
        u = sim.wall_history()[0, 0, 0]
        delta = R - x[2]
        kt = 8 * shear * math.sqrt(R * delta)
        rec.append({"delta_over_R": delta / R, "Ft": float(f[0]), "Fn": float(f[2]), "u": float(u),
                    "Ft_model": -kt * float(u), "Ft_model_u0": -kt * u0})

    sim.set_velocities([[u0 / (nsteps * dt), 0, 0]], [[0, 0, 0]])
    sim.step(nsteps)
    sim.set_velocities([[0, 0, 0]])
    sim.step(1)
    record()
    for target in (d2, d3):
        cur = R - sim.positions()[0, 2]
        sim.set_velocities([[0, 0, -(target - cur) / (nsteps * dt)]])
        sim.step(nsteps)
        sim.set_velocities([[0, 0, 0]])
        sim.step(1)
        record()
    del young
    law_err = max(abs(r["Ft"] - r["Ft_model"]) / abs(r["Ft_model"]) for r in rec)
    same_err = abs(rec[0]["Ft"] - rows[0]["Ft_yade"]) / abs(rows[0]["Ft_yade"])
    ratios = [rec[k]["Ft"] / rows[k]["Ft_yade"] for k in (1, 2)]
    return {"pyclog": rec, "yade": rows, "law_err": law_err, "same_err": same_err, "ratios": ratios,
            "diff": max(abs(x - 1) for x in ratios)}
