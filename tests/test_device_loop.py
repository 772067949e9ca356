"""The step loop on the device: blocks of block_steps steps with one read of the flags per block give
the same trajectory as one step per read, bitwise, through rebuilds, capacity overflows, exits and
instabilities decided inside a block; the per-replica summary equals the host's NumPy sums."""

from __future__ import annotations

import numpy as np
import pytest
from test_exits import free_fall_scene
from tiny_hopper import tiny

from pyclog import InstabilityError, Material, Scene, Simulation
from pyclog.core import materials as mat
from pyclog.errors import ParameterError
from pyclog.hopper.fill import build_scene
from pyclog.hopper.geometry import PLATE

R = 0.5e-3


def state_of(sim):
    """Every per-grain output a user sees, plus the counters."""
    count, index, shear = sim.neighbour_lists()
    return {"x": sim.positions(), "v": sim.velocities(), "w": sim.angular_velocities(), "f": sim.forces(),
            "exit": sim.exit_steps(), "active": sim.active(), "counts": sim.exit_counts(),
            "wall_history": sim.wall_history(), "nb_count": count, "nb_shear": shear,
            "step": sim.step_count, "rebuilds": sim.rebuilds}


def assert_same(a, b):
    for key in a:
        assert np.array_equal(a[key], b[key]), key


def converging_cloud():
    """A 3 R grain at the centre of 208 grains of radius R on a loose lattice (4.5 R apart), all moving
    towards it at 0.3 m/s, 7 MPa, falling together under gravity: the cloud packs around the big
    grain (first contacts near step 800), and the cells (side 6.6 R, 8 grains at the start) and the
    neighbour lists (16 at the start) overflow on the way (measured: at steps 392, 490 and 539; gravity
    makes every step's closing kick count, so a step the resumption lost would show)."""
    m = Material(young=7e6)
    side = 6
    lattice = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3) - (side - 1) / 2
    x = lattice * 4.5 * R
    x = np.vstack([[0, 0, 0], x[np.linalg.norm(x, axis=1) > 6 * R]])
    radii = np.full(len(x), R)
    radii[0] = 3 * R
    v = -0.3 * x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    return Scene(positions=x, radii=radii, velocities=v, materials=(m,), dt=0.2 * mat.rayleigh_time(m, R))


def test_blocks_give_the_one_step_trajectory_through_rebuilds_and_overflows(device, precision):
    """The converging cloud for 900 steps with 1, 7 and 64 steps per read of the flags: every output is
    bitwise the same, also after the capacity overflows that happen inside a block (the block stops
    there and the host resumes the same step with larger buffers), and the physics is that of a run
    whose capacities never overflow."""
    scene = converging_cloud()
    runs = {}
    for k in (1, 7, 64):
        sim = Simulation(scene, device=device, precision=precision, block_steps=k)
        caps = (sim.nb_cap, sim.cell_cap)
        sim.step(300)
        sim.step(600)
        assert sim.nb_cap > caps[0] and sim.cell_cap > caps[1], "both capacities overflowed while stepping"
        runs[k] = state_of(sim)
    assert runs[1]["rebuilds"] > 10
    assert_same(runs[1], runs[7])
    assert_same(runs[1], runs[64])
    # and the same physics as with capacities that never overflow (one more rebuild, at the start:
    # the lists differ, the forces do not, as every touching pair is listed either way)
    sim = Simulation(scene, device=device, precision=precision, block_steps=64)
    sim.reserve(neighbours=64, per_cell=64)
    sim.step(900)
    assert sim.nb_cap == 64 and sim.cell_cap == 64
    roomy = state_of(sim)
    for key in ("x", "v", "w", "f", "wall_history", "step"):
        assert np.array_equal(roomy[key], runs[64][key]), key


def test_blocks_give_the_one_step_trajectory_of_a_hopper_with_exits(device):
    """Two replicas of the tiny hopper: fill with the plate, open it, let grains exit and sink, in
    blocks of 1 and of 50 steps (polls of 100 steps, as the protocol does): same exits (steps), same
    grains removed, same positions."""
    scene = build_scene(tiny(outlet="4 d"), [1, 2])
    runs = []
    for k in (1, 50):
        sim = Simulation(scene, device=device, block_steps=k)
        sim.step(2000)
        sim.set_wall(PLATE, False)
        sim.step(2500)
        runs.append(state_of(sim))
    assert runs[0]["counts"].min() > 0 and not runs[0]["active"].all(), "grains exited and sank"
    assert_same(runs[0], runs[1])


def colliding_pair():
    """Two grains colliding head-on with dt = 20 Rayleigh times (as in test_instability), a third far
    away: unstable within the first ten steps."""
    tr = Scene(positions=[[0, 0, 0]], radii=R).rayleigh_time
    dt = 20 * tr
    gap = 4.5 * dt
    return Scene(positions=[[0, 0, -R - gap / 2], [0, 0, R + gap / 2], [10 * R, 0, 0]], radii=R,
                 velocities=[[0, 0, 0.5], [0, 0, -0.5], [0, 0, 0]], gravity=(0, 0, 0), dt=dt, allow_large_dt=True)


@pytest.mark.parametrize("block_steps", [1, 1000])
def test_an_instability_inside_a_block_names_its_step_and_grains(device, block_steps):
    """The colliding pair: with the whole run in one block the error names the same step, the same
    grains and the same cause as with one step per read, and the state left behind is the same."""
    scene = colliding_pair()
    errors = []
    for k in (1, block_steps):
        sim = Simulation(scene, device=device, block_steps=k)
        with pytest.raises(InstabilityError) as info:
            sim.step(1000)
        errors.append((info.value.step, info.value.grains, str(info.value), sim.step_count, state_of(sim)))
    (step, grains, message, count, state), other = errors
    assert 5 <= step <= 7 and grains and set(grains) <= {0, 1} and count == step
    assert other[:4] == (step, grains, message, count)
    assert_same(state, other[4])


def test_exit_steps_stay_right_across_blocks(device):
    """Free fall past exit_z and sink_z in blocks of 16 steps (test_exits' scene): each grain's exit is
    counted at the step after its crossing, whatever block it falls in."""
    scene, k_exit = free_fall_scene()
    sim = Simulation(scene, device=device, block_steps=16)
    sim.step(100)
    assert np.array_equal(sim.exit_steps(), k_exit + 1)
    assert not sim.active().any() and sim.step_count == 100


@pytest.mark.parametrize("value", [0, -3, 2.5, True, 10**7])
def test_block_steps_out_of_range_is_refused(value):
    with pytest.raises(ParameterError, match="block_steps"):
        Simulation(Scene(positions=[[0, 0, 0]], radii=R), block_steps=value)


def host_summary(sim, reach, hole_radius):
    """The protocol's outlet tests and Simulation.kinetic_energy, in NumPy, from the per-grain arrays."""
    sc = sim.scene
    x, v, on, exits = sim.positions(), sim.velocities(), sim.active(), sim.exit_steps()
    ke = sim.kinetic_energy(per_replica=True)
    speed, near_n, over_n = [], [], []
    for r in range(sim.n_replicas):
        here = on & (sc.replica == r) & (exits < 0)
        near = np.linalg.norm(x[here], axis=1) < reach
        speed.append(np.max(np.linalg.norm(v[here][near], axis=1)) if near.any() else 0.0)
        near_n.append(int(near.sum()))
        over_n.append(int((np.hypot(x[here, 0], x[here, 1]) < hole_radius - sc.radii[here]).sum()))
    return sim.exit_counts(), ke, np.array(speed), np.array(near_n), np.array(over_n)


def test_replica_summary_equals_the_host_sums(device, precision):
    """Three replicas of the tiny hopper, flowing (some grains exited, some sunk, one replica's
    grains removed): exits and counts equal; kinetic energy and outlet speed bitwise equal in float64
    and mixed (the same expressions in the same order, no FMA contraction), to 1e-5 in float32 (the
    device sums in float32 there: ~150 terms of relative rounding 6e-8)."""
    cfg = tiny(outlet="4 d")
    scene = build_scene(cfg, [1, 2, 3])
    sim = Simulation(scene, device=device, precision=precision)
    sim.step(2000)
    sim.set_wall(PLATE, False)
    reach = cfg["hopper"]["outlet"]
    for _ in range(4):
        sim.step(400)
        got = sim.replica_summary(reach, 0.5 * reach)
        exits, ke, speed, near, over = host_summary(sim, reach, 0.5 * reach)
        assert np.array_equal(got.exits, exits)
        assert np.array_equal(got.outlet_grains, near)
        # the device takes sqrt(x^2 + y^2) where NumPy's hypot rounds once: they can differ by 1 ulp,
        # which moves a grain across the rim only within ~1e-19 m of it
        assert np.array_equal(got.over_hole, over)
        if precision == "float32":
            np.testing.assert_allclose(got.kinetic_energy, ke, rtol=1e-5)
            np.testing.assert_allclose(got.outlet_max_speed, speed, rtol=1e-6)
        else:
            assert np.array_equal(got.kinetic_energy, ke)
            assert np.array_equal(got.outlet_max_speed, speed)
    assert got.exits.min() > 0 and got.outlet_grains.sum() > 0 and got.over_hole.sum() > 0
    sim.remove_grains(scene.replica == 1)
    got = sim.replica_summary(reach, 0.5 * reach)
    assert got.kinetic_energy[1] == 0 and got.outlet_grains[1] == 0 and got.over_hole[1] == 0
    assert np.array_equal(got.kinetic_energy, sim.kinetic_energy(per_replica=True)) or precision == "float32"
