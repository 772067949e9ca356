"""Binary collisions: elastic energy conservation and the measured coefficient of restitution, on
every backend (the NumPy reference and each OpenCL device x precision: the `backend` fixture).

Head-on collisions without gravity (gravity would change the speed during a 0.01 m/s contact by
~1%), sphere-sphere (equal grains, velocities +-v/2) and sphere-wall (a Plane), set up and measured
by the impact harness (pyclog.core.impact, as `pyclog validate` and `pyclog tradeoff` do). The restitution
is the ratio of the normal relative speeds after and before the contact.

Materials: float64 (and the reference) use the paper's glass (70 GPa). float32 uses soft grains
(70 MPa): glass in float32 misses e by 1.3% at 0.01 m/s for e = 0.5 (measured, see the summary; 4%
for e = 0.1 at 100 steps per contact), because the peak overlap there is 5e-5 R, so
delta = 2R - |r_ij| keeps only eps32 x 2R / delta ~ 2e-3 of its digits, and the per-step
displacement v dt is a few float32 ulps of the position. A 1000 x softer grain has a
1000^(2/5) = 16 x larger overlap and longer contact, which brings float32 within the same 1% bound.
"mixed" (float64 positions and overlaps, float32 contact arithmetic) has no such cancellation and is
tested with glass.
"""

from __future__ import annotations

import numpy as np
import pytest

from pyclog import Material
from pyclog.core.backends import Backend
from pyclog.core.impact import Impact, run_impacts
from pyclog.errors import InstabilityError

R = 0.5e-3
SPEEDS = (0.01, 0.1, 1.0, 5.0)
RESTITUTIONS = (0.1, 0.5, 0.8, 0.95)
MODES = {"attractive+paper": ("attractive", "paper"), "clamped+calibrated": ("clamped", "calibrated")}
YOUNG = {"float64": 70e9, "float32": 70e6, "mixed": 70e9}  # the reference runs float64
# "fine": 200 steps per elastic Hertz contact duration at the impact speed. The error of e is first
# order in dt (the damping force uses the predicted velocity): measured at 100 steps per contact up to
# 0.79% (e = 0.1, attractive), at 200 up to 0.24% (float64) and 0.38% (float32), at 400 0.07% (float64).
STEPS_PER_CONTACT = 200
PAPER_DT = 5e-7
RESULTS: dict = {}


def collide(backend, young, geometry, mode, e, speed, dt=None, friction=0.0):
    """One head-on collision on a backend (pyclog.core.impact); returns the harness's result dict."""
    material = Material(young=young, restitution=e, friction=friction)
    geom = "sw" if geometry == "sphere-wall" else "ss"
    im = Impact(geom, material, R, speed, wall=material if geom == "sw" else None, axis=2)
    dt = im.hertz()[0] / STEPS_PER_CONTACT if dt is None else dt
    normal_force, damping_map = MODES[mode]
    r = run_impacts([im], dt, normal_force, damping_map, device=backend.device, precision=backend.precision,
                    max_factor=100, refuse=False, allow_large_dt=True)[0]
    assert r["ended"], "the grains did not separate"
    return r


def report(measurements, title, label, errors):
    header = f"{'':44s}" + " ".join(f"{'v=' + str(v) + ' m/s':>11s}" for v in SPEEDS)
    measurements.add(title, f"{label:44s}" + " ".join(f"{x:+11.2e}" for x in errors), header=header)


@pytest.mark.parametrize("geometry", ["sphere-sphere", "sphere-wall"])
def test_elastic_collision_conserves_energy(backend, measurements, geometry):
    """e = 1, mu = 0: no damping; kinetic energy after = before.

    Velocity Verlet does not conserve energy exactly during the contact, but its error is O(dt^2)
    and (being symplectic) mostly returns when the contact ends: measured KE after/before - 1 =
    +1.0e-7 at 200 steps per contact in float64 (the reference the same), +2.4e-7 in mixed (glass
    too), and up to 3e-5 in float32 (70 MPa grains; rounding of v dt against float32 positions, see
    the module docstring). Tolerances: 1e-6, 3e-6 and 1e-4. The contact duration (zero crossings of
    the gap) is the Hertz one to the step error: within 1% at 200 steps per contact.
    """
    r = collide(backend, YOUNG[backend.precision], geometry, "attractive+paper", 1.0, 1.0)
    energy_error = r["e_measured"] ** 2 - 1.0  # KE after / KE before - 1
    measurements.add("elastic head-on collision at 1 m/s, 200 steps per contact: KE after/before - 1",
                     f"{geometry} {backend.label()}: {energy_error:+.2e}")
    assert abs(energy_error) < {"float64": 1e-6, "float32": 1e-4, "mixed": 3e-6}[backend.precision]
    assert r["duration"] == pytest.approx(r["hertz_duration"], rel=0.01)
    assert r["peak_overlap"] == pytest.approx(r["hertz_peak_overlap"], rel=0.01)


def test_elastic_build_has_no_damping_or_friction(device):
    """e = 1 and mu = 0 compile neither damping nor friction into the program."""
    from pyclog import Plane, Scene, Simulation

    m = Material(restitution=1.0, friction=0.0)
    sim = Simulation(Scene(positions=[[0, 0, 2 * R]], radii=R, materials=(m,), walls=(Plane(),), dt=1e-8), device=device)
    assert sim.features.damping is False and sim.features.friction is False


def test_sphere_sphere_collision_keeps_zero_momentum(backend):
    """Equal masses, antisymmetric forces: the total momentum of a head-on pair stays zero through the
    contact, to the rounding of the velocities (1 m/s: 1e-12 float64, 1e-6 float32 arithmetic)."""
    from pyclog import Scene

    material = Material(young=YOUNG[backend.precision], restitution=0.5, friction=0.0)
    im = Impact("ss", material, R, 1.0)
    dt = im.hertz()[0] / STEPS_PER_CONTACT
    gap = 2.5 * dt
    scene = Scene(positions=[[0, 0, -R - gap / 2], [0, 0, R + gap / 2]], radii=R, velocities=[[0, 0, 0.5], [0, 0, -0.5]],
                  materials=(material,), gravity=(0, 0, 0), dt=dt, allow_large_dt=True)
    sim = backend.simulation(scene)
    sim.step(STEPS_PER_CONTACT // 2)  # mid-contact
    assert np.any(sim.forces())
    sim.step(STEPS_PER_CONTACT)
    v = sim.velocities()
    assert abs(v[0, 2] + v[1, 2]) < (1e-12 if backend.precision == "float64" else 1e-6)


@pytest.mark.parametrize("e", RESTITUTIONS)
@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("geometry", ["sphere-sphere", "sphere-wall"])
def test_restitution_at_fine_step(backend, measurements, record_property, geometry, mode, e):
    """At 200 steps per contact e is within 1% of its target on every backend (the step error, first
    order in dt: measured up to 0.24% float64 and reference, 0.38% float32)."""
    errors = []
    for speed in SPEEDS:
        r = collide(backend, YOUNG[backend.precision], geometry, mode, e, speed)
        errors.append((r["e_measured"] - e) / e)
    record_property("restitution_relative_errors", dict(zip(SPEEDS, errors, strict=True)))
    report(measurements, f"restitution (e_meas - e)/e at {STEPS_PER_CONTACT} steps per contact, {backend.precision}, "
           f"E = {YOUNG[backend.precision]:.0e} Pa", f"{geometry} {mode} e={e} ({backend.label()})", errors)
    assert max(abs(x) for x in errors) < 0.01, errors


@pytest.mark.parametrize("e", RESTITUTIONS)
@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("geometry", ["sphere-sphere", "sphere-wall"])
def test_restitution_at_paper_step(device, measurements, record_property, geometry, mode, e):
    """At the paper's dt = 5e-7 s (about one Rayleigh time) a glass contact lasts only 4-15 steps; e is
    then only known roughly. Measured (float64): |e_meas - e| up to 0.15 (e = 0.1 at 5 m/s, 4 steps per
    contact, sphere-sphere: e_meas = 0.25), and up to 10% relative for e >= 0.5. Asserted: energy is not
    created (e_meas <= 1) and |e_meas - e| <= 0.2, a loose bound above the measured worst case."""
    if not device.double_fp_config:
        pytest.skip("no fp64: the paper runs in double precision")
    errors, measured = [], []
    for speed in SPEEDS:
        try:
            e_meas = collide(Backend(device, "float64"), YOUNG["float64"], geometry, mode, e, speed,
                             dt=PAPER_DT)["e_measured"]
        except InstabilityError as exc:
            # strong damping (e = 0.1, clamped: beta = -1.25) at 4-6 steps per contact: the engine must
            # stop and say so rather than return an e created from nothing (measured: e = 1.39 at 5 m/s
            # before the damping check existed)
            assert "damped too strongly" in str(exc) and "dt" in str(exc)
            errors.append(float("nan"))
            continue
        errors.append((e_meas - e) / e)
        measured.append(e_meas)
    record_property("restitution_relative_errors_paper_dt", dict(zip(SPEEDS, errors, strict=True)))
    report(measurements, "restitution (e_meas - e)/e at the paper's dt = 5e-7 s, float64, glass",
           f"{geometry} {mode} e={e}", errors)
    for e_meas in measured:
        assert 0 < e_meas <= 1.0
        assert abs(e_meas - e) <= 0.2


def test_glass_in_float32_is_reported(device, measurements):
    """float32 with glass, for the record (why float32 tests use soft grains): at 200 steps per contact
    e = 0.5 is within 5% at every speed (measured: 1.3% at 0.01 m/s, 0.1% at 5 m/s), not within 1%."""
    errors = []
    for speed in SPEEDS:
        e_meas = collide(Backend(device, "float32"), 70e9, "sphere-sphere", "attractive+paper", 0.5, speed)["e_measured"]
        errors.append((e_meas - 0.5) / 0.5)
    report(measurements, "restitution (e_meas - e)/e, float32 with glass (70 GPa), 200 steps per contact",
           "sphere-sphere attractive+paper e=0.5", errors)
    assert max(abs(x) for x in errors) < 0.05
