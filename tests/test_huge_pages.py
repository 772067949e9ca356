"""Large buffers of a CPU device in huge-page host memory (pyclog.core.huge_pages): the memory starts on
a huge-page boundary, zeroed or holding the values given; a bed stepped with it gives the same bits as
without it; buffers dropped by the engine are let go once the queue has finished; the switch follows
the device, the kernel's mode and PYCLOG_HUGE_PAGES."""

from __future__ import annotations

import numpy as np
import pytest

from pyclog import Simulation
from pyclog.bench import packed_bed
from pyclog.core import huge_pages
from pyclog.core.huge_pages import HUGE_PAGE, HostMemory, host_bytes


def test_host_memory_starts_on_a_huge_page_and_is_zero():
    mem = host_bytes(3 * HUGE_PAGE + 5)
    assert mem.nbytes == 3 * HUGE_PAGE + 5
    assert mem.__array_interface__["data"][0] % HUGE_PAGE == 0
    assert not mem.any()
    mem[-1] = 7  # writable to its last byte
    assert mem[-1] == 7


def test_a_buffer_holds_the_values_and_is_let_go_when_dropped(device):
    import pyopencl as cl

    ctx = cl.Context([device])
    queue = cl.CommandQueue(ctx)
    memory = HostMemory()
    values = np.arange(HUGE_PAGE // 4, dtype=np.int32)
    kept = memory.buffer(cl, ctx, values.nbytes, values)
    dropped = memory.buffer(cl, ctx, values.nbytes)
    back = np.empty_like(values)
    cl.enqueue_copy(queue, back, kept)
    cl.enqueue_copy(queue, values, dropped)
    queue.finish()
    assert np.array_equal(back, np.arange(HUGE_PAGE // 4)) and not values.any()
    del dropped
    memory.release()
    assert [buf for buf, _ in memory._held] == [kept]


def _stepped(scene, huge, monkeypatch):
    monkeypatch.setenv("PYCLOG_HUGE_PAGES", "1" if huge else "0")
    sim = Simulation(scene, precision="float64", reorder_every=2)
    assert (sim._huge_pages is not None) == (huge and huge_pages.wanted(sim.device))
    if huge:
        assert len(sim._huge_pages._held) >= 2, "the grain-wall history and the reorder scratch pass a huge page"
    sim.step(150)
    return sim.checkpoint_state()


def test_a_bed_on_huge_pages_steps_to_the_same_bits(device, monkeypatch):
    """20,000 grains as a granular gas (rebuilds and reorders, whose temporaries are dropped while their
    copies are queued), some buffers above a huge page: the same state with and without."""
    if not huge_pages.wanted(device):
        pytest.skip(f"no huge pages on this device and kernel (mode {huge_pages.system_mode()!r})")
    scene = packed_bed(20_000, jitter=0.01)
    with_huge, without = _stepped(scene, True, monkeypatch), _stepped(scene, False, monkeypatch)
    for name in ("pos", "vel", "omega", "force", "torque", "nb_index", "nb_shear"):
        assert np.array_equal(with_huge[name], without[name]), name


def test_the_switch_follows_the_environment_and_the_device(device, monkeypatch):
    monkeypatch.setenv("PYCLOG_HUGE_PAGES", "0")
    assert not huge_pages.wanted(device)
    monkeypatch.setenv("PYCLOG_HUGE_PAGES", "1")
    monkeypatch.setattr(huge_pages, "system_mode", lambda: "never")
    assert not huge_pages.wanted(device)
    monkeypatch.setattr(huge_pages, "system_mode", lambda: "madvise")
    import pyopencl as cl

    assert huge_pages.wanted(device) == bool(device.type & cl.device_type.CPU)
