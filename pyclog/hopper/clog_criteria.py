"""When the flow of one replica has stopped, and whether what stopped it is a clog.

A criterion looks at one replica's grains that are still in the hopper (not yet exited), or at the
device's summary of its outlet region where that tells it all it needs, and at the time since the
last exit. It answers nothing (still flowing), "clogged" or "drained". The formulas
(docs/clog-criteria.md states them with the reasons; the outlet region, near the outlet and over
the hole, is defined once in pyclog.hopper.outlet_region):

- quiet: no grain has exited for ``clog_time`` (s); every criterion needs it.
- "local" (the default): every grain near the outlet (centre within one outlet diameter D of the
  outlet centre) is slower than ``rest_speed`` (m/s): ``max |v_i| < rest_speed`` over ``|x_i| < D``
  (true when there is no such grain).
- "global": the whole replica is at rest: the mean kinetic energy per remaining grain,
  translation + rotation, ``sum_i (m_i |v_i|^2 / 2 + I_i |w_i|^2 / 2) / n < clog_energy x m g d``,
  with m the mass of a grain of diameter d (the same scale as the settling test of the fill).
- covered: some grain is over the hole, its centre more than its radius inside the rim,
  ``sqrt(x_i^2 + y_i^2) < D/2 - R_i``, at any height (an arch may stand above the outlet).

The local rest test and the covered test read an OutletSummary (the device's counts) as well as
Grains; the global rest test needs the grains (the summary's energy also counts grains that have
exited but not yet sunk).

quiet and at rest and covered: "clogged"; quiet and at rest with nothing over the hole: "drained"
(the flow stopped with the outlet open, a stagnant ring beside it), censored under every criterion.

Confirmation (``confirm_time`` > 0 s): a detected stop is only a candidate. The run goes on for
confirm_time; one exit in that time is a restart (the candidate is dropped, the restart counted, and
the search for the first clog goes on); no exit in that time confirms it, with the avalanche size
and reason of the detection. A candidate detected before max_discharge_time is confirmed even if
confirming runs past it.

ClogWatch holds that bookkeeping for one replica and one criterion; several watches can follow one
trajectory (the criterion only ends a run, it never changes the motion), which is how
``pyclog clogstudy`` measures every criterion on the same runs. This module needs numpy only (the
YADE hopper script imports it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pyclog.core.constants import GRAVITY as G
from pyclog.core.constants import SPHERE_INERTIA
from pyclog.hopper.outlet_region import OutletSummary, near_outlet, over_hole, speeds

CRITERIA = ("local", "global")
STOPPED = ("clogged", "drained")


@dataclass(frozen=True)
class Criterion:
    """One clog test with its parameters (SI units: s, m/s, m, kg)."""

    name: str  # "local" or "global"
    clog_time: float  # s without an exit before a stop can be called
    rest_speed: float  # m/s, "local": the speed every outlet grain must be below
    clog_energy: float  # "global": mean kinetic energy per grain below this x m g d
    outlet_diameter: float  # D, m
    grain_diameter: float  # d, m
    grain_mass: float  # m of a grain of diameter d, kg
    confirm_time: float = 0.0  # s; 0: a detected stop ends the run at once

    def __post_init__(self):
        if self.name not in CRITERIA:
            raise ValueError(f"clog criterion {self.name!r}: must be one of {list(CRITERIA)}")

    @classmethod
    def from_config(cls, cfg, **changes) -> Criterion:
        """The criterion of a validated scene (protocol.clog_criterion and its parameters), with
        keyword changes (e.g. clog_time=0.2) for a study of the choices."""
        p = cfg["protocol"]
        d = cfg.d
        kw = dict(name=p["clog_criterion"], clog_time=p["clog_time"], rest_speed=p["rest_speed"],
                  clog_energy=p["clog_energy"], outlet_diameter=cfg["hopper"]["outlet"], grain_diameter=d,
                  grain_mass=cfg["material"]["density"] * math.pi / 6 * d**3, confirm_time=p["confirm_time"])
        kw.update(changes)
        return cls(**kw)

    @property
    def energy_threshold(self) -> float:
        """clog_energy x m g d, J (the "global" bound on the mean kinetic energy per grain)."""
        return self.clog_energy * self.grain_mass * G * self.grain_diameter

    def label(self) -> str:
        rest = (f"rest_speed {self.rest_speed:g} m/s" if self.name == "local"
                else f"clog_energy {self.clog_energy:g} m g d")
        conf = f", confirm {self.confirm_time:g} s" if self.confirm_time > 0 else ""
        return f"{self.name}, clog_time {self.clog_time:g} s, {rest}{conf}"


@dataclass
class Grains:
    """The grains of one replica still in the hopper (not exited): outlet centre at the origin, z up.

    positions (n, 3) m; velocities (n, 3) m/s; radii (n,) m; masses (n,) kg; angular_velocities
    (n, 3) rad/s (only the "global" criterion reads them; None counts as no rotation).
    """

    positions: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    masses: np.ndarray
    angular_velocities: np.ndarray | None = None


def outlet_at_rest(c: Criterion, g: Grains | OutletSummary) -> bool:
    """"local": every grain near the outlet slower than rest_speed (true when there is none)."""
    if isinstance(g, OutletSummary):
        return g.near == 0 or g.max_speed < c.rest_speed
    near = near_outlet(g.positions, c.outlet_diameter)
    if not near.any():
        return True
    return bool(np.max(speeds(g.velocities[near])) < c.rest_speed)


def mean_kinetic_energy(g: Grains) -> float:
    """Mean kinetic energy per grain (translation + rotation of solid spheres, I = 2/5 m R^2), J; 0 for none."""
    n = len(g.radii)
    if n == 0:
        return 0.0
    e = 0.5 * g.masses * (g.velocities**2).sum(1)
    if g.angular_velocities is not None:
        e = e + 0.5 * SPHERE_INERTIA * g.masses * g.radii**2 * (g.angular_velocities**2).sum(1)
    return float(e.sum() / n)


def bed_at_rest(c: Criterion, g: Grains) -> bool:
    """"global": the mean kinetic energy per remaining grain below clog_energy x m g d."""
    if not isinstance(g, Grains):
        raise TypeError("the global rest test needs the grains, not a summary of the outlet")
    return mean_kinetic_energy(g) < c.energy_threshold


def outlet_covered(c: Criterion, g: Grains | OutletSummary) -> bool:
    """Some grain over the hole: centre more than its radius inside the rim, at any height."""
    if isinstance(g, OutletSummary):
        return g.over_hole > 0
    return bool(over_hole(g.positions, g.radii, c.outlet_diameter).any())


def summary_answers(c: Criterion, outlet: OutletSummary | None) -> bool:
    """Whether classify(c, ...) can read the outlet summary instead of the grains: the local rest test
    and the covered test need only it, when it was computed for this criterion's outlet."""
    return outlet is not None and c.name == "local" and outlet.outlet_diameter == c.outlet_diameter


def stopped(c: Criterion, g: Grains | OutletSummary) -> bool:
    """The rest test of the criterion (without the no-exit time)."""
    return outlet_at_rest(c, g) if c.name == "local" else bed_at_rest(c, g)


def classify(c: Criterion, quiet_for: float, g: Grains | OutletSummary) -> str | None:
    """None (flowing), "clogged" or "drained", for grains g (or the outlet summary, where
    summary_answers) after quiet_for s without an exit."""
    if quiet_for < c.clog_time or not stopped(c, g):
        return None
    return "clogged" if outlet_covered(c, g) else "drained"


@dataclass
class Decision:
    """How a watch ended. reason: "clogged", "drained", "emptied" or "max_discharge_time";
    avalanche_size: grains exited (s); time_s: simulated time of the decision (from t = 0);
    detected_s: when the stop was first seen (equal to time_s without confirmation); restarts:
    candidates dropped because a grain exited while confirming."""

    reason: str
    avalanche_size: int
    time_s: float
    detected_s: float
    restarts: int

    @property
    def clogged(self) -> bool:
        return self.reason == "clogged"


class ClogWatch:
    """One criterion following one replica from the opening of the plate. Call exits() then poll()
    at every protocol check; decision is set once it has ended."""

    def __init__(self, criterion: Criterion, t_open: float):
        self.criterion = criterion
        self.last_exit_t = t_open
        self.count = 0
        self.candidate: tuple[str, float] | None = None  # (reason, time detected)
        self.restarts = 0
        self.decision: Decision | None = None

    def exits(self, t: float, count: int):
        """The replica's exit count at time t (s)."""
        if self.decision is None and count > self.count:
            self.count, self.last_exit_t = int(count), t
            if self.candidate is not None:  # the flow restarted: not a first clog
                self.candidate = None
                self.restarts += 1

    @property
    def confirming(self) -> bool:
        return self.decision is None and self.candidate is not None

    def due(self, t: float) -> bool:
        """Whether poll() at time t will test the outlet (the grains or the outlet summary)."""
        return self.decision is None and self.candidate is None and t - self.last_exit_t >= self.criterion.clog_time

    def needs_grains(self, t: float, outlet: OutletSummary | None = None) -> bool:
        """Whether poll() at time t will look at the grains (they are read from the device only then):
        it is due and the outlet summary, if any, cannot answer the criterion (summary_answers)."""
        return self.due(t) and not summary_answers(self.criterion, outlet)

    def poll(self, t: float, grains: Grains | OutletSummary | None) -> Decision | None:
        """grains: the replica's grains in the hopper, or its outlet summary where summary_answers
        (None when not due)."""
        c = self.criterion
        if self.decision is not None:
            return self.decision
        if self.candidate is not None:
            reason, t0 = self.candidate
            if t - t0 >= c.confirm_time:
                self.decision = Decision(reason, self.count, t, t0, self.restarts)
            return self.decision
        if grains is None or t - self.last_exit_t < c.clog_time:
            return None
        reason = classify(c, t - self.last_exit_t, grains)
        if reason is not None:
            if c.confirm_time > 0:
                self.candidate = (reason, t)
            else:
                self.decision = Decision(reason, self.count, t, t, self.restarts)
        return self.decision

    def end(self, t: float, reason: str) -> Decision:
        """Ends an undecided watch for a reason outside the criterion ("emptied", "max_discharge_time")."""
        if self.decision is None:
            self.decision = Decision(reason, self.count, t, t, self.restarts)
        return self.decision
