"""Diagnosis of an unstable run: what the device flagged, which grains, and what the user should change.

The kernels flag a status bit (pyclog.core.constants STATUS_*) and the smallest grain id involved; the
host reads them once per block of steps (Simulation.step). Everything here runs only after a run has
failed, from the flags and the state left on the device, so it costs the stepping nothing.
"""

from __future__ import annotations

import numpy as np

from pyclog.core.constants import (
    FLAG_GRAIN,
    FLAG_OMEGA_DT,
    FLAG_STATUS,
    MESH_CONTACTS,
    NO_GRAIN,
    STATUS_DAMPING,
    STATUS_MESH_CONTACTS,
    STATUS_NAN,
    STATUS_OVERLAP,
    STATUS_SPEED,
    STATUS_UNRESOLVED,
    STUCK_STEPS,
)
from pyclog.errors import InstabilityError


def instability_error(sim, at_start: bool = False) -> InstabilityError:
    """The InstabilityError of the status the last read of sim's flags holds: what went wrong (each
    cause flagged), at which step, which grains, and what to change. at_start: flagged by the forces
    of the initial state (before any step)."""
    status, grain = int(sim._flags[FLAG_STATUS]), int(sim._flags[FLAG_GRAIN])
    omega_dt = 1e-4 * int(sim._flags[FLAG_OMEGA_DT])
    reasons = []
    if status & STATUS_NAN:
        reasons.append("NaN or Inf in a position or velocity")
    if status & STATUS_OVERLAP:
        reasons.append(f"an overlap above {sim.scene.max_overlap_fraction:g} of the grain radius")
    if status & STATUS_SPEED:
        reasons.append(f"a speed above max_speed = {sim.scene.max_speed:g} m/s (energy blow-up)")
    if status & STATUS_DAMPING:
        reasons.append("a contact damped too strongly for the step (gamma_n dt / m* > 1: the explicit "
                       "integration of the damping turns unstable; raise the restitution or reduce dt)")
    if status & STATUS_UNRESOLVED:
        reasons.append(f"a contact too stiff for the step (omega dt = {omega_dt:.4g} > max_omega_dt = "
                       f"{sim.scene.max_omega_dt:g}: a normal impact then lasts only ~{4.0 / omega_dt:.1f} steps "
                       "and its restitution is wrong, above 1 too; or a sticking tangential spring has stayed "
                       f"that stiff for {STUCK_STEPS} steps, and its motion drifts)")
    if status & STATUS_MESH_CONTACTS:
        reasons.append(f"a grain touching one mesh wall at more than {MESH_CONTACTS} places (a mesh with "
                       "folds or pockets narrower than a grain: smooth the mesh or split it into walls)")
    grains = bad_grains(sim, status, grain)
    return InstabilityError(" and ".join(reasons), sim.step_count, sim.time, grains,
                            advice(sim, status, at_start, omega_dt, grains))


def advice(sim, status: int, at_start: bool, omega_dt: float, grains: list[int]) -> str:
    """What to change, by cause: a step too long for the contacts, or grains too soft for the impacts."""
    tr = sim.scene.rayleigh_time
    step = (f"The time step dt = {sim.dt:.3g} s is {sim.dt / tr:.3g} x the Rayleigh time ({tr:.3g} s)")
    if at_start and status & STATUS_OVERLAP:
        return "The grains were inserted overlapping: place them further apart."
    if status & STATUS_UNRESOLVED:
        dt_ok = sim.dt * 0.5 / omega_dt  # omega dt = 0.5: ~8 steps per impact, e within ~2% (issue 6 sweep)
        return (f"{step}: reduce dt to {dt_ok:.3g} s ({dt_ok / tr:.3g} x the Rayleigh time, about 8 steps per "
                "impact) or less, or soften the "
                "grains (a smaller Young's modulus: omega grows as E^(2/5) v^(1/5) in an impact), or make the impacts slower.")
    if status & STATUS_OVERLAP and not status & (STATUS_NAN | STATUS_SPEED | STATUS_DAMPING):
        # the step resolves the contact (omega dt below the limit): the overlap is the model's own
        return ("The grains are too soft for the impacts: " + soft_impact_speed(sim, grains)
                + " Use stiffer grains (a larger Young's modulus: the peak overlap scales as E^(-2/5) v^(4/5)) or "
                f"slower impacts, or raise max_overlap_fraction ({sim.scene.max_overlap_fraction:g}) if such "
                "overlaps are acceptable; a smaller step does not reduce them.")
    return (f"{step}: reduce dt (0.1-0.3 x the Rayleigh time is safe) or soften the grains "
            "(smaller Young's modulus, which lengthens the contacts); also check that no grains "
            "start overlapping and that impact speeds are below max_speed.")


def soft_impact_speed(sim, grains: list[int]) -> str:
    """The head-on impact speed at which the first named pair reaches the overlap limit (Hertz)."""
    from pyclog.core import materials as mat

    if not grains:
        return ""
    sc, x = sim.scene, sim.positions()
    i, j = grains[0], None
    gaps = [(np.linalg.norm(x[i] - x[k]) - sc.radii[i] - sc.radii[k], k) for k in grains[1:]
            if sc.replica[k] == sc.replica[i]]
    if gaps and min(gaps)[0] < 0:
        j = min(gaps)[1]
    mi, ri = sc.materials[sc.material[i]], sc.radii[i]
    if j is None:  # a wall: R* = R_i, m* = m_i
        y, r_eff, m_eff, what = mat.effective_young(mi, mi), ri, sc.masses[i], f"grain {i} and a wall"
    else:
        mj, rj = sc.materials[sc.material[j]], sc.radii[j]
        y, r_eff = mat.effective_young(mi, mj), ri * rj / (ri + rj)
        m_eff, what = sc.masses[i] * sc.masses[j] / (sc.masses[i] + sc.masses[j]), f"grains {i} and {j}"
        ri = min(ri, rj)
    # the peak overlap grows as v^(4/5): invert the Hertz peak overlap of a 1 m/s impact
    v = (sc.max_overlap_fraction * ri / mat.hertz_peak_overlap(y, r_eff, m_eff, 1.0)) ** 1.25
    return f"{what} reach an overlap of {sc.max_overlap_fraction:g} R in a head-on impact at {v:.3g} m/s."


def bad_grains(sim, status: int, first: int) -> list[int]:
    """Every grain involved (at most 16 named): the kernels flag the smallest id; the rest are
    found here from the state."""
    grains = set() if first == NO_GRAIN else {first}
    x, v, on = sim.positions(), sim.velocities(), sim.active()
    if status & STATUS_NAN:
        grains |= set(np.flatnonzero(~(np.isfinite(x).all(1) & np.isfinite(v).all(1)))[:16].tolist())
    if status & STATUS_SPEED:
        grains |= set(np.flatnonzero(on & (np.linalg.norm(v, axis=1) > sim.scene.max_speed))[:16].tolist())
    if status & STATUS_OVERLAP and np.isfinite(x[on]).all():
        from scipy.spatial import cKDTree

        idx = np.flatnonzero(on)
        r, rep = sim.scene.radii, sim.scene.replica
        for a, b in cKDTree(x[idx]).query_pairs(2 * float(r.max())):
            i, j = idx[a], idx[b]
            if rep[i] != rep[j]:  # replicas share the space, not their contacts
                continue
            overlap = r[i] + r[j] - np.linalg.norm(x[i] - x[j])
            if overlap > sim.scene.max_overlap_fraction * min(r[i], r[j]):
                grains |= {int(i), int(j)}
    if status & STATUS_UNRESOLVED and first != NO_GRAIN and np.isfinite(x[on]).all():
        r, rep = sim.scene.radii, sim.scene.replica
        # the flags are read after the next drift: the partners are within the neighbour reach
        reach = r + r[first] + sim.scene.skin
        touching = on & (rep == rep[first]) & (np.linalg.norm(x - x[first], axis=1) < reach)
        grains |= set(np.flatnonzero(touching)[:16].tolist())
    return sorted(grains)[:16]
