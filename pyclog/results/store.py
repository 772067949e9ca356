"""The results store: one layout for `pyclog run` files and campaign stores, safe against anything.
(The commit protocol, whose crash safety is argued below as a whole, is this module's Writer; its
parts are modules of their own: the files and errors in store_files, the journal in store_journal,
the base in store_base, the lock in store_lock, the record's columns in store_schema, stores of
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
import os
from pathlib import Path

import numpy as np

from pyclog.hopper.arch import arch_sizes, as_arch
from pyclog.hopper.config import HopperConfig, run_scene_text
from pyclog.results.model_check import RUN_OPTIONS, refusal, stale_runs

# the parts of the store, read as store.X by the callers and the tests
from pyclog.results.store_base import (  # noqa: F401
    _arch_bytes,
    _base_bytes_estimate,
    _read_base,
    _read_checked,
    write_base,
)
from pyclog.results.store_digests import renew_digests
from pyclog.results.store_files import (  # noqa: F401
    _FULL_ERRNOS,
    FORMAT,
    KINDS,
    LEGACY_FORMATS,
    DiskFull,
    StoreCorrupt,
    StoreError,
    StoreLocked,
    StoreMismatch,
    _free_bytes,
    _fsync_dir,
    journal_path,
    lock_path,
    store_path,
    tmp_path,
)
from pyclog.results.store_journal import _HEAD, MAGIC, _decode_payload, encode_record, read_journal  # noqa: F401
from pyclog.results.store_lock import _Lock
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


def check_models(path, state: State, options: str):
    """Refuse (StoreMismatch, before any work) a store holding runs of another contact model
    (pyclog.results.model_check); options: what the command offers instead of a new output."""
    message = refusal(path, stale_runs(state), options)
    if message:
        raise StoreMismatch(message)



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
    """The store at path as it is: the base, then every whole journal record applied on top (path's
    symbolic links resolved: the journal is the real file's)."""
    path = store_path(path)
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
    state.renewed = renew_digests(state)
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
        d["scene_toml"] = run_scene_text(c.scene_toml, row["seed"])
        d.update({"scene." + k: v for k, v in c.scene.items()})
        d["scene.protocol.seed"] = row["seed"]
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
        self.path, self.kind, self.log = store_path(path), kind, log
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
        if st.format in LEGACY_FORMATS or st.renewed:  # an earlier layout or digest rule: rewritten first
            write_base(self.path, st, self._mode())
            with contextlib.suppress(FileNotFoundError):
                journal_path(self.path).unlink()
            if self.log:
                self.log(f"{self.path}: rewritten in the {FORMAT} layout (checksums on every dataset)" if
                         st.format in LEGACY_FORMATS else
                         f"{self.path}: configuration digests renewed (the seed is no part of them now)")
            st.format, st.journal_end, st.renewed, self.migrated = FORMAT, 0, False, True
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
            _check_row(r)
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


def _check_row(row: dict):
    """Every integer of a run fits the store's int64 columns: refused (StoreError) before anything is
    written, so that no journal record holds a run that no base could (a seed past 2**63 - 1)."""
    for k, v in row.items():
        if isinstance(v, int) and not isinstance(v, bool) and not -2**63 <= v < 2**63:
            raise StoreError(f"run {row.get('run_id', '?')}: {k} = {v} does not fit a 64-bit integer; nothing was "
                             "written")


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
    real = store_path(path)  # a link's target: where the store, its journal and its lock are
    folder = check_writable_folder(real, "--out")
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
    state = read_state(real)
    if state.kind not in (None, kind):
        other = "a run store (pyclog run --out)" if state.kind == "runs" else "a campaign store (pyclog campaign --out)"
        raise StoreMismatch(f"--out {path} is {other}; `pyclog {'run' if kind == 'runs' else 'campaign'}` writes "
                            f"{'run' if kind == 'runs' else 'campaign'} stores: give another --out")
    if lock_path(real).exists():  # a writer holds it (or one just ended): refused now
        probe = _Lock(real)
        probe.acquire()
        probe.release()
    free = _free_bytes(folder)
    if free < need_bytes:
        raise DiskFull(f"disk full: {folder} has {free / 2**20:.1f} MiB free, and the first runs need about "
                       f"{need_bytes / 2**20:.1f} MiB; free some space or give another --out")
    return state


def bytes_for_runs(n_runs: int, n_grains: int) -> int:
    """Room to ask for before a few runs of N grains: the 1 MiB a new store's first commit asks for,
    the runs' records (exit times, columns, and an arch record of up to a few hundred contacts, 64 kB),
    and a base rewrite."""
    return (1 << 20) + n_runs * (8 * n_grains + 4096 + (64 << 10)) + (256 << 10)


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
    return entry_rows(writer, config_entry(cfg), results, on_existing, worker, "of this scene")


def entry_rows(writer: Writer, entry: Config, results, on_existing: str = "refuse", worker: str = "",
               what: str = "of this configuration") -> tuple[list[dict], Config]:
    """run_rows for a given configuration entry (what: how a refusal names it, e.g. "of this scene")."""
    if on_existing == "refuse" and any(getattr(res, "model", "") for res in results):
        check_models(writer.path, writer.state, RUN_OPTIONS)
    k = writer.state.config_index(entry.digest)
    k = len(writer.state.configs) if k is None else k
    rows = []
    for res in results:
        rid = make_run_id(entry.digest, res.seed)
        if rid in writer.runs:
            if on_existing == "refuse":
                raise StoreError(f"{writer.path} already holds run {rid} (seed {res.seed} {what}); "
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
