"""Campaigns on a real SLURM cluster: a one-node cluster on this machine (munged, slurmctld and slurmd,
tests/slurm_cluster.py), and the tiny campaign of test_campaign (2 configurations x 4 seeds, tasks of 2
seeds) run through dask-jobqueue's SLURMCluster with two worker jobs.

- the results equal the in-process executor's, bitwise;
- `scancel` of a worker job while it runs a task: the task is run again on the other worker, and the
  store ends with every run once;
- the driver killed (kill -9) mid-campaign, its worker jobs cancelled: rerunning the same command
  resumes, every run once, bitwise the in-process campaign.

Slow (about 2 minutes); needs root and Debian's slurm-wlm and munge (.ci/run installs them; in CI a
missing one is a failure, elsewhere a skip).
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from slurm_cluster import PARTITION, SlurmCluster, missing
from test_campaign import by_id, same_run, write_campaign

from pyclog.results.campaign import load, run_campaign
from pyclog.results.campaign_store import CampaignStore, read_campaign
from pyclog.results.executors import Dask, InProcess
from pyclog.results.store import read_state

pytestmark = pytest.mark.slow
pytest.importorskip("dask_jobqueue")


def jobqueue(folder: Path, name: str) -> dict:
    """The [executor.jobqueue] settings of the test: two one-core worker jobs on the test partition."""
    return {"system": "slurm", "jobs": 2, "cores": 1, "processes": 1, "memory": "2GB", "queue": PARTITION,
            "walltime": "00:30:00", "job_name": name, "log_directory": str(folder / "logs"), "python": sys.executable,
            "death_timeout": 20, "scheduler_options": {"host": "127.0.0.1", "dashboard_address": ":0"}}


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    why = missing()
    if why:
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the SLURM test: {why}")
        pytest.skip(why)
    cluster = SlurmCluster(tmp_path_factory.mktemp("slurm")).start()
    old = os.environ.get("SLURM_CONF")
    os.environ["SLURM_CONF"] = str(cluster.conf)  # what dask-jobqueue's sbatch, squeue and scancel read
    try:
        yield cluster
    finally:
        cluster.stop()
        if old is None:
            os.environ.pop("SLURM_CONF", None)
        else:
            os.environ["SLURM_CONF"] = old


@pytest.fixture(scope="module")
def reference(tmp_path_factory, device):
    folder = tmp_path_factory.mktemp("reference")
    campaign = load(write_campaign(folder))
    run_campaign(campaign, folder / "store.h5", InProcess(device))
    return campaign, by_id(folder / "store.h5")


def assert_same_campaign(store: Path, want: dict, skip=()):
    runs = read_campaign(store)
    got = {r["run_id"]: r for r in runs}
    assert len(runs) == len(want) == 8 and sorted(got) == sorted(want)  # every run once
    for rid in want:
        same_run(got[rid], want[rid], skip)


def task_key(campaign, row) -> str:
    """The Dask key of the task that ran a stored run (executors.Dask.run names them so)."""
    k = campaign.config_digests.index(row["run_id"].split("-seed")[0])
    first = row["seed"] - (row["seed"] - campaign.seeds[0]) % campaign.batch
    return f"pyclog-{campaign.digest}-{k}-{first}"


def wait_no_jobs(slurm: SlurmCluster, name: str, timeout: float = 60):
    end = time.monotonic() + timeout
    while slurm.jobs(name) and time.monotonic() < end:
        time.sleep(0.5)
    assert not slurm.jobs(name), slurm.jobs(name)


def test_a_campaign_on_slurm_equals_the_in_process_one_bitwise(slurm, reference, tmp_path, measurements):
    campaign, want = reference
    t = time.perf_counter()
    run_campaign(campaign, tmp_path / "store.h5", Dask("jobqueue", jobqueue=jobqueue(tmp_path, "pyclog-equal")))
    wall = time.perf_counter() - t
    assert_same_campaign(tmp_path / "store.h5", want)
    workers = {r["worker"] for r in read_campaign(tmp_path / "store.h5")}
    assert workers and all(w.startswith("dask-worker-SLURMCluster-") for w in workers), workers
    wait_no_jobs(slurm, "pyclog-equal")  # the cluster's jobs end with the campaign
    measurements.add("SLURM", f"campaign of 8 runs on 2 SLURM worker jobs: {wall:.1f} s, workers {sorted(workers)}")


def test_scancel_of_a_worker_job_mid_task_reruns_its_task(slurm, reference, tmp_path):
    campaign, want = reference
    store = tmp_path / "store.h5"
    ex = Dask("jobqueue", jobqueue=jobqueue(tmp_path, "pyclog-cancel"))
    victim = None
    with CampaignStore(store).writer(campaign) as w, ex:
        for task, results, worker in ex.run(campaign, campaign.tasks(w.done)):
            w.append([w.row(task, r, worker) for r in results])
            if victim is None:  # after the first commit: cancel a job that is running a task now
                processing = ex.client.processing()
                names = {a: i["name"] for a, i in ex.client.scheduler_info()["workers"].items()}
                busy = [(names[a], keys) for a, keys in processing.items() if keys and a in names]
                assert busy, processing
                name, keys = busy[0]
                job = ex.cluster.workers[name].job_id
                slurm.run("scancel", job)
                victim = (f"dask-worker-{name}", set(keys), job)
    label, keys, job = victim
    assert_same_campaign(store, want)
    # the cancelled job's tasks were run to the end by another worker: none of their runs is the victim's
    rows = read_campaign(store)
    rerun = [r for r in rows if task_key(campaign, r) in keys]
    assert rerun and all(r["worker"] != label for r in rerun), (label, keys, [(r["seed"], r["worker"]) for r in rows])
    assert job not in [j for j, _ in slurm.jobs()]
    wait_no_jobs(slurm, "pyclog-cancel")


def executor_table(settings: dict) -> str:
    """The [executor] table of a campaign file that runs it on SLURM (written by tomli-w)."""
    import tomli_w

    return tomli_w.dumps({"executor": {"kind": "jobqueue", "jobqueue": settings}})


def test_a_campaign_resumes_after_its_driver_is_killed(slurm, reference, tmp_path, measurements):
    campaign, want = reference
    path = write_campaign(tmp_path, checkpoint_minutes=0.002)  # checkpoints on the shared folder, every 0.1 s
    name = "pyclog-driver"
    path.write_text(path.read_text() + executor_table(jobqueue(tmp_path, name)))
    store = tmp_path / "store.h5"
    cmd = [sys.executable, "-m", "pyclog.cli", "campaign", str(path), "--out", str(store), "--progress", "none"]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    driver = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 150
        while time.monotonic() < end and driver.poll() is None:
            if store.exists() and len(read_state(store).runs) >= 2:
                break
            time.sleep(0.2)
        assert driver.poll() is None, driver.stderr.read()
        os.kill(driver.pid, signal.SIGKILL)  # the driver dies between commits, its workers mid-task
        driver.wait()
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    stored = len(read_state(store).runs)
    assert 2 <= stored < 8, stored
    for job, _ in slurm.jobs(name):  # what a user does after losing the driver (docs/cluster.md)
        slurm.run("scancel", job)
    wait_no_jobs(slurm, name)
    t = time.perf_counter()
    final = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert final.returncode == 0, final.stderr
    assert f"{stored} already in" in final.stderr
    assert_same_campaign(store, want, skip=("scene_toml", "scene.output.checkpoint_minutes"))
    assert sorted(os.listdir(tmp_path)) == ["campaign.toml", "logs", "store.h5", "tiny.toml"]
    resumed = sum("from checkpoint at t = " in p.read_text() for p in (tmp_path / "logs").glob("*.err"))
    measurements.add("SLURM", f"driver killed after {stored} of 8 runs; the rerun took {time.perf_counter() - t:.1f} s, "
                              f"{resumed} worker log(s) resumed a task from its checkpoint")
    wait_no_jobs(slurm, name)
