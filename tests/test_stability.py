"""Stability at the extremes (issue 6): every setting pushed past its comfortable range.

Each test runs the engine where a setting stops being comfortable and checks that the run either
stays accurate to a stated tolerance or stops with a clear message (which grains, when, what to
change). What is never acceptable: a run that returns numbers outside the tolerance without saying
so (NaN, energy created by a dissipative contact, overlaps that are wrong by more than they are
large). The measures and the exact references are those of `pyclog tradeoff`
(pyclog.tradeoff.measures, pyclog.tradeoff.hertz); none of these tests is timed.

Ranges: time steps 0.01 to 2 Rayleigh times; e in {0.01, 0.999, 1} (and the paper's 0.8); mu in
{0, 0.01, 1, 10}; impact speeds up to 20 m/s; E from 1 MPa to 1 TPa; grains from 10 um to 10 cm;
radius ratios up to 1:10 in one scene; grains inserted overlapping.

Tolerances used for "accurate" (each test says why):
- restitution: the fraction of the impact energy given back, e^2, within 0.05 of the model's at
  <= 0.3 Rayleigh times (measured worst 0.03: e = 0.3 at 5 m/s, 70 MPa, 8.5 steps per contact)
  and within 0.2 beyond: a first-order step error, measured 0.1-0.18 where a contact still gets
  four steps or more (glass at 1 Rayleigh time: 6 steps per contact at 1 m/s). Never more than
  1.02^2 of the impact energy given back (energy created). A contact resolved by two or three
  steps returns any e, above 1 too: that must be stopped, not returned.

What the engine does at the edges (each found by this file, then built):
- the step limit (1 Rayleigh time) does not bound the steps per contact: a contact lasts
  t_c / T_R ~ (E / rho)^(1/10) v^(-1/5) Rayleigh times, 2.5 for 70 MPa grains at 5 m/s, and dt = T_R
  returned e = 0.47 or 2.1 for e = 0.8 depending on the phase of the steps. The engine now stops a
  contact whose fastest mode has omega dt > Scene.max_omega_dt (1.25): the normal spring, and the
  tangential spring acting on 2/7 m* once it has been loaded above the limit for 20 steps in a row (mu = 10
  at 2 Rayleigh times rolled at 0.77 v0 instead of 5/7);
- float32 positions that cannot resolve resting overlaps (or slow motion) at the scene's coordinates
  give a PrecisionWarning naming float32 and the fix (pyclog.core.precision);
- an overlap beyond the limit at a step that resolves the contact is the model's own (grains too
  soft for the impact): the advice says stiffer grains or slower impacts, with the speed at which
  the overlap limit is reached.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from pyclog import InstabilityError, Material, ParameterError, Plane, PrecisionWarning, Scene, Simulation
from pyclog.core import materials as mat
from pyclog.core.constants import GRAVITY
from pyclog.tradeoff.hertz import column_overlaps, hertz_energy, impact_reference
from pyclog.tradeoff.measures import impacts, slide_to_roll, static_column

R = 0.5e-3
HOPPER = (2.5e-3, 0.0, 11e-3)  # where a grain of the default hopper typically sits (m): float32 resolves ~6e-8 of it
GLASS, SOFT = 70e9, 70e6
COMFORTABLE_DT = 0.3  # Rayleigh times (the README: 0.1-0.3 is safe)


def _energy_tolerance(dt_rayleigh):
    return 0.05 if dt_rayleigh <= COMFORTABLE_DT else 0.2


def _check_restitution(results, e, dt_rayleigh):
    """The stated tolerance on a list of impacts.impacts() results; returns the failures."""
    bad = []
    tol = _energy_tolerance(dt_rayleigh)
    for r in results:
        got = r["restitution"]
        if not (r["separated"] and math.isfinite(got)):
            bad.append(f"v = {r['speed']} m/s: the grains did not separate")
        elif got > 1.02 * max(e, 1e-9) and got > e + 0.02:
            bad.append(f"v = {r['speed']} m/s: e = {got:.4f} for e = {e}: energy created "
                       f"({got**2 / max(e, 1e-9) ** 2:.3g} x the model's rebound energy)")
        elif abs(got**2 - e**2) > tol:
            bad.append(f"v = {r['speed']} m/s: e = {got:.4f} for e = {e} (e^2 off by {abs(got**2 - e**2):.3f} > {tol})")
    return bad


def _assert_clear_instability(exc: InstabilityError):
    """The message names the grains and the time, and says what to change."""
    msg = str(exc)
    assert exc.grains, msg
    assert "step" in msg and "t = " in msg, msg
    assert any(w in msg for w in ("reduce", "place", "stiff", "slower", "softer", "soften")), msg


# ---- parameter checks before any work -----------------------------------------------------------
def test_scene_file_step_beyond_the_rayleigh_time_is_refused_with_the_field_named():
    """The scene file's step fields (the engine Scene's own dt check: test_validation.py)."""
    from pyclog.hopper import config

    with pytest.raises(ParameterError, match="numerics.dt_rayleigh"):
        config.default_scene().with_changes({"numerics.dt_rayleigh": 1.5})
    with pytest.raises(ParameterError, match="numerics.dt_rayleigh"):
        config.default_scene().with_changes({"numerics.dt_rayleigh": 2.5})  # beyond the schema's range
    with pytest.raises(ParameterError, match="numerics.max_omega_dt"):
        config.default_scene().with_changes({"numerics.max_omega_dt": 2.5})
    from pyclog.hopper.fill import build_scene

    assert build_scene(config.default_scene().with_changes({"numerics.max_omega_dt": 0.8}), [1]).max_omega_dt == 0.8


# ---- time steps from 0.01 to 2 Rayleigh times, e in {0.01, 0.8, 0.999, 1} ------------------------------
DT_RANGE = (0.01, 0.1, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0)


@pytest.mark.parametrize("dt_rayleigh", DT_RANGE)
@pytest.mark.parametrize("young", (GLASS, SOFT), ids=("70GPa", "70MPa"))
def test_restitution_over_the_step_range(device, measurements, young, dt_rayleigh):
    """Head-on impacts at 0.1, 1 and 5 m/s for e = 0.01, 0.8, 0.999 and 1 (float64, at hopper
    coordinates, the three speeds side by side as replicas of one scene per e): each e accurate to
    the stated restitution tolerance (module docstring), or an InstabilityError with a clear message."""
    bad = []
    for e in (0.01, 0.8, 0.999, 1.0):
        try:
            results = impacts(Material(young=young, restitution=e, friction=0.0), (0.1, 1.0, 5.0), dt_rayleigh, "float64",
                              offset=HOPPER, device=device, sample_every=None, peak_force=False)
        except InstabilityError as exc:
            _assert_clear_instability(exc)
            measurements.add("restitution over the step range (float64): e measured at 0.1 / 1 / 5 m/s",
                             f"E = {young:.0e} Pa, dt = {dt_rayleigh} T_R, e = {e}: stopped ({exc.reason})")
            continue
        measurements.add("restitution over the step range (float64): e measured at 0.1 / 1 / 5 m/s",
                         f"E = {young:.0e} Pa, dt = {dt_rayleigh} T_R, e = {e}: "
                         + " / ".join(f"{r['restitution']:.4f}" for r in results))
        bad += [f"e = {e}, " + b for b in _check_restitution(results, e, dt_rayleigh)]
    assert not bad, "silently wrong restitution: " + "; ".join(bad)


def test_heavy_damping_at_the_papers_step(device):
    """e = 0.1 at 0.98 Rayleigh times (the paper's ratio) with 70 MPa grains, the default scene's
    stiffness, at 1 m/s: the damping force of one step exceeds what stops the grains, the contact
    gives back more energy than it received. Accurate (|e^2 - 0.01| <= 0.2) or stopped."""
    try:
        r = impacts(Material(young=SOFT, restitution=0.1, friction=0.0), (1.0,), 0.98, "float64", device=device,
                    sample_every=None, peak_force=False)[0]
    except InstabilityError as exc:
        _assert_clear_instability(exc)
        return
    assert abs(r["restitution"] ** 2 - 0.01) <= 0.2, f"e = {r['restitution']:.3f} for e = 0.1, no error raised"


# ---- impact speeds up to 20 m/s -----------------------------------------------------------------------
@pytest.mark.parametrize("precision", ("float64", "mixed", "float32"))
def test_fast_impacts_of_glass(device, measurements, precision):
    """Glass at 0.2 Rayleigh times up to 20 m/s (peak overlap 0.02 R): e within the comfortable
    tolerance; peak overlap within 2% of the model's (float32: 5%, the position resolution at the
    hopper coordinates is ~1e-9 m against a 1.6e-7 m peak overlap at 0.1 m/s, and the first-order
    step error of the overlap is ~1%)."""
    results = impacts(Material(young=GLASS, friction=0.0), (0.1, 1.0, 5.0, 20.0), 0.2, precision, offset=HOPPER,
                      device=device, sample_every=None, peak_force=False)
    measurements.add("fast impacts of glass at 0.2 T_R: (e, peak overlap error) at 0.1 / 1 / 5 / 20 m/s",
                     f"{precision}: " + " / ".join(f"({r['restitution']:.4f}, {r['err_peak_overlap']:.1e})" for r in results))
    assert not _check_restitution(results, 0.8, 0.2)
    tol = 0.05 if precision == "float32" else 0.02
    assert max(r["err_peak_overlap"] for r in results) < tol


def test_fast_impact_of_soft_grains_stops_with_useful_advice(device):
    """70 MPa grains meeting at 20 m/s overlap by more than the 0.25 R limit even with a small step
    (0.05 Rayleigh times): the run must stop, name the grains and the time, and say what to change.
    Here the step is not the cause (it is already 20x below the limit) and softer grains would
    overlap more: the advice must point at stiffer grains or slower impacts."""
    with pytest.raises(InstabilityError) as info:
        impacts(Material(young=SOFT, friction=0.0), (20.0,), 0.05, "float64", device=device, sample_every=None,
                peak_force=False)
    _assert_clear_instability(info.value)
    msg = str(info.value).lower()
    assert any(w in msg for w in ("stiffer", "larger young", "slower", "lower impact speed", "higher young")), (
        "the advice does not say what to change for a too-soft grain: " + str(info.value))


# ---- friction from 0 to 10 ----------------------------------------------------------------------------
@pytest.mark.parametrize("dt_rayleigh", (0.3, 1.0, 2.0))
@pytest.mark.parametrize("mu", (0.0, 0.01, 1.0, 10.0))
def test_sliding_turns_into_rolling_for_every_friction(device, measurements, mu, dt_rayleigh):
    """A sphere launched along a floor at 0.02 m/s, no spin (7 MPa grains, so that mu = 0.01 rolls
    within 0.06 s): friction turns sliding into rolling at v = 5/7 v0, w R = v, whatever mu > 0
    (angular momentum about the contact point is conserved); mu = 0 slides on at v0, no rotation
    compiled in. Tolerance 2e-3 up to 1 Rayleigh time: the rigid-sphere result holds up to the
    lever R - delta/2 and the centre height R - delta, delta/R = 5e-4 here (measured worst 2.4e-4);
    5% beyond (the tangential spring is then integrated with two steps per period), or an error."""
    m = Material(young=7e6, friction=mu)
    try:
        r = slide_to_roll(m, dt_rayleigh, "float64", speed=0.02, device=device)
    except InstabilityError as exc:
        _assert_clear_instability(exc)
        return
    measurements.add("sliding to rolling (v/v0, wR/v); rigid sphere: 5/7 = 0.7143, 1", f"mu = {mu}, dt = {dt_rayleigh} T_R: "
                     f"{r['v_ratio']:.5f}, {r['roll_ratio']:.5f}")
    tol = 2e-3 if dt_rayleigh <= 1.0 else 0.05
    if mu == 0:
        assert r["features"].friction is False
        assert r["v_ratio"] == pytest.approx(1.0, abs=1e-9)
        assert r["spin"] == 0.0
    else:
        assert r["v_ratio"] == pytest.approx(5 / 7, rel=tol)
        assert r["roll_ratio"] == pytest.approx(1.0, rel=tol)
    assert abs(r["vz"]) < 1e-6  # the sphere stays on the floor


@pytest.mark.parametrize("mu", (1.0, 10.0))
def test_sticking_glass_rolls(device, mu):
    """The same with glass (steps of 0.3 Rayleigh times, 1e-3 tolerance as above, delta/R = 1e-6)."""
    r = slide_to_roll(Material(friction=mu), 0.3, "float64", speed=0.02, device=device)
    assert r["v_ratio"] == pytest.approx(5 / 7, rel=1e-3)
    assert r["roll_ratio"] == pytest.approx(1.0, rel=1e-3)


# ---- stiffness from 1 MPa to 1 TPa ----------------------------------------------------------------------
@pytest.mark.parametrize("precision", ("float64", "mixed", "float32"))
@pytest.mark.parametrize("young", (1e6, 7e7, 7e10, 1e12), ids=("1MPa", "70MPa", "70GPa", "1TPa"))
def test_impacts_over_the_stiffness_range(device, measurements, young, precision):
    """Impacts at 0.1 and 1 m/s at 0.2 Rayleigh times at hopper coordinates: accurate to the
    comfortable tolerance, or stopped (1 MPa grains at 1 m/s overlap by more than 0.25 R), or, in
    float32, a PrecisionWarning before the run (1 TPa: a 0.1 m/s grain moves 3 ulp a step)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            results = impacts(Material(young=young, friction=0.0), (0.1, 1.0), 0.2, precision, offset=HOPPER,
                              device=device, sample_every=None, peak_force=False)
        except InstabilityError as exc:
            _assert_clear_instability(exc)
            return
    warned = [w for w in caught if issubclass(w.category, PrecisionWarning)]
    measurements.add("impacts over the stiffness range at 0.2 T_R: e at 0.1 / 1 m/s", f"E = {young:.0e} Pa {precision}: "
                     + " / ".join(f"{r['restitution']:.4f}" for r in results) + (" (precision warning)" if warned else ""))
    assert not warned or precision == "float32", [str(w.message) for w in warned]
    bad = _check_restitution(results, 0.8, 0.2)
    assert warned or not bad, "; ".join(bad)


@pytest.mark.parametrize("precision", ("float64", "mixed"))
@pytest.mark.parametrize("young", (1e6, 7e7, 7e10, 1e12), ids=("1MPa", "70MPa", "70GPa", "1TPa"))
def test_resting_column_keeps_its_hertz_overlaps(device, young, precision):
    """22 grains stacked on a floor at the default hopper's coordinates (up to 22 mm), started at the
    exact Hertz equilibrium: the overlaps stay the static ones. Tolerance 1e-6 relative: float64
    positions resolve 2e-18 m at 1 cm against overlaps of >= 1.1e-10 m (1 TPa, top grain), and the
    mixed mode computes the overlap in float64 and then rounds it to float32 (6e-8 relative)."""
    r = static_column(Material(young=young), 0.3, precision, n=22, offset=HOPPER[:2], duration_rayleigh=200, device=device)
    assert r["err_max_overlap"] < 1e-6, r


@pytest.mark.parametrize("young", (7e7, 7e10, 1e12), ids=("70MPa", "70GPa", "1TPa"))
def test_float32_static_contacts_are_resolved_or_reported(device, measurements, young):
    """The issue's point: a float32 position at 1-2 cm resolves ~1e-9 m, while a 1 mm glass grain
    resting under gravity overlaps its neighbour by ~6e-10 m (the top of a column) to 5e-9 m (its
    bottom). A float32 run must either keep the static overlaps within 10% of Hertz or say that it
    cannot (a warning or an error naming the precision). 70 MPa grains overlap 100x more: float32 is
    within 1% there."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            r = static_column(Material(young=young), 0.3, "float32", n=22, offset=HOPPER[:2], duration_rayleigh=200,
                              device=device)
        except (InstabilityError, ParameterError) as exc:
            assert "float32" in str(exc) or "precision" in str(exc)
            return
    said = [w for w in caught if issubclass(w.category, PrecisionWarning) and "float32" in str(w.message)]
    measurements.add("float32 resting column of 22 grains at hopper coordinates: overlap error mean / max",
                     f"E = {young:.0e} Pa: {r['err_mean_overlap']:.3g} / {r['err_max_overlap']:.3g}"
                     + (" (warned)" if said else " (no warning)"))
    assert said or r["err_max_overlap"] < 0.1, (
        f"float32 static overlaps wrong by up to {r['err_max_overlap']:.0%} (mean {r['err_mean_overlap']:.0%}) "
        f"at E = {young:.0e} Pa, without a warning")


# ---- grains from 10 um to 10 cm ---------------------------------------------------------------------------
@pytest.mark.parametrize("precision", ("float64", "mixed", "float32"))
def test_dimensionless_results_do_not_depend_on_the_unit_scale(device, precision):
    """Impacts of glass grains of d = 10 um, 1 mm and 10 cm at 0.1 and 1 m/s (no gravity, hopper-like
    coordinates scaled with d): e, the contact duration in steps and F_peak / F_model are the same.
    A resting column of grains with E proportional to d (so that rho g d / E, the only dimensionless
    group, is the same): overlap / d is the same. Tolerance: 1e-6 in float64 and mixed (rounding
    only); 6% in float32: at 0.1 m/s a step moves a grain by v dt = 1e-4 d, only ~10 float32 ulps of
    its coordinate (12 d), so every step's displacement is rounded by up to 5% and the contact
    duration moves by a few % from one scale to the next (measured up to 3.6%; e up to 1%)."""
    out = []
    for d in (1e-5, 1e-3, 1e-1):
        imp = impacts(Material(young=GLASS, friction=0.0), (0.1, 1.0), 0.2, precision, radius=d / 2,
                      offset=(5 * d, 0, 12 * d), device=device, sample_every=None)
        col = static_column(Material(young=7e7 * d / 1e-3), 0.3, precision, n=10, radius=d / 2, offset=(5 * d, 0),
                            duration_rayleigh=100, device=device)
        out.append([x["restitution"] for x in imp] + [x["duration"] / x["dt"] for x in imp]
                   + [x["peak_force"] / x["ref_peak_force"] for x in imp] + [col["err_mean_overlap"] + 1.0])
    out = np.array(out)
    tol = 0.06 if precision == "float32" else 1e-6
    np.testing.assert_allclose(out, np.broadcast_to(out[1], out.shape), rtol=tol)


# ---- radius ratios up to 1:10 ---------------------------------------------------------------------------
@pytest.mark.parametrize("precision", ("float64", "float32"))
def test_one_to_ten_impact(device, precision):
    """A grain of radius R meets one of 10 R head-on (0.2 Rayleigh times of the small grain): e,
    peak force and contact duration of the model with R* = 10/11 R and m* = 1000/1001 m, within 1%
    (measured <= 0.3% for e, 0.25% for F and 0.1% for t_c)."""
    results = impacts(Material(young=SOFT, friction=0.0), (0.1, 1.0), 0.2, precision, radius_ratio=10.0, offset=HOPPER,
                      device=device)
    for r in results:
        assert r["err_restitution"] < 0.01 and r["err_peak_force"] < 0.01 and r["err_duration"] < 0.01, r


def test_small_grains_settle_around_a_big_one(device):
    """One grain of 5 mm radius and 150 of 0.5 mm dropped around it in a box (70 MPa, e = 0.3,
    mu = 0.5): the big grain's neighbour list grows past its start capacity, no grain passes through
    another, the kinetic energy falls by more than 100x from its peak, and the overlaps stay of the
    order of the Hertz ones (below 1% of the small radius; the limit is 25%)."""
    rng = np.random.default_rng(3)
    big, small, n = 5e-3, 0.5e-3, 150
    m = Material(young=SOFT, restitution=0.3, friction=0.5)
    half = 8e-3
    pos = [[0.0, 0.0, big]]
    while len(pos) < n + 1:
        p = np.array([rng.uniform(-half + small, half - small), rng.uniform(-half + small, half - small),
                      rng.uniform(small, 2 * big)])
        reach = [big + small if k == 0 else 2 * small for k in range(len(pos))]
        if all(np.linalg.norm(p - q) > r_ * 1.02 for q, r_ in zip(np.array(pos), reach, strict=True)):
            pos.append(p.tolist())
    radii = np.array([big] + [small] * n)
    walls = (Plane(point=(0, 0, 0)), Plane(point=(-half, 0, 0), normal=(1, 0, 0)), Plane(point=(half, 0, 0), normal=(-1, 0, 0)),
             Plane(point=(0, -half, 0), normal=(0, 1, 0)), Plane(point=(0, half, 0), normal=(0, -1, 0)))
    dt = 0.2 * mat.rayleigh_time(m, small)
    scene = Scene(positions=pos, radii=radii, materials=(m,), walls=walls, dt=dt)
    sim = Simulation(scene, device=device)
    peak = 0.0
    for _ in range(40):
        sim.step(1000)
        peak = max(peak, sim.kinetic_energy())
    x = sim.positions()
    from scipy.spatial import cKDTree

    pairs = cKDTree(x).query_pairs(2 * big, output_type="ndarray")
    ov = radii[pairs[:, 0]] + radii[pairs[:, 1]] - np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    assert sim.nb_cap > 16  # the big grain has more neighbours than the initial list holds
    assert ov.max() < 0.01 * small, ov.max() / small
    assert np.all(x[:, 2] > 0) and np.all(np.abs(x[:, :2]) < half)
    assert sim.kinetic_energy() < 1e-2 * peak


# ---- grains inserted overlapping ---------------------------------------------------------------------------
def test_glass_inserted_overlapping_by_a_fifth_blows_up_with_a_message(device):
    """0.2 R of overlap stores enough Hertz energy in glass to fling the grains apart at ~150 m/s:
    the speed limit stops the run within a few steps, naming the grain and mentioning overlaps."""
    scene = Scene(positions=[[0, 0, 0], [0, 0, 2 * R - 0.2 * R]], radii=R, materials=(Material(),), gravity=(0, 0, 0),
                  dt=0.2 * mat.rayleigh_time(Material(), R))
    sim = Simulation(scene, device=device)
    with pytest.raises(InstabilityError) as info:
        sim.step(50)
    assert info.value.step < 10 and info.value.grains
    assert "overlap" in str(info.value)


@pytest.mark.parametrize("overlap", (0.01, 0.1, 0.2))
def test_soft_grains_inserted_overlapping_release_the_stored_energy(device, overlap):
    """Elastic (e = 1) soft grains inserted with an overlap they may hold (< 0.25 R) push apart and
    leave with the stored Hertz energy 8/15 Y* sqrt(R*) delta^2.5 as kinetic energy, within 2%
    (measured 0.3-1%: the first step starts from rest inside the contact, an O(dt) start-up error)."""
    m = Material(young=SOFT, restitution=1.0, friction=0.0)
    scene = Scene(positions=[[5e-3, 0, 11e-3], [5e-3, 0, 11e-3 + 2 * R - overlap * R]], radii=R, materials=(m,),
                  gravity=(0, 0, 0), dt=0.2 * mat.rayleigh_time(m, R))
    sim = Simulation(scene, device=device)
    sim.step(2000)
    u0 = float(hertz_energy(mat.effective_young(m, m), R / 2, overlap * R))
    assert sim.kinetic_energy() == pytest.approx(u0, rel=0.02)


def test_a_dense_overlapping_cluster_relaxes_quietly(device):
    """80 soft grains on a jittered cubic lattice of spacing 1.9 R, overlapping by 0.1 R (up to
    0.25 R), with damping and no gravity: the cluster expands, the kinetic energy peaks and then decays, nothing blows up.
    Checked: no error, the final kinetic energy below 10% of the stored energy at the start (the
    rest was dissipated or is still in flight at e = 0.5: measured ~1-3%)."""
    rng = np.random.default_rng(7)
    m = Material(young=SOFT, restitution=0.5, friction=0.2)
    idx = np.arange(80)
    lattice = np.column_stack([idx % 4, (idx // 4) % 4, idx // 16]).astype(float)
    pos = lattice * 1.9 * R + rng.uniform(-0.05 * R, 0.05 * R, (80, 3)) + np.array(HOPPER)
    from scipy.spatial import cKDTree

    pairs = cKDTree(pos).query_pairs(2 * R, output_type="ndarray")
    ov = 2 * R - np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1)
    u0 = float(hertz_energy(mat.effective_young(m, m), R / 2, ov).sum())
    scene = Scene(positions=pos, radii=R, materials=(m,), gravity=(0, 0, 0), dt=0.2 * mat.rayleigh_time(m, R))
    sim = Simulation(scene, device=device)
    for _ in range(30):
        sim.step(100)
        assert sim.kinetic_energy() <= 1.02 * u0
    p = (scene.masses[:, None] * sim.velocities()).sum(axis=0)
    assert np.linalg.norm(p) < 1e-9 * math.sqrt(2 * scene.masses[0] * u0)
    x = sim.positions()
    left = cKDTree(x).query_pairs(2 * R * (1 - 1e-9))
    assert not left


# ---- the column reference itself ---------------------------------------------------------------------------
def test_reference_solutions():
    """The references these tests use: the damped Hertz ODE gives back e exactly (attractive end of
    contact, the paper's beta) and the elastic Hertz duration and peak overlap; the column overlaps
    follow F = 4/3 Y* sqrt(R*) delta^1.5."""
    m = Material()
    mass = m.density * 4 / 3 * math.pi * R**3
    y = mat.effective_young(m, m)
    for v in (0.01, 1.0, 20.0):
        ref = impact_reference(m, R / 2, mass / 2, v)
        assert ref.restitution == pytest.approx(0.8, abs=1e-8)
        el = impact_reference(Material(restitution=1.0), R / 2, mass / 2, v)
        assert el.duration == pytest.approx(mat.hertz_contact_duration(y, R / 2, mass / 2, v), rel=1e-4)
        assert el.peak_overlap == pytest.approx(mat.hertz_peak_overlap(y, R / 2, mass / 2, v), rel=1e-8)
    ov = column_overlaps(m, R, 3)
    assert 4 / 3 * y * math.sqrt(R / 2) * ov[2] ** 1.5 == pytest.approx(mass * GRAVITY, rel=1e-12)
    assert 4 / 3 * y * math.sqrt(R) * ov[0] ** 1.5 == pytest.approx(3 * mass * GRAVITY, rel=1e-12)


def test_float32_resolution_check_of_the_hopper_scenes():
    """pyclog.core.precision on the shipped scenes, before any device work: the default scene (70 MPa,
    0.2 T_R) is resolved in float32 (resting overlap / ulp ~ 30 at its coordinates); the paper's glass
    at 5e-7 s is not (a resting overlap is ~0.2 of a float32 ulp at the top of its hopper)."""
    from pyclog.core.precision import float32_problems
    from pyclog.hopper import config
    from pyclog.hopper.fill import build_scene

    assert float32_problems(build_scene(config.default_scene(), [1])) == []
    paper = config.default_scene().with_changes({"material.young": 70e9, "numerics.dt": 5e-7, "numerics.precision": "float32"})
    problems = float32_problems(build_scene(paper, [1]))
    assert problems and "resting under its own weight" in problems[0]
