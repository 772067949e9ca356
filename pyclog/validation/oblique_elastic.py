"""Check 3b of `pyclog validate` (full run only): elastic oblique impacts under every tangential spring
(numerics.tangential_spring, docs/model.md "The tangential spring").

A sphere of Chung & Ooi's (2011) test 4 (aluminium oxide, R = 2.5 mm, mu = 0.092, 3.9 m/s) hits a rigid plane
(the same material RIGID times stiffer) with e = 1 at every incidence from 0 to 89 deg (from the normal), at
YADE's step t_H/500 and at t_H/4000. Measured per impact: e_t = v_t,after / v_t,before, the spin
omega R / v_t,before and the energy balance

    gain   = E_out / E_in - 1,  E = 1/2 m |v|^2 + 1/2 I omega^2
    gain_t = (1/2 m v_t,after^2 + 1/2 I omega^2 - 1/2 m v_t,before^2) / E_in   (the tangential part)

The normal force does not depend on the tangential state, so the normal part gain - gain_t =
(v_n,after^2 - v_n,before^2) / |V|^2 is the integrator's own (the same in every option, and that of the
head-on impact at the same v_n); gain_t is the spring's. An option offered as sound (SOUND) must have
gain_t <= ENERGY_TOL at every angle and step: no elastic impact leaves with more energy than it brought.
YADE's elastic run of the same impacts (data/yade/oblique_elastic.json, validation/yade/oblique_impact.py
with --e 1) is compared with the incremental option, YADE's own law."""

from __future__ import annotations

import math

import numpy as np

from pyclog.core.constants import SPHERE_INERTIA
from pyclog.core.impact import Impact
from pyclog.validation.chung_ooi import co_material
from pyclog.validation.common import Context, impacts_on, load_json, rows_of
from pyclog.validation.common import fmt as _fmt
from pyclog.validation.common import md_table as _table

SPRINGS = ("total", "incremental", "rescaled")  # numerics.tangential_spring
SOUND = ("rescaled",)  # the options offered as energy-consistent (docs/model.md)
MATERIAL, R, SPEED, MU = "aluminium_oxide", 2.5e-3, 3.9, 0.092
ANGLES = np.arange(0.0, 90.0)  # deg from the normal; 0: head-on, the integrator's normal error alone
STEPS = (500, 4000)  # steps per elastic Hertz duration at the full speed (500: YADE's, as check 3 test 4)
# float64: ~1e3 kicks, each rounding the velocity to 1.1e-16 relative, bound the tangential energy's
# rounding by ~1e-13 of E_in; 1e-12 leaves a factor 10. A spring that creates energy does so at 1e-7-1e-5
# (the total spring here), five orders above it.
ENERGY_TOL = 1e-12
YADE_TOL = 2e-2  # e_t and omega R/v_t0, absolute: the first-order step error of either code at t_H/500


def elastic_impacts(ctx: Context, spring: str, steps: float) -> dict:
    """Elastic impacts at every angle of ANGLES under the tangential spring `spring`, at t_H/steps (clamped
    normal force, as YADE's law). Returns lists by angle: e_n, e_t, omega_R (omega R / v_t0), gain, gain_t."""
    grain, wall = co_material(MATERIAL, 1.0, MU), co_material(MATERIAL, 1.0, MU, rigid=True)
    rad = np.radians(ANGLES)
    v_n, v_t = SPEED * np.cos(rad), SPEED * np.sin(rad)
    ims = [Impact("sw", grain, R, float(a), wall=wall, v_t=float(b)) for a, b in zip(v_n, v_t, strict=True)]
    t_h = Impact("sw", grain, R, SPEED, wall=wall).hertz()[0]
    res = impacts_on(ctx, ims, t_h / steps, "clamped", "calibrated", tangential_spring=spring)
    m = grain.density * 4.0 / 3.0 * math.pi * R**3
    inertia = SPHERE_INERTIA * m * R * R
    vn1 = np.array([r["v_n_after"] for r in res])
    vt1 = np.array([r["v_t_after"] for r in res])
    w1 = np.array([r["omega_after"] for r in res])
    e_in = 0.5 * m * SPEED**2
    gain_t = (0.5 * m * vt1**2 + 0.5 * inertia * w1**2 - 0.5 * m * v_t**2) / e_in
    gain = gain_t + (vn1**2 - v_n**2) / SPEED**2
    with np.errstate(divide="ignore", invalid="ignore"):
        e_t, omega_r = np.where(v_t > 0, vt1 / v_t, np.nan), np.where(v_t > 0, w1 * R / v_t, np.nan)
    return {"dt": t_h / steps, "steps": steps, "e_n": (vn1 / v_n).tolist(), "e_t": e_t.tolist(),
            "omega_R": omega_r.tolist(), "gain": gain.tolist(), "gain_t": gain_t.tolist()}


def check_oblique_elastic(ctx: Context) -> dict:
    out = {"angle": ANGLES.tolist(), "R": R, "speed": SPEED, "mu": MU, "material": MATERIAL, "runs": {}}
    for spring in SPRINGS:
        out["runs"][spring] = {str(s): elastic_impacts(ctx, spring, s) for s in STEPS}
    oblique = ANGLES >= 1
    worst = {spring: max(float(np.max(np.array(r["gain_t"])[oblique])) for r in out["runs"][spring].values())
             for spring in SPRINGS}
    for spring in SPRINGS:
        r = out["runs"][spring]
        at = {s: float(ANGLES[oblique][int(np.argmax(np.array(r[str(s)]["gain_t"])[oblique]))]) for s in STEPS}
        text = (f"the largest tangential energy gain over 1-89 deg, t_H/{STEPS[0]} and t_H/{STEPS[1]}: "
                + ", ".join(f"{float(np.max(np.array(r[str(s)]['gain_t'])[oblique])):+.2e} at {at[s]:g} deg (t_H/{s})"
                            for s in STEPS) + "; tolerance: float64 rounding of ~1e3 kicks")
        if spring in SOUND:
            ctx.add("3 Chung & Ooi", f"elastic oblique impacts, tangential_spring = {spring}: no energy gained",
                    worst[spring], ENERGY_TOL, text, 2 * int(oblique.sum()), "abs")
        else:
            ctx.add("3 Chung & Ooi", f"elastic oblique impacts, tangential_spring = {spring}: energy gained (shown)",
                    worst[spring], None, text + ("; not offered as energy-consistent" if worst[spring] <= ENERGY_TOL
                                                 else "; this spring creates energy (docs/model.md)"),
                    2 * int(oblique.sum()), "abs")
    ydata = load_json("oblique_elastic.json")
    rows = [r for r in rows_of(ydata["rows"]) if r["obstacle"] == "facet" and r["material"] == MATERIAL]
    yang = np.array([r["angle_deg"] for r in rows])
    yade = {"angle": yang.tolist(), "e_t": [r["e_t"] for r in rows],
            "omega_R": [r["omega_after"] * R / r["v_t0"] for r in rows],
            "gain": [((r["v_n_after"] ** 2 + r["v_t_after"] ** 2) + SPHERE_INERTIA * (R * r["omega_after"]) ** 2)
                     / SPEED**2 - 1 for r in rows]}
    out["yade_facet"] = yade
    inc = out["runs"]["incremental"][str(STEPS[0])]
    k = np.searchsorted(ANGLES, yang)
    dev = np.maximum(np.abs(np.array(inc["e_t"])[k] - yade["e_t"]), np.abs(np.array(inc["omega_R"])[k] - yade["omega_R"]))
    out["yade_vs_incremental"] = dev.tolist()
    ctx.add("3 Chung & Ooi", "elastic oblique impacts: tangential_spring = incremental vs YADE (facet), both at t_H/500",
            float(dev.max()), YADE_TOL, "e_t and omega R/v_t0, absolute, 1-89 deg: the same law (YADE's Mindlin "
            "spring, dF_t = -k_t du_t); YADE evaluates forces at the half-step velocities, pyclog at the predicted "
            "ones, a first-order step difference", 2 * len(rows), "abs")
    return out


def plot_oblique_elastic(res: dict, d) -> list[str]:
    from pyclog.validation.plots import _plt, _save

    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    ang = np.array(res["angle"])
    fine, coarse = str(STEPS[1]), str(STEPS[0])
    for c, spring in enumerate(SPRINGS):
        r = res["runs"][spring]
        ax[0].plot(ang, r[coarse]["e_t"], "-", color=f"C{c}", label=f"pyclog {spring}")
        ax[1].plot(ang, r[coarse]["omega_R"], "-", color=f"C{c}", label=f"pyclog {spring}")
        for s, ls in ((coarse, "-"), (fine, ":")):
            g = np.array(r[s]["gain_t"])
            ax[2].plot(ang[1:], g[1:], ls, color=f"C{c}", label=f"{spring}, t_H/{s}")
    y = res["yade_facet"]
    ax[0].plot(y["angle"], y["e_t"], "k.", ms=3, label="YADE (facet), t_H/500")
    ax[1].plot(y["angle"], y["omega_R"], "k.", ms=3, label="YADE (facet), t_H/500")
    crit = math.degrees(math.atan(3.5 * res["mu"] * 2.0))
    sl = ang >= crit
    t = np.tan(np.radians(ang[sl]))
    ax[0].plot(ang[sl], 1 - 2 * res["mu"] / t, "--", color="C3", lw=1, label="rigid-body sliding")
    ax[1].plot(ang[sl], 5 * res["mu"] / t, "--", color="C3", lw=1, label="rigid-body sliding")
    ax[0].set(xlabel="incidence from the normal (deg)", ylabel="e_t = v_t,after / v_t,before",
              title=f"elastic {res['material'].replace('_', ' ')} on a rigid plane")
    ax[1].set(xlabel="incidence from the normal (deg)", ylabel="omega R / v_t,before", title="rebound spin")
    ax[2].set_yscale("symlog", linthresh=1e-9)
    ax[2].axhline(0, color="k", lw=0.5)
    ax[2].set(xlabel="incidence from the normal (deg)", ylabel="tangential energy gained / E_in",
              title="energy balance (> 0: created)")
    for a in ax:
        a.legend()
    return [_save(plt, fig, d, "oblique_elastic.png")]


def report_lines(res: dict) -> list[str]:
    """The report's table: e_t, spin and tangential energy gain per option at a few angles (t_H/500)."""

    ang = res["angle"]
    coarse = str(STEPS[0])
    yade = dict(zip(res["yade_facet"]["angle"], zip(res["yade_facet"]["e_t"], res["yade_facet"]["omega_R"],
                                                     strict=True), strict=True))
    rows = []
    for a in (1, 2, 3, 5, 10, 20, 30, 45, 60, 89):
        k = ang.index(float(a))
        row = [a]
        for spring in SPRINGS:
            r = res["runs"][spring][coarse]
            row += [_fmt(r["e_t"][k]), _fmt(r["omega_R"][k]), _fmt(r["gain_t"][k])]
        y = yade.get(float(a))
        row += [_fmt(y[0]), _fmt(y[1])] if y else ["-", "-"]
        rows.append(row)
    head = ["angle (deg)"] + [f"{s} {q}" for s in SPRINGS for q in ("e_t", "omega R/v_t", "gain_t")] + [
        "YADE e_t", "YADE omega R/v_t"]
    return ["Elastic oblique impacts (e = 1), each tangential spring (numerics.tangential_spring) at t_H/500; gain_t is "
            "the tangential energy gained over the impact's energy (> 0: created by the spring):", "",
            _table(head, rows), ""]
