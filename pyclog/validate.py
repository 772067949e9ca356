"""`pyclog validate`: pyclog against stored YADE 2023.02a references.

    python -m pyclog.validate [--quick] [--report DIR] [--regenerate] [--device N]

Runs pyclog's OpenCL engine (default device, float64; float32 where cheap) on the scenes of the
YADE reference files in data/yade/ and compares, check by check, each with a stated tolerance:

1. contact forces: normal force over four decades of overlap (sphere-sphere, sphere-wall), the
   damping force at imposed approach/separation speeds, the tangential force vs tangential
   displacement at fixed overlap past the Coulomb limit, the lever arms;
2. restitution: head-on sphere-sphere and sphere-wall impacts, e in {0.1, 0.3, 0.5, 0.8, 0.95},
   speeds {0.01, 0.1, 1, 5} m/s, at a fine step (t_H/200) and at the paper's 5e-7 s: measured e,
   contact duration, peak overlap; pyclog's "clamped" force (YADE's) first, then the paper's
   "attractive" one;
3. (full run only) the Chung & Ooi (2011) impact benchmarks: elastic normal impacts (analytic
   Hertz), normal wall impacts at several e, oblique wall impacts (YADE and analytic limits);
4. (full run only) avalanche-size histograms of a small flat hopper, both codes, 500 seeds each.

--quick runs checks 1 and 2 only. The report (report.md and PNG plots) goes to --report
(default ./pyclog-validation/, in the working folder; the clone's committed report is
validation/report/). The exit status is 1 when any check fails. validation/README.md lists every
difference between YADE's Hertz-Mindlin law and docs/model.md that the tolerances cite.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import materials as mat
from .datafiles import find
from .materials import Material
from .scene import Scene
from .walls import Plane

REPO = Path(__file__).resolve().parent.parent
DATA = find("data", "yade", "normal_force.json").parent  # shipped with pyclog (wheel or clone)
YADE_SCRIPTS = REPO / "validation" / "yade"  # in the clone only (--regenerate)
DEFAULT_REPORT = Path("pyclog-validation")  # in the working folder, never into the package
HOPPER_TOML = REPO / "validation" / "hopper_small.toml"
HOPPER_JSON = "hopper_small.json"
HOPPER_SEEDS = (1, 501)  # python range: seeds 1..500 (two YADE jobs of 250, ~1 h each on one core)
EPS64 = float(np.finfo(np.float64).eps)
EPS32 = float(np.finfo(np.float32).eps)
ZPAIR = 2e-3  # m: sphere-sphere pairs sit this high, clear of the plane at z = 0 (R = 0.5 mm)
HEAVY = 1e30  # kg: grains this heavy keep their imposed velocities (the overlap stays as imposed)
YADE_HERTZ_FAC = 1e8  # YADE's hertzian wall/facet is a sphere of radius 1e8 R (Ig2_Facet_Sphere_ScGeom.hpp)


# ---- checks -----------------------------------------------------------------------------------
@dataclass
class Check:
    """One comparison. tol None: informational (an expected, explained difference; never fails)."""

    group: str
    name: str
    value: float  # the measured discrepancy (max over the points of the check)
    tol: float | None
    why: str  # where the tolerance (or the expected difference) comes from
    points: int = 0
    unit: str = "rel"

    at_least: bool = False  # the check passes when value >= tol (p-values)

    @property
    def passed(self) -> bool:
        if self.tol is None:
            return True
        if not math.isfinite(self.value):
            return False
        return self.value >= self.tol if self.at_least else self.value <= self.tol

    @property
    def status(self) -> str:
        if self.tol is None:
            return "info"
        return "pass" if self.passed else "**FAIL**"


@dataclass
class Context:
    device: object = None
    quick: bool = False
    report: Path = DEFAULT_REPORT
    checks: list = field(default_factory=list)
    sections: list = field(default_factory=list)  # (title, markdown)
    timings: dict = field(default_factory=dict)
    float32: bool = True
    hopper_runs: dict = field(default_factory=dict)

    def add(self, *args, **kw) -> Check:
        c = Check(*args, **kw)
        c.value, c.points = float(c.value), int(c.points)
        c.tol = None if c.tol is None else float(c.tol)
        self.checks.append(c)
        return c


def load_json(name: str) -> dict:
    path = DATA / name
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: make it with `python -m pyclog.validate --regenerate` "
                                "(needs YADE 2023.02a on PATH) or restore it from git")
    return json.loads(path.read_text())


def rows_of(table: dict) -> list[dict]:
    return [dict(zip(table["columns"], r, strict=True)) for r in table["data"]]


def rel_err(a, b, floor=0.0):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.maximum(np.abs(b), floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(scale > 0, np.abs(a - b) / np.where(scale > 0, scale, 1.0), np.abs(a - b))
    return float(np.max(r)) if r.size else 0.0


def _simulation(scene, ctx, precision=None):
    from .engine import Simulation

    return Simulation(scene, device=ctx.device, precision=precision)


def glass(e=0.8, mu=0.2) -> Material:
    """The paper's material (docs/model.md Table 1), the one of data/yade/normal_force.json and restitution.json."""
    return Material("glass", density=2500.0, young=70e9, poisson=0.25, restitution=e, friction=mu)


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


# ---- impacts: many binary collisions as replicas of one scene ------------------------------------
@dataclass
class Impact:
    """A binary collision: "ss" two equal spheres approaching head-on at relative speed v_n (each at
    v_n/2), or "sw" one sphere hitting the plane z = 0 with normal speed v_n and tangential speed v_t.
    The initial surface gap is (2 + phase) v_n dt, as in validation/yade/restitution.py."""

    geom: str
    grain: Material
    radius: float
    v_n: float
    wall: Material | None = None
    v_t: float = 0.0
    phase: float = 0.5
    tag: dict = field(default_factory=dict)

    def effective(self):
        """(Y*, R*, m*) of the contact (a wall: infinite radius and mass)."""
        m = self.grain.density * 4 / 3 * math.pi * self.radius**3
        if self.geom == "ss":
            return mat.effective_young(self.grain, self.grain), 0.5 * self.radius, 0.5 * m
        return mat.effective_young(self.grain, self.wall), self.radius, m

    def hertz(self):
        """elastic Hertz duration, peak overlap and peak force of the head-on impact at v_n."""
        y, r, m = self.effective()
        t = mat.hertz_contact_duration(y, r, m, self.v_n)
        d = mat.hertz_peak_overlap(y, r, m, self.v_n)
        return t, d, 4 / 3 * y * math.sqrt(r) * d**1.5


def run_impacts(ctx, impacts, dt, normal_force, damping_map, precision=None, max_factor=50, record=False,
                sliding="elastic_cap"):
    """Integrate every impact with pyclog (one replica each) until all have separated; returns one dict
    per impact with e_measured (ratio of free-flight normal relative velocities), contact_steps (steps
    whose force evaluation saw overlap > 0), force_steps (normal force > 0), duration_free_flight
    (t_out - t_in of the free flights), peak_overlap, peak_force (sampled), and for "sw" the
    tangential velocity and spin after the impact.

    An impact the engine refuses (an InstabilityError, e.g. its check that gamma_n dt / m* stays below 1)
    is taken out and the others are run again; its dict then holds "refused" (the engine's reason) and
    NaN measurements."""
    from .errors import InstabilityError

    todo = list(range(len(impacts)))
    refused = {}
    while True:
        try:
            res = _run_impacts_once(ctx, [impacts[k] for k in todo], dt, normal_force, damping_map, precision,
                                    max_factor, record, sliding)
            break
        except InstabilityError as exc:
            bad = {int(r) for r in exc.replica} if getattr(exc, "replica", None) else set()
            if not bad:
                raise
            for b in bad:
                refused[todo[b]] = exc.reason
            todo = [k for i, k in enumerate(todo) if i not in bad]
            if not todo:
                res = []
                break
    out = [None] * len(impacts)
    for k, r in zip(todo, res, strict=True):
        out[k] = r
    for k, reason in refused.items():
        t_h, d_h, f_h = impacts[k].hertz()
        out[k] = {"e_measured": float("nan"), "ended": False, "contact_steps": 0, "force_steps": 0,
                  "duration_free_flight": float("nan"), "peak_overlap": float("nan"), "peak_force": float("nan"),
                  "hertz_duration": t_h, "hertz_peak_overlap": d_h, "hertz_peak_force": f_h, "dt": dt,
                  "refused": reason, **impacts[k].tag}
    return out


def _run_impacts_once(ctx, impacts, dt, normal_force, damping_map, precision, max_factor, record, sliding="elastic_cap"):
    from .errors import InstabilityError
    mats = []
    for im in impacts:
        for m in (im.grain, im.wall):
            if m is not None and m not in mats:
                mats.append(m)
    wall_mats = []
    for im in impacts:
        if im.geom == "sw" and im.wall not in wall_mats:
            wall_mats.append(im.wall)
    walls = [Plane(name=f"plane{k}", material=mats.index(m), enabled=False) for k, m in enumerate(wall_mats)]
    if not walls:  # keep one (switched-off) plane so that every impact scene builds the same program
        walls = [Plane(enabled=False)]
    pos, vel, rad, midx, rep, first = [], [], [], [], [], []
    for k, im in enumerate(impacts):
        g0 = (2.0 + im.phase) * im.v_n * dt
        R = im.radius
        first.append(len(pos))
        if im.geom == "ss":
            pos += [[0.0, 0.0, 0.0], [2 * R + g0, 0.0, 0.0]]
            vel += [[0.5 * im.v_n, 0.0, 0.0], [-0.5 * im.v_n, 0.0, 0.0]]
            rad += [R, R]
            midx += [mats.index(im.grain)] * 2
            rep += [k, k]
        else:
            pos.append([0.0, 0.0, R + g0])
            vel.append([im.v_t, 0.0, -im.v_n])
            rad.append(R)
            midx.append(mats.index(im.grain))
            rep.append(k)
    scene = Scene(positions=pos, radii=rad, velocities=vel, materials=tuple(mats), material=midx, replica=rep,
                  walls=tuple(walls), gravity=(0, 0, 0), dt=dt, precision=precision, normal_force=normal_force,
                  damping_map=damping_map, sliding=sliding, n_replicas=len(impacts), max_speed=1e3)
    sim = _simulation(scene, ctx, precision)
    for k, m in enumerate(wall_mats):
        sim.set_wall(k, True, replicas=[i for i, im in enumerate(impacts) if im.geom == "sw" and im.wall == m])
    n = len(impacts)
    started = np.zeros(n, bool)
    ended = np.zeros(n, bool)
    contact_steps = np.zeros(n, int)
    force_steps = np.zeros(n, int)
    peak = np.zeros(n)
    fmax = np.zeros(n)
    is_ss = np.array([im.geom == "ss" for im in impacts])
    i0 = np.array(first)
    i1 = np.where(is_ss, i0 + 1, i0)
    R = np.array([im.radius for im in impacts])
    nmax = int(max(max_factor * im.hertz()[0] / dt for im in impacts)) + 20
    traces = [[] for _ in impacts] if record else None
    for _ in range(nmax):
        try:
            sim.step(1)
        except InstabilityError as exc:  # name the replicas of the grains it names
            exc.replica = sorted({int(scene.replica[g]) for g in exc.grains})
            raise
        x, f = sim.positions(), sim.forces()
        d_ss = 2 * R - np.linalg.norm(x[i1] - x[i0], axis=1)
        d_sw = R - x[i0, 2]
        delta = np.where(is_ss, d_ss, d_sw)
        fn = np.where(is_ss, f[i1, 0], f[i0, 2])
        touching = delta > 0
        active = touching & ~ended
        new_end = started & ~touching & ~ended
        ended |= new_end
        started |= active
        contact_steps += active
        force_steps += active & (fn > 0)
        peak = np.where(active, np.maximum(peak, delta), peak)
        fmax = np.where(active, np.maximum(fmax, fn), fmax)
        if record:
            for k in np.flatnonzero(active):
                traces[k].append((sim.step_count, float(delta[k]), float(fn[k]), float(f[i0[k], 0])))
        if ended.all():
            break
    try:
        sim.step(2)
    except InstabilityError as exc:
        exc.replica = sorted({int(scene.replica[g]) for g in exc.grains})
        raise
    K = sim.step_count
    x, v, w = sim.positions(), sim.velocities(), sim.angular_velocities()
    out = []
    for k, im in enumerate(impacts):
        if im.geom == "ss":
            vsep = float(v[i1[k], 0] - v[i0[k], 0])
            gap = float(np.linalg.norm(x[i1[k]] - x[i0[k]]) - 2 * im.radius)
        else:
            vsep = float(v[i0[k], 2])
            gap = float(x[i0[k], 2] - im.radius)
        g0 = (2.0 + im.phase) * im.v_n * dt
        t_out = K * dt - gap / vsep if vsep > 0 else float("nan")
        t_h, d_h, f_h = im.hertz()
        r = {"e_measured": vsep / im.v_n if ended[k] else float("nan"), "ended": bool(ended[k]),
             "contact_steps": int(contact_steps[k]), "force_steps": int(force_steps[k]),
             "duration_free_flight": t_out - g0 / im.v_n, "peak_overlap": float(peak[k]), "peak_force": float(fmax[k]),
             "hertz_duration": t_h, "hertz_peak_overlap": d_h, "hertz_peak_force": f_h, "dt": dt, **im.tag}
        if im.geom == "sw":
            r.update(v_t_after=float(v[i0[k], 0]), v_n_after=vsep, omega_after=float(w[i0[k], 1]))
        if record:
            r["trace"] = traces[k]
        out.append(r)
    return out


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
    cal_err, unsupported = [], []
    for c in calib:
        try:
            b_py = -mat.beta_calibrated(c["e"], True) * math.sqrt(5 / 6)
        except ValueError as exc:  # pyclog's root bracket stops at beta = -1 (e = 0.135 when clamped)
            unsupported.append((c["e"], str(exc)))
            c["betan_pyclog"] = None
            continue
        cal_err.append(abs(b_py - c["betan"]) / c["betan"])
        c["betan_pyclog"] = b_py
    ctx.add("2 restitution", "pyclog clamped+calibrated can represent every e of the reference (0.1 ... 0.95)",
            float(len(unsupported)), 0.0,
            "count of e values for which pyclog.materials.beta_calibrated(e, clamped=True) raises: "
            + ("; ".join(f"e = {e}: {m}" for e, m in unsupported) if unsupported else "none")
            + ". Its brentq bracket [-0.999999, -1e-9] stops at beta = -1, where the clamped law gives e = 0.1353; "
            "YADE's calibration needs beta = -1.243 (betan 1.135) for e = 0.1. Those e are left out of the "
            "clamped+calibrated checks below", len(calib), "count")
    bad_e = {e for e, _ in unsupported}
    ctx.add("2 restitution", "clamped calibration: pyclog beta_calibrated(e) vs YADE's bisected betan", max(cal_err), 5e-4,
            "YADE's betan is bisected to |e - e_target| < 1e-7 with leapfrog at t_H/10000 (first-order step error "
            "~1e-5 in e, README item 10); pyclog solves the continuous ODE (DOP853, rtol 1e-11): the two agree "
            "to the YADE step error, 1.5e-4 at e = 0.1 (where de/dbeta is smallest) and 1e-5 at e = 0.8", len(calib))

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
            out += list(zip(group, run_impacts(ctx, impacts_for(group), dt, nforce, dmap, precision=precision), strict=True))
        return out

    py = {}  # (pyclog variant, dt_kind) -> list of results, aligned with the YADE rows of that mode
    for variant, nforce, dmap, ymode in (("clamped+paper", "clamped", "paper", "paper"),
                                         ("clamped+calibrated", "clamped", "calibrated", "calibrated"),
                                         ("attractive+paper", "attractive", "paper", "paper")):
        skip = bad_e if dmap == "calibrated" and nforce == "clamped" else set()
        fine = [r for r in rows if r["mode"] == ymode and r["dt_kind"] == "fine" and r["e_target"] not in skip]
        py[(variant, "fine")] = run_by_step(fine, nforce, dmap)
        coarse = [r for r in rows if r["mode"] == ymode and r["dt_kind"] == "coarse" and r["e_target"] not in skip]
        py[(variant, "coarse")] = list(zip(coarse, run_impacts(ctx, impacts_for(coarse), P["coarse_dt"], nforce, dmap),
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
        npts = len(py[(variant, "fine")])
        ctx.add("2 restitution", f"{variant}: pyclog at t_H/200 vs the continuous law (e, duration, peak overlap)",
                max(worst.values()), 2e-3,
                "the continuous solution of the same law (scaled ODE, DOP853, rtol 1e-11); e equals the target for "
                "clamped+calibrated and attractive+paper. What remains is pyclog's step error at t_H/200: "
                f"e {worst['e']:.1e}, duration {worst['duration']:.1e}, peak {worst['peak']:.1e} (tolerance 2e-3 "
                "relative; the largest errors are at e = 0.1)", npts)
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
                f"predicted velocity). YADE's own error against the continuous law here is up to {yerr:.1e} relative "
                "(1.1% at e = 0.1 with its en map); tolerance 1.5% relative; "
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
                f"(1.8% at betan 1.13, 0.12% at 0.015); largest relative difference {pk.max():.1e}", len(pairs), "scaled")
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
        ctx.add("2 restitution", "float32 vs float64 e at t_H/200, clamped+calibrated, v >= 0.1 m/s",
                float(max(d32)), 10.0, "|e32 - e64| in units of eps32 x 2R / peak overlap (the float32 resolution of the "
                "overlap at its peak, 7e-4 at 0.1 m/s); pass below 10 units. v = 0.01 m/s is left out: its peak overlap is "
                "2.5e-5 R, barely 20 float32 ulps of the centre distance", len(d32), "scaled")
    # coarse step (the paper's 5e-7 s): like with like, wider
    refused = [(v, y, p) for v in ("clamped+paper", "clamped+calibrated", "attractive+paper")
               for y, p in py[(v, "coarse")] if p.get("refused")]
    ctx.add("2 restitution", "impacts at dt = 5e-7 s that pyclog refuses (InstabilityError), of the YADE reference's",
            float(len(refused)), None,
            "expected: pyclog stops a run when gamma_n dt / m* > 1 (its explicit damping would turn unstable) or when "
            "a contact's omega dt > max_omega_dt = 1.25 (the step cannot follow the Hertz oscillation: fewer than ~3 "
            "steps per contact); YADE runs them and returns e up to 1.27 (energy gain). Refused: " + (", ".join(sorted(
                {f"{v} e = {y['e_target']} at {y['v']} m/s ({y['geom'].replace('sphere_', 's-')})" for v, y, _ in refused}))
                or "none"), sum(len(py[(v, "coarse")]) for v in ("clamped+paper", "clamped+calibrated", "attractive+paper")),
            "count")
    for variant in ("clamped+paper", "clamped+calibrated"):
        pairs = [(y, p) for y, p in py[(variant, "coarse")] if not p.get("refused")]
        big = [(y, p) for y, p in pairs if y["contact_steps"] >= 10]
        de = max(abs(p["e_measured"] - y["e_measured"]) for y, p in big)
        ctx.add("2 restitution", f"e at dt = 5e-7 s, {variant} vs YADE, contacts of >= 10 steps", de, 5e-2,
                "at 10-31 steps per contact both schemes carry their first-order error (YADE alone spans 0.80-0.81 "
                "over the contact phase at 0.01 m/s); 0.05 absolute", len(big), "abs")
        short = [(y, p) for y, p in pairs if y["contact_steps"] < 10]
        if not short:
            continue  # every contact of fewer than 10 steps was refused (see the count above)
        de_s = max(abs(p["e_measured"] - y["e_measured"]) for y, p in short)
        ctx.add("2 restitution", f"e at dt = 5e-7 s, {variant} vs YADE, contacts of < 10 steps", de_s, None,
                "expected: with 1-9 steps per contact e is set by where the contact starts on the step grid and by each "
                "integrator's treatment of the damping (YADE alone: 0.22-1.27 at e = 0.1 and 5 m/s); shown, not compared",
                len(short), "abs")
    out["py"] = {f"{k[0]}|{k[1]}": v for k, v in py.items()}
    out["yade_rows"] = rows
    out["step_convergence"] = conv
    return out


def continuous_impact(beta: float, clamped: bool):
    """The head-on impact of docs/model.md's law in the continuous limit, scaled by delta_0 = (m* v0^2/K)^(2/5)
    and t_0 = delta_0/v0 (K = 4/3 Y* sqrt(R*)): x'' = -(x^(3/2) + sqrt(5)|beta| x^(1/4) x'), as in
    pyclog.materials.restitution_of_beta. Returns (e, duration, peak overlap), the duration measured as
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


def oblique_reference(grain: Material, wall: Material, R, v_n, v_t, dt, law="total", arm="mid"):
    """A sphere hitting a plane obliquely under the continuous contact law, integrated in float64 NumPy
    at a step dt far below the contact time (vectorised over the impacts). law: "total" (docs/model.md,
    pyclog: the contact slides when the spring -k_t u_t alone exceeds mu F_n, and then F_t is that spring
    capped at mu F_n, u_t = -F_t / k_t; a sticking contact's -k_t u_t - gamma_t v_t is kept within mu F_n)
    or "incremental"
    (YADE: dF_el = -k_t v_t dt, F_el capped at mu F_n with no viscous part while sliding, else
    F_el - gamma_t v_t). arm: "mid" (R - delta/2 for the spin and the torque: pyclog, YADE facets) or
    "wall" (spin arm R, torque arm R - delta: YADE's utils.wall). Returns (e_n, e_t, omega, v_cp)."""
    v_n, v_t = np.asarray(v_n, float), np.asarray(v_t, float)
    y, g = mat.effective_young(grain, wall), mat.effective_shear(grain, wall)
    e_pair, mu = mat.pair_restitution(grain, wall), mat.pair_friction(grain, wall)
    beta = mat.beta_calibrated(e_pair, True)
    m = grain.density * 4 / 3 * math.pi * R**3
    inertia = 0.4 * m * R**2
    z = np.full(v_n.shape, R + 0.5 * v_n.max() * dt)
    vz, vx, w = -v_n.copy(), v_t.copy(), np.zeros_like(v_n)
    u = np.zeros_like(v_n)
    fz, fx, tq = np.zeros_like(v_n), np.zeros_like(v_n), np.zeros_like(v_n)
    started = np.zeros(v_n.shape, bool)
    done = np.zeros(v_n.shape, bool)
    s56 = math.sqrt(5 / 6)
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
        spin_arm = R - 0.5 * dl if arm == "mid" else np.full_like(dl, R)
        torque_arm = R - 0.5 * dl if arm == "mid" else R - dl
        vcp = vxp - spin_arm * wp
        if law == "total":
            u = u + dt * vcp
            fe = -k_t * u
            lim = mu * fn
            slides = np.abs(fe) > lim
            ft = np.where(slides, np.sign(fe) * lim, np.clip(fe - g_t * vcp, -lim, lim))
            u = np.where(slides, np.where(k_t > 0, -ft / np.where(k_t > 0, k_t, 1.0), 0.0), u)
        else:
            u = u - k_t * vcp * dt  # u holds the elastic shear force here
            lim = mu * fn
            over = np.abs(u) > lim
            u = np.where(over, np.sign(u) * lim, u)
            ft = np.where(over, u, u - g_t * vcp)
        u = np.where(on, u, 0.0)
        fz = np.where(on, fn, 0.0)
        fx = np.where(on, ft, 0.0)
        tq = np.where(on, -torque_arm * ft, 0.0)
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
        r = run_impacts(ctx, [im], t_c / 1000, "clamped", "calibrated")[0]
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
            t3 += run_impacts(ctx, ims, ims[0].hertz()[0] / 200, nforce, dmap)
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
        py_ = run_impacts(ctx, ims, mp["dt"], "clamped", "calibrated")
        vn = np.array([r["v_n0"] for r in yf])
        vt = np.array([r["v_t0"] for r in yf])
        dt_ref = mp["hertz_duration_full_speed"] / 10000
        refs = {law: oblique_reference(g, w, R, vn, vt, dt_ref, law=law) for law in ("total", "incremental")}
        same_dt = oblique_reference(g, w, R, vn, vt, mp["dt"], law="total")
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
            worst["pyclog_vs_total"], 2e-2, "the step error at t_H/500, first order in dt: the spin after a 1 deg impact "
            "(omega R/v_t0 = 0.04, the smallest) goes 0.0483, 0.0397, 0.0375 at t_H/500, /2000, /8000; the reference's "
            "own step error is below 3e-4 (t_H/5000 vs t_H/20000); absolute", 2 * 20, "abs")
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
            "measured e_n; pyclog's lever arm R - delta/2 (delta/R up to 3e-3) lowers the spin by up to 1.5e-3", 2 * 2 * 10,
            "abs")
    ctx.add("3 Chung & Ooi", "test 4 oblique, incidence below the sliding limit: pyclog vs YADE e_t", worst["stick_py_vs_yade"], None,
            "expected: docs/model.md's total spring (pyclog) and YADE's incremental spring differ while the contact sticks and "
            "the overlap changes (README item 5); each code matches its own law (the two checks above)", 2 * 10, "abs")
    out["test4"] = t4
    out["test4_critical_angle"] = crit
    return out


# ---- 4. avalanche histograms of the small hopper --------------------------------------------------------
def run_pyclog_hopper(ctx, seeds, batch=50, progress=None):
    """pyclog's runs of validation/hopper_small.toml, one per seed, by run_batch in batches of replicas."""
    from . import config
    from .protocol import run_batch

    cfg = config.load(HOPPER_TOML)
    runs = []
    t0 = time.perf_counter()
    for k in range(0, len(seeds), batch):
        chunk = seeds[k : k + batch]
        for r in run_batch(cfg, chunk, device=ctx.device):
            d = r.as_dict()
            runs.append({key: d[key] for key in ("seed", "avalanche_size", "clogged", "censored", "end_reason", "clog_time_s",
                                                 "open_time_s", "settled", "end_time_s", "exit_times_s", "steps",
                                                 "remaining", "precision", "device", "git_commit")})
        if progress:
            progress(f"pyclog hopper: {len(runs)}/{len(seeds)} runs, {time.perf_counter() - t0:.0f} s")
    return {"scene_file": str(HOPPER_TOML.relative_to(REPO)), "scene_toml": cfg.to_toml(), "runs": runs,
            "wall_s": time.perf_counter() - t0, "batch": batch}


def scene_key(toml_text: str) -> str:
    """What makes two validated scenes (HopperConfig.to_toml) the same experiment: every section but
    [output] (file names, pictures), compared as data, so comments and new output keys do not count."""
    import tomllib

    raw = tomllib.loads(toml_text)
    raw.pop("output", None)
    return json.dumps(raw, sort_keys=True)


def _bins_for(a, b, min_expected=5):
    """Bin edges over s (integers) such that every bin holds >= min_expected runs of the pooled sample."""
    pooled = np.sort(np.concatenate([a, b]))
    edges = [0]
    count = 0
    for v in range(int(pooled.max()) + 1):
        count += int(np.sum(pooled == v))
        if count >= 2 * min_expected:
            edges.append(v + 1)
            count = 0
    if count and len(edges) > 1:
        edges[-1] = int(pooled.max()) + 1
    elif count:
        edges.append(int(pooled.max()) + 1)
    return edges


def _mean_ci(x, rng, n_boot=10000):
    x = np.asarray(x, float)
    m = float(x.mean())
    se = float(x.std(ddof=1) / math.sqrt(len(x)))
    boot = rng.choice(x, size=(n_boot, len(x)), replace=True).mean(axis=1)
    return {"n": len(x), "mean": m, "t95": [m - 1.96 * se, m + 1.96 * se],
            "boot95": [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))], "median": float(np.median(x)),
            "std": float(x.std(ddof=1))}


TAIL_THRESHOLD = 40  # grains: "s > 40 is very rare" in the paper's D = 3 d hopper (its Fig. 2)


def hopper_statistics(yade_runs, py_runs, poll_interval=None, n_grains=None, tail_threshold=TAIL_THRESHOLD):
    """YADE against pyclog: the body (KS, Anderson-Darling, chi-square, Mann-Whitney, Welch) and the tail
    (fractions of runs with s >= N/3 and s >= tail_threshold, exact intervals, Fisher's exact test)."""
    from scipy import stats

    from .analysis.tails import compare_samples, default_thresholds

    def split(runs):
        s = np.array([r["avalanche_size"] for r in runs])
        clog = np.array([r["clogged"] for r in runs])
        return s, clog

    ys, yc_ = split(yade_runs)
    ps, pc = split(py_runs)
    a, b = ys[yc_], ps[pc]
    rng = np.random.default_rng(12345)
    seeds = [r["seed"] for r in yade_runs if "seed" in r]
    out = {"n_runs": {"yade": len(ys), "pyclog": len(ps)}, "seeds": [min(seeds), max(seeds)] if seeds else None,
           "end_reasons": {"yade": _count([r["end_reason"] for r in yade_runs]), "pyclog": _count([r["end_reason"] for r in py_runs])},
           "clogged_mean": {"yade": _mean_ci(a, rng), "pyclog": _mean_ci(b, rng)},
           "all_mean_lower_bound": {"yade": _mean_ci(ys, rng), "pyclog": _mean_ci(ps, rng)}}
    ks = stats.ks_2samp(a, b)
    out["ks"] = {"statistic": float(ks.statistic), "p": float(ks.pvalue)}
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # anderson_ksamp warns when it caps the p-value at 0.001 or 0.25
        ad = stats.anderson_ksamp([a, b])
    out["anderson_darling"] = {"statistic": float(ad.statistic), "p": float(ad.pvalue),
                               "note": "scipy caps this p-value to [0.001, 0.25]"}
    edges = _bins_for(a, b)
    ha = np.histogram(a, bins=edges)[0]
    hb = np.histogram(b, bins=edges)[0]
    chi = stats.chi2_contingency(np.array([ha, hb]))
    out["chi2"] = {"edges": edges, "yade": ha.tolist(), "pyclog": hb.tolist(), "statistic": float(chi.statistic),
                   "dof": int(chi.dof), "p": float(chi.pvalue)}
    mw = stats.mannwhitneyu(a, b, alternative="two-sided")
    out["mann_whitney"] = {"statistic": float(mw.statistic), "p": float(mw.pvalue)}
    wt = stats.ttest_ind(a, b, equal_var=False)
    out["welch_t"] = {"statistic": float(wt.statistic), "p": float(wt.pvalue)}
    cens = np.array([[int(yc_.sum()), int((~yc_).sum())], [int(pc.sum()), int((~pc).sum())]])
    fe = stats.fisher_exact(cens)
    out["censored_fisher"] = {"table": cens.tolist(), "p": float(fe.pvalue)}
    ot_y = np.array([r["open_time_s"] for r in yade_runs])
    ot_p = np.array([r["open_time_s"] for r in py_runs])
    # opening times are multiples of the poll interval; YADE's are stored to 10 digits, so compare poll indices
    if poll_interval:
        poll = float(poll_interval)
    elif len(set(ot_p)) > 1:
        poll = float(np.min(np.diff(np.unique(np.round(ot_p, 9)))))
    else:
        poll = 1.0
    iy, ip = np.round(ot_y / poll).astype(int), np.round(ot_p / poll).astype(int)
    out["open_time"] = {"yade": _mean_ci(ot_y, rng), "pyclog": _mean_ci(ot_p, rng), "poll_s": poll,
                        "mann_whitney_p": float(stats.mannwhitneyu(iy, ip, alternative="two-sided").pvalue)}

    def rate(runs):
        return np.array([r["avalanche_size"] / r["clog_time_s"] for r in runs if r["clogged"] and r["avalanche_size"] >= 5
                         and r["clog_time_s"]])

    ry, rp = rate(yade_runs), rate(py_runs)
    big = 40
    out["tail"] = {"s": big, "yade": int(np.sum(a >= big)), "pyclog": int(np.sum(b >= big))}
    # the tail over all runs (censored runs with s >= T are in it; see pyclog.analysis.tails)
    thresholds = default_thresholds(n_grains, tail_threshold)
    out["tail_fractions"] = compare_samples(ys, yc_, ps, pc, thresholds)["tails"]
    out["flow_rate"] = {"yade": _mean_ci(ry, rng), "pyclog": _mean_ci(rp, rng), "ks_p": float(stats.ks_2samp(ry, rp).pvalue),
                        "what": "s / (time of the last exit), clogged runs with s >= 5, grains/s"}
    return out


def _count(items):
    c = {}
    for i in items:
        c[i] = c.get(i, 0) + 1
    return c


def check_hopper(ctx: Context, hopper_from=None, batch=50, progress=None, tail_threshold=TAIL_THRESHOLD):
    yd = load_json(HOPPER_JSON)
    from . import config

    cfg = config.load(HOPPER_TOML)
    if scene_key(yd["scene_toml"]) != scene_key(cfg.to_toml()):
        raise RuntimeError(f"data/yade/{HOPPER_JSON} was made from another scene than {HOPPER_TOML}: regenerate it")
    yruns = yd["runs"]
    seeds = [r["seed"] for r in yruns]
    # the fills are the same in both codes (pyclog.hopper.random_fill): check the stored checksums
    from .hopper import random_fill

    bad = 0
    for r in yruns[:: max(1, len(yruns) // 10)]:
        pos, diam, vel = random_fill(cfg, r["seed"])
        bad += int(rel_err([pos.sum(), vel.sum(), diam.sum()], r["fill_checksum"], 1e-300) > 1e-9)
    if hopper_from:
        py = json.loads(Path(hopper_from).read_text())
        if scene_key(py["scene_toml"]) != scene_key(cfg.to_toml()):
            raise RuntimeError(f"{hopper_from} was made from another scene than {HOPPER_TOML}")
    else:
        py = run_pyclog_hopper(ctx, seeds, batch, progress)
    ctx.hopper_runs = py
    n_grains = cfg["grains"]["count"]
    st = hopper_statistics(yruns, py["runs"], yd["parameters"]["exit_time_resolution_s"], n_grains, tail_threshold)
    # other pyclog samples of the same scene kept in the report folder (e.g. from an earlier engine build):
    # compared with YADE and with this run's sample, for information
    st["other_samples"] = []
    for extra in sorted(ctx.report.glob("hopper_pyclog_*.json")):
        other = json.loads(extra.read_text())
        if scene_key(other["scene_toml"]) != scene_key(cfg.to_toml()):
            continue
        vs_y = hopper_statistics(yruns, other["runs"], yd["parameters"]["exit_time_resolution_s"])
        vs_p = hopper_statistics(other["runs"], py["runs"], yd["parameters"]["exit_time_resolution_s"])
        st["other_samples"].append({
            "file": extra.name, "commit": other["runs"][0].get("git_commit", "?"), "n": len(other["runs"]),
            "seeds": [min(r["seed"] for r in other["runs"]), max(r["seed"] for r in other["runs"])],
            "tail": int(sum(1 for r in other["runs"] if r["clogged"] and r["avalanche_size"] >= 40)),
            "clogged": int(sum(1 for r in other["runs"] if r["clogged"])),
            "clogged_mean": vs_y["clogged_mean"]["pyclog"], "vs_yade": {k: vs_y[k]["p"] for k in ("ks", "chi2", "welch_t")},
            "vs_this_run": {k: vs_p[k]["p"] for k in ("ks", "chi2", "welch_t")},
            "identical_runs": sum(1 for a, b in zip(other["runs"], py["runs"], strict=False)
                                  if a["seed"] == b["seed"] and a["avalanche_size"] == b["avalanche_size"]
                                  and a["steps"] == b["steps"])})
        st.setdefault("_pool", list(py["runs"])).extend(other["runs"])
    if "_pool" in st:
        pool = st.pop("_pool")
        ps = hopper_statistics(yruns, pool, yd["parameters"]["exit_time_resolution_s"])
        st["pooled"] = {"n": len(pool), "clogged_mean": ps["clogged_mean"]["pyclog"], "tail": ps["tail"]["pyclog"],
                        "clogged": ps["clogged_mean"]["pyclog"]["n"],
                        "vs_yade": {k: ps[k]["p"] for k in ("ks", "anderson_darling", "chi2", "mann_whitney", "welch_t",
                                                            "censored_fisher")}}
    st["fill_checksum_mismatches"] = bad
    st["yade_parameters"] = yd["parameters"]
    st["yade_runtime_s"] = sum(r["wall_s"] for r in yruns)
    ctx.add("4 hopper", "same initial fills in both codes (stored YADE checksums vs pyclog.hopper.random_fill)", float(bad), 0.0,
            "every run starts from pyclog's fill for its seed; checked on every tenth seed", len(yruns[:: max(1, len(yruns) // 10)]),
            "count")
    alpha = 0.01
    for key, label in (("ks", "Kolmogorov-Smirnov"), ("anderson_darling", "Anderson-Darling (k-sample)"),
                       ("chi2", "chi-square on binned P(s)")):
        ctx.add("4 hopper", f"avalanche sizes of clogged runs, YADE vs pyclog: {label} p-value", st[key]["p"], alpha,
                f"same distribution at the 1% level (each test alone; {len(yruns)} YADE and {len(py['runs'])} pyclog runs)", 1,
                "p", at_least=True)
    ctx.add("4 hopper", "fraction of censored runs (drained / not clogged), Fisher exact p-value", st["censored_fisher"]["p"], alpha,
            "same censoring probability at the 1% level", 1, "p", at_least=True)
    for tf in st["tail_fractions"]:
        ctx.add("4 hopper", f"fraction of runs with s >= {tf['threshold']} (the tail), Fisher exact p-value",
                tf["fisher_p"], alpha, f"same tail fraction at the 1% level (YADE {tf['a']['k']}/{tf['a']['n']}, "
                f"pyclog {tf['b']['k']}/{tf['b']['n']}; censored runs with s >= {tf['threshold']} count as in it)", 1, "p",
                at_least=True)
    return st


# ---- plots ------------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3, "legend.fontsize": 7.5})
    return plt


def _floor(x, f=1e-17):
    return np.maximum(np.abs(np.asarray(x, float)), f)


def _save(plt, fig, d: Path, name: str, rect=None) -> str:
    """Lay out, write d/name (110 dpi) and close the figure; returns the file name."""
    fig.tight_layout(rect=rect or (0, 0, 1, 1))
    fig.savefig(d / name, dpi=110)
    plt.close(fig)
    return name


def plot_forces(res, d: Path):
    plt = _plt()
    files = []
    el = res["elastic"]
    dr = np.array(el["delta_over_R"])
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    ax[0].loglog(dr, el["ss_pyclog"], "-", color="C0", label="pyclog sphere-sphere")
    ax[0].loglog(dr, el["ss_yade"], "o", mfc="none", color="C0", label="YADE sphere-sphere")
    ax[0].loglog(dr, el["sw_pyclog"], "-", color="C1", label="pyclog sphere-wall")
    ax[0].loglog(dr, el["sw_yade"], "s", mfc="none", color="C1", label="YADE wall, hertzian=True")
    ax[0].loglog(dr, el["sw_yade_default"], "x", color="C2", label="YADE utils.wall default (R* = R/2)")
    ax[0].loglog(dr, el["facet_yade_default"], "+", color="C3", label="YADE facet default (R* = 2R/3)")
    ax[0].set_xlabel("overlap delta / R")
    ax[0].set_ylabel("normal force (N)")
    ax[0].set_title("Hertz normal force, E = 70 GPa, d = 1 mm")
    ax[0].legend()
    ys, yw = np.array(el["ss_yade"]), np.array(el["sw_yade"])
    hz = math.sqrt(YADE_HERTZ_FAC / (1 + YADE_HERTZ_FAC))
    ax[1].loglog(dr, _floor(np.array(el["ss_pyclog"]) / ys - 1), "o-", label="sphere-sphere, float64")
    ax[1].loglog(dr, _floor(np.array(el["sw_pyclog"]) / yw - 1), "s-", label="sphere-wall, float64 (raw)")
    ax[1].loglog(dr, _floor(np.array(el["sw_pyclog"]) * hz / yw - 1), "s--", label="sphere-wall, x (1+1e-8)^-1/2")
    if "ss_pyclog_mixed" in el:
        ax[1].loglog(dr, _floor(np.array(el["ss_pyclog_mixed"]) / ys - 1), "v-", label="sphere-sphere, mixed")
    if "ss_pyclog32" in el:
        ax[1].loglog(dr, _floor(np.array(el["ss_pyclog32"]) / ys - 1), "^:", label="sphere-sphere, float32")
        ax[1].loglog(dr, 6 * EPS32 * 2 / dr + 64 * EPS32, "k:", lw=0.8, label="float32 bound 6 eps32 2R/delta")
    ax[1].loglog(dr, 6 * EPS64 * 2 / dr + 64 * EPS64, "k-.", lw=0.8, label="float64 bound")
    ax[1].set_xlabel("overlap delta / R")
    ax[1].set_ylabel("|F_pyclog / F_YADE - 1| (1e-17 = equal)")
    ax[1].set_title("relative difference")
    ax[1].legend()
    files.append(_save(plt, fig, d, "forces_normal.png"))

    dm = res["damping"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, (dr_, c) in enumerate(((1e-5, "C0"), (1e-4, "C1"), (1e-3, "C2"))):
        rows = [(i, r) for i, r in enumerate(dm["dss"]) if abs(r["delta_over_R"] - dr_) < 1e-12]
        v = np.array([r["v_approach"] for _, r in rows])
        fel = np.array([r["Fn_elastic_model"] for _, r in rows])
        yv = np.array([r["Fn_total_yade"] for _, r in rows]) / fel
        pc = np.array([dm["ss_n_clamped"][i] for i, _ in rows]) / fel
        pa = np.array([dm["ss_n_attractive"][i] for i, _ in rows]) / fel
        ax[0].plot(v, pc, "-", color=c, label=f"pyclog clamped, delta/R = {dr_:g}")
        ax[0].plot(v, pa, ":", color=c, label="pyclog attractive" if k == 0 else None)
        ax[0].plot(v, yv, "o", mfc="none", color=c, label="YADE" if k == 0 else None)
    ax[0].set_xscale("symlog", linthresh=0.01)
    ax[0].set_yscale("symlog", linthresh=1)
    ax[0].set_xlabel("normal approach speed (m/s), < 0: separating")
    ax[0].set_ylabel("total normal force / elastic force")
    ax[0].set_title("damping force, sphere-sphere, e = 0.8 (paper map)")
    ax[0].legend()
    for g, rows, key, mk in (("sphere-sphere", dm["tss"], "ss_t_clamped", "o"), ("sphere-wall", dm["tsw"], "sw_t_clamped", "s")):
        v = [r["v_t_rel"] for r in rows]
        ax[1].loglog(v, [r["shearViscous_norm"] for r in rows], mk, mfc="none", label=f"YADE {g} (uncapped)")
        ax[1].loglog(v, dm[key], mk + "-", ms=3, label=f"pyclog {g} (capped at mu Fn)")
        ax[1].axhline(rows[0]["mu_Fn"], ls=":", color="k", lw=0.8)
    ax[1].set_xlabel("tangential relative speed (m/s)")
    ax[1].set_ylabel("tangential force (N)")
    ax[1].set_title("tangential viscous force, delta/R = 1e-3 (dotted: mu Fn)")
    ax[1].legend()
    files.append(_save(plt, fig, d, "forces_damping.png"))

    tg = res["tangential"]
    oc = res["overlap_change"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for g, c in (("sphere_sphere", "C0"), ("sphere_wall", "C1")):
        t = tg[g]
        ax[0].plot(np.array(t["u_yade"]) / t["u_c"], np.array(t["Ft_pyclog"]) / t["mu_Fn"], "-", color=c, label=f"pyclog {g}")
        ax[0].plot(np.array(t["u_yade"])[::3] / t["u_c"], np.array(t["Ft_yade"])[::3] / t["mu_Fn"], "o", ms=3, mfc="none",
                   color=c, label=f"YADE {g}")
    ax[0].set_xlabel("imposed tangential displacement / u_c (u_c = mu Fn / k_t)")
    ax[0].set_ylabel("F_t / (mu Fn)")
    ax[0].set_title("F_t at delta/R = 1e-3, path 0, 3u_c, -3u_c, 3u_c")
    ax[0].legend()
    dy = [r["delta_over_R"] * 1e3 for r in oc["yade"]]
    ax[1].plot(dy, [-r["Ft_yade"] for r in oc["yade"]], "o", ms=7, mfc="none", label="YADE (incremental spring)")
    ax[1].plot([r["delta_over_R"] * 1e3 for r in oc["pyclog"]], [-r["Ft"] for r in oc["pyclog"]], "s", label="pyclog (total spring)")
    dd = np.linspace(0.6, 2.1, 50)
    kt1 = -oc["pyclog"][0]["Ft"] / math.sqrt(oc["pyclog"][0]["delta_over_R"])
    ax[1].plot(dd, kt1 * np.sqrt(dd * 1e-3), "k:", lw=0.8, label="docs/model.md: k_t(delta) u_0")
    for k, r in enumerate(oc["yade"]):
        ax[1].annotate(["loaded", "overlap up", "overlap down"][k], (dy[k], -r["Ft_yade"]), fontsize=7,
                       xytext=(4, -10), textcoords="offset points")
    ax[1].set_xlabel("overlap delta / R (x 1e-3)")
    ax[1].set_ylabel("|F_t| (N) at fixed u_t = u_0")
    ax[1].set_title("overlap change at fixed u_t (sphere-wall)")
    ax[1].legend()
    files.append(_save(plt, fig, d, "forces_tangential.png"))
    return files


def _pairs(res, variant, kind):
    return res["py"].get(f"{variant}|{kind}", [])


def plot_restitution(res, d: Path):
    plt = _plt()
    files = []
    styles = {"clamped+paper": ("C0", "o"), "clamped+calibrated": ("C1", "s"), "attractive+paper": ("C2", "^")}
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.9))
    for variant, (c, mk) in styles.items():
        pairs = [(y, p) for y, p in _pairs(res, variant, "fine") if y["geom"] == "sphere_sphere" and y["v"] == 1.0]
        et = [y["e_target"] for y, _ in pairs]
        ax[0].plot(et, [p["e_measured"] for _, p in pairs], mk + "-", color=c, ms=4, label=f"pyclog {variant}")
        if not variant.startswith("attractive"):
            ax[0].plot(et, [y["e_measured"] for y, _ in pairs], mk, color=c, ms=9, mfc="none", label=f"YADE {variant.split('+')[1]} map")
        ax[1].plot(et, [p["duration_free_flight"] / p["hertz_duration"] for _, p in pairs], mk + "-", color=c, ms=4,
                   label=f"pyclog {variant}")
        ax[2].plot(et, [p["peak_overlap"] / p["hertz_peak_overlap"] for _, p in pairs], mk + "-", color=c, ms=4,
                   label=f"pyclog {variant}")
        if not variant.startswith("attractive"):
            ax[1].plot(et, [y["duration_free_flight"] / y["hertz_duration"] for y, _ in pairs], mk, color=c, ms=9, mfc="none",
                       label=f"YADE {variant.split('+')[1]} map")
            ax[2].plot(et, [y["peak_overlap"] / y["hertz_peak_overlap"] for y, _ in pairs], mk, color=c, ms=9, mfc="none",
                       label=f"YADE {variant.split('+')[1]} map")
    ax[0].plot([0, 1], [0, 1], "k:", lw=0.8)
    ax[0].set_xlabel("target e")
    ax[0].set_ylabel("measured e")
    ax[0].set_title("restitution at t_H/200 (every speed gives the same)")
    ax[1].set_xlabel("target e")
    ax[1].set_ylabel("contact duration / elastic Hertz time t_H")
    ax[1].set_title("contact duration (first touch to zero gap)")
    ax[2].set_xlabel("target e")
    ax[2].set_ylabel("peak overlap / elastic Hertz peak")
    ax[2].set_title("peak overlap")
    for a in ax:
        a.legend()
    files.append(_save(plt, fig, d, "restitution_fine.png"))

    fig, ax = plt.subplots(2, 3, figsize=(13, 7))
    for row, geom in enumerate(("sphere_sphere", "sphere_wall")):
        for col, (qty, lab) in enumerate((("e_measured", "measured e"), ("duration_free_flight", "duration / t_H"),
                                          ("peak_overlap", "peak overlap / Hertz peak"))):
            a = ax[row, col]
            for k, e in enumerate((0.3, 0.5, 0.8, 0.95)):
                c = f"C{k}"
                for variant, mk, off in (("clamped+calibrated", "o", -0.06), ("attractive+paper", "^", 0.06)):
                    pairs = [(y, p) for y, p in _pairs(res, variant, "coarse") if y["geom"] == geom and y["e_target"] == e]
                    if not pairs:
                        continue
                    norm = {"e_measured": lambda r: 1.0, "duration_free_flight": lambda r: r["hertz_duration"],
                            "peak_overlap": lambda r: r["hertz_peak_overlap"]}[qty]
                    v = np.array([y["v"] for y, _ in pairs]) * (1 + off)
                    a.plot(v, [p[qty] / norm(p) for _, p in pairs], mk, color=c, ms=4,
                           label=f"pyclog {variant}, e = {e}" if col == 0 and row == 0 else None)
                    if variant == "clamped+calibrated":
                        a.plot(v * (1 - 2 * off), [y[qty] / norm(y) for y, _ in pairs], "x", color=c, ms=5,
                               label=f"YADE calibrated map, e = {e}" if col == 0 and row == 0 else None)
            a.set_xscale("log")
            a.set_xlabel("impact speed (m/s)")
            a.set_ylabel(lab)
            a.set_title(f"{geom}, dt = 5e-7 s, 4 start phases")
    fig.legend(*ax[0, 0].get_legend_handles_labels(), loc="lower center", ncol=4, fontsize=7)
    files.append(_save(plt, fig, d, "restitution_coarse.png", rect=(0, 0.1, 1, 1)))
    return files


def plot_chung_ooi(res, d: Path):
    plt = _plt()
    files = []
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, name in enumerate(("aluminium_oxide", "cast_iron")):
        for variant, mk in (("clamped+calibrated", "o"), ("clamped+paper", "s"), ("attractive+paper", "^")):
            rr = [r for r in res["test3"] if r["material"] == name and r["variant"] == variant]
            ax[0].plot([r["e_target"] for r in rr], [r["e_measured"] for r in rr], mk + ("-" if k == 0 else "--"), ms=4,
                       label=f"{name}, {variant}")
    ax[0].plot([0, 1], [0, 1], "k:", lw=0.8)
    ax[0].set_xlabel("input e")
    ax[0].set_ylabel("measured e")
    ax[0].set_title("Chung & Ooi test 3: sphere on a rigid plane, 3.9 m/s")
    ax[0].legend(fontsize=6)
    t12 = res["tests12"]
    names = [f"T{r['test']} {r['material']}" for r in t12]
    x = np.arange(len(t12))
    for j, (q, lab) in enumerate((("duration_free_flight", "duration"), ("peak_overlap", "peak overlap"), ("peak_force", "peak force"))):
        a_key = {"duration_free_flight": "analytic_duration", "peak_overlap": "analytic_peak_overlap",
                 "peak_force": "analytic_peak_force"}[q]
        ax[1].bar(x + 0.25 * (j - 1), [abs(r[q] / r[a_key] - 1) for r in t12], 0.25, label=lab)
    ax[1].set_yscale("log")
    ax[1].set_ylim(1e-8, 1e-4)
    ax[1].set_xticks(x, names, rotation=15)
    ax[1].set_ylabel("|pyclog / analytic Hertz - 1|")
    ax[1].set_title("tests 1-2: elastic impacts at t_H/1000")
    ax[1].legend()
    files.append(_save(plt, fig, d, "chung_ooi_normal.png"))

    t4 = res["test4"]
    fig, ax = plt.subplots(len(t4), 3, figsize=(13, 3.6 * len(t4)), squeeze=False)
    crit = res["test4_critical_angle"]
    for row, (name, t) in enumerate(t4.items()):
        ang = np.array(t["angle"])
        vn, vt = np.array(t["v_n0"]), np.array(t["v_t0"])
        R = t["R"]
        series = (("pyclog", "pyclog (total spring)", "o-", "C0"), ("yade_facet", "YADE facet (incremental)", "s", "C1"),
                  ("yade_wall", "YADE utils.wall", "x", "C2"), ("ref_total", "continuous total-spring law", "-", "k"),
                  ("ref_incremental", "continuous incremental law", "--", "0.4"))
        for key, lab, st, c in series:
            s = t[key]
            kw = {"ms": 4, "mfc": "none"} if "s" == st or "o" in st else {"lw": 0.9}
            ax[row, 0].plot(ang, s["e_t"], st, color=c, label=lab, **kw)
            ax[row, 1].plot(ang, np.array(s["omega"]) * R / vt, st, color=c, label=lab, **kw)
            ax[row, 2].plot(ang, np.degrees(np.arctan2(np.array(s["v_cp"]), np.array(s["e_n"]) * vn)), st, color=c, label=lab, **kw)
        sl = ang >= crit
        ax[row, 0].plot(ang[sl], np.array(t["analytic_sliding"]["e_t"])[sl], ":", color="C3", lw=2, label="rigid-body sliding")
        ax[row, 1].plot(ang[sl], (np.array(t["analytic_sliding"]["omega"]) * R / vt)[sl], ":", color="C3", lw=2,
                        label="rigid-body sliding")
        mu, e = t["mu"], t["e"]
        th = np.radians(ang[sl])
        ax[row, 2].plot(ang[sl], np.degrees(np.arctan((np.tan(th) - 3.5 * mu * (1 + e)) / e)), ":", color="C3", lw=2,
                        label="rigid-body sliding")
        for a in ax[row, :2]:
            a.axhline(5 / 7, color="C4", ls="-.", lw=0.8, label="rolling limit 5/7")
        for a in ax[row]:
            a.axvline(crit, color="0.6", lw=0.8)
            a.set_xlabel("incident angle from the normal (deg)")
        ax[row, 0].set_ylabel("tangential restitution v_t' / v_t")
        ax[row, 1].set_ylabel("spin after, omega R / v_t")
        ax[row, 2].set_ylabel("contact-point rebound angle (deg)")
        ax[row, 0].set_title(f"{name}: tangential restitution")
        ax[row, 1].set_title(f"{name}: spin after impact")
        ax[row, 2].set_title(f"{name}: rebound angle atan(v_cp'/v_n')")
        ax[row, 0].legend(fontsize=6)
    files.append(_save(plt, fig, d, "chung_ooi_oblique.png"))
    return files


def plot_hopper(st, yruns, pruns, d: Path):
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.9))
    ys = np.array([r["avalanche_size"] for r in yruns if r["clogged"]])
    ps = np.array([r["avalanche_size"] for r in pruns if r["clogged"]])
    top = int(max(ys.max(), ps.max())) + 1
    logb = np.unique(np.round(np.logspace(0, math.log10(top + 1), 16)).astype(int))
    linb = np.arange(0, top + 4, 4)
    for s, lab, c, mk in ((ys, "YADE", "C1", "s"), (ps, "pyclog", "C0", "o")):
        h = np.histogram(s, bins=logb)[0] / (len(s) * np.diff(logb))
        mid = np.sqrt(logb[:-1] * np.maximum(logb[1:] - 1, logb[:-1]))
        ax[0].plot(mid[h > 0], h[h > 0], mk + "-", color=c, ms=4, mfc="none", label=f"{lab} (n = {len(s)} clogged)")
        h = np.histogram(s, bins=linb)[0] / (len(s) * 4)
        ax[1].plot(linb[:-1][h > 0] + 1.5, h[h > 0], mk + "-", color=c, ms=4, mfc="none", label=lab)
        xs = np.sort(s)
        ax[2].step(xs, np.arange(1, len(xs) + 1) / len(xs), where="post", color=c, label=lab)
    ax[0].set_xscale("log")
    ax[0].set_yscale("log")
    ax[0].set_title("P(s) per unit s, logarithmic bins")
    ax[1].set_yscale("log")
    ax[1].set_title("P(s) per unit s, bins of 4 grains")
    ax[2].set_title(f"CDF: KS p = {st['ks']['p']:.2f}, chi2 p = {st['chi2']['p']:.2f}")
    for a in ax:
        a.set_xlabel("avalanche size s (grains)")
        a.legend()
    ax[0].set_ylabel("P(s)")
    ax[2].set_ylabel("fraction of clogged runs with size <= s")
    files = [_save(plt, fig, d, "hopper_histograms.png")]
    from .analysis.tails import survival_figure

    split = {lab: ([r["avalanche_size"] for r in runs], [r["clogged"] for r in runs])
             for lab, runs in (("YADE", yruns), ("pyclog", pruns))}
    thresholds = [tf["threshold"] for tf in st.get("tail_fractions", [])]
    files.append(survival_figure(split, d / "hopper_survival.png", thresholds,
                                 "small hopper: survival of the flow, all runs (censored as lower bounds)"))
    return files


# ---- regenerating the YADE references ----------------------------------------------------------------------
def yade_jobs(quick: bool):
    jobs = [("normal_force.json", ["normal_force.py"]), ("restitution.json", ["restitution.py"])]
    if not quick:
        jobs.append(("oblique_impact.json", ["oblique_impact.py"]))
        jobs.append((HOPPER_JSON, ["hopper.py", str(HOPPER_TOML.relative_to(REPO))],
                     ["--seeds", f"{HOPPER_SEEDS[0]}:{HOPPER_SEEDS[1]}"]))
    return jobs


def regenerate(quick: bool, log=print) -> dict:
    """Rerun the YADE scripts (headless, one thread) and refresh data/yade/ in place. Needs `yade` on PATH.
    The hopper script rewrites its file after every run (an interrupted job keeps its finished runs;
    `validation/yade/hopper.py ... --resume` continues it)."""
    yade = shutil.which("yade")
    if yade is None:
        raise RuntimeError("--regenerate needs YADE 2023.02a on PATH (`yade`, e.g. Debian's `apt-get install yade`); "
                           "the stored references in data/yade/ are used otherwise")
    times = {}
    for job in yade_jobs(quick):
        name, script = job[0], job[1]
        extra = job[2] if len(job) > 2 else []
        target = DATA / name
        cmd = [yade, "-n", "-j1", "-x", str((YADE_SCRIPTS / script[0]).relative_to(REPO)), *script[1:],
               str(target.relative_to(REPO)), *extra]
        log("regenerating " + name + ": " + " ".join(["yade", *cmd[1:]]))
        t0 = time.perf_counter()
        before = target.stat().st_mtime if target.exists() else None
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
        if proc.returncode != 0 or not target.exists() or target.stat().st_mtime == before:
            raise RuntimeError(f"YADE failed on {script[0]} (exit {proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
        times[name] = time.perf_counter() - t0
        log(f"  {name}: {times[name]:.1f} s")
    return times


# ---- the report ------------------------------------------------------------------------------------------------
def _fmt(x, unit=""):
    if x is None:
        return "-"
    if isinstance(x, float) and (x == 0 or 1e-3 <= abs(x) < 1e4):
        return f"{x:.4g}"
    if isinstance(x, float):
        return f"{x:.2e}"
    return str(x)


def _table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _commit():
    try:
        from .protocol import git_commit

        return git_commit()
    except Exception:  # noqa: BLE001 - the report must not fail on a missing git
        return "unknown"


def write_report(ctx: Context, res: dict, argv, total_s: float):
    from .device import device_label

    d = ctx.report
    d.mkdir(parents=True, exist_ok=True)
    figs = {}
    if "forces" in res:
        figs["forces"] = plot_forces(res["forces"], d)
    if "restitution" in res:
        figs["restitution"] = plot_restitution(res["restitution"], d)
    if "chung_ooi" in res:
        figs["chung_ooi"] = plot_chung_ooi(res["chung_ooi"], d)
    if "hopper" in res:
        figs["hopper"] = plot_hopper(res["hopper"], load_json(HOPPER_JSON)["runs"], ctx.hopper_runs["runs"], d)
        (d / "hopper_pyclog.json").write_text(json.dumps(ctx.hopper_runs, indent=0) + "\n")
    yade_info = load_json("normal_force.json")["yade"]
    failed = [c for c in ctx.checks if not c.passed]
    L = ["# pyclog against YADE 2023.02a: validation report", ""]
    L += ["Made by these commands, from the repository root (the first one makes this report):", "", "```bash",
          ". .venv/bin/activate",
          "python -m pyclog.validate --report validation/report            # checks 1-4 (`pyclog validate`)",
          "python -m pyclog.validate --quick --report quick-report         # checks 1-2 only, well under a minute",
          "python -m pyclog.validate --regenerate                          # first reruns the YADE scripts (needs yade)",
          "```", "",
          f"This run: `python -m pyclog.validate {' '.join(argv)}`, {total_s:.0f} s in all "
          "(" + ", ".join(f"{k} {v:.0f} s" for k, v in ctx.timings.items()) + ").", "",
          f"* pyclog {__import__('pyclog').__version__}, commit `{_commit()}`, device {device_label(ctx.device)}, float64 "
          "(float32 where stated); " + f"{platform.platform()}, Python {platform.python_version()}",
          f"* references: `data/yade/*.json`, made with YADE {yade_info['yade_version']} (Debian package, double precision, "
          "headless, one thread) by the scripts in `validation/yade/`; how, and how long: `data/yade/README.md`",
          "* every difference between YADE's Hertz-Mindlin law and docs/model.md that a tolerance below cites: "
          "`validation/README.md` (\"item N\")",
          "* pyclog's side is run like-for-like with YADE: `normal_force = \"clamped\"` (YADE never lets the normal force "
          "pull) with the damping map of the YADE reference (YADE `betan = betas = sqrt(5/6)|beta|`); the paper's "
          "`attractive` force is shown beside it", "",
          f"**{len(ctx.checks) - len(failed)} of {len(ctx.checks)} checks pass"
          + (f"; {len(failed)} fail** (exit status 1)." if failed else "** (exit status 0).")
          + " \"info\" rows show an expected, explained difference and never fail.", ""]
    L += ["## Summary", "", _table(["group", "check", "measured", "tolerance", "status"],
                                   [[c.group, c.name, _fmt(c.value) + ("" if c.unit == "rel" else f" ({c.unit})"),
                                     ("-" if c.tol is None else ((">= " if c.at_least else "<= ") + _fmt(c.tol))), c.status]
                                    for c in ctx.checks]), ""]
    L += ["Units: `rel` relative difference, `abs` absolute, `scaled` measured / the point's own bound, given "
          "under \"where each tolerance comes from\" (pass below the tolerance), `eps32` in units of 1.2e-7, "
          "`p` a p-value (pass at or above), `count` a number of cases.", ""]

    def why(group):
        return ["Where each tolerance comes from:", ""] + [f"* **{c.name}** ({c.points} points): {c.why}." for c in ctx.checks
                                                           if c.group == group] + [""]

    def img(section):
        return [f"![{f}]({f})" for f in figs.get(section, [])] + [""]

    if "forces" in res:
        f = res["forces"]
        L += ["## 1. Contact forces", "",
              "Each pyclog force is the one the engine computes at construction for the imposed positions and velocities "
              "(many pairs as replicas of one scene; no step taken), as YADE's values are read after one step from the "
              "same state. Sphere-sphere pairs and a sphere on a plane, d = 1 mm, E = 70 GPa, nu = 0.25, mu = 0.2, "
              "e = 0.8 with the paper's map. The tangential path and the overlap change use grains of 1e30 kg whose "
              "velocities are imposed between steps (the overlap stays as imposed), at dt = 1e-9 s with 100 steps per "
              "u_c, like the YADE script.", ""] + img("forces")
        la = f["lever_arm"]
        L += ["Torque lever arm |T|/|F_t| / R on a fresh contact:", "",
              _table(["delta/R", "pyclog sphere-sphere", "pyclog wall", "YADE sphere-sphere", "YADE hertzian facet",
                      "YADE utils.wall"],
                     [[_fmt(dd), _fmt(la["pyclog"]["sphere_sphere"][k]), _fmt(la["pyclog"]["wall"][k]),
                       _fmt(la["yade"]["sphere_sphere"][k]), _fmt(la["yade"]["sphere_facet"][k]), _fmt(la["yade"]["sphere_wall"][k])]
                      for k, dd in enumerate(la["delta_over_R"])]), ""]
        oc = f["overlap_change"]
        L += ["Overlap change at fixed tangential displacement u_0 = u_c/2 (sphere-wall):", "",
              _table(["stage", "delta/R", "YADE F_t (N)", "pyclog F_t (N)", "docs/model.md k_t(delta) u_0 (N)"],
                     [[r["phase"], _fmt(r["delta_over_R"]), _fmt(-r["Ft_yade"]), _fmt(-p["Ft"]), _fmt(-p["Ft_model_u0"])]
                      for r, p in zip(oc["yade"], oc["pyclog"], strict=True)]), ""]
        L += why("1 forces")
    if "restitution" in res:
        r = res["restitution"]
        L += ["## 2. Restitution, contact duration, peak overlap", "",
              "Head-on impacts without gravity, sphere-sphere (two equal spheres at +-v/2) and sphere-wall, the initial "
              "gap (2 + phase) v dt as in the YADE script, e = v_out/v_in from the free flights. The fine step is YADE's, "
              "t_H(v)/200 (t_H: elastic Hertz time); \"continuous\" is the law's exact solution "
              "(`pyclog.validate.continuous_impact`). The law is self-similar, so at a step scaled with t_H every speed "
              "and both geometries give the same numbers: the table shows sphere-sphere at 1 m/s, the checks cover all 40 "
              "cases per variant.", ""]
        fine = {v: {(y["geom"], y["e_target"], y["v"]): (y, p) for y, p in _pairs(r, v, "fine")}
                for v in ("clamped+paper", "clamped+calibrated", "attractive+paper")}
        rows = []
        for e in (0.1, 0.3, 0.5, 0.8, 0.95):
            key = ("sphere_sphere", e, 1.0)
            cp, cc, ap = (fine[v].get(key) for v in ("clamped+paper", "clamped+calibrated", "attractive+paper"))
            rows.append([e, _fmt(cp[0]["e_measured"]) if cp else "-", _fmt(cp[1]["e_measured"]) if cp else "-",
                         _fmt(cp[1]["continuous"]["e"]) if cp else "-",
                         _fmt(cc[0]["e_measured"]) if cc else "n/a", _fmt(cc[1]["e_measured"]) if cc else "n/a (bug)",
                         _fmt(ap[1]["e_measured"]) if ap else "-",
                         (_fmt(cc[0]["duration_free_flight"] / cc[0]["hertz_duration"]) + " / "
                          + _fmt(cc[1]["duration_free_flight"] / cc[1]["hertz_duration"])) if cc else "-",
                         _fmt(ap[1]["duration_free_flight"] / ap[1]["hertz_duration"]) if ap else "-",
                         (_fmt(cc[0]["peak_overlap"] / cc[0]["hertz_peak_overlap"]) + " / "
                          + _fmt(cc[1]["peak_overlap"] / cc[1]["hertz_peak_overlap"])) if cc else "-",
                         _fmt(ap[1]["peak_overlap"] / ap[1]["hertz_peak_overlap"]) if ap else "-"])
        L += [_table(["e target", "YADE paper map", "pyclog clamped+paper", "continuous clamped+paper", "YADE calibrated",
                      "pyclog clamped+calibrated", "pyclog attractive+paper", "duration/t_H calibrated YADE / pyclog",
                      "duration/t_H attractive", "peak/Hertz calibrated YADE / pyclog", "peak/Hertz attractive"], rows), ""]
        L += ["What the paper's attractive choice changes: with the attractive force the paper's beta(e) gives e exactly "
              "(last e column); with YADE's clamped force the same beta gives too large an e (0.25 for 0.1, 0.808 for 0.8), "
              "and the calibrated beta is needed. The attractive contact lasts longer (the pull at the end: 1.51 t_H "
              "instead of 1.30 t_H at e = 0.1 with the same beta) and reaches the same peak overlap (the force before the "
              "peak is the same).", ""]
        cal = r["calibration"]
        L += ["Clamped calibration (YADE `betan`):", "",
              _table(["e", "YADE bisection (leapfrog, t_H/10000)", "pyclog beta_calibrated (ODE)", "YADE `en` (Thornton fit)",
                      "paper map"],
                     [[c["e"], _fmt(c["betan"]), _fmt(c["betan_pyclog"]) if c["betan_pyclog"] else "raises ValueError",
                       _fmt(c["betan_yade_en_mode"]), _fmt(c["betan_paper_mode"])] for c in cal]), ""]
        coarse = {(y["geom"], y["e_target"], y["v"]): [] for y, _ in _pairs(r, "clamped+calibrated", "coarse")}
        for y, p in _pairs(r, "clamped+calibrated", "coarse"):
            if not p.get("refused"):
                coarse[(y["geom"], y["e_target"], y["v"])].append((y, p))
        att = {}
        for y, p in _pairs(r, "attractive+paper", "coarse"):
            if not p.get("refused"):
                att.setdefault((y["geom"], y["e_target"], y["v"]), []).append(p)
        rows = []
        for (g, e, v), lst in coarse.items():
            if e not in (0.3, 0.8):
                continue
            if not lst:
                continue
            ye = [y["e_measured"] for y, _ in lst]
            pe = [p["e_measured"] for _, p in lst]
            ae = [p["e_measured"] for p in att.get((g, e, v), [])]
            steps = [y["contact_steps"] for y, _ in lst]
            rows.append([g, e, v, f"{min(steps)}-{max(steps)}", f"{min(ye):.4f}-{max(ye):.4f}", f"{min(pe):.4f}-{max(pe):.4f}",
                         f"{min(ae):.4f}-{max(ae):.4f}" if ae else "-"])
        L += ["At the paper's step dt = 5e-7 s, over the 4 start phases (range min-max), clamped+calibrated:", "",
              _table(["geometry", "e", "v (m/s)", "YADE contact steps", "YADE e", "pyclog e", "pyclog attractive+paper e"], rows),
              ""] + img("restitution") + why("2 restitution")
    if "chung_ooi" in res:
        c = res["chung_ooi"]
        L += ["## 3. Chung & Ooi (2011) impact benchmarks", "",
              "Chung & Ooi, *Granular Matter* 13, 643-656 (2011). Materials as in their tests (and in YADE's own benchmark "
              f"scripts of the paper); a rigid plane is the same material {RIGID:g} times stiffer, in both codes. pyclog runs "
              "`clamped` + `calibrated` (YADE's law) unless stated.", "",
              "Tests 1-2, elastic normal impacts (e = 1) against analytic Hertz, at t_H/1000:", "",
              _table(["test", "material", "duration: pyclog / analytic - 1", "peak overlap", "peak force", "e - 1"],
                     [[t["test"], t["material"], _fmt(t["duration_free_flight"] / t["analytic_duration"] - 1),
                       _fmt(t["peak_overlap"] / t["analytic_peak_overlap"] - 1), _fmt(t["peak_force"] / t["analytic_peak_force"] - 1),
                       _fmt(t["e_measured"] - 1)] for t in c["tests12"]]), "",
              "Test 3, normal impacts on a rigid plane at 3.9 m/s (measured e):", "",
              _table(["material", "e in", "clamped+calibrated", "clamped+paper", "attractive+paper"],
                     [[m, e] + [_fmt(next(t["e_measured"] for t in c["test3"] if t["material"] == m and t["variant"] == v
                                          and t["e_target"] == e)) for v in ("clamped+calibrated", "clamped+paper", "attractive+paper")]
                      for m in ("aluminium_oxide", "cast_iron") for e in (0.2, 0.4, 0.6, 0.8, 1.0)]), "",
              "Test 4, oblique impacts at 3.9 m/s, e = 0.98, mu = 0.092, R = 2.5 mm, at YADE's step t_H/500. The analytic "
              "limits (rigid body, Coulomb friction): the contact slides throughout when tan(theta) > 7 mu (1 + e)/2 "
              f"(theta > {c['test4_critical_angle']:.1f} deg), then e_t = 1 - mu (1 + e)/tan(theta) and omega R/v_t = "
              "5 mu (1 + e)/(2 tan theta); below it a rigid sphere would leave rolling (e_t = omega R/v_t = 5/7). With "
              "tangential compliance (Maw, Barber & Fawcett 1976) the tangential spring stores and returns energy at small "
              "angles (e_t > 5/7, contact-point velocity reversed between ~10 and ~30 deg). The continuous curves are the "
              "laws integrated at t_H/10000 (`pyclog.validate.oblique_reference`): docs/model.md's total spring (pyclog) and "
              "YADE's incremental spring.", ""]
        t = c["test4"]["aluminium_oxide"]
        rows = []
        for k, a in enumerate(t["angle"]):
            rows.append([a, _fmt(t["pyclog"]["e_t"][k]), _fmt(t["ref_total"]["e_t"][k]), _fmt(t["yade_facet"]["e_t"][k]),
                         _fmt(t["ref_incremental"]["e_t"][k]), _fmt(t["yade_wall"]["e_t"][k]),
                         _fmt(t["analytic_sliding"]["e_t"][k]) if a >= c["test4_critical_angle"] else "(5/7 rigid)",
                         _fmt(t["pyclog"]["omega"][k] * t["R"] / t["v_t0"][k]), _fmt(t["yade_facet"]["omega"][k] * t["R"] / t["v_t0"][k])])
        L += ["Aluminium oxide (the alloy is in the plot):", "",
              _table(["angle (deg)", "e_t pyclog", "e_t total-spring law", "e_t YADE facet", "e_t incremental law",
                      "e_t YADE wall", "e_t rigid sliding", "omega R/v_t pyclog", "omega R/v_t YADE facet"], rows), ""]
        L += img("chung_ooi") + why("3 Chung & Ooi")
    if "hopper" in res:
        st = res["hopper"]
        yp = st["yade_parameters"]
        L += ["## 4. Avalanche-size histograms of a small flat hopper", "",
              f"Scene `validation/hopper_small.toml`: {yp['n_grains']} grains of d = 1 mm, E = 2 MPa, hopper D0 = 6 d, "
              f"outlet D = 3 d, flat bottom, mu = 0.2, e = 0.8 (clamped + calibrated), dt = {yp['dt']:.3g} s, the protocol of "
              "`pyclog.protocol` (fill, settle, open, first clog; checks every 100 steps). YADE: "
              "`validation/yade/hopper.py` builds the floor (an annulus with the outlet hole), the plate and the cylinder "
              f"from {yp['segments']}-sided polygons of facets (areas equal to the circles'), loads the same TOML and starts "
              "every seed from pyclog's fill, then applies the same protocol rules. pyclog: `run_batch`, 50 replicas per "
              f"batch. Seeds {st['seeds'][0]}-{st['seeds'][1]} in both codes (a seed's fill is the same in both; the "
              "runs then diverge, so the samples are compared as distributions, not pairwise). The avalanche size s is "
              "compared over the clogged runs; censored runs (\"drained\": a stable rathole on the 1.5 d ledge, nothing "
              "over the hole) are compared as a fraction.", ""]
        rows = []
        for code in ("yade", "pyclog"):
            cm, am = st["clogged_mean"][code], st["all_mean_lower_bound"][code]
            rows.append([code, st["n_runs"][code], ", ".join(f"{k} {v}" for k, v in sorted(st["end_reasons"][code].items())),
                         f"{cm['mean']:.2f} [{cm['boot95'][0]:.2f}, {cm['boot95'][1]:.2f}]", f"{cm['median']:.0f}",
                         f"{am['mean']:.2f} [{am['boot95'][0]:.2f}, {am['boot95'][1]:.2f}]",
                         f"{st['open_time'][code]['mean']:.4f}", f"{st['flow_rate'][code]['mean']:.0f}"])
        L += [_table(["code", "runs", "end reasons", "<s> clogged runs [95% bootstrap CI]", "median s",
                      "<s> all runs (censored as lower bounds)", "mean opening time (s)", "mean flow rate (grains/s)"], rows), "",
              _table(["test (clogged runs' s)", "statistic", "p-value"],
                     [["Kolmogorov-Smirnov", _fmt(st["ks"]["statistic"]), _fmt(st["ks"]["p"])],
                      ["Anderson-Darling k-sample (p capped to [0.001, 0.25])", _fmt(st["anderson_darling"]["statistic"]),
                       _fmt(st["anderson_darling"]["p"])],
                      [f"chi-square, {len(st['chi2']['edges']) - 1} bins {st['chi2']['edges']}", _fmt(st["chi2"]["statistic"]),
                       _fmt(st["chi2"]["p"])],
                      ["Mann-Whitney U", _fmt(st["mann_whitney"]["statistic"]), _fmt(st["mann_whitney"]["p"])],
                      ["Welch t (means)", _fmt(st["welch_t"]["statistic"]), _fmt(st["welch_t"]["p"])],
                      ["Fisher exact, clogged vs censored counts " + str(st["censored_fisher"]["table"]), "-",
                       _fmt(st["censored_fisher"]["p"])],
                      ["Mann-Whitney U on the opening (fill) times, in polls", "-", _fmt(st["open_time"]["mann_whitney_p"])],
                      ["KS on the flow rates (s >= 5)", "-", _fmt(st["flow_rate"]["ks_p"])]]), "",
              "The tail, over all runs (a censored run with s >= T is in it, one with s < T is left out): "
              "fractions with exact (Clopper-Pearson) 95% intervals and Fisher's exact test.", "",
              _table(["threshold T (grains)", "YADE: runs with s >= T", "pyclog: runs with s >= T", "Fisher exact p"],
                     [[tf["threshold"]] + [f"{x['k']}/{x['n']} = {_fmt(x['value'])} [{_fmt(x['ci'][0])}, {_fmt(x['ci'][1])}]"
                                           for x in (tf["a"], tf["b"])] + [_fmt(tf["fisher_p"])]
                      for tf in st.get("tail_fractions", [])]), "",
              "Binned counts of the chi-square test: YADE " + str(st["chi2"]["yade"]) + ", pyclog " + str(st["chi2"]["pyclog"])
              + ".", "", f"YADE's {st['n_runs']['yade']} runs took {st['yade_runtime_s'] / 60:.0f} min of wall time on one "
              f"(shared) core; pyclog's took {ctx.hopper_runs['wall_s'] / 60:.1f} min.", ""]
        if st.get("other_samples"):
            L += ["Other pyclog samples of the same scene kept in this folder, `hopper_pyclog_*.json` (informational):", "",
                  _table(["file", "pyclog commit", "runs", "<s> clogged [95% CI]", "vs YADE: KS / chi2 / Welch p",
                          "vs this run: KS / chi2 / Welch p", "runs identical to this run's"],
                         [[o["file"], f"`{o['commit']}`", o["n"],
                           f"{o['clogged_mean']['mean']:.2f} [{o['clogged_mean']['boot95'][0]:.2f}, "
                           f"{o['clogged_mean']['boot95'][1]:.2f}]",
                           " / ".join(f"{o['vs_yade'][k]:.3f}" for k in ("ks", "chi2", "welch_t")),
                           " / ".join(f"{o['vs_this_run'][k]:.3f}" for k in ("ks", "chi2", "welch_t")),
                           o["identical_runs"]] for o in st["other_samples"]]), ""]
            if st.get("pooled"):
                pl = st["pooled"]
                L += [f"All {pl['n']} pyclog runs pooled ({pl['clogged']} clogged, <s> = {pl['clogged_mean']['mean']:.2f} "
                      f"[{pl['clogged_mean']['boot95'][0]:.2f}, {pl['clogged_mean']['boot95'][1]:.2f}], {pl['tail']} with "
                      "s >= 40) against YADE's: " + ", ".join(f"{k.replace('_', ' ')} p = {v:.3f}" for k, v in pl["vs_yade"].items())
                      + ".", ""]
        L += img("hopper") + [res.get("hopper_discussion", ""), ""] + why("4 hopper")
    L += ["## Discrepancies that look like pyclog bugs", ""] + res.get("bugs", ["None found."]) + [""]
    (d / "report.md").write_text("\n".join(L))
    (d / "checks.json").write_text(json.dumps([c.__dict__ | {"passed": bool(c.passed)} for c in ctx.checks], indent=1) + "\n")
    return d / "report.md"


BUGS = [
    "* **`pyclog.materials.beta_calibrated(e, clamped=True)` raises for e < 0.1353** (`ValueError: f(a) and f(b) must "
    "have different signs` from scipy's brentq, not a `ParameterError`). Its bracket `[-0.999999, -1e-9]` assumes "
    "beta > -1, but the clamped law needs beta < -1 below e = exp(-2) = 0.1353 (beta = -1.243, YADE betan = 1.135, for "
    "e = 0.1; YADE's own bisection and `validation/hertz_restitution_ode.py` agree). So a scene with "
    "`normal_force = \"clamped\"`, `damping_map = \"calibrated\"` and e = 0.1 cannot be built. Reproduction: "
    "`python -c \"from pyclog.materials import beta_calibrated; beta_calibrated(0.1, True)\"`. Fix: widen the "
    "bracket (e.g. to [-20, -1e-9]; restitution_of_beta is monotonic there), and raise a ParameterError naming the "
    "material's restitution if no root exists. The e = 0.1 clamped+calibrated cases are left out of check 2 until then.",
]


def current_bugs() -> list[str]:
    """The entries of BUGS that the code this run loaded still shows (each is re-tested here)."""
    try:
        mat.beta_calibrated.cache_clear()
        mat.beta_calibrated(0.1, True)
        return ["None in the code this report ran on. (pyclog up to commit 7c0e5cf raised in "
                "`beta_calibrated(e, clamped=True)` for e < 0.1353, whose brentq bracket stopped at beta = -1; the "
                "code this report ran on solves it: beta = -1.24319 for e = 0.1, 1.5e-4 from YADE's bisection.)"]
    except Exception:  # noqa: BLE001 - any failure here is the bug being reported
        return list(BUGS)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="pyclog validate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="contact-force and restitution checks only (well under a minute)")
    ap.add_argument("--report", type=Path, default=DEFAULT_REPORT, help="report folder (default ./pyclog-validation)")
    ap.add_argument("--regenerate", action="store_true",
                    help="first rerun the YADE scripts and refresh data/yade/ (needs yade on PATH; the hopper alone, "
                         "500 seeds, takes 1-2 h on one core)")
    ap.add_argument("--device", default=None, help="OpenCL device (index or name); default $PYCLOG_DEVICE, else the default")
    ap.add_argument("--no-float32", action="store_true", help="skip the float32 checks")
    ap.add_argument("--hopper-from", type=Path, default=None,
                    help="take pyclog's hopper runs from this JSON (a report's hopper_pyclog.json) instead of running them")
    ap.add_argument("--hopper-batch", type=int, default=50, help="replicas per pyclog hopper batch (default 50)")
    ap.add_argument("--tail-threshold", type=int, default=TAIL_THRESHOLD,
                    help=f"avalanche size (grains) of the tail compared beside s >= N/3 (default {TAIL_THRESHOLD})")
    args = ap.parse_args(argv)
    if args.tail_threshold < 1:
        ap.error(f"--tail-threshold {args.tail_threshold}: must be a size of at least 1 grain")
    from .device import select_device

    t_all = time.perf_counter()
    try:
        if args.regenerate:
            regenerate(args.quick)
        ctx = Context(device=select_device(args.device), quick=args.quick, report=args.report, float32=not args.no_float32)
        if ctx.float32 and not ctx.device.double_fp_config:
            ctx.float32 = False
        res = {}
        steps = [("forces", check_contact_forces), ("restitution", check_restitution)]
        if not args.quick:
            steps += [("chung_ooi", check_chung_ooi),
                      ("hopper", lambda c: check_hopper(c, args.hopper_from, args.hopper_batch,
                                                        progress=lambda m: print(m, file=sys.stderr, flush=True),
                                                        tail_threshold=args.tail_threshold))]
        for name, fn in steps:
            t0 = time.perf_counter()
            print(f"pyclog validate: {name} ...", file=sys.stderr, flush=True)
            res[name] = fn(ctx)
            ctx.timings[name] = time.perf_counter() - t0
        res["bugs"] = current_bugs()
        if "hopper" in res:
            res["hopper_discussion"] = hopper_discussion(res["hopper"])
        report = write_report(ctx, res, argv, time.perf_counter() - t_all)
    except (FileNotFoundError, RuntimeError) as exc:
        print(f"pyclog validate: {exc}", file=sys.stderr)
        return 2
    for c in ctx.checks:
        print(f"{c.status:8s} {c.group:14s} {c.name}: {_fmt(c.value)} (tol {_fmt(c.tol)})")
    failed = [c for c in ctx.checks if not c.passed]
    print(f"{len(ctx.checks) - len(failed)}/{len(ctx.checks)} checks pass; report: {report} "
          f"({time.perf_counter() - t_all:.0f} s)")
    return 1 if failed else 0


def hopper_discussion(st) -> str:
    """A plain reading of the comparison (filled in from the numbers)."""
    cy, cp = st["clogged_mean"]["yade"], st["clogged_mean"]["pyclog"]
    p = {"KS": st["ks"]["p"], "Anderson-Darling": st["anderson_darling"]["p"], "chi-square": st["chi2"]["p"],
         "Mann-Whitney": st["mann_whitney"]["p"], "Welch t": st["welch_t"]["p"]}
    mdd = 2.8 * math.hypot(cy["std"] / math.sqrt(cy["n"]), cp["std"] / math.sqrt(cp["n"]))
    low5 = [k for k, v in p.items() if v < 0.05]
    if min(p.values()) >= 0.05:
        verdict = "The two distributions are statistically indistinguishable with these samples (every test p >= 0.05)"
    elif min(p.values()) >= 0.01:
        verdict = ("No test rejects equal distributions at the 1% level of the checks; at the 5% level "
                   + " and ".join(f"{k} (p = {p[k]:.3f})" for k in low5) + " do")
    else:
        verdict = "The two distributions differ (" + ", ".join(f"{k} p = {v:.2g}" for k, v in p.items()) + ")"
    tail = st.get("tail", {})
    text = (f"{verdict}: mean avalanche size of the clogged runs {cy['mean']:.1f} [{cy['boot95'][0]:.1f}, "
            f"{cy['boot95'][1]:.1f}] (YADE) and {cp['mean']:.1f} [{cp['boot95'][0]:.1f}, {cp['boot95'][1]:.1f}] (pyclog), "
            f"medians {cy['median']:.0f} and {cp['median']:.0f}")
    if tail:
        text += (f"; {tail['yade']} of YADE's and {tail['pyclog']} of pyclog's clogged runs have s >= {tail['s']} "
                 "(the mean is carried by these few large avalanches, the median and the rank tests by the bulk)")
    text += (f". With {cy['n']} and {cp['n']} clogged runs, the smallest difference of the means these samples would "
             f"detect (5% level, 80% power: 2.8 standard errors of the difference) is {mdd:.1f} grains, "
             f"{100 * mdd / cy['mean']:.0f}% of the mean. ")
    for o in st.get("other_samples", []):
        same_seeds = o["identical_runs"] > 0
        text += (f"Another pyclog sample ({o['file']}: seeds {o['seeds'][0]}-{o['seeds'][1]}, engine build `{o['commit']}`"
                 + (f"; {o['identical_runs']} of its runs are identical to this run's, the others diverged chaotically "
                    "through round-off" if same_seeds else "") + f") has <s> = {o['clogged_mean']['mean']:.1f} and "
                 f"{o['tail']} of {o['clogged']} clogged runs with s >= 40; against YADE KS p = {o['vs_yade']['ks']:.2f}, "
                 f"chi-square p = {o['vs_yade']['chi2']:.2f}, Welch p = {o['vs_yade']['welch_t']:.2f}; against this run "
                 f"KS p = {o['vs_this_run']['ks']:.2f}, Welch p = {o['vs_this_run']['welch_t']:.2f}. ")
    if st.get("pooled"):
        pl = st["pooled"]
        pm = pl["clogged_mean"]
        mdd_pool = 2.8 * math.hypot(cy["std"] / math.sqrt(cy["n"]), pm["std"] / math.sqrt(pm["n"]))
        text += (f"All {pl['n']} pyclog runs pooled give <s> = {pm['mean']:.1f} [{pm['boot95'][0]:.1f}, "
                 f"{pm['boot95'][1]:.1f}] with {pl['tail']} of {pl['clogged']} clogged runs at s >= 40 "
                 f"({100 * pl['tail'] / pl['clogged']:.1f}%; YADE {tail.get('yade', 0)} of {cy['n']}, "
                 f"{100 * tail.get('yade', 0) / cy['n']:.1f}%). Against YADE the distribution tests "
                 + ("see no difference" if min(pl["vs_yade"][k] for k in ("ks", "anderson_darling", "chi2", "mann_whitney"))
                    >= 0.05 else "see a difference at the 5% level")
                 + f" (KS p = {pl['vs_yade']['ks']:.2f}, Anderson-Darling p >= {pl['vs_yade']['anderson_darling']:.2f}, "
                 f"chi-square p = {pl['vs_yade']['chi2']:.2f}, Mann-Whitney p = {pl['vs_yade']['mann_whitney']:.2f}); the "
                 f"means differ by {pm['mean'] - cy['mean']:+.1f} grains ({100 * (pm['mean'] - cy['mean']) / cy['mean']:+.0f}%, "
                 f"Welch p = {pl['vs_yade']['welch_t']:.2f}; smallest difference these pooled samples detect: "
                 f"{mdd_pool:.1f} grains). ")
        spread = [o["vs_this_run"]["welch_t"] for o in st.get("other_samples", [])]
        if spread and min(spread) < 0.2:
            text += (f"pyclog's own samples differ from one another in the mean by up to Welch p = {min(spread):.2f}: "
                     "the mean is carried by the few large avalanches and moves with them from sample to sample. ")
    text += ("What differs between the two models, and could shift P(s): YADE's walls are flat facets (a 32-gon "
             "cylinder and outlet; a sphere near one of the 96 edges shared by two coplanar facets, 64 in the floor "
             "and 32 in the cylinder, touches both, so the walls are locally stiffer there), its tangential spring is "
             "incremental (README item 5) and its viscous shear uncapped (item 9), its wall contacts' torque and spin "
             "arms differ (items 6, 8), its exits are counted at the 100-step polls (pyclog: every step), and its "
             "integrator lags the damping by half a step (item 10). The plate opens at the same times in both codes "
             f"(means {st['open_time']['yade']['mean'] * 1e3:.1f} and {st['open_time']['pyclog']['mean'] * 1e3:.1f} ms, "
             f"Mann-Whitney p = {st['open_time']['mann_whitney_p']:.2f}), and the flow rates agree (KS p = "
             f"{st['flow_rate']['ks_p']:.2f}).")
    return text


if __name__ == "__main__":
    raise SystemExit(main())
