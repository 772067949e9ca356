"""Campaigns: the store, resuming after kill -9, growing, executors in-process and on Dask.

The campaign is 2 configurations x 4 seeds of the tiny 150-grain hopper, in tasks of 2 seeds.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tiny_hopper import TINY

from pyclog.errors import PyclogError
from pyclog.hopper.arch import same_arch
from pyclog.results.campaign import checkpoint_folder, load, run_campaign
from pyclog.results.campaign_store import CampaignStore, StoreMismatch, read_campaign
from pyclog.results.executors import Dask, InProcess

CAMPAIGN = """
[campaign]
name = "tiny"
scene = "tiny.toml"
seeds = {seeds}
first_seed = 1
batch = 2
[campaign.grid]
"hopper.outlet" = [{outlets}]
"""


def write_campaign(folder: Path, seeds=4, outlets='"3 d", "2.5 d"', name="campaign.toml", checkpoint_minutes=None) -> Path:
    (folder / "tiny.toml").write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true"))
    path = folder / name
    text = CAMPAIGN.format(seeds=seeds, outlets=outlets)
    if checkpoint_minutes is not None:  # not part of the run ids: the runs are those of the reference
        text += f'[campaign.set]\n"output.checkpoint_minutes" = {checkpoint_minutes}\n'
    path.write_text(text)
    return path


def same_run(a, b, skip=()):
    """Every column but the provenance of the process that ran it (and skip): bitwise equal."""
    for k in a:
        if k in ("wall_s", "worker", "git_commit", "config", *skip):
            continue
        if k == "exit_times_s":
            assert a[k].tobytes() == b[k].tobytes(), k
        elif k == "arch":  # the arch record's arrays, bitwise
            assert same_arch(a[k], b[k]), k
        else:
            assert a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]), k


def by_id(path):
    return {r["run_id"]: r for r in read_campaign(path)}


@pytest.fixture(scope="module")
def reference(tmp_path_factory, device):
    """The campaign run once, uninterrupted, in-process."""
    folder = tmp_path_factory.mktemp("reference")
    campaign = load(write_campaign(folder))
    summary = run_campaign(campaign, folder / "store.h5", InProcess(device))
    return campaign, folder / "store.h5", summary


def test_campaign_runs_every_run_once(reference):
    campaign, store, summary = reference
    runs = read_campaign(store)
    assert summary == {"runs_written": 8, "runs_in_store": 8, "total": 8}
    assert len(runs) == 8 and len({r["run_id"] for r in runs}) == 8
    assert sorted((r["config"], r["seed"]) for r in runs) == [(c, s) for c in (0, 1) for s in (1, 2, 3, 4)]
    outlets = {r["config"]: r["scene.hopper.outlet"] for r in runs}
    assert outlets[0] == pytest.approx(3e-3) and outlets[1] == pytest.approx(2.5e-3)
    assert all(r["exited"] + r["remaining"] == r["n_grains"] for r in runs)


def test_rerun_resumes_with_nothing_to_do(reference, device):
    campaign, store, _ = reference
    before = store.read_bytes()
    assert run_campaign(campaign, store, InProcess(device))["runs_written"] == 0
    assert store.read_bytes() == before


def test_results_match_a_direct_run(reference, device):
    from pyclog.hopper.protocol import run_batch

    campaign, store, _ = reference
    direct = run_batch(campaign.configs[1], [3], device=device)[0]
    row = by_id(store)[campaign.run_id(1, 3)]
    assert row["avalanche_size"] == direct.avalanche_size
    assert list(row["exit_times_s"]) == direct.exit_times_s
    assert same_arch(row["arch"], direct.arch) and row["model"] == direct.model  # the stored arch, bitwise


@pytest.mark.parametrize("change", ["another grid", "fewer seeds", "another name"])
def test_store_of_another_campaign_is_refused_untouched(reference, tmp_path, change):
    _, store, _ = reference
    path = {"another grid": lambda: write_campaign(tmp_path, outlets='"3 d", "2 d"'),
            "fewer seeds": lambda: write_campaign(tmp_path, seeds=3)}.get(change, lambda: None)()
    if change == "another name":
        path = write_campaign(tmp_path)
        path.write_text(path.read_text().replace('name = "tiny"', 'name = "other"'))
    before = store.read_bytes()
    with pytest.raises(StoreMismatch, match="another campaign"):
        run_campaign(load(path), store)
    assert store.read_bytes() == before


def test_a_campaign_grows_by_seeds_and_grid_points_running_only_the_new_runs(reference, tmp_path, device):
    import shutil

    _, ref_store, _ = reference
    store = tmp_path / "grown.h5"
    shutil.copy(ref_store, store)
    grown = load(write_campaign(tmp_path, seeds=5, outlets='"3 d", "2.5 d", "2 d"'))
    summary = run_campaign(grown, store, InProcess(device))
    assert summary == {"runs_written": 7, "runs_in_store": 15, "total": 15}  # seed 5 twice, 5 seeds of 2 d
    got, want = by_id(store), by_id(ref_store)
    for rid in want:  # the earlier runs kept as they were
        same_run(got[rid], want[rid])
        assert got[rid]["config"] == want[rid]["config"]
    assert sorted(r["grid.hopper.outlet"] for r in got.values()).count("2 d") == 5
    assert run_campaign(grown, store, InProcess(device))["runs_written"] == 0


def test_a_stale_task_checkpoint_is_removed_with_a_message(reference, tmp_path, device):
    """A checkpoint no task of this run resumes from (its runs are stored): removed, and said so."""
    import shutil

    campaign, ref_store, _ = reference
    store = tmp_path / "store.h5"
    shutil.copy(ref_store, store)
    folder = tmp_path / "store.h5.checkpoints"
    folder.mkdir()
    (folder / "0123456789ab-seed00000001-2-00000000.ckpt").write_bytes(b"old")
    said = []
    assert run_campaign(campaign, store, InProcess(device), log=said.append)["runs_written"] == 0
    assert any(m.startswith("removed checkpoint ") and "no task of this campaign run resumes from it" in m for m in said)
    assert not folder.exists()


@pytest.mark.slow
def test_kill_minus_9_and_resume(reference, tmp_path):
    """Kill the campaign command at several moments, with a checkpoint of the running task about
    every poll (some kills land in a checkpoint write); rerunning ends with every run exactly once
    and the same results, bitwise, as the uninterrupted campaign (which made no checkpoints)."""
    _, ref_store, _ = reference
    path = write_campaign(tmp_path, checkpoint_minutes=0.0005)
    store = tmp_path / "store.h5"
    cmd = [sys.executable, "-m", "pyclog.cli", "campaign", str(path), "--out", str(store), "--progress", "none"]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    kills = resumed = 0
    checkpoints = checkpoint_folder(store)
    # the first kill comes as soon as a running task's checkpoint is on disk, so that a rerun resumes one
    # however fast the machine runs the campaign; the later ones at fixed moments (None: that first kill)
    for delay in (None, 4.5, 6.0, 3.5, 7.0, 5.0):
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if delay is None:
            deadline = time.monotonic() + 120
            while proc.poll() is None and time.monotonic() < deadline and \
                    not (checkpoints.is_dir() and any(f.suffix != ".tmp" for f in checkpoints.iterdir())):
                time.sleep(0.02)
        else:
            time.sleep(delay)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            kills += 1
            resumed += "from checkpoint at t = " in proc.stderr.read()
        else:
            assert proc.returncode == 0, proc.stderr.read()
            break
    final = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert final.returncode == 0, final.stderr
    resumed += "from checkpoint at t = " in final.stderr
    assert kills >= 1 and resumed >= 1, (kills, resumed)
    got, want = by_id(store), by_id(ref_store)
    assert sorted(got) == sorted(want)
    assert len(read_campaign(store)) == 8  # none counted twice
    for rid in want:  # bitwise as the uninterrupted campaign (the stored scene text names its checkpoint interval)
        same_run(got[rid], want[rid], skip=("scene_toml", "scene.output.checkpoint_minutes"))
    # no tmp, journal, lock or checkpoint left
    assert sorted(os.listdir(tmp_path)) == ["campaign.toml", "store.h5", "tiny.toml"]


dask = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      host="127.0.0.1") as lc, Client(lc) as client:
        yield lc, client


def test_dask_gives_the_same_results(reference, cluster, tmp_path):
    campaign, ref_store, _ = reference
    _, client = cluster
    store = tmp_path / "dask.h5"
    run_campaign(campaign, store, Dask("dask", client=client))
    got, want = by_id(store), by_id(ref_store)
    assert sorted(got) == sorted(want)
    for rid in want:
        assert got[rid]["avalanche_size"] == want[rid]["avalanche_size"]
        assert list(got[rid]["exit_times_s"]) == list(want[rid]["exit_times_s"])
    assert {r["worker"] for r in got.values()} <= {"dask-worker-0", "dask-worker-1"}


@pytest.mark.slow  # CI's slow set
def test_dask_worker_killed_mid_campaign(reference, cluster, tmp_path):
    """One of two worker processes is killed while tasks run: Dask reruns its task elsewhere and the
    campaign still ends with every run exactly once."""
    campaign, ref_store, _ = reference
    _, client = cluster
    store = tmp_path / "killed.h5"
    ex = Dask("dask", client=client)
    pids = client.run(os.getpid)
    victim = sorted(pids.values())[0]
    killed = False
    with CampaignStore(store).writer(campaign) as w, ex:
        for task, results, worker in ex.run(campaign, campaign.tasks(w.done)):
            w.append([w.row(task, r, worker) for r in results])
            if not killed:
                os.kill(victim, signal.SIGKILL)
                killed = True
    runs = read_campaign(store)
    assert killed and len(runs) == 8 and len({r["run_id"] for r in runs}) == 8
    want = by_id(ref_store)
    for r in runs:
        assert r["avalanche_size"] == want[r["run_id"]]["avalanche_size"]


@pytest.mark.slow  # a robustness run of over 10 s: CI runs it with the slow set
def test_unreachable_scheduler_is_a_clear_error_and_creates_nothing(reference, tmp_path):
    campaign, _, _ = reference
    store = tmp_path / "never.h5"
    with pytest.raises(PyclogError, match="cannot reach the Dask scheduler"):
        run_campaign(campaign, store, Dask("dask", scheduler="tcp://127.0.0.1:9"))
    assert os.listdir(tmp_path) == []


def test_the_committed_campaign_store_is_still_complete_for_the_current_code(tmp_path, capsys):
    """The committed small-fig5 store (written in the earlier pyclog-campaign-1 layout) still matches its
    campaign and holds every run: `pyclog campaign small-fig5 --out copy` computes nothing and leaves the
    copy byte for byte as it was; `pyclog analyze` reads it."""
    import shutil

    from pyclog import cli

    store = Path(__file__).resolve().parents[1] / "data" / "campaigns" / "results" / "small-fig5.h5"
    if not store.exists():
        pytest.skip("no committed campaign store")
    copy = tmp_path / store.name
    shutil.copy(store, copy)
    campaign = load("small-fig5")
    done = CampaignStore(copy).open(campaign)
    assert len(done) == campaign.total_runs and campaign.tasks(done) == []
    assert cli.main(["campaign", "small-fig5", "--out", str(copy), "--quiet", "--json"]) == 0
    assert '"runs_written": 0' in capsys.readouterr().out
    assert copy.read_bytes() == store.read_bytes() and sorted(os.listdir(tmp_path)) == [store.name]
    assert cli.main(["analyze", str(copy), "--out", str(tmp_path / "report"), "--bootstrap", "50"]) == 0
    assert (tmp_path / "report").is_dir()


def test_a_committed_legacy_store_grows_and_is_migrated_keeping_every_run_bitwise(tmp_path):
    """small-fig6 (pyclog-campaign-1 layout) grown by one seed: the first commit rewrites it in the
    current layout; the 400 stored runs come back bitwise, the new ones beside them. The runs
    committed here are made up (the store keeps whatever it is given), so no simulation is needed."""
    import shutil
    import tomllib

    from test_store import result

    from pyclog.results.campaign import campaign_presets, load_dict

    store = Path(__file__).resolve().parents[1] / "data" / "campaigns" / "results" / "small-fig6.h5"
    if not store.exists():
        pytest.skip("no committed campaign store")
    copy = tmp_path / store.name
    shutil.copy(store, copy)
    before = by_id(copy)
    text = campaign_presets()["small-fig6"].read_text().replace("seeds = 100", "seeds = 101")
    grown = load_dict(tomllib.loads(text), text)
    # its runs were computed before pyclog recorded the contact model (under the previous sliding rule):
    # new runs beside them are refused, store untouched, unless asked to keep both
    with pytest.raises(StoreMismatch, match="unknown .stored before pyclog recorded the model.*--keep-both"):
        CampaignStore(copy).writer(grown).__enter__()
    assert copy.read_bytes() == store.read_bytes() and sorted(os.listdir(tmp_path)) == [store.name]
    with CampaignStore(copy).writer(grown, on_stale="keep-both") as w:
        tasks = grown.tasks(w.done)
        assert [t.seeds for t in tasks] == [(101,)] * 4
        for t in tasks:
            w.append([w.row(t, result(101).as_dict(), "test")])
        assert w.migrated
    import h5py

    with h5py.File(copy) as f:
        assert f.attrs["format"] == "pyclog-store-2"
    after = by_id(copy)
    assert len(after) == 404 and set(before) <= set(after)
    for rid, row in before.items():
        # columns the run record gained after the store was written hold "unknown" (None) once migrated
        added = set(after[rid]) - set(row)
        assert added <= {"arch_load_grains", "restarts"} and all(after[rid][k] in (None, 0) for k in added), added
        same_run(row, after[rid])
        assert after[rid]["config"] == row["config"] and after[rid]["grid.hopper.angle"] == row["grid.hopper.angle"]
    assert CampaignStore(copy).open(grown) == set(after)
