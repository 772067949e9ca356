"""The "step" damping map: the beta for which the integrator, at the scene's time step, returns the
requested restitution (docs/model.md, "Normal force"; docs/tradeoff/choosing.md).

The head-on Hertz impact is the same problem for every speed, size and stiffness in the units of
pyclog.core.materials.ScaledImpact (delta_0 = (m* v^2 / K)^(2/5), t_0 = delta_0 / v, K = 4/3 Y* sqrt(R*)):
x'' = -F, F = x^(3/2) + sqrt(5) |beta| x^(1/4) x'. A time step dt is the scaled step h = dt / t_0, and the
elastic contact lasts 3.218 t_0, so h = 3.218 / (steps per contact). Velocity Verlet as the kernels
integrate it (clkernels/integrate.cl: half kick, drift, the force at the predicted velocity
v* = v(t + dt/2) + dt/2 a(t), half kick) therefore returns a restitution e_h(beta, h, phase) that depends
on the scaled step and on the phase of the first touch within a step, and on nothing else.
``discrete_impact`` is that integration, one scalar replica of the kernel's arithmetic (checked against
the OpenCL kernels and the float64 reference in tests/test_damping_step.py).

The map: beta such that the mean of e_h over PHASES uniformly spread phases is the requested e, at the
scaled step of a reference contact (``reference_step``): two grains of the pair's mean radius and mass
(a grain on a wall where only one material has grains) meeting head-on at the scene's
``damping_speed``. Other speeds see another h (h ~ v^(1/5)), so e moves with speed; the tests and
`pyclog tradeoff` state by how much. Where no beta <= 0 reaches e with the damping still resolved by
the step (the engine's checks at the reference impact: omega dt <= max_omega_dt, gamma_n dt / m* <= 1),
the map refuses the scene.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from pyclog.errors import ParameterError

SQRT5 = math.sqrt(5.0)
PHASES = 16  # first touch at (k + 1/2) / PHASES of a step, k = 0 .. PHASES - 1
ELASTIC_STEPS = 3.2183  # elastic Hertz duration in units of t_0: 2.8683 (16/9)^(1/5)


def discrete_impact(beta: float, h: float, phases, clamped: bool, max_steps: int | None = None):
    """(restitution, contact steps, peak overlap) of the scaled head-on impact integrated by velocity
    Verlet with step h = dt / t_0, for each first-touch phase in ``phases`` (the initial gap
    (2 + phase) h, as pyclog.core.impact places impacts). x: overlap / delta_0, u = x' (1 at the start);
    the force is evaluated at x(t + h) and the predicted u*, and is zero while x <= 0. The contact ends
    at the first step with x <= 0 after a touch; the restitution is then -u (0 for a contact still
    closed after max_steps, default 200 elastic durations: an overdamped attractive contact creeps
    shut). Arrays over the phases (numpy, float64)."""
    phases = np.atleast_1d(np.asarray(phases, float))
    c = SQRT5 * abs(float(beta))
    x = -(2.0 + phases) * h
    u = np.ones_like(x)
    a = np.zeros_like(x)
    touched = np.zeros(x.shape, bool)
    done = np.zeros(x.shape, bool)
    steps = np.zeros(x.shape, int)
    peak = np.zeros_like(x)
    half = 0.5 * h
    limit = max_steps if max_steps is not None else int(200.0 * ELASTIC_STEPS / h) + 10
    for _ in range(limit):
        u_half = u + half * a
        x = np.where(done, x, x + h * u_half)
        u_pred = u_half + half * a
        inside = x > 0.0
        xp = np.where(inside, x, 0.0)
        f = xp * np.sqrt(xp) + c * np.sqrt(np.sqrt(xp)) * u_pred
        if clamped:
            f = np.maximum(f, 0.0)
        a = np.where(inside & ~done, -f, 0.0)
        u = np.where(done, u, u_half + half * a)
        steps += inside & ~done
        peak = np.maximum(peak, np.where(done, 0.0, xp))
        done |= touched & ~inside
        touched |= inside
        if done.all():
            break
    return np.where(done, -u, 0.0), steps, peak


def phase_grid(n: int = PHASES) -> np.ndarray:
    return (np.arange(n) + 0.5) / n


def mean_restitution(beta: float, h: float, clamped: bool) -> float:
    """The restitution averaged over PHASES first-touch phases at scaled step h (a contact still closed
    after 20 elastic durations counts as e = 0: only a far overdamped one, which the calibration
    brackets out)."""
    return float(discrete_impact(beta, h, phase_grid(), clamped, int(20.0 * ELASTIC_STEPS / h) + 10)[0].mean())


@lru_cache(maxsize=1024)
def beta_step(e: float, h: float, clamped: bool, max_omega_dt: float = 1.25) -> float:
    """The beta <= 0 for which velocity Verlet at scaled step h returns restitution e averaged over the
    first-touch phase. ParameterError where none can: the engine would refuse the undamped contact
    (omega dt = sqrt(3/2) x^(1/4) h > max_omega_dt at its peak overlap x), e needs a damping stronger
    than the step follows (gamma_n dt / m* = sqrt(5) |beta| x^(1/4) h > 1), or even the undamped impact
    returns less than e."""
    from scipy.optimize import brentq

    if not (0.0 < e <= 1.0):
        raise ParameterError("restitution", e, "restitution e must lie in (0, 1]")
    if not (math.isfinite(h) and h > 0):
        raise ParameterError("dt", h, "the scaled step dt / t_0 must be a finite number > 0")
    steps = ELASTIC_STEPS / h
    top, _, peak = discrete_impact(0.0, h, phase_grid(), clamped)
    omega_dt = math.sqrt(1.5) * float(peak.max()) ** 0.25 * h
    if omega_dt > max_omega_dt:
        raise ParameterError("dt", h, f"too large for the 'step' damping map: {steps:.2f} steps per contact, "
                             f"omega dt = {omega_dt:.3f} > max_omega_dt = {max_omega_dt:g} at the reference "
                             "impact (the engine would stop it); choose a smaller dt (or a lower damping_speed)")
    if top.mean() < e:
        raise ParameterError("restitution", e, f"cannot be reached by the 'step' damping map at this dt: with "
                             f"{steps:.2f} steps per contact velocity Verlet returns only e = {top.mean():.4f} "
                             "without damping; choose a smaller dt, or another damping_map")
    if e == 1.0 or top.mean() == e:
        return 0.0
    # the bracket: from near the continuous law's beta outwards, but only where the engine follows the
    # damping, gamma_n dt / m* <= 1 at the undamped peak overlap (damping only lowers the peak), beyond
    # which explicit damping turns unstable
    from pyclog.core.materials import beta_calibrated

    limit = -1.0 / (SQRT5 * float(peak.max()) ** 0.25 * h)
    lo = max(1.5 * beta_calibrated(e, clamped) - 0.01, limit)
    while not (e_lo := mean_restitution(lo, h, clamped)) <= e:
        if lo == limit:
            raise ParameterError("restitution", e, f"too low for the 'step' damping map at this dt: with "
                                 f"{steps:.2f} steps per contact the strongest damping the step can follow (beta = "
                                 f"{lo:.4f}, gamma_n dt / m* = 1) returns e = {e_lo:.4f}; choose a smaller dt, or "
                                 "another damping_map")
        lo = max(2.0 * lo, limit)
    beta = float(brentq(lambda b: mean_restitution(b, h, clamped) - e, lo, 0.0, xtol=1e-13, rtol=1e-12))
    return beta


def scaled_step(dt: float, young_eff: float, radius_eff: float, mass_eff: float, speed: float) -> float:
    """h = dt / t_0 of a head-on impact at relative normal speed ``speed`` (m/s): t_0 = delta_0 / v,
    delta_0 = (m* v^2 / K)^(2/5), K = 4/3 Y* sqrt(R*) (Pa, m, kg, s)."""
    k = 4.0 / 3.0 * young_eff * math.sqrt(radius_eff)
    delta0 = (mass_eff * speed**2 / k) ** 0.4
    return dt * speed / delta0


def reference_contact(scene, a: int, b: int):
    """(R*, m*) of the pair's reference contact, m and kg: the mean radius and mass of the grains of
    material a against those of b, or against a wall (R* = R, m* = m) where only one of the two has grains;
    None where neither has grains (no contact uses the pair)."""
    side = []
    for k in (a, b):
        sel = scene.material == k
        side.append((float(scene.radii[sel].mean()), float(scene.masses[sel].mean())) if sel.any() else None)
    if side[0] is None and side[1] is None:
        return None
    if side[0] is None or side[1] is None:
        return side[0] or side[1]
    (ra, ma), (rb, mb) = side
    return ra * rb / (ra + rb), ma * mb / (ma + mb)


def step_beta(scene, a: int, b: int, e: float) -> float:
    """The 'step' map's beta of the material pair (a, b) of a Scene with restitution e (its docstring: the
    reference contact at scene.damping_speed, the scene's dt and normal_force)."""
    from pyclog.core import materials as mat

    clamped = scene.normal_force == "clamped"
    speed = scene.damping_speed
    if not (isinstance(scene.dt, int | float) and math.isfinite(scene.dt) and scene.dt > 0):
        raise ParameterError("dt", scene.dt, "time step must be a finite number > 0 (s)")
    if not (0 < scene.max_omega_dt <= 2):
        raise ParameterError("max_omega_dt", scene.max_omega_dt, "must lie in (0, 2] (velocity Verlet is unstable above 2)")
    if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
        raise ParameterError("damping_speed", speed, "the 'step' damping map's reference impact speed must be a "
                             "finite number > 0 (m/s)")
    ref = reference_contact(scene, a, b)
    if ref is None:  # a wall-wall pair: no contact uses it
        return mat.beta_calibrated(e, clamped)
    h = scaled_step(scene.dt, mat.effective_young(scene.materials[a], scene.materials[b]), ref[0], ref[1], speed)
    try:
        return beta_step(float(e), round(h, 12), clamped, float(scene.max_omega_dt))
    except ParameterError as exc:  # the scene's field, with the pair and its reference impact
        field = "dt" if exc.field == "dt" else f"materials[{a}], materials[{b}] restitution"
        raise ParameterError(field, scene.dt if exc.field == "dt" else e,
                             f"{exc.allowed} (damping_map 'step', materials[{a}] with materials[{b}] at "
                             f"damping_speed = {speed:g} m/s, dt = {scene.dt:.4g} s)") from None
