"""`pyclog run` and `pyclog campaign` check everything before any work: refused with exit 2, a message
naming the problem, no traceback, and nothing created or changed on refusal."""

import os
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
from test_store import result, small_disk  # noqa: F401 - small_disk: a 2 MB tmpfs (skipped where mount is refused)
from tiny_hopper import TINY, tiny

from pyclog import cli
from pyclog.results.store import write_runs


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true"))
    return tmp_path


def snapshot(folder: Path) -> dict:
    """Every file under folder: its bytes and mode (what a refusal must leave as it was)."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = Path(root) / name
            out[str(p)] = (p.is_dir() or p.read_bytes(), p.stat().st_mode)
    return out


def refused(capsys, argv, folder, *expect):
    before = snapshot(folder)
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and err.startswith("pyclog: error:"), err
    for text in expect:
        assert text in err, err
    assert snapshot(folder) == before  # nothing created or changed
    return err


def run(folder, *extra):
    return ["run", str(folder / "tiny.toml"), "--quiet", "--out", str(folder / "runs.h5"), *extra]


@pytest.mark.parametrize("option, value, names", [
    ("--batch", "0", "--batch = 0"), ("--batch", "-2", "--batch = -2"),
    ("--runs", "0", "--runs = 0"), ("--runs", "-3", "--runs = -3"),
    ("--seed", "-1", "--seed = -1"), ("--seed", "99999999999999999999", "--seed = 99999999999999999999"),
    ("--set", "hopper.diameter=1e300", "hopper.diameter"), ("--set", "output.directory=5", "output.directory"),
    ("--device", "99", "device index 99"),
])
def test_bad_options_of_run_are_refused(folder, capsys, option, value, names):
    refused(capsys, [*run(folder), option, value], folder, names)


def test_the_last_seed_must_stay_in_range(folder, capsys):
    refused(capsys, [*run(folder), "--seed", str(2**62), "--runs", "2"], folder, "--runs")


def test_snapshots_naming_a_file_is_refused(folder, capsys):
    (folder / "afile").write_text("x")
    refused(capsys, [*run(folder), "--snapshots", str(folder / "afile")], folder, "--snapshots", "is a file")


@pytest.mark.parametrize("kind", ["binary", "folder", "empty", "missing"])
def test_bad_scene_files_are_refused(folder, capsys, kind):
    scene = folder / "scene"
    if kind == "binary":
        scene.write_bytes(bytes(range(256)) * 4)
    elif kind == "folder":
        scene.mkdir()
    elif kind == "empty":
        scene.write_text("\n# nothing\n")
    message = {"binary": "not a text file", "folder": "is a folder", "empty": "is empty", "missing": "not found"}[kind]
    refused(capsys, ["run", str(scene), "--quiet", "--out", str(folder / "runs.h5")], folder, "scene", message)


def _paths(folder: Path):
    (folder / "text.h5").write_text("not a store\n")
    (folder / "afile").write_text("x")
    good = folder / "good.h5"
    write_runs(good, tiny(), [result(1)])
    corrupt = folder / "corrupt.h5"
    corrupt.write_bytes(good.read_bytes()[: good.stat().st_size // 3])
    (folder / "adir").mkdir()
    return folder


@pytest.mark.parametrize("out, message", [
    ("adir", "is a folder"), ("text.h5", "not a readable HDF5 file"), ("afile/x.h5", "is a file, not a folder"),
    ("/proc/x.h5", "cannot create files in /proc"), ("corrupt.h5", "corrupt.h5"),
])
def test_bad_output_paths_are_refused(folder, capsys, out, message):
    _paths(folder)
    target = out if out.startswith("/") else str(folder / out)
    refused(capsys, ["run", str(folder / "tiny.toml"), "--quiet", "--out", target], folder, message)
    refused(capsys, ["campaign", "small-fig5", "--quiet", "--out", target], folder, message)


def test_a_read_only_store_is_refused_not_replaced(folder, capsys):
    store = folder / "runs.h5"
    write_runs(store, tiny(), [result(1)])
    os.chmod(store, 0o444)
    refused(capsys, [*run(folder), "--seed", "5"], folder, "read-only (mode 444)", "not replaced")
    assert store.stat().st_mode & 0o777 == 0o444


def test_a_store_of_the_other_kind_is_refused(folder, capsys):
    runs = folder / "runs.h5"
    write_runs(runs, tiny(), [result(1)])
    refused(capsys, ["campaign", "small-fig5", "--quiet", "--out", str(runs)], folder, "is a run store")
    campaign = folder / "campaign.h5"
    campaign.write_bytes((Path(__file__).resolve().parents[1] / "data/campaigns/results/small-fig6.h5").read_bytes())
    refused(capsys, [*run(folder)[:-1], str(campaign)], folder, "is a campaign store")


def test_a_rerun_of_a_stored_seed_is_refused_before_any_work(folder, capsys):
    store = folder / "runs.h5"
    write_runs(store, tiny(discharge=0.3), [result(3)])  # the scene of tiny.toml
    refused(capsys, [*run(folder), "--seed", "2", "--runs", "2"], folder, "already holds seed(s) 3", "--replace",
            "--keep-both")


def test_a_store_being_written_by_another_process_is_refused(folder, capsys):
    from test_store import HOLD

    store = folder / "runs.h5"
    write_runs(store, tiny(), [result(1)])
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(store)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        code = cli.main([*run(folder), "--seed", "9"])
        err = capsys.readouterr().err
        assert code == 2 and f"PID {proc.pid}" in err and "Traceback" not in err
    finally:
        proc.kill()
        proc.wait()
    with h5py.File(store) as f:
        assert len(f["runs/seed"]) == 1


@pytest.mark.slow  # a robustness run of over 10 s: CI runs it with the slow set
def test_campaign_options_and_devices_are_checked_before_any_store_is_made(folder, capsys):
    out = str(folder / "c.h5")
    refused(capsys, ["campaign", "small-fig5", "--quiet", "--out", out, "--workers", "0"], folder, "--workers")
    refused(capsys, ["campaign", "small-fig5", "--quiet", "--out", out, "--device", "99"], folder, "device index 99")
    refused(capsys, ["campaign", "small-fig5", "--quiet", "--out", "/proc/x.h5"], folder, "/proc")
    refused(capsys, ["campaign", "small-fig5", "--quiet", "--out", out, "--scheduler", "tcp://127.0.0.1:9"], folder,
            "cannot reach the Dask scheduler")


def test_a_stale_tmp_does_not_block_pyclog_run(folder, capsys, device):
    (folder / "runs.h5.tmp").write_bytes(b"left by a crash")
    assert cli.main([*run(folder), "--seed", "4"]) == 0
    assert sorted(os.listdir(folder)) == ["runs.h5", "tiny.toml"]
    assert cli.main([*run(folder), "--seed", "4", "--keep-both", "--json"]) == 0
    from pyclog.results.store import read_runs

    a, b = sorted(read_runs(folder / "runs.h5"), key=lambda r: r["run_id"])
    assert b["run_id"] == a["run_id"] + ".2" and a["exit_times_s"].tobytes() == b["exit_times_s"].tobytes()


def test_pyclog_run_on_a_nearly_full_disk_is_refused_before_any_work(folder, capsys, small_disk):  # noqa: F811
    (small_disk / "filler").write_bytes(b"x" * (2 * 2**20 - 200_000))
    err = refused(capsys, ["run", str(folder / "tiny.toml"), "--quiet", "--out", str(small_disk / "r.h5")],
                  small_disk, "disk full")
    assert str(small_disk) in err


def test_an_immutable_store_is_refused(folder, capsys):
    store = folder / "runs.h5"
    write_runs(store, tiny(), [result(1)])
    if subprocess.run(["chattr", "+i", str(store)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not supported here")
    try:
        refused(capsys, [*run(folder), "--seed", "5"], folder, "cannot be written")
    finally:
        subprocess.run(["chattr", "-i", str(store)], capture_output=True)


def test_a_second_campaign_on_one_store_is_refused_at_once(folder, capsys):
    hold = ("import sys, time\nfrom pyclog.results.campaign import load\nfrom pyclog.results.campaign_store import CampaignStore\n"
            "w = CampaignStore(sys.argv[1]).writer(load('small-fig5')).__enter__()\nprint('held', flush=True)\n"
            "time.sleep(120)\n")
    store = folder / "c.h5"
    proc = subprocess.Popen([sys.executable, "-c", hold, str(store)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        err = refused(capsys, ["campaign", "small-fig5", "--quiet", "--out", str(store)], folder,
                      f"PID {proc.pid}", "one writer at a time")
        assert "Traceback" not in err
    finally:
        proc.kill()
        proc.wait()
    assert not store.exists()
