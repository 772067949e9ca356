"""Results store and the `pyclog` command (issue 3)."""

import json
import os

import h5py
import numpy as np
import pytest
from tiny_hopper import TINY, tiny

from pyclog import cli
from pyclog.core.model_id import model_identity
from pyclog.hopper.protocol import RunResult
from pyclog.results.store import read_runs, write_runs


def _result(seed, s=3):
    return RunResult(seed=seed, avalanche_size=s, clogged=True, censored=False, end_reason="clogged",
                     clog_time_s=0.1, open_time_s=0.2, settled=True, end_time_s=0.5,
                     exit_times_s=list(np.linspace(0, 0.1, s)), n_grains=150, exited=s, remaining=150 - s,
                     model=model_identity(tiny()))


def test_store_roundtrip_and_replace(tmp_path):
    cfg = tiny()
    path = tmp_path / "r.h5"
    write_runs(path, cfg, [_result(1), _result(2, 5)])
    write_runs(path, cfg, [_result(2, 7)], on_existing="replace")  # same run id: replaced, not duplicated
    runs = sorted(read_runs(path), key=lambda r: r["seed"])
    assert [r["seed"] for r in runs] == [1, 2]
    assert runs[1]["avalanche_size"] == 7 and len(runs[1]["exit_times_s"]) == 7
    assert runs[0]["scene.hopper.outlet"] == pytest.approx(3e-3)
    assert "[hopper]" in runs[0]["scene_toml"]
    assert not (tmp_path / "r.h5.tmp").exists()


def test_incomplete_run_of_a_legacy_store_is_not_read(tmp_path):
    from test_store import _legacy_run_store

    path = tmp_path / "r.h5"
    _legacy_run_store(path, [_result(1)])
    with h5py.File(path, "a") as f:
        g = f["runs"].create_group("half-written")
        g.attrs["seed"] = 9  # no "complete" attribute: a crash mid-write
    assert [r["seed"] for r in read_runs(path)] == [1]


def test_cli_run_json_and_store(tmp_path, capsys, device):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true"))
    out = tmp_path / "runs.h5"
    code = cli.main(["run", str(scene), "--json", "--quiet", "--out", str(out), "--seed", "21"])
    assert code == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    rec = json.loads(line)
    for key in ("seed", "avalanche_size", "clogged", "censored", "clog_time_s", "n_grains", "outlet_d",
                "theta_deg", "precision", "device", "wall_s"):
        assert key in rec
    assert rec["seed"] == 21 and rec["n_grains"] == 150 and rec["outlet_d"] == pytest.approx(3.0)
    runs = read_runs(out)
    assert len(runs) == 1 and runs[0]["avalanche_size"] == rec["avalanche_size"]


def test_cli_bad_scene_fails_before_work_and_keeps_the_store(tmp_path, capsys):
    out = tmp_path / "runs.h5"
    write_runs(out, tiny(), [_result(1)])
    before = out.read_bytes()
    scene = tmp_path / "bad.toml"
    scene.write_text(TINY.format(outlet="9 d", angle=0.0, discharge=0.3, open_plate="true"))
    code = cli.main(["run", str(scene), "--quiet", "--out", str(out)])
    assert code == 2
    assert "hopper.outlet" in capsys.readouterr().err
    assert out.read_bytes() == before


def test_cli_presets_and_devices(capsys):
    assert cli.main(["presets"]) == 0
    text = capsys.readouterr().out
    assert "paper-flat-D3.25" in text and "paper-large-80" in text
    assert cli.main(["devices"]) == 0
    assert "fp64" in capsys.readouterr().out


def test_cli_snapshots_and_picture(tmp_path, device):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.2, open_plate="true"))
    snaps = tmp_path / "snaps"
    assert cli.main(["run", str(scene), "--quiet", "--out", "", "--snapshots", str(snaps),
                     "--set", "output.snapshot_every=5000"]) == 0
    files = sorted(os.listdir(snaps / "seed1"))
    # VTK XML PolyData (.vtp) with .pvd time series (tests/test_snapshots.py reads them back)
    assert "grains_at_opening.vtp" in files and "outlet.png" in files and "grains.pvd" in files
    assert any(f.startswith("grains_0") for f in files)
    head = (snaps / "seed1" / "grains_at_opening.vtp").read_bytes()[:200]
    assert head.startswith(b'<VTKFile type="PolyData"') and b'compressor="vtkZLibDataCompressor"' in head  # VTK's writer
