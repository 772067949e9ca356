"""A batch run in lanes: on a CPU of several cores, the batch's seeds are dealt to lanes (sub-devices,
pyclog.core.device.cpu_lanes), each lane a Batch of its own with its own engine and queue, and the
lanes poll side by side in threads of this process.

Why: PoCL's threads sleep between two launches of one queue, so one engine keeps a second core only
partly busy (1.0x-1.3x on two cores); two queues give the threads a second stream of launches, 1.3x-1.4x
the runs per hour of one engine, and two processes still more (1.6x: docs/bench/cpu-workers.md).

Replicas never meet, and a replica's trajectory does not depend on which replicas share its engine:
the results are bitwise those of one batch on the whole device (tested), in seed order. A lane's poll
holds the interpreter only to check its replicas; the device work runs with it released.

Lanes are used where nothing looks at the engine between polls: no snapshot or event hooks, no
profile, no given start scene (run_batch decides, lanes_for). A checkpoint holds every lane's state,
and resumes only into the same split of the seeds (its tag says which).
"""

from __future__ import annotations

import dataclasses
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pyclog.core import device as devmod
from pyclog.errors import ParameterError

LANES_ENV = "PYCLOG_LANES"  # lanes per batch on a CPU: 1 runs one engine on the whole device
LANE_KEY = "lane"  # + lane number + "." + the lane's own array name, in a checkpoint of lanes


def wanted_lanes(value=None) -> int | None:
    """Lanes asked for: value, else $PYCLOG_LANES; None: as many as the CPU has cores (and seeds)."""
    if value is None:
        text = os.environ.get(LANES_ENV, "").strip()
        if not text:
            return None
        try:
            value = int(text)
        except ValueError:
            raise ParameterError(LANES_ENV, text, "an integer from 1 (one engine on the whole device) to 1024") from None
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 1024:
        raise ParameterError("lanes", value, "an integer from 1 (one engine on the whole device) to 1024")
    return value


def lanes_for(device, n_seeds: int, wanted: int | None = None) -> list:
    """The devices a batch of n_seeds runs on: one lane per core (or `wanted` lanes, as wanted_lanes gives
    them) of a CPU, at most one per seed; [device] on a GPU or for one seed."""
    wanted = device.max_compute_units if wanted is None else wanted
    return devmod.cpu_lanes(device, min(wanted, n_seeds))


def deal(seeds: list[int], n_lanes: int) -> list[list[int]]:
    """The seeds in n_lanes consecutive parts, as equal as can be (the first parts one longer)."""
    size, extra = divmod(len(seeds), n_lanes)
    parts, start = [], 0
    for k in range(n_lanes):
        end = start + size + (k < extra)
        parts.append(seeds[start:end])
        start = end
    return parts


def in_whole_batch(result, offset: int):
    """result with the grain ids of its arch record (pyclog.hopper.arch) shifted by offset; walls stay -1."""
    if result is None or result.arch is None or offset == 0:
        return result
    arch = dict(result.arch)
    for name in ("grain_id", "contact_grain", "load_grains"):
        arch[name] = np.asarray(arch[name]) + offset
    other = np.asarray(arch["contact_other"])
    arch["contact_other"] = np.where(other >= 0, other + offset, other)
    shifted = dataclasses.replace(result, arch=arch)
    shifted.watched = result.watched  # not a field: replace() leaves it out
    return shifted


class Lanes:
    """The Batch interface run_batch needs (done, poll, report, resume, save, results) over several Batches,
    one per lane."""

    snap_every = 0  # lanes are used only without snapshots (run_batch)

    def __init__(self, batches):
        self.batches = list(batches)
        self.seeds = [s for b in self.batches for s in b.seeds]
        self._pool = ThreadPoolExecutor(max_workers=len(self.batches), thread_name_prefix="pyclog-lane")

    @property
    def done(self) -> bool:
        return all(b.done for b in self.batches)

    @property
    def results(self):
        """Every lane's results in seed order, the grains of their arch records numbered as in one engine of
        the whole batch (the grain ids of lane k start after the grains of the lanes before it)."""
        out, offset = [], 0
        for b in self.batches:
            out += [in_whole_batch(r, offset) for r in b.results]
            offset += b.scene.n_grains
        return out

    def poll(self):
        """One poll of every lane not yet done, side by side; a lane's error is raised here (the first
        lane's first), after every lane has finished its poll."""
        running = [self._pool.submit(b.poll) for b in self.batches if not b.done]
        errors = [f.exception() for f in running]
        for e in errors:
            if e is not None:
                raise e

    def close(self):
        self._pool.shutdown(wait=True)

    def report(self, progress):
        from pyclog.hopper.progress import report_batch

        # the lanes step in lock-step until they end: the batch is where its furthest lane is, and its
        # rate is that lane's steps per second, as one engine's would be
        b0 = max(self.batches, key=lambda b: b.sim.step_count)
        rate = b0.sim.step_count / max(time.perf_counter() - min(b.wall0 for b in self.batches), 1e-9)
        report_batch(progress, b0.sim.time, b0.sim.step_count, [str(ph) for b in self.batches for ph in b.phase],
                     int(sum(b.counts.sum() for b in self.batches)), rate, len(self.batches))

    # ---- checkpoints: every lane's state in one file ---------------------------------------------------------
    def tag(self) -> dict:
        tag = self.batches[0].tag()
        tag["seeds"] = list(self.seeds)
        tag["lanes"] = [list(b.seeds) for b in self.batches]
        return tag

    def resume(self, checkpoint) -> dict:
        from pyclog.hopper.checkpoint import say_resuming

        tag = self.tag()
        saved = checkpoint.load(tag)
        if saved is not None:
            meta, arrays = saved
            restored, once = [], _SaidOnce(checkpoint)
            for k, b in enumerate(self.batches):
                prefix = f"{LANE_KEY}{k}."
                own = {name[len(prefix):]: v for name, v in arrays.items() if name.startswith(prefix)}
                # a lane whose state does not fit starts over, with a message (the tag matched, so it should fit)
                if b.restore(meta["protocol"]["lanes"][k], own, once, announce=False):
                    restored.append(b)
            if restored:  # where the batch stands: the lanes still running are all at the latest step
                last = max(restored, key=lambda b: b.sim.step_count)
                say_resuming(checkpoint, [s for b in restored for s in b.seeds], last.sim.time, last.sim.step_count)
        return tag

    def save(self, checkpoint, tag):
        hosts, arrays = [], {}
        for k, b in enumerate(self.batches):
            host, own = b.state()
            hosts.append(host)
            arrays.update({f"{LANE_KEY}{k}.{name}": v for name, v in own.items()})
        checkpoint.save(tag, {"lanes": hosts}, arrays)


class _SaidOnce:
    """checkpoint's path and log for the lanes' restores, each message said once (other clog criteria are
    other for every lane)."""

    def __init__(self, checkpoint):
        self.path, self._log, self._said = checkpoint.path, checkpoint.log, set()

    def log(self, message: str):
        if message not in self._said:
            self._said.add(message)
            self._log(message)
