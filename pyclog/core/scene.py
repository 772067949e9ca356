"""The engine's scene: grains, materials, walls and numerics, validated once, then read-only.

Everything is SI: positions m, velocities m/s, angular velocities rad/s, radii m, masses kg,
time step s, gravity m/s^2. A scene may hold several independent *replicas* (``replica`` gives each
grain's): grains of different replicas never touch, and walls are shared, switched per replica.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pyclog.core import law
from pyclog.core import materials as mat
from pyclog.core.constants import GRAVITY
from pyclog.core.damping_step import step_beta
from pyclog.core.walls import Wall, pack_walls
from pyclog.errors import ParameterError

# the forms of the law's terms a scene chooses among (pyclog.core.law.TERMS registers them)
NORMAL_FORCE_OPTIONS = law.term("normal").choices
SLIDING_OPTIONS = law.term("tangential").choices
DAMPING_MAP_OPTIONS = law.term("damping").choices
PRECISIONS = ("float64", "float32", "mixed")

# dt above this fraction of the smallest Rayleigh time is refused unless allow_large_dt is set.
MAX_DT_RAYLEIGH_FRACTION = 1.0


def _per_grain(name, value, n, dtype):
    """A scalar for every grain, or one value per grain: anything else names the field."""
    a = np.asarray(value, dtype=dtype)
    if a.ndim == 0:
        return np.full(n, a, dtype=dtype)
    if a.shape != (n,):
        raise ParameterError(name, f"array of shape {a.shape}", f"must be one number or one per grain, shape ({n},)")
    return a


def _array(name, value, shape, dtype=float):
    a = np.array(value, dtype=dtype, copy=True)
    if a.shape != shape:
        raise ParameterError(name, f"array of shape {a.shape}", f"must have shape {shape}")
    if dtype is float and not np.all(np.isfinite(a)):
        bad = int(np.argwhere(~np.isfinite(a))[0][0])
        raise ParameterError(f"{name}[{bad}]", a[bad].tolist(), "must be finite")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Scene:
    """A validated, immutable description of a DEM system.

    positions, velocities, angular_velocities: (N, 3); radii (N,) m; material (N,) indices into
    ``materials``; replica (N,) replica indices 0..R-1; masses (N,) kg, default rho 4/3 pi R^3.
    dt: time step, s. skin: neighbour-list skin, m (default 0.1 of the largest diameter).
    normal_force: "attractive" (paper: the total normal force may pull at the end of a contact) or
    "clamped" (YADE: never attractive). damping_map: "paper" (beta(e) = ln e / sqrt(ln^2 e + pi^2))
    or "calibrated" (beta solved so that a binary collision gives exactly e under the chosen
    normal_force; identical to "paper" when attractive) or "step" (beta solved so that velocity Verlet at
    this dt returns e, averaged over the phase of first touch, for a head-on impact at damping_speed m/s
    between grains of the pair's mean size; pyclog.core.damping_step). sliding: the Coulomb rule of a sliding contact,
    "elastic_cap" (friction never does positive work on the slip) or "yade" (YADE's Mindlin law; see
    docs/model-sliding.md). tangential_spring: the tangential spring's update, "total" (the total
    displacement u_t, F_e = -k_t u_t), "incremental" (YADE's: dF_e = -k_t du_t) or "rescaled" (incremental,
    with the force scaled as k_t on unloading; docs/model.md, "The tangential spring"). exit_z / sink_z: a grain whose centre falls
    below exit_z is counted as exited (once, with its step), below sink_z it leaves the simulation.
    max_overlap_fraction: an overlap above this fraction of the smaller radius stops the run.
    max_speed: a grain faster than this (m/s) stops the run (energy blow-up).
    max_omega_dt: a contact whose fastest mode has omega dt above this stops the run, with omega^2 =
    (dF_n/d delta) / m* for the normal spring and 7/2 k_t / m* for a loaded tangential one that has
    stuck above the limit for 20 steps in a row (velocity Verlet turns unstable at omega dt = 2; a
    normal impact lasts about 4 / (omega_peak dt) steps).
    """

    positions: np.ndarray
    radii: np.ndarray
    materials: tuple[mat.Material, ...] = (mat.Material(),)
    velocities: np.ndarray | None = None
    angular_velocities: np.ndarray | None = None
    material: np.ndarray | None = None
    replica: np.ndarray | None = None
    masses: np.ndarray | None = None
    walls: tuple[Wall, ...] = ()
    gravity: tuple[float, float, float] = (0.0, 0.0, -GRAVITY)
    dt: float = 1e-7
    precision: str | None = None
    skin: float | None = None
    normal_force: str = "attractive"
    damping_map: str = "paper"
    damping_speed: float = 1.0
    sliding: str = "elastic_cap"
    tangential_spring: str = "total"
    exit_z: float | None = None
    sink_z: float | None = None
    domain: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    max_overlap_fraction: float = 0.25
    max_speed: float = 50.0
    max_omega_dt: float = 1.25
    allow_large_dt: bool = False
    n_replicas: int | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        pos = np.asarray(self.positions, float)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 1:
            raise ParameterError("positions", f"array of shape {pos.shape}", "must have shape (N, 3), N >= 1")
        n = pos.shape[0]
        set_("positions", _array("positions", pos, (n, 3)))
        radii = _per_grain("radii", self.radii, n, float)
        set_("radii", _array("radii", radii, (n,)))
        if not np.all(self.radii > 0):
            bad = int(np.argmin(self.radii))
            raise ParameterError(f"radii[{bad}]", float(self.radii[bad]), "radius must be > 0 (m)")
        zeros = np.zeros((n, 3))
        set_("velocities", _array("velocities", zeros if self.velocities is None else self.velocities, (n, 3)))
        set_("angular_velocities", _array("angular_velocities",
             zeros if self.angular_velocities is None else self.angular_velocities, (n, 3)))
        if not self.materials:
            raise ParameterError("materials", self.materials, "at least one material is needed")
        set_("materials", tuple(self.materials))
        mat_idx = np.zeros(n, np.int32) if self.material is None else _per_grain("material", self.material, n, np.int32)
        set_("material", _array("material", mat_idx, (n,), np.int32))
        if self.material.min() < 0 or self.material.max() >= len(self.materials):
            raise ParameterError("material", f"indices {self.material.min()}..{self.material.max()}",
                                 f"must index the {len(self.materials)} materials (0..{len(self.materials) - 1})")
        rep = np.zeros(n, np.int32) if self.replica is None else _per_grain("replica", self.replica, n, np.int32)
        set_("replica", _array("replica", rep, (n,), np.int32))
        if self.replica.min() < 0:
            raise ParameterError("replica", int(self.replica.min()), "replica indices must be >= 0")
        n_rep = int(self.replica.max()) + 1 if self.n_replicas is None else int(self.n_replicas)
        if n_rep <= self.replica.max():
            raise ParameterError("n_replicas", n_rep, f"must exceed the largest replica index {self.replica.max()}")
        set_("n_replicas", n_rep)
        if self.masses is None:
            dens = np.array([m.density for m in self.materials])[self.material]
            masses = dens * 4.0 / 3.0 * math.pi * self.radii**3
        else:
            masses = _per_grain("masses", self.masses, n, float)
        set_("masses", _array("masses", masses, (n,)))
        if not np.all(self.masses > 0):
            raise ParameterError("masses", float(self.masses.min()), "masses must be > 0 (kg)")
        set_("walls", tuple(self.walls))
        pack_walls(list(self.walls), len(self.materials))  # validates every wall now
        g = tuple(float(x) for x in self.gravity)
        if len(g) != 3 or not all(math.isfinite(x) for x in g):
            raise ParameterError("gravity", self.gravity, "must be three finite numbers (m/s^2)")
        set_("gravity", g)
        if self.precision is not None and self.precision not in PRECISIONS:
            raise ParameterError("precision", self.precision, f"must be one of {PRECISIONS} (or None for the default)")
        friction = self.pair_table()[:, :, 3]
        for t in law.added_terms():  # a term that turns the grains needs their spins, integrated only with friction
            used = (self.term_table(t.name) != 0).any(axis=2) & (friction <= 0) if t.friction else np.zeros(1, bool)
            if used.any():
                a, b = (int(k) for k in np.argwhere(used)[0])
                raise ParameterError(f"materials[{a}], materials[{b}]",
                                     f"{', '.join(q.name for q in t.parameters)} > 0 with friction 0",
                                     f"{t.title} needs friction > 0 (spins are integrated only with friction)")
        for option, choices in law.options().items():
            if getattr(self, option) not in choices:
                raise ParameterError(option, getattr(self, option), f"must be one of {choices}")
        skin = 0.1 * 2.0 * float(self.radii.max()) if self.skin is None else float(self.skin)
        if not (math.isfinite(skin) and skin > 0):
            raise ParameterError("skin", self.skin, "neighbour skin must be > 0 (m)")
        set_("skin", skin)
        if not (0 < self.max_overlap_fraction < 1):
            raise ParameterError("max_overlap_fraction", self.max_overlap_fraction, "must lie in (0, 1)")
        if not (self.max_speed > 0):
            raise ParameterError("max_speed", self.max_speed, "must be > 0 (m/s)")
        if not (0 < self.max_omega_dt <= 2):
            raise ParameterError("max_omega_dt", self.max_omega_dt, "must lie in (0, 2] (velocity Verlet is unstable above 2)")
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0):
            raise ParameterError("dt", self.dt, "time step must be a finite number > 0 (s)")
        limit = MAX_DT_RAYLEIGH_FRACTION * self.rayleigh_time
        if self.dt > limit and not self.allow_large_dt:
            raise ParameterError(
                "dt", self.dt,
                f"must be <= {MAX_DT_RAYLEIGH_FRACTION} x the Rayleigh time = {limit:.4g} s",
                "choose a smaller step or softer grains; set allow_large_dt=True to insist",
            )
        for name in ("exit_z", "sink_z"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ParameterError(name, v, "must be a finite height (m) or None")

    # --- derived properties -------------------------------------------------------------------
    @property
    def n_grains(self) -> int:
        return self.positions.shape[0]

    @property
    def rayleigh_time(self) -> float:
        """The smallest Rayleigh time over the grains' materials and radii, s."""
        times = [mat.rayleigh_time(self.materials[m], float(self.radii[self.material == m].min()))
                 for m in np.unique(self.material)]
        return min(times)

    def pair_table(self, terms: tuple[str, ...] = ()) -> np.ndarray:
        """(M, M, 4) table of Y*, G*, beta, mu for every material pair, computed once on the host; with
        terms (Features.terms), each of those added terms' columns after them, in real4s (the device's
        PAIR_REAL4S x 4 reals a pair: pyclog.core.law.kernel_prelude)."""
        m = len(self.materials)
        table = np.zeros((m, m, 4))
        clamped = self.normal_force == "clamped"
        for a in range(m):
            for b in range(m):
                ma, mb = self.materials[a], self.materials[b]
                e = mat.pair_restitution(ma, mb)
                beta = (mat.beta_paper(e) if self.damping_map == "paper" else step_beta(self, a, b, e)
                        if self.damping_map == "step" else mat.beta_calibrated(e, clamped))
                table[a, b] = (mat.effective_young(ma, mb), mat.effective_shear(ma, mb), beta,
                               mat.pair_friction(ma, mb))
        for t in law.added_terms(terms):
            columns = np.zeros((m, m, 4 * t.pair_real4s))
            columns[:, :, : len(t.columns)] = self.term_table(t.name)
            table = np.concatenate([table, columns], axis=2)
        return table

    def term_table(self, name: str) -> np.ndarray:
        """(M, M, k) the k pair-table columns of the added term name for every material pair (its mixes)."""
        return law.term_table(law.term(name), self.materials)

    def features(self):
        from pyclog.core.features import Features

        return Features.of(self)

    def replace(self, **changes) -> Scene:
        """A copy with some fields changed (validated again). Masses and skin that were derived (the
        defaults) are derived again from the new radii and materials; given ones are kept."""
        from dataclasses import fields

        values = {f.name: getattr(self, f.name) for f in fields(self)}
        dens = np.array([m.density for m in self.materials])[self.material]
        if "masses" not in changes and np.array_equal(self.masses, dens * 4.0 / 3.0 * math.pi * self.radii**3):
            values["masses"] = None
        if "skin" not in changes and self.skin == 0.1 * 2.0 * float(self.radii.max()):
            values["skin"] = None
        values.update(changes)
        return Scene(**values)
