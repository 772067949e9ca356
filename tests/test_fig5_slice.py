"""The prepared figure-5 slice (pyclog.results.fig5_slice, scripts/paper-fig5): planned from a measured
batch, run into a campaign store that `pyclog analyze` reads, and resumable (a second call adds nothing).
On the CPU with a tiny scene; on a GPU the same command runs the paper's N."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from pyclog.results.fig5_slice import OUTLETS, campaign_of, plan

ROOT = Path(__file__).resolve().parent.parent
# the tiny hopper of tests/tiny_hopper.py as changes to the small preset: 60 grains, short protocol
TINY = {"grains.count": 60, "hopper.diameter": "6 d", "protocol.min_fill_time": 0.05, "protocol.max_fill_time": 0.2,
        "protocol.clog_time": 0.04, "protocol.max_discharge_time": 0.2, "numerics.poll_steps": 100}


def test_the_slice_is_the_paper_grid():
    c = campaign_of(3, 2)
    assert [v["hopper.outlet"] for v in c.grid_values] == list(OUTLETS)
    assert all(cfg["grains"]["count"] == 5000 and cfg["numerics"]["dt"] == 5e-7 for cfg in c.configs)
    assert c.seeds == (1, 2, 3) and c.batch == 2


def test_plan_fits_the_budget(device, monkeypatch):
    p = plan(5.0, outlets=["3 d", "4 d"], scene="preset:small", changes=TINY, device=device, max_batch=2,
             probe_steps=20)
    assert p is not None and p.seeds_per_outlet >= 1 and p.s_per_step > 0 and p.batch in (1, 2)
    assert p.estimate_s <= 5.0
    more = plan(60.0, outlets=["3 d", "4 d"], scene="preset:small", changes=TINY, device=device, max_batch=2,
                probe_steps=20)
    assert more.seeds_per_outlet > p.seeds_per_outlet and more.outlets == ("3 d", "4 d")
    # a budget below one run of each outlet keeps the first outlets; below one run, nothing. With the rate
    # measured above for every batch (two probes of 20 steps can differ 2x on a busy CPU, and p's rate
    # may be a batch of 2's), 1.5 runs fit the first outlet alone
    from pyclog.results import fig5_slice

    monkeypatch.setattr(fig5_slice, "measure_batch", lambda cfg, batch, device, steps: p.s_per_step)
    one_run = p.run_steps * p.s_per_step
    fewer = plan(1.5 * one_run, outlets=["3 d", "3.5 d", "4 d"], scene="preset:small", changes=TINY, device=device,
                 max_batch=1, probe_steps=20)
    assert fewer.outlets == ("3 d",) and fewer.seeds_per_outlet == 1
    assert plan(1e-6, outlets=["3 d"], scene="preset:small", changes=TINY, device=device, max_batch=1,
                probe_steps=20) is None


def test_paper_fig5_command_fills_a_store_that_analyze_reads(tmp_path):
    store = tmp_path / "slice.h5"
    cmd = [sys.executable, str(ROOT / "scripts" / "paper-fig5"), "--out", str(store), "--scene", "preset:small",
           "--outlets", "3 d", "4 d", "--seeds", "2", "--batch", "2",
           *[a for k, v in TINY.items() for a in ("--set", f"{k}={json.dumps(v)}")]]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert first.returncode == 0, first.stderr
    summary = json.loads(first.stdout.strip().splitlines()[-1])
    assert summary["runs_written"] == 4 and summary["total"] == 4
    again = json.loads(subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT).stdout.splitlines()[-1])
    assert again["runs_written"] == 0
    out = tmp_path / "analysis"
    ran = subprocess.run([sys.executable, "-m", "pyclog.cli", "analyze", str(store), "--out", str(out), "--bootstrap", "20"],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert ran.returncode == 0, ran.stderr
    assert (out / "report.md").exists()
