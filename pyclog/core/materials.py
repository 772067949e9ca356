"""Materials and the effective contact properties of a pair of them (docs/model.md, "effective values").

All quantities in SI units: density kg/m^3, Young's modulus Pa, lengths m, masses kg, times s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from pyclog.core import law
from pyclog.errors import ParameterError


def _with_term_parameters(cls):
    """The class with a field for each material parameter the law's terms declare
    (pyclog.core.law.material_parameters: name, default; checked against its range by __post_init__)."""
    for q in law.material_parameters():
        cls.__annotations__[q.name] = "float"
        setattr(cls, q.name, q.default)
        cls.__doc__ += f"    {q.name}: {q.doc}{', ' + q.unit if q.unit else ''}; {q.symbol} in {q.range_text}.\n"
    return cls


@dataclass(frozen=True)
@_with_term_parameters
class Material:
    """A grain or wall material.

    density: kg/m^3; young: Young's modulus Y in Pa; poisson: nu in (-1, 0.5);
    restitution: e in (0, 1]; friction: Coulomb coefficient mu >= 0. Then the parameters of the law's
    added terms (pyclog.core.law.TERMS):
"""

    name: str = "glass"
    density: float = 2500.0
    young: float = 70e9
    poisson: float = 0.25
    restitution: float = 0.8
    friction: float = 0.2

    def __post_init__(self):
        where = f"material '{self.name}'"
        _positive(f"{where}.density", self.density, "kg/m^3")
        _positive(f"{where}.young", self.young, "Pa")
        if not (-1.0 < self.poisson < 0.5) or not math.isfinite(self.poisson):
            raise ParameterError(f"{where}.poisson", self.poisson, "Poisson ratio must lie in (-1, 0.5)")
        if not (0.0 < self.restitution <= 1.0):
            raise ParameterError(f"{where}.restitution", self.restitution, "restitution e must lie in (0, 1]")
        if not (self.friction >= 0.0) or not math.isfinite(self.friction):
            raise ParameterError(f"{where}.friction", self.friction, "friction mu must be >= 0 and finite")
        for q in law.material_parameters():
            q.check(where, getattr(self, q.name))

    @property
    def shear_modulus(self) -> float:
        """G = Y / (2 (1 + nu)), Pa."""
        return self.young / (2.0 * (1.0 + self.poisson))


def _positive(field: str, value: float, unit: str):
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ParameterError(field, value, f"must be a finite number > 0 ({unit})")


def effective_young(a: Material, b: Material) -> float:
    """Y*: 1/Y* = (1 - nu_a^2)/Y_a + (1 - nu_b^2)/Y_b (Pa)."""
    return 1.0 / ((1.0 - a.poisson**2) / a.young + (1.0 - b.poisson**2) / b.young)


def effective_shear(a: Material, b: Material) -> float:
    """G*: 1/G* = 2 (2 - nu_a)(1 + nu_a)/Y_a + 2 (2 - nu_b)(1 + nu_b)/Y_b (Pa)."""
    return 1.0 / (
        2.0 * (2.0 - a.poisson) * (1.0 + a.poisson) / a.young
        + 2.0 * (2.0 - b.poisson) * (1.0 + b.poisson) / b.young
    )


def pair_restitution(a: Material, b: Material) -> float:
    """Restitution of an a-b contact: the mean of the two (one material: its own value)."""
    return 0.5 * (a.restitution + b.restitution)


def pair_friction(a: Material, b: Material) -> float:
    """Friction of an a-b contact: the mean of the two (one material: its own value)."""
    return 0.5 * (a.friction + b.friction)


def beta_paper(e: float) -> float:
    """beta(e) = ln e / sqrt(ln^2 e + pi^2), the paper's mapping (dimensionless, <= 0)."""
    if e >= 1.0:
        return 0.0
    return math.log(e) / math.sqrt(math.log(e) ** 2 + math.pi**2)


@dataclass(frozen=True)
class ScaledImpact:
    """A head-on Hertz impact in the units delta_0 = (m* v0^2 / K)^(2/5), t_0 = delta_0 / v0 and
    F_0 = K delta_0^(3/2), K = 4/3 Y* sqrt(R*): the same numbers for every speed, size and stiffness."""

    restitution: float  # -x' at separation
    separation_time: float  # t at separation (the overlap returns to 0, or the clamped force to 0)
    separation_overlap: float  # x at separation (> 0 only for the clamped force)
    peak_overlap: float
    peak_force: float  # the largest total normal force, elastic + damping


@lru_cache(maxsize=256)
def scaled_hertz_impact(beta: float, clamped: bool) -> ScaledImpact:
    """The head-on collision of docs/model.md's law in the continuous limit (float64, DOP853, rtol 1e-11):
    x'' = -F, F = x^(3/2) + sqrt(5) |beta| x^(1/4) x', x(0) = 0, x'(0) = 1. The grains separate when x
    returns to 0 if the normal force may turn attractive, when F first reaches 0 if it is clamped.
    Peak overlap and peak force are found as events (x' = 0, dF/dt = 0), not by sampling."""
    from scipy.integrate import solve_ivp

    c = math.sqrt(5.0) * abs(beta)

    def force(x, v):
        x = max(x, 0.0)
        f = x**1.5 + c * x**0.25 * v
        return max(f, 0.0) if clamped else f

    def rhs(_t, y):
        return [y[1], -force(y[0], y[1])]

    def separated(_t, y):
        return force(y[0], y[1]) if clamped and y[0] > 1e-12 else y[0]

    def deepest(_t, y):
        return y[1]

    def strongest(_t, y):  # dF/dt
        x, v = max(y[0], 1e-300), y[1]
        return 1.5 * x**0.5 * v + c * (0.25 * x**-0.75 * v * v - x**0.25 * force(x, v))

    separated.terminal = True
    separated.direction = deepest.direction = strongest.direction = -1
    sol = solve_ivp(rhs, (1e-9, 60.0), [1e-9, 1.0], events=[separated, deepest, strongest], method="DOP853",
                    rtol=1e-11, atol=1e-14, max_step=0.01)
    if not sol.t_events[0].size:
        raise RuntimeError(f"scaled_hertz_impact: no separation found for beta = {beta}")
    x_end, v_end = sol.y_events[0][0]
    x_peak, v_peak = sol.y_events[2][0] if sol.t_events[2].size else sol.y_events[1][0]
    return ScaledImpact(restitution=-float(v_end), separation_time=float(sol.t_events[0][0]),
                        separation_overlap=max(float(x_end), 0.0), peak_overlap=float(sol.y_events[1][0][0]),
                        peak_force=float(force(x_peak, v_peak)))


def restitution_of_beta(beta: float, clamped: bool) -> float:
    """Restitution that the Hertz law with this damping gives in a binary collision (scaled_hertz_impact):
    independent of speed, size and stiffness."""
    return scaled_hertz_impact(float(beta), bool(clamped)).restitution


@lru_cache(maxsize=256)
def beta_calibrated(e: float, clamped: bool) -> float:
    """The beta for which a binary collision gives exactly restitution e.

    With an attractive end of contact the paper's beta(e) is already exact (checked in the tests);
    with the normal force clamped at zero (YADE's choice) contacts end early and the paper's beta
    gives too large an e (0.81 for 0.8, 0.25 for 0.1), so beta is solved for here
    (the point made by Thornton et al. 2013 for the clamped case).
    """
    if e >= 1.0:
        return 0.0
    if not clamped:
        return beta_paper(e)
    from scipy.optimize import brentq

    # e(beta) falls monotonically from 1 at beta = 0; clamped contacts need beta < -1 for e < 0.135
    lo = -1.0
    while restitution_of_beta(lo, True) > e:
        lo *= 2.0
        if lo < -1e4:
            raise ParameterError("restitution", e, "too small for the clamped normal force with the calibrated "
                                 "damping map (e >= 1e-6 is needed)")
    return brentq(lambda b: restitution_of_beta(b, True) - e, lo, -1e-9, xtol=1e-14, rtol=1e-13)


def rayleigh_time(material: Material, radius: float) -> float:
    """Rayleigh time pi R sqrt(rho / G) / (0.1631 nu + 0.8766), s."""
    return math.pi * radius * math.sqrt(material.density / material.shear_modulus) / (
        0.1631 * material.poisson + 0.8766
    )


def hertz_contact_duration(young_eff: float, radius_eff: float, mass_eff: float, speed: float) -> float:
    """Elastic Hertz contact duration of a head-on impact, 2.868 (m*^2 / (R* Y*^2 v))^(1/5), s."""
    return 2.8683 * (mass_eff**2 / (radius_eff * young_eff**2 * speed)) ** 0.2


def hertz_peak_overlap(young_eff: float, radius_eff: float, mass_eff: float, speed: float) -> float:
    """Peak overlap of an elastic head-on Hertz impact, (15 m* v^2 / (16 Y* sqrt(R*)))^(2/5), m."""
    return (15.0 * mass_eff * speed**2 / (16.0 * young_eff * math.sqrt(radius_eff))) ** 0.4
