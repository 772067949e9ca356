"""The stability observer beside the contact law: the NumPy statement (pyclog.core.law.contact_stability)
and the kernels' (contact_stability in hertz_mindlin.h) decide alike when the step can no longer follow
a contact.

Two grains meet head on; after one step (float64, where the kernel and the reference agree to ~1e-13)
the observer's omega dt and damping rate x dt are computed from the reference's state, and the limit
is put a relative 1e-7 on either side of them: the kernel must stop exactly when the reference
observer says so. 1e-7 is far above the kernel-vs-reference difference of omega dt (the overlap
delta ~ 1e-3 R carries a relative error ~ eps |x| / delta ~ 1e-13, and omega ~ delta^(1/4)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pyclog import InstabilityError, Material, Scene, Simulation
from pyclog.core.constants import FLAG_OMEGA_DT, FLAG_STATUS, STATUS_DAMPING, STATUS_UNRESOLVED
from pyclog.core.law import contact_stability, hertz_mindlin
from pyclog.core.reference import ReferenceSimulation

R = 0.5e-3


def head_on(dt, material, max_omega_dt=2.0):
    delta0 = 1e-3 * R
    return Scene(positions=[[0, 0, -R + delta0 / 2], [0, 0, R - delta0 / 2]], radii=R, materials=(material,),
                 velocities=[[0, 0, 0.5], [0, 0, -0.5]], gravity=(0, 0, 0), dt=dt, max_omega_dt=max_omega_dt,
                 allow_large_dt=True)


def observed(scene):
    """(omega dt, damping rate x dt) of the pair after one reference step."""
    ref = ReferenceSimulation(scene)
    ref.step(1)
    delta = 2 * R - float(np.linalg.norm(ref.x[0] - ref.x[1]))
    m = scene.masses
    m_eff, zero = m[0] * m[1] / (m[0] + m[1]), np.zeros(3)
    at_rest = hertz_mindlin(np.array([0.0, 0.0, 1.0]), delta, R / 2, m_eff, zero, zero, R, 0.0,
                            scene.pair_table()[0, 0], zero, 0.0)
    damping_rate, omega2, stuck = contact_stability(at_rest, m_eff, 0, math.inf)
    assert stuck == 0
    return math.sqrt(omega2) * scene.dt, damping_rate * scene.dt


def status_after_one_step(scene, device):
    sim = Simulation(scene, device=device, precision="float64")
    try:
        sim.step(1)
    except InstabilityError:
        return int(sim._flags[FLAG_STATUS]), int(sim._flags[FLAG_OMEGA_DT])
    return 0, 0


@pytest.fixture
def fp64(device):
    if not device.double_fp_config:
        pytest.skip("the comparison needs float64")
    return device


def test_omega_dt_limit_is_where_the_reference_observer_puts_it(fp64):
    glass = Material(restitution=0.9)
    dt = 0.4 * Scene(positions=[[0, 0, 0]], radii=R, materials=(glass,)).rayleigh_time
    omega_dt, _ = observed(head_on(dt, glass))
    assert 0.05 < omega_dt < 2
    below, flagged = status_after_one_step(head_on(dt, glass, omega_dt * (1 + 1e-7)), fp64)
    assert below == 0
    status, omega_dt_flag = status_after_one_step(head_on(dt, glass, omega_dt * (1 - 1e-7)), fp64)
    assert status & STATUS_UNRESOLVED and not status & STATUS_DAMPING
    assert abs(omega_dt_flag - omega_dt * 1e4) <= 1  # the kernel reports it in units of 1e-4, truncated


def test_damping_limit_is_where_the_reference_observer_puts_it(fp64):
    """gamma_n dt / m* = 1, reached with omega dt ~ 0.6 for e = 0.02 (gamma_n / m* ~ 1.6 omega): the dt
    at which the reference observer crosses 1 is found by bisection, and the kernel must stop just above it."""
    sticky = Material(restitution=0.02)
    tr = Scene(positions=[[0, 0, 0]], radii=R, materials=(sticky,)).rayleigh_time
    lo, hi = 0.01 * tr, 10 * tr
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if observed(head_on(mid, sticky))[1] < 1 else (lo, mid)
    omega_dt, rate_dt = observed(head_on(hi, sticky))
    assert omega_dt < 2 and rate_dt == pytest.approx(1, abs=1e-9)
    assert status_after_one_step(head_on(lo * (1 - 1e-7), sticky), fp64)[0] == 0
    status, _ = status_after_one_step(head_on(hi * (1 + 1e-7), sticky), fp64)
    assert status & STATUS_DAMPING
