"""The outlet region, stated once: which grains are near the outlet and which are over the hole.

Coordinates are the hopper's (pyclog.hopper.geometry): the outlet centre at the origin, the outlet
plane z = 0, the hopper axis x = y = 0. D is the outlet diameter; lengths in m, speeds in m/s.

- near the outlet: the centre lies within one outlet diameter of the outlet centre, a 3D distance,
  sqrt(x^2 + y^2 + z^2) < D. The local clog criterion asks these grains to be at rest; the arch
  record keeps them and their contacts.
- over the hole: the centre lies more than the grain's own radius inside the rim, at any height,
  sqrt(x^2 + y^2) < D/2 - R. The clog criterion's covered test asks for one such grain; the arch
  record marks such grains of the region as over the hole.

Why that rule for over the hole, and not the centre inside the rim (sqrt(x^2 + y^2) < D/2): a grain
whose centre is more than its radius inside the rim lies wholly inside the cylinder of the hole, so
no wall can touch it once the plate is gone (the rim, the bottom and the cone all lie at
sqrt(x^2 + y^2) >= D/2): only other grains hold it up. That is what both consumers need. The clog criterion must not call a hopper
clogged because a grain of the stagnant ring rests on the rim with its centre just inside it (that
hopper has drained). The arch record looks for the grains that carry the weight held over the hole
onto the rim: a grain touching the rim is itself such a carrier, and counting it as over the hole too
would make it an arch of its own. With one rule, the grains the arch record marks over the hole
are the grains of its region that the criterion's covered test counts.

The device summary (the replica_summary kernel of clkernels/observe.cl, Simulation.replica_summary)
is the twin of these predicates: it receives its reach and hole radius from summary_parameters() and
evaluates the same expressions in the same order, sqrt(x*x + y*y + z*z) < reach,
sqrt(x*x + y*y) < hole_radius - R and the speed sqrt(vx*vx + vy*vy + vz*vz), without FMA
contraction. In float64 and mixed builds it sums in float64, so its counts and its largest speed near
the outlet equal what these predicates give on the grains read back, bitwise (summary_is_exact); a
float32 build evaluates them in float32, so a grain within rounding of a boundary may fall on the
other side there.

This module needs numpy only (the YADE hopper script imports the clog criteria, which import it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REACH_IN_D = 1.0  # near the outlet: centre within this many outlet diameters of the outlet centre


def reach(outlet_diameter: float) -> float:
    """The distance from the outlet centre within which a grain is near the outlet, m."""
    return REACH_IN_D * outlet_diameter


def hole_radius(outlet_diameter: float) -> float:
    """The radius of the hole, m (a grain is over it when its centre is more than its radius inside)."""
    return 0.5 * outlet_diameter


def summary_parameters(outlet_diameter: float) -> dict[str, float]:
    """The parameters of the device summary for an outlet of diameter D (m): the keywords of
    Simulation.replica_summary, reach and hole_radius, in m."""
    return {"reach": reach(outlet_diameter), "hole_radius": hole_radius(outlet_diameter)}


def summary_is_exact(precision: str) -> bool:
    """Whether the device summary of a build of this precision ("float64", "mixed", "float32") equals
    these predicates on the grains read back, bitwise: it sums in float64 except in float32 builds."""
    return precision != "float32"


def near_outlet(positions, outlet_diameter: float) -> np.ndarray:
    """(n,) bool: the grains near the outlet, of centres positions (n, 3), m."""
    x, y, z = positions[:, 0], positions[:, 1], positions[:, 2]
    return np.sqrt(x * x + y * y + z * z) < reach(outlet_diameter)


def over_hole(positions, radii, outlet_diameter: float) -> np.ndarray:
    """(n,) bool: the grains over the hole, of centres positions (n, 3) and radii (n,), m."""
    x, y = positions[:, 0], positions[:, 1]
    return np.sqrt(x * x + y * y) < hole_radius(outlet_diameter) - radii


def speeds(velocities) -> np.ndarray:
    """(n,) speeds |v|, m/s, of velocities (n, 3), m/s (the summary's expression)."""
    vx, vy, vz = velocities[:, 0], velocities[:, 1], velocities[:, 2]
    return np.sqrt(vx * vx + vy * vy + vz * vz)


@dataclass(frozen=True)
class OutletSummary:
    """One replica's outlet region as the device summary reduced it for an outlet of diameter
    outlet_diameter (m): near, the grains near the outlet (active, not exited); max_speed, the
    fastest of them, m/s (0 when there are none); over_hole, the grains over the hole."""

    outlet_diameter: float
    near: int
    max_speed: float
    over_hole: int

    @classmethod
    def of_replica(cls, summary, replica: int, outlet_diameter: float) -> OutletSummary:
        """Replica `replica` of a Simulation.replica_summary computed with summary_parameters(outlet_diameter)."""
        return cls(outlet_diameter, int(summary.outlet_grains[replica]), float(summary.outlet_max_speed[replica]),
                   int(summary.over_hole[replica]))
