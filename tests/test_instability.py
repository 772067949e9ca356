"""Runs that leave the range where the numbers mean anything stop with an InstabilityError that says
where (step, time, grains) and what to change."""

from __future__ import annotations

import numpy as np
import pytest

from pyclog import InstabilityError, Material, Plane, Scene, Simulation

R = 0.5e-3


def check_message(err, sim, grains_involved):
    message = str(err)
    assert err.step == sim.step_count
    assert err.time_s == pytest.approx(err.step * sim.dt, rel=1e-12)
    assert f"at step {err.step} " in message and f"(t = {err.time_s:.6g} s)" in message
    assert err.grains and set(err.grains) <= set(grains_involved)
    assert "grain(s) " + ", ".join(str(g) for g in err.grains[:8]) in message
    return message


@pytest.mark.parametrize("dt_factor", [20.0, 100.0])
def test_far_too_large_time_step(device, precision, dt_factor):
    """Glass grains colliding at 1 m/s with dt = 20 or 100 Rayleigh times (allow_large_dt): the
    overlap jumps to percents of R in one step and the repulsion throws the grains out faster than
    max_speed; the contact is far too stiff for the step (omega dt >> max_omega_dt). The run stops at the
    step it happens (contact starts at step 5)."""
    tr = Scene(positions=[[0, 0, 0]], radii=R).rayleigh_time
    dt = dt_factor * tr
    gap = 4.5 * 1.0 * dt  # approach speed 1 m/s: first overlap after 5 steps
    scene = Scene(positions=[[0, 0, -R - gap / 2], [0, 0, R + gap / 2]], radii=R,
                  velocities=[[0, 0, 0.5], [0, 0, -0.5]], gravity=(0, 0, 0), dt=dt, allow_large_dt=True)
    sim = Simulation(scene, device=device, precision=precision)
    with pytest.raises(InstabilityError) as info:
        sim.step(1000)
    err = info.value
    message = check_message(err, sim, {0, 1})
    assert 5 <= err.step <= 7, "detected within two steps of the first contact"
    assert any(word in err.reason for word in ("max_speed", "overlap", "NaN", "damped too strongly", "too stiff"))
    # the fix: the time step and the stiffness
    assert "reduce dt" in message and "Rayleigh time" in message and "Young's modulus" in message
    assert f"{dt / tr:.3g} x the Rayleigh time" in message


def test_large_time_step_in_a_dense_cluster(device, dense_cluster):
    """A dense glass cluster at 5 Rayleigh times blows up within a few steps (measured: step 3; at 3
    Rayleigh times it survives 200 steps with its kinetic energy growing); the named grains are real
    grain ids and the advice is about dt and stiffness."""
    rng = np.random.default_rng(3)
    x, r = dense_cluster(rng, 60, radius=R, max_overlap=0.002)
    scene = Scene(positions=x, radii=r, velocities=rng.normal(0, 0.1, (len(r), 3)), gravity=(0, 0, 0), dt=1e-6,
                  allow_large_dt=True)
    scene = scene.replace(dt=5 * scene.rayleigh_time)
    sim = Simulation(scene, device=device)
    with pytest.raises(InstabilityError) as info:
        sim.step(200)
    message = check_message(info.value, sim, range(len(r)))
    assert "reduce dt" in message and "soften the grains" in message


def test_grains_inserted_deeply_overlapping(device, precision):
    """Grains 1 and 2 overlap by 0.6 R (above max_overlap_fraction = 0.25): the Simulation refuses to
    start, at step 0, naming both grains of the pair and telling to place them apart."""
    scene = Scene(positions=[[0, 0, 0], [5 * R, 0, 0], [6.4 * R, 0, 0]], radii=R, gravity=(0, 0, 0))
    with pytest.raises(InstabilityError) as info:
        Simulation(scene, device=device, precision=precision)
    err = info.value
    assert err.step == 0 and err.time_s == 0.0
    assert err.grains == [1, 2]  # both grains of the overlapping pair
    assert "overlap above 0.25" in err.reason
    assert "at step 0 (t = 0 s), grain(s) 1, 2." in str(err) and "inserted overlapping" in str(err)
    assert "further apart" in str(err)


def test_grain_inserted_deep_in_a_wall(device, precision):
    """A grain half-way through a plane (overlap 0.5 R) is refused at the start, named by its id."""
    scene = Scene(positions=[[0, 0, 2 * R], [3 * R, 0, 2 * R], [0, 3 * R, 0.5 * R]], radii=R,
                  materials=(Material(young=70e6),), walls=(Plane(),))
    with pytest.raises(InstabilityError) as info:
        Simulation(scene, device=device, precision=precision)
    assert info.value.grains == [2] and info.value.step == 0
    assert "grain(s) 2." in str(info.value)


def test_a_contact_too_stiff_for_the_step_names_its_grains_and_a_step_that_works(device):
    """70 MPa grains meeting at 5 m/s with dt = 1 Rayleigh time (allowed): the contact lasts ~2 steps
    (omega dt = 1.7 at its peak, above max_omega_dt = 1.25; measured e = 2.1 for e = 0.8 before the
    check). Two replicas share the same space, only replica 1 has the impact: the error names its two
    grains only, and the dt it suggests (omega dt = 0.5) runs the same impact without error and with e
    within 3% (the first-order step error of the damping at 8 steps per contact: measured 2%)."""
    from pyclog.core import materials as mat

    m = Material(young=70e6, friction=0.0)
    tr = mat.rayleigh_time(m, R)
    still = [[0, 0, -R - 1e-4], [0, 0, R + 1e-4]]  # replica 0: two grains apart, at rest
    moving = [[0, 0, -R - 1e-5], [0, 0, R + 1e-5]]
    scene = Scene(positions=still + moving, radii=R, materials=(m,), replica=[0, 0, 1, 1], gravity=(0, 0, 0),
                  velocities=[[0, 0, 0], [0, 0, 0], [0, 0, 2.5], [0, 0, -2.5]], dt=1.0 * tr)
    sim = Simulation(scene, device=device)
    with pytest.raises(InstabilityError, match="too stiff for the step") as info:
        sim.step(100)
    message = check_message(info.value, sim, {2, 3})
    assert set(info.value.grains) == {2, 3}
    suggested = float(message.split("reduce dt to ")[1].split(" s")[0])
    assert suggested < scene.dt
    sim = Simulation(scene.replace(dt=suggested), device=device)
    sim.step(int(20 * tr / suggested) + 50)
    v = sim.velocities()
    assert (v[3, 2] - v[2, 2]) / 5.0 == pytest.approx(0.8, rel=0.03)


@pytest.mark.parametrize("value", [0.0, -1.0, 2.5])
def test_max_omega_dt_out_of_range_is_refused(value):
    from pyclog import ParameterError

    with pytest.raises(ParameterError, match="max_omega_dt"):
        Scene(positions=[[0, 0, 0]], radii=R, max_omega_dt=value)
