"""YADE reference for head-on binary impacts (no gravity, no friction effects):
measured restitution coefficient, contact duration and peak overlap.

Run (headless, under YADE's python):
    yade -n -x validation/yade/restitution.py data/yade/restitution.json [options]

Damping modes (all use Law2_ScGeom_MindlinPhys_Mindlin, whose total normal force is
clamped at zero, i.e. never attractive):
  paper       betan = betas = sqrt(5/6)|beta(e)|, beta(e) = ln e / sqrt(ln^2 e + pi^2):
              YADE's c_n = 2 betan sqrt(m* k_n,tangent) is then EXACTLY the paper's
              gamma_n = -2 sqrt(5/6) beta sqrt(2 Y* m* sqrt(R* delta)) (and c_s = gamma_t).
  en          Ip2_FrictMat_FrictMat_MindlinPhys(en=e): YADE 2023.02a maps e -> betan with
              Thornton et al. (2013) eq. (B6)/(B7) (a fit for the clamped Hertz law).
  calibrated  betan found here by bisection so that the sphere-sphere impact at
              --calib-speed, fine step, gives e to --calib-tol (YADE's "clamped +
              calibrated" reference).  beta_paper_equivalent = -betan/sqrt(5/6).

Geometries: sphere_sphere (two equal dynamic spheres, each moving at v/2 towards the
other: v is the relative normal speed), sphere_wall (utils.wall, fixed, with
Ig2_Wall_Sphere_ScGeom(hertzian=True): R* = R, m* = m; sphere speed v), optionally
sphere_wall_default (YADE's default wall: R* = R/2).

Time steps: "fine" = elastic Hertz duration t_H(v) / --steps-per-contact, and
"coarse" = --coarse-dt (5e-7 s, the paper's step) at several phases of the contact
start relative to the step grid.  The initial surface gap is g0 = (2 + phase) v dt, so
the first overlapping configuration has overlap (1 - phase) v dt.

Measured per run:
  e_measured        -(normal relative velocity after) / (before), both free-flight values
  contact_steps     number of steps whose force computation saw overlap >= 0
  force_steps       number of those steps with total normal force > 0
  duration_steps    contact_steps * dt
  duration_free_flight  t_out - t_in, with t_in = g0/v and t_out the zero of the
                    post-impact free-flight gap (exact for leapfrog free flight)
  peak_overlap      max overlap over the step samples
"""
import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))
import yade_common as yc  # noqa: E402
from yade import O, utils  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("out")
p.add_argument("--d", type=float, default=1e-3)
p.add_argument("--rho", type=float, default=2500.0)
p.add_argument("--E", type=float, default=70e9)
p.add_argument("--nu", type=float, default=0.25)
p.add_argument("--mu", type=float, default=0.2)
p.add_argument("--e-list", default="0.1,0.3,0.5,0.8,0.95")
p.add_argument("--speeds", default="0.01,0.1,1,5")
p.add_argument("--geoms", default="sphere_sphere,sphere_wall")
p.add_argument("--modes", default="paper,en,calibrated")
p.add_argument("--steps-per-contact", type=float, default=200.0)
p.add_argument("--coarse-dt", type=float, default=5e-7)
p.add_argument("--coarse-phases", default="0.1,0.35,0.6,0.85")
p.add_argument("--fine-phase", type=float, default=0.5)
p.add_argument("--calib-speed", type=float, default=1.0)
p.add_argument("--calib-steps-per-contact", type=float, default=10000.0)
p.add_argument("--conv-spc", default="5,10,25,50,100,200,400,800,1600,3200",
               help="steps per contact of the step-convergence series (sphere_sphere, v=calib-speed)")
p.add_argument("--conv-e", default="0.3,0.8")
p.add_argument("--calib-tol", type=float, default=1e-7)
args = p.parse_args(sys.argv[1:])

t_start = time.time()
R = 0.5 * args.d
m = yc.sphere_mass(R, args.rho)
Ystar, Gstar = yc.model_moduli(args.E, args.nu)
mat = lambda: yc.make_material(args.E, args.nu, args.rho, args.mu)  # noqa: E731


def model_R_m(geom):
    if geom.startswith("sphere_sphere"):
        return 0.5 * R, 0.5 * m
    return R, m


def impact(geom, ip2, v, dt, phase, max_factor=50):
    """one head-on impact; returns a dict of measured quantities."""
    Rs, ms = model_R_m(geom)
    tH = yc.hertz_duration(Ystar, Rs, ms, v)
    kind = yc.build_scene(geom, mat(), ip2, dt)
    g0 = (2.0 + phase) * v * dt
    if kind == "sphere":
        a = O.bodies.append(utils.sphere((0, 0, 0), R, material="grain"))
        b = O.bodies.append(utils.sphere((2 * R + g0, 0, 0), R, material="grain"))
        O.bodies[a].state.vel = (0.5 * v, 0, 0)
        O.bodies[b].state.vel = (-0.5 * v, 0, 0)

        def gap():
            return (O.bodies[b].state.pos - O.bodies[a].state.pos).norm() - 2 * R

        def vsep():
            return (O.bodies[b].state.vel - O.bodies[a].state.vel)[0]
    else:
        yc.add_obstacle(kind, R)
        s = O.bodies.append(utils.sphere((0, 0, R + g0), R, material="grain"))
        O.bodies[s].state.vel = (0, 0, -v)

        def gap():
            return O.bodies[s].state.pos[2] - R

        def vsep():
            return O.bodies[s].state.vel[2]

    contact_steps = force_steps = 0
    peak = 0.0
    fmax = 0.0
    started = ended = False
    betan_used = float("nan")
    first_overlap = None
    nmax = int(max_factor * (tH / dt) + 20)
    for _ in range(nmax):
        O.step()
        i = yc.the_interaction()
        if i is not None:
            pen = i.geom.penetrationDepth
            if pen >= 0.0:
                if not started:
                    first_overlap = pen
                    betan_used = i.phys.betan
                started = True
                contact_steps += 1
                fn = i.phys.normalForce.dot(i.geom.normal)
                if fn > 0.0:
                    force_steps += 1
                fmax = max(fmax, fn)
                peak = max(peak, pen)
        elif started:
            ended = True
            break
    # a few more free-flight steps, so that the gap is clearly positive
    for _ in range(2):
        O.step()
    K = O.iter
    vout = vsep()
    gK = gap()
    t_in = g0 / v
    t_out = K * dt - gK / vout if vout > 0 else float("nan")
    return {
        "e_measured": vout / v if ended else float("nan"),
        "ended": ended,
        "contact_steps": contact_steps,
        "force_steps": force_steps,
        "duration_steps": contact_steps * dt,
        "duration_free_flight": t_out - t_in,
        "peak_overlap": peak,
        "peak_force": fmax,
        "first_overlap": first_overlap,
        "hertz_duration": tH,
        "hertz_peak_overlap": yc.hertz_peak_overlap(Ystar, Rs, ms, v),
        "betan_used": betan_used,
    }


def fine_dt(geom, v, spc):
    Rs, ms = model_R_m(geom)
    return yc.hertz_duration(Ystar, Rs, ms, v) / spc


def calibrate(e):
    """betan such that the YADE sphere-sphere impact gives e (bisection)."""
    v = args.calib_speed
    dt = fine_dt("sphere_sphere", v, args.calib_steps_per_contact)

    def e_of(bn):
        if bn == 0.0:
            return 1.0
        return impact("sphere_sphere", yc.make_ip2("betan", betan=bn, betas=bn), v, dt, args.fine_phase)["e_measured"]

    lo, hi = 0.0, 0.5
    while e_of(hi) > e:
        lo, hi = hi, 2 * hi
        if hi > 100:
            raise RuntimeError(f"calibration failed for e={e:g}")
    n = 0
    while hi - lo > 1e-12 and n < 80:
        mid = 0.5 * (lo + hi)
        em = e_of(mid)
        if abs(em - e) < args.calib_tol:
            lo = hi = mid
            break
        if em > e:
            lo = mid
        else:
            hi = mid
        n += 1
    bn = 0.5 * (lo + hi)
    return bn, e_of(bn), n


elist = [float(x) for x in args.e_list.split(",")]
speeds = [float(x) for x in args.speeds.split(",")]
geoms = args.geoms.split(",")
modes = args.modes.split(",")
phases = [float(x) for x in args.coarse_phases.split(",")]

calib = {}
if "calibrated" in modes:
    for e in elist:
        bn, em, n = calibrate(e)
        calib[e] = bn
        r_en = impact("sphere_sphere", yc.make_ip2("en", e), args.calib_speed,
                      fine_dt("sphere_sphere", args.calib_speed, args.calib_steps_per_contact), args.fine_phase)
        calib_row = {"e": e, "betan": bn, "e_check": em, "bisection_steps": n,
                     "betan_yade_en_mode": r_en["betan_used"], "e_yade_en_mode": r_en["e_measured"],
                     "beta_paper_equivalent": -bn / yc.SQRT_5_6,
                     "beta_paper_formula": yc.beta_paper(e),
                     "betan_paper_mode": yc.SQRT_5_6 * abs(yc.beta_paper(e))}
        calib[("row", e)] = calib_row

rows = []
for mode in modes:
    for geom in geoms:
        for e in elist:
            if mode == "paper":
                ip2f = lambda e=e: yc.make_ip2("betan", e)  # noqa: E731
            elif mode == "en":
                ip2f = lambda e=e: yc.make_ip2("en", e)  # noqa: E731
            else:
                ip2f = lambda e=e: yc.make_ip2("betan", betan=calib[e], betas=calib[e])  # noqa: E731
            for v in speeds:
                runs = [("fine", fine_dt(geom, v, args.steps_per_contact), args.fine_phase)]
                runs += [("coarse", args.coarse_dt, ph) for ph in phases]
                for kind_dt, dt, ph in runs:
                    r = impact(geom, ip2f(), v, dt, ph)
                    row = {"mode": mode, "geom": geom, "e_target": e, "v": v, "dt_kind": kind_dt,
                           "dt": dt, "phase": ph}
                    row.update(r)
                    rows.append(row)

conv = []
for e in [float(x) for x in args.conv_e.split(",")]:
    for mode in modes:
        if mode == "paper":
            ip2f = lambda e=e: yc.make_ip2("betan", e)  # noqa: E731
        elif mode == "en":
            ip2f = lambda e=e: yc.make_ip2("en", e)  # noqa: E731
        else:
            if e not in calib:
                continue
            ip2f = lambda e=e: yc.make_ip2("betan", betan=calib[e], betas=calib[e])  # noqa: E731
        for spc in [float(x) for x in args.conv_spc.split(",")]:
            dt = fine_dt("sphere_sphere", args.calib_speed, spc)
            r = impact("sphere_sphere", ip2f(), args.calib_speed, dt, args.fine_phase)
            row = {"mode": mode, "geom": "sphere_sphere", "e_target": e, "v": args.calib_speed,
                   "steps_per_hertz_duration": spc, "dt": dt, "phase": args.fine_phase}
            row.update(r)
            conv.append(row)

out = {
    "what": "YADE head-on impacts: restitution, contact duration, peak overlap",
    "parameters": {
        "d": args.d, "R": R, "rho": args.rho, "E": args.E, "nu": args.nu, "mu": args.mu,
        "mass": m, "Ystar": Ystar, "Gstar": Gstar, "e_list": elist, "speeds": speeds,
        "geoms": geoms, "modes": modes, "steps_per_contact": args.steps_per_contact,
        "coarse_dt": args.coarse_dt, "coarse_phases": phases, "fine_phase": args.fine_phase,
        "initial_gap": "(2 + phase) * v * dt", "gravity": [0, 0, 0],
        "NewtonIntegrator.damping": 0.0, "calib_speed": args.calib_speed,
        "calib_steps_per_contact": args.calib_steps_per_contact, "calib_tol": args.calib_tol,
    },
    "calibration": [calib[("row", e)] for e in elist] if calib else [],
    "rows": yc.table(rows),
    "step_convergence": yc.table(conv),
}
out["runtime_s"] = time.time() - t_start
out["yade"] = yc.yade_info()
yc.write_json(args.out, out, sig=8)
print("wrote", args.out, "rows", len(rows), "in {:.2f} s".format(out["runtime_s"]))
