"""The tangential displacement u_t of a contact: born at zero, kept in the contact plane, truncated at
the Coulomb limit, carried unchanged through neighbour-list rebuilds, and forgotten when it opens."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pyclog import Annulus, Cone, Cylinder, Material, Plane, Scene, Simulation

R = 0.5e-3
SOFT = dict(young=70e6)
# Relative rounding bounds for quantities the kernel computes in a few operations from positions
# and velocities read back exactly: ~100 ulps.
ROUND = {"float64": 1e-13, "float32": 1e-5, "mixed": 1e-5}


def v_tangential(x_i, x_j, r_i, r_j, v_ij, w_i, w_j):
    """v_t of MODEL.md at the kernel's contact point (a = R - delta/2 from each centre)."""
    rij = x_i - x_j
    dist = np.linalg.norm(rij)
    n = rij / dist
    delta = r_i + r_j - dist
    spin = (r_i - 0.5 * delta) * w_i + (r_j - 0.5 * delta) * w_j
    return v_ij - (v_ij @ n) * n - np.cross(spin, n)


def test_history_starts_at_zero_for_a_new_pair(device, precision):
    """Before the contact the pair is listed with u = 0 exactly; the first contact step then gives
    u = dt v_t (one Euler step of du/dt = v_t from zero). No damping (e = 1) and a large mu, so the
    Coulomb truncation cannot act; no gravity, so the predicted velocities are the initial ones."""
    material = Material(restitution=1.0, friction=10.0, **SOFT)
    dt = 2e-6
    v = np.array([[0.02, 0.01, 0.05], [-0.01, 0.0, -0.05]])  # approach speed 0.1 m/s along z
    w = np.array([[30.0, -20.0, 5.0], [10.0, 40.0, -15.0]])
    gap = 3.5 * 0.1 * dt  # the first overlap, after 4 steps, is 0.5 v_n dt
    x = np.array([[0.0, 0.0, -R - gap / 2], [0.0, 0.0, R + gap / 2]])
    scene = Scene(positions=x, radii=R, velocities=v, angular_velocities=w, materials=(material,),
                  gravity=(0, 0, 0), dt=dt)
    sim = Simulation(scene, device=device, precision=precision)
    for _ in range(10):
        count, index, shear = sim.neighbour_lists()
        assert count.tolist() == [1, 1] and index[0, 0] == 1  # listed: within the skin
        assert not np.any(shear[0, 0]) and not np.any(shear[1, 0])  # u = 0 before contact
        sim.step(1)
        if np.any(sim.forces()):
            break
    else:
        raise AssertionError("no contact")
    assert sim.step_count == 4
    x = sim.positions()
    # no force acted before this step, so the kernel's predicted velocities are the initial ones
    v0, w0 = scene.velocities, scene.angular_velocities
    u01 = dt * v_tangential(x[0], x[1], R, R, v0[0] - v0[1], w0[0], w0[1])
    history = sim.contact_history()
    assert set(history) == {(0, 1), (1, 0)}
    scale = np.abs(u01).max()
    np.testing.assert_allclose(history[(0, 1)], u01, rtol=0, atol=ROUND[precision] * 10 * scale)
    np.testing.assert_allclose(history[(1, 0)], -u01, rtol=0, atol=ROUND[precision] * 10 * scale)


def test_history_forgotten_when_contact_opens_and_restarts_from_zero(device, precision):
    """A grain bounces on a plane with spin and a horizontal velocity. In flight the wall history is
    exactly 0; at the next touch-down it is again one step from zero, u = dt v_t with the predicted
    velocity v* = v + dt g (no contact force the step before)."""
    material = Material(restitution=0.9, friction=10.0, **SOFT)
    dt = 2e-6
    scene = Scene(positions=[[0.0, 0.0, 2e-6]], radii=R, velocities=[[0.03, -0.02, -0.05]],
                  angular_velocities=[[20.0, 50.0, -10.0]], materials=(material,),
                  walls=(Plane(point=(0, 0, -R)),), dt=dt)
    sim = Simulation(scene, device=device, precision=precision)
    touchdowns, was_touching, flights = 0, False, 0
    for _ in range(20_000):
        v_before, w_before = sim.velocities()[0], sim.angular_velocities()[0]
        sim.step(1)
        touching = bool(np.any(sim.forces()))
        u = sim.wall_history()[0, 0]
        if not touching:
            assert not np.any(u), "history must be dropped when the contact opens"
            flights += was_touching
        elif not was_touching:
            touchdowns += 1
            g = np.array(scene.gravity)
            v_pred = (v_before + 0.5 * dt * g) + 0.5 * dt * g  # as kick_drift computes it
            x = sim.positions()[0]
            delta = R - (x[2] + R)
            v_t = v_pred - v_pred[2] * np.array([0, 0, 1.0]) - np.cross((R - 0.5 * delta) * w_before, [0, 0, 1.0])
            np.testing.assert_allclose(u, dt * v_t, rtol=0, atol=ROUND[precision] * 10 * np.abs(dt * v_t).max())
            if touchdowns == 2:
                break
        was_touching = touching
    assert touchdowns == 2 and flights >= 1


def test_pair_history_dropped_when_pair_separates(device, precision):
    """Two grains collide obliquely and fly apart; once apart (still within the skin, so still
    listed) their u is exactly 0, and contact_history() is empty."""
    material = Material(restitution=0.7, friction=0.4, **SOFT)
    scene = Scene(positions=[[0, 0, -R - 1e-7], [0.2 * R, 0, R + 1e-7]], radii=R,
                  velocities=[[0.05, 0, 0.1], [-0.05, 0, -0.1]], angular_velocities=[[0, 100, 0], [0, -50, 0]],
                  materials=(material,), gravity=(0, 0, 0), dt=2e-6)
    sim = Simulation(scene, device=device, precision=precision)
    touched = False
    for _ in range(2000):
        sim.step(1)
        if np.any(sim.forces()):
            touched = True
            assert sim.contact_history()
        elif touched:
            break
    assert touched
    sim.step(5)
    count, index, shear = sim.neighbour_lists()
    assert count.tolist() == [1, 1]
    assert not np.any(shear[0, 0]) and not np.any(shear[1, 0])
    assert sim.contact_history() == {}


def test_history_stays_in_the_contact_plane_as_the_pair_turns(device, precision):
    """Grain 1 starts on top of grain 0 (which rests on a plane), 10 deg off the vertical, and rolls
    off it: the contact normal turns by tens of degrees while u_t is non-zero. At every step
    |u . n| <= tol |u|. The kernel projects u on the current contact plane, but while the contact
    slides it then recomputes u from the truncated force, u = -(F_t + gamma_t v_t) / k_t, which brings
    back the rounding of v_t's normal part (eps |v_ij|) amplified by |gamma_t v_t| / |k_t u| (~100 here).
    float64: 1e-13 (passes with margin); float32: 1e-4 (measured 2e-5)."""
    material = Material(restitution=0.3, friction=0.5, **SOFT)
    tilt = math.radians(10)
    x0 = np.array([0.0, 0.0, 0.0])
    x1 = x0 + 2 * R * 0.9999 * np.array([math.sin(tilt), 0, math.cos(tilt)])
    scene = Scene(positions=[x0, x1], radii=R, materials=(material,), walls=(Plane(point=(0, 0, -R * 0.9999)),),
                  dt=4e-6)
    sim = Simulation(scene, device=device, precision=precision)
    tol = 1e-13 if precision == "float64" else 1e-4
    normals, checked = [], 0
    for _ in range(4000):
        sim.step(5)
        h = sim.contact_history()
        if (0, 1) not in h:
            if normals:
                break
            continue
        x = sim.positions()
        n = (x[0] - x[1]) / np.linalg.norm(x[0] - x[1])
        for key, sign in (((0, 1), 1.0), ((1, 0), -1.0)):
            u = h[key]
            assert abs(u @ (sign * n)) <= tol * np.linalg.norm(u)
        normals.append(n)
        checked += 1
    turned = math.degrees(math.acos(np.clip(normals[0] @ normals[-1], -1, 1)))
    assert checked > 20 and turned > 20.0, (checked, turned)


@pytest.mark.parametrize("geometry", ["sphere-sphere", "sphere-plane"])
def test_coulomb_limit_holds_while_sliding(device, precision, geometry):
    """A glancing, fast-sliding impact: at every step |F_t| <= mu |F_n| (1 + tol), with equality at
    most steps (it slides). tol: float64 1e-10, float32 1e-5 (~100 ulps of the rescaling, and for
    float32 the normal recomputed here from the float32 positions)."""
    mu = 0.3
    material = Material(restitution=0.5, friction=mu, **SOFT)
    if geometry == "sphere-sphere":
        scene = Scene(positions=[[0, 0, -R - 1e-7], [0, 0, R + 1e-7]], radii=R,
                      velocities=[[0.5, 0.2, 0.05], [-0.5, -0.2, -0.05]], angular_velocities=[[0, 0, 30], [50, 0, 0]],
                      materials=(material,), gravity=(0, 0, 0), dt=1e-6)
    else:
        scene = Scene(positions=[[0, 0, 1e-7]], radii=R, velocities=[[0.5, 0.2, -0.1]],
                      angular_velocities=[[0, 0, 30]], materials=(material,), walls=(Plane(point=(0, 0, -R)),),
                      gravity=(0, 0, 0), dt=1e-6)
    sim = Simulation(scene, device=device, precision=precision)
    tol = 1e-10 if precision == "float64" else 1e-5
    at_limit = steps = 0
    for _ in range(3000):
        sim.step(1)
        f = sim.forces()[0]
        if not np.any(f):
            if steps:
                break
            continue
        x = sim.positions()
        n = (x[0] - x[1]) / np.linalg.norm(x[0] - x[1]) if geometry == "sphere-sphere" else np.array([0, 0, 1.0])
        f_n = f @ n
        f_t = np.linalg.norm(f - f_n * n)
        assert f_t <= mu * abs(f_n) * (1 + tol) + 1e-300
        at_limit += f_t >= mu * abs(f_n) * (1 - tol)
        steps += 1
    assert steps > 50 and at_limit > 0.5 * steps, (steps, at_limit)


# Every free end of a sheet has its edge on: grains lie on both sides of the sheets here, and one that
# slides past an end whose edge is off meets the face suddenly and deeply (edges are switched off only
# where two walls meet, and no grain can reach such an end from outside).
WALLS = (Annulus(z=-R, r_inner=1.5 * R, r_outer=5 * R, outer_edge=True),
         Cylinder(radius=4 * R, z_low=-3 * R, z_high=2 * R, lower_edge=True, upper_edge=True),
         Cone(r_low=1.5 * R, z_low=-4 * R, r_high=5 * R, z_high=2 * R, upper_edge=True), Plane(point=(0, 0, -4 * R)))


def test_rebuilding_every_step_changes_nothing(device, precision, dense_cluster):
    """The same dense, frictional scene with walls, run once with sim.force_rebuild() before every step
    and once with the automatic (rare) rebuilds: positions, velocities, spins, forces and every
    tangential history are identical bit for bit (each grain's list is sorted, so the force sums run
    over the same contacts in the same order; the carried histories are copies)."""
    rng = np.random.default_rng(21)
    x, r = dense_cluster(rng, 80, radius=R, walls=WALLS)
    n = len(r)
    scene = Scene(positions=x, radii=r, materials=(Material(restitution=0.5, friction=0.4, **SOFT),),
                  velocities=rng.normal(0, 0.05, (n, 3)), angular_velocities=rng.normal(0, 100, (n, 3)),
                  walls=WALLS, dt=3e-6)
    a = Simulation(scene, device=device, precision=precision)
    b = Simulation(scene, device=device, precision=precision)
    for _ in range(40):
        a.force_rebuild()
        a.step(1)
        b.step(1)
    assert a.rebuilds > b.rebuilds + 30
    for get in ("positions", "velocities", "angular_velocities", "forces", "torques", "wall_history"):
        assert np.array_equal(getattr(a, get)(), getattr(b, get)()), get
    ha, hb = a.contact_history(), b.contact_history()
    # every grain-grain contact still touching carries a history on both sides (the overlapped cluster
    # springs apart: 110 contacts at the start, 15 grain pairs left after the 40 steps)
    pairs = int((a.contacts().other >= 0).sum())
    assert pairs >= 10 and len(ha) == 2 * pairs
    assert ha.keys() == hb.keys()
    assert all(np.array_equal(ha[k], hb[k]) for k in ha)
