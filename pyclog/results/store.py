"""The results store: one layout for `pyclog run` files and campaign stores, safe against anything.
(Over 800 lines on purpose: the journal, the base, the lock and the writer are one commit protocol
whose crash safety is argued below as a whole; the record's columns are in store_schema, stores of
earlier formats in store_legacy, the model check in model_check.)

A store at PATH (say runs.h5) is up to three files side by side:

- PATH, the *base*: an HDF5 file (format "pyclog-store-2") holding the store's description (kind
  "runs" or "campaign", the campaign text), one group per scene configuration and one column per
  field of the run record (protocol.RunResult, plus run_id, config and worker; the arch record, a
  set of ragged arrays, in the group /runs/arch, absent from stores written before it), every dataset with
  a `units` and a `description` attribute and HDF5's Fletcher32 checksum filter, so a flipped byte
  in the data is reported (StoreCorrupt, naming the store, the dataset and the runs), never read
  back as a number. The base is only ever replaced whole: written to PATH.tmp, fsync'ed, renamed
  over PATH (atomic on POSIX) and the directory fsync'ed.
- PATH.journal, the runs committed since the base was last written: an append-only file of
  records `b"PCJ1" | payload length | CRC-32 of the payload | CRC-32 of those 12 bytes | payload`
(u32 each, little-endian), the payload a
  JSON header (the runs' columns, new configurations, the campaign description) followed by the
  runs' exit times as raw little-endian float64, then their arch records' arrays (pyclog.hopper.arch), each
  bitwise what the run produced. A commit is one
  record: one write at the end of the file and one fsync, so its cost does not grow with the
  store (no copy of the file, no HDF5 metadata rewritten), at 100 runs as at 100,000.
- PATH.lock, held (fcntl.flock, exclusive, non-blocking) by the one process writing the store and
  holding that process's PID and host. The kernel drops a flock when its holder exits, kill -9
  included, so a crash never leaves the store locked; a second writer is refused at once with the
  holder's PID and host. The writer removes the lock file when it closes (taking the lock then
  checks that the locked file is still the one at PATH.lock, so removing it cannot let two in).
  Local file systems and NFSv4 (Linux maps flock to NFS byte-range locks) honour it; a network file
  system without locks does not: write a store there from one process only.

Why this survives kill -9 and power loss: a record is written with one append and then fsync'ed
before the commit returns, so at most the *last* record of a journal can be incomplete (the
process or the machine died while writing it). Readers ignore a last record that is short, zeros
(what a power loss can leave after an extended file) or whose payload fails its CRC (its runs were
never reported committed: a resumed campaign redoes them), and the next writer cuts it off. A
record head that fails its own CRC, or a record before the last that fails its CRC, cannot come
from a crash: it is damage, reported as StoreCorrupt (the head's CRC is what keeps a flipped length
from passing for a torn end and hiding the records after it). Rewriting the base (compaction: base + journal -> new base, then
the journal removed) happens when a writer closes, not per commit; a crash in the middle leaves the
old base and the whole journal (before the rename) or the new base and a journal whose runs are
already in it (after the rename): runs are keyed by run_id and the journal's copy wins, so either
way every run is read once. Readers read the journal before the base for the same reason.
Compaction is skipped (the journal kept) when the disk lacks room for the new base.

Disk full: a commit that cannot be written (ENOSPC, EDQUOT) is cut back off the journal and
raises DiskFull naming the path; the runs committed before are intact. Stores written by earlier
versions (formats "pyclog-runs-1" and "pyclog-campaign-1", no checksums) are read as they are and
rewritten in this layout, atomically, at their first new commit (Writer.migrated says so).

Run ids: "<configuration digest>-seed<seed, 8 digits>" (the digest: 12 hex digits of SHA-256 of the
scene text, without the keys that never change a result: config.scene_digest_text), with ".<k>"
appended to the k-th copy of a run kept beside an earlier one (keep-both).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import math
import os
import socket
import struct
import time
import zlib
from pathlib import Path

import h5py
import numpy as np

from pyclog.errors import PyclogError
from pyclog.hopper.arch import ARCH_AXES, ARCH_FIELDS, arch_sizes, as_arch
from pyclog.hopper.config import HopperConfig
from pyclog.results.model_check import RUN_OPTIONS, refusal, stale_runs
from pyclog.results.store_schema import (  # noqa: F401 - the record's names, used here and read as store.X
    COLUMN_DOCS,
    EXTRA_COLUMNS,
    Config,
    State,
    _crc_of,
    _py,
    columns,
    config_digest,
    field_defaults,
    make_run_id,
    run_id,
    scalar_columns,
    scene_text_digest,
)

FORMAT = "pyclog-store-2"
LEGACY_FORMATS = ("pyclog-runs-1", "pyclog-campaign-1")
KINDS = ("runs", "campaign")
MAGIC = b"PCJ1"
_HEAD = struct.Struct("<4sIII")  # magic, payload length, CRC-32 of the payload, CRC-32 of the 12 bytes before
_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


class StoreError(PyclogError):
    """A store that cannot be used as asked (wrong kind, another campaign, unreadable)."""


class StoreMismatch(StoreError):
    """The store at this path belongs to another campaign, or is of another kind."""


def check_models(path, state: State, options: str):
    """Refuse (StoreMismatch, before any work) a store holding runs of another contact model
    (pyclog.results.model_check); options: what the command offers instead of a new output."""
    message = refusal(path, stale_runs(state), options)
    if message:
        raise StoreMismatch(message)


class StoreCorrupt(StoreError):
    """Stored bytes fail their checksum: the file was damaged after it was written."""


class StoreLocked(StoreError):
    """Another process is writing this store."""


class DiskFull(StoreError):
    """A commit could not be written for lack of disk space; nothing of it was kept."""


# ---- the journal -----------------------------------------------------------------------------------
def journal_path(path: Path) -> Path:
    return path.with_name(path.name + ".journal")


def lock_path(path: Path) -> Path:
    return path.with_name(path.name + ".lock")


def tmp_path(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")


def encode_record(header: dict, exits: list, arches: list = ()) -> bytes:
    """One journal record: the JSON header, then every run's exit times (raw little-endian float64),
    then the arch records in run order (the runs whose header has "arch": [grains, contacts, load]),
    each field of ARCH_FIELDS in turn as raw little-endian bytes, padded to 8 bytes."""
    head = json.dumps(header, allow_nan=True).encode()
    tail = b"".join(np.asarray(e, dtype="<f8").tobytes() for e in exits)
    tail += b"".join(a[name].tobytes() for a in arches for name in ARCH_FIELDS)
    tail += bytes(-len(tail) % 8)
    payload = struct.pack("<I", len(head)) + head + tail
    first = struct.pack("<4sII", MAGIC, len(payload), zlib.crc32(payload))
    return first + struct.pack("<I", zlib.crc32(first)) + payload


def _decode_payload(payload: bytes) -> dict:
    (n,) = struct.unpack_from("<I", payload)
    header = json.loads(payload[4:4 + n])
    pos = 4 + n
    for row in header.get("runs", []):
        m = row.pop("n_exits")
        row["exit_times_s"] = np.frombuffer(payload, "<f8", m, pos).astype(np.float64)
        pos += 8 * m
    for row in header.get("runs", []):  # records written before arches were stored have no "arch" key
        sizes = row.pop("arch", None)
        if sizes is None:
            row["arch"] = None
            continue
        arch = {}
        for name, (dtype, comps, axis, _, _) in ARCH_FIELDS.items():
            count = sizes[ARCH_AXES.index(axis)] * comps
            a = np.frombuffer(payload, dtype, count, pos)
            pos += a.nbytes
            arch[name] = (a.reshape(-1, 3) if comps == 3 else a).astype(dtype)  # a copy, writable
        row["arch"] = arch
    if len(payload) - pos >= 8:
        raise ValueError(f"{len(payload) - pos} bytes after the last run's data")
    return header


def read_journal(path: Path) -> tuple[list[dict], int]:
    """The whole records of a journal and the byte length they fill; a torn last record is left out."""
    jp = journal_path(path)
    try:
        data = jp.read_bytes()
    except FileNotFoundError:
        return [], 0
    out, pos = [], 0
    while pos < len(data):
        rest = len(data) - pos
        if rest < _HEAD.size or not any(data[pos:]):
            break  # a last record cut short (a partial write, or zeros after a power loss): never committed
        magic, length, crc, head_crc = _HEAD.unpack_from(data, pos)
        end = pos + _HEAD.size + length
        if magic != MAGIC or zlib.crc32(data[pos:pos + 12]) != head_crc:
            raise StoreCorrupt(f"{jp}: the head of record {len(out) + 1} (at byte {pos}) fails its checksum: the file "
                               "was damaged after it was written. Restore it from a copy; the runs in the records "
                               "before it are intact")
        if end > len(data):
            break  # the last record, cut short by a crash
        payload = data[pos + _HEAD.size:end]
        if zlib.crc32(payload) != crc:
            if not any(data[end:]):
                break  # the last record (only zeros after it), not wholly on disk when the machine stopped
            raise StoreCorrupt(f"{jp}: record {len(out) + 1} (bytes {pos}..{end}) fails its CRC-32 checksum: the "
                               "file was damaged after it was written. Restore it from a copy; the runs in the "
                               "records before it are intact")
        try:
            out.append(_decode_payload(payload))
        except (ValueError, struct.error, KeyError) as exc:
            raise StoreCorrupt(f"{jp}: record {len(out) + 1} passes its checksum but cannot be decoded ({exc})") from exc
        pos = end
    return out, pos


# ---- reading the base ------------------------------------------------------------------------------
def _read_checked(path: Path, ds, run_ids=None):
    """A whole dataset; a Fletcher32 failure is located chunk by chunk and reported."""
    try:
        return ds[()]
    except OSError as exc:
        chunk = ds.chunks[0] if ds.chunks else len(ds)
        bad = []
        for a in range(0, ds.shape[0], chunk):
            try:
                ds[a:a + chunk]
            except OSError:
                bad.append((a, min(a + chunk, ds.shape[0])))
        where = ", ".join(f"entries {a}..{b - 1}" for a, b in bad) or "its metadata"
        if run_ids is not None and bad and ds.name != "/runs/exit_times_s":
            ids = [run_ids[i] for a, b in bad for i in range(a, b) if i < len(run_ids)][:4]
            where += f" (runs {', '.join(ids)}{', ...' if len(ids) == 4 else ''})"
        raise StoreCorrupt(f"{path}: dataset {ds.name} fails its checksum in {where}: the file was damaged after "
                           f"it was written ({exc}). Restore it from a copy") from exc


def _read_base(path: Path, state: State):
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        return
    except OSError as exc:
        raise StoreError(f"{path} is not a readable HDF5 file ({exc}); give another --out") from exc
    with f:
        fmt = _py(f.attrs.get("format", ""))
        state.format = fmt
        if fmt in LEGACY_FORMATS:
            from pyclog.results.store_legacy import read_legacy

            return read_legacy(f, fmt, state)
        if fmt != FORMAT:
            raise StoreMismatch(f"{path} is an HDF5 file but not a pyclog store (format {fmt!r}); give another --out")
        state.kind = _py(f.attrs["kind"])
        if "campaign" in f.attrs:
            state.campaign = json.loads(_py(f.attrs["campaign"]))
            if _crc_of(state.campaign) != int(f.attrs["campaign_crc32"]):
                raise StoreCorrupt(f"{path}: the campaign description fails its checksum: the file was damaged")
        for k in range(len(f["configs"])):
            g = f["configs"][str(k)]
            meta = json.loads(_py(g.attrs["meta"]))
            if _crc_of(meta) != int(g.attrs["crc32"]) or scene_text_digest(meta["scene_toml"]) != meta["digest"]:
                raise StoreCorrupt(f"{path}: configuration {k} fails its checksum: the file was damaged")
            state.configs.append(Config(meta["digest"], meta["scene_toml"], meta["grid"], meta["scene"]))
        runs = f["runs"]
        ids = [_py(x) for x in _read_checked(path, runs["run_id"])]
        cols = {name: _read_checked(path, runs[name], ids) for name in scalar_columns() if name in runs}
        offsets = _read_checked(path, runs["exit_times_offsets"], ids)
        flat = _read_checked(path, runs["exit_times_s"])
        kinds = columns()
        lists = {}
        for name, values in cols.items():  # whole columns to Python at once: 100,000 runs read in seconds
            values = values.tolist()
            if kinds[name] == "str":
                values = [v.decode() for v in values]
            elif kinds[name] == "float?":
                values = [None if v != v else v for v in values]
            elif kinds[name] == "int?":
                values = [None if v < 0 else v for v in values]
            lists[name] = values
        names = list(lists)
        arches = _read_arches(path, runs, ids)
        for i, rid in enumerate(ids):
            row = {name: lists[name][i] for name in names}
            row["exit_times_s"] = flat[offsets[i]:offsets[i + 1]]
            row["arch"] = arches[i]
            state.runs[rid] = row


def _read_arches(path: Path, runs, ids: list) -> list:
    """Each run's arch record (None: no arch; also every run of a store written before arches were
    stored, which has no /runs/arch)."""
    if "arch" not in runs:
        return [None] * len(ids)
    g = runs["arch"]
    stored = _read_checked(path, g["stored"], ids)
    offsets = {axis: _read_checked(path, g[f"offsets_{axis}"], ids) for axis in ARCH_AXES}
    data = {name: _read_checked(path, g[name]) for name in ARCH_FIELDS}
    out = []
    for i in range(len(ids)):
        if not stored[i]:
            out.append(None)
            continue
        out.append({name: data[name][offsets[axis][i]:offsets[axis][i + 1]]
                    for name, (_, _, axis, _, _) in ARCH_FIELDS.items()})
    return out


def _apply(state: State, record: dict):
    if "kind" in record:
        state.kind = record["kind"]
    if "campaign" in record:
        state.campaign = record["campaign"]
    for c in record.get("configs", []):
        if state.config_index(c["digest"]) is None:
            state.configs.append(Config(c["digest"], c["scene_toml"], c["grid"], c["scene"]))
    for row in record.get("runs", []):
        state.runs.pop(row["run_id"], None)  # a replaced run moves to the end
        state.runs[row["run_id"]] = row


def read_state(path: str | Path) -> State:
    """The store at path as it is: the base, then every whole journal record applied on top."""
    path = Path(path)
    if path.is_dir():
        raise StoreError(f"{path} is a directory, not a store; give a file name such as {path / 'runs.h5'}")
    records, end = read_journal(path)  # the journal first: a compaction in between then loses nothing
    state = State()
    _read_base(path, state)
    if state.format is None and records:
        raise StoreCorrupt(f"{journal_path(path)} has committed runs but {path} is missing: restore {path}")
    for rec in records:
        _apply(state, rec)
    state.journal_end, state.journal_records = end, len(records)
    return state


def read_runs(path: str | Path) -> list[dict]:
    """Every run in a store (a `pyclog run` file or a campaign, any layout) as a dict: the run's
    columns, exit_times_s (s after the opening, float64), scene_toml and the scene values of its
    configuration as scene.<section>.<key> (grid values as grid.<section>.<key>)."""
    path = Path(path)
    if not path.exists():
        raise StoreError(f"{path}: no such store")
    state = read_state(path)
    out = []
    for rid, row in state.runs.items():
        c = state.configs[row["config"]]
        d = dict(row)
        d["run_id"] = rid
        d.setdefault("model", "")  # stored before the model was recorded (an earlier layout or version)
        d.setdefault("arch", None)
        d["scene_toml"] = c.scene_toml
        d.update({"scene." + k: v for k, v in c.scene.items()})
        d.update({"grid." + k: v for k, v in c.grid.items()})
        out.append(d)
    return out


def read_arches(path: str | Path) -> dict[str, dict]:
    """{run id: arch record} of the runs of a store stored with their arch (the clogged runs): numpy
    arrays in SI units, the fields of pyclog.hopper.arch.ARCH_FIELDS (docs/stores.md). Runs that did not clog,
    and runs stored before pyclog kept the arch, are left out."""
    path = Path(path)
    if not path.exists():
        raise StoreError(f"{path}: no such store")
    return {rid: row["arch"] for rid, row in read_state(path).runs.items() if row.get("arch") is not None}


# ---- writing the base ------------------------------------------------------------------------------
def _fsync_dir(path: Path):
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _base_bytes_estimate(state: State) -> int:
    n = len(state.runs)
    exits = sum(len(r["exit_times_s"]) for r in state.runs.values())
    arches = sum(_arch_bytes(r.get("arch")) for r in state.runs.values())
    return 64 * 1024 + n * 600 + 8 * exits + arches + sum(len(c.scene_toml) * 3 for c in state.configs)


def _arch_bytes(arch) -> int:
    return 0 if arch is None else sum(np.asarray(a).nbytes for a in arch.values())


def write_base(path: Path, state: State, mode: int | None = None):
    """Write the state as a new base, atomically (tmp, fsync, rename, fsync of the directory)."""
    tmp = tmp_path(path)
    kinds = columns()
    rows = list(state.runs.values())
    n = len(rows)
    chunk = (min(max(n, 1), 4096),)
    try:
        with h5py.File(tmp, "w", libver=("v108", "v110")) as f:  # v108+: HDF5 checksums its own metadata too
            f.attrs["format"] = FORMAT
            f.attrs["kind"] = state.kind
            from pyclog import __version__

            f.attrs["written_by"] = f"pyclog {__version__}"
            if state.campaign:
                f.attrs["campaign"] = json.dumps(state.campaign)
                f.attrs["campaign_crc32"] = _crc_of(state.campaign)
                f.attrs["campaign_name"] = state.campaign.get("name", "")
            cg = f.create_group("configs")
            for k, c in enumerate(state.configs):
                g = cg.create_group(str(k))
                meta = {"digest": c.digest, "scene_toml": c.scene_toml, "grid": c.grid, "scene": c.scene}
                g.attrs["meta"] = json.dumps(meta)
                g.attrs["crc32"] = _crc_of(meta)
                g.attrs["scene_toml"] = c.scene_toml
                g.attrs["digest"] = c.digest
            runs = f.create_group("runs")
            runs.attrs["description"] = "one entry per run; exit times of run i: exit_times_s[offsets[i]:offsets[i+1]]"

            def put(name, data, units, description):
                ds = runs.create_dataset(name, data=data, maxshape=(None,), chunks=chunk if len(data) else (1024,),
                                         fletcher32=True)
                ds.attrs["units"] = units
                ds.attrs["description"] = description

            ids = [rid for rid in state.runs]
            for name in scalar_columns():
                kind = kinds[name]
                values = ids if name == "run_id" else [r.get(name) for r in rows]
                if kind == "str":
                    enc = [("" if v is None else str(v)).encode() for v in values]
                    data = np.array(enc, dtype=f"S{max([len(e) for e in enc] + [1])}")
                elif kind == "bool":
                    data = np.array([bool(v) for v in values], dtype=np.bool_)
                elif kind == "int":  # a run stored before the field existed gets the field's default
                    data = np.array([int(field_defaults().get(name, 0) if v is None else v) for v in values],
                                    dtype=np.int64)
                elif kind == "int?":
                    data = np.array([-1 if v is None else int(v) for v in values], dtype=np.int64)
                else:
                    data = np.array([math.nan if v is None else float(v) for v in values], dtype=np.float64)
                units, doc = COLUMN_DOCS.get(name, ("", name))
                put(name, data, units, doc + (" (UTF-8)" if kind == "str" else ""))
            lengths = [len(r["exit_times_s"]) for r in rows]
            offsets = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)]).astype(np.int64)
            flat = (np.concatenate([np.asarray(r["exit_times_s"], np.float64) for r in rows])
                    if rows else np.zeros(0, np.float64))
            put("exit_times_s", flat, "s", COLUMN_DOCS["exit_times_s"][1] + ", all runs end to end")
            put("exit_times_offsets", offsets, "", "run i's exit times are exit_times_s[offsets[i]:offsets[i+1]]")
            _write_arches(runs.create_group("arch"), [r.get("arch") for r in rows])
        if mode is not None:
            os.chmod(tmp, mode)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_dir(path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and (exc.errno in _FULL_ERRNOS or _free_bytes(path.parent) < 1 << 20):
            raise DiskFull(f"disk full: cannot write {path} (the store before this write is intact, "
                           "the partial file removed)") from exc
        raise


def _write_arches(g, arches: list):
    """/runs/arch: every run's arch record, field by field, all runs end to end (Fletcher32, units)."""
    g.attrs["description"] = ("the arch record of each clogged run (pyclog.hopper.arch); run i's grain fields are "
                              "[offsets_grain[i], offsets_grain[i+1]), and so on for contact and load")
    present = [a for a in arches if a is not None]

    def put(name, data):
        shape = (None, *data.shape[1:])
        rows = max(1, min(len(data), 4096))
        # shuffle + gzip: the ids and flags are small integers in int64 (most bytes zero); the checksum
        # is over the compressed bytes, so damage is still reported before anything is decompressed
        ds = g.create_dataset(name, data=data, maxshape=shape, chunks=(rows, *data.shape[1:]), fletcher32=True,
                              shuffle=True, compression="gzip", compression_opts=4)
        ds.attrs["units"], ds.attrs["description"] = COLUMN_DOCS["arch/" + name]

    put("stored", np.array([a is not None for a in arches], np.bool_))
    sizes = np.array([arch_sizes(a) if a is not None else (0, 0, 0) for a in arches], np.int64).reshape(-1, 3)
    for k, axis in enumerate(ARCH_AXES):
        put(f"offsets_{axis}", np.concatenate([[0], np.cumsum(sizes[:, k])]).astype(np.int64))
    for name, (dtype, comps, _, _, _) in ARCH_FIELDS.items():
        empty = np.zeros((0, 3) if comps == 3 else 0, dtype)
        put(name, np.concatenate([a[name] for a in present] + [empty]).astype(dtype))


def _free_bytes(folder: Path) -> int:
    try:
        st = os.statvfs(folder)
    except OSError:
        return 0
    return st.f_bavail * st.f_frsize


# ---- the lock --------------------------------------------------------------------------------------
class _Lock:
    def __init__(self, path: Path):
        self.path = lock_path(path)
        self.store = path
        self.fd = None

    def acquire(self):
        import fcntl

        for _ in range(20):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 400, 0).decode(errors="replace").split()
                os.close(fd)
                pid, host = (holder + ["?", "?"])[:2]
                since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(holder[2]))) if len(holder) > 2 else "?"
                raise StoreLocked(f"{self.store} is being written by another pyclog process (PID {pid} on host "
                                  f"{host}, since {since}); one writer at a time: wait for it to end or stop it "
                                  "(its lock goes with it, even if it is killed)") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the holder removed the file between our open and our lock: try again
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()} {socket.gethostname()} {time.time():.0f}\n".encode(), 0)
            self.fd = fd
            return
        raise StoreLocked(f"{self.store}: could not take the lock {self.path}")

    def release(self):
        if self.fd is not None:
            with contextlib.suppress(OSError):
                self.path.unlink()
            os.close(self.fd)  # closing drops the flock
            self.fd = None


# ---- the writer ------------------------------------------------------------------------------------
class Writer:
    """The one process writing a store: `with Writer(path, kind) as w: w.commit(rows, configs)`.

    Opening takes the lock (StoreLocked if held), removes a stale PATH.tmp, reads the store and cuts
    a torn last journal record. Nothing is created until the first commit. Closing compacts the
    journal into the base when there is room, and releases the lock.
    """

    def __init__(self, path: str | Path, kind: str, log=None):
        if kind not in KINDS:
            raise ValueError(kind)
        self.path, self.kind, self.log = Path(path), kind, log
        self._lock = _Lock(self.path)
        self.state: State | None = None
        self.migrated = False

    def __enter__(self):
        self._made = []  # folders made for the store: removed again if nothing is ever committed
        for folder in reversed([self.path.parent, *self.path.parent.parents]):
            if not folder.exists():
                folder.mkdir()
                self._made.append(folder)
        self._lock.acquire()
        try:
            with contextlib.suppress(FileNotFoundError):
                tmp_path(self.path).unlink()  # a base being written when its writer died
            self.state = read_state(self.path)
            if self.state.kind not in (None, self.kind):
                raise StoreMismatch(f"{self.path} is a {self.state.kind} store, not a {self.kind} store: "
                                    + ("`pyclog campaign` writes campaign stores, `pyclog run` run stores; "
                                       "give another --out"))
            jp = journal_path(self.path)
            if jp.exists() and jp.stat().st_size > self.state.journal_end:
                with open(jp, "rb+") as fh:  # a commit cut short by a crash: never reported, redone
                    fh.truncate(self.state.journal_end)
                    os.fsync(fh.fileno())
        except BaseException:
            self._release()
            raise
        return self

    def __exit__(self, *exc):
        try:
            if exc[0] is None:
                self.compact()
            elif not issubclass(exc[0], DiskFull):
                with contextlib.suppress(Exception):  # the error that stopped the writer is the one to report
                    self.compact(quiet=True)
        finally:
            self._release()
        return False

    def _release(self):
        self._lock.release()
        if self.state is None or self.state.format is None:  # nothing was written: leave no trace
            for folder in reversed(self._made):
                with contextlib.suppress(OSError):
                    folder.rmdir()

    @property
    def runs(self) -> dict[str, dict]:
        return self.state.runs

    def _mode(self) -> int | None:
        try:
            return self.path.stat().st_mode & 0o7777
        except FileNotFoundError:
            return None

    def commit(self, rows: list[dict], configs: list[Config] = (), campaign: dict | None = None):
        """Add runs (dicts: the columns and exit_times_s; run ids already in the store replace the
        stored runs: the caller decides) and any new configurations, in one durable record."""
        st = self.state
        if st.format in LEGACY_FORMATS:  # an earlier layout: rewritten in this one first
            write_base(self.path, st, self._mode())
            with contextlib.suppress(FileNotFoundError):
                journal_path(self.path).unlink()
            st.format, st.journal_end, self.migrated = FORMAT, 0, True
            if self.log:
                self.log(f"{self.path}: rewritten in the {FORMAT} layout (checksums on every dataset)")
        if st.format is None:  # a new store: an empty base first (small), the runs then go to the journal
            if _free_bytes(self.path.parent) < 1 << 20:
                raise DiskFull(f"disk full: no room for a new store at {self.path}")
            empty = State(kind=self.kind, campaign=campaign or {}, configs=list(st.configs))
            write_base(self.path, empty, None)
            st.format, st.kind = FORMAT, self.kind
        new_configs = [c for c in configs if st.config_index(c.digest) is None]
        header = {"runs": [], "configs": [dataclasses.asdict(c) for c in new_configs]}
        if campaign is not None and campaign != st.campaign:
            header["campaign"] = campaign
        exits, arches = [], []
        for r in rows:
            h = {k: (v if not isinstance(v, np.generic) else v.item()) for k, v in r.items()
                 if k not in ("exit_times_s", "arch")}
            h["n_exits"] = len(r["exit_times_s"])
            arch = None if r.get("arch") is None else as_arch(r["arch"])
            h["arch"] = None if arch is None else list(arch_sizes(arch))
            header["runs"].append(h)
            exits.append(r["exit_times_s"])
            arches += [arch] if arch is not None else []
        self._append(encode_record(header, exits, arches))
        arches = iter(arches)
        for h, r in zip(header["runs"], rows, strict=True):
            h.pop("n_exits")
            h["exit_times_s"] = np.asarray(r["exit_times_s"], np.float64)
            h["arch"] = None if h["arch"] is None else next(arches)
        _apply(st, header)
        st.journal_records += 1

    def _append(self, record: bytes):
        jp = journal_path(self.path)
        new = not jp.exists()
        fd = os.open(jp, os.O_WRONLY | os.O_CREAT, 0o644)
        try:
            start = self.state.journal_end
            try:
                pos = 0
                while pos < len(record):
                    pos += os.pwrite(fd, record[pos:], start + pos)
                os.fsync(fd)
                if new:
                    _fsync_dir(jp)
            except OSError as exc:
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, start)  # the partial record goes; the ones before stay whole
                    os.fsync(fd)
                if exc.errno in _FULL_ERRNOS:
                    raise DiskFull(f"disk full: cannot write {jp} ({len(self.state.runs)} runs stored before "
                                   "are intact, the partial record removed); free some space and run again "
                                   "to resume") from exc
                raise
            self.state.journal_end = start + len(record)
        finally:
            os.close(fd)

    def compact(self, quiet=False):
        """Base + journal -> a new base, then the journal removed (skipped without room for it)."""
        st = self.state
        if st is None or not st.journal_records or st.format != FORMAT:
            return
        need = int(_base_bytes_estimate(st) * 1.2)
        if _free_bytes(self.path.parent) < need:
            if self.log and not quiet:
                self.log(f"{self.path}: not enough disk space to compact; the runs stay in {journal_path(self.path)}")
            return
        try:
            write_base(self.path, st, self._mode())
        except DiskFull:
            if self.log and not quiet:
                self.log(f"{self.path}: disk full while compacting; the runs stay in {journal_path(self.path)}")
            return
        journal_path(self.path).unlink()
        _fsync_dir(self.path)
        st.journal_end = st.journal_records = 0


# ---- checking a path before any work ------------------------------------------------------------------
def _existing_ancestor(path: Path) -> Path:
    for folder in [path.parent, *path.parent.parents]:
        if folder.exists() or folder.is_symlink():
            return folder
    return Path(".")


def check_writable_folder(path: Path, what: str) -> Path:
    """The nearest existing folder at or above path (which may not exist yet) must be a folder in which
    files can be created: tried with a probe file, removed at once. Returns that folder."""
    folder = path if path.is_dir() else _existing_ancestor(path)
    if not folder.is_dir():
        raise StoreError(f"{what} {path}: {folder} is a file, not a folder")
    import tempfile

    try:
        fd, probe = tempfile.mkstemp(prefix=".pyclog-probe-", dir=folder)
    except OSError as exc:
        raise StoreError(f"{what} {path}: cannot create files in {folder} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)
    return folder


def check_target(path: str | Path, kind: str, need_bytes: int) -> State:
    """Everything about an output store that can be checked before any work: not a folder, not under a
    file, a folder where files can be created, an existing store readable, of this kind, writable (a
    read-only store is refused, never replaced) and undamaged, not being written by another process
    (StoreLocked), need_bytes of free space. Creates and changes nothing. Returns the store's state (empty when there is no store yet)."""
    path = Path(path)
    if path.is_dir():
        raise StoreError(f"--out {path} is a folder; give a file name such as {path / ('runs.h5' if kind == 'runs' else 'campaign.h5')}")
    folder = check_writable_folder(path, "--out")
    if path.exists():
        if not path.is_file():
            raise StoreError(f"--out {path} is not a regular file")
        st = path.stat()
        if not st.st_mode & 0o222:
            raise StoreError(f"--out {path} is read-only (mode {st.st_mode & 0o777:o}); it is not replaced: make it "
                             "writable (chmod u+w) or give another --out")
        try:
            if not os.access(path, os.W_OK):
                raise PermissionError(errno.EACCES, "access denied or the file is immutable")
            os.close(os.open(path, os.O_RDWR))
        except OSError as exc:
            raise StoreError(f"--out {path} cannot be written ({exc.strerror or exc}); it is not replaced: give "
                             "another --out") from None
    state = read_state(path)
    if state.kind not in (None, kind):
        other = "a run store (pyclog run --out)" if state.kind == "runs" else "a campaign store (pyclog campaign --out)"
        raise StoreMismatch(f"--out {path} is {other}; `pyclog {'run' if kind == 'runs' else 'campaign'}` writes "
                            f"{'run' if kind == 'runs' else 'campaign'} stores: give another --out")
    if lock_path(path).exists():  # a writer holds it (or one just ended): refused now, not after the estimate
        probe = _Lock(path)
        probe.acquire()
        probe.release()
    free = _free_bytes(folder)
    if free < need_bytes:
        raise DiskFull(f"disk full: {folder} has {free / 2**20:.1f} MiB free, and the first runs need about "
                       f"{need_bytes / 2**20:.1f} MiB; free some space or give another --out")
    return state


def bytes_for_runs(n_runs: int, n_grains: int) -> int:
    """Room to ask for before a few runs of N grains: their records (exit times, columns, and an arch
    record of up to a few hundred contacts, 64 kB), and a base rewrite."""
    return max(1 << 20, n_runs * (8 * n_grains + 4096 + (64 << 10)) + (256 << 10))


# ---- `pyclog run` files ------------------------------------------------------------------------------
ON_EXISTING = ("refuse", "replace", "keep-both")


def config_entry(cfg: HopperConfig, grid: dict | None = None, digest: str | None = None) -> Config:
    return Config(digest or config_digest(cfg), cfg.to_toml(), dict(grid or {}), cfg.flat())


def free_run_id(runs: dict, rid: str) -> str:
    """The id of another copy of run rid (keep-both): rid.2, rid.3, ..."""
    k = 2
    while f"{rid}.{k}" in runs:
        k += 1
    return f"{rid}.{k}"


def result_row(res, rid: str, config: int, worker: str = "") -> dict:
    d = res.as_dict() if hasattr(res, "as_dict") else dict(res)
    row = {k: d.get(k) for k in scalar_columns()}
    row.update(run_id=rid, config=config, worker=worker or d.get("worker") or "")
    row["exit_times_s"] = np.asarray(d["exit_times_s"], np.float64)
    row["arch"] = None if d.get("arch") is None else as_arch(d["arch"])
    return row


def add_runs(writer: Writer, cfg: HopperConfig, results, on_existing: str = "refuse", worker: str = "") -> list[str]:
    """Commit the results of one scene to an open run-store writer; returns their run ids."""
    rows, entry = run_rows(writer, cfg, results, on_existing, worker)
    writer.commit(rows, [entry])
    return [r["run_id"] for r in rows]


def run_rows(writer: Writer, cfg: HopperConfig, results, on_existing: str = "refuse",
             worker: str = "") -> tuple[list[dict], Config]:
    """The rows (run ids chosen by on_existing) and the configuration entry that add_runs commits."""
    entry = config_entry(cfg)
    if on_existing == "refuse" and any(getattr(res, "model", "") for res in results):
        check_models(writer.path, writer.state, RUN_OPTIONS)
    k = writer.state.config_index(entry.digest)
    k = len(writer.state.configs) if k is None else k
    rows = []
    for res in results:
        rid = make_run_id(entry.digest, res.seed)
        if rid in writer.runs:
            if on_existing == "refuse":
                raise StoreError(f"{writer.path} already holds run {rid} (seed {res.seed} of this scene); "
                                 "--replace overwrites it, --keep-both keeps both")
            if on_existing == "keep-both":
                rid = free_run_id(writer.runs, rid)
        rows.append(result_row(res, rid, k, worker))
    return rows, entry


def write_runs(path: str | Path, cfg: HopperConfig, results, on_existing: str = "refuse") -> list[str]:
    """Add runs of one scene to the run store at path (created if new). Returns the run ids written.

    on_existing: what a seed already stored for this scene does: "refuse" (StoreError, nothing
    written), "replace" the stored run, or "keep-both" (the new one gets run id <id>.2, ...)."""
    if on_existing not in ON_EXISTING:
        raise ValueError(on_existing)
    with Writer(path, "runs") as w:
        return add_runs(w, cfg, results, on_existing)
