"""Shared helpers for the YADE validation scripts (run under YADE's own python:
``yade -n -x <script>.py OUT.json [options]``).

Only YADE's public python API is used.  Nothing here is taken from YADE's code.
The docs/model.md formulas below are ours (they restate the paper).
"""
import datetime
import json
import math
import os
import platform
import sys

from yade import O, utils
from yade.wrapper import (
    Bo1_Box_Aabb,
    Bo1_Facet_Aabb,
    Bo1_Sphere_Aabb,
    Bo1_Wall_Aabb,
    ForceResetter,
    FrictMat,
    Ig2_Box_Sphere_ScGeom,
    Ig2_Facet_Sphere_ScGeom,
    Ig2_Sphere_Sphere_ScGeom,
    Ig2_Wall_Sphere_ScGeom,
    InsertionSortCollider,
    InteractionLoop,
    Ip2_FrictMat_FrictMat_MindlinPhys,
    Law2_ScGeom_MindlinPhys_Mindlin,
    NewtonIntegrator,
)

# the damping factor of docs/model.md (YADE's betan = betas = SQRT_5_6 |beta|); restated here, not imported:
# these scripts use YADE's own python and API only, independent of pyclog
SQRT_5_6 = math.sqrt(5.0 / 6.0)

PI = math.pi


# ----------------------------------------------------------------------------
# docs/model.md quantities (same material for grains and walls)
# ----------------------------------------------------------------------------
def model_moduli(E, nu):
    """Y*, G* of docs/model.md for two bodies of the same material."""
    Ystar = 1.0 / (2.0 * (1.0 - nu ** 2) / E)
    Gstar = 1.0 / (2.0 * 2.0 * (2.0 - nu) * (1.0 + nu) / E)
    return Ystar, Gstar


def beta_paper(e):
    """docs/model.md: beta = ln e / sqrt(ln^2 e + pi^2) (negative)."""
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return le / math.sqrt(le * le + PI * PI)


def sphere_mass(R, rho):
    return 4.0 / 3.0 * PI * R ** 3 * rho


def model_kn(Ystar, Rstar, delta):
    """secant normal stiffness, F_el = kn * delta."""
    return 4.0 / 3.0 * Ystar * math.sqrt(Rstar * delta)


def model_kt(Gstar, Rstar, delta):
    return 8.0 * Gstar * math.sqrt(Rstar * delta)


def model_gamma_n(beta, Ystar, mstar, Rstar, delta):
    return -2.0 * SQRT_5_6 * beta * math.sqrt(2.0 * Ystar * mstar * math.sqrt(Rstar * delta))


def model_gamma_t(beta, Gstar, mstar, Rstar, delta):
    return -2.0 * SQRT_5_6 * beta * math.sqrt(8.0 * Gstar * mstar * math.sqrt(Rstar * delta))


def hertz_duration(Ystar, Rstar, mstar, v):
    """elastic Hertz contact duration, head-on impact at relative normal speed v."""
    return 2.868265 * (mstar ** 2 / (Rstar * Ystar ** 2 * v)) ** 0.2


def hertz_peak_overlap(Ystar, Rstar, mstar, v):
    return (15.0 * mstar * v ** 2 / (16.0 * Ystar * math.sqrt(Rstar))) ** 0.4


# ----------------------------------------------------------------------------
# YADE scene construction
# ----------------------------------------------------------------------------
# geometry name -> (kind, functor keyword arguments).  "sphere_wall" is the setting
# we recommend (utils.wall + Ig2_Wall_Sphere_ScGeom(hertzian=True)); the others
# exist to show YADE's defaults.
GEOMS = {
    "sphere_sphere": ("sphere", {}),
    "sphere_sphere_ratchet": ("sphere", {}),  # avoidGranularRatcheting=True (YADE default)
    "sphere_wall": ("wall", {"hertzian": True}),
    "sphere_wall_default": ("wall", {"hertzian": False}),
    "sphere_facet": ("facet", {"hertzian": True}),
    "sphere_facet_default": ("facet", {"hertzian": False}),
    "sphere_box": ("box", {}),
}


def make_material(E, nu, rho, mu):
    return FrictMat(young=E, poisson=nu, density=rho, frictionAngle=math.atan(mu), label="grain")


def make_ip2(damping, e=None, betan=None, betas=None):
    """damping: 'none' | 'en' (YADE's en=e) | 'betan' (betan=betas given, or
    sqrt(5/6)|beta_paper(e)| when not given)."""
    if damping == "none":
        return Ip2_FrictMat_FrictMat_MindlinPhys()
    if damping == "en":
        return Ip2_FrictMat_FrictMat_MindlinPhys(en=e)
    if damping == "betan":
        if betan is None:
            betan = SQRT_5_6 * abs(beta_paper(e))
        if betas is None:
            betas = betan
        return Ip2_FrictMat_FrictMat_MindlinPhys(betan=betan, betas=betas)
    raise ValueError(damping)


def build_scene(geom, mat, ip2, dt, ratchet=None, extra_engines=()):
    """Reset O and install the engine list.  Bodies are added by the caller."""
    O.reset()
    O.materials.append(mat)
    if ratchet is None:
        ratchet = geom == "sphere_sphere_ratchet"
    kind, kw = GEOMS[geom]
    ig2 = [Ig2_Sphere_Sphere_ScGeom(avoidGranularRatcheting=ratchet)]
    if kind == "wall":
        ig2.append(Ig2_Wall_Sphere_ScGeom(hertzian=kw["hertzian"], noRatch=True))
    elif kind == "facet":
        ig2.append(Ig2_Facet_Sphere_ScGeom(hertzian=kw["hertzian"]))
    elif kind == "box":
        ig2.append(Ig2_Box_Sphere_ScGeom())
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb(), Bo1_Facet_Aabb(), Bo1_Box_Aabb()]),
        InteractionLoop(ig2, [ip2], [Law2_ScGeom_MindlinPhys_Mindlin()]),
        NewtonIntegrator(damping=0.0, gravity=(0, 0, 0)),
    ] + list(extra_engines)
    O.dt = dt
    return kind


def add_obstacle(kind, R):
    """Rigid obstacle whose surface is the plane z = 0, grains on the z > 0 side.
    Returns its body id (or None for sphere-sphere)."""
    if kind == "wall":
        return O.bodies.append(utils.wall(0.0, axis=2, sense=0, material="grain"))
    if kind == "facet":
        L = 20.0 * R
        return O.bodies.append(
            utils.facet([(-L, -L, 0.0), (L, -L, 0.0), (0.0, L, 0.0)], fixed=True, material="grain")
        )
    if kind == "box":
        H = 5.0 * R
        return O.bodies.append(utils.box((0.0, 0.0, -H), (20.0 * R, 20.0 * R, H), fixed=True, material="grain"))
    return None


def the_interaction():
    """the single real interaction of the scene (or None)."""
    for i in O.interactions:
        if i.isReal:
            return i
    return None


def vec(v):
    return [float(v[0]), float(v[1]), float(v[2])]


def yade_info():
    import yade.config

    return {
        "yade_version": str(yade.config.version),
        "yade_python": sys.version.split()[0],
        "yade_module": os.path.dirname(yade.__file__),
        "platform": platform.platform(),
        "date_utc": datetime.datetime.utcnow().strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": "yade -n -x " + " ".join(sys.argv),
        "engines": [str(type(e).__name__) for e in O.engines],
    }


def table(rows):
    """list of dicts with the same keys -> {"columns": [...], "data": [[...], ...]}
    (halves the file size; reader: [dict(zip(t["columns"], r)) for r in t["data"]])."""
    if not rows:
        return {"columns": [], "data": []}
    cols = list(rows[0].keys())
    for r in rows:
        if list(r.keys()) != cols:
            raise ValueError("rows with different keys")
    return {"columns": cols, "data": [[r[c] for c in cols] for r in rows]}


def _round(x, sig=9):
    if isinstance(x, float):
        if x != x or x in (float("inf"), float("-inf")) or x == 0.0:
            return x
        return float(f"{x:.{sig}g}")
    if isinstance(x, dict):
        return {k: _round(v, sig) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_round(v, sig) for v in x]
    return x


def _dump(x, f, ind):
    """JSON with dicts/lists of containers indented, and lists of rows one row per line."""
    pad = " " * ind
    if isinstance(x, dict) and any(isinstance(v, (dict, list)) for v in x.values()):
        f.write("{\n")
        items = list(x.items())
        for n, (k, v) in enumerate(items):
            f.write(pad + " " + json.dumps(k) + ": ")
            _dump(v, f, ind + 1)
            f.write(",\n" if n < len(items) - 1 else "\n")
        f.write(pad + "}")
    elif isinstance(x, list) and x and all(isinstance(v, (dict, list)) for v in x):
        f.write("[\n")
        for n, v in enumerate(x):
            f.write(pad + " " + json.dumps(v))
            f.write(",\n" if n < len(x) - 1 else "\n")
        f.write(pad + "]")
    else:
        f.write(json.dumps(x))


def write_json(path, payload, sig=9):
    """floats rounded to `sig` significant digits (YADE values are double; 9 digits is
    far below every difference these files are meant to show)."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    with open(path, "w") as f:
        _dump(_round(payload, sig), f, 0)
        f.write("\n")


def script_dir():
    return os.path.dirname(os.path.abspath(sys.argv[0]))
