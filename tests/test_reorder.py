"""Grains reordered in memory by cell (pyclog.core.memory_order) change no result: every per-grain
output, read by grain id, and every RunResult field are bitwise those of a run that never reorders,
because every order the kernels depend on is an order of grain ids (neighbour lists sorted and merged
by id, the spin of a pair summed in id order, the smallest grain id flagged, the summary in id order).
The negative control: kernels told the slots instead of the ids (an id-unaware order) do change the
trajectory, so the comparison can fail."""

from __future__ import annotations

import numpy as np
import pytest
from test_checkpoint import assert_same_results
from test_device_loop import R, assert_same, converging_cloud, state_of
from tiny_hopper import tiny

from pyclog import InstabilityError, Scene, Simulation
from pyclog.errors import ParameterError
from pyclog.hopper.fill import build_scene
from pyclog.hopper.protocol import Hooks, run_batch

SEEDS = [11, 12]


class GrainsAtTheEnd(Hooks):
    """Every per-grain output, by grain id, when each replica ends and every snapshot_every steps, and
    whether the grains were out of the scene's order in memory at some point."""

    def __init__(self):
        self.seen = []
        self.reordered = False

    def _take(self, sim):
        self.seen.append(state_of(sim))
        self.reordered |= not np.array_equal(sim.grain_of, np.arange(sim.n))

    def every(self, sim, step, seeds):
        self._take(sim)

    def ended(self, sim, replica, result):
        self._take(sim)


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_a_hopper_batch_reordered_at_every_build_is_bitwise_the_same(device, precision):
    """Two replicas of the tiny hopper (fill, open, discharge: seed 12 clogs, seed 11 is censored after
    0.15 s of discharge) with the grains reordered at every neighbour-list build and never: the
    RunResults (exit times, avalanche sizes, arch records with their contacts ...) and the positions,
    velocities, spins, forces, exit steps, states, neighbour lists and wall history by grain id every
    2000 steps and at each end are bitwise equal."""
    cfg = tiny(discharge=0.15, **{"numerics.precision": precision})
    runs = {}
    for every in (0, 1):
        hooks = GrainsAtTheEnd()
        runs[every] = (run_batch(cfg, SEEDS, device=device, hooks=hooks, snapshot_every=2000, reorder_every=every),
                       hooks)
    (plain, seen_plain), (moved, seen_moved) = runs[0], runs[1]
    assert not seen_plain.reordered and seen_moved.reordered
    assert {r.seed: r.exited > 0 for r in plain} == {11: True, 12: True}
    assert_same_results(moved, plain)
    assert len(seen_moved.seen) == len(seen_plain.seen) > 5
    for a, b in zip(seen_moved.seen, seen_plain.seen, strict=True):
        assert_same(a, b)


class SlotsAsIds(Simulation):
    """An id-unaware engine: after each reordering the kernels are told each grain's slot as its id,
    so they sort the lists and sum the spins in memory order (the engine before grain ids)."""

    def _set_order(self, grain_of):
        super()._set_order(grain_of)
        self.cl.enqueue_copy(self.queue, self.grain_id, np.arange(self.n, dtype=np.int32))


def test_an_id_unaware_order_would_change_the_trajectory(device):
    """The negative control: the tiny hopper's fill, 3000 steps, reordered at every build by an engine
    that sorts by slot: positions by grain id differ from the run that never reorders (the force sums
    add their contacts in another order, and the last bits grow), while the id-aware engine's equal it."""
    scene = build_scene(tiny(), SEEDS)
    x = {}
    for name, cls, every in (("plain", Simulation, 0), ("ids", Simulation, 1), ("slots", SlotsAsIds, 1)):
        sim = cls(scene, device=device, reorder_every=every)
        sim.step(3000)
        x[name] = sim.positions()
        assert (sim.reorders > 0) == (every > 0)
    assert np.array_equal(x["ids"], x["plain"])
    assert not np.array_equal(x["slots"], x["plain"])


def test_reordering_between_capacity_overflows_changes_nothing(device, precision):
    """test_device_loop's converging cloud (cells and lists overflow inside blocks, the host resumes the
    step) in blocks of 7 steps, reordered at every build: bitwise the run that never reorders."""
    scene = converging_cloud()
    runs = []
    for every in (0, 1):
        sim = Simulation(scene, device=device, precision=precision, block_steps=7, reorder_every=every)
        sim.step(900)
        runs.append(state_of(sim))
        assert (sim.reorders > 10) == (every > 0) and sim.nb_cap > 16 and sim.cell_cap > 8
        assert np.array_equal(sim.grain_of, np.arange(sim.n)) == (every == 0)  # the lattice is x-major: moved
    assert_same(runs[1], runs[0])


def test_an_instability_names_the_same_grain_ids_when_reordered(device):
    """Two grains colliding with dt = 20 Rayleigh times (test_device_loop's scene) placed so that the cell
    order moves the ids in memory (grains 1 and 2 share the lowest cell, grain 0 is far above: slots
    1, 2, 0): the error names the same step, grains (by id: 1, and 2 where it is flagged too; a slot reported as an id would
    name grain 0) and cause as without reordering,
    and the state left is the same."""
    tr = Scene(positions=[[0, 0, 0]], radii=R).rayleigh_time
    dt = 20 * tr
    gap = 4.5 * dt
    scene = Scene(positions=[[0, 0, 30 * R], [0, 0, R + gap / 2], [0, 0, -R - gap / 2]], radii=R,
                  velocities=[[0, 0, 0], [0, 0, -0.5], [0, 0, 0.5]], gravity=(0, 0, 0), dt=dt, allow_large_dt=True)
    errors = []
    for every in (0, 1):
        sim = Simulation(scene, device=device, reorder_every=every)
        with pytest.raises(InstabilityError) as info:
            sim.step(1000)
        assert np.array_equal(sim.grain_of, [0, 1, 2] if every == 0 else [1, 2, 0])
        errors.append((info.value.step, info.value.grains, str(info.value), sim.step_count, state_of(sim)))
    (step, grains, message, count, state), other = errors
    assert 1 in grains and set(grains) <= {1, 2} and count == step  # slot 0 holds grain 1 when reordered
    assert other[:4] == (step, grains, message, count)
    assert_same(state, other[4])


def test_a_checkpoint_of_a_reordered_batch_resumes_bitwise_in_any_order(device):
    """The tiny hopper's fill: a checkpoint taken after 1500 steps from an engine that reorders at every
    build, restored into a fresh engine that reorders and into one that never does, goes on for 1500
    steps bitwise as the uninterrupted engine (every output by grain id)."""
    scene = build_scene(tiny(), SEEDS)
    sim = Simulation(scene, device=device, reorder_every=1)
    sim.step(1500)
    assert sim.reorders > 1
    saved = sim.checkpoint_state()
    sim.step(1500)
    want = state_of(sim)
    for every in (1, 0):
        other = Simulation(scene, device=device, reorder_every=every)
        other.restore_state(saved)
        other.step(1500)
        assert_same(state_of(other), want)


def test_grains_are_written_and_read_by_id_in_any_order(device):
    """set_velocities, remove_grains and the reads speak grain ids after a reordering: a reversed bed
    (ids descending in z) read back in id order, and the removed grains are the ones asked for."""
    n = 40
    x = np.zeros((n, 3))
    x[:, 2] = -3 * R * np.arange(n)  # grain 0 highest: the cell order reverses the ids
    scene = Scene(positions=x, radii=R, gravity=(0, 0, 0))
    sim = Simulation(scene, device=device, reorder_every=1)
    sim.reorder()
    assert not np.array_equal(sim.grain_of, np.arange(n))
    v = np.zeros((n, 3))
    v[:, 0] = np.arange(n) * 1e-3
    sim.set_velocities(v)
    gone = np.arange(n) % 3 == 0
    sim.remove_grains(gone)
    assert np.array_equal(sim.velocities(), v)
    assert np.array_equal(sim.positions(), x)
    assert np.array_equal(sim.active(), ~gone)
    sim.reorder()  # the removed grains go last in memory
    assert set(sim.grain_of[-gone.sum():]) == set(np.flatnonzero(gone))
    assert np.array_equal(sim.velocities(), v) and np.array_equal(sim.active(), ~gone)


@pytest.mark.parametrize("value", [-1, 2.5, True, 10**7])
def test_reorder_every_out_of_range_is_refused(value):
    with pytest.raises(ParameterError, match="reorder_every"):
        Simulation(Scene(positions=[[0, 0, 0]], radii=R), reorder_every=value)
