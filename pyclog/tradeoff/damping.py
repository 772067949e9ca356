"""The damping maps against the step: the restitution every map returns at a given number of steps per
contact, and how it moves with the impact speed at a fixed step (`pyclog tradeoff --sections damping`).

Head-on glass impacts (70 GPa, R = 0.5 mm, e = 0.8 requested) on the OpenCL engine in float64, each at
PHASES first-touch phases (pyclog.core.damping_step.phase_grid) in one Simulation: the mean over the
phases and its range. Maps: "paper", "calibrated" (exact for the continuous law) and "step" (exact for
velocity Verlet at the reference speed; here the speed of the impacts in the steps sweep, 1 m/s in the
speed sweep), under both normal forces. Written to OUT/damping.json, OUT/damping.md,
OUT/damping_steps.png and OUT/damping_speed.png.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from pyclog.core import damping_step as ds
from pyclog.core.impact import Impact, run_impacts
from pyclog.core.materials import Material
from pyclog.errors import InstabilityError, ParameterError

MAPS = ("paper", "calibrated", "step")
NORMAL_FORCES = ("attractive", "clamped")
STEPS = (3.3, 4.0, 5.0, 6.0, 8.0, 10.0, 15.0, 20.0, 30.0, 60.0)  # steps per elastic contact at the speed
SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0)  # m/s, at the paper's step
GLASS = Material(young=70e9, restitution=0.8, friction=0.0)
RADIUS = 0.5e-3
PAPER_DT = 5e-7  # s, 0.98 T_R of this grain
STEP_SPEED = 1.0  # m/s: the impacts of the steps sweep, and the step map's reference in the speed sweep
COLORS = {"paper": "tab:blue", "calibrated": "tab:orange", "step": "tab:green"}
STYLES = {"paper": "o-", "calibrated": "s--", "step": "^-"}  # dashed: attractive paper and calibrated coincide


def measure(speed: float, dt: float, normal_force: str, damping_map: str, damping_speed: float, device=None) -> dict:
    """e of PHASES head-on impacts at one setting: mean, min, max, or the reason none was run."""
    ims = [Impact("ss", GLASS, RADIUS, speed, phase=float(p)) for p in ds.phase_grid()]
    row = {"speed": speed, "dt": dt, "steps_per_contact": ims[0].hertz()[0] / dt, "normal_force": normal_force,
           "map": damping_map, "damping_speed": damping_speed}
    try:
        res = run_impacts(ims, dt, normal_force, damping_map, device=device, precision="float64", allow_large_dt=True,
                          refuse=False, damping_speed=damping_speed)
    except (ParameterError, InstabilityError) as exc:
        return {**row, "refused": str(exc).split(" (")[0][:160]}
    e = np.array([r["e_measured"] for r in res])
    return {**row, "e_mean": float(e.mean()), "e_min": float(e.min()), "e_max": float(e.max())}


def run(out: Path, device=None, log=print, command: str = "pyclog tradeoff --sections damping") -> dict:
    t0 = time.perf_counter()
    t_c = Impact("ss", GLASS, RADIUS, STEP_SPEED).hertz()[0]
    steps = [measure(STEP_SPEED, t_c / n, nf, m, STEP_SPEED, device) for nf in NORMAL_FORCES for m in MAPS for n in STEPS]
    log(f"damping: e against steps per contact done ({time.perf_counter() - t0:.0f} s)")
    speeds = [measure(v, PAPER_DT, nf, m, STEP_SPEED, device) for nf in NORMAL_FORCES for m in MAPS for v in SPEEDS]
    log(f"damping: e against speed done ({time.perf_counter() - t0:.0f} s)")
    results = {"command": command, "steps": steps, "speeds": speeds, "wall_s": time.perf_counter() - t0,
               "setup": {"young": GLASS.young, "radius": RADIUS, "restitution": GLASS.restitution, "phases": ds.PHASES,
                         "step_speed": STEP_SPEED, "paper_dt": PAPER_DT, "precision": "float64"}}
    out.mkdir(parents=True, exist_ok=True)
    (out / "damping.json").write_text(json.dumps(results, indent=1))
    return results


def _cell(r) -> str:
    if "refused" in r:
        return "refused"
    return f"{r['e_mean']:.4f} ({r['e_min']:.3f}-{r['e_max']:.3f})"


def _table(rows, key, label) -> list[str]:
    values = sorted({r[key] for r in rows})
    head = [label] + [f"{nf} {m}" for nf in NORMAL_FORCES for m in MAPS]
    md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for x in values:
        cells = [next(_cell(r) for r in rows if r[key] == x and r["normal_force"] == nf and r["map"] == m)
                 for nf in NORMAL_FORCES for m in MAPS]
        shown = f"{x:g}" if key == "speed" else f"{x:.3g}"
        md.append("| " + " | ".join([shown, *cells]) + " |")
    return md


def _plot(path: Path, rows, key, xlabel, title, target):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharey=True)
    for ax, nf in zip(axes, NORMAL_FORCES, strict=True):
        for m in MAPS:
            pts = sorted((r[key], r["e_mean"], r["e_min"], r["e_max"]) for r in rows
                         if r["normal_force"] == nf and r["map"] == m and "e_mean" in r)
            if not pts:
                continue
            x, mean, lo, hi = (np.array(c) for c in zip(*pts, strict=True))
            ax.plot(x, mean, STYLES[m], color=COLORS[m], label=f"{m}: mean over {ds.PHASES} phases", ms=4)
            ax.fill_between(x, lo, hi, color=COLORS[m], alpha=0.15, lw=0)
        ax.axhline(target, color="k", lw=0.8, ls="--")
        ax.set_xscale("log")
        ticks = sorted({r[key] for r in rows})
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(xlabel)
        ax.set_title(f"normal_force = {nf}", fontsize=10)
        ax.grid(True, which="both", alpha=0.2)
    axes[0].set_ylabel("restitution e (band: min-max over the first-touch phase)")
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(results: dict, out: Path) -> list[str]:
    s = results["setup"]
    target = s["restitution"]
    _plot(out / "damping_steps.png", results["steps"], "steps_per_contact", "steps per elastic contact (t_c / dt)",
          f"e = {target:g} requested, head-on glass impacts at {s['step_speed']:g} m/s (step map calibrated at that "
          "speed), OpenCL float64", target)
    _plot(out / "damping_speed.png", results["speeds"], "speed", "impact speed, m/s",
          f"e = {target:g} requested at dt = {s['paper_dt']:g} s (0.98 T_R; 6.0 steps per contact at 1 m/s), "
          f"step map calibrated at {s['step_speed']:g} m/s", target)
    md = ["# Restitution against the step, every damping map", "", f"Command: `{results['command']}` ({results['wall_s']:.0f} s).",
          "", f"Head-on impacts of glass grains (E = {s['young']:g} Pa, R = {s['radius'] * 1e3:g} mm, "
          f"e = {target:g} requested), OpenCL {s['precision']}, {s['phases']} first-touch phases per setting: "
          "mean over the phases (min-max in brackets); 'refused': the map or the engine refused the setting.", "",
          f"## At {s['step_speed']:g} m/s, against steps per elastic contact", ""]
    md += _table(results["steps"], "steps_per_contact", "steps")
    md += ["", f"## At dt = {s['paper_dt']:g} s, against the impact speed (m/s; step map calibrated at "
           f"{s['step_speed']:g} m/s)", ""]
    md += _table(results["speeds"], "speed", "v")
    md += ["", "Plots: [damping_steps.png](damping_steps.png), [damping_speed.png](damping_speed.png)", ""]
    (out / "damping.md").write_text("\n".join(md))
    return ["damping.json", "damping.md", "damping_steps.png", "damping_speed.png"]


def report_only(out: Path) -> list[str]:
    path = out / "damping.json"
    return write(json.loads(path.read_text()), out) if path.exists() else []

