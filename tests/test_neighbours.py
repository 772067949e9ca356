"""Neighbour lists: brute-force equality at every rebuild, the capacity-overflow path, removed grains,
and replicas that share positions without ever touching."""

from __future__ import annotations

import numpy as np
import pytest

from pyclog import Annulus, Cone, Cylinder, Material, Plane, Scene, Simulation
from pyclog.core.reference import ReferenceSimulation

R = 0.5e-3
SOFT = Material(young=70e6, restitution=0.5, friction=0.4)
# A pair whose distance is within this relative margin of the cut-off R_i + R_j + skin may be decided
# either way by the kernel's rounding (d^2 < cut^2 in device precision): ~100 ulps.
CUT_MARGIN = {"float64": 1e-13, "float32": 1e-5, "mixed": 1e-13}  # mixed: float64 positions
# kernel vs reference, as in test_contact_law (float64 rounding; float32 cancellation in the overlaps;
# mixed: float32 contact arithmetic only)
REF_TOL = {"float64": 1e-12, "float32": 5e-4, "mixed": 1e-5}


def brute_force(x, r, replica, skin, active=None):
    """{i: sorted neighbours j} with |x_i - x_j| < r_i + r_j + skin, same replica, both active; and
    the set of pairs too close to the cut-off to call."""
    n = len(r)
    active = np.ones(n, bool) if active is None else active
    d = np.linalg.norm(x[:, None] - x[None, :], axis=2)
    cut = r[:, None] + r[None, :] + skin
    same = (replica[:, None] == replica[None, :]) & active[:, None] & active[None, :]
    np.fill_diagonal(same, False)
    return d, cut, same


def check_lists(sim, precision, x=None):
    """The kernel's lists equal the brute-force lists at the positions of the last build."""
    s = sim.scene
    x = sim.positions() if x is None else x
    count, index, _ = sim.neighbour_lists()
    active = sim.active()
    d, cut, same = brute_force(x, s.radii, s.replica, s.skin, active)
    ambiguous = same & (np.abs(d - cut) < CUT_MARGIN[precision] * cut)
    for i in np.flatnonzero(active):
        listed = index[i, : count[i]]
        assert np.all(np.diff(listed) > 0), "each list is sorted, without repeats"
        want = set(np.flatnonzero(same[i] & (d[i] < cut[i])))
        fuzzy = set(np.flatnonzero(ambiguous[i]))
        assert set(listed.tolist()) - fuzzy == want - fuzzy, i
    return count


def test_lists_match_brute_force_at_every_rebuild(device, precision):
    """A polydisperse gas in free flight with collisions: whenever the engine rebuilds (a grain moved
    more than half the skin), the lists equal the brute force at the build positions; between
    rebuilds every touching pair is listed."""
    rng = np.random.default_rng(8)
    n = 150
    x = rng.uniform(-6 * R, 6 * R, (n, 3))
    r = R * rng.uniform(0.8, 1.2, n)
    keep = [0]
    for i in range(1, n):
        if np.all(np.linalg.norm(x[keep] - x[i], axis=1) > r[keep] + r[i]):
            keep.append(i)
    x, r = x[keep], r[keep]
    n = len(r)
    scene = Scene(positions=x, radii=r, velocities=rng.normal(0, 0.5, (n, 3)), materials=(SOFT,),
                  gravity=(0, 0, 0), dt=2e-6)
    sim = Simulation(scene, device=device, precision=precision)
    check_lists(sim, precision)
    seen = sim.rebuilds
    checks = 0
    for _ in range(400):
        sim.step(1)
        x = sim.positions()
        if sim.rebuilds != seen:
            seen = sim.rebuilds
            check_lists(sim, precision, x)
            checks += 1
        else:  # every touching pair is in the (older) lists
            count, index, _ = sim.neighbour_lists()
            d = np.linalg.norm(x[:, None] - x[None, :], axis=2)
            touching = np.argwhere(np.triu(d < r[:, None] + r[None, :], 1))
            for i, j in touching:
                assert j in index[i, : count[i]] and i in index[j, : count[j]]
    assert checks >= 3, "the run must rebuild several times"
    sim.force_rebuild()
    check_lists(sim, precision)


def big_and_small(rng, n_small=120, ratio=5.0):
    """One big grain (radius 5 R) at the origin and small ones (0.9-1.1 R) packed around it: first a
    layer touching it (overlaps up to 0.1 r), then looser ones. The big grain has ~60 neighbours and
    ~30 contacts, the small ones up to ~15 neighbours."""
    big = ratio * R
    pos, rad = [np.zeros(3)], [big]
    for k in range(200 * n_small):
        if len(pos) > n_small:
            break
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        r = R * rng.uniform(0.9, 1.1)
        reach = rng.uniform(0.9, 0.99) if k < 50 * n_small else rng.uniform(1.0, 3.5)
        p = u * (big + r * reach)
        d = np.linalg.norm(np.array(pos[1:]) - p, axis=1) if len(pos) > 1 else np.array([np.inf])
        if np.all(np.array(rad[1:]) + r - d < 0.05 * r):
            pos.append(p)
            rad.append(r)
    return np.array(pos), np.array(rad)


def test_capacity_overflow_gives_correct_lists_and_forces(device, precision, state_errors):
    """Radius ratio 1:5: the big grain has far more neighbours than the initial capacity (16) and
    cells (side 2 R_max + skin) hold far more than 8 small grains, so both overflow paths run; the
    lists are still exact and the forces and motion match the reference (tolerances as in
    test_contact_law: float64 1e-12, float32 5e-4, mixed 1e-5)."""
    rng = np.random.default_rng(2)
    x, r = big_and_small(rng)
    n = len(r)
    scene = Scene(positions=x, radii=r, materials=(SOFT,), velocities=rng.normal(0, 0.05, (n, 3)),
                  angular_velocities=rng.normal(0, 100, (n, 3)), gravity=(0, 0, 0), dt=2e-6)
    sim = Simulation(scene, device=device, precision=precision)
    count = check_lists(sim, precision)
    assert count[0] > 16 and sim.neighbour_lists()[1].shape[1] > 16  # the big grain overflowed
    assert sim.cell_cap > 8  # the cells overflowed too
    ref = ReferenceSimulation(scene)
    assert sum(1 for i, j in ref.history if i == 0) > 16  # > 16 actual contacts on the big grain
    tol = REF_TOL[precision]
    for _ in range(2):
        sim.step(5)
        ref.step(5)
        err = state_errors(sim, ref, R)
        for key in ("F", "T", "V", "W", "U"):
            assert err[key] < tol, (key, err)
    sim.force_rebuild()
    check_lists(sim, precision)


def converging_shell(rng, big, skin, n_resident=8, n_shell=36):
    """Small grains (0.9-1.1 R) around a big grain at the origin: n_resident touching it (overlap
    0.005 r, pressing in at 0.05 m/s, with tangential velocities, so that their contacts carry a history
    for ~90 steps), and a sparse shell (no two grains closer than 2.5 R) 0.02 R beyond the big grain's
    cut-off R_big + r + skin, falling onto it at 1 m/s (inside the cut-off after 10 steps, listed at the
    first rebuild, after ~25 steps). Returns positions, radii, velocities."""
    pos, rad, vel = [np.zeros(3)], [big], [np.zeros(3)]
    for _ in range(100_000):
        if len(pos) == 1 + n_resident + n_shell:
            break
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        r = R * rng.uniform(0.9, 1.1)
        resident = len(pos) <= n_resident
        p = u * ((big + 0.995 * r) if resident else (big + r + skin + 0.02 * R))
        if np.any(np.linalg.norm(np.array(pos[1:]) - p, axis=1) < 2.5 * R) if len(pos) > 1 else False:
            continue
        t = np.cross(u, rng.normal(size=3))
        pos.append(p)
        rad.append(r)
        vel.append(-0.05 * u + 0.05 * t / np.linalg.norm(t) if resident else -1.0 * u)
    assert len(pos) == 1 + n_resident + n_shell
    return np.array(pos), np.array(rad), np.array(vel)


def test_history_survives_a_capacity_increase(device, precision, state_errors):
    """A big grain with 8 small grains in contact (with tangential histories) is hit by a shell of 36
    more: at the start it has 8 neighbours; at the first rebuild (~25 steps) it has 44, its list
    overflows the capacity (16) and all lists are rebuilt larger. Every history carried through that
    rebuild, and the motion after it, must match the reference."""
    rng = np.random.default_rng(5)
    big, skin = 5 * R, 0.1 * R
    x, r, v = converging_shell(rng, big, skin)
    n = len(r)
    scene = Scene(positions=x, radii=r, materials=(SOFT,), velocities=v, angular_velocities=rng.normal(0, 100, (n, 3)),
                  gravity=(0, 0, 0), dt=1e-6, skin=skin)
    sim = Simulation(scene, device=device, precision=precision)
    ref = ReferenceSimulation(scene)
    count, index, _ = sim.neighbour_lists()
    assert index.shape[1] == 16 and count[0] == 8
    sim.step(1)
    ref.step(1)
    carried = {k for k in sim.contact_history() if 0 in k}
    assert len(carried) == 16  # the 8 resident contacts, both ways, carry a history
    for _ in range(50):
        sim.step(2)
        ref.step(2)
        if sim.neighbour_lists()[1].shape[1] > 16:
            break
    assert sim.neighbour_lists()[1].shape[1] > 16, "the shell's arrival must overflow the lists"
    assert carried <= set(sim.contact_history()), "the resident contacts are still there"
    sim.step(5)
    ref.step(5)
    err = state_errors(sim, ref, R)
    tol = REF_TOL[precision]
    assert err["K"] == 0
    for key in ("F", "T", "V", "W", "U"):
        assert err[key] < tol, (key, err)


def test_removed_grains_leave_the_lists_and_the_forces(device, precision, state_errors, dense_cluster):
    """sim.remove_grains(mask): removed grains stop moving, drop out of every list at the next
    rebuild, exert and feel no force; the rest goes on exactly like the reference with those grains
    inactive."""
    rng = np.random.default_rng(9)
    x, r = dense_cluster(rng, 80, radius=R)
    n = len(r)
    scene = Scene(positions=x, radii=r, materials=(SOFT,), velocities=rng.normal(0, 0.05, (n, 3)),
                  angular_velocities=rng.normal(0, 100, (n, 3)), gravity=(0, 0, 0), dt=2e-6)
    sim, ref = Simulation(scene, device=device, precision=precision), ReferenceSimulation(scene)
    sim.step(3)
    ref.step(3)
    mask = np.zeros(n, bool)
    mask[rng.choice(n, 15, replace=False)] = True
    sim.remove_grains(mask)
    ref.active &= ~mask  # as in the engine, the removal counts from the next force evaluation
    x_removed = sim.positions()[mask]
    sim.step(5)
    ref.step(5)
    sim.force_rebuild()
    count = check_lists(sim, precision)
    _, index, _ = sim.neighbour_lists()
    for i in np.flatnonzero(~mask):
        assert not np.any(mask[index[i, : count[i]]])
    assert np.array_equal(sim.positions()[mask], x_removed)
    sim.step(5)
    ref.step(5)
    err = state_errors(sim, ref, R, active=~mask)
    tol = REF_TOL[precision]
    for key in ("F", "T", "V", "W", "U"):
        assert err[key] < tol, (key, err)


def test_removed_grain_reports_no_force(device, precision, dense_cluster):
    """After remove_grains, forces() and torques() of the removed grains are 0 (as the reference,
    and the kernels before the work-list change, report): a removed grain is out of every contact."""
    rng = np.random.default_rng(9)
    x, r = dense_cluster(rng, 40, radius=R)
    scene = Scene(positions=x, radii=r, materials=(SOFT,), gravity=(0, 0, 0), dt=2e-6)
    sim = Simulation(scene, device=device, precision=precision)
    sim.step(2)
    mask = np.abs(sim.forces()).sum(axis=1) > 0  # grains in contact
    mask[np.flatnonzero(mask)[5:]] = False
    assert mask.sum() == 5
    sim.remove_grains(mask)
    sim.step(3)
    assert not np.any(sim.forces()[mask]), "a removed grain still reports a contact force"
    assert not np.any(sim.torques()[mask])


WALLS = (Annulus(z=-R, r_inner=1.5 * R, r_outer=5 * R, outer_edge=True, name="floor"),
         Cylinder(radius=4 * R, z_low=-3 * R, z_high=2 * R, lower_edge=True, upper_edge=True),
         Cone(r_low=1.5 * R, z_low=-4 * R, r_high=5 * R, z_high=2 * R, upper_edge=True),
         Plane(point=(0, 0, -4 * R), name="plate"))


@pytest.mark.parametrize("switch_wall", [False, True])
def test_replicas_at_the_same_positions_never_interact(device, precision, dense_cluster, switch_wall):
    """Two replicas of one dense scene at identical positions: they would overlap completely if they
    interacted (the run would stop). Each replica evolves bit for bit like the scene alone, also when
    a wall is switched off in replica 1 only."""
    rng = np.random.default_rng(13)
    x, r = dense_cluster(rng, 60, radius=R, walls=WALLS)
    n = len(r)
    v, w = rng.normal(0, 0.05, (n, 3)), rng.normal(0, 100, (n, 3))
    single = Scene(positions=x, radii=r, materials=(SOFT,), velocities=v, angular_velocities=w, walls=WALLS, dt=2e-6)
    double = Scene(positions=np.vstack([x, x]), radii=np.concatenate([r, r]), materials=(SOFT,), velocities=np.vstack([v, v]),
                   angular_velocities=np.vstack([w, w]), replica=np.repeat([0, 1], n), walls=WALLS, dt=2e-6)
    alone = Simulation(single, device=device, precision=precision)
    alone_off = Simulation(single, device=device, precision=precision)
    both = Simulation(double, device=device, precision=precision)
    for step in range(30):
        if switch_wall and step == 10:
            alone_off.set_wall("floor", False)
            both.set_wall("floor", False, replicas=[1])
        alone.step(1)
        alone_off.step(1)
        both.step(1)
    count, index, _ = both.neighbour_lists()
    for i in range(2 * n):
        assert np.all((index[i, : count[i]] >= n) == (i >= n)), "a list holds a grain of another replica"
    second = alone_off if switch_wall else alone
    for get in ("positions", "velocities", "angular_velocities", "forces", "torques", "wall_history"):
        a, b = getattr(both, get)(), getattr(alone, get)()
        assert np.array_equal(a[:n], b), (get, "replica 0")
        assert np.array_equal(a[n:], getattr(second, get)()), (get, "replica 1")
    h2, h1, h1_off = both.contact_history(), alone.contact_history(), second.contact_history()
    assert {k: tuple(u) for k, u in h2.items() if k[0] < n} == {k: tuple(u) for k, u in h1.items()}
    assert {(i - n, j - n): tuple(u) for (i, j), u in h2.items() if i >= n} == {k: tuple(u) for k, u in h1_off.items()}
    # (the same numbers summed in another order: rounding)
    assert both.kinetic_energy(per_replica=True) == pytest.approx([alone.kinetic_energy(), second.kinetic_energy()], rel=1e-14)
    if switch_wall:
        assert both.wall_enabled_for(0)[0] and not both.wall_enabled_for(1)[0]
        assert not np.array_equal(alone.positions(), alone_off.positions())  # the switch mattered
