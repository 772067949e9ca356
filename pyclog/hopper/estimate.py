"""Cost before work: how long a hopper run takes, measured on this device and a model of the run.

A run's wall time is (steps of the run) x (seconds per step). The seconds per step are measured:
the scene is built and stepped on the device (a short warm-up, then >= 200 steps or >= 2 s). The
steps of a *typical* run come from the protocol and two laws, not from the limits:

- filling lasts max(min_fill_time, 2 t_fall), t_fall = sqrt(2 h / g) the free fall from the top of
  the fill region to the hopper bottom (the factor 2: the bed bounces and settles for about as long
  as it falls; the stored campaigns settle before min_fill_time), at most max_fill_time;
- the flow lasts s / W + clog_time, at most max_discharge_time: s the typical avalanche,
  s = 36 exp(3.4 (D/d - 3)) grains, at most the grains a drained hopper loses (0.55 N on a flat
  bottom, where the rest stays beside the outlet; N in a cone), and W the Beverloo rate in grains per second,
  W = C phi sqrt(g) (D - k d)^(5/2) / (pi d^3 / 6) with phi = 0.6, C = 0.42, k = 1.3. Both laws are
  fitted to pyclog's own committed flat-hopper campaign (600 grains, D = 2.5-4 d, 300 runs each:
  mean s 7.6, 36, 220, 337; grains per second during the avalanche 115, 180, 355, 580); the paper's
  <s>(D) fit gives s = 37 at 2.5 d where pyclog measures 7.6, so it is not used.

The seconds per step are those of the fresh fill (dilute, few contacts). A packed bed costs more
per step; measured back to back on a loaded 2-core machine (PoCL, float64): 1.15x for the 600-grain
small scene, 2.5-3.4x for the 2000-grain default one, which the estimate does not include (the
load itself moved the step time by more than that during one run).

The upper bound (every run to max_fill_time + max_discharge_time) is printed beside it. Conical
hoppers at 60-75 deg clog later than this flat-bottom model says. Checked against the committed
runs (mean steps per run): flat, D = 2.5, 3, 3.5, 4 d: model / measured = 1.09, 1.01, 0.95, 1.0
(fitted there); the cone campaign (D = 3 d): 1.14, 1.17 at 0 and 30 deg, 0.44 and 0.54 at 60 and
75 deg. The upper bound is 3-9 times the measured mean.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

from pyclog.core.constants import GRAVITY as G

S_AT_3D, S_GROWTH = 36.0, 3.4  # typical avalanche: s = S_AT_3D exp(S_GROWTH (D/d - 3)), grains
BEVERLOO_C, BEVERLOO_K, BED_PACKING = 0.42, 1.3, 0.6
DRAINED_FLAT = 0.55  # fraction of the grains that leave a drained flat-bottom hopper (committed D = 4 d runs: 0.56)


@dataclass
class RunEstimate:
    """Cost of one run of a scene: steps (typical and at most) and measured seconds per step."""

    dt: float  # s
    fill_time_s: float  # simulated s, typical
    flow_time_s: float  # simulated s from the opening to the end, typical
    avalanche: float  # typical s, grains
    typical_steps: float
    max_steps: float
    s_per_step: float = float("nan")  # wall s per step on the device (nan: not measured)
    particle_steps_per_s: float = float("nan")

    @property
    def typical_s(self) -> float:
        return self.typical_steps * self.s_per_step

    @property
    def max_s(self) -> float:
        return self.max_steps * self.s_per_step

    def as_dict(self) -> dict:
        return {**asdict(self), "typical_s_per_run": self.typical_s, "max_s_per_run": self.max_s}


def beverloo_rate(cfg) -> float:
    """Grains per second through the outlet (Beverloo), 0 when the outlet is below k d."""
    d = cfg.d
    free = cfg["hopper"]["outlet"] - BEVERLOO_K * d
    if free <= 0:
        return 0.0
    return BEVERLOO_C * BED_PACKING * math.sqrt(G) * free**2.5 / (math.pi / 6 * d**3)


def typical_avalanche(cfg) -> float:
    """A typical avalanche size (grains), at most what a drained hopper loses."""
    n = cfg["grains"]["count"] * (DRAINED_FLAT if cfg["hopper"]["angle"] < 1.0 else 1.0)
    if not cfg["protocol"]["open_plate"]:
        return 0.0
    D = cfg["hopper"]["outlet"] / cfg.d
    return min(float(n), S_AT_3D * math.exp(min(S_GROWTH * (D - 3.0), 50.0)))


def run_model(cfg) -> RunEstimate:
    """Typical and largest number of steps of one run of cfg (no device needed)."""
    from pyclog.hopper.geometry import fill_region, hopper_dt

    p = cfg["protocol"]
    dt = hopper_dt(cfg)
    z_bottom, z_top, _ = fill_region(cfg)
    t_fall = math.sqrt(2 * z_top / G)
    fill = min(max(p["min_fill_time"], 2 * t_fall), p["max_fill_time"])
    s = typical_avalanche(cfg)
    rate = beverloo_rate(cfg)
    if not p["open_plate"]:
        flow = p["max_discharge_time"]
    else:
        flow = min((s / rate if rate > 0 else p["max_discharge_time"]) + p["clog_time"], p["max_discharge_time"])
    max_steps = (p["max_fill_time"] + p["max_discharge_time"]) / dt
    return RunEstimate(dt=dt, fill_time_s=fill, flow_time_s=flow, avalanche=s,
                       typical_steps=(fill + flow) / dt, max_steps=max_steps)


def measure(cfg, device=None, min_steps: int = 200, min_seconds: float = 2.0) -> RunEstimate:
    """run_model(cfg) with the seconds per step measured on the device (fresh scene, after a warm-up)."""
    from pyclog.core.engine import Simulation
    from pyclog.hopper.fill import build_scene

    est = run_model(cfg)
    sim = Simulation(build_scene(cfg, [cfg["protocol"]["seed"]]), device=device)
    sim.step(20)
    sim.finish()
    steps, t0 = 0, time.perf_counter()
    while steps < min_steps and (steps < 20 or time.perf_counter() - t0 < min_seconds):
        sim.step(20)
        sim.finish()
        steps += 20
    est.s_per_step = (time.perf_counter() - t0) / steps
    est.particle_steps_per_s = cfg["grains"]["count"] / est.s_per_step
    return est


def duration(seconds: float) -> str:
    """A duration in the unit that fits: '45 s', '12 min', '3.4 h', '2.1 days'."""
    if not math.isfinite(seconds):
        return "?"
    if seconds < 1:
        return f"{seconds:.2g} s"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def parse_duration(text: str) -> float:
    """'90', '90 s', '30 min', '2 h', '1 day' -> seconds; ValueError otherwise."""
    units = {"": 1, "s": 1, "min": 60, "h": 3600, "d": 86400, "day": 86400, "days": 86400}
    t = str(text).strip().lower().replace(" ", "")
    num = t.rstrip("abcdefghijklmnopqrstuvwxyz")
    unit = t[len(num):]
    if unit not in units or not num:
        raise ValueError(f"{text!r} is not a duration like '90 s', '30 min', '2 h'")
    return float(num) * units[unit]


def plural(n: int, word: str, many: str | None = None) -> str:
    """'1 run', '2 runs', '1 configuration'."""
    return f"{n} {word if n == 1 else (many or word + 's')}"


def describe(est: RunEstimate, runs: int = 1) -> str:
    """The one estimate line of `pyclog run`."""
    total = runs * est.typical_s
    each = "" if runs == 1 else f" per run, {duration(total)} for {plural(runs, 'run')}"
    return (f"estimate: about {duration(est.typical_s)}{each} ({est.typical_steps:.3g} steps at "
            f"{est.s_per_step * 1e3:.3g} ms/step; typical avalanche {est.avalanche:.0f} grains); "
            f"at most {duration(est.max_s)} per run if it runs to max_fill_time + max_discharge_time")
