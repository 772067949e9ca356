"""The results store: layout, checksums, the lock, crashes, a full disk, earlier layouts.

No OpenCL here: the runs are RunResult records made up for the test (the store keeps whatever the
engine produced, bitwise), so every case is fast and exact.
"""

import errno
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from tiny_hopper import tiny

from pyclog.core.model_id import model_identity
from pyclog.hopper.protocol import RunResult
from pyclog.results import store as store_mod
from pyclog.results.store import (
    DiskFull,
    StoreCorrupt,
    StoreError,
    StoreLocked,
    Writer,
    columns,
    journal_path,
    lock_path,
    read_runs,
    read_state,
    write_runs,
)

REPO = Path(__file__).resolve().parents[1]


def result(seed, s=3, clogged=True):
    """A made-up run of the tiny scene, claiming the current contact model (as a run of it would)."""
    rng = np.random.default_rng(seed)
    return RunResult(seed=seed, avalanche_size=s, clogged=clogged, censored=not clogged,
                     end_reason="clogged" if clogged else "max_discharge_time",
                     clog_time_s=0.1 + seed * 1e-3 if clogged else None, open_time_s=0.2, settled=True,
                     end_time_s=0.5, exit_times_s=list(np.sort(rng.random(s))), n_grains=150, exited=s,
                     remaining=150 - s, device="test", precision="float64", model=model_identity(tiny()))


def seeds_in(path):
    return sorted(r["seed"] for r in read_runs(path))


# ---- layout -------------------------------------------------------------------------------------------
def test_every_run_record_field_is_a_documented_column_with_units_and_a_checksum(tmp_path):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [result(1), result(2, 5, clogged=False)])
    fields = set(RunResult.__dataclass_fields__)
    assert fields <= set(columns()) and set(columns()) <= set(store_mod.COLUMN_DOCS)
    with h5py.File(path) as f:
        assert f.attrs["format"] == "pyclog-store-2" and f.attrs["kind"] == "runs"
        for name in fields - {"arch"} | {"run_id", "config", "worker", "exit_times_offsets"}:
            ds = f["runs"][name]
            assert ds.fletcher32, name
            assert "units" in ds.attrs and ds.attrs["description"], name
        arch = f["runs/arch"]  # the arch record: a group of ragged columns, each documented and checksummed
        assert set(arch) == {k.split("/", 1)[1] for k in store_mod.COLUMN_DOCS if k.startswith("arch/")}
        for name, ds in arch.items():
            assert ds.fletcher32 and "units" in ds.attrs and ds.attrs["description"], name
        assert f["runs/exit_times_s"].attrs["units"] == "s"
        assert f["runs/clog_time_s"].attrs["units"] == "s"
    runs = sorted(read_runs(path), key=lambda r: r["seed"])
    assert runs[1]["clog_time_s"] is None and runs[0]["clog_time_s"] == pytest.approx(0.101)
    assert list(runs[1]["exit_times_s"]) == result(2, 5).exit_times_s  # bitwise
    assert runs[0]["scene.hopper.outlet"] == pytest.approx(3e-3) and "[hopper]" in runs[0]["scene_toml"]
    assert sorted(os.listdir(tmp_path)) == ["r.h5"]  # journal compacted, lock removed


def test_a_seed_already_stored_is_refused_unless_replace_or_keep_both(tmp_path):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [result(1), result(2, 5)])
    before = path.read_bytes()
    with pytest.raises(StoreError, match="already holds run .*seed00000002"):
        write_runs(path, tiny(), [result(2, 7)])
    assert path.read_bytes() == before
    write_runs(path, tiny(), [result(2, 7)], on_existing="replace")
    assert {r["seed"]: r["avalanche_size"] for r in read_runs(path)} == {1: 3, 2: 7}
    ids = write_runs(path, tiny(), [result(2, 9)], on_existing="keep-both")
    assert ids[0].endswith("seed00000002.2")
    assert sorted(r["avalanche_size"] for r in read_runs(path) if r["seed"] == 2) == [7, 9]


# ---- checksums ----------------------------------------------------------------------------------------
def _flip(path, offset, n=8):
    with open(path, "r+b") as fh:
        fh.seek(offset)
        data = bytearray(fh.read(n))
        fh.seek(offset)
        fh.write(bytes(b ^ 0xFF for b in data))


@pytest.mark.parametrize("dataset", ["exit_times_s", "avalanche_size"])
def test_a_flipped_byte_in_the_base_is_reported_naming_the_dataset(tmp_path, dataset):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [result(k, 40) for k in range(1, 6)])
    with h5py.File(path) as f:
        offset = f["runs"][dataset].id.get_chunk_info(0).byte_offset
    _flip(path, offset + 16)
    with pytest.raises(StoreCorrupt, match=f"r.h5: dataset /runs/{dataset} fails its checksum") as err:
        read_runs(path)
    if dataset == "avalanche_size":
        assert "seed00000001" in str(err.value)  # names the runs of the damaged chunk
    before = path.read_bytes()
    with pytest.raises(StoreCorrupt):  # not carried into the next write
        write_runs(path, tiny(), [result(9)])
    assert path.read_bytes() == before


def _journal_with_two_commits(path):
    w = Writer(path, "runs").__enter__()
    store_mod.add_runs(w, tiny(), [result(1)])  # the first commit of a new store
    store_mod.add_runs(w, tiny(), [result(2, 30)])
    store_mod.add_runs(w, tiny(), [result(3, 30)])
    w._lock.release()  # as if the writer had been killed: no compaction
    return journal_path(path)


def test_a_flipped_byte_in_a_journal_record_is_reported(tmp_path):
    path = tmp_path / "r.h5"
    jp = _journal_with_two_commits(path)
    assert seeds_in(path) == [1, 2, 3]
    _flip(jp, 60)  # inside the first record's payload
    with pytest.raises(StoreCorrupt, match="r.h5.journal: record 1 .* fails its CRC-32"):
        read_runs(path)


def test_a_flipped_length_is_not_taken_for_a_torn_end(tmp_path):
    path = tmp_path / "r.h5"
    jp = _journal_with_two_commits(path)
    _flip(jp, 5, 2)  # the first record's length: would swallow the second record if unchecked
    with pytest.raises(StoreCorrupt, match="the head of record 1"):
        read_runs(path)


def test_a_torn_last_record_is_not_a_commit_and_is_cut_off(tmp_path):
    path = tmp_path / "r.h5"
    jp = _journal_with_two_commits(path)
    whole = jp.stat().st_size
    with open(jp, "ab") as fh:  # a commit cut short: its head and half its payload
        rec = store_mod.encode_record({"runs": []}, [])
        fh.write(rec[: len(rec) // 2])
    assert seeds_in(path) == [1, 2, 3]
    with open(jp, "ab") as fh:
        fh.write(b"\0" * 300)  # what a power loss can leave after the end of a file
    assert seeds_in(path) == [1, 2, 3]
    with Writer(path, "runs") as w:
        assert jp.stat().st_size == whole
        store_mod.add_runs(w, tiny(), [result(4)])
    assert seeds_in(path) == [1, 2, 3, 4] and not jp.exists()


# ---- one writer at a time -----------------------------------------------------------------------------
HOLD = """
import sys, time
from pyclog.results.store import Writer
w = Writer(sys.argv[1], "runs").__enter__()
print("held", flush=True)
time.sleep(120)
"""


def _holder(path):
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_writer_is_refused_at_once_naming_the_holder(tmp_path):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [result(1)])
    proc = _holder(path)
    try:
        t = time.perf_counter()
        with pytest.raises(StoreLocked) as err:
            write_runs(path, tiny(), [result(2)])
        assert time.perf_counter() - t < 2
        assert f"PID {proc.pid} on host {socket.gethostname()}" in str(err.value)
        assert seeds_in(path) == [1]
    finally:
        proc.kill()
        proc.wait()
    write_runs(path, tiny(), [result(2)])  # the kernel dropped the killed holder's lock
    assert seeds_in(path) == [1, 2] and not lock_path(path).exists()


WRITE_MANY = """
import sys, time
sys.path.insert(0, sys.argv[3])
from test_store import result
from tiny_hopper import tiny
from pyclog.results.store import StoreLocked, write_runs
first = int(sys.argv[2])
for seed in range(first, first + 20):
    while True:
        try:
            write_runs(sys.argv[1], tiny(), [result(seed)])
            break
        except StoreLocked:
            time.sleep(0.01)
"""


def test_two_processes_writing_one_store_lose_nothing(tmp_path):
    path = tmp_path / "r.h5"
    procs = [subprocess.Popen([sys.executable, "-c", WRITE_MANY, str(path), str(first), str(REPO / "tests")])
             for first in (1, 101)]
    for p in procs:
        assert p.wait(timeout=300) == 0
    assert seeds_in(path) == list(range(1, 21)) + list(range(101, 121))


# ---- kill -9 while writing ------------------------------------------------------------------------------
COMMIT_FOREVER = """
import sys
sys.path.insert(0, sys.argv[2])
from test_store import result
from tiny_hopper import tiny
from pyclog.results.store import Writer, add_runs
seed = int(sys.argv[3])
while True:  # a commit, then (every 5) a compaction: kills land in both
    with Writer(sys.argv[1], "runs") as w:
        for _ in range(5):
            add_runs(w, tiny(), [result(seed, 50), result(seed + 1, 50)])
            print(seed, seed + 1, flush=True)
            seed += 2
"""


@pytest.mark.slow  # a robustness run of over 10 s: CI runs it with the slow set
def test_kill_minus_9_while_committing_loses_no_committed_run(tmp_path):
    path = tmp_path / "r.h5"
    rng = random.Random(14)
    seed = 1
    for _ in range(8):
        proc = subprocess.Popen([sys.executable, "-c", COMMIT_FOREVER, str(path), str(REPO / "tests"), str(seed)],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline()  # started writing
        time.sleep(rng.uniform(0.0, 0.6))
        os.kill(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        reported = {int(x) for line in out.split("\n") for x in line.split()}
        stored = seeds_in(path)
        assert stored == list(range(1, max(stored) + 1))  # none twice, none lost, no half commit
        assert reported <= set(stored)  # every commit that returned is on disk
        seed = max(stored) + 1
    runs = read_runs(path)
    want = {r.seed: r for r in (result(s, 50) for s in range(1, seed))}
    assert sorted(r["seed"] for r in runs) == sorted(want)
    for r in runs:
        assert list(r["exit_times_s"]) == want[r["seed"]].exit_times_s  # bitwise


# ---- stale files, read-only, other layouts ------------------------------------------------------------------
def test_a_stale_tmp_never_blocks_a_write(tmp_path):
    path = tmp_path / "r.h5"
    (tmp_path / "r.h5.tmp").write_bytes(b"half a file")
    write_runs(path, tiny(), [result(1)])
    write_runs(path, tiny(), [result(2)])
    assert seeds_in(path) == [1, 2] and not (tmp_path / "r.h5.tmp").exists()


def test_compaction_keeps_the_mode_of_the_store(tmp_path):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [result(1)])
    os.chmod(path, 0o640)
    write_runs(path, tiny(), [result(2)])
    assert path.stat().st_mode & 0o777 == 0o640


def _legacy_run_store(path, results):
    """A store as pyclog wrote it before the pyclog-store-2 layout: one group per run, attributes."""
    cfg = tiny()
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "pyclog-runs-1"
        runs = f.create_group("runs")
        for res in results:
            g = runs.create_group(store_mod.run_id(cfg, res.seed))
            for k, v in res.as_dict().items():
                if k != "exit_times_s":
                    g.attrs[k] = "none" if v is None else v
            g.attrs["scene_toml"] = cfg.to_toml()
            for k, v in cfg.flat().items():
                g.attrs["scene." + k] = v
            g.create_dataset("exit_times_s", data=np.asarray(res.exit_times_s, float))
            g.attrs["complete"] = True


def test_a_legacy_run_store_is_read_and_migrated_at_its_first_write(tmp_path):
    path = tmp_path / "old.h5"
    _legacy_run_store(path, [result(1, 7), result(2, 4, clogged=False)])
    old = {r["seed"]: r for r in read_runs(path)}
    assert old[2]["clog_time_s"] is None and list(old[1]["exit_times_s"]) == result(1, 7).exit_times_s
    with pytest.raises(StoreError, match="already holds"):
        write_runs(path, tiny(), [result(1)])
    write_runs(path, tiny(), [result(3)])
    with h5py.File(path) as f:
        assert f.attrs["format"] == "pyclog-store-2"
    new = {r["seed"]: r for r in read_runs(path)}
    assert sorted(new) == [1, 2, 3]
    for s in (1, 2):
        assert new[s]["run_id"] == old[s]["run_id"] and list(new[s]["exit_times_s"]) == list(old[s]["exit_times_s"])


def test_the_committed_campaign_stores_read_in_full():
    for name, n in (("small-fig5", 1200), ("small-fig6", None)):
        path = REPO / "data" / "campaigns" / "results" / f"{name}.h5"
        if not path.exists():
            pytest.skip("no committed campaign store")
        runs = read_runs(path)
        assert len({r["run_id"] for r in runs}) == len(runs) and (n is None or len(runs) == n)
        assert all(r["exited"] + r["remaining"] == r["n_grains"] for r in runs)
        assert read_state(path).kind == "campaign"


# ---- a full disk ----------------------------------------------------------------------------------------
def test_disk_full_while_committing_keeps_earlier_runs_and_no_partial_record(tmp_path, monkeypatch):
    path = tmp_path / "r.h5"
    w = Writer(path, "runs").__enter__()
    store_mod.add_runs(w, tiny(), [result(1)])
    store_mod.add_runs(w, tiny(), [result(2)])
    size = journal_path(path).stat().st_size
    real = os.pwrite

    def full(fd, data, offset):
        real(fd, data[:10], offset)  # part of the record reaches the disk, then no more room
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(store_mod.os, "pwrite", full)
    with pytest.raises(DiskFull, match=f"disk full: cannot write {journal_path(path)}"):
        store_mod.add_runs(w, tiny(), [result(3)])
    monkeypatch.setattr(store_mod.os, "pwrite", real)
    assert journal_path(path).stat().st_size == size
    assert seeds_in(path) == [1, 2]
    w.__exit__(None, None, None)
    assert seeds_in(path) == [1, 2] and sorted(os.listdir(tmp_path)) == ["r.h5"]


@pytest.fixture
def small_disk(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True,
                              timeout=10)
    except (OSError, subprocess.SubprocessError):
        pytest.skip("cannot run mount")
    if done.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here: {done.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], timeout=10)


def test_a_really_full_disk_stops_with_disk_full_and_keeps_earlier_runs(small_disk):
    path = small_disk / "r.h5"
    write_runs(path, tiny(), [result(1, 100)])
    (small_disk / "filler").write_bytes(b"x" * (2 * 2**20 - path.stat().st_size - 300_000))
    seed = 2
    with pytest.raises(DiskFull, match="disk full") as err:
        with Writer(path, "runs") as w:
            while seed < 1000:
                store_mod.add_runs(w, tiny(), [result(seed, 4000)])  # 32 kB of exit times each
                seed += 1
    assert str(small_disk) in str(err.value)
    assert seeds_in(path) == list(range(1, seed))  # everything committed before, intact
    assert not (small_disk / "r.h5.tmp").exists() and not lock_path(path).exists()


def test_check_target_refuses_without_room_for_a_few_runs(tmp_path, monkeypatch):
    monkeypatch.setattr(store_mod, "_free_bytes", lambda folder: 4096)
    with pytest.raises(DiskFull, match="disk full: .* MiB free"):
        store_mod.check_target(tmp_path / "r.h5", "runs", store_mod.bytes_for_runs(3, 150))
    assert os.listdir(tmp_path) == []


def test_the_journal_record_round_trips_bitwise():
    exits = [np.array([0.1, 1 / 3, np.pi]), np.array([])]
    rec = store_mod.encode_record({"runs": [{"run_id": "a", "n_exits": 3, "x": float("nan")},
                                            {"run_id": "b", "n_exits": 0}]}, exits)
    header = store_mod._decode_payload(rec[store_mod._HEAD.size:])
    assert header["runs"][0]["exit_times_s"].tobytes() == exits[0].tobytes()
    assert len(header["runs"][1]["exit_times_s"]) == 0 and np.isnan(header["runs"][0]["x"])
    json.dumps(store_mod.COLUMN_DOCS)


def test_readers_see_whole_commits_while_a_writer_commits_and_compacts(tmp_path):
    """Readers take no lock: they read the journal before the base, so a compaction between the two
    reads loses nothing, and a commit being written is simply not there yet."""
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [result(1, 50)])
    proc = subprocess.Popen([sys.executable, "-c", COMMIT_FOREVER, str(path), str(REPO / "tests"), "2"],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline()
        seen = []
        for _ in range(40):
            stored = seeds_in(path)
            assert stored == list(range(1, max(stored) + 1))  # whole commits only, in order
            seen.append(len(stored))
        assert seen == sorted(seen) and seen[-1] > seen[0]
    finally:
        proc.kill()
        proc.wait()
