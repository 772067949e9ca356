"""The store's last holes: links, a disk that fills, huge numbers, the lock's moment, hand-written TOML,
ranges, messages and where a scene may write. Each test failed before its fix; the fault injected is
named in its docstring (docs/stores.md lists them)."""

import fcntl
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from test_preflight import refused, run, snapshot
from test_store import HOLD, result
from tiny_hopper import TINY, tiny

from pyclog import cli
from pyclog.errors import ParameterError
from pyclog.hopper import config
from pyclog.hopper import estimate as estimate_mod
from pyclog.hopper.checkpoint import checkpoint_bytes
from pyclog.results import campaign as campaign_mod
from pyclog.results import store as store_mod
from pyclog.results.campaign import load_dict, run_campaign, store_bytes
from pyclog.results.executors import InProcess
from pyclog.results.store import (
    StoreError,
    StoreLocked,
    Writer,
    bytes_for_runs,
    journal_path,
    lock_path,
    read_runs,
    write_runs,
)

SCENE = TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true")


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "tiny.toml").write_text(SCENE)
    return tmp_path


@pytest.fixture
def tmpfs(tmp_path):
    """mount(size, ro=False): a tmpfs of that many bytes under tmp_path (skipped where mount is refused)."""
    mounted = []

    def mount(size: int, ro: bool = False) -> Path:
        mnt = tmp_path / f"mnt{len(mounted)}"
        mnt.mkdir()
        opts = f"size={size}" + (",ro" if ro else "")
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(mnt)], capture_output=True, timeout=10)
        if done.returncode != 0:
            pytest.skip(f"mounting a tmpfs is not permitted here: {done.stderr.decode().strip()}")
        mounted.append(mnt)
        return mnt

    yield mount
    for mnt in mounted:
        subprocess.run(["umount", str(mnt)], timeout=10)


def fill(folder: Path, leave: int = 0) -> Path:
    """Fill folder's file system but `leave` bytes (a filler file, removed to free the space again)."""
    filler = folder / "filler"
    st = os.statvfs(folder)
    filler.write_bytes(b"x" * max(st.f_bavail * st.f_frsize - leave, 0))
    return filler


def seeds_in(path):
    return sorted(r["seed"] for r in read_runs(path))


# ---- 1. a symbolic link names the store it points to -----------------------------------------------------
def test_a_link_to_a_store_shares_its_lock_journal_and_stays_a_link(tmp_path):
    """Fault: two writers, one given the store, one a symbolic link to it."""
    real, link = tmp_path / "E.h5", tmp_path / "L.h5"
    write_runs(real, tiny(), [result(1)])
    link.symlink_to(real.name)
    with Writer(real, "runs") as w:
        store_mod.add_runs(w, tiny(), [result(2)])
        with pytest.raises(StoreLocked, match="another pyclog process"):
            Writer(link, "runs").__enter__()
        assert seeds_in(link) == [1, 2]  # the link's reader sees the real store's journal
    write_runs(link, tiny(), [result(3)])  # a writer given the link: compaction replaces the real file
    assert link.is_symlink() and os.readlink(link) == real.name
    assert seeds_in(real) == [1, 2, 3] and sorted(os.listdir(tmp_path)) == ["E.h5", "L.h5"]


def test_pyclog_run_through_a_link_is_refused_while_the_real_store_is_written(folder, capsys):
    """Fault: `pyclog run --out LINK` while another process writes the link's target."""
    real, link = folder / "E.h5", folder / "L.h5"
    write_runs(real, tiny(), [result(1)])
    link.symlink_to(real)
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(real)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        refused(capsys, ["run", str(folder / "tiny.toml"), "--quiet", "--out", str(link), "--seed", "7"], folder,
                f"PID {proc.pid}")
    finally:
        proc.kill()
        proc.wait()


# ---- 2. a disk that fills: the documented resume -----------------------------------------------------------
@pytest.mark.slow  # a robustness run of over 10 s: CI runs it with the slow set
def test_pyclog_run_stopped_by_a_full_disk_resumes_once_space_is_freed(folder, tmpfs, capsys, monkeypatch, device):
    """Fault: the disk fills right after the first batch's commit; the checkpoint writes and the next
    commit fail. The rerun after freeing space resumes: every seed once, bitwise the uninterrupted runs."""
    ref = folder / "ref.h5"
    argv = ["run", str(folder / "tiny.toml"), "--runs", "4", "--batch", "2", "--progress", "none", "--quiet"]
    assert cli.main([*argv, "--out", str(ref)]) == 0
    disk = tmpfs(8 << 20)
    out = disk / "F.h5"
    real_commit, filled = Writer.commit, []

    def commit_then_fill(self, *a, **k):
        real_commit(self, *a, **k)
        if not filled:
            filled.append(fill(disk))

    monkeypatch.setattr(Writer, "commit", commit_then_fill)
    assert cli.main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "disk full" in err and "run again to resume" in err, err
    assert seeds_in(out) == [1, 2]
    monkeypatch.setattr(Writer, "commit", real_commit)
    filled[0].unlink()
    assert cli.main([*argv, "--out", str(out)]) == 0, capsys.readouterr().err
    got, want = {r["run_id"]: r for r in read_runs(out)}, {r["run_id"]: r for r in read_runs(ref)}
    assert sorted(got) == sorted(want) and len(read_runs(out)) == 4
    for rid, r in want.items():
        assert got[rid]["exit_times_s"].tobytes() == r["exit_times_s"].tobytes()
        assert got[rid]["avalanche_size"] == r["avalanche_size"] and got[rid]["end_time_s"] == r["end_time_s"]
    assert sorted(os.listdir(disk)) == ["F.h5"]


# ---- 3. seeds that no store can hold ---------------------------------------------------------------------
CAMPAIGN = """
[campaign]
name = {name}
scene = "tiny.toml"
seeds = {seeds}
first_seed = {first}
batch = 2
{extra}
"""


def campaign_text(name='"tiny"', seeds=2, first=1, extra=""):
    return CAMPAIGN.format(name=name, seeds=seeds, first=first, extra=extra)


def load_campaign(folder, **kw):
    text = campaign_text(**kw)
    return load_dict(tomllib.loads(text), text, folder)


@pytest.mark.parametrize("first, seeds, field", [(2**63 - 1, 2, "campaign.first_seed"), (-1, 2, "campaign.first_seed"),
                                                 (2**62, 2, "campaign.seeds"), (1, 0, "campaign.seeds"),
                                                 (1, 10**8, "campaign.seeds")])
def test_campaign_seeds_are_range_checked(folder, first, seeds, field):
    with pytest.raises(ParameterError, match=field.replace(".", r"\.")):
        load_campaign(folder, first=first, seeds=seeds)


def test_a_run_whose_seed_no_int64_holds_is_refused_before_the_journal(tmp_path):
    """Fault: a run with seed 2**63 given to the writer (the engine takes any Python int)."""
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [result(1)])
    before = path.read_bytes()
    with pytest.raises(StoreError, match="does not fit a 64-bit integer"):
        write_runs(path, tiny(), [result(2**63)])
    assert path.read_bytes() == before and not journal_path(path).exists()
    write_runs(path, tiny(), [result(2)])  # and the store goes on
    assert seeds_in(path) == [1, 2]


# ---- 4. analyze: its output, failing cleanly ---------------------------------------------------------------
@pytest.fixture
def runs_file(tmp_path):
    path = tmp_path / "runs.h5"
    write_runs(path, tiny(), [result(s, 3 + s % 5) for s in range(1, 9)])
    return path


def analyze(capsys, *argv):
    code = cli.main(["analyze", *map(str, argv), "--bootstrap", "20"])
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return code, err


def test_analyze_into_a_file_or_a_read_only_folder_is_refused_before_any_work(runs_file, tmpfs, capsys):
    afile = runs_file.parent / "afile"
    afile.write_text("x")
    code, err = analyze(capsys, runs_file, "--out", afile)
    assert code == 2 and "is a file" in err and afile.read_text() == "x"
    ro = tmpfs(1 << 20, ro=True)
    code, err = analyze(capsys, runs_file, "--out", ro / "report")
    assert code == 2 and "Read-only file system" in err and os.listdir(ro) == []
    out = runs_file.parent / "out"
    out.mkdir()
    (out / "analysis.json").mkdir()
    code, err = analyze(capsys, runs_file, "--out", out)
    assert code == 2 and "is not a regular file" in err


def test_analyze_on_a_full_disk_fails_cleanly_and_leaves_no_empty_report(runs_file, tmpfs, capsys):
    """Fault: the output folder's disk is full (ENOSPC) when the report is written."""
    disk = tmpfs(1 << 20)
    (disk / "out").mkdir()
    filler = fill(disk, leave=0)
    code, err = analyze(capsys, runs_file, "--out", disk / "out")
    assert code == 2 and "No space left on device" in err, err
    left = os.listdir(disk / "out")
    assert "analysis.json" not in left and "report.md" not in left and not any(n.endswith(".tmp") for n in left)
    filler.unlink()
    code, err = analyze(capsys, runs_file, "--out", disk / "out")
    assert code == 0, err
    assert (disk / "out" / "analysis.json").stat().st_size > 0


def test_analyze_on_a_fifo_or_a_folder_is_refused_at_once(tmp_path):
    """Fault: a FIFO (which HDF5 would wait on for ever) and a folder given as the results file."""
    fifo = tmp_path / "pipe.h5"
    os.mkfifo(fifo)
    for path, said in ((fifo, "is not a regular file"), (tmp_path, "is a folder")):
        done = subprocess.run([sys.executable, "-m", "pyclog.cli", "analyze", str(path), "--out", str(tmp_path / "o")],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and said in done.stderr and "Traceback" not in done.stderr, done.stderr
        assert "0x" not in done.stderr  # no HDF5 internals (buffer addresses)
    assert not (tmp_path / "o").exists()


# ---- 5. TOML written by a library: every stored scene parses ---------------------------------------------
@pytest.mark.parametrize("text", ['q"uote x', "back\\slash", "d\u00e9j\u00e0 vu", "it's", '"""'])
def test_a_stored_scene_parses_back_whatever_its_strings_hold(text):
    cfg = tiny(**{"output.directory": text})
    back = config.load(cfg.to_toml(), is_text=True)
    assert back["output"]["directory"] == text and back.values == cfg.values
    # the writer escapes what validation refuses too (a tab, a newline): the text parses whatever it holds
    raw = config.HopperConfig({**cfg.values, "output": {**cfg["output"], "directory": text + "\t\n]"}}, "x")
    assert tomllib.loads(raw.to_toml())["output"]["directory"] == text + "\t\n]"


def test_the_source_of_a_scene_never_changes_its_text_or_run_id(tmp_path):
    """Fault: a scene file whose name holds a newline and TOML of its own."""
    odd = tmp_path / 'x\n[grains]\ncount = 7\n"q.toml'
    odd.write_text(SCENE)
    a, b = config.load(odd), tiny(discharge=0.3)
    assert config.config_digest(a) == config.config_digest(b)
    assert config.load(a.to_toml(), is_text=True).values == b.values
    assert a.to_toml().count("\n") == b.to_toml().count("\n")


def test_a_campaign_with_odd_strings_makes_tasks_that_parse(folder):
    """Fault: a quote and a backslash in [campaign.set]; a campaign name with a newline is refused."""
    c = load_campaign(folder, extra='[campaign.set]\n"output.directory" = \'q"uote \\x\'\n')
    for cfg in c.configs:  # what each task is sent: the worker loads it
        assert config.load(cfg.to_toml(), is_text=True)["output"]["directory"] == 'q"uote \\x'
    for name in ('"two\\nlines"', "5", '""', '"' + "x" * 201 + '"'):
        with pytest.raises(ParameterError, match="campaign.name"):
            load_campaign(folder, name=name)


def test_pyproject_names_the_toml_writer():
    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    deps = tomllib.loads(text)["project"]["dependencies"]
    assert any(d.startswith("tomli-w") or d.startswith("tomli_w") for d in deps)


# ---- 6. integers of any size -----------------------------------------------------------------------------
@pytest.mark.parametrize("key", ["grains.count", "material.density", "protocol.seed", "numerics.dt"])
def test_a_400_digit_number_is_a_clear_error(key):
    with pytest.raises(ParameterError, match=key.replace(".", r"\.")) as err:
        tiny(**{key: 10**400})
    assert len(str(err.value)) < 400 and "characters" in str(err.value)


def test_a_400_digit_count_on_the_command_line_is_refused(folder, capsys):
    refused(capsys, [*run(folder), "--runs", "9" * 400], folder, "--runs")
    refused(capsys, [*run(folder), "--set", "grains.count=" + "9" * 400], folder, "grains.count")


# ---- 7. the lock before any expensive work ---------------------------------------------------------------
def _held(lock: Path) -> bool:
    try:
        fd = os.open(lock, os.O_RDWR)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def test_the_store_is_locked_before_the_device_estimate(folder, monkeypatch, capsys, device):
    """Fault: a second writer arriving while the first measures the device (3-40 s on large scenes)."""
    real, seen = estimate_mod.measure, []

    def measure(cfg, dev=None):
        held = _held(lock_path(folder / "runs.h5"))
        seen.append(held)
        if held:
            assert cli.main(run(folder)) == 2  # a second `pyclog run` now: refused at once
            seen.append("another pyclog process" in capsys.readouterr().err)
        return real(cfg, dev)

    monkeypatch.setattr(estimate_mod, "measure", measure)
    assert cli.main([*run(folder), "--estimate"]) == 0  # --estimate writes nothing: it takes no lock
    assert seen == [False]
    seen.clear()
    assert cli.main([*run(folder), "--progress", "none"]) == 0
    assert seen == [True, True]
    assert seeds_in(folder / "runs.h5") == [1] and not lock_path(folder / "runs.h5").exists()


def test_a_campaign_store_is_locked_before_the_estimate(folder, monkeypatch, capsys):
    (folder / "c.toml").write_text(campaign_text(seeds=1))
    seen = []

    def measure(cfg, dev=None):
        seen.append(_held(lock_path(folder / "c.h5")))
        raise KeyboardInterrupt  # stop here: the command ends as if interrupted

    monkeypatch.setattr(estimate_mod, "measure", measure)
    before = snapshot(folder)
    assert cli.main(["campaign", str(folder / "c.toml"), "--out", str(folder / "c.h5"), "--quiet"]) == 130
    assert seen == [True] and snapshot(folder) == before  # and the lock went with the command


# ---- 8. a campaign's disk check counts its checkpoints; no empty .checkpoints/ ---------------------------
def test_the_campaign_disk_check_reserves_each_workers_checkpoint(folder):
    c = load_campaign(folder, extra='[campaign.set]\n"output.checkpoint_minutes" = 1\n')
    runs_only = bytes_for_runs(3 * c.batch, 150)
    ck = checkpoint_bytes(150, c.batch)
    assert store_bytes(c, {"kind": "local"}) == runs_only + ck
    assert store_bytes(c, {"kind": "dask-local", "workers": 4}) == runs_only + 4 * ck
    assert store_bytes(c, {"kind": "jobqueue", "jobqueue": {"jobs": 3}}) == runs_only + 3 * ck
    off = load_campaign(folder, extra='[campaign.set]\n"output.checkpoint_minutes" = 0\n')
    assert store_bytes(off, {"kind": "local"}) == runs_only
    # a measured checkpoint of a 2-replica batch of this scene (about 440 bytes a grain) fits the reserve
    assert checkpoint_bytes(150, 2) > 2 * 150 * 440 * 2


def test_a_campaign_without_room_for_its_checkpoints_is_refused_before_any_work(folder, tmpfs, capsys):
    (folder / "c.toml").write_text(campaign_text(extra='[campaign.set]\n"output.checkpoint_minutes" = 1\n'))
    disk = tmpfs(8 << 20)
    fill(disk, leave=bytes_for_runs(3 * 2, 150) + 4096)  # room for the runs, not for the checkpoint beside them
    refused(capsys, ["campaign", str(folder / "c.toml"), "--out", str(disk / "c.h5"), "--quiet"], disk, "disk full")


def test_a_disk_full_stop_of_a_campaign_leaves_no_empty_checkpoint_folder(folder, tmpfs, device):
    """Fault: a disk with 64 kB free: the task's checkpoints cannot be written, then its commit fails."""
    c = load_campaign(folder, seeds=2, extra='[campaign.set]\n"output.checkpoint_minutes" = 0.0002\n')
    disk = tmpfs(4 << 20)
    fill(disk, leave=64 << 10)
    said = []
    with pytest.raises(store_mod.DiskFull):
        run_campaign(c, disk / "c.h5", InProcess(device), log=said.append)
    assert any("cannot write checkpoint" in m for m in said), said
    assert sorted(os.listdir(disk)) == ["filler"]


# ---- 9. every number has a range ---------------------------------------------------------------------------
def test_every_number_of_the_schema_has_a_finite_range():
    for section, fields in config.SCHEMA.items():
        for key, f in fields.items():
            if f.kind.split("|")[0] in ("length", "float", "time", "angle", "int"):
                assert f.lo is not None and config._hi(f) is not None, f"{section}.{key}"
                assert math.isfinite(f.lo) and math.isfinite(config._hi(f)), f"{section}.{key}"


@pytest.mark.parametrize("option, value", [("--progress-every", "0"), ("--progress-every", "-1"),
                                           ("--progress-every", "nan"), ("--progress-every", "inf"),
                                           ("--confirm-above", "-1 h"), ("--confirm-above", "1.2.3 h"),
                                           ("--batch", "5000"), ("--runs", "100000000")])
def test_out_of_range_options_of_run_are_refused(folder, capsys, option, value):
    refused(capsys, [*run(folder), option, value, "--yes"], folder, option)  # --yes: refused as a value, not asked


def test_empty_snapshots_folder_and_oversized_batches_are_refused(folder, capsys):
    refused(capsys, [*run(folder), "--snapshots", ""], folder, "--snapshots")
    with pytest.raises(ParameterError, match="--batch .*32-bit"):
        config.check_batch("--batch", 300, 10_000_000)
    config.check_batch("--batch", 214, 10_000_000)


def test_confirm_above_from_the_environment_is_range_checked_and_named(folder, capsys, monkeypatch):
    monkeypatch.setenv("PYCLOG_CONFIRM_ABOVE", "1.2.3 h")
    refused(capsys, run(folder), folder, "PYCLOG_CONFIRM_ABOVE = '1.2.3 h'", "a duration")


def test_progress_every_of_a_campaign_is_range_checked(folder, capsys):
    (folder / "c.toml").write_text(campaign_text())
    refused(capsys, ["campaign", str(folder / "c.toml"), "--out", str(folder / "c.h5"), "--progress-every", "0"],
            folder, "--progress-every")


def test_analyze_bootstrap_is_range_checked(runs_file, capsys):
    for n in ("-5", "0"):
        code = cli.main(["analyze", str(runs_file), "--bootstrap", n, "--out", str(runs_file.parent / "o")])
        assert code == 2 and "--bootstrap" in capsys.readouterr().err
    assert not (runs_file.parent / "o").exists()


@pytest.mark.parametrize("extra, field", [
    ("[executor]\nworkrs = 4\n", "executor.workrs"),
    ("[executor]\nkind = \"dask-local\"\nworkers = 0\n", "executor.workers"),
    ("[executor]\nkind = \"jobqueue\"\n[executor.jobqueue]\njobs = -1\n", "executor.jobqueue.jobs"),
    ("[executor]\nkind = \"jobqueue\"\n[executor.jobqueue]\nsystm = \"slurm\"\n", "executor.jobqueue.systm"),
    ("[executor]\nscheduler = 5\n", "executor.scheduler"),
])
def test_executor_keys_and_values_are_checked(folder, extra, field):
    pytest.importorskip("dask_jobqueue")
    with pytest.raises(ParameterError, match=field.replace(".", r"\.")):
        load_campaign(folder, extra=extra)


@pytest.mark.parametrize("key, value", [("protocol.max_fill_time", 1e308), ("protocol.max_discharge_time", 1e9),
                                        ("protocol.rest_speed", 1e6), ("output.snapshot_every", 10**12),
                                        ("hopper.diameter", 1e9)])
def test_huge_times_speeds_and_lengths_are_refused(key, value):
    with pytest.raises(ParameterError, match=key.replace(".", r"\.") + ".*must lie in"):
        tiny(**{key: value})


# ---- 10. clear messages -----------------------------------------------------------------------------------
def scene_error(folder, text: str | bytes) -> str:
    path = folder / "s.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ParameterError) as err:
        config.load(path)
    return str(err.value)


def test_clear_messages_for_scene_files(folder):
    assert "outside any [section]" in scene_error(folder, "count = 150\n[grains]\n")
    assert "not UTF-8 text (byte 0xe9 on line 2)" in scene_error(folder, "[grains]\n# caf\xe9\n".encode("latin-1"))
    msg = scene_error(folder, campaign_text())
    assert "is a campaign file" in msg and "pyclog campaign" in msg
    msg = scene_error(folder, SCENE.replace("[numerics]", '[numerics]\ndt = "auto "'))
    assert "numerics.dt" in msg and 'write "auto" exactly' in msg
    bom = folder / "bom.toml"  # a byte-order mark (some editors write one) is read past
    bom.write_bytes(b"\xef\xbb\xbf" + SCENE.encode())
    assert config.load(bom).values == tiny(discharge=0.3).values


def test_clear_messages_for_campaign_files(folder):
    (folder / "c.toml").write_text(campaign_text())
    with pytest.raises(ParameterError, match=r"campaign.scene = 'preset:nosuch' .*no such preset"):
        load_dict(tomllib.loads(campaign_text().replace('"tiny.toml"', '"preset:nosuch"')), "", folder)
    with pytest.raises(ParameterError, match="pyclog run FILE"):
        campaign_mod.load(folder / "tiny.toml")
    with pytest.raises(ParameterError, match="outside any"):
        load_dict(tomllib.loads("name = 3\n" + campaign_text()), "", folder)
    with pytest.raises(ParameterError, match="campaign.scene .* is a campaign file"):
        load_dict(tomllib.loads(campaign_text().replace('"tiny.toml"', '"c.toml"')), "", folder)
    bom = folder / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + campaign_text().encode())
    assert campaign_mod.load(bom).name == "tiny"


def test_a_lock_path_that_is_a_folder_is_named(folder, capsys):
    (folder / "runs.h5.lock").mkdir()
    refused(capsys, run(folder), folder, "runs.h5.lock", "is a folder")
    with pytest.raises(StoreError, match="it is a folder"):
        Writer(folder / "runs.h5", "runs").__enter__()


# ---- 11. a scene file writes only inside the folder pyclog runs in -----------------------------------------
@pytest.mark.parametrize("directory", ["../x", "/tmp/elsewhere", "a/../../b", "~/x", "two\nlines"])
def test_a_scene_cannot_send_its_files_outside_the_working_folder(directory):
    with pytest.raises(ParameterError, match="output.directory"):
        tiny(**{"output.directory": directory})


@pytest.mark.parametrize("directory", ["out", "a/b/c", "a/../b", "./x"])
def test_folders_inside_the_working_folder_are_allowed(directory):
    assert tiny(**{"output.directory": directory})["output"]["directory"] == directory


def test_snapshots_on_the_command_line_go_where_the_user_says(folder, tmp_path_factory, device):
    elsewhere = tmp_path_factory.mktemp("elsewhere") / "snaps"
    assert cli.main([*run(folder), "--out", "", "--snapshots", str(elsewhere), "--set", "output.snapshot_every=100000"]) == 0
    assert (elsewhere / "seed1").is_dir()


def test_the_fault_list_of_the_docs_names_tests_that_exist():
    """docs/stores.md lists every kill point and fault with its test: each named test is defined."""
    import re

    repo = Path(__file__).resolve().parents[1]
    named = re.findall(r"`(test_\w+\.py)::(test_\w+)`", (repo / "docs" / "stores.md").read_text())
    assert len(named) >= 30
    for file, name in named:
        assert re.search(rf"^def {name}\(", (repo / "tests" / file).read_text(), re.M), f"{file}::{name}"


@pytest.mark.parametrize("command", [
    ["bench", "--steps", "0"], ["bench", "--n", "-5"], ["bench", "--replicas", "5000"], ["bench", "--seconds", "nan"],
    ["bench", "--max-grains", "0"], ["analyze", "small-fig5", "--seed", "-1"],
    ["analyze", "small-fig5", "--angle-threshold", "-3"], ["analyze", "small-fig5", "--tail-threshold", "0"],
    ["validate", "--hopper-batch", "0"], ["validate", "--tail-threshold", "-1"], ["clogstudy", "--runs", "0"],
    ["clogstudy", "--seed", "-2"], ["clogstudy", "--batch", "99999"], ["clogstudy", "--confirm-time", "-1"],
    ["clogstudy", "--runs", "1e400"],
])
def test_every_number_of_the_other_commands_is_range_checked_at_parsing(command, capsys):
    """bench, analyze, validate and clogstudy refuse a number out of range at parsing, before any
    work: exit 2, the option named with its allowed range."""
    with pytest.raises(SystemExit) as stop:
        cli.main(command)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {command[-2]}" in err and "must be" in err and "in [" in err, err
