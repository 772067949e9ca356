"""What every check of `pyclog validate` shares: the check record, the run context, the stored YADE
references (data/yade/), the paper's glass, and small numerical helpers."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pyclog.core.materials import Material
from pyclog.datafiles import find

REPO = Path(__file__).resolve().parent.parent.parent  # the clone (pyclog/validation/ is two below)
DATA = find("data", "yade", "normal_force.json").parent  # shipped with pyclog (wheel or clone)
YADE_SCRIPTS = REPO / "validation" / "yade"  # in the clone only (--regenerate)
DEFAULT_REPORT = Path("pyclog-validation")  # in the working folder, never into the package


@dataclass(frozen=True)
class HopperScene:
    """One hopper comparison of `pyclog validate`: the scene file both codes load, YADE's stored runs of
    it (a file in data/yade/), their seeds, and the names the report and the figures use."""

    key: str  # "small", "tail": the --hopper-scenes name
    number: int  # the check's number in the report
    toml: Path
    yade_json: str
    seeds: tuple[int, int]  # python range
    title: str
    tail_threshold: int = 40  # grains: the tail compared beside s >= N/3
    # changes to the scene for pyclog's runs alone (the walls: YADE's facets), as (key, value) pairs
    pyclog_changes: tuple = ()
    # YADE's runs of the scene from its own fills (validation/yade/hopper.py --fill yade), a file in
    # data/yade/: each code from its own fill, compared beside the runs from the same fills
    yade_own_fill_json: str | None = None

    @property
    def name(self) -> str:
        """The result key and the prefix of the figures and of pyclog's sample (hopper_pyclog.json, ...)."""
        return "hopper" if self.key == "small" else f"hopper_{self.key}"

    @property
    def group(self) -> str:
        return f"{self.number} {self.name.replace('_', ' ')}"

    @property
    def scene_file(self) -> str:
        """The scene file as the reports name it (in the repository's validation/ folder)."""
        return f"validation/{self.toml.name}"

    def pyclog_config(self):
        """The scene pyclog runs: config() with pyclog_changes."""
        cfg = self.config()
        return cfg.with_changes(dict(self.pyclog_changes)) if self.pyclog_changes else cfg

    def config(self):
        """The scene (a HopperConfig): the file in a clone; from a wheel, which has no validation/
        folder, the scene text stored with YADE's runs of it (data/yade/, the scene both codes ran)."""
        from pyclog.hopper import config

        if self.toml.exists():
            return config.load(self.toml)
        return config.load(load_json(self.yade_json)["scene_toml"], is_text=True)


HOPPER_SMALL = HopperScene("small", 4, REPO / "validation" / "hopper_small.toml", "hopper_small.json", (1, 501),
                           "a small flat hopper")  # two YADE jobs of 250 seeds, ~1 h each on one core
HOPPER_TAIL = HopperScene("tail", 5, REPO / "validation" / "hopper_tail.toml", "hopper_tail.json", (1, 301),
                          "a flat hopper whose bed can nearly drain", yade_own_fill_json="hopper_tail_yadefill.json")
# the small hopper again, pyclog's walls made of YADE's own facets (validation/yade/hopper.py's 32-gons):
# what remains between the codes once the faceting is the same
HOPPER_FACETS = HopperScene("facets", 6, REPO / "validation" / "hopper_small.toml", "hopper_small.json", (1, 501),
                            "the small flat hopper, pyclog with YADE's facet walls",
                            pyclog_changes=(("walls.segments", 32), ("walls.layout", "yade")))
HOPPER_SCENES = (HOPPER_SMALL, HOPPER_TAIL, HOPPER_FACETS)
EPS64 = float(np.finfo(np.float64).eps)
EPS32 = float(np.finfo(np.float32).eps)
ZPAIR = 2e-3  # m: sphere-sphere pairs sit this high, clear of the plane at z = 0 (R = 0.5 mm)
HEAVY = 1e30  # kg: grains this heavy keep their imposed velocities (the overlap stays as imposed)
YADE_HERTZ_FAC = 1e8  # YADE's hertzian wall/facet is a sphere of radius 1e8 R (Ig2_Facet_Sphere_ScGeom.hpp)


# ---- checks -----------------------------------------------------------------------------------
@dataclass
class Check:
    """One comparison. tol None: informational (an expected, explained difference; never fails)."""

    group: str
    name: str
    value: float  # the measured discrepancy (max over the points of the check)
    tol: float | None
    why: str  # where the tolerance (or the expected difference) comes from
    points: int = 0
    unit: str = "rel"

    at_least: bool = False  # the check passes when value >= tol (p-values)

    @property
    def passed(self) -> bool:
        if self.tol is None:
            return True
        if not math.isfinite(self.value):
            return False
        return self.value >= self.tol if self.at_least else self.value <= self.tol

    @property
    def status(self) -> str:
        if self.tol is None:
            return "info"
        return "pass" if self.passed else "**FAIL**"


@dataclass
class Context:
    device: object = None
    quick: bool = False
    report: Path = DEFAULT_REPORT
    checks: list = field(default_factory=list)
    sections: list = field(default_factory=list)  # (title, markdown)
    timings: dict = field(default_factory=dict)
    float32: bool = True
    hopper_runs: dict = field(default_factory=dict)  # pyclog's sample of each hopper scene, by HopperScene.name

    def add(self, *args, **kw) -> Check:
        c = Check(*args, **kw)
        c.value, c.points = float(c.value), int(c.points)
        c.tol = None if c.tol is None else float(c.tol)
        self.checks.append(c)
        return c


def load_json(name: str) -> dict:
    path = DATA / name
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: make it with `python -m pyclog.validate --regenerate` "
                                "(needs YADE 2023.02a on PATH) or restore it from git")
    return json.loads(path.read_text())


def rows_of(table: dict) -> list[dict]:
    return [dict(zip(table["columns"], r, strict=True)) for r in table["data"]]


def rel_err(a, b, floor=0.0):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.maximum(np.abs(b), floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(scale > 0, np.abs(a - b) / np.where(scale > 0, scale, 1.0), np.abs(a - b))
    return float(np.max(r)) if r.size else 0.0


def _simulation(scene, ctx, precision=None):
    from pyclog.core.engine import Simulation

    return Simulation(scene, device=ctx.device, precision=precision)


def glass(e=0.8, mu=0.2) -> Material:
    """The paper's material (docs/model.md Table 1), the one of data/yade/normal_force.json and restitution.json."""
    return Material("glass", density=2500.0, young=70e9, poisson=0.25, restitution=e, friction=mu)


def impacts_on(ctx: Context, impacts, dt, normal_force, damping_map, precision=None, **kw) -> list[dict]:
    """pyclog.core.impact.run_impacts on the context's device (grains up to 1e3 m/s: impacts at 5 m/s and more)."""
    from pyclog.core.impact import run_impacts

    return run_impacts(impacts, dt, normal_force, damping_map, device=ctx.device, precision=precision, max_speed=1e3, **kw)


def fmt(x, unit=""):
    """A number as the validation report prints it: 4 significant digits, or e-notation far from 1."""
    if x is None:
        return "-"
    if isinstance(x, float) and (x == 0 or 1e-3 <= abs(x) < 1e4):
        return f"{x:.4g}"
    if isinstance(x, float):
        return f"{x:.2e}"
    return str(x)


def md_table(header, rows):
    """A Markdown table of the header and the rows."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)
