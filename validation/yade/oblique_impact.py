"""YADE reference for Chung & Ooi (2011) test 4: oblique impact of a sphere with a rigid plane at a
constant resultant speed (3.9 m/s) and varying incident angle (measured from the plane's normal).

Run (headless, under YADE's python), from the repository root:
    yade -n -j1 -x validation/yade/oblique_impact.py data/yade/oblique_impact.json

Materials (Chung & Ooi's, as used by YADE's own benchmark scripts of that paper): aluminium oxide
(E = 380 GPa, nu = 0.23, rho = 4000 kg/m^3) and aluminium alloy (E = 70 GPa, nu = 0.33,
rho = 2700 kg/m^3), R = 2.5 mm, mu = 0.092, e = 0.98. The plane is "rigid": the same material with
a Young's modulus --rigid (1e6) times larger (pyclog's side uses the same wall material).

Contact law: as in validation/README.md, the best match to pyclog's normal_force = "clamped" with
damping_map = "calibrated": Ip2_FrictMat_FrictMat_MindlinPhys(betan = betas = sqrt(5/6)|beta|)
with beta = pyclog.core.materials.beta_calibrated(e, clamped=True) (imported from the repository; it is
pure python + scipy), Law2_ScGeom_MindlinPhys_Mindlin, NewtonIntegrator(damping=0), no gravity.
Two obstacles:
  facet  utils.facet + Ig2_Facet_Sphere_ScGeom(hertzian=True): R* = R(1 - 1e-8), contact point at
         R - delta/2 from the centre (spin arm and torque arm), as pyclog's walls;
  wall   utils.wall + Ig2_Wall_Sphere_ScGeom(hertzian=True, noRatch=True): spin arm R, torque arm
         R - delta (README item 6 and 8).
Step: the elastic Hertz duration at the full 3.9 m/s normal speed divided by --steps (500); the
initial gap is 2.5 v_n dt (phase 0.5 of validation/yade/restitution.py).

Per impact: e_n = v_n,after / v_n,before, e_t = v_t,after / v_t,before (centre velocities), the spin
omega_y after, the contact-point tangential velocity after (v_t - R omega), contact steps, and the
largest overlap. Analytic expectations are not computed here (pyclog.validate does that).
"""
import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))
REPO = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(sys.argv[0])), "..", ".."))
sys.path.insert(0, REPO)
import yade_common as yc  # noqa: E402
from yade import O, utils  # noqa: E402
from yade.wrapper import (  # noqa: E402
    Bo1_Facet_Aabb,
    Bo1_Sphere_Aabb,
    Bo1_Wall_Aabb,
    ForceResetter,
    FrictMat,
    Ig2_Facet_Sphere_ScGeom,
    Ig2_Wall_Sphere_ScGeom,
    InsertionSortCollider,
    InteractionLoop,
    Ip2_FrictMat_FrictMat_MindlinPhys,
    Law2_ScGeom_MindlinPhys_Mindlin,
    NewtonIntegrator,
)

from pyclog.core import materials as pmat  # noqa: E402

MATERIALS = {
    "aluminium_oxide": {"E": 3.8e11, "nu": 0.23, "rho": 4000.0},
    "aluminium_alloy": {"E": 7.0e10, "nu": 0.33, "rho": 2700.0},
}

p = argparse.ArgumentParser()
p.add_argument("out")
p.add_argument("--R", type=float, default=2.5e-3)
p.add_argument("--speed", type=float, default=3.9, help="resultant impact speed [m/s]")
p.add_argument("--mu", type=float, default=0.092)
p.add_argument("--e", type=float, default=0.98)
p.add_argument("--rigid", type=float, default=1e6, help="Young's modulus of the plane / the sphere's")
p.add_argument("--angles", default="1,2,3,5,7.5,10,12.5,15,17.5,20,25,30,35,40,45,50,60,70,80,85",
               help="incident angles from the normal [deg]")
p.add_argument("--steps", type=float, default=500.0, help="steps per elastic Hertz duration at the full speed")
p.add_argument("--materials", default="aluminium_oxide,aluminium_alloy")
args = p.parse_args(sys.argv[1:])

t_start = time.time()
R = args.R
beta = pmat.beta_calibrated(args.e, True)
betan = yc.SQRT_5_6 * abs(beta)
angles = [float(a) for a in args.angles.split(",")]


def pair_moduli(E, nu, Ew):
    """Y*, G* of docs/model.md for a sphere (E, nu) on a plane (Ew, nu)."""
    ystar = 1.0 / ((1 - nu ** 2) / E + (1 - nu ** 2) / Ew)
    gstar = 1.0 / (2 * (2 - nu) * (1 + nu) / E + 2 * (2 - nu) * (1 + nu) / Ew)
    return ystar, gstar


def impact(obstacle, M, angle, dt):
    O.reset()
    sm = FrictMat(young=M["E"], poisson=M["nu"], density=M["rho"], frictionAngle=math.atan(args.mu), label="sphere")
    wm = FrictMat(young=M["E"] * args.rigid, poisson=M["nu"], density=M["rho"], frictionAngle=math.atan(args.mu),
                  label="plane")
    O.materials.append(sm)
    O.materials.append(wm)
    if obstacle == "facet":
        ig2 = Ig2_Facet_Sphere_ScGeom(hertzian=True)
        L = 20 * R
        O.bodies.append(utils.facet([(-L, -L, 0.0), (L, -L, 0.0), (0.0, L, 0.0)], fixed=True, material="plane"))
    else:
        ig2 = Ig2_Wall_Sphere_ScGeom(hertzian=True, noRatch=True)
        O.bodies.append(utils.wall(0.0, axis=2, sense=0, material="plane"))
    vn = args.speed * math.cos(math.radians(angle))
    vt = args.speed * math.sin(math.radians(angle))
    g0 = 2.5 * vn * dt
    s = O.bodies.append(utils.sphere((0, 0, R + g0), R, material="sphere"))
    O.bodies[s].state.vel = (vt, 0, -vn)
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Facet_Aabb(), Bo1_Wall_Aabb()]),
        InteractionLoop([ig2], [Ip2_FrictMat_FrictMat_MindlinPhys(betan=betan, betas=betan)],
                        [Law2_ScGeom_MindlinPhys_Mindlin()]),
        NewtonIntegrator(damping=0.0, gravity=(0, 0, 0)),
    ]
    O.dt = dt
    started = ended = False
    steps = 0
    peak = 0.0
    sliding_steps = 0
    for _ in range(200000):
        O.step()
        i = yc.the_interaction()
        if i is not None and i.geom.penetrationDepth >= 0:
            started = True
            steps += 1
            peak = max(peak, i.geom.penetrationDepth)
            sliding_steps += int(bool(i.phys.isSliding))
        elif started:
            ended = True
            break
    for _ in range(2):
        O.step()
    st = O.bodies[s].state
    v_after, w_after = st.vel, st.angVel
    return {
        "obstacle": obstacle, "angle_deg": angle, "v_n0": vn, "v_t0": vt, "dt": dt, "ended": ended,
        "v_n_after": float(v_after[2]), "v_t_after": float(v_after[0]), "omega_after": float(w_after[1]),
        "e_n": float(v_after[2]) / vn, "e_t": float(v_after[0]) / vt if vt > 0 else float("nan"),
        "v_cp_after": float(v_after[0]) - R * float(w_after[1]),
        "contact_steps": steps, "sliding_steps": sliding_steps, "peak_overlap": peak,
    }


rows = []
params = {}
for name in args.materials.split(","):
    M = MATERIALS[name]
    ystar, gstar = pair_moduli(M["E"], M["nu"], M["E"] * args.rigid)
    m = yc.sphere_mass(R, M["rho"])
    tH = yc.hertz_duration(ystar, R, m, args.speed)
    dt = tH / args.steps
    params[name] = {**M, "Ystar": ystar, "Gstar": gstar, "mass": m, "hertz_duration_full_speed": tH, "dt": dt}
    for obstacle in ("facet", "wall"):
        for a in angles:
            r = impact(obstacle, M, a, dt)
            r["material"] = name
            rows.append(r)

out = {
    "what": "YADE oblique impacts of a sphere on a rigid plane (Chung & Ooi 2011 test 4)",
    "parameters": {"R": R, "speed": args.speed, "mu": args.mu, "e": args.e, "rigid_factor": args.rigid,
                   "beta_calibrated": beta, "betan": betan, "angles_deg": angles, "steps_per_hertz_duration": args.steps,
                   "initial_gap": "2.5 * v_n * dt", "gravity": [0, 0, 0], "materials": params},
    "rows": yc.table(rows),
}
out["runtime_s"] = time.time() - t_start
out["yade"] = yc.yade_info()
yc.write_json(args.out, out, sig=12)
print("wrote", args.out, len(rows), "impacts in {:.2f} s".format(out["runtime_s"]))
