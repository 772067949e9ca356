"""YADE reference for the avalanche histogram: a flat hopper of pyclog's (a scene file), many seeds.

Run (headless, one core, under YADE's python), from the repository root:
    yade -n -j1 -x validation/yade/hopper.py validation/hopper_small.toml data/yade/hopper_small.json \
        --seeds 1:501
    yade -n -j1 -x validation/yade/hopper.py validation/hopper_tail.toml data/yade/hopper_tail.json \
        --seeds 1:301

(the stored file was made as two jobs, --seeds 1:251 and then 251:501 into another file, merged;
--seeds 1:501 --resume on the first file gives the same runs.)

The scene is read from the same TOML file that pyclog runs (pyclog.hopper.config.load; YADE's python 3.11
can import pyclog's pure-python modules, config/hopper/materials, without OpenCL), and every run
starts from exactly pyclog's fill for its seed (pyclog.hopper.fill.random_fill: the same positions,
diameters and velocities, drawn with numpy's PCG64; the fill checksum of every run is stored so
that the comparison can check it). The protocol is pyclog.hopper.protocol.run_batch's, checked every
numerics.poll_steps steps on the host, as pyclog does:

* filling, plate closed: ends when t >= min_fill_time and the mean kinetic energy per grain
  (translation + rotation) < settle_energy x m g d, or at max_fill_time;
* opening: the plate facets are erased at once;
* a grain has exited when its centre is exit_depth below the outlet plane (counted at the poll,
  so exit times have the poll resolution), and is erased below sink_depth;
* first clog: the scene's protocol.clog_criterion with its parameters (clog_time, rest_speed,
  clog_energy, confirm_time), decided by pyclog's own code (pyclog.hopper.clog_criteria.ClogWatch, fed
  with YADE's grain states at each check): "local", no exit for clog_time and every remaining grain
  within one outlet diameter of the outlet centre slower than rest_speed; "global", no exit for
  clog_time and the mean kinetic energy per remaining grain below clog_energy x m g d; either way
  some grain over the hole (centre more than a grain radius inside the rim), else "drained"
  (censored); still flowing after max_discharge_time is censored; all grains gone is "emptied".
  --criterion, --clog-time, --rest-speed, --clog-energy and --confirm-time change the scene's
  values (the changed scene is what the output's scene_toml holds, so pyclog compares like with like).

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
sqrt(5/6)|beta|) with beta from pyclog's damping map of the scene (pyclog.core.materials.beta_calibrated
for "calibrated"), Law2_ScGeom_MindlinPhys_Mindlin (clamped), NewtonIntegrator(damping=0).
Remaining law differences: YADE's incremental tangential spring, its uncapped viscous shear,
the twist of the shear force, the leapfrog half-step velocity (validation/README.md items 5-10).

--fill yade starts each seed from a fill made the way a YADE script makes one instead, for the study
of the fill protocol (validation/README.md):
* SpherePack.makeCloud(seed=seed) places ceil(1.3 N / (pi/4)) non-overlapping spheres in the bounding
  box of pyclog's fill column (centres within the column's radius in x and y, its height x 1.3 in z);
* the spheres whose centres lie in the column's cylinder are kept, and of those the N lowest.
  makeCloud's spheres crowd the box's walls and corners (about 0.67 of them lie in the cylinder, not
  pi/4), so their column is about 1.16 times as tall as pyclog's; the cylinder reaches 1 d above the
  box's highest centre;
* each velocity component is drawn uniformly in [-fill_speed, fill_speed] from Python's
  random.Random(seed): rms speed fill_speed, against pyclog's fill_speed / sqrt(3).
The column's radius is pyclog's; the random stream, the order of placement and the velocities are YADE's.
pyclog.validation.cloud_fill draws the same recipe with numpy, for pyclog.

The output JSON is rewritten after every run, so an interrupted job keeps its finished runs;
--resume skips the seeds already in the file.
"""
import argparse
import json
import math
import os
import random
import sys
import time
import tomllib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))
REPO = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(sys.argv[0])), "..", ".."))
sys.path.insert(0, REPO)
import yade_common as yc  # noqa: E402
from yade import O, pack, utils  # noqa: E402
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

try:
    import tomli_w  # noqa: E402, F401  (pyclog.hopper.config writes the scene with it)
except ImportError:
    raise SystemExit("validation/yade/hopper.py: YADE's python lacks tomli_w: apt-get install python3-tomli-w") from None
from pyclog.core import materials as pmat  # noqa: E402
from pyclog.core.constants import GRAVITY as G  # noqa: E402
from pyclog.core.constants import SQRT_5_6  # noqa: E402
from pyclog.errors import ParameterError  # noqa: E402
from pyclog.hopper import clog_criteria as pcrit  # noqa: E402  (numpy only)
from pyclog.hopper import config as pconfig  # noqa: E402  (pure python; no OpenCL needed)
from pyclog.hopper import fill as pfill  # noqa: E402
from pyclog.hopper import geometry as phopper  # noqa: E402
from pyclog.validation import cloud_fill as pcloud  # noqa: E402  (numpy and scipy only)

p = argparse.ArgumentParser()
p.add_argument("scene", help="pyclog TOML scene")
p.add_argument("out")
p.add_argument("--seeds", default="1:201", help="first:stop (python range) or a comma list")
p.add_argument("--segments", type=int, default=32, help="polygon sides of the cylinder and of the outlet")
p.add_argument("--resume", action="store_true", help="keep the runs already in OUT and skip their seeds")
p.add_argument("--max-runs", type=int, default=0, help="stop after this many new runs (0: all)")
p.add_argument("--criterion", choices=list(pcrit.CRITERIA), help="protocol.clog_criterion")
p.add_argument("--clog-time", type=float, help="protocol.clog_time, s")
p.add_argument("--rest-speed", type=float, help="protocol.rest_speed, m/s")
p.add_argument("--clog-energy", type=float, help="protocol.clog_energy, x m g d")
p.add_argument("--confirm-time", type=float, help="protocol.confirm_time, s")
p.add_argument("--fill", choices=("pyclog", "yade"), default="pyclog",
               help="pyclog: pyclog's fill of the seed (the same grains in both codes); yade: a fill made the way a "
                    "YADE script makes one (SpherePack.makeCloud, velocity components drawn uniformly)")
p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
               help="any other scene value (TOML value syntax), as pyclog run --set")
args = p.parse_args(sys.argv[1:])

cfg = pconfig.load(args.scene)
changes = {f"protocol.{k}": v for k, v in (("clog_criterion", args.criterion), ("clog_time", args.clog_time),
                                           ("rest_speed", args.rest_speed), ("clog_energy", args.clog_energy),
                                           ("confirm_time", args.confirm_time)) if v is not None}
for item in args.set:
    key, _, text = item.partition("=")
    try:
        changes[key.strip()] = tomllib.loads("v = " + text.strip())["v"]
    except tomllib.TOMLDecodeError:
        changes[key.strip()] = text.strip()
if changes:
    cfg = cfg.with_changes(changes)
criterion = pcrit.Criterion.from_config(cfg)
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
betan = SQRT_5_6 * abs(beta)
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


if args.fill == "yade":  # the cloud's column of N grains is taller than pyclog's: the cylinder reaches above it
    top = max(top, pcloud.cloud_top(cfg))


def yade_fill(seed):
    """(pos, diam, vel) of N grains made as a YADE script makes a fill (see the module's docstring); the box
    and the cut to the column are pyclog.validation.cloud_fill's, the cloud is makeCloud's."""
    rho, z0, height, spheres = pcloud.cloud_box(cfg)
    cloud = pack.SpherePack()
    # makeCloud keeps whole spheres inside its box: centres in [min + R, max - R]
    cloud.makeCloud((-rho - R, -rho - R, z0 - R), (rho + R, rho + R, z0 + height + R), rMean=R, rRelFuzz=0.0,
                    num=spheres, seed=seed)
    try:
        pos = pcloud.column_of(np.array([tuple(c) for c, _ in cloud]), cfg)
    except ParameterError as exc:
        raise SystemExit(f"seed {seed}: {exc}") from None
    if pos[:, 2].max() + R > top:
        raise SystemExit(f"seed {seed}: the fill reaches {pos[:, 2].max() + R:.6g} m, above the cylinder's top {top:.6g} m")
    draw = random.Random(seed)
    v = prot["fill_speed"]
    vel = np.array([[draw.uniform(-v, v) for _ in range(3)] for _ in range(n_grains)])
    return pos, np.full(n_grains, d), vel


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
    pos, diam, vel = pfill.random_fill(cfg, seed) if args.fill == "pyclog" else yade_fill(seed)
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
    watch = None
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
                watch = pcrit.ClogWatch(criterion, t)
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
            watch.exits(t, count)
            if count >= n_grains:
                watch.end(t, "emptied")
            else:
                watch.poll(t, grains_in_hopper(alive, exited) if watch.needs_grains(t) else None)
                if t - open_step * dt >= prot["max_discharge_time"] and not watch.confirming:
                    watch.end(t, "max_discharge_time")
            if watch.decision is not None:
                reason = watch.decision.reason
    s = len(exited)
    times = sorted((st - (open_step or 0)) * dt for st in exited.values())
    clogged = reason == "clogged"
    return {
        "seed": seed, "avalanche_size": s, "clogged": clogged, "censored": not clogged, "end_reason": reason,
        "clog_time_s": (times[-1] if s else 0.0) if clogged else None,
        "open_time_s": (open_step or 0) * dt, "settled": settled, "end_time_s": O.time,
        "exit_times_s": times, "steps": O.iter, "wall_s": time.time() - wall0,
        "remaining": len([i for i in alive if i not in exited]),
        "restarts": watch.restarts if watch is not None else 0,
        "fill_checksum": checksum,
    }


def grains_in_hopper(alive, exited):
    """The remaining (not exited) grains as pyclog.hopper.clog_criteria.Grains, outlet centre at the origin."""
    ids = [i for i in alive if i not in exited]
    st = [O.bodies[i].state for i in ids]
    return pcrit.Grains(np.array([tuple(s.pos) for s in st], float).reshape(-1, 3),
                        np.array([tuple(s.vel) for s in st], float).reshape(-1, 3),
                        np.array([O.bodies[i].shape.radius for i in ids], float),
                        np.array([s.mass for s in st], float),
                        np.array([tuple(s.angVel) for s in st], float).reshape(-1, 3))


runs = []
if args.resume and os.path.exists(args.out):
    with open(args.out) as f:
        runs = json.load(f).get("runs", [])
done_seeds = {r["seed"] for r in runs}
t_start = time.time()


def save():
    scene_file = os.path.relpath(os.path.abspath(args.scene), REPO)
    out = {
        "what": f"YADE avalanche sizes of the flat hopper of {scene_file} (first clog after opening), one run per seed",
        "scene_file": scene_file,
        "scene_toml": cfg.to_toml(),
        "parameters": {
            "n_grains": n_grains, "d": d, "hopper_diameter": 2 * r0, "outlet_diameter": 2 * r_out,
            "hopper_top": top, "dt": dt, "betan": betan, "beta": beta, "damping_map": num["damping_map"],
            "normal_force_pyclog_equivalent": num["normal_force"], "segments": NSEG,
            "polygon_circumradius_cylinder": poly_radius(r0), "polygon_circumradius_outlet": poly_radius(r_out),
            "poll_steps": poll, "exit_time_resolution_s": poll * dt, "clog_criterion": criterion.label(),
            "fill": args.fill,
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
