"""YADE reference for the contact law, read directly from the interaction physics.

Run (headless, under YADE's python):
    yade -n -x validation/yade/normal_force.py data/yade/normal_force.json [options]

Sections of the output JSON:
  elastic     normal force vs overlap (delta/R over four decades) for every obstacle
              type (sphere-sphere, utils.wall default/hertzian, facet default/hertzian, box)
  damping     total normal force, YADE's normalViscous, and the tangential viscous force
              at imposed approach/separation speeds on a FRESH contact (one step)
  tangential  tangential force vs tangential displacement at fixed overlap, loaded past
              the Coulomb limit, reversed, reloaded (sphere-sphere and sphere-wall)
  overlap_change  tangential force when the overlap changes at fixed tangential
              displacement (incremental YADE spring vs total docs/model.md spring)
  lever_arm   |torque| / |shear force| on the sphere for every obstacle type

How: bodies are placed at an imposed overlap with imposed velocities, O.step() is
called once (or a few hundred times for the tangential paths), and the values YADE
computed in that step are read from i.phys / i.geom / O.forces.  YADE computes the
forces of a step from the positions and velocities at the start of that step, before
NewtonIntegrator moves anything, so the values read correspond exactly to the imposed
state.
"""
import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))
import yade_common as yc  # noqa: E402
from yade import O, utils  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("out")
p.add_argument("--d", type=float, default=1e-3, help="grain diameter [m]")
p.add_argument("--rho", type=float, default=2500.0)
p.add_argument("--E", type=float, default=70e9)
p.add_argument("--nu", type=float, default=0.25)
p.add_argument("--mu", type=float, default=0.2)
p.add_argument("--e", type=float, default=0.8)
p.add_argument("--dmin", type=float, default=1e-6, help="smallest delta/R")
p.add_argument("--dmax", type=float, default=1e-2, help="largest delta/R")
p.add_argument("--per-decade", type=int, default=4)
p.add_argument("--damp-overlaps", default="1e-5,1e-4,1e-3", help="delta/R list for the damping section")
p.add_argument("--speeds", default="0.01,0.1,1,5", help="relative normal speeds [m/s]")
p.add_argument("--tang-overlap", type=float, default=1e-3, help="delta/R of the tangential test")
p.add_argument("--tang-steps", type=int, default=100, help="steps per u_c of tangential displacement")
p.add_argument("--tang-record", type=int, default=10, help="record every N steps")
p.add_argument("--dt", type=float, default=1e-9, help="step of the one-step measurements [s]")
p.add_argument("--digits", type=int, default=17,
               help="significant digits of the floats written (17: every double round-trips exactly)")
args = p.parse_args(sys.argv[1:])

t_start = time.time()
R = 0.5 * args.d
m = yc.sphere_mass(R, args.rho)
Ystar, Gstar = yc.model_moduli(args.E, args.nu)
beta = yc.beta_paper(args.e)
mat = lambda: yc.make_material(args.E, args.nu, args.rho, args.mu)  # noqa: E731


def model_R_m(kind):
    """docs/model.md effective radius and mass: a wall is a sphere of infinite R and m."""
    if kind == "sphere":
        return 0.5 * R, 0.5 * m
    return R, m


def place(geom, delta, vrel_n=0.0, vt=0.0, fixed=False, ip2=None, dt=None, spin=0.0):
    """Build a scene with overlap delta.  vrel_n > 0 means approaching.
    Sphere-sphere: spheres #0 at origin and #1 on +x.  Obstacles: plane z=0, sphere above.
    Returns (kind, id_sphere, id_other)."""
    kind = yc.build_scene(geom, mat(), ip2 or yc.make_ip2("none"), dt or args.dt)
    if kind == "sphere":
        a = O.bodies.append(utils.sphere((0, 0, 0), R, material="grain", fixed=fixed))
        b = O.bodies.append(utils.sphere((2 * R - delta, 0, 0), R, material="grain", fixed=fixed))
        O.bodies[a].state.vel = (0.5 * vrel_n, 0.0, -0.5 * vt)
        O.bodies[b].state.vel = (-0.5 * vrel_n, 0.0, 0.5 * vt)
        O.bodies[b].state.angVel = (0.0, spin, 0.0)
        return kind, b, a
    w = yc.add_obstacle(kind, R)
    s = O.bodies.append(utils.sphere((0, 0, R - delta), R, material="grain", fixed=fixed))
    O.bodies[s].state.vel = (vt, 0.0, -vrel_n)
    O.bodies[s].state.angVel = (0.0, spin, 0.0)
    return kind, s, w


def read(i, sid):
    ph, g = i.phys, i.geom
    return {
        "penetrationDepth": float(g.penetrationDepth),
        "normal": yc.vec(g.normal),
        "refR1": float(g.refR1),
        "refR2": float(g.refR2),
        "normalForce": yc.vec(ph.normalForce),
        "normalForce_dot_n": float(ph.normalForce.dot(g.normal)),
        "normalViscous": yc.vec(ph.normalViscous),
        "shearForce": yc.vec(ph.shearForce),
        "shearElastic": yc.vec(ph.shearElastic),
        "shearViscous": yc.vec(ph.shearViscous),
        "usTotal": yc.vec(ph.usTotal),
        "kno": float(ph.kno),
        "kso": float(ph.kso),
        "kn_tangent": float(ph.kn),
        "ks": float(ph.ks),
        "betan": float(ph.betan),
        "betas": float(ph.betas),
        "tanPhi": float(ph.tangensOfFrictionAngle),
        "isSliding": bool(ph.isSliding),
        "contactPoint_minus_sphere_center": yc.vec(g.contactPoint - O.bodies[sid].state.pos),
        "torque_on_sphere": yc.vec(O.forces.t(sid)),
        "force_on_sphere": yc.vec(O.forces.f(sid)),
    }


def logspace(a, b, per_decade):
    la, lb = math.log10(a), math.log10(b)
    n = int(round((lb - la) * per_decade))
    return [10 ** (la + (lb - la) * k / n) for k in range(n + 1)]


out = {
    "what": "YADE Hertz-Mindlin reference: forces read from i.phys after imposing positions/velocities",
    "parameters": {
        "d": args.d, "R": R, "rho": args.rho, "E": args.E, "nu": args.nu, "mu": args.mu, "e": args.e,
        "frictionAngle_rad": math.atan(args.mu), "mass": m, "dt_one_step": args.dt,
        "dmin_over_R": args.dmin, "dmax_over_R": args.dmax, "per_decade": args.per_decade,
        "damp_overlaps_over_R": args.damp_overlaps, "speeds": args.speeds,
        "tang_overlap_over_R": args.tang_overlap, "tang_steps_per_uc": args.tang_steps,
    },
    "model_md": {"Ystar": Ystar, "Gstar": Gstar, "beta_paper": beta,
                 "yade_betan_equivalent": yc.SQRT_5_6 * abs(beta)},
    "conventions": (
        "YADE: normal n points from body 1 to body 2; i.phys.normalForce and shearForce are the "
        "forces on body 2 (body 1 gets the opposite). Sphere-sphere: body 1 = sphere at origin, "
        "body 2 = sphere at +x. Obstacles: body 1 = obstacle (surface z=0), body 2 = sphere. "
        "usTotal = -(accumulated tangential displacement of body 2 relative to body 1)."),
}

# ---------------------------------------------------------------- elastic
elastic = {}
for geom in ["sphere_sphere", "sphere_wall", "sphere_wall_default", "sphere_facet",
             "sphere_facet_default", "sphere_box"]:
    rows = []
    for dr in logspace(args.dmin, args.dmax, args.per_decade):
        delta = dr * R
        kind, sid, oid = place(geom, delta, fixed=False)
        O.step()
        i = yc.the_interaction()
        Rs, ms = model_R_m(kind)
        Fmodel = yc.model_kn(Ystar, Rs, delta) * delta
        r = read(i, sid)
        Fy = r["normalForce_dot_n"]
        rows.append({
            "delta_over_R": dr, "delta_imposed": delta, "penetrationDepth": r["penetrationDepth"],
            "Fn_yade": Fy, "Fn_model": Fmodel, "ratio_yade_over_model": Fy / Fmodel,
            "Rstar_yade_implied": (Fy / (4.0 / 3.0 * Ystar * r["penetrationDepth"] ** 1.5)) ** 2,
            "Rstar_model": Rs, "refR1": r["refR1"], "refR2": r["refR2"],
            "kno": r["kno"], "kso": r["kso"], "ks_yade": r["ks"],
            "kt_model": yc.model_kt(Gstar, Rs, delta),
        })
    elastic[geom] = rows
out["elastic"] = elastic

# ---------------------------------------------------------------- damping
speeds = [float(s) for s in args.speeds.split(",")]
damping = {}
for mode in ["en", "betan"]:
    for geom in ["sphere_sphere", "sphere_wall"]:
        rows = []
        for dr in [float(x) for x in args.damp_overlaps.split(",")]:
            delta = dr * R
            for v in sorted(speeds + [-s for s in speeds]):
                kind, sid, oid = place(geom, delta, vrel_n=v, fixed=False, ip2=yc.make_ip2(mode, args.e))
                O.step()
                i = yc.the_interaction()
                r = read(i, sid)
                Rs, ms = model_R_m(kind)
                Fel = yc.model_kn(Ystar, Rs, delta) * delta
                gn = yc.model_gamma_n(beta, Ystar, ms, Rs, delta)
                Fatt = Fel + gn * v
                rows.append({
                    "delta_over_R": dr, "v_approach": v,
                    "Fn_total_yade": r["normalForce_dot_n"],
                    "normalViscous_dot_n_yade": float(
                        sum(a * b for a, b in zip(r["normalViscous"], r["normal"], strict=True))),
                    "Fn_elastic_model": Fel, "gamma_n_model": gn, "Fn_damp_model": gn * v,
                    "Fn_total_model_attractive": Fatt, "Fn_total_model_clamped": max(Fatt, 0.0),
                    "betan": r["betan"], "betas": r["betas"],
                })
        damping[f"{mode}/{geom}"] = rows
    # tangential viscous force on a fresh contact (shear elastic part = ks*vt*dt, tiny)
    for geom in ["sphere_sphere", "sphere_wall"]:
        rows = []
        delta = args.tang_overlap * R
        for vt in speeds:
            kind, sid, oid = place(geom, delta, vt=vt, fixed=False, ip2=yc.make_ip2(mode, args.e))
            O.step()
            i = yc.the_interaction()
            r = read(i, sid)
            Rs, ms = model_R_m(kind)
            Fn = abs(r["normalForce_dot_n"])
            rows.append({
                "delta_over_R": args.tang_overlap, "v_t_rel": vt,
                "shearForce_norm": math.sqrt(sum(c * c for c in r["shearForce"])),
                "shearViscous_norm": math.sqrt(sum(c * c for c in r["shearViscous"])),
                "shearElastic_norm": math.sqrt(sum(c * c for c in r["shearElastic"])),
                "mu_Fn": args.mu * Fn, "isSliding": r["isSliding"],
                "gamma_t_model": yc.model_gamma_t(beta, Gstar, ms, Rs, delta),
                "gamma_n_model": yc.model_gamma_n(beta, Ystar, ms, Rs, delta),
                "Ft_damp_model": yc.model_gamma_t(beta, Gstar, ms, Rs, delta) * vt,
            })
        damping[f"tangential_{mode}/{geom}"] = rows
out["damping"] = damping


# ---------------------------------------------------------------- tangential path
def tangential_path(geom, dr):
    """Fixed overlap; tangential displacement 0 -> +3uc -> -3uc -> +3uc, no damping.
    sphere_sphere: both spheres fixed, sphere #0 spins about y (positions never change).
    sphere_wall:   sphere fixed (prescribed velocity) slides along x parallel to the wall."""
    delta = dr * R
    kind, sid, oid = place(geom, delta, fixed=True, dt=args.dt)
    Rs, ms = model_R_m(kind)
    Fn = yc.model_kn(Ystar, Rs, delta) * delta
    uc = args.mu * Fn / yc.model_kt(Gstar, Rs, delta)
    du = uc / args.tang_steps
    vt = du / args.dt
    arm = R - 0.5 * delta  # sphere-sphere contact point with avoidGranularRatcheting=False
    rows = []
    legs = [(+1, 3), (-1, 6), (+1, 6)]
    u_model = 0.0
    for sign, n_uc in legs:
        if kind == "sphere":
            O.bodies[oid].state.angVel = (0.0, sign * vt / arm, 0.0)  # contact point of #0 moves -z*sign
        else:
            O.bodies[sid].state.vel = (sign * vt, 0.0, 0.0)
        for k in range(n_uc * args.tang_steps):
            O.step()
            u_model += sign * du
            # docs/model.md: u_t truncated so that k_t |u_t| <= mu Fn
            u_model = max(-uc, min(uc, u_model))
            if k % args.tang_record == args.tang_record - 1:
                i = yc.the_interaction()
                r = read(i, sid)
                sF = r["shearForce"]
                ax = 2 if kind == "sphere" else 0  # displacement direction of body 2 rel. body 1
                rows.append({
                    "u_t_yade": -r["usTotal"][ax], "Ft_yade": sF[ax], "Fn_yade": r["normalForce_dot_n"],
                    "isSliding": r["isSliding"], "Ft_model": -yc.model_kt(Gstar, Rs, delta) * u_model,
                    "torque_norm_on_sphere": math.sqrt(sum(c * c for c in r["torque_on_sphere"])),
                    "penetrationDepth": r["penetrationDepth"],
                })
    return {"delta_over_R": dr, "u_c_model": uc, "du_per_step": du, "v_t": vt, "Fn_model": Fn,
            "mu_Fn_model": args.mu * Fn, "kt_model": yc.model_kt(Gstar, Rs, delta),
            "legs": "0 -> +3u_c -> -3u_c -> +3u_c", "rows": yc.table(rows)}


out["tangential"] = {g: tangential_path(g, args.tang_overlap) for g in ["sphere_sphere", "sphere_wall"]}


# ---------------------------------------------------------------- overlap change
def overlap_change(dr1=1e-3, dr2=2e-3, dr3=0.7e-3, u_frac=0.5, nsteps=200):
    """sphere_wall, no damping: tangential displacement u0 = u_frac*u_c(dr1) at dr1, then
    normal motion only to dr2, then to dr3.  docs/model.md: F_t = k_t(delta) u_t (total);
    YADE: F_t changes only by ks*du_t (incremental), so it keeps its value."""
    geom = "sphere_wall"
    kind, sid, oid = place(geom, dr1 * R, fixed=True)
    Rs, ms = model_R_m(kind)
    kt = lambda dl: yc.model_kt(Gstar, Rs, dl)  # noqa: E731
    Fn = lambda dl: yc.model_kn(Ystar, Rs, dl) * dl  # noqa: E731
    u0 = u_frac * args.mu * Fn(dr1 * R) / kt(dr1 * R)
    rows = []

    def rec(phase):
        i = yc.the_interaction()
        r = read(i, sid)
        d = r["penetrationDepth"]
        rows.append({"phase": phase, "delta_over_R": d / R, "u_t_yade": -r["usTotal"][0],
                     "Ft_yade": r["shearForce"][0], "Fn_yade": r["normalForce_dot_n"],
                     "Ft_model_total_spring": -kt(d) * u0, "mu_Fn_model": args.mu * Fn(d),
                     "isSliding": r["isSliding"]})

    O.bodies[sid].state.vel = (u0 / (nsteps * args.dt), 0, 0)
    for _ in range(nsteps):
        O.step()
    O.bodies[sid].state.vel = (0, 0, 0)
    O.step()
    rec("after tangential loading")
    for phase, dr in [("overlap increased", dr2), ("overlap decreased", dr3)]:
        cur = yc.the_interaction().geom.penetrationDepth
        O.bodies[sid].state.vel = (0, 0, -(dr * R - cur) / (nsteps * args.dt))
        for _ in range(nsteps):
            O.step()
        O.bodies[sid].state.vel = (0, 0, 0)
        O.step()
        rec(phase)
    return {"u0": u0, "dr1": dr1, "dr2": dr2, "dr3": dr3, "rows": rows}


out["overlap_change"] = overlap_change()

# ---------------------------------------------------------------- lever arm
lever = {}
for geom in ["sphere_sphere", "sphere_sphere_ratchet", "sphere_wall", "sphere_wall_default",
             "sphere_facet", "sphere_box"]:
    rows = []
    for dr in [1e-3, 1e-2]:
        delta = dr * R
        kind, sid, oid = place(geom, delta, vt=1e-3, fixed=False)
        O.step()
        i = yc.the_interaction()
        r = read(i, sid)
        T = math.sqrt(sum(c * c for c in r["torque_on_sphere"]))
        Fs = math.sqrt(sum(c * c for c in r["shearForce"]))
        cp = math.sqrt(sum(c * c for c in r["contactPoint_minus_sphere_center"]))
        row = {"delta_over_R": dr, "torque_arm_over_R": T / Fs / R, "contact_point_dist_over_R": cp / R,
               "translation_shear_increment_over_vt_dt": math.sqrt(
                   sum(c * c for c in r["usTotal"])) / (1e-3 * args.dt)}
        # kinematic arm: the sphere spins (omega about y), nothing translates
        omega = 10.0
        kind, sid, oid = place(geom, delta, spin=omega, fixed=True)
        O.step()
        r = read(yc.the_interaction(), sid)
        row["spin_shear_increment_over_omega_dt_R"] = math.sqrt(
            sum(c * c for c in r["usTotal"])) / (omega * args.dt * R)
        rows.append(row)
    lever[geom] = rows
out["lever_arm"] = lever

out["runtime_s"] = time.time() - t_start
out["yade"] = yc.yade_info()
yc.write_json(args.out, out, sig=args.digits)
print("wrote", args.out, "in {:.2f} s".format(out["runtime_s"]))
