"""A settled bed saved once (`pyclog fill`) and started again (`pyclog run --from-bed`, run_from_bed):
the grains kept exactly, discharges that differ by seed and repeat by seed, scenes the bed cannot
take refused by key, and runs from a bed stored as such, apart from independent fills."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from tiny_hopper import TINY, tiny

from pyclog import cli
from pyclog.errors import ParameterError, PyclogError
from pyclog.hopper.bed import Bed, fill_bed, run_from_bed
from pyclog.results.store import read_runs


@pytest.fixture(scope="module")
def bed(device, tmp_path_factory):
    path = tmp_path_factory.mktemp("bed") / "bed.h5"
    b = fill_bed(tiny(discharge=0.15), seed=4, device=device)
    b.save(path)
    return b, path


def test_a_bed_is_saved_and_read_back_exactly(bed):
    b, path = bed
    back = Bed.load(path)
    assert b.settled and b.time_s > 0 and back.digest == b.digest and back.seed == 4
    for name in ("positions", "diameters", "velocities", "angular_velocities"):
        np.testing.assert_array_equal(getattr(back, name), getattr(b, name))
    assert len(b.diameters) == 150 and np.all(b.positions[:, 2] > 0)  # at rest above the plate
    with h5py.File(path, "r+") as f:  # one flipped value: refused, never read as a bed
        f["positions"][0, 0] += 1e-9
    with pytest.raises(PyclogError, match="damaged"):
        Bed.load(path)
    b.save(path)


def test_runs_from_a_bed_differ_by_seed_and_repeat_by_seed(bed, device):
    b, _ = bed
    cfg = tiny(discharge=0.15)
    r1, r2 = run_from_bed(cfg, b, [1, 2], device=device)
    (again,) = run_from_bed(cfg, b, [1], device=device)
    assert r1.open_time_s < 0.01 and r1.settled  # the bed is at rest: the plate opens at once
    assert again.exit_times_s == r1.exit_times_s  # the same seed, the same discharge
    assert r1.exit_times_s != r2.exit_times_s  # another seed's jitter, another discharge


def test_a_scene_the_bed_cannot_take_is_refused_by_key(bed, device):
    b, _ = bed
    for key, value in (("hopper.diameter", "7 d"), ("grains.count", 149), ("hopper.angle", 30.0)):
        with pytest.raises(ParameterError, match=key.replace(".", r"\.")):
            run_from_bed(tiny(discharge=0.15).with_changes({key: value}), b, [1], device=device)


def test_runs_from_a_bed_are_stored_apart_from_independent_fills(bed, tmp_path, device):
    _, path = bed
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.15, open_plate="true"))
    out = tmp_path / "runs.h5"
    assert cli.main(["run", "--from-bed", str(path), "--out", str(out), "--quiet", "--yes"]) == 0
    assert cli.main(["run", str(scene), "--set", "protocol.min_fill_time=0", "--out", str(out), "--quiet", "--yes"]) == 0
    runs = read_runs(out)
    assert [r["seed"] for r in runs] == [1, 1] and runs[0]["run_id"] != runs[1]["run_id"]
    from_bed, fill = runs
    assert from_bed["grid.from_bed"] == Bed.load(path).digest and from_bed["grid.bed_seed"] == 4
    assert "grid.from_bed" not in fill
    assert from_bed["worker"] and ":" in from_bed["worker"]  # host:pid
