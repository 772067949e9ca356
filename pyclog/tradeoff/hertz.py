"""Reference solutions the trade-off measures are compared with (exact for the model, float64).

- the head-on impact of two spheres (or a sphere and a wall) under the Hertz law with the paper's
  viscous damping, solved as the dimensionless ODE of pyclog.core.materials.restitution_of_beta to 1e-10:
  restitution, peak force and contact duration at any speed, size and stiffness;
- the static overlaps of a vertical column of equal spheres resting on a floor under gravity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pyclog.core import materials as mat
from pyclog.core.constants import GRAVITY


@dataclass(frozen=True)
class ImpactReference:
    restitution: float
    peak_force: float  # N, the largest total normal force (elastic + damping) during the contact
    duration: float  # s, from first touch until the overlap is zero again
    peak_overlap: float  # m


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
    sol = mat.scaled_hertz_impact(round(beta, 15), clamped)
    # duration: until the overlap is zero again (the clamped force's force-free tail included)
    duration = sol.separation_time + sol.separation_overlap / sol.restitution
    return ImpactReference(sol.restitution, sol.peak_force * k * delta0**1.5, duration * t0, sol.peak_overlap * delta0)


def column_overlaps(material: mat.Material, radius: float, n: int, g: float = GRAVITY):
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
