"""Named scenes: the embedded default and the paper's configurations (Table 1 and figures 2-6).

The paper presets are GPU-sized (5000 or 40,000 glass grains at dt = 5e-7 s, 1.2e7 steps a run);
`pyclog presets` lists them with their cost in particle-steps, and `pyclog run --preset NAME
--estimate` measures this device's speed on the scene and estimates the wall time before running.
"""

from __future__ import annotations

from pyclog.datafiles import find
from pyclog.errors import ParameterError
from pyclog.hopper.config import HopperConfig, default_scene, load

PAPER_OUTLETS = (3.0, 3.25, 3.5, 3.75, 4.0)
PAPER_ANGLES = (15, 30, 45, 60, 75, 77, 80, 85)
LARGE_ANGLES = (75, 77, 80, 85)


def _preset_text(name: str) -> str:
    return find("data", "presets", f"{name}.toml").read_text()


def _fmt(x: float) -> str:
    return f"{x:g}"


def preset_changes() -> dict[str, tuple[str, dict]]:
    """name -> (description, changes to the paper base scene)."""
    out: dict[str, tuple[str, dict]] = {}
    for D in PAPER_OUTLETS:
        out[f"paper-flat-D{_fmt(D)}"] = (f"flat hopper, D = {_fmt(D)} d, 5000 grains (figs 2-5)",
                                         {"hopper.outlet": f"{_fmt(D)} d"})
    for a in PAPER_ANGLES:
        out[f"paper-cone-{a}"] = (f"conical hopper theta = {a} deg, D = 3 d, 5000 grains (fig 6)",
                                  {"hopper.angle": float(a)})
    for a in LARGE_ANGLES:
        out[f"paper-large-{a}"] = (f"conical hopper theta = {a} deg, D = 3 d, 40,000 grains (critical angle)",
                                   {"hopper.angle": float(a), "grains.count": 40000})
    return out


def names() -> list[str]:
    return ["default", "small", *preset_changes()]


def get(name: str) -> HopperConfig:
    if name == "default":
        return default_scene()
    if name == "small":
        return HopperConfig(load(_preset_text("small"), is_text=True).values, "preset small")
    table = preset_changes()
    if name not in table:
        raise ParameterError("--preset", name, f"unknown preset; `pyclog presets` lists: {', '.join(names())}")
    base = load(_preset_text("paper"), is_text=True)
    cfg = base.with_changes(table[name][1])
    return HopperConfig(cfg.values, f"preset {name}")


def describe(name: str) -> str:
    if name == "default":
        return "embedded default: 2000 soft grains (70 MPa), D0 = 10 d, D = 3 d (a laptop CPU, 1-2 min)"
    if name == "small":
        return "600 very soft grains (7 MPa), D0 = 8 d, D = 3 d: the scene of the CPU campaigns"
    return preset_changes()[name][0]


def cost(cfg: HopperConfig) -> dict:
    """Upper bound of a run's work: steps and particle-steps for the full fill + discharge time."""
    from pyclog.hopper.geometry import hopper_dt

    p = cfg["protocol"]
    steps = (p["max_fill_time"] + p["max_discharge_time"]) / hopper_dt(cfg)
    return {"steps": steps, "particle_steps": steps * cfg["grains"]["count"]}
