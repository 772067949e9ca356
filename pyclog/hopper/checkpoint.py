"""Checkpoints of a batch in progress, so that a killed long batch resumes where it was saved.

A checkpoint holds the complete state of one batch at a protocol poll (where host and device agree):
the engine's (Simulation.state: every device buffer that carries state from step to step, the
capacities and counters) and the protocol's (each replica's phase, opening step, clog watches and
finished results). A batch restored from it goes on bitwise as the uninterrupted batch would have,
on the same device with the same precision. It is written every ``output.checkpoint_minutes`` of
wall-clock time (0: never) and removed once the batch's runs are committed to the store.

The file (docs/checkpoints.md): a NumPy .npz archive (a zip of .npy arrays, no pickles; zip checks
a CRC-32 of every member when it is read) with a JSON member ``meta``: the format, the tag (what the
checkpoint is of: pyclog version, scene digest, seeds, precision, device), the protocol state and
whatever the caller keeps with it. It is written to PATH.tmp, fsync'ed, renamed over PATH (atomic
on POSIX) and the folder fsync'ed, so a kill or a power loss during a write leaves the previous
checkpoint whole; a left-over PATH.tmp is overwritten by the next write.

A checkpoint whose tag differs from the batch's (another scene, other seeds, precision, device or
pyclog version) could not give the same result: `pyclog run` refuses it before any work (it would
otherwise discard the interrupted command's work without a word); a campaign task ignores it with a
message and starts from the beginning (the campaign, not the checkpoint, says what to run). A
checkpoint that cannot be read (truncated, damaged) is ignored with a message, and the batch starts
from the beginning: nothing stored is lost, only the time since the batch started.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
import zipfile
from pathlib import Path

import numpy as np

from pyclog.errors import PyclogError

FORMAT = "pyclog-checkpoint-1"
META = "meta"
TAG_KEYS = ("format", "version", "scene", "seeds", "precision", "device", "lanes")
# "lanes": the seeds of each lane of a batch run in lanes (pyclog.hopper.lanes); absent for one engine
TAG_NAMES = {"format": "checkpoint format", "version": "pyclog version", "scene": "scene", "seeds": "seeds",
             "precision": "precision", "device": "device", "lanes": "split of the seeds into lanes"}


class CheckpointError(PyclogError):
    """A checkpoint that cannot be read (truncated or damaged) or that belongs to other work."""


def tmp_of(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")


def make_tag(scene_digest: str, seeds, precision: str, device: str) -> dict:
    """What a checkpoint is of: only a batch with the same tag may resume from it."""
    from pyclog import __version__

    return {"format": FORMAT, "version": __version__, "scene": scene_digest, "seeds": [int(s) for s in seeds],
            "precision": precision, "device": device}


def tag_differences(saved: dict, wanted: dict) -> list[str]:
    """The names of what differs between two tags ("seeds", "device", ...)."""
    return [TAG_NAMES[k] for k in TAG_KEYS if saved.get(k) != wanted.get(k)]


def describe_tag(tag: dict) -> str:
    from pyclog.hopper.estimate import plural

    seeds = tag.get("seeds") or []
    span = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seed_span(seeds)}"
    return (f"{span} ({plural(len(seeds), 'replica')}) of scene {tag.get('scene')}, {tag.get('precision')} on "
            f"{tag.get('device')}, pyclog {tag.get('version')}")


def seed_span(seeds) -> str:
    seeds = list(seeds)
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ", ".join(map(str, seeds[:6])) + (", ..." if len(seeds) > 6 else "")


def say_resuming(checkpoint, seeds, t: float, step: int):
    """Tell checkpoint's log where the batch of these seeds resumes: at time t (s), step."""
    which = "seed" if len(seeds) == 1 else "seeds"
    checkpoint.log(f"resuming {which} {seed_span(seeds)} from checkpoint at t = {t:.4f} s, step {step:,} ({checkpoint.path})")


def write(path: str | Path, meta: dict, arrays: dict[str, np.ndarray]):
    """Write a checkpoint atomically: PATH.tmp, fsync, rename over PATH, fsync of the folder.
    An OSError (disk full, permissions) leaves PATH as it was and removes PATH.tmp."""
    path = Path(path)
    tmp = tmp_of(path)
    text = json.dumps(meta, allow_nan=True).encode()
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **{META: np.frombuffer(text, np.uint8)}, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def read(path: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """(meta, arrays) of a checkpoint; CheckpointError when it cannot be read whole."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}  # every member read: zip checks each one's CRC-32
        meta = json.loads(arrays.pop(META).tobytes())
    except FileNotFoundError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zipfile.LargeZipFile) as exc:
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(exc).__name__}: {exc}): it is truncated "
                              "or damaged") from None
    if not isinstance(meta, dict) or meta.get("tag", {}).get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a {FORMAT} file")
    return meta, arrays


CHECKPOINT_BYTES_PER_GRAIN = 1024  # bytes per grain and replica: about 440 measured (150 and 600 grains), x 2 for contacts


def checkpoint_bytes(n_grains: int, replicas: int) -> int:
    """Room a batch's checkpoint takes on disk while it is rewritten (the old file and PATH.tmp side
    by side), with margin: what the disk checks before a command reserve for it."""
    return 2 * ((64 << 10) + CHECKPOINT_BYTES_PER_GRAIN * n_grains * replicas)


def task_file(folder: str | Path, scene_digest: str, seeds) -> Path:
    """The checkpoint of one campaign task (a batch of seeds of one configuration) in folder."""
    seeds = [int(s) for s in seeds]
    key = hashlib.sha256(json.dumps(seeds).encode()).hexdigest()[:8]
    return Path(folder) / f"{scene_digest}-seed{seeds[0]:08d}-{len(seeds)}-{key}.ckpt"


class BatchCheckpoint:
    """Where and how often run_batch saves its batch, and what it keeps with the state.

    path: the checkpoint file; minutes: wall-clock minutes between saves (0: never save, but still
    resume from a checkpoint there); extra: JSON-able values written with every save (the caller's
    bookkeeping, e.g. `pyclog run`'s command); log: where messages go (None: nowhere).
    """

    def __init__(self, path: str | Path, minutes: float, extra: dict | None = None, log=None, clock=time.monotonic):
        self.path = Path(path)
        self.interval_s = 60.0 * float(minutes)
        self.extra = dict(extra or {})
        self.log = log or (lambda message: None)
        self.clock = clock
        self._last = clock()
        self.saves = 0
        self.failed = False

    def _say(self, message: str):
        self.log(message)

    def load(self, tag: dict) -> tuple[dict, dict] | None:
        """The saved (meta, arrays) for a batch of this tag; None when there is none, or when it is
        unreadable or of other work (ignored, with a message)."""
        try:
            meta, arrays = read(self.path)
        except FileNotFoundError:
            return None
        except CheckpointError as exc:
            self._say(f"{exc}; ignored: the batch starts from the beginning")
            return None
        if "protocol" not in meta:  # `pyclog run`'s bookkeeping between batches, no batch state
            return None
        diff = tag_differences(meta["tag"], tag)
        if diff:
            self._say(f"checkpoint {self.path} is of {describe_tag(meta['tag'])}, not of this batch (other "
                      f"{', '.join(diff)}); ignored: the batch starts from the beginning")
            return None
        return meta, arrays

    def due(self) -> bool:
        return self.interval_s > 0 and not self.failed and self.clock() - self._last >= self.interval_s

    def save(self, tag: dict, protocol: dict, arrays: dict):
        """Write the batch's state now. A failure (disk full, permissions) is reported once and
        checkpoints stop for this batch; the batch itself goes on (a checkpoint only saves time)."""
        meta = {"tag": tag, "protocol": protocol, **self.extra}
        try:
            self.path.parent.mkdir(exist_ok=True)  # a campaign's checkpoint folder, made at its first save
            write(self.path, meta, arrays)
        except OSError as exc:
            self.failed = True
            self._say(f"cannot write checkpoint {self.path} ({exc.strerror or exc}); the batch goes on without "
                      "checkpoints")
            return
        self.saves += 1
        self._last = self.clock()

    def remove(self):
        for p in (self.path, tmp_of(self.path)):
            with contextlib.suppress(OSError):  # gone already, or not a file of ours
                p.unlink()


# ---- `pyclog run`: the command being resumed ----------------------------------------------------------
def run_file(out: str | Path) -> Path:
    """The checkpoint of `pyclog run --out OUT`: OUT.checkpoint, beside the store."""
    out = Path(out)
    return out.with_name(out.name + ".checkpoint")


class RunCheckpoint:
    """The checkpoint file of one `pyclog run` command writing a store: between batches, which batch
    comes next; during a batch, that batch's state (BatchCheckpoint); between a batch's end and its
    commit, the runs about to be committed (so that a kill there neither loses nor doubles them: a
    rerun commits exactly those rows, by run id, whatever --replace or --keep-both did).

    command: what identifies the command (scene digest, all seeds, batch size, what an existing seed
    does, precision, device, pyclog version); a checkpoint of another command is refused before any
    work, with what differs, rather than silently discarded."""

    def __init__(self, out: str | Path, command: dict, minutes: float, log=None):
        self.path = run_file(out)
        self.pending_saved = False  # the file holds the rows of the batch being committed
        self.command = command
        self.minutes = minutes
        self.log = log or (lambda message: None)

    def tag(self) -> dict:
        c = self.command
        return make_tag(c["scene"], c["seeds"], c["precision"], c["device"])

    def resume_point(self) -> tuple[int, list[dict] | None]:
        """(index in the seeds of the next batch, the rows of that batch awaiting their commit or
        None); (0, None) with no checkpoint, or an unreadable one (with a message). CheckpointError
        when the checkpoint is another command's."""
        try:
            meta, arrays = read(self.path)
        except FileNotFoundError:
            return 0, None
        except CheckpointError as exc:
            self.log(f"{exc}; ignored: the command starts from its first batch")
            return 0, None
        saved = meta.get("command", {})
        if saved != self.command:
            diff = [k.replace("_", " ") for k in sorted(set(saved) | set(self.command))
                    if saved.get(k) != self.command.get(k)]
            was = saved.get("seeds") or [0]
            raise CheckpointError(
                f"{self.path} holds an interrupted `pyclog run` into this store (seeds {seed_span(was)}, batch "
                f"{saved.get('batch')}, {saved.get('precision')} on {saved.get('device')}, pyclog {saved.get('version')}) "
                f"that this command does not match (other {', '.join(diff)}); rerun that command to resume it, or "
                "delete the file to discard its batch in progress")
        pending = meta.get("pending")
        if pending is not None:
            pending = rows_from_checkpoint(pending, arrays)
            self.pending_saved = True  # the caller commits them again, then after_commit
        return int(meta["batch_start"]), pending

    def batch(self, start: int) -> BatchCheckpoint:
        """The BatchCheckpoint of the batch that starts at seeds[start]."""
        return BatchCheckpoint(self.path, self.minutes, extra={"command": self.command, "batch_start": start},
                               log=self.log)

    def _write(self, start: int, pending=None, arrays=None) -> bool:
        """Write the checkpoint; False when it cannot be written (disk full, permissions), which never
        stops the command: the file there (whole: writes are atomic) is left as it was."""
        meta = {"tag": self.tag(), "command": self.command, "batch_start": start}
        if pending is not None:
            meta["pending"] = pending
        try:
            write(self.path, meta, arrays or {})
        except OSError as exc:
            self.log(f"cannot write checkpoint {self.path} ({exc.strerror or exc}); going on without it (the last one written is kept)")
            return False
        return True

    def before_commit(self, start: int, rows: list[dict]):
        """The rows as JSON, their arrays (exit times exactly as floats; arch records) beside them."""
        arrays = {f"{ROW_ARCH}{k}.{name}": v for k, r in enumerate(rows) if r.get("arch") is not None
                  for name, v in r["arch"].items()}
        self.pending_saved = self._write(
            start, [{**r, "exit_times_s": [float(x) for x in r["exit_times_s"]], "arch": r.get("arch") is not None}
                    for r in rows], arrays)

    def after_commit(self, next_start: int):
        """After the commit of the batch before next_start. When this write fails, the checkpoint left
        there is still true if it holds that batch's rows (before_commit wrote them: a rerun commits them
        again by run id, the same runs, and goes on at next_start). Otherwise it points at the batch just
        committed, which a rerun would run again: it is removed (a rerun after a kill then starts over,
        its stored seeds refused as usual)."""
        if not self._write(next_start) and not self.pending_saved:
            self.remove()
            self.log(f"removed checkpoint {self.path}: it could not be brought up to date after the commit")
        self.pending_saved = False

    def remove(self):
        for p in (self.path, tmp_of(self.path)):
            with contextlib.suppress(OSError):  # gone already, or not a file of ours
                p.unlink()


ROW_ARCH = "row-arch-"  # + row + "." + field: a pending row's arch record


def rows_from_checkpoint(rows: list[dict], arrays: dict) -> list[dict]:
    """The pending rows of a `pyclog run` checkpoint, their exit times and arch records as arrays."""
    out = []
    for k, r in enumerate(rows):
        prefix = f"{ROW_ARCH}{k}."
        arch = {n[len(prefix):]: v for n, v in arrays.items() if n.startswith(prefix)} if r.get("arch") else None
        out.append({**r, "exit_times_s": np.asarray(r["exit_times_s"], np.float64), "arch": arch})
    return out
