"""The contact law's terms, each stated once in float64: the reference twins of clkernels/hertz_mindlin.h.

Each term of the law (docs/model.md) is one function here and one kernel function of the same name
and parameters, in the same order, as OpenMM's reference interactions mirror its kernels:

    hertz_normal        the normal force F_n = k_n delta - gamma_n v_n, k_n = 4/3 Y* sqrt(R* delta)
    mindlin_stiffness   k_t = 8 G* sqrt(R* delta)
    viscous_damping     gamma = -2 sqrt(5/6) beta sqrt(k m*), for the normal and the tangential spring
    tangential_history  the spring's update: total u_t, YADE's incremental F_e, or F_e rescaled on unloading
    mindlin_tangential  the Mindlin spring k_t = 8 G* sqrt(R* delta) with damping, capped by Coulomb
    saturated_shear     a sticking contact's viscous shear saturating at mu |F_n|
    rolling_resistance  the elastic-plastic rolling spring, capped at mu_r R* |F_n| (with rolling friction)
    contact_stability   the observer beside the law: can the step follow this contact?

An added term (rolling resistance) is evaluated beside hertz_mindlin at each contact through its call
site (rolling_resistance_at, kernel and reference: the ContactSite in, its torque on i out) and declares
in TERMS all the rest it needs: its material parameters (the Material fields and scene-file keys are
made from them), its pair-table columns, its history and its build switch; kernel_prelude writes the
kernels' call sites of the terms compiled in. Adding one touches hertz_mindlin.h and this file.

A build switch of the kernels (PYCLOG_ATTRACTIVE, PYCLOG_SLIDING_YADE, PYCLOG_SPRING_INCREMENTAL with
PYCLOG_SPRING_RESCALED) is a keyword argument of the twin (attractive, sliding, spring). TERMS registers
each term once, with the build switch that compiles it, the scene option that chooses among its forms
and what it adds to the model identity (pyclog.core.model_id); Features, Scene and model_id read them
from here.

Units are SI: forces N, lengths m, velocities m/s, stiffnesses N/m, damping coefficients kg/s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from pyclog.core.constants import SHEAR_SLIDES, SHEAR_STICKS, SQRT_5_6, STUCK_STEPS
from pyclog.errors import ParameterError


class NormalForce(NamedTuple):
    f_n: float  # signed normal force along n on grain i, N (clamped at 0 unless attractive)
    k_n: float  # 4/3 Y* sqrt(R* delta), N/m
    gamma_n: float  # the normal damping coefficient, kg/s (0 undamped)
    sqrt_Rd: float  # sqrt(R* delta), m: the tangential stiffness shares it


class TangentialForce(NamedTuple):
    force: np.ndarray  # F_t on grain i, N
    shear: np.ndarray  # the spring's new history (tangential_history): u_t in m, or F_e in N
    k_t: float  # 8 G* sqrt(R* delta), N/m
    loaded: bool  # the integrated spring carries a displacement (not a head-on contact)
    mode: int  # SHEAR_STICKS or SHEAR_SLIDES


class RollingTorque(NamedTuple):
    torque: np.ndarray  # on grain i about its centre, N m
    spring: np.ndarray  # the new spring torque M_r, N m (the contact's rolling history)


class ContactResult(NamedTuple):
    force: np.ndarray  # on grain i, N
    torque: np.ndarray  # on grain i about its centre, N m
    shear: np.ndarray  # the spring's new history (u_t, m, or F_e, N)
    mode: int  # what Coulomb did
    k_n: float
    gamma_n: float
    k_t: float
    loaded: bool
    f_n: float  # the signed normal force along n, N


def viscous_damping(beta, stiffness_mass):
    """gamma = -2 sqrt(5/6) beta sqrt(k m*), kg/s (>= 0 for beta <= 0): the damping of a spring of
    stiffness k on the effective mass m*, given their product k m* (kg N/m)."""
    return -2.0 * SQRT_5_6 * beta * math.sqrt(stiffness_mass)


def mindlin_stiffness(shear_eff, sqrt_Rd):
    """k_t = 8 G* sqrt(R* delta), N/m: the tangential spring's stiffness."""
    return 8.0 * shear_eff * sqrt_Rd


def hertz_normal(delta, radius_eff, mass_eff, v_n, pair, attractive=True) -> NormalForce:
    """The damped Hertz normal force of a contact of overlap delta (> 0, m), R* (m), m* (kg) and normal
    relative velocity v_n = v_ij . n (m/s); pair = (Y*, G*, beta, mu). The normal spring's own
    stiffness dF_n/d delta = 2 Y* sqrt(R* delta) = 3/2 k_n is what the damping acts on."""
    young_eff, _shear_eff, beta, _mu = pair
    sqrt_Rd = math.sqrt(radius_eff * delta)
    k_n = 4.0 / 3.0 * young_eff * sqrt_Rd
    gamma_n = viscous_damping(beta, 2.0 * young_eff * mass_eff * sqrt_Rd)
    f_n = k_n * delta - gamma_n * v_n
    if not attractive:
        f_n = max(f_n, 0.0)
    return NormalForce(f_n, k_n, gamma_n, sqrt_Rd)


def tangential_history(h_old, n, v_t, v_ij, v_n, delta, inv_dist, k_t, dt_shear, spring="total"):
    """The tangential spring's new history h, from h_old (the previous step's, xyz), before Coulomb
    (docs/model.md, "The tangential spring"). spring (numerics.tangential_spring) says what h is:

        total        h = u_t, the total tangential displacement (m):
                     u_t <- u_t + dt (v_t - (u_t . v_ij) n / |r_ij|), F_e = -k_t(delta) u_t
        incremental  h = F_e, the elastic shear force (N), YADE's Mindlin law:
                     F_e <- turned(F_e) - k_t(delta) v_t dt
        rescaled     h = F_e, as incremental, but while the overlap falls (v_n > 0) the turned force first
                     scales as the stiffness does, F_e <- F_e k_t(delta) / k_t(delta_prev) with
                     delta_prev = delta + v_n dt (Thornton, Cummins & Cleary 2011)

    Each history is turned with the contact plane by the same rotation term and kept in it. n, v_ij,
    v_n, inv_dist, dt_shear: as for mindlin_tangential; v_t: the tangential slip (m/s); delta: the
    overlap (m); k_t: mindlin_stiffness at delta (N/m)."""
    if spring == "total":
        u = h_old + dt_shear * (v_t - (h_old @ v_ij) * inv_dist * n)
        return u - (u @ n) * n
    h = h_old - (dt_shear * (h_old @ v_ij) * inv_dist) * n
    h = h - (h @ n) * n
    if spring == "rescaled" and v_n > 0:  # unloading: k_t(delta) / k_t(delta_prev), k_t ~ sqrt(delta)
        h = h * math.sqrt(delta / (delta + dt_shear * v_n))
    return h - (k_t * dt_shear) * v_t


def spring_of_history(h, k_t, spring="total"):
    """The elastic spring force F_e (N) that a tangential history h holds (see tangential_history)."""
    return -k_t * h if spring == "total" else h


def history_of_spring(f_e, k_t, spring="total"):
    """The history that holds the spring force f_e (N): the inverse of spring_of_history (a total spring
    of zero stiffness, an overlap rounding to 0, holds nothing)."""
    if spring != "total":
        return f_e
    return -f_e / k_t if k_t > 0 else np.zeros(3)


def mindlin_tangential(n, f_n, delta, sqrt_Rd, mass_eff, v_ij, v_n, spin, inv_dist, pair, u_old, dt_shear,
                       sliding="elastic_cap", spring="total") -> TangentialForce:
    """The Mindlin spring with damping, capped by Coulomb (docs/model-sliding.md). n: unit normal from
    the partner to i; f_n, sqrt_Rd: from hertz_normal; delta: the overlap (m); v_ij = v_i - v_j;
    spin = a_i w_i + a_j w_j (m/s); inv_dist = 1/|r_ij| (0 for walls); u_old: the spring's history of
    the previous step (tangential_history: u_t in m, or F_e in N); dt_shear: the step that advances it
    (s). The returned shear is the new history."""
    _young_eff, shear_eff, beta, mu = pair
    v_t = v_ij - v_n * n - np.cross(spin, n)
    k_t = mindlin_stiffness(shear_eff, sqrt_Rd)
    u = tangential_history(u_old, n, v_t, v_ij, v_n, delta, inv_dist, k_t, dt_shear, spring)
    loaded = bool(u @ u > 0)
    f_e = spring_of_history(u, k_t, spring)
    f_t = f_e - viscous_damping(beta, k_t * mass_eff) * v_t
    f_t_max = mu * abs(f_n)
    f_e_len = float(np.linalg.norm(f_e))
    mode = SHEAR_STICKS
    if f_e_len > f_t_max or f_t_max <= 0:  # slides: the spring alone, capped along its own direction
        f_t = f_e * (f_t_max / f_e_len) if f_e_len > 0 else np.zeros(3)
        u, mode = history_of_spring(f_t, k_t, spring), SHEAR_SLIDES
    elif sliding != "yade" and float(np.linalg.norm(f_t)) > f_t_max:  # the viscous shear saturates
        f_t = saturated_shear(f_e, f_t - f_e, f_t_max)
    return TangentialForce(f_t, u, k_t, loaded, mode)


def saturated_shear(f_e, f_d, f_t_max):
    """F_e + s F_d with |F_e + s F_d| = f_t_max, 0 <= s < 1: a sticking contact's viscous shear F_d
    saturating so that spring (|F_e| <= f_t_max) and shear stay within the Coulomb limit."""
    e, d = f_e / f_t_max, f_d / f_t_max  # in units of mu |F_n|, as the kernel does
    a, b, c = float(d @ d), 2.0 * float(e @ d), float(e @ e) - 1.0
    root = math.sqrt(max(b * b - 4.0 * a * c, 0.0))
    s = (root - b) / (2.0 * a) if b < 0 and a > 0 else (-2.0 * c / (b + root) if b + root > 0 else 0.0)
    s = min(max(s, 0.0), 1.0)  # rounding can put c slightly above 0
    return f_e + s * f_d


def sticking_shear(f_e, v_t, k_t, mass_eff, pair, f_n, sliding="elastic_cap"):
    """The tangential force of a sticking contact whose spring force is f_e = -k_t u_t (N), seen at the
    slip v_t (m/s): the spring and the viscous shear, saturated under the elastic_cap rule. The branch of
    mindlin_tangential that read-backs of stored contacts (pyclog.core.contacts) need."""
    f_d = -viscous_damping(pair[2], k_t * mass_eff) * v_t
    cap = pair[3] * abs(f_n)
    if sliding != "yade" and float(np.linalg.norm(f_e + f_d)) > cap:
        return saturated_shear(f_e, f_d, cap)
    return f_e + f_d


def hertz_mindlin(n, delta, radius_eff, mass_eff, v_ij, spin, lever_i, inv_dist, pair, u_old, dt_shear,
                  attractive=True, sliding="elastic_cap", spring="total") -> ContactResult:
    """One contact's force and torque on grain i and its new u_t: hertz_normal, then (with friction)
    mindlin_tangential; lever_i = a_i, the distance from the centre of i to the contact point (m)."""
    v_n = float(v_ij @ n)
    normal = hertz_normal(delta, radius_eff, mass_eff, v_n, pair, attractive)
    if pair[3] == 0:  # no friction compiled in: no spring, no torque
        return ContactResult(normal.f_n * n, np.zeros(3), np.zeros(3), SHEAR_STICKS, normal.k_n, normal.gamma_n,
                             0.0, False, normal.f_n)
    t = mindlin_tangential(n, normal.f_n, delta, normal.sqrt_Rd, mass_eff, v_ij, v_n, spin, inv_dist, pair, u_old,
                           dt_shear, sliding, spring)
    return ContactResult(normal.f_n * n + t.force, lever_i * np.cross(t.force, n), t.shear, t.mode, normal.k_n,
                         normal.gamma_n, t.k_t, t.loaded, normal.f_n)


def rolling_resistance(n, delta, f_n, radius_eff, omega_rel, pair, mu_r, m_old, dt_shear) -> RollingTorque:
    """Rolling resistance, an elastic-plastic spring on the relative rolling (Ai et al. 2011, model C
    without its dashpot, with the rolling stiffness k_r = k_t R*^2 of Iwashita & Oda 1998).

    n, delta, radius_eff, pair: as for hertz_mindlin; f_n: its normal force (N); omega_rel = w_i - w_j
    (w_i for a wall), rad/s; mu_r: the rolling friction coefficient (1); m_old: the spring torque of the
    previous step (N m). The spring winds with the rolling part of the relative rotation (torsion about n
    excluded), M_r <- M_r - k_r w_r dt, stays in the contact plane as the normal turns, and is capped at
    full mobilisation |M_r| <= mu_r R* |F_n|. The torque on i is M_r, on the partner -M_r."""
    w_r = omega_rel - (omega_rel @ n) * n
    k_r = mindlin_stiffness(pair[1], math.sqrt(radius_eff * delta)) * radius_eff * radius_eff
    m = m_old - (k_r * dt_shear) * w_r
    m = m - (m @ n) * n
    m_max = mu_r * radius_eff * abs(f_n)
    m_len = float(np.linalg.norm(m))
    if m_len > m_max:
        m = m * (m_max / m_len) if m_len > 0 else np.zeros(3)
    return RollingTorque(m, m)


class ContactSite(NamedTuple):
    """What a contact's call site hands to an added term (twin of the kernels' ContactSite): the
    contact as hertz_mindlin saw it."""

    n: np.ndarray  # unit normal from the partner to i
    delta: float  # overlap, m
    radius_eff: float  # R* (R_i for a wall), m
    f_n: float  # the signed normal force along n (ContactResult.f_n), N
    omega_rel: np.ndarray  # w_i - w_j (w_i for a wall), rad/s
    pair: tuple  # (Y*, G*, beta, mu)
    dt_shear: float  # the step that advances the histories, s


def rolling_resistance_at(site: ContactSite, columns, history):
    """rolling_resistance at a contact's call site: (the torque on i, N m; the new spring torque M_r,
    the term's history). columns: the term's pair-table columns (mu_r); history: M_r of the step before."""
    roll = rolling_resistance(site.n, site.delta, site.f_n, site.radius_eff, site.omega_rel, site.pair, columns[0],
                              history, site.dt_shear)
    return roll.torque, roll.spring


def contact_stability(c: ContactResult, mass_eff, stuck_before, omega2_limit, friction=True):
    """(damping rate gamma_n / m* in 1/s, omega^2 of the fastest mode in 1/s^2, stuck steps) of one
    contact (docs/model.md, "Time step and the stability checks"). The step follows the contact while
    damping rate x dt <= 1 and omega dt <= max_omega_dt. stuck_before: the steps in a row the loaded
    tangential spring had been above omega2_limit = (max_omega_dt / dt)^2. The normal mode is
    dF_n/d delta / m* = 3/2 k_n / m*; the tangential spring acts on 2/7 m* (the contact points of two
    spheres, I = 2/5 m R^2), and counts once it has stayed above the limit for STUCK_STEPS steps."""
    omega2 = 1.5 * c.k_n / mass_eff
    stuck = 0
    if friction:
        omega2_t = 3.5 * c.k_t / mass_eff
        stuck = stuck_before + 1 if c.loaded and omega2_t > omega2_limit else 0
        if stuck > STUCK_STEPS:
            omega2 = max(omega2, omega2_t)
    return c.gamma_n / mass_eff, omega2, stuck


# ---- the registry: each term once, with its switch, its scene option and its part of the identity ------
@dataclass(frozen=True)
class MaterialParameter:
    """A material property that a term adds: a field of pyclog.core.materials.Material, a key of the
    [material] section of scene files (pyclog.hopper.config.SCHEMA, docs/schema.md), both checked
    against the range [lo, hi] ((lo, hi] when lo_open) declared here. symbol: how messages name it."""

    name: str
    default: float
    lo: float
    hi: float
    doc: str
    symbol: str
    unit: str = ""
    lo_open: bool = False

    @property
    def range_text(self) -> str:
        return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]"

    def check(self, where: str, value):
        """value if it lies in the range, else a ParameterError naming where.name and the range."""
        ok = (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
              and (value > self.lo if self.lo_open else value >= self.lo) and value <= self.hi)
        if not ok:
            raise ParameterError(f"{where}.{self.name}", value, f"{self.symbol} must lie in {self.range_text}")
        return value


@dataclass(frozen=True)
class PairColumn:
    """A column of the device's pair table that a term reads: name (its symbol) and mix(a, b), its
    value for a contact of materials a and b."""

    name: str
    mix: Callable[[object, object], float]


def mean_of(parameter: str) -> Callable[[object, object], float]:
    """The mix 'the mean of the two materials' values' (one material: its own value)."""
    return lambda a, b: 0.5 * (getattr(a, parameter) + getattr(b, parameter))


@dataclass(frozen=True)
class LawTerm:
    """One term of the contact law.

    kernel: the kernel function in clkernels/hertz_mindlin.h, twin of reference (same parameters, less
    the build switches); switch: the Features field that compiles it in (None: always), needed(scene):
    whether a Scene needs it; option: the Scene field choosing its form, with
    its choices (the first is the default); identity: whether the option's value is part of the model
    identity (pyclog.core.model_id); identity_at_default=False for an option added after runs were stored
    without it, so that those runs (computed under its default) keep their identity; identity_forms: forms
    of an option outside the identity that the identity names all the same (a form added later, whose
    runs must not share the identity of the older forms' runs)."""

    name: str
    kernel: str
    reference: Callable
    # An added term (site set) is evaluated beside hertz_mindlin at every grain-grain and grain-wall contact
    # and declares all it needs here: its material parameters (parameters), its pair-table columns after
    # (Y*, G*, beta, mu) (columns, packed in real4s), the real4s of history each contact keeps for it after
    # u_t (history_real4s: 0 or 1), and its call site: the kernel function site in hertz_mindlin.h,
    # (ContactSite site, pair, history) -> TermResult (its torque on i, its new history), and its twin
    # site_reference(site, columns, history) -> (torque on i, new history). Its history is a vector
    # quantity of the pair, an xyz per real4 that changes sign when i and j swap (pyclog.core.pair_lists
    # mirrors it so for the read-backs and checkpoints). Its switch is a name in Features.terms (the define
    # PYCLOG_<SWITCH>); the kernels' call sites are the macros kernel_prelude() writes. friction: it needs
    # friction (the spins are integrated only with it); title: how messages name it.
    title: str = ""
    parameters: tuple[MaterialParameter, ...] = ()
    columns: tuple[PairColumn, ...] = ()
    history_real4s: int = 0
    site: str | None = None
    site_reference: Callable | None = None
    friction: bool = False
    switch: str | None = None
    needed: Callable[[object], bool] | None = None
    option: str | None = None
    choices: tuple[str, ...] = ()
    identity: bool = False
    identity_at_default: bool = True  # False: the identity names the form only when it is not the default
    identity_forms: tuple[str, ...] = ()  # forms named even where identity is False (added after runs were stored)

    @property
    def pair_real4s(self) -> int:
        return -(-len(self.columns) // 4)

    @property
    def define(self) -> str:
        return f"PYCLOG_{self.switch.upper()}"


def _uses_columns(name: str) -> Callable[[object], bool]:
    """needed(scene) of an added term: a material pair gives one of its columns a value other than 0."""
    return lambda scene: bool((scene.term_table(name) != 0).any())


TERMS = (
    LawTerm("normal", "hertz_normal", hertz_normal, option="normal_force", choices=("attractive", "clamped")),
    LawTerm("damping", "viscous_damping", viscous_damping, switch="damping",
            needed=lambda scene: bool((scene.pair_table()[:, :, 2] != 0).any()), option="damping_map",
            choices=("paper", "calibrated", "step"), identity_forms=("step",)),
    LawTerm("tangential", "mindlin_tangential", mindlin_tangential, switch="friction",
            needed=lambda scene: bool((scene.pair_table()[:, :, 3] > 0).any()), option="sliding",
            choices=("elastic_cap", "yade"), identity=True),
    LawTerm("spring", "tangential_history", tangential_history, switch="friction",
            needed=lambda scene: bool((scene.pair_table()[:, :, 3] > 0).any()), option="tangential_spring",
            choices=("total", "incremental", "rescaled"), identity=True, identity_at_default=False),
    LawTerm("rolling", "rolling_resistance", rolling_resistance, switch="rolling", needed=_uses_columns("rolling"),
            title="rolling resistance",
            parameters=(MaterialParameter("rolling_friction", 0.0, 0.0, 1.0, "rolling resistance mu_r (grain-grain and "
                                          "grain-wall): the spring torque on the relative rolling is capped at mu_r R* "
                                          "F_n (0: none; needs friction > 0)", "rolling friction mu_r"),),
            columns=(PairColumn("mu_r", mean_of("rolling_friction")),), history_real4s=1,
            site="rolling_resistance_at", site_reference=rolling_resistance_at, friction=True),
)


def term(name: str) -> LawTerm:
    return next(t for t in TERMS if t.name == name)


def options() -> dict[str, tuple[str, ...]]:
    """{Scene field: its choices, the default first} of every term with a choice."""
    return {t.option: t.choices for t in TERMS if t.option}


def added_terms(switches=None) -> tuple[LawTerm, ...]:
    """The added terms (with a call site), in registry order; with switches, those compiled in by them."""
    return tuple(t for t in TERMS if t.site and (switches is None or t.switch in switches))


def material_parameters() -> tuple[MaterialParameter, ...]:
    """Every material parameter the terms declare, in registry order."""
    return tuple(p for t in TERMS for p in t.parameters)


def term_table(t: LawTerm, materials) -> np.ndarray:
    """(M, M, len(t.columns)) the term's pair-table columns for every pair of materials."""
    return np.array([[[c.mix(a, b) for c in t.columns] for b in materials] for a in materials]).reshape(
        len(materials), len(materials), len(t.columns))


def history_real4s(switches) -> int:
    """real4 of history per contact (HISTORY_REAL4S): u_t with its Coulomb mode, then each compiled term's."""
    return 1 + sum(t.history_real4s for t in added_terms(switches))


def pair_real4s(switches) -> int:
    """real4 per material pair (PAIR_REAL4S): (Y*, G*, beta, mu), then each compiled term's columns."""
    return 1 + sum(t.pair_real4s for t in added_terms(switches))


def out_real4s(switches) -> int:
    """real4 of pair_forces' results per contact (OUT_REAL4S): (F, delta), (C, touching), then each
    compiled term's torque on i."""
    return 2 + len(added_terms(switches))


def kernel_prelude(switches) -> str:
    """The prelude lines that size the contacts' arrays and call the compiled added terms (switches:
    Features.terms), like pyclog.core.walls.kernel_dispatch for the wall shapes. forces.cl calls

        PAIR_TERMS(site, pair, history, out)    in pair_forces: each term's torque on i into its out slot
        PAIR_TERMS_LOWER(t, out)               in grain_sum: minus each term's torque, on the pair's partner
        PAIR_TERMS_OWN(t, out)                 in grain_sum: each term's torque, on the pair's owner
        WALL_TERMS(site, pair, history, t)      in grain_sum's wall loop: each term's torque added to t

    with site a ContactSite, pair and history the contact's rows (the term's slots follow u_t and
    (Y*, G*, beta, mu) in registry order); all empty when no term is compiled in. PAIR_TERMS_FROM and
    WALL_TERMS_FROM(site, pair, old, history, ...) read the terms' histories from the row old and keep
    the new ones in history, for a contact that takes over another's history."""
    pair_calls, lower, own, wall_calls = [], [], [], []
    h, p, o = 1, 1, 2
    for t in added_terms(switches):  # the macros' parameters end in _ so that no member name is replaced
        call = f"const TermResult r{o}_ = {t.site}(s_, (pair_) + {p}, (old_)[{h}]); (hist_)[{h}] = r{o}_.history; "
        pair_calls.append(call + f"(out_)[{o}] = r{o}_.torque; ")
        lower.append(f"(t_) -= (out_)[{o}]; ")
        own.append(f"(t_) += (out_)[{o}]; ")
        wall_calls.append(call + f"(t_) += r{o}_.torque; ")
        h, p, o = h + t.history_real4s, p + t.pair_real4s, o + 1

    def block(calls):
        return "do { const ContactSite s_ = (site_); " + "".join(calls) + "} while (0)" if calls else ""

    return (f"#define HISTORY_REAL4S {history_real4s(switches)}\n#define PAIR_REAL4S {pair_real4s(switches)}\n"
            f"#define OUT_REAL4S {out_real4s(switches)}\n"
            f"#define PAIR_TERMS(site_, pair_, hist_, out_) PAIR_TERMS_FROM(site_, pair_, hist_, hist_, out_)\n"
            f"#define PAIR_TERMS_FROM(site_, pair_, old_, hist_, out_) {block(pair_calls)}\n"
            f"#define PAIR_TERMS_LOWER(t_, out_) {''.join(lower)}\n#define PAIR_TERMS_OWN(t_, out_) {''.join(own)}\n"
            f"#define WALL_TERMS(site_, pair_, hist_, t_) WALL_TERMS_FROM(site_, pair_, hist_, hist_, t_)\n"
            f"#define WALL_TERMS_FROM(site_, pair_, old_, hist_, t_) {block(wall_calls)}\n")
