"""Device buffers of a CPU in host memory on transparent huge pages (2 MiB instead of 4 KiB).

A step over a bed of 1e5-1e6 grains reads some twenty buffers at once, each at the grain and at its
neighbours up to a layer of cells away: with 4 KiB pages that is thousands of pages in use at a time,
more than the CPU's TLB maps, and each miss costs a walk of the page tables. With 2 MiB pages a 1e6
bed's 1.3 GB are some 700 pages. Measured (pyclog's scaling bed, float64, 2-core AMD EPYC, PoCL 3.1, one
process, two engines timed in turn): 0.93x the step at 1e6 grains, 0.95x at 1e5 (docs/bench/profile.md).

Linux hands out huge pages to memory that asks for them (madvise(MADV_HUGEPAGE)) when
/sys/kernel/mm/transparent_hugepage/enabled says "madvise" (Debian's default) or "always". PoCL
allocates its buffers itself, so the engine allocates them here instead, in memory that asks, and gives
them to the driver with CL_MEM_USE_HOST_PTR, which a CPU driver uses in place. Where the kernel has no
huge pages to give, the memory is ordinary memory and nothing else changes: the results are the same
bits either way. PYCLOG_HUGE_PAGES=0 turns this off.
"""

from __future__ import annotations

import mmap
import os
import sys
from pathlib import Path

import numpy as np

HUGE_PAGE = 2 << 20  # bytes; buffers smaller than one stay with the driver
THP_MODE = Path("/sys/kernel/mm/transparent_hugepage/enabled")


def system_mode() -> str:
    """The kernel's transparent-huge-page mode ("always", "madvise", "never"), "" where there is none."""
    try:
        text = THP_MODE.read_text()
    except OSError:
        return ""
    return text[text.index("[") + 1: text.index("]")] if "[" in text else ""


def wanted(device) -> bool:
    """Whether buffers on device go to huge-page host memory: a CPU device, a kernel that gives huge pages
    to memory that asks (madvise or always), and PYCLOG_HUGE_PAGES not 0."""
    import pyopencl as cl

    if os.environ.get("PYCLOG_HUGE_PAGES", "1").strip() == "0":
        return False
    return bool(device.type & cl.device_type.CPU) and hasattr(mmap, "MADV_HUGEPAGE") and \
        system_mode() in ("always", "madvise")


class HostMemory:
    """The huge-page host memory under one queue's buffers. A buffer's memory must outlive the commands
    that use it, which may still be queued when Python drops the buffer (a temporary of the reorder), so
    every buffer is held here too, and release(), called after the queue has finished, lets go of those
    that nobody else holds."""

    def __init__(self):
        self._held: list = []  # [(buffer, its host memory)]

    def buffer(self, cl, ctx, nbytes: int, values: np.ndarray | None = None):
        """A READ_WRITE buffer of nbytes in huge-page host memory, holding values' bytes (else zeros)."""
        host = host_bytes(nbytes)
        if values is not None:
            host[:] = values.reshape(-1).view(np.uint8)
        buf = cl.Buffer(ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.USE_HOST_PTR, hostbuf=host)
        self._held.append((buf, host))
        return buf

    def release(self):
        """Free the buffers (and their memory) that only this list still holds; their queue has finished."""
        # references to a buffer only held here: the list's pair, the loop's name, getrefcount's argument
        self._held = [(buf, host) for buf, host in self._held if sys.getrefcount(buf) > 3]


def host_bytes(nbytes: int) -> np.ndarray:
    """nbytes of zeroed host memory (uint8) starting on a huge-page boundary, asking for huge pages before
    any page of it is touched (the array keeps its mapping alive)."""
    region = mmap.mmap(-1, nbytes + HUGE_PAGE, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    region.madvise(mmap.MADV_HUGEPAGE)
    start = np.frombuffer(region, np.uint8).__array_interface__["data"][0]
    return np.frombuffer(region, np.uint8, count=nbytes, offset=(-start) % HUGE_PAGE)
