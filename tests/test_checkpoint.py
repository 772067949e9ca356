"""Checkpoints of a batch in progress (pyclog.hopper.checkpoint): a batch restored from one goes on bitwise as
the uninterrupted batch; the file survives a kill during its write; a damaged or foreign checkpoint
is handled with a message; `pyclog run` killed with kill -9 at random moments resumes with every run
once and bitwise the same results.

The batches are the tiny 150-grain hopper (tests/tiny_hopper.py), seeds 11 and 12: seed 12 clogs
at step 10,800, seed 11 drains at step 43,000 (float64), so an interruption at poll 150 (step
15,000) has one replica ended and one flowing.
"""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from tiny_hopper import TINY, tiny

from pyclog.cli import main
from pyclog.core.engine import Simulation
from pyclog.errors import ParameterError
from pyclog.hopper import checkpoint as ck
from pyclog.hopper.arch import same_arch
from pyclog.hopper.clog_criteria import Criterion
from pyclog.hopper.fill import build_scene
from pyclog.hopper.protocol import run_batch
from pyclog.results.store import config_digest, read_runs, scalar_columns

SEEDS = [11, 12]
PROVENANCE = ("wall_s", "git_commit")  # the process that ran it, not the result


class Interrupted(Exception):
    pass


class StopAtPoll:
    """A progress object that stops the batch at its k-th poll, as a kill would (the checkpoint of
    that poll is not written: the last one is of poll k - 1)."""

    enabled = True

    def __init__(self, k):
        self.k, self.polls = k, 0

    def update(self, text, force=False):
        self.polls += 1
        if self.polls == self.k:
            raise Interrupted

    def close(self):
        pass


def assert_same_results(got, want):
    """Every RunResult field bitwise (floats by their repr, which is exact; the arch records array by
    array, dtypes included), and the watched decisions."""
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        da, db = a.as_dict(), b.as_dict()
        for k in da:
            if k not in PROVENANCE and k != "arch":
                assert repr(da[k]) == repr(db[k]), (a.seed, k, da[k], db[k])
        assert same_arch(a.arch, b.arch), a.seed
        assert repr(a.watched) == repr(b.watched)


@pytest.fixture(scope="module", params=["float64", "float32"])
def uninterrupted(request, device):
    cfg = tiny(**{"numerics.precision": request.param})
    return cfg, run_batch(cfg, SEEDS, device=device)


@pytest.mark.parametrize("poll", [30, 150])  # filling / one replica ended, the other flowing
def test_a_batch_resumed_from_a_checkpoint_is_bitwise_the_uninterrupted_one(uninterrupted, device, tmp_path, poll):
    cfg, want = uninterrupted
    path = tmp_path / "batch.ckpt"
    saving = ck.BatchCheckpoint(path, minutes=1e-9)  # every poll
    with pytest.raises(Interrupted):
        run_batch(cfg, SEEDS, device=device, progress=StopAtPoll(poll), checkpoint=saving)
    assert saving.saves == poll - 1
    meta, _ = ck.read(path)
    assert meta["tag"]["seeds"] == SEEDS and meta["tag"]["precision"] == cfg["numerics"]["precision"]
    said = []
    resumed = ck.BatchCheckpoint(path, minutes=0, log=said.append)  # 0: resumes, never saves
    got = run_batch(cfg, SEEDS, device=device, checkpoint=resumed)
    assert said and said[0].startswith("resuming seeds 11-12 from checkpoint at t = ")
    assert f"step {(poll - 1) * cfg['numerics']['poll_steps']:,}" in said[0]
    assert resumed.saves == 0
    assert_same_results(got, want)
    if poll == 150 and cfg["numerics"]["precision"] == "float64":
        assert want[1].arch is not None  # seed 12 clogged before the checkpoint: its arch went through the file


def _fresh(scene, device):
    return Simulation(scene, device=device)


def test_restore_writes_back_every_buffer_and_what_it_leaves_out_changes_the_trajectory(device):
    """Engine level: a restored Simulation holds the saved state bitwise and goes on bitwise; the same
    checkpoint without the tangential contact history, or without the last forces, does not (so the
    comparison can tell a complete state from an incomplete one)."""
    cfg = tiny()
    scene = build_scene(cfg, [11])
    sim = _fresh(scene, device)
    sim.step(3000)  # the fill has settled into contacts
    saved = sim.checkpoint_state()
    assert np.count_nonzero(saved["nb_shear"]) > 0
    sim.step(1500)
    want = sim.checkpoint_state()

    def go_on(state):
        other = _fresh(scene, device)
        other.restore_state(state)
        if state is saved:
            now = other.checkpoint_state()
            for k in saved:
                assert now[k].tobytes() == saved[k].tobytes(), k
        other.step(1500)
        return other.checkpoint_state()

    got = go_on(saved)
    for k in want:
        assert got[k].tobytes() == want[k].tobytes(), k
    for broken in ("nb_shear", "force"):
        state = dict(saved)
        state[broken] = np.zeros_like(saved[broken])
        assert go_on(state)["pos"].tobytes() != want["pos"].tobytes(), broken


def test_restore_refuses_another_scene(device):
    cfg = tiny()
    state = _fresh(build_scene(cfg, [11]), device).checkpoint_state()
    with pytest.raises(ParameterError, match="not this scene"):
        _fresh(build_scene(cfg, [12]), device).restore_state(state)
    with pytest.raises(ParameterError, match="replicas"):
        _fresh(build_scene(cfg, [11, 12]), device).restore_state(state)


def test_a_foreign_or_damaged_checkpoint_is_ignored_with_a_message(uninterrupted, device, tmp_path):
    cfg, want = uninterrupted
    path = tmp_path / "batch.ckpt"
    with pytest.raises(Interrupted):
        run_batch(cfg, SEEDS, device=device, progress=StopAtPoll(20), checkpoint=ck.BatchCheckpoint(path, 1e-9))
    meta, arrays = ck.read(path)
    meta["tag"]["device"] = "another device"
    ck.write(path, meta, arrays)
    said = []
    got = run_batch(cfg, SEEDS, device=device, checkpoint=ck.BatchCheckpoint(path, 0, log=said.append))
    assert said == [f"checkpoint {path} is of seeds 11-12 (2 replicas) of scene {config_digest(cfg)}, "
                    f"{cfg['numerics']['precision']} on another device, pyclog {meta['tag']['version']}, not of this "
                    "batch (other device); ignored: the batch starts from the beginning"]
    assert_same_results(got, want)
    with pytest.raises(Interrupted):  # the same batch, followed by another clog criterion too
        run_batch(cfg, SEEDS, device=device, progress=StopAtPoll(5), checkpoint=ck.BatchCheckpoint(path, 1e-9))
    said.clear()
    other = {"global": Criterion.from_config(cfg, name="global")}
    with pytest.raises(Interrupted):
        run_batch(cfg, SEEDS, device=device, watch=other, progress=StopAtPoll(1),
                  checkpoint=ck.BatchCheckpoint(path, 0, log=said.append))
    assert said == [f"checkpoint {path} followed other clog criteria; ignored: the batch starts from the beginning"]
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # truncated
    said.clear()
    assert ck.BatchCheckpoint(path, 0, log=said.append).load(meta["tag"]) is None
    assert len(said) == 1 and "cannot be read" in said[0] and "truncated or damaged" in said[0]
    assert "ignored" in said[0]


# ---- the file ------------------------------------------------------------------------------------------
WRITER = """
import sys
import numpy as np
from pyclog.hopper import checkpoint as ck
path, k = sys.argv[1], 0
while True:  # versions k of a 4 MB checkpoint, one after the other: kills land inside writes
    k += 1
    ck.write(path, {"tag": {"format": ck.FORMAT}, "k": k}, {"x": np.full(500_000, k, np.float64)})
    print(k, flush=True)
"""


def test_kill_minus_9_during_a_checkpoint_write_leaves_the_previous_checkpoint_whole(tmp_path):
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    path = tmp_path / "x.ckpt"
    rng = np.random.default_rng(7)
    for _ in range(12):
        proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE, text=True)
        proc.stdout.readline()  # one whole version written
        time.sleep(rng.uniform(0.0, 0.3))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        reported = [int(x) for x in proc.stdout.read().split()]
        meta, arrays = ck.read(path)  # always whole: the last version renamed into place
        assert np.all(arrays["x"] == meta["k"])
        assert meta["k"] >= (reported[-1] if reported else 1)


@pytest.mark.parametrize("cut", [0, 100, "half", -1])
def test_a_truncated_checkpoint_is_reported_not_a_traceback(tmp_path, cut):
    path = tmp_path / "x.ckpt"
    ck.write(path, {"tag": {"format": ck.FORMAT}}, {"x": np.arange(10_000.0)})
    data = path.read_bytes()
    n = {"half": len(data) // 2}.get(cut, cut)
    path.write_bytes(data[:n] if n >= 0 else data[:-1])
    with pytest.raises(ck.CheckpointError, match=r"cannot be read .*truncated or damaged"):
        ck.read(path)


def test_checkpoint_minutes_is_checked_and_kept_out_of_run_ids():
    cfg = tiny()
    assert cfg["output"]["checkpoint_minutes"] == 10.0
    for bad in (-1, 1e6, "often", True):
        with pytest.raises(ParameterError, match=r"output\.checkpoint_minutes"):
            tiny(**{"output.checkpoint_minutes": bad})
    other = tiny(**{"output.checkpoint_minutes": 0.5})
    assert "checkpoint_minutes = 0.5" in other.to_toml()
    assert "checkpoint_minutes" not in cfg.to_toml()  # at its default: scene texts as before
    assert config_digest(other) == config_digest(cfg)  # how often a batch is saved never changes its runs
    assert config_digest(tiny(outlet="2.5 d")) != config_digest(cfg)


# ---- `pyclog run` ---------------------------------------------------------------------------------------
def scene_file(folder, minutes):
    path = folder / "tiny.toml"
    path.write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true")
                    + f"[output]\ncheckpoint_minutes = {minutes}\n")
    return path


def run_cmd(scene, out, *more):
    return [sys.executable, "-m", "pyclog.cli", "run", str(scene), "--runs", "4", "--batch", "2", "--out", str(out),
            "--progress", "none", "--json", *more]


def rows(path):
    return {r["run_id"]: r for r in read_runs(path)}


def same_rows(got, want):
    assert sorted(got) == sorted(want)
    for rid, a in want.items():
        for k in [*scalar_columns(), "exit_times_s"]:  # the run's columns (the scene text names its file)
            if k in (*PROVENANCE, "worker"):
                continue
            v = a[k]
            w = got[rid][k]
            if isinstance(v, np.ndarray):
                assert w.tobytes() == v.tobytes(), (rid, k)
            else:
                assert w == v or (w != w and v != v), (rid, k)


@pytest.fixture(scope="module")
def run_reference(tmp_path_factory):
    """`pyclog run` of 4 seeds in batches of 2, uninterrupted, checkpoints off."""
    folder = tmp_path_factory.mktemp("run_reference")
    out = folder / "ref.h5"
    done = subprocess.run(run_cmd(scene_file(folder, 0), out), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return rows(out)


@pytest.mark.slow  # CI's slow set
def test_pyclog_run_killed_at_random_moments_resumes_bitwise(run_reference, tmp_path):
    """kill -9 of `pyclog run` at random moments, some while OUT.checkpoint.tmp is being written, and
    reruns with the same arguments until one ends: every run once, bitwise the uninterrupted runs,
    nothing left over; the same command once more is then refused (its seeds are stored)."""
    scene = scene_file(tmp_path, 0.0005)  # 30 ms: a checkpoint about every poll
    out = tmp_path / "runs.h5"
    tmp = ck.tmp_of(ck.run_file(out))
    rng = np.random.default_rng(3)
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    kills = during_write = resumed = 0
    for attempt in range(12):
        proc = subprocess.Popen(run_cmd(scene, out), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # a run starts after about 3 s (imports, the estimate's measurement); the last attempts are not killed.
        # Even attempts: killed at a random moment after a whole checkpoint exists, so that the next start
        # resumes from one however fast the machine is; odd attempts: killed inside a checkpoint write.
        deadline = time.monotonic() + (60.0 if attempt < 8 else 600)
        caught, extra = False, rng.uniform(0.0, 0.3)
        ready = None
        while time.monotonic() < deadline and proc.poll() is None:
            if attempt < 8 and attempt % 2 and tmp.exists():
                caught = True
                break
            if attempt < 8 and not attempt % 2 and ck.run_file(out).exists() and not tmp.exists():
                ready = ready or time.monotonic()
                if time.monotonic() - ready >= extra:
                    break
            time.sleep(0.0002)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            kills += 1
            during_write += caught
        proc.wait()
        err = proc.stderr.read()
        resumed += "from checkpoint at t = " in err
        if proc.returncode == 0:
            break
        if proc.returncode == 2 and kills and "already holds seed(s) 1, 2, 3, 4" in err:
            break  # the last kill came after the last commit and the checkpoint's removal: all was done
        assert proc.returncode == -signal.SIGKILL, err
        if ck.run_file(out).exists():
            ck.read(ck.run_file(out))  # whole, even when the kill hit a write
    assert proc.returncode in (0, 2), err
    print(f"kills {kills} ({during_write} during a checkpoint write), resumed from a checkpoint {resumed} times, "
          f"{attempt + 1} starts")
    assert kills >= 2 and resumed >= 1 and during_write >= 1, (kills, resumed, during_write)
    assert len(read_runs(out)) == 4  # none doubled
    same_rows(rows(out), run_reference)
    assert sorted(os.listdir(tmp_path)) == ["runs.h5", "tiny.toml"]  # no checkpoint, tmp, journal or lock left
    again = subprocess.run(run_cmd(scene, out), env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 2 and "already holds seed(s) 1, 2, 3, 4" in again.stderr, again.stderr


def test_pyclog_run_refuses_the_checkpoint_of_another_command_before_any_work(tmp_path, capsys):
    scene = scene_file(tmp_path, 5)
    out = tmp_path / "runs.h5"
    cfg = tiny(discharge=0.3)
    command = {"scene": config_digest(cfg), "seeds": [1, 2, 3, 4], "batch": 2, "on_existing": "refuse",
               "precision": "float64", "device": "another device", "version": "0"}
    ck.RunCheckpoint(out, command, 5).after_commit(2)
    before = ck.run_file(out).read_bytes()
    assert main(["run", str(scene), "--runs", "4", "--batch", "2", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "holds an interrupted `pyclog run` into this store (seeds 1-4, batch 2, float64 on another device" in err
    assert "(other device, version); rerun that command to resume it, or delete the file" in err
    assert "Traceback" not in err
    assert ck.run_file(out).read_bytes() == before and not out.exists()


def test_pyclog_run_with_a_damaged_checkpoint_says_so_and_runs_from_the_start(run_reference, tmp_path, capsys):
    scene = scene_file(tmp_path, 5)
    out = tmp_path / "runs.h5"
    ck.run_file(out).write_bytes(b"PK\x03\x04 not a whole checkpoint")
    assert main(["run", str(scene), "--runs", "4", "--batch", "2", "--out", str(out), "--progress", "none"]) == 0
    err = capsys.readouterr().err
    assert f"checkpoint {ck.run_file(out)} cannot be read" in err and "ignored: the command starts from its first batch" in err
    assert "Traceback" not in err
    same_rows(rows(out), run_reference)
    assert sorted(os.listdir(tmp_path)) == ["runs.h5", "tiny.toml"]


def test_pyclog_run_resumes_a_batch_that_ended_before_its_commit(run_reference, tmp_path, capsys):
    """A kill between the end of a batch and its commit: the rerun commits exactly the rows the
    checkpoint holds (by run id), with --keep-both too, so no run is doubled."""
    scene = scene_file(tmp_path, 5)
    out = tmp_path / "runs.h5"
    assert main(["run", str(scene), "--runs", "2", "--batch", "2", "--out", str(out), "--quiet"]) == 0
    first = rows(out)
    capsys.readouterr()
    from pyclog import __version__
    from pyclog.core.device import device_label, select_device

    cfg = tiny(discharge=0.3, **{"output.checkpoint_minutes": 5})
    command = {"scene": config_digest(cfg), "seeds": [1, 2, 3, 4], "batch": 2, "on_existing": "keep-both",
               "precision": "float64", "device": device_label(select_device(None)), "version": __version__}
    columns = [*scalar_columns(), "exit_times_s"]
    want = [{k: r[k] for k in columns} | {"run_id": r["run_id"] + ".2"} for r in sorted(first.values(), key=lambda r: r["seed"])]
    ck.RunCheckpoint(out, command, 5).before_commit(0, want)  # as left by a kill during the commit
    assert main(["run", str(scene), "--runs", "4", "--batch", "2", "--out", str(out), "--keep-both",
                 "--progress", "none", "--json"]) == 0
    captured = capsys.readouterr()
    assert "seeds 1-2 ended before it was stopped; committed to" in captured.err
    assert [json.loads(line)["seed"] for line in captured.out.splitlines()] == [1, 2, 3, 4]
    got = rows(out)
    assert sorted(got) == sorted([*first, *(r["run_id"] for r in want), *(
        rid for rid in run_reference if rid.endswith(("seed00000003", "seed00000004")))])
    same_rows({k: v for k, v in got.items() if not k.endswith(".2")}, run_reference)
    assert not ck.run_file(out).exists()


def test_pyclog_run_goes_on_when_its_checkpoint_cannot_be_written(tmp_path, capsys):
    scene = scene_file(tmp_path, 5)
    out = tmp_path / "runs.h5"
    ck.tmp_of(ck.run_file(out)).mkdir()  # in the way of every write
    assert main(["run", str(scene), "--runs", "2", "--out", str(out), "--progress", "none"]) == 0
    err = capsys.readouterr().err
    assert f"cannot write checkpoint {ck.run_file(out)}" in err and "going on without it" in err
    assert "Traceback" not in err
    assert sorted(r["seed"] for r in read_runs(out)) == [1, 2] and not ck.run_file(out).exists()
