"""How a CPU runs a block of steps: one launch of clkernels/step_block.cl, with how many workers.

On PoCL's CPU driver a launch costs tens of microseconds of hand-over between the driver's threads,
five launches a step; a step block is one launch per block, its workers meeting at global barriers that
cost well under a microsecond while every worker has a core. When they do not (more busy threads than
cores: several processes, or other work on the machine), a worker waiting for one the OS preempted
spins for a scheduler slice, and one worker, which never waits, is faster. Any number of workers
gives the same bits (step_block.cl), so the choice is a speed setting alone: by default the first
blocks run with one worker per compute unit where the load average leaves as many cores free, else
with one; then both counts are timed, block by block, the faster kept, and the other tried again now
and then in short blocks, in case the load changed.

PYCLOG_STEP_WORKERS (or Simulation's step_workers) fixes it: 0 launches the kernels one by one (as on
GPUs, other CPU drivers, and for profiles), N runs every block with N workers (1 to the device's compute
units; on a driver other than PoCL's, at the user's word: block_workers).
"""

from __future__ import annotations

import os
import threading
from collections import deque

from pyclog.errors import ParameterError

ENV = "PYCLOG_STEP_WORKERS"
# blocks between two tries of the count that lost the last comparison; doubled each time it loses
# again (a machine that stays oversubscribed pays ~1 slow block in FIRST_RETRY..LAST_RETRY), reset
# when it wins
FIRST_RETRY, LAST_RETRY = 8, 256
# steps of a block that tries the other count: a short block, so that a try that loses (several times
# slower when oversubscribed) costs little; the flags read it adds is ~1 % of such a block
TRIAL_STEPS = 25
# a try wins only when this much faster: several workers over one by 10 % (block times scatter by
# ~10 % with the builds they hold), one worker over several by 1.5x (a busy machine makes several 3-5x
# slower; a noisy one made a 25-step try of one worker look 10 % faster and kept it for half a run)
MARGIN_TO_MORE, MARGIN_TO_ONE = 1.1, 1.5

_busy: dict[int, threading.Lock] = {}
_busy_guard = threading.Lock()


def wanted_step_workers(value=None) -> int | None:
    """value, else PYCLOG_STEP_WORKERS, checked: None (time it), 0 (kernel launches) or a count >= 1."""
    where = "step_workers"
    if value is None:
        text = os.environ.get(ENV, "").strip()
        if not text:
            return None
        where = ENV
        try:
            value = int(text)
        except ValueError:
            raise ParameterError(ENV, text, "0 (one launch per kernel) or a worker count from 1 to 1024; "
                                 "unset: timed") from None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 1024:
        raise ParameterError(where, value, "0 (one launch per kernel) or a worker count from 1 to 1024; None: timed")
    return int(value)


def _load() -> float:
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):  # no load average on this OS: assume the cores are free
        return 0.0


def block_workers(device) -> int:
    """The most workers a step block may have on device: its compute units on PoCL's threaded CPU driver
    (device names "pthread-..." in PoCL 3, "cpu-..." later, but not "cpu-minimal"), whose scheduler
    hands a launch of no more work-groups than threads one work-group per thread (lib/CL/devices/pthread,
    get_wg_index_range), so that all workers run at once; 0 elsewhere (the kernels launch one by one:
    another driver may run two work-groups on one thread, one after the other, and a worker would
    wait for the other forever)."""
    import pyopencl as cl

    name = device.name.strip()
    pocl = "Portable Computing Language" in device.platform.name
    threaded = name.startswith("pthread") or (name.startswith("cpu") and not name.startswith("cpu-minimal"))
    if not (device.type & cl.device_type.CPU and pocl and threaded):
        return 0
    return int(device.max_compute_units)


def device_lock(device) -> threading.Lock:
    """One lock per OpenCL device in this process: a block of several workers holds it, so that two
    engines on one device never each wait for workers that the other's block keeps busy."""
    key = int(device.int_ptr)
    with _busy_guard:
        return _busy.setdefault(key, threading.Lock())


class StepWorkers:
    """The worker count of each step block: `most` (the device's compute units) or 1, whichever ran
    faster (seconds per step, the best of two blocks in a row against the best of the other's last
    three, by a margin: MARGIN_TO_MORE, MARGIN_TO_ONE), or `fixed`."""

    def __init__(self, most: int, fixed: int | None = None, busy: float | None = None):
        """most: the device's compute units; fixed: a count to keep; busy: cores' worth of other work on
        the machine (default: the 1-minute load average, where the OS has one), which decides the count
        of the first blocks: one worker when fewer than `most` cores look free."""
        self.most = max(1, int(most))
        self.fixed = fixed
        self._seconds = {n: deque(maxlen=3) for n in {self.most, 1}}
        self._blocks = 0
        self._retry_every = FIRST_RETRY
        self._retry_at = 0
        busy = _load() if busy is None else busy
        self.best = 1 if (os.cpu_count() or 1) - busy < self.most - 0.5 else self.most
        self._trying = None  # the count under trial, two blocks in a row
        self._compared = False
        self.steps = {n: 0 for n in sorted({self.most, 1})}  # steps run with each count, so far

    @property
    def settled(self) -> bool:
        """Whether the count is decided: fixed, one compute unit, or the first comparison of the two
        counts made (later retries come at growing intervals)."""
        return self.fixed is not None or self.most == 1 or self._compared

    def pick(self, steps: int) -> tuple[int, int]:
        """The count for the next block and its steps (at most `steps`, fewer for a try)."""
        if self.fixed is not None:
            return self.fixed, steps
        if self.most == 1:
            return 1, steps
        if len(self._seconds[self.best]) < 2:  # two blocks of each first (the very first warms up)
            return self.best, steps
        if self._trying is None and self._blocks >= self._retry_at:
            self._trying = 1 if self.best == self.most else self.most
            self._seconds[self._trying].clear()
        if self._trying is not None:
            return self._trying, min(steps, TRIAL_STEPS)
        return self.best, steps

    def took(self, workers: int, seconds: float, steps: int):
        """A block of steps ran with workers in seconds (wall, to its flags read)."""
        self.steps[workers] = self.steps.get(workers, 0) + max(steps, 0)
        if self.fixed is not None or self.most == 1 or steps <= 0:
            return
        self._blocks += 1
        self._seconds[workers].append(seconds / steps)
        if workers != self._trying or len(self._seconds[workers]) < 2:
            return
        margin = MARGIN_TO_ONE if workers == 1 else MARGIN_TO_MORE
        won = min(self._seconds[workers]) * margin < min(self._seconds[self.best])
        first = not self._compared  # the first comparison is no retry that lost
        self._compared = True
        self._retry_every = FIRST_RETRY if won or first else min(2 * self._retry_every, LAST_RETRY)
        self._retry_at = self._blocks + self._retry_every
        if won:
            self.best = workers
        self._trying = None
