"""The command in a log and in a pipe: progress lines on a schedule, the cost estimate and its
threshold, a closed pipe, plurals, and the files a run names."""

from __future__ import annotations

import collections
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny_hopper import TINY

from pyclog.datafiles import find
from pyclog.hopper.estimate import duration, parse_duration, plural, run_model
from pyclog.hopper.progress import CampaignProgress, Progress, RunWork
from pyclog.results import campaign
from pyclog.results.store import read_runs

REPO = Path(__file__).resolve().parent.parent


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class Log:
    """A non-terminal stream (a log file)."""

    def __init__(self):
        self.text = ""

    def write(self, s):
        self.text += s

    def flush(self):
        pass

    def isatty(self):
        return False


def test_progress_lines_appear_within_their_interval_when_not_a_terminal():
    clock, log = FakeClock(), Log()
    p = Progress(stream=log, mode="auto", every=10.0, clock=clock)
    assert p.mode == "lines"  # auto on a non-terminal
    p.set_label("run 2 of 5", eta_s=100.0)
    times = []
    for k in range(1, 400):  # a status every 0.1 s for 40 s
        clock.t = 0.1 * k
        before = log.text.count("\n")
        p.update(f"t = {k * 1e-3:.3f} s | exited {k // 10}")
        if log.text.count("\n") > before:
            times.append(clock.t)
    p.close()
    lines = log.text.splitlines()
    assert times[0] == pytest.approx(0.1)  # the first status is written at once
    gaps = np.diff(times)
    assert np.all(gaps >= 10.0 - 1e-9) and np.all(gaps <= 10.0 + 0.1 + 1e-9), gaps  # one per interval
    assert len(lines) == 4 and "\r" not in log.text  # whole lines, no carriage returns in a log
    assert all("run 2 of 5" in line and "ETA" in line and "exited" in line for line in lines)
    assert "ETA 90 s" in lines[1]  # 100 s estimated, 10 s gone
    p2 = Progress(stream=log, mode="none", clock=clock)
    p2.update("x", force=True)
    assert log.text.count("\n") == 4


def _screens(text: str) -> list[str]:
    """The successive states of a line rewritten with carriage returns (the last one ends the line)."""
    return [s for s in text.replace("\n", "").split("\r") if s]


def test_progress_bar_rewrites_one_line_fitted_to_the_terminal_and_clears_it():
    clock = FakeClock()
    status = "t = 0.123 s | filling 0, flowing 1, done 0/1 | exited 123 | 3,456 steps/s"
    for width in (40, 80, 200):
        log = Log()
        p = Progress(stream=log, mode="bar", clock=clock, width=width)
        p.set_work("run 1 of 2", RunWork(typical_steps=1000, s_per_step=0.01, batch=1, runs_left=1))
        for k in range(1, 40):
            clock.t += 1.0
            p.advance(50 * k)
            p.update(status)
        p.close()
        screens = _screens(log.text)
        assert "\n" not in log.text and not screens[-1].strip()  # one line, cleared at the end for what follows
        screens = screens[:-1]
        assert all(len(s) <= width - 1 for s in screens), (width, max(map(len, screens)))  # never wraps
        assert all(s.startswith("run 1 of 2") for s in screens)
        if width >= 80:  # room for a bar with its percentage, the ETA and the grains exited
            assert all("%|" in s and "ETA" in s and "exited 123" in s for s in screens), screens[-1]
        if width == 200:
            assert "steps/s" in screens[-1]
    assert Progress(stream=Log()).mode == "none"  # the earlier API: silent when not a terminal


def test_progress_without_a_total_has_no_bar():
    log = Log()
    p = Progress(stream=log, mode="bar", clock=FakeClock(), width=80)
    p.update("exited 3")
    p.close()
    assert [s for s in _screens(log.text) if s.strip()] == ["exited 3"]


def test_the_eta_blends_the_estimate_with_the_measured_rate_and_never_gives_up():
    """Two runs of 1000 steps at 0.01 s estimated: the estimate first, then the measured rate; past
    the typical run the ETA stays finite and the bar short of full."""
    w = RunWork(typical_steps=1000, s_per_step=0.01, batch=1, runs_left=1)
    done, total, left = w.state(0.0)
    assert (done, total) == (0, 2000) and left == pytest.approx(20.0)  # the estimate alone
    w.advance(500)  # half a run in 20 s: twice as slow as estimated
    done, total, left = w.state(20.0)
    prior = 250  # a quarter of a typical run
    assert left == pytest.approx(1500 * (0.01 * prior + 20.0) / (prior + 500))
    assert 1500 * 0.01 < left < 1500 * 0.04  # between the estimate and the measurement
    w.advance(3000)  # three times the typical run
    done, total, left = w.state(120.0)
    assert w.over() and 0 < left < float("inf") and done / total < 1
    assert total == pytest.approx(1.25 * 3000 + 1000)


def test_the_campaign_eta_counts_only_the_missing_runs_and_follows_the_runs_done():
    clock, log = FakeClock(), Log()
    cp = CampaignProgress(10, 4, stream=log, mode="lines", every=0.0, estimate_s=60.0, clock=clock)
    cp.task_status("t = 0.1 s | exited 3")
    assert "40%" in log.text and "ETA 60 s" in log.text and "runs 4/10" in log.text  # 6 runs left, 10 s each
    clock.t = 30.0  # the first run took 30 s, three times the estimate
    cp.add(1, "local")
    last = log.text.splitlines()[-1]
    assert "runs 5/10" in last and "50%" in last
    rate = (10.0 + 30.0) / 2  # the estimate weighs as one run
    assert f"ETA {duration(5 * rate)}" in last, last
    clock.t = 500.0  # a run far past the rate: the ETA stays finite
    cp.task_status("t = 0.9 s | exited 30")
    assert "ETA ?" not in log.text


def test_durations_and_plurals():
    assert [duration(x) for x in (0.5, 45, 150, 7300, 4 * 86400)] == ["0.5 s", "45 s", "2 min", "2.0 h", "4.0 days"]
    assert parse_duration("30 min") == 1800 and parse_duration("2h") == 7200 and parse_duration("90") == 90
    with pytest.raises(ValueError):
        parse_duration("soon")
    assert plural(1, "configuration") == "1 configuration" and plural(3, "run") == "3 runs"


def test_the_run_model_matches_the_committed_flat_campaign():
    """The typical steps of a run (estimate.run_model) against the mean steps of the 300 runs at each
    outlet of the committed flat-hopper campaign. The model's two laws were fitted to these means, so
    this checks that the fit is what the code uses: within 15% at every D, while the upper bound
    (max_fill_time + max_discharge_time) is 3-9 times the mean."""
    runs = read_runs(find("data", "campaigns", "results", "small-fig5.h5"))
    camp = campaign.load(find("data", "campaigns", "small-fig5.toml"))
    steps = collections.defaultdict(list)
    for r in runs:
        steps[r["config"]].append(r["steps"])
    for k, cfg in enumerate(camp.configs):
        m, measured = run_model(cfg), np.mean(steps[k])
        assert m.typical_steps / measured == pytest.approx(1.0, abs=0.15), (cfg["hopper"]["outlet"], m, measured)
        assert m.max_steps / measured > 3


def _pyclog(*args, cwd, stdin=subprocess.DEVNULL, timeout=300):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("PYCLOG_CONFIRM_ABOVE", None)
    return subprocess.run([sys.executable, "-m", "pyclog.cli", *args], cwd=cwd, capture_output=True, text=True,
                          stdin=stdin, timeout=timeout, env=env)


def test_a_run_over_the_threshold_is_refused_without_yes_when_not_on_a_terminal(tmp_path, device):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true"))
    out = _pyclog("run", str(scene), "--runs", "3", "--confirm-above", "0.5 s", "--out", "runs.h5", cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert "estimate: about" in out.stderr
    assert "3 runs estimated at" in out.stderr and "--yes" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "runs.h5").exists()  # refused before any work
    bad = _pyclog("run", str(scene), "--confirm-above", "soon", cwd=tmp_path)
    assert bad.returncode == 2 and "--confirm-above" in bad.stderr


def test_estimate_prints_once_and_quiet_is_quiet(tmp_path, device):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true"))
    out = _pyclog("run", str(scene), "--estimate", "--quiet", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("estimate: about") == 1 and out.stderr.count("estimate") == 0
    assert " s " in out.stdout or " min " in out.stdout


def test_a_logged_run_shows_run_k_of_k_eta_and_exits_and_names_its_files(tmp_path, device):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true"))
    out = _pyclog("run", str(scene), "--runs", "2", "--progress-every", "0.5", "--picture", "--out", "r.h5",
                  cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    err = out.stderr
    progress = [line for line in err.splitlines() if line.startswith("[")]
    assert any("run 1 of 2" in line for line in progress) and any("run 2 of 2" in line for line in progress)
    assert all("ETA" in line and "exited" in line for line in progress)
    assert "\r" not in err
    for name in ("pyclog-output/seed1/outlet.png", "pyclog-output/seed2/outlet.png", "r.h5"):
        assert err.count(f"wrote {name}") == 1, err
        assert (tmp_path / name).exists()


def test_a_closed_pipe_ends_quietly(tmp_path):
    """`pyclog presets | head -1`: the reader goes away; no traceback, no 'Exception ignored'."""
    proc = subprocess.Popen([sys.executable, "-m", "pyclog.cli", "presets"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the first line is written
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert "Traceback" not in err and "BrokenPipe" not in err and "Exception ignored" not in err, err
    assert proc.returncode == 1


CAMPAIGN = """
[campaign]
name = "tiny"
scene = "tiny.toml"
seeds = 1
first_seed = 1
batch = 1
[campaign.grid]
"hopper.outlet" = ["3 d", "2.5 d"]
"""


def test_a_logged_campaign_estimates_and_shows_progress_within_its_tasks(tmp_path, device):
    (tmp_path / "tiny.toml").write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true"))
    (tmp_path / "c.toml").write_text(CAMPAIGN)
    out = _pyclog("campaign", "c.toml", "--out", "c.h5", "--progress-every", "0.5", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    err = out.stderr
    assert "estimate: about" in err and "for 2 runs" in err
    from test_local_workers import _advice_expected
    assert ("`--executor dask-local` runs" in err) == _advice_expected()  # the faster way on a CPU, told
    assert "2 configurations x 1 seed = 2 runs" in err and "2 tasks to run" in err
    lines = [line for line in err.splitlines() if line.startswith("[")]
    assert any(line.startswith("[") and "runs 0/2" in line and "task: t = " in line for line in lines), err
    assert any("runs 1/2" in line for line in lines) and "\r" not in err
    again = _pyclog("campaign", "c.toml", "--out", "c.h5", "--estimate", cwd=tmp_path)
    assert again.returncode == 0 and "nothing to run" in again.stdout
