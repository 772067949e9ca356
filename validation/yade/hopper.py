"""YADE reference for the avalanche histogram: the same small flat hopper as pyclog, many seeds.

Run (headless, one core, under YADE's python), from the repository root:
    yade -n -j1 -x validation/yade/hopper.py validation/hopper_small.toml data/yade/hopper_small.json \
        --seeds 1:501

(the stored file was made as two jobs, --seeds 1:251 and then 251:501 into another file, merged;
--seeds 1:501 --resume on the first file gives the same runs.)

The scene is read from the same TOML file that pyclog runs (pyclog.config.load; YADE's python 3.11
can import pyclog's pure-python modules, config/hopper/materials, without OpenCL), and every run
starts from exactly pyclog's fill for its seed (pyclog.hopper.random_fill: the same positions,
diameters and velocities, drawn with numpy's PCG64; the fill checksum of every run is stored so
that the comparison can check it). The protocol is pyclog.protocol.run_batch's, checked every
numerics.poll_steps steps on the host, as pyclog does:

* filling, plate closed: ends when t >= min_fill_time and the mean kinetic energy per grain
  (translation + rotation) < settle_energy x m g d, or at max_fill_time;
* opening: the plate facets are erased at once;
* a grain has exited when its centre is exit_depth below the outlet plane (counted at the poll,
  so exit times have the poll resolution), and is erased below sink_depth;
* first clog: no exit for clog_time, every remaining grain within one outlet diameter of the
  outlet centre slower than rest_speed, and some grain over the hole (centre more than a grain
  radius inside the rim); stopped with nothing over the hole is "drained" (censored);
  still flowing after max_discharge_time is censored; all grains gone is "emptied".

Geometry, as faithful as YADE's facets allow (pyclog's walls are exact analytic shapes):
* floor: a flat annulus at z = 0 from the outlet radius to the hopper radius, made of
  2 x --segments triangles (trapezoids split in two); its inner polygon is the outlet rim;
* plate: a fan of --segments triangles closing the outlet polygon, erased at opening;
* cylinder: --segments rectangles (two triangles each) from the floor up to pyclog's hopper top;
* polygons are scaled so that their areas equal the circles' (radius x sqrt(2 pi / (N sin(2 pi/N)))).
Known geometry differences: faceting, and YADE's facet contact rule, which gives a sphere near an
edge shared by two coplanar facets a contact with each of them (pyclog has one smooth wall).

Contact law: validation/README.md's best match to pyclog's `normal_force = "clamped"`:
Ig2_Sphere_Sphere_ScGeom(avoidGranularRatcheting=False), Ig2_Facet_Sphere_ScGeom(hertzian=True)
(R* = R, lever arms R - delta/2 as pyclog's walls), Ip2_FrictMat_FrictMat_MindlinPhys(betan=betas=
sqrt(5/6)|beta|) with beta from pyclog's damping map of the scene (pyclog.materials.beta_calibrated
for "calibrated"), Law2_ScGeom_MindlinPhys_Mindlin (clamped), NewtonIntegrator(damping=0).
Remaining law differences: YADE's incremental tangential spring, its uncapped viscous shear,
the twist of the shear force, the leapfrog half-step velocity (validation/README.md items 5-10).

The output JSON is rewritten after every run, so an interrupted job keeps its finished runs;
--resume skips the seeds already in the file.
"""
import argparse
import json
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
    ForceResetter,
    FrictMat,
    Ig2_Facet_Sphere_ScGeom,
    Ig2_Sphere_Sphere_ScGeom,
    InsertionSortCollider,
    InteractionLoop,
    Ip2_FrictMat_FrictMat_MindlinPhys,
    Law2_ScGeom_MindlinPhys_Mindlin,
    NewtonIntegrator,
)

from pyclog import config as pconfig  # noqa: E402  (pure python; no OpenCL needed)
from pyclog import hopper as phopper  # noqa: E402
from pyclog import materials as pmat  # noqa: E402

G = 9.81

p = argparse.ArgumentParser()
p.add_argument("scene", help="pyclog TOML scene")
p.add_argument("out")
p.add_argument("--seeds", default="1:201", help="first:stop (python range) or a comma list")
p.add_argument("--segments", type=int, default=32, help="polygon sides of the cylinder and of the outlet")
p.add_argument("--resume", action="store_true", help="keep the runs already in OUT and skip their seeds")
p.add_argument("--max-runs", type=int, default=0, help="stop after this many new runs (0: all)")
args = p.parse_args(sys.argv[1:])

cfg = pconfig.load(args.scene)
if cfg["hopper"]["angle"] != 0:
    raise SystemExit("hopper.py builds a flat-bottomed hopper only (hopper.angle = 0)")
if cfg["grains"]["size_spread"] != 0:
    raise SystemExit("hopper.py: monodisperse grains only")
grain = phopper.material_of(cfg)
d = cfg.d
R = 0.5 * d
n_grains = cfg["grains"]["count"]
prot, num = cfg["protocol"], cfg["numerics"]
r0, r_out = 0.5 * cfg["hopper"]["diameter"], 0.5 * cfg["hopper"]["outlet"]
top = phopper.hopper_top(cfg)
dt = phopper.hopper_dt(cfg)
clamped = num["normal_force"] == "clamped"
if num["damping_map"] == "paper":
    beta = pmat.beta_paper(grain.restitution)
else:
    beta = pmat.beta_calibrated(grain.restitution, clamped)
betan = math.sqrt(5.0 / 6.0) * abs(beta)
m_grain = grain.density * math.pi / 6 * d ** 3
settle_threshold = prot["settle_energy"] * m_grain * G * d
poll = num["poll_steps"]
exit_z, sink_z = -prot["exit_depth"], -prot["sink_depth"]

if args.seeds.count(":") == 1:
    a, b = args.seeds.split(":")
    seeds = list(range(int(a), int(b)))
else:
    seeds = [int(s) for s in args.seeds.split(",")]

NSEG = args.segments


def poly_radius(r):
    """circumradius of the regular NSEG-gon with the area of the circle of radius r."""
    return r * math.sqrt(2 * math.pi / (NSEG * math.sin(2 * math.pi / NSEG)))


def build(seed):
    O.reset()
    mat = FrictMat(young=grain.young, poisson=grain.poisson, density=grain.density,
                   frictionAngle=math.atan(grain.friction), label="grain")
    O.materials.append(mat)
    ri, ro = poly_radius(r_out), poly_radius(r0)
    ang = [2 * math.pi * k / NSEG for k in range(NSEG + 1)]
    inner = [(ri * math.cos(a), ri * math.sin(a), 0.0) for a in ang]
    outer = [(ro * math.cos(a), ro * math.sin(a), 0.0) for a in ang]
    floor = []
    for k in range(NSEG):
        floor.append(utils.facet([inner[k], outer[k], outer[k + 1]], fixed=True, material="grain"))
        floor.append(utils.facet([inner[k], outer[k + 1], inner[k + 1]], fixed=True, material="grain"))
    O.bodies.append(floor)
    plate = [utils.facet([(0.0, 0.0, 0.0), inner[k], inner[k + 1]], fixed=True, material="grain")
             for k in range(NSEG)]
    plate_ids = O.bodies.append(plate)
    # cylinder side: one rectangle (two triangles) per polygon side, from the floor to the top
    cyl = []
    for k in range(NSEG):
        a0, a1 = outer[k], outer[k + 1]
        lo0, lo1 = (a0[0], a0[1], 0.0), (a1[0], a1[1], 0.0)
        hi0, hi1 = (a0[0], a0[1], top), (a1[0], a1[1], top)
        cyl.append(utils.facet([lo0, lo1, hi1], fixed=True, material="grain"))
        cyl.append(utils.facet([lo0, hi1, hi0], fixed=True, material="grain"))
    O.bodies.append(cyl)
    pos, diam, vel = phopper.random_fill(cfg, seed)
    sph = []
    for k in range(n_grains):
        b = utils.sphere(tuple(float(x) for x in pos[k]), 0.5 * float(diam[k]), material="grain")
        b.state.vel = tuple(float(x) for x in vel[k])
        sph.append(b)
    sids = O.bodies.append(sph)
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Facet_Aabb()]),
        InteractionLoop(
            [Ig2_Sphere_Sphere_ScGeom(avoidGranularRatcheting=False), Ig2_Facet_Sphere_ScGeom(hertzian=True)],
            [Ip2_FrictMat_FrictMat_MindlinPhys(betan=betan, betas=betan)],
            [Law2_ScGeom_MindlinPhys_Mindlin()]),
        NewtonIntegrator(damping=0.0, gravity=(0, 0, -G)),
    ]
    O.dt = dt
    checksum = [float(pos.sum()), float(vel.sum()), float(diam.sum())]
    return plate_ids, sids, checksum


def one_run(seed):
    wall0 = time.time()
    plate_ids, sids, checksum = build(seed)
    alive = set(sids)
    exited = {}  # id -> step of the poll at which it was first seen below exit_z
    phase = "filling"
    open_step = None
    settled = False
    last_count, last_change = 0, 0.0
    reason = None
    while reason is None:
        O.run(poll, True)
        t = O.time
        # exits and the sink
        for i in list(alive):
            z = O.bodies[i].state.pos[2]
            if z < exit_z and i not in exited:
                exited[i] = O.iter
            if z < sink_z:
                O.bodies.erase(i)
                alive.discard(i)
        if phase == "filling":
            ke = 0.0
            for i in alive:
                b = O.bodies[i]
                ke += 0.5 * b.state.mass * b.state.vel.squaredNorm() + 0.5 * b.state.inertia[0] * b.state.angVel.squaredNorm()
            calm = t >= prot["min_fill_time"] and ke / n_grains < settle_threshold
            if calm or t >= prot["max_fill_time"]:
                settled = bool(calm)
                open_step = O.iter
                last_change = t
                if prot["open_plate"]:
                    for i in plate_ids:
                        O.bodies.erase(i)
                    phase = "flowing"
                else:
                    phase = "closed"
        elif phase == "closed":
            if t - open_step * dt >= prot["max_discharge_time"]:
                reason = "plate_closed"
        else:
            count = len(exited)
            if count > last_count:
                last_count, last_change = count, t
            since_open = t - open_step * dt
            if count >= n_grains:
                reason = "emptied"
            elif t - last_change >= prot["clog_time"] and outlet_at_rest(alive, exited):
                reason = "clogged" if outlet_covered(alive, exited) else "drained"
            elif since_open >= prot["max_discharge_time"]:
                reason = "max_discharge_time"
    s = len(exited)
    times = sorted((st - (open_step or 0)) * dt for st in exited.values())
    clogged = reason == "clogged"
    return {
        "seed": seed, "avalanche_size": s, "clogged": clogged, "censored": not clogged, "end_reason": reason,
        "clog_time_s": (times[-1] if s else 0.0) if clogged else None,
        "open_time_s": (open_step or 0) * dt, "settled": settled, "end_time_s": O.time,
        "exit_times_s": times, "steps": O.iter, "wall_s": time.time() - wall0,
        "remaining": len([i for i in alive if i not in exited]),
        "fill_checksum": checksum,
    }


def outlet_at_rest(alive, exited):
    reach = 2 * r_out
    vmax = 0.0
    for i in alive:
        if i in exited:
            continue
        st = O.bodies[i].state
        if st.pos.norm() < reach:
            vmax = max(vmax, st.vel.norm())
    return vmax < prot["rest_speed"]


def outlet_covered(alive, exited):
    for i in alive:
        if i in exited:
            continue
        b = O.bodies[i]
        x = b.state.pos
        if math.hypot(x[0], x[1]) < r_out - b.shape.radius:
            return True
    return False


runs = []
if args.resume and os.path.exists(args.out):
    with open(args.out) as f:
        runs = json.load(f).get("runs", [])
done_seeds = {r["seed"] for r in runs}
t_start = time.time()


def save():
    out = {
        "what": "YADE avalanche sizes of the small flat hopper (first clog after opening), one run per seed",
        "scene_file": os.path.relpath(os.path.abspath(args.scene), REPO),
        "scene_toml": cfg.to_toml(),
        "parameters": {
            "n_grains": n_grains, "d": d, "hopper_diameter": 2 * r0, "outlet_diameter": 2 * r_out,
            "hopper_top": top, "dt": dt, "betan": betan, "beta": beta, "damping_map": num["damping_map"],
            "normal_force_pyclog_equivalent": num["normal_force"], "segments": NSEG,
            "polygon_circumradius_cylinder": poly_radius(r0), "polygon_circumradius_outlet": poly_radius(r_out),
            "poll_steps": poll, "exit_time_resolution_s": poll * dt,
            "functors": "Ig2_Sphere_Sphere_ScGeom(avoidGranularRatcheting=False), Ig2_Facet_Sphere_ScGeom(hertzian=True), "
                        "Ip2_FrictMat_FrictMat_MindlinPhys(betan=betas), Law2_ScGeom_MindlinPhys_Mindlin, "
                        "NewtonIntegrator(damping=0)",
        },
        "runs": runs,
        "runtime_s_this_job": time.time() - t_start,
        "yade": yc.yade_info(),
    }
    tmp = args.out + ".tmp"
    yc.write_json(tmp, out, sig=10)
    os.replace(tmp, args.out)


new = 0
for seed in seeds:
    if seed in done_seeds:
        continue
    r = one_run(seed)
    runs.append(r)
    new += 1
    save()
    print("seed {}: s = {} {}, open {:.3f} s, end {:.3f} s, {} steps, {:.1f} s wall".format(
        seed, r["avalanche_size"], r["end_reason"], r["open_time_s"], r["end_time_s"], r["steps"], r["wall_s"]),
        flush=True)
    if args.max_runs and new >= args.max_runs:
        break
save()
print("wrote", args.out, len(runs), f"runs in {time.time() - t_start:.1f} s")
