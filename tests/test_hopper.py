"""The hopper experiment end to end on a tiny soft scene (issue 3).

A 150-grain hopper of 6 d with 7 MPa grains runs in a few seconds on PoCL; the physics is that of the
paper except for size and stiffness. Runs are shared between tests through module-scoped fixtures.
"""

import math

import numpy as np
import pytest
from tiny_hopper import tiny

from pyclog.errors import ParameterError
from pyclog.hopper import presets
from pyclog.hopper.arch import same_arch
from pyclog.hopper.fill import build_scene
from pyclog.hopper.geometry import PLATE, fill_region, walls
from pyclog.hopper.protocol import run_batch


@pytest.fixture(scope="module")
def flat_runs(device):
    cfg = tiny()
    return cfg, run_batch(cfg, [11, 12], device=device)


def test_small_hopper_fills_opens_and_ends(flat_runs):
    cfg, results = flat_runs
    for r in results:
        assert r.end_reason in ("clogged", "max_discharge_time", "drained", "emptied")
        assert r.open_time_s >= 0.08 - 1e-12
        assert r.exited + r.remaining == 150  # every grain is either out or still in the hopper
        assert all(t >= 0 for t in r.exit_times_s)
        assert r.open_time_s + (r.exit_times_s[-1] if r.exit_times_s else 0.0) <= r.end_time_s + 1e-12
        if r.clogged:  # a clog is declared after protocol.clog_time without an exit
            assert r.end_time_s - r.open_time_s - r.clog_time_s >= cfg["protocol"]["clog_time"] - 1e-9


def test_same_seed_same_result(device, flat_runs):
    cfg, results = flat_runs
    again = run_batch(cfg, [11], device=device)[0]
    first = results[0]
    assert again.avalanche_size == first.avalanche_size
    assert again.exit_times_s == first.exit_times_s
    assert again.steps == first.steps
    assert same_arch(again.arch, first.arch)  # RunResult == leaves the arrays out: compared here, bitwise


def test_replica_in_a_batch_equals_the_run_alone(device, flat_runs):
    """Replicas share buffers but never interact: seed 12 second in a batch = seed 12 alone."""
    cfg, results = flat_runs
    alone = run_batch(cfg, [12], device=device)[0]
    assert alone.avalanche_size == results[1].avalanche_size
    assert alone.exit_times_s == results[1].exit_times_s


def test_closed_plate_nothing_exits(device):
    cfg = tiny(open_plate="false", discharge=0.1)
    r = run_batch(cfg, [3], device=device)[0]
    assert r.avalanche_size == 0 and r.exit_times_s == []
    assert r.censored and not r.clogged and r.end_reason == "plate_closed"
    assert r.remaining == 150 and r.conservation_ok


def test_large_outlet_never_clogs(device):
    """D = 10 d in a 12 d hopper: it drains (a few grains stay on the ledge) or empties; censored, never a clog."""
    cfg = tiny(discharge=1.0).with_changes({"hopper.diameter": "12 d", "hopper.outlet": "10 d"})
    r = run_batch(cfg, [4], device=device)[0]
    assert not r.clogged and r.censored
    assert r.end_reason in ("emptied", "drained", "max_discharge_time")
    assert r.avalanche_size > 100  # one ring of grains (~35) may stay on the 1 d ledge
    assert r.exited + r.remaining == 150


def test_conical_hopper_runs(device):
    cfg = tiny(angle=45.0, discharge=0.3)
    r = run_batch(cfg, [5], device=device)[0]
    assert r.exited + r.remaining == 150 and r.theta_deg == 45.0


def test_fill_is_random_without_overlap_and_seeded():
    cfg = tiny()
    s1, s2, s1b = build_scene(cfg, [1]), build_scene(cfg, [2]), build_scene(cfg, [1])
    assert np.array_equal(s1.positions, s1b.positions) and np.array_equal(s1.velocities, s1b.velocities)
    assert not np.array_equal(s1.positions, s2.positions)
    from scipy.spatial.distance import pdist

    assert pdist(s1.positions).min() >= 2 * s1.radii.min() - 1e-12
    z0, z1, radius = fill_region(cfg)
    assert np.all(np.hypot(s1.positions[:, 0], s1.positions[:, 1]) <= radius + 1e-12)
    assert np.all((s1.positions[:, 2] >= z0) & (s1.positions[:, 2] <= z1))
    speeds = np.linalg.norm(s1.velocities, axis=1)
    assert speeds.max() <= cfg["protocol"]["fill_speed"] + 1e-12


def test_hopper_walls_and_edges():
    flat = walls(tiny())
    assert [w.name for w in flat] == ["plate", "bottom", "cylinder"]
    assert flat[1].guard == PLATE and flat[1].inner_edge and not flat[1].outer_edge
    cone = walls(tiny(angle=60.0))
    assert cone[1].kind == "cone" and math.isclose(cone[1].angle_deg, 60.0)
    assert math.isclose(cone[2].z_low, cone[1].z_high)


@pytest.mark.parametrize("name", presets.names())
def test_presets_load_and_validate(name):
    cfg = presets.get(name)
    c = presets.cost(cfg)
    assert c["steps"] > 0
    if name.startswith("paper"):
        m = cfg["material"]
        assert (m["density"], m["young"], m["poisson"], m["friction"], m["restitution"]) == (2500.0, 70e9, 0.25, 0.2, 0.8)
        assert cfg["numerics"]["dt"] == 5e-7 and cfg["numerics"]["precision"] == "float64"
        assert math.isclose(cfg["hopper"]["diameter"], 15e-3)
        assert math.isclose(c["steps"], 1.2e7)


def test_paper_presets_cover_table_1():
    names = presets.names()
    for D in ("3", "3.25", "3.5", "3.75", "4"):
        assert f"paper-flat-D{D}" in names
    for a in (15, 30, 45, 60, 75, 77, 80, 85):
        assert f"paper-cone-{a}" in names
    assert presets.get("paper-large-77")["grains"]["count"] == 40000


@pytest.mark.parametrize("change, field", [
    ({"hopper.colour": "red"}, "hopper.colour"),
    ({"hoper.outlet": "3 d"}, "hoper"),
    ({"hopper.outlet": "3 q"}, "hopper.outlet"),
    ({"hopper.outlet": "3"}, "hopper.outlet"),
    ({"hopper.outlet": "6 d"}, "hopper.outlet"),
    ({"hopper.outlet": "7 d"}, "hopper.outlet"),
    ({"hopper.angle": 90.0}, "hopper.angle"),
    ({"hopper.angle": -5.0}, "hopper.angle"),
    ({"grains.count": 3000, "hopper.height": "10 d"}, "grains.count"),
    ({"numerics.dt": 1e-3}, "numerics.dt"),
    ({"numerics.dt_rayleigh": 1.5}, "numerics.dt_rayleigh"),
    ({"material.restitution": 1.5}, "material.restitution"),
    ({"material.poisson": 0.5}, "material.poisson"),
    ({"grains.diameter": "1 d"}, "grains.diameter"),
    ({"protocol.clog_time": "long"}, "protocol.clog_time"),
    ({"numerics.precision": "float16"}, "numerics.precision"),
])
def test_bad_scenes_are_refused_naming_the_field(change, field):
    with pytest.raises(ParameterError) as info:
        tiny().with_changes(change)
    assert field in str(info.value)


def test_large_dt_allowed_when_insisting():
    cfg = tiny().with_changes({"numerics.dt_rayleigh": 1.5, "numerics.allow_large_dt": True})
    assert cfg["numerics"]["dt_rayleigh"] == 1.5


def test_lengths_accept_units():
    cfg = tiny().with_changes({"hopper.outlet": "3.2 mm", "hopper.diameter": 0.006})
    assert math.isclose(cfg["hopper"]["outlet"], 3.2e-3) and math.isclose(cfg["hopper"]["diameter"], 6e-3)
    assert math.isclose(tiny()["hopper"]["outlet"], 3e-3)
