"""Step blocks on a CPU (clkernels/step_block.cl, pyclog.core.step_workers): a block of steps in one
launch, with one worker or several meeting at global barriers, gives bitwise the trajectory of the
kernels launched one by one, through rebuilds, capacity overflows, exits, sinks and instabilities;
the worker count is a timed speed choice; bad settings are refused before any work."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from test_device_loop import assert_same, colliding_pair, converging_cloud, state_of
from tiny_hopper import tiny

from pyclog import InstabilityError, Scene, Simulation
from pyclog.core.step_workers import (
    FIRST_RETRY,
    TRIAL_STEPS,
    StepWorkers,
    block_workers,
    device_lock,
    wanted_step_workers,
)
from pyclog.errors import ParameterError
from pyclog.hopper.fill import build_scene
from pyclog.hopper.geometry import PLATE

R = 0.5e-3


@pytest.fixture
def cpu(device):
    if not block_workers(device):
        pytest.skip("step blocks run on PoCL's CPU driver only")
    return device


def worker_counts(device):
    """Kernel launches (0), one worker, and the device's compute units (several, where it has them)."""
    return sorted({0, 1, int(device.max_compute_units)})


def test_a_block_of_steps_is_the_kernels_trajectory_through_rebuilds_and_overflows(cpu, precision):
    """The converging cloud of test_device_loop (rebuilds, and cell and list overflows inside blocks) for
    900 steps in blocks of 64: launched kernel by kernel, in one launch per block with one worker and
    with a worker per compute unit, every output is the same, bitwise."""
    runs = {}
    for workers in worker_counts(cpu):
        sim = Simulation(converging_cloud(), device=cpu, precision=precision, block_steps=64, step_workers=workers)
        caps = (sim.nb_cap, sim.cell_cap)
        sim.step(300)
        sim.step(600)
        assert sim.nb_cap > caps[0] and sim.cell_cap > caps[1], "both capacities overflowed while stepping"
        assert (sim.workers is None) == (workers == 0)
        runs[workers] = state_of(sim)
    assert runs[0]["rebuilds"] > 10
    for workers, run in runs.items():
        assert_same(runs[0], run), workers


def test_a_hopper_with_exits_steps_alike_with_any_workers(cpu):
    """Two replicas of the tiny hopper, filling then draining (exits, grains sinking, the work list
    shortened): kernel launches, one worker, several, and the timed default give the same bits."""
    scene = build_scene(tiny(outlet="4 d"), [1, 2])
    runs = {}
    for workers in [*worker_counts(cpu), None]:
        sim = Simulation(scene, device=cpu, block_steps=50, step_workers=workers)
        sim.step(2000)
        sim.set_wall(PLATE, False)
        sim.step(2500)
        runs[workers] = state_of(sim)
    assert runs[0]["counts"].min() > 0 and not runs[0]["active"].all(), "grains exited and sank"
    for workers, run in runs.items():
        assert_same(runs[0], run), workers


def test_fewer_grains_than_workers(cpu):
    """One grain pushed off a plane it overlaps, flying up and falling back, with as many workers as
    compute units: it is stepped once a step (a worker with no grains only waits), as with kernel
    launches (stepped twice, it would not be bitwise where they leave it)."""
    from pyclog import Material, Plane

    scene = Scene(positions=[[0, 0, 0.99 * R]], radii=R, materials=(Material(young=70e6),), walls=(Plane(),), dt=1e-6)
    runs = [state_of(_stepped(Simulation(scene, device=cpu, step_workers=w), 3000)) for w in worker_counts(cpu)]
    assert runs[0]["x"][0, 2] > 1.5 * R, "the plane pushed it up"
    for run in runs[1:]:
        assert_same(runs[0], run)


def _stepped(sim, n):
    sim.step(n)
    return sim


def test_an_instability_in_a_block_stops_it_where_the_kernels_stop(cpu):
    """test_device_loop's colliding pair, the whole run one block: the same step, grains, message and
    state left behind with any worker count."""
    scene = colliding_pair()
    seen = []
    for workers in worker_counts(cpu):
        sim = Simulation(scene, device=cpu, block_steps=1000, step_workers=workers)
        with pytest.raises(InstabilityError) as info:
            sim.step(1000)
        seen.append((info.value.step, info.value.grains, str(info.value), sim.step_count, state_of(sim)))
    for other in seen[1:]:
        assert other[:4] == seen[0][:4]
        assert_same(seen[0][4], other[4])


def test_an_engine_waits_for_no_worker_that_another_engine_keeps_busy(cpu):
    """While the device's lock is held (another engine's block of several workers), a block runs with
    one worker, and its result is the same."""
    scene = build_scene(tiny(outlet="4 d"), [1])
    free = Simulation(scene, device=cpu, step_workers=int(cpu.max_compute_units))
    held = Simulation(scene, device=cpu, step_workers=int(cpu.max_compute_units))
    free.step(400)
    lock = device_lock(cpu)
    assert lock is device_lock(cpu)
    with lock:
        done = threading.Event()
        worker = threading.Thread(target=lambda: (held.step(400), done.set()))
        worker.start()
        worker.join(timeout=120)
    assert done.is_set(), "the engine waited on the held lock"
    assert_same(state_of(free), state_of(held))


def test_the_faster_count_is_kept_and_the_other_tried_again_later():
    """StepWorkers with block times given: two blocks of each count first, then the faster count; the
    other is tried again in short blocks after FIRST_RETRY blocks, then less and less often while it
    loses, and taken when it wins."""
    choice = StepWorkers(most=2, busy=0.0)
    seconds = {2: 1.0e-3, 1: 2.0e-3}  # per step: several workers faster

    def run_blocks(n):
        picked = []
        for _ in range(n):
            workers, steps = choice.pick(100)
            picked.append((workers, steps))
            choice.took(workers, seconds[workers] * steps, steps)
        return picked

    assert not choice.settled
    first = run_blocks(3)
    assert not choice.settled  # a bench times its steps only once the first comparison is made
    first += run_blocks(1)
    assert first == [(2, 100), (2, 100), (1, TRIAL_STEPS), (1, TRIAL_STEPS)]
    assert choice.best == 2 and choice.settled
    later = run_blocks(100)
    tries = [k for k, (w, _) in enumerate(later) if w == 1]
    assert tries[:2] == [FIRST_RETRY, FIRST_RETRY + 1]
    gaps = np.diff(tries[::2])
    assert (gaps[1:] > gaps[:-1]).all(), "tries of a losing count grow rarer"
    seconds.update({2: 5.0e-3})  # the machine gets oversubscribed: one worker is now faster
    run_blocks(300)
    assert choice.best == 1
    assert choice.pick(100) in ((1, 100), (2, TRIAL_STEPS))


def test_one_worker_must_be_much_faster_to_be_kept():
    """Block times scatter: one worker 20 % faster than several in its tries is noise, and several stay
    (MARGIN_TO_ONE); 2x faster is a busy machine, and one worker is taken."""
    for one_per_step, kept in ((0.8e-3, 2), (0.5e-3, 1)):
        choice = StepWorkers(most=2, busy=0.0)
        seconds = {2: 1.0e-3, 1: one_per_step}
        for _ in range(6):
            workers, steps = choice.pick(100)
            choice.took(workers, seconds[workers] * steps, steps)
        assert choice.best == kept


def test_a_fixed_count_is_never_changed():
    choice = StepWorkers(most=4, fixed=3)
    assert choice.settled and StepWorkers(most=1).settled
    for _ in range(20):
        assert choice.pick(100) == (3, 100)
        choice.took(3, 1.0, 100)
    assert StepWorkers(most=1).pick(100) == (1, 100)


def test_a_busy_machine_starts_with_one_worker():
    """Other work on every core (the load average): the first blocks run one worker, then several are
    tried; free cores: several first."""
    import os

    cores = os.cpu_count() or 1
    busy = StepWorkers(most=2, busy=float(cores))
    assert busy.pick(100) == (1, 100)
    for _ in range(2):
        busy.took(*busy.pick(100)[:1], 1e-3 * 100, 100)
    assert busy.pick(100) == (2, TRIAL_STEPS)
    if cores >= 2:
        assert StepWorkers(most=2, busy=0.0).pick(100) == (2, 100)


@pytest.mark.parametrize("value", [-1, 2.5, True, 2000, "two"])
def test_bad_worker_counts_are_refused(value, monkeypatch):
    monkeypatch.delenv("PYCLOG_STEP_WORKERS", raising=False)
    with pytest.raises(ParameterError, match="step_workers"):
        Simulation(Scene(positions=[[0, 0, 0]], radii=R), step_workers=value)


@pytest.mark.parametrize("text", ["x", "-2", "1.5"])
def test_a_bad_environment_value_is_refused(text, monkeypatch):
    monkeypatch.setenv("PYCLOG_STEP_WORKERS", text)
    with pytest.raises(ParameterError, match="PYCLOG_STEP_WORKERS"):
        wanted_step_workers()


def test_the_environment_sets_the_path(cpu, monkeypatch):
    monkeypatch.setenv("PYCLOG_STEP_WORKERS", "0")
    assert Simulation(Scene(positions=[[0, 0, 0]], radii=R), device=cpu).workers is None
    monkeypatch.setenv("PYCLOG_STEP_WORKERS", "1")
    assert Simulation(Scene(positions=[[0, 0, 0]], radii=R), device=cpu).workers.fixed == 1
    monkeypatch.delenv("PYCLOG_STEP_WORKERS")
    assert wanted_step_workers() is None


def test_step_blocks_are_the_default_on_pocl_cpus_alone(device):
    """PoCL's threaded CPU driver: step blocks of up to its compute units; any other device launches the
    kernels one by one unless asked."""
    import pyopencl as cl

    sim = Simulation(Scene(positions=[[0, 0, 0]], radii=R), device=device)
    pocl_cpu = bool(device.type & cl.device_type.CPU) and "Portable Computing Language" in device.platform.name
    if pocl_cpu and not device.name.startswith("cpu-minimal"):
        assert block_workers(device) == device.max_compute_units and sim.workers.most == device.max_compute_units
    else:
        assert block_workers(device) == 0 and sim.workers is None


def test_more_workers_than_compute_units_are_refused(cpu):
    most = int(cpu.max_compute_units)
    with pytest.raises(ParameterError, match=f"1 to {most}"):
        Simulation(Scene(positions=[[0, 0, 0]], radii=R), device=cpu, step_workers=most + 1)
