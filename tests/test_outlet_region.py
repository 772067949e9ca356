"""The outlet region (pyclog.hopper.outlet_region): its two predicates, the device summary as their
twin, the protocol reading that summary, and the arch record using the same rule for over the hole."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest
from tiny_hopper import tiny

from pyclog import Scene, Simulation
from pyclog.core.constants import GRAVITY
from pyclog.core.walls import Annulus
from pyclog.hopper import protocol
from pyclog.hopper.arch import ROLE_LOAD_CARRIER, ROLE_OTHER, ROLE_OVER_HOLE, arch_roles, outlet_arch, same_arch
from pyclog.hopper.clog_criteria import Criterion
from pyclog.hopper.fill import build_scene
from pyclog.hopper.geometry import PLATE
from pyclog.hopper.outlet_region import near_outlet, over_hole, speeds, summary_is_exact, summary_parameters

R = 0.5e-3


def test_the_region_by_hand():
    D = 6 * R  # 3 d: the hole's radius is 3 R, a grain of radius R is over it at rho < 2 R
    x = np.array([[0, 0, 0.9 * D],            # above the hole, near
                  [0, 0, 1.1 * D],            # above the hole, too high to be near, still over it
                  [2.5 * R, 0, R],            # centre inside the rim by half its radius: on the rim, not over
                  [0, 1.9 * R, -0.5 * R],     # below the plane, not exited: over
                  [0.8 * D, 0.8 * D, 0.0],    # beside the outlet, 1.13 D away
                  [D, 0, 0]])                 # at exactly D: not near (strict)
    r = np.full(len(x), R)
    assert near_outlet(x, D).tolist() == [True, False, True, True, False, False]
    assert over_hole(x, r, D).tolist() == [True, True, False, True, False, False]
    # the rule is per grain: its own radius inside the rim
    assert over_hole(np.array([[2.5 * R, 0, 0]] * 2), np.array([0.4 * R, 0.6 * R]), D).tolist() == [True, False]
    assert speeds(np.array([[3.0, 4.0, 12.0]])).tolist() == [13.0]


def test_summary_parameters_are_those_of_the_predicates():
    D = 2.5e-3
    p = summary_parameters(D)
    assert set(p) <= set(inspect.signature(Simulation.replica_summary).parameters)
    assert p["reach"] == D and p["hole_radius"] == D / 2
    assert summary_is_exact("float64") and summary_is_exact("mixed") and not summary_is_exact("float32")


def test_device_summary_is_the_twin_of_the_predicates(device, precision):
    """Three replicas of the tiny hopper at D = 4 d flowing: the device's near and over-hole counts
    and its largest speed near the outlet equal the predicates' on the grains read back, bitwise in
    float64 and mixed; in float32 the device rounds in float32 (speed to 1e-6; the counts agree unless
    a grain lies within a float32 rounding of a boundary, which this state does not have)."""
    cfg = tiny(outlet="4 d")
    D = cfg["hopper"]["outlet"]
    scene = build_scene(cfg, [1, 2, 3])
    sim = Simulation(scene, device=device, precision=precision)
    sim.step(2000)
    sim.set_wall(PLATE, False)
    seen_near = seen_over = 0
    for _ in range(4):
        sim.step(400)
        got = sim.replica_summary(**summary_parameters(D))
        x, v = sim.positions(), sim.velocities()
        here_all = sim.active() & (sim.exit_steps() < 0)
        for r in range(sim.n_replicas):
            here = here_all & (scene.replica == r)
            near = near_outlet(x[here], D)
            v_max = float(np.max(speeds(v[here][near]))) if near.any() else 0.0
            assert got.outlet_grains[r] == near.sum()
            assert got.over_hole[r] == over_hole(x[here], scene.radii[here], D).sum()
            if summary_is_exact(precision):
                assert got.outlet_max_speed[r] == v_max
            else:
                assert got.outlet_max_speed[r] == pytest.approx(v_max, rel=1e-6)
            seen_near += int(near.sum())
            seen_over += int(got.over_hole[r])
    assert seen_near > 0 and seen_over > 0


class ReadCounter:
    """Counts the reads of every grain's velocity and spin (the protocol's clog tests need them only
    when the device summary cannot answer)."""

    def __init__(self, monkeypatch):
        self.reads = 0
        for name in ("velocities", "angular_velocities"):
            original = getattr(Simulation, name)

            def counted(sim, *a, _original=original, **k):
                self.reads += 1
                return _original(sim, *a, **k)

            monkeypatch.setattr(Simulation, name, counted)


def run(cfg, device, seeds=(4, 5, 6)):
    watch = {"global": Criterion.from_config(cfg, name="global", clog_energy=1e-4),
             "confirmed": Criterion.from_config(cfg, confirm_time=0.03, clog_time=0.03)}
    return protocol.run_batch(cfg, list(seeds), device=device, watch=watch)


def assert_same_results(a, b):
    for x, y in zip(a, b, strict=True):
        assert dataclasses.replace(x, wall_s=0.0) == dataclasses.replace(y, wall_s=0.0)
        assert same_arch(x.arch, y.arch) and x.watched == y.watched


@pytest.mark.parametrize("precision", ["float64", "mixed"])
def test_protocol_decides_from_the_summary_as_from_the_grains(device, precision, monkeypatch):
    """The local criterion's tests read the device summary (no grain velocities are read back at all),
    with every decision and result bitwise those of the same tests on the grains read back."""
    if not device.double_fp_config:
        pytest.skip("needs float64")
    cfg = tiny(outlet="2.5 d", discharge=0.3).with_changes({"numerics.precision": precision})
    counter = ReadCounter(monkeypatch)
    # the watched global criterion needs the grains: follow the scene's local criterion alone first
    summary_only = protocol.run_batch(cfg, [4, 5, 6], device=device)
    assert counter.reads == 0
    with_watch = run(cfg, device)
    assert counter.reads > 0
    monkeypatch.setattr(protocol, "summary_is_exact", lambda precision: False)  # every test on the grains
    on_grains = run(cfg, device)
    assert_same_results(with_watch, on_grains)
    for x, y in zip(summary_only, with_watch, strict=True):
        assert (x.end_reason, x.avalanche_size, x.end_time_s) == (y.end_reason, y.avalanche_size, y.end_time_s)
    assert {r.end_reason for r in on_grains} >= {"clogged"}


def test_float32_tests_read_the_grains(device, monkeypatch):
    """A float32 summary rounds in float32: the protocol keeps the host's float64 tests there."""
    counter = ReadCounter(monkeypatch)
    cfg = tiny(outlet="2.5 d", discharge=0.3).with_changes({"numerics.precision": "float32"})
    protocol.run_batch(cfg, [4], device=device)
    assert counter.reads > 0


def rim_scene(with_keystone: bool) -> Scene:
    """A grain resting on the rim of a 3 d hole with its centre 0.3 R inside the rim, and optionally a
    grain over the hole leaning on it (small overlaps: every contact is loaded)."""
    D = 6 * R
    squeeze = 1 - 1e-4
    rho = D / 2 - 0.3 * R
    z = np.sqrt((R * squeeze) ** 2 - (0.3 * R) ** 2)
    pos = [[rho, 0, z]] + ([[rho - 2 * R * squeeze, 0, z]] if with_keystone else [])
    walls = (Annulus(z=0.0, r_inner=D / 2, r_outer=0.01, inner_edge=True),)
    return Scene(positions=pos, radii=R, walls=walls, dt=1e-8, gravity=(0, 0, -GRAVITY))


def test_a_grain_on_the_rim_is_not_over_the_hole(device):
    """Its centre is inside the rim but less than its radius: the rim holds it, so it is no arch of its
    own (no load carrier, not over the hole); once a grain over the hole leans on it, it carries it."""
    D, d = 6 * R, 2 * R
    alone = outlet_arch(Simulation(rim_scene(False), device=device), 0, D, d)
    assert (alone["contact_wall"] >= 0).sum() == 1  # it touches the rim
    assert alone["role"].tolist() == [ROLE_OTHER] and len(alone["load_grains"]) == 0
    arch = outlet_arch(Simulation(rim_scene(True), device=device), 0, D, d)
    assert arch["role"].tolist() == [ROLE_LOAD_CARRIER, ROLE_OVER_HOLE]
    assert arch["load_grains"].tolist() == [0]


def test_arch_over_hole_is_the_criterion_s_over_hole(device):
    """A clogged tiny-hopper run: the arch record marks over the hole exactly its region grains that
    the covered test counts (load carriers aside), and arch_roles re-derives the stored roles."""
    cfg = tiny(outlet="2.5 d", discharge=0.3)
    D = cfg["hopper"]["outlet"]
    clogged = [r for r in protocol.run_batch(cfg, [4, 5], device=device) if r.clogged]
    assert clogged
    for res in clogged:
        a = res.arch
        over = over_hole(a["position"], a["radius"], D)
        load = np.isin(a["grain_id"], a["load_grains"])
        assert np.array_equal(a["role"] == ROLE_OVER_HOLE, over & ~load)
        assert over.any()
        role, load_grains = arch_roles(a, D, cfg.d)
        assert np.array_equal(role, a["role"]) and np.array_equal(load_grains, a["load_grains"])
