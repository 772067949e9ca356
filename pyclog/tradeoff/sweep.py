"""The sweep: every setting of the grid through every measure, and the hopper-level runs.

Grid (binary impacts, an elastic packing, a static column): precision x Young's modulus x time step
(a fraction of the Rayleigh time, so the step scales as E^-1/2). Each is compared with the exact
solution of the model. Hopper-level measures run a few settings only (see hopper_measures.py).
Results go to results.json in the output folder after every section, so an interrupted sweep
keeps what it has measured.
"""

from __future__ import annotations

import json
import math
import platform
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pyclog import __version__
from pyclog.bench import packed_bed
from pyclog.core import materials as mat
from pyclog.core.constants import GRAVITY
from pyclog.core.device import device_label, select_device
from pyclog.core.engine import Simulation
from pyclog.datafiles import find, shown
from pyclog.errors import InstabilityError
from pyclog.hopper.geometry import material_of
from pyclog.hopper.presets import get as get_preset
from pyclog.tradeoff import hopper_measures as hm
from pyclog.tradeoff import measures as ms

PRECISIONS = ("float64", "mixed", "float32")
YOUNGS = (70e9, 7e9, 7e8, 7e7)
DT_FRACTIONS = (0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.98, 1.2)
SPEEDS = (0.1, 1.0)

REFERENCE_STORE = find("data", "campaigns", "results", "small-fig5.h5")  # shipped with pyclog


@dataclass
class Plan:
    scene: str = "default"
    quick: bool = False
    precisions: tuple = PRECISIONS
    youngs: tuple = YOUNGS
    dt_fractions: tuple = DT_FRACTIONS
    duration_rayleigh: float = 400.0  # elastic packing and static column
    psd: list = field(default_factory=list)  # (precision, dt_rayleigh, runs)
    settled: list = field(default_factory=list)  # (precision, dt_rayleigh, young, replicas), fill only
    beverloo: list = field(default_factory=list)  # (precision, dt_rayleigh)
    beverloo_outlets: tuple = (6.0, 7.0, 8.0)
    beverloo_grains: int = 2400
    beverloo_diameter: float = 16.0
    batch: int = 32
    bench_steps: int = 150
    spec_steps: int = 300
    spec_repeats: int = 3
    build_cache: bool = True
    reference_store: str = str(REFERENCE_STORE)


def plan_for(scene: str, quick: bool) -> Plan:
    if quick:
        return Plan(scene=scene, quick=True, youngs=(70e9, 7e7), dt_fractions=(0.1, 0.3, 0.98), duration_rayleigh=150.0,
                    psd=[("float64", 0.3, 16)], settled=[], beverloo=[("float64", 0.3)], beverloo_outlets=(6.0, 8.0),
                    batch=16, bench_steps=100, spec_steps=100, spec_repeats=2)
    # the first P(s) and Beverloo settings are the most accurate ones (the references)
    return Plan(scene=scene, psd=[("float64", 0.1, 24), ("float64", 0.3, 32), ("float32", 0.3, 48), ("mixed", 0.3, 32),
                                  ("float64", 0.6, 16), ("float64", 0.98, 16)],
                settled=[("float64", 0.3, 7e7, 8)],
                beverloo=[("float64", 0.1), ("float64", 0.3), ("float64", 0.98)],
                spec_steps=200, spec_repeats=7)


# ---- the scene whose cost is reported ---------------------------------------------------------------
def scene_model(name: str) -> dict:
    """Grains, typical simulated time of a run, and where grains sit, for the cost and placement."""
    if name == "default":
        cfg = get_preset("default")
        t_run, why = 0.378, "the README's example run: 118,200 steps of 3.2e-6 s"
    elif name == "paper":
        cfg = get_preset("paper-flat-D3")
        t_run, why = 6.0, "the paper's protocol: 1 s filling + 5 s discharge"
    else:
        raise ValueError(f"unknown scene {name!r}: default or paper")
    d, n = cfg.d, cfg["grains"]["count"]
    d0 = cfg["hopper"]["diameter"]
    height = n * math.pi / 6 * d**3 / (0.6 * math.pi / 4 * d0**2)
    return {"name": name, "cfg": cfg, "n": n, "t_run": t_run, "t_run_why": why, "d": d, "d0": d0,
            "height": height, "material": material_of(cfg),
            "impact_offset": (d0 / 4, 0.0, height / 2), "column_offset": (d0 / 4, 0.0),
            "column_n": max(int(round(height / d)), 2),
            "packing_offset": (d0 / 4 - 2.5 * d, -2.5 * d, height / 2 - 2.5 * d)}


def cost_of(model: dict, pss: float, young: float, f: float) -> dict:
    """Cost columns of a setting for the scene: particle-steps/s, steps per simulated second, runs/hour."""
    material = ms.material_with(model["material"], young=young)
    dt = f * mat.rayleigh_time(material, 0.5 * model["d"])
    steps_per_s = 1.0 / dt
    run_steps = model["t_run"] * steps_per_s
    runs_per_hour = 3600.0 * pss / (model["n"] * run_steps)
    return {"dt_scene": dt, "particle_steps_per_s": pss, "steps_per_sim_s": steps_per_s,
            "runs_per_hour": runs_per_hour, "s_per_run": 3600.0 / runs_per_hour}


def bench_precisions(model: dict, precisions, steps: int, repeats: int = 7, device=None) -> dict:
    """Particle-steps/s per precision on a packed bed of the scene's grain count, measured alternately
    (repeats x steps each); "pss" is the best of the repeats (the least disturbed by other jobs on
    the machine), "pss_median" the median."""
    scene = packed_bed(model["n"])
    sims = {p: Simulation(scene, device=device, precision=p) for p in precisions}
    for s in sims.values():
        s.step(30)
        s.finish()
    times = {p: [] for p in precisions}
    for _ in range(repeats):
        for p, s in sims.items():
            t0 = time.perf_counter()
            s.step(steps)
            s.finish()
            times[p].append((time.perf_counter() - t0) / steps)
    return {p: {"pss": model["n"] / min(t), "pss_median": model["n"] / statistics.median(t),
                "pss_all": [model["n"] / x for x in t]} for p, t in times.items()}


# ---- running -----------------------------------------------------------------------------------------
class Log:
    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()

    def __call__(self, msg: str):
        self.stream.write(f"[{time.perf_counter() - self.t0:7.1f} s] {msg}\n")
        self.stream.flush()


def _command() -> str:
    argv = list(sys.argv)
    if argv and argv[0].endswith("__main__.py"):
        argv[0] = "python -m pyclog.tradeoff"
    elif argv and argv[0].endswith("pyclog"):
        argv[0] = "pyclog"
    return " ".join(argv)


def _save(out: Path, results: dict):
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(results, indent=1, default=_json_default))
    tmp.replace(out / "results.json")


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def grid_point(material, f: float, precision: str, plan: Plan, model: dict, device=None) -> dict:
    """One setting through the three grid measures; an unstable setting is a result, not a crash."""
    row = {"precision": precision, "young": material.young, "dt_rayleigh": f}
    calls = {
        "impact": (ms.impacts, (material, SPEEDS, f, precision), {"offset": model["impact_offset"]}),
        "column": (ms.static_column, (material, f, precision),
                   {"n": model["column_n"], "offset": model["column_offset"], "duration_rayleigh": plan.duration_rayleigh}),
        "packing": (ms.elastic_packing, (material, f, precision),
                    {"offset": model["packing_offset"], "duration_rayleigh": plan.duration_rayleigh}),
    }
    for key, (fn, args, kwargs) in calls.items():
        try:
            row[key] = fn(*args, device=device, **kwargs)
        except Exception as exc:  # noqa: BLE001 - InstabilityError and friends are recorded
            row[key] = {"error": f"{type(exc).__name__}: {exc}"}
    return row


def run_grid(plan: Plan, model: dict, log: Log, device=None) -> list[dict]:
    rows = []
    for young in plan.youngs:
        material = ms.material_with(model["material"], young=young)
        for precision in plan.precisions:
            t0 = time.perf_counter()
            for f in plan.dt_fractions:
                rows.append(grid_point(material, f, precision, plan, model, device))
            log(f"grid E = {young:.0e} Pa, {precision}: {len(plan.dt_fractions)} steps in {time.perf_counter() - t0:.0f} s")
    return rows


def reference_sizes(path: str, cfg) -> dict:
    """Avalanche sizes of the stored campaign runs with exactly this scene (float64, same step)."""
    from pyclog.results.store import read_runs

    p = Path(path)
    if not p.exists():
        return {"sizes": [], "n_censored": 0, "source": f"{shown(p)} (missing)"}
    rows = read_runs(p)
    want = cfg.flat()
    keys = ("hopper.outlet", "hopper.diameter", "grains.count", "material.young", "numerics.dt_rayleigh",
            "numerics.precision", "material.friction", "material.restitution")

    def same(r):
        return all(_close(r.get("scene." + k), want[k]) for k in keys)

    match = [r for r in rows if same(r)]
    return {"sizes": [int(r["avalanche_size"]) for r in match if r["clogged"]],
            "n_censored": sum(1 for r in match if not r["clogged"]), "source": shown(p),
            "models": sorted({r.get("model") or "unknown" for r in match}),  # the contact law of the reference
            "seeds": sorted(int(r["seed"]) for r in match)}


def _close(a, b):
    if isinstance(b, float) and isinstance(a, int | float):
        return math.isclose(a, b, rel_tol=1e-9)
    return a == b


def compare_psd(results: dict, store: str):
    """P(s) of every setting against the stored campaign (float64, 0.3 T_R), and against this sweep's
    most accurate setting (the first one); the campaign is read again, so that a report rewritten
    later uses every run it holds by then."""
    hop = results.get("hopper", {})
    entries = hop.get("psd", [])
    if not entries:
        return
    small = get_preset("small")
    ref = reference_sizes(store, hm.with_setting(small, "float64", 0.3))
    hop["reference"] = {k: v for k, v in ref.items() if k not in ("sizes", "seeds")}
    hop["reference"]["n"] = len(ref["sizes"])
    hop["reference"]["seeds"] = f"{min(ref['seeds'])}-{max(ref['seeds'])}" if ref.get("seeds") else "-"
    ref_sizes = np.array(ref["sizes"])
    best = np.array(entries[0]["sizes"])
    hop["best"] = {"precision": entries[0]["precision"], "dt_rayleigh": entries[0]["dt_rayleigh"], "n": len(best)}
    for e in entries:
        s = np.array(e["sizes"])
        if len(s) + e["censored"] < 1:
            continue
        if len(ref_sizes) >= 30:
            e["vs_reference"] = hm.compare_distributions(s, ref_sizes, e["censored"], ref["n_censored"])
        if e is not entries[0] and len(best) >= 2:
            e["vs_best"] = hm.compare_distributions(s, best, e["censored"], entries[0]["censored"])


def run_hopper(plan: Plan, log: Log, results: dict, out: Path, device=None):
    small = get_preset("small")
    hop = results.setdefault("hopper", {"psd": [], "settled": [], "beverloo": []})
    for precision, f, n_runs in plan.psd:
        cfg = hm.with_setting(small, precision, f)
        seeds = range(100001, 100001 + n_runs)
        try:
            runs = hm.hopper_runs(cfg, seeds, batch=plan.batch, device=device)
        except InstabilityError as exc:  # the engine refused the setting: a result, not a crash
            hop["psd"].append({"precision": precision, "dt_rayleigh": f, "young": small["material"]["young"], "runs": n_runs,
                               "clogged": 0, "censored": 0, "end_reasons": {"unstable": n_runs}, "sizes": [],
                               "wall_s": float("nan"), "particle_steps": 0, "settled": {}, "unstable": exc.reason})
            log(f"P(s) {precision} dt = {f} T_R: stopped by the engine ({exc.reason})")
            _save(out, results)
            continue
        s, censored = hm.avalanche_sizes(runs)
        reasons: dict = {}
        for r in runs["results"]:
            reasons[r.end_reason] = reasons.get(r.end_reason, 0) + 1
        entry = {"precision": precision, "dt_rayleigh": f, "young": small["material"]["young"], "runs": n_runs,
                 "clogged": int(len(s)), "censored": censored, "end_reasons": reasons, "sizes": s.tolist(),
                 "wall_s": runs["wall_s"], "particle_steps": runs["particle_steps"],
                 "settled": _settled_summary(runs["settled"])}
        hop["psd"].append(entry)
        log(f"P(s) {precision} dt = {f} T_R: {n_runs} runs, <s> = {s.mean() if len(s) else float('nan'):.2f}, "
            f"{reasons}, {runs['wall_s']:.0f} s")
        compare_psd(results, plan.reference_store)
        _save(out, results)
    for precision, f, young, n in plan.settled:
        cfg = hm.with_setting(small, precision, f, young)
        try:
            runs = hm.settled_only(cfg, range(100001, 100001 + n), device=device)
        except InstabilityError as exc:
            log(f"settled packing {precision} dt = {f} T_R E = {young:.0e}: stopped by the engine ({exc.reason})")
            continue
        hop["settled"].append({"precision": precision, "dt_rayleigh": f, "young": young, "replicas": n,
                               "wall_s": runs["wall_s"], "particle_steps": runs["particle_steps"],
                               "settled": _settled_summary(runs["settled"])})
        log(f"settled packing {precision} dt = {f} T_R E = {young:.0e}: {n} replicas, {runs['wall_s']:.0f} s")
        _save(out, results)
    for precision, f in plan.beverloo:
        base = hm.with_setting(small, precision, f)
        points = []
        t0 = time.perf_counter()
        for D in plan.beverloo_outlets:
            # discharge time: long enough for 55% of the grains at half the Beverloo estimate's rate
            est = 0.58 * 1500 * math.sqrt(GRAVITY) * max((D - 1.5) * small.d, small.d) ** 2.5
            m = small["material"]["density"] * math.pi / 6 * small.d**3
            t_dis = 0.45 * plan.beverloo_grains * m / (0.75 * est)
            cfg = hm.beverloo_scene(base, D, plan.beverloo_grains, plan.beverloo_diameter, t_dis)
            try:
                runs = hm.hopper_runs(cfg, [200001], batch=1, device=device)
            except InstabilityError as exc:
                points.append({"outlet_d": D, "rate_kg_s": float("nan"), "rate_err": float("nan"), "end_reason": "unstable",
                               "exited": None, "packing_fraction": None, "wall_s": float("nan"), "particle_steps": 0,
                               "unstable": exc.reason})
                log(f"Beverloo {precision} dt = {f} T_R, D = {D} d: stopped by the engine ({exc.reason})")
                continue
            res = runs["results"][0]
            rate = hm.discharge_rate(res, cfg, 0.1, 0.4)
            st = runs["settled"].get(200001, {})
            points.append({"outlet_d": D, **rate, "end_reason": res.end_reason, "exited": res.avalanche_size,
                           "packing_fraction": st.get("packing_fraction"), "wall_s": runs["wall_s"],
                           "particle_steps": runs["particle_steps"]})
        phis = [p["packing_fraction"] for p in points if p["packing_fraction"] is not None]
        phi = float(np.mean(phis)) if phis else float("nan")
        rho_b = phi * small["material"]["density"]
        rates = [p["rate_kg_s"] for p in points]
        fit = hm.fit_beverloo([p["outlet_d"] for p in points], rates, rho_b, small.d) if np.all(np.isfinite(rates)) else {}
        hop["beverloo"].append({"precision": precision, "dt_rayleigh": f, "young": small["material"]["young"],
                                "points": points, "rho_bulk": rho_b, "fit": fit, "wall_s": time.perf_counter() - t0,
                                "grains": plan.beverloo_grains, "hopper_d": plan.beverloo_diameter})
        log(f"Beverloo {precision} dt = {f} T_R: C = {fit.get('C', float('nan')):.3f}, k = {fit.get('k', float('nan')):.2f}, "
            f"{time.perf_counter() - t0:.0f} s")
        _save(out, results)


def _settled_summary(stats: dict) -> dict:
    if not stats:
        return {}
    keys = ("mean_overlap_d", "max_overlap_d", "mean_wall_overlap_d", "packing_fraction", "coordination", "height_d")
    out = {"replicas": len(stats)}
    for k in keys:
        vals = np.array([s[k] for s in stats.values() if k in s], float)
        out[k] = float(vals.mean()) if vals.size else float("nan")
        out[k + "_sd"] = float(vals.std(ddof=1)) if vals.size > 1 else float("nan")
    out["max_overlap_d_max"] = float(max(s["max_overlap_d"] for s in stats.values()))
    return out


def run(plan: Plan, out: Path, device=None, log: Log | None = None, sections=("cost", "grid", "hopper", "specialization")) -> dict:
    from pyclog.tradeoff import specialization as sp

    log = log or Log()
    dev = select_device(device) if device is None or isinstance(device, str | int) else device
    model = scene_model(plan.scene)
    results = {"meta": {"scene": plan.scene, "quick": plan.quick, "device": device_label(dev), "version": __version__,
                        "python": platform.python_version(), "host": platform.node(), "command": _command(),
                        "started": time.strftime("%Y-%m-%d %H:%M:%S"), "n_grains": model["n"], "t_run": model["t_run"],
                        "t_run_why": model["t_run_why"], "impact_offset": model["impact_offset"],
                        "column_n": model["column_n"], "plan": {k: v for k, v in plan.__dict__.items()}},
               "timings": {}}
    try:
        from pyclog.hopper.protocol import git_commit

        results["meta"]["git_commit"] = git_commit()
    except Exception:  # noqa: BLE001 - provenance only
        pass
    t = time.perf_counter()
    if "cost" in sections:
        results["cost"] = bench_precisions(model, plan.precisions, plan.bench_steps, device=dev)
        results["timings"]["cost"] = time.perf_counter() - t
        log("cost: " + ", ".join(f"{p} {v['pss'] / 1e6:.2f} M particle-steps/s" for p, v in results["cost"].items()))
        _save(out, results)
    if "grid" in sections:
        t = time.perf_counter()
        results["grid"] = run_grid(plan, model, log, device=dev)
        results["timings"]["grid"] = time.perf_counter() - t
        _save(out, results)
    if "hopper" in sections:
        t = time.perf_counter()
        run_hopper(plan, log, results, out, device=dev)
        results["timings"]["hopper"] = time.perf_counter() - t
        _save(out, results)
    if "specialization" in sections:
        t = time.perf_counter()
        small = get_preset("small")
        results["specialization"] = {
            "steps": sp.step_cost_table(small, n_bed=model["n"], steps=plan.spec_steps, repeats=plan.spec_repeats, device=dev)}
        log("specialization: step costs done")
        _save(out, results)
        if plan.build_cache:
            results["specialization"]["builds"] = sp.build_cost_table(quick=plan.quick)
            log("specialization: build costs done")
        results["timings"]["specialization"] = time.perf_counter() - t
        _save(out, results)
    results["meta"]["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    results["meta"]["wall_s"] = log and (time.perf_counter() - log.t0)
    _save(out, results)
    return results
