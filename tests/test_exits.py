"""Exit counting and the sink: a grain whose centre falls below exit_z is counted once, with its step,
per replica; below sink_z it leaves the simulation (state removed, velocities zeroed, no more motion)."""

from __future__ import annotations

import numpy as np

from pyclog import Material, Scene, Simulation
from pyclog.core.constants import GRAVITY
from pyclog.core.reference import ReferenceSimulation

R = 0.5e-3


def free_fall_scene():
    """12 grains in two replicas released at rest (no contacts) so that grain i crosses exit_z at
    k_exit[i] + 0.5 steps; they sink 64-70 steps after release. Returns (scene, k_exit)."""
    g, dt = GRAVITY, 1e-4
    exit_z, sink_z = -1e-3, -1.2e-3
    n = 12
    # crossing at step k: z0 - g (k dt)^2 / 2 (velocity Verlet is exact for constant g)
    k_exit = 5 + 2 * np.arange(n)
    z0 = exit_z + 0.5 * g * ((k_exit + 0.5) * dt) ** 2
    x = np.column_stack([3 * R * np.arange(n), np.zeros(n), z0])
    scene = Scene(positions=x, radii=R, materials=(Material(young=70e6),), replica=np.arange(n) % 2, dt=dt,
                  exit_z=exit_z, sink_z=sink_z, allow_large_dt=True)
    return scene, k_exit


def test_exits_and_sink_match_the_reference(device, precision):
    """Free-falling grains in two replicas, released at rest from different heights (no contacts).
    exit_steps, exit_counts and the removed state agree with the reference. Heights are chosen so that
    no grain crosses a level within 1e-3 of a step of the crossing time, so the step is unambiguous
    even with float32 positions (whose rounding shifts a crossing by ~1e-7 of a step)."""
    scene, k_exit = free_fall_scene()
    n, sink_z = len(k_exit), scene.sink_z
    sim, ref = Simulation(scene, device=device, precision=precision), ReferenceSimulation(scene)
    for _ in range(10):
        sim.step(10)
        ref.step(10)
        assert np.array_equal(sim.exit_steps(), ref.exit_step)
        assert np.array_equal(sim.active(), ref.active)
        np.testing.assert_array_equal(sim.exit_counts(), np.bincount(scene.replica[ref.exit_step >= 0], minlength=2))
    assert np.array_equal(sim.exit_steps(), k_exit + 1)  # counted at the step after the crossing
    assert sim.exit_counts().tolist() == [n // 2, n // 2]
    gone = ~sim.active()
    assert gone.all()
    assert not np.any(sim.velocities()[gone]) and not np.any(sim.angular_velocities()[gone])
    frozen = sim.positions()[gone]
    sim.step(10)
    assert np.array_equal(sim.positions()[gone], frozen)
    assert np.all(frozen[:, 2] < sink_z) and np.all(frozen[:, 2] > sink_z - 1e-4)
    assert sim.kinetic_energy() == 0.0
