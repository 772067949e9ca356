"""Reference solutions the trade-off measures are compared with (exact for the model, float64).

- the head-on impact of two spheres (or a sphere and a wall) under the Hertz law with the paper's
  viscous damping, solved as the dimensionless ODE of pyclog.materials.restitution_of_beta to 1e-10:
  restitution, peak force and contact duration at any speed, size and stiffness;
- the static overlaps of a vertical column of equal spheres resting on a floor under gravity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from .. import materials as mat


@dataclass(frozen=True)
class ImpactReference:
    restitution: float
    peak_force: float  # N, the largest total normal force (elastic + damping) during the contact
    duration: float  # s, from first touch until the overlap is zero again
    peak_overlap: float  # m


@lru_cache(maxsize=64)
def _scaled_impact(beta: float, clamped: bool) -> tuple[float, float, float, float]:
    """(e, peak force, duration, peak overlap) of x'' = -(x^1.5 + sqrt(5)|beta| x^0.25 x'), x(0) = 0,
    x'(0) = 1 (units delta_0 = (m* v^2 / K)^(2/5), t_0 = delta_0 / v, F_0 = K delta_0^1.5)."""
    import numpy as np
    from scipy.integrate import solve_ivp

    c = math.sqrt(5.0) * abs(beta)

    def force(x, v):
        x = max(x, 0.0)
        f = x**1.5 + c * x**0.25 * v
        return max(f, 0.0) if clamped else f

    def rhs(_t, y):
        return [y[1], -force(y[0], y[1])]

    def ended(_t, y):
        if clamped and y[0] > 1e-12:
            return force(y[0], y[1])
        return y[0]

    ended.terminal, ended.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 60.0), [0.0, 1.0], events=ended, method="DOP853", rtol=1e-11, atol=1e-14,
                    max_step=0.002, dense_output=True)
    if not sol.t_events[0].size:
        raise RuntimeError(f"no separation found for beta = {beta}")
    t_end = float(sol.t_events[0][0])
    e = -float(sol.y_events[0][0][1])
    t = np.linspace(0.0, t_end, 20001)
    x, v = sol.sol(t)
    f = np.array([force(a, b) for a, b in zip(x, v, strict=True)])
    return e, float(f.max()), t_end, float(x.max())


def impact_reference(material: mat.Material, radius_eff: float, mass_eff: float, speed: float,
                     normal_force: str = "attractive", damping_map: str = "paper") -> ImpactReference:
    """The model's exact head-on impact at relative normal speed ``speed`` (m/s)."""
    young = mat.effective_young(material, material)
    clamped = normal_force == "clamped"
    e = material.restitution
    beta = mat.beta_paper(e) if damping_map == "paper" else mat.beta_calibrated(e, clamped)
    k = 4.0 / 3.0 * young * math.sqrt(radius_eff)
    delta0 = (mass_eff * speed**2 / k) ** 0.4
    t0 = delta0 / speed
    e_ref, f_hat, t_hat, x_hat = _scaled_impact(round(beta, 15), clamped)
    return ImpactReference(e_ref, f_hat * k * delta0**1.5, t_hat * t0, x_hat * delta0)


def column_overlaps(material: mat.Material, radius: float, n: int, g: float = 9.81):
    """Static overlaps of a column of n equal spheres on a floor: [floor, contact 1-2, ..., (n-1)-n], m.

    The contact below grain k (from the bottom, k = 0 .. n-1) carries the weight of the n - k grains
    above it; Hertz: F = 4/3 Y* sqrt(R*) delta^1.5 with R* = R/2 between grains and R* = R at the floor.
    """
    young = mat.effective_young(material, material)
    m = material.density * 4.0 / 3.0 * math.pi * radius**3
    out = []
    for k in range(n):
        load = (n - k) * m * g
        r_eff = radius if k == 0 else radius / 2
        out.append((load / (4.0 / 3.0 * young * math.sqrt(r_eff))) ** (2.0 / 3.0))
    return out


def hertz_energy(young_eff: float, radius_eff: float, overlap):
    """Elastic energy stored in a Hertz contact, 8/15 Y* sqrt(R*) delta^2.5, J (overlap may be an array)."""
    import numpy as np

    d = np.clip(np.asarray(overlap, float), 0.0, None)
    return 8.0 / 15.0 * young_eff * np.sqrt(radius_eff) * d**2.5
