"""The clog, drain and censoring criteria (pyclog.hopper.clog_criteria) on constructed states, and in run_batch.

The states are built as arrays: 1 mm grains (R = 0.5 mm, m = 1.309e-6 kg at 2500 kg/m^3), outlet
D = 3 mm at the origin. Speeds are chosen a factor 5 or more away from the thresholds, so that no
test sits on a boundary; where a test is about the boundary it computes the threshold itself.
"""

import math

import numpy as np
import pytest
from tiny_hopper import tiny

from pyclog.core.constants import GRAVITY
from pyclog.errors import ParameterError
from pyclog.hopper import config
from pyclog.hopper.clog_criteria import ClogWatch, Criterion, Grains, classify, mean_kinetic_energy
from pyclog.hopper.protocol import run_batch

D_GRAIN, R = 1e-3, 0.5e-3
MASS = 2500 * math.pi / 6 * D_GRAIN**3
OUTLET = 3e-3


def crit(name, **kw):
    base = dict(name=name, clog_time=0.1, rest_speed=0.01, clog_energy=1e-3, outlet_diameter=OUTLET,
                grain_diameter=D_GRAIN, grain_mass=MASS)
    base.update(kw)
    return Criterion(**base)


def grains(x, v, w=None):
    x = np.asarray(x, float).reshape(-1, 3)
    v = np.broadcast_to(np.asarray(v, float), x.shape).copy()
    n = len(x)
    return Grains(x, v, np.full(n, R), np.full(n, MASS), None if w is None else np.broadcast_to(w, x.shape).copy())


def arch():
    """Three grains bridging the hole at z = R: the middle one centred on the axis (over the hole), two on the rim."""
    return [[-1.0e-3, 0, R], [0, 0, R + 0.2e-3], [1.0e-3, 0, R]]


def bed(n=60, z0=6e-3):
    """A column of grains well above the outlet (every centre farther than D from it)."""
    rng = np.random.default_rng(3)
    xy = rng.uniform(-2e-3, 2e-3, (n, 2))
    return np.column_stack([xy, z0 + np.arange(n) * 0.3e-3])


def test_jammed_arch_under_a_moving_bed():
    """An arch at rest over the hole while the bed above still moves at 5 cm/s: a clog for the local
    test (it looks within D of the outlet only), not yet one for the global test (the bed's mean
    kinetic energy, ~1.6e-9 J per grain, is far above 1e-3 m g d = 1.3e-11 J)."""
    x = np.vstack([arch(), bed()])
    v = np.zeros_like(x)
    v[3:, 2] = -0.05
    g = grains(x, v)
    assert classify(crit("local"), 0.2, g) == "clogged"
    assert classify(crit("global"), 0.2, g) is None
    assert mean_kinetic_energy(g) > 100 * crit("global").energy_threshold
    # once the bed has stopped too, both call it a clog
    g.velocities[:] = 0.0
    assert classify(crit("global"), 0.2, g) == "clogged"


def test_drained_bed_with_grains_on_the_rim_is_censored_under_every_criterion():
    """A stagnant ring: grains at rest on the floor with centres on the rim (rho = D/2) and beyond;
    none is more than its radius inside the rim, so nothing spans the hole: drained, never clogged."""
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = [[rho * math.cos(a), rho * math.sin(a), R] for rho in (0.5 * OUTLET, 0.5 * OUTLET + 1.0e-3) for a in ang]
    g = grains(ring, 0.0)
    for name in ("local", "global"):
        assert classify(crit(name), 0.2, g) == "drained"
    # one grain just inside the bound (centre R - 1 um inside the rim... i.e. rho < D/2 - R) covers the hole
    g2 = grains(ring + [[0.5 * OUTLET - R - 1e-6, 0, R]], 0.0)
    for name in ("local", "global"):
        assert classify(crit(name), 0.2, g2) == "clogged"
    # an empty hopper that stopped: drained too (nothing spans the hole)
    assert classify(crit("local"), 0.2, grains(np.zeros((0, 3)), 0.0)) == "drained"


def test_quiet_time_and_rest_thresholds():
    g = grains(arch(), [0, 0, 0.002])  # 2 mm/s, 5x below rest_speed
    c = crit("local")
    assert classify(c, 0.099, g) is None  # not yet quiet for clog_time
    assert classify(c, 0.1, g) == "clogged"
    assert classify(crit("local", rest_speed=0.001), 0.1, g) is None
    # global: the threshold is on the mean over the replica; rotation counts (I = 2/5 m R^2)
    e = 0.5 * MASS * 0.002**2
    w = 0.002 / R  # a spin whose energy is 2/5 of that translation
    gw = grains(arch(), [0, 0, 0.002], [0, w, 0])
    assert math.isclose(mean_kinetic_energy(gw), e * 1.4, rel_tol=1e-12)
    cg = crit("global", clog_energy=1.2 * e / (MASS * GRAVITY * D_GRAIN))  # between 1.0 e and 1.4 e
    assert classify(cg, 0.1, grains(arch(), [0, 0, 0.002])) == "clogged"
    assert classify(cg, 0.1, gw) is None


def test_transient_arrest_that_restarts():
    """Confirmation: the flow stops (a candidate at t = 0.31 s), a grain exits at 0.33 s (restart: the
    candidate is dropped), the outlet stops again and stays stopped: confirmed at the second stop plus
    confirm_time, with the size counted then and one restart. Without confirmation the first stop ends it."""
    at_rest = grains(arch(), 0.0)
    c = crit("local", confirm_time=0.1)
    w = ClogWatch(c, t_open=0.0)
    plain = ClogWatch(crit("local"), t_open=0.0)
    timeline = [(0.10, 5), (0.20, 7)] + [(0.31, 7)] + [(0.33, 8)] + [(0.35 + 0.01 * k, 8) for k in range(30)]
    for t, count in timeline:
        for watch in (w, plain):
            watch.exits(t, count)
            watch.poll(t, at_rest if watch.needs_grains(t) else None)
    assert plain.decision.reason == "clogged" and plain.decision.avalanche_size == 7
    assert math.isclose(plain.decision.time_s, 0.31) and plain.decision.restarts == 0
    d = w.decision
    assert d.reason == "clogged" and d.avalanche_size == 8 and d.restarts == 1
    # quiet for clog_time after the exit at 0.33 s: detected at the first check at or after 0.43 s (0.43
    # or 0.44 with rounding of the check times), confirmed at the first check confirm_time later
    assert 0.43 - 1e-9 <= d.detected_s <= 0.44 + 1e-9
    assert d.detected_s + 0.1 - 1e-9 <= d.time_s <= d.detected_s + 0.11 + 1e-9


def test_watch_ends_for_outside_reasons():
    w = ClogWatch(crit("global"), 0.0)
    w.exits(0.5, 3)
    assert w.end(1.0, "max_discharge_time").reason == "max_discharge_time"
    assert w.decision.avalanche_size == 3 and not w.decision.clogged


def test_scene_settings_validated_and_left_out_at_default():
    cfg = tiny()
    text = cfg.to_toml()
    for key in ("clog_criterion", "clog_energy", "confirm_time"):
        assert key not in text  # the digests of scenes stored before these keys existed stay the same
    g = cfg.with_changes({"protocol.clog_criterion": "global", "protocol.confirm_time": 0.05})
    assert 'clog_criterion = "global"' in g.to_toml() and "confirm_time = 0.05" in g.to_toml()
    assert config.load(g.to_toml(), is_text=True).values == g.values
    c = Criterion.from_config(g)
    assert c.name == "global" and c.confirm_time == 0.05 and math.isclose(c.grain_mass, MASS, rel_tol=1e-12)
    for change, field in (({"protocol.clog_criterion": "arch"}, "protocol.clog_criterion"),
                          ({"protocol.clog_energy": 0.0}, "protocol.clog_energy"),
                          ({"protocol.confirm_time": -1.0}, "protocol.confirm_time")):
        with pytest.raises(ParameterError, match=field.replace(".", r"\.")):
            cfg.with_changes(change)


@pytest.fixture(scope="module")
def watched_runs(device):
    cfg = tiny()
    watch = {"same": Criterion.from_config(cfg), "global": Criterion.from_config(cfg, name="global"),
             "confirmed": Criterion.from_config(cfg, confirm_time=0.05)}
    return cfg, run_batch(cfg, [11, 12], device=device, watch=watch), run_batch(cfg, [11, 12], device=device)


def test_watched_criteria_do_not_change_the_run(watched_runs):
    """Extra criteria only observe: the scene criterion's results are bitwise those of a plain run, and
    a watched copy of the scene criterion decides exactly as the run did."""
    cfg, watched, plain = watched_runs
    for a, b in zip(watched, plain, strict=True):
        assert (a.avalanche_size, a.end_reason, a.exit_times_s, a.steps) == (b.avalanche_size, b.end_reason,
                                                                           b.exit_times_s, b.steps)
        same = a.watched["same"]
        assert (same.reason, same.avalanche_size) == (a.end_reason, a.avalanche_size)
        assert math.isclose(same.time_s, a.end_time_s)
        for name in ("global", "confirmed"):
            dec = a.watched[name]
            assert dec.reason in ("clogged", "drained", "emptied", "max_discharge_time")
            # a later or equal decision on the same trajectory: never fewer exits
            assert dec.avalanche_size >= (a.avalanche_size if name == "confirmed" else 0)


def test_run_batch_with_confirmation(device, watched_runs):
    """A confirmed run either repeats the plain run's first stop (no restart: same s, ended about
    confirm_time later, to within one protocol check) or went on past it (restarts > 0, s no smaller)."""
    cfg, _, plain = watched_runs
    conf = run_batch(cfg.with_changes({"protocol.confirm_time": 0.05}), [11, 12], device=device)
    poll = cfg["numerics"]["poll_steps"] * (plain[0].end_time_s / plain[0].steps)
    for c, p in zip(conf, plain, strict=True):
        assert c.exited + c.remaining == 150
        if p.end_reason in ("clogged", "drained") and c.restarts == 0:
            assert (c.avalanche_size, c.end_reason) == (p.avalanche_size, p.end_reason)
            assert abs(c.end_time_s - p.end_time_s - 0.05) <= poll * 1.01
        else:
            assert c.avalanche_size >= p.avalanche_size
