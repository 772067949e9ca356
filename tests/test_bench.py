"""The benchmark tools work end to end (they print figures; no figure is checked here, only the plumbing).

* `pyclog bench --scaling` on tiny beds writes its rows (JSON) and its figure (PNG); with --rounds each row
  is the fastest of that many chunks timed bed after bed, and the single beds' span is printed;
* the peer benchmark's bed is the paper hopper's: N grains, no overlap, inside the cylinder, above the
  floor, and pyclog starts from it in the hopper's walls with the plate switchable;
* the LIGGGHTS side (only where `liggghts` and `mpirun` exist) runs its --quick chain;
* the scaling bench's resting box keeps every lattice contact and rests, so its work per grain is
  known at any N: its lattice has exactly N grains, the closest to a cube.
"""

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pyclog import cli
from pyclog.hopper.fill import scene_of_grains
from pyclog.hopper.geometry import PLATE

ROOT = Path(__file__).resolve().parent.parent


def _peers():
    spec = importlib.util.spec_from_file_location("peers", ROOT / "bench" / "peers" / "liggghts_vs_pyclog.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_scaling_bench_writes_rows_and_figure(tmp_path, capsys):
    png, rows = tmp_path / "scaling.png", tmp_path / "rows.json"
    assert cli.main(["bench", "--scaling", "--precision", "float64", "--n", "27", "--n", "64", "--replicas", "1",
                     "--replicas", "3", "--seconds", "0.05", "--steps", "40", "--plot", str(png), "--save", str(rows)]) == 0
    data = json.loads(rows.read_text())
    got = {(r["n"], r["replicas"]) for r in data["rows"]}
    assert got == {(27, 1), (64, 1), (27, 3)}  # replicas of the smallest bed
    for r in data["rows"]:
        assert r["grains"] == r["n"] * r["replicas"] and 20 <= r["steps"] <= 40
        assert r["s_per_particle_step"] == pytest.approx(r["s_per_step"] / r["grains"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "s/particle-step" in capsys.readouterr().out


def test_scaling_bench_in_rounds_keeps_the_fastest_chunk(tmp_path, capsys):
    rows = tmp_path / "rows.json"
    assert cli.main(["bench", "--scaling", "--precision", "float64", "--n", "27", "--n", "64", "--replicas", "1",
                     "--replicas", "2", "--seconds", "0.06", "--steps", "60", "--rounds", "3", "--save", str(rows)]) == 0
    out = capsys.readouterr()
    data = json.loads(rows.read_text())["rows"]
    assert [(r["n"], r["replicas"]) for r in data] == [(27, 1), (64, 1), (27, 2)]
    for r in data:
        chunks = r["rounds_s_per_particle_step"]
        assert len(chunks) == 3 and all(c > 0 for c in chunks)
        assert r["s_per_particle_step"] == pytest.approx(min(chunks))  # the fastest chunk
        assert r["s_per_step"] == pytest.approx(r["s_per_particle_step"] * r["grains"])
        assert r["steps"] % 3 == 0 and 3 <= r["steps"] <= 60  # 3 equal chunks, at most --steps in all
    single = [r["s_per_particle_step"] for r in data if r["replicas"] == 1]
    assert f"spans {max(single) / min(single):.2f}x" in out.out
    assert "building and warming up N = 64 x R = 1 (2 of 3)" in out.err


def test_single_bed_span_counts_single_beds_alone():
    from pyclog.bench import single_bed_span

    rows = [{"replicas": 1, "s_per_particle_step": 2.0}, {"replicas": 1, "s_per_particle_step": 3.0},
            {"replicas": 8, "s_per_particle_step": 9.0}]
    assert single_bed_span(rows) == pytest.approx(1.5)
    assert single_bed_span(rows[:1] + rows[2:]) is None


def test_scaling_bench_refuses_bad_sizes():
    with pytest.raises(SystemExit, match="--n 2"):
        cli.main(["bench", "--scaling", "--n", "2", "--precision", "float64"])


@pytest.mark.parametrize("n", [1000, 5000])
def test_peer_bed_is_the_paper_hopper_bed(n):
    peers = _peers()
    cfg = peers.hopper_config(n)
    pos = peers.lattice_bed(cfg)
    d, r0 = cfg.d, 0.5 * cfg["hopper"]["diameter"]
    assert pos.shape == (n, 3)
    assert (np.hypot(pos[:, 0], pos[:, 1]) <= r0 - 0.5 * d).all() and (pos[:, 2] >= 0.5 * d).all()
    from scipy.spatial import cKDTree

    assert not cKDTree(pos).query_pairs(d * (1 - 1e-12))  # no two grains overlap
    scene = scene_of_grains(cfg, [(pos, np.full(n, d), np.zeros((n, 3)))] * 2)
    assert scene.n_replicas == 2 and scene.walls[PLATE].name == "plate"
    assert np.array_equal(scene.positions[:n], scene.positions[n:])


def test_peer_lanes_time_every_copy_of_the_bed(device):
    """--lanes: the copies dealt to the CPU's lanes (one engine each), stepped side by side and timed together."""
    peers = _peers()
    cfg = peers.hopper_config(1000)
    pos = peers.lattice_bed(cfg)
    bed = (pos, np.zeros_like(pos), np.zeros_like(pos))
    t = peers.time_pyclog_lanes(cfg, bed, "float64", 3, 2, steps=5, warmup=2)  # the default device, as `device`
    assert t["grains"] == 3000 and t["s_per_step"] > 0
    cpu_cores = device.type & 2 and device.max_compute_units >= 2  # CL_DEVICE_TYPE_CPU
    assert t["engines"] == (2 if cpu_cores else 1)


def test_peer_data_file_and_mesh(tmp_path):
    peers = _peers()
    cfg = peers.hopper_config(1000)
    pos = peers.lattice_bed(cfg)
    peers.write_data(tmp_path / "bed.data", cfg, pos, np.zeros_like(pos), np.zeros_like(pos))
    text = (tmp_path / "bed.data").read_text()
    assert "1000 atoms" in text and text.count("\n1000 1 ") == 1
    peers.write_annulus_stl(tmp_path / "b.stl", 1.5e-3, 7.5e-3, segments=8)
    stl = (tmp_path / "b.stl").read_text()
    assert stl.count("facet normal") == 16
    v = np.array([[float(x) for x in line.split()[1:]] for line in stl.splitlines() if line.startswith("vertex")])
    r = np.hypot(v[:, 0], v[:, 1])
    assert r.min() == pytest.approx(1.5e-3) and r.max() == pytest.approx(7.5e-3) and (v[:, 2] == 0).all()


@pytest.mark.skipif(shutil.which("liggghts") is None or shutil.which("mpirun") is None,
                    reason="liggghts and mpirun are not installed (apt-get install liggghts openmpi-bin)")
def test_peer_benchmark_quick_chain_runs(tmp_path):
    out = tmp_path / "peers.json"
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "peers" / "liggghts_vs_pyclog.py"), "--quick",
                           "--steps", "40", "--settle", "100", "--ranks", "1", "--precisions", "float64",
                           "--replicas", "2", "--json", str(out), "--workdir", str(tmp_path / "work")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = json.loads(out.read_text())["rows"]
    assert {(r["code"], r.get("replicas", 1)) for r in rows} == {("LIGGGHTS", 1), ("pyclog", 1), ("pyclog", 2)}
    assert all(r["s_per_step"] > 0 for r in rows)


@pytest.mark.slow  # a minute of CPU: CI's slow set
def test_device_check_quick_runs_every_section(tmp_path):
    """The GPU script is run rarely and by others: its --quick mode must keep working on a CPU."""
    out = tmp_path / "dc.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "device-check"), "--quick", "--out", str(out)],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(out.read_text())
    for name in ("devices", "builds", "scaling", "replicas", "agreement", "reference", "mesh", "profile"):
        assert name in report and "error" not in report[name] and "skipped" not in report[name], (name, report.get(name))
    assert all(r["ok"] for r in report["builds"]["rows"] if "skipped" not in r)
    f64 = [r for r in report["reference"]["rows"] if r["precision"] == "float64"]
    assert not f64 or f64[0]["within_1e-9_d"], report["reference"]
    mesh64 = [r for r in report["mesh"]["rows"] if r["precision"] == "float64"]
    assert not mesh64 or mesh64[0]["within_1e-9_m"], report["mesh"]
    shares = [sum(k["share"] for k in r["kernels"].values()) for r in report["profile"]["rows"] if "kernels" in r]
    assert shares and all(abs(s - 1) < 1e-3 for s in shares) and all("pair_forces" in r["kernels"]
                                                                  for r in report["profile"]["rows"] if "kernels" in r)
    agree = report["agreement"]
    if agree["self_check"]:  # one device: it must agree with itself bit for bit
        assert agree["t0"]["bitwise_equal"] and agree[f"after_{agree['steps']}_steps"]["bitwise_equal"]
    else:
        assert agree["t0"]["within_1e-10"]


def _cpu_workers():
    spec = importlib.util.spec_from_file_location("cpu_workers", ROOT / "bench" / "cpu_workers.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cpu_workers_before_layout_imports_the_other_checkout(tmp_path, monkeypatch):
    """A `before` process imports the pyclog of --before DIR, even when the bench is started from this
    checkout (a `python -c` process puts its working folder first on sys.path), and a process that
    imported another pyclog stops the bench."""
    bench = _cpu_workers()
    other = tmp_path / "other"
    shutil.copytree(ROOT / "pyclog", other / "pyclog", ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(bench, "CHILD", 'import json, pyclog\nprint(json.dumps({"pyclog": pyclog.__file__, "avalanches": []}))')
    assert bench._run_layout("small", [(1, [])], other, lanes=False, launches=False)["runs"] == 0
    assert bench._run_layout("small", [(1, [])], None, lanes=False, launches=False)["runs"] == 0  # this checkout
    monkeypatch.setattr(bench, "CHILD", f'import json\nprint(json.dumps({{"pyclog": "{ROOT}/pyclog/__init__.py", "avalanches": []}}))')
    with pytest.raises(SystemExit, match="not the pyclog of"):
        bench._run_layout("small", [(1, [])], other, lanes=False, launches=False)


@pytest.mark.parametrize("n, shape", [(1000, (10, 10, 10)), (10_000, (20, 20, 25)), (100_000, (40, 50, 50)),
                                      (12, (2, 2, 3)), (7, (1, 1, 7))])
def test_the_resting_box_lattice_holds_n_grains_closest_to_a_cube(n, shape):
    from pyclog.bench import lattice_shape

    assert lattice_shape(n) == shape


def test_the_resting_box_keeps_every_lattice_contact_and_rests():
    """A 4 x 4 x 4 box, 3000 steps: 3 (1 - 1/4) pair laws and 6/4 wall laws a grain at the start and at the
    end (no contact opened: every pair is pressed by 0.16-0.24 um, far above what the steps' ringing
    moves), no sliding, and the grains' speeds fall by orders of magnitude (the ringing of the jitter's
    uneven overlaps is damped; an expanding or rattling bed would keep or gain speed)."""
    from pyclog import Simulation
    from pyclog.bench import resting_box

    sim = Simulation(resting_box(64), precision="float64")
    laws = []
    speeds = []
    for _ in range(3):
        sim.step(1000)
        contacts = sim.contacts()
        walls = int(np.count_nonzero(contacts.wall >= 0))
        laws.append(((len(contacts) - walls) / 64, walls / 64))
        assert not contacts.slides.any()
        speeds.append(np.abs(sim.velocities()).max())
    assert laws == [(3 * (1 - 1 / 4), 6 / 4)] * 3
    assert sim.rebuilds <= 1
    assert speeds[-1] < 1e-3 * speeds[0], speeds
