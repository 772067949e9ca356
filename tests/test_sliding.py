"""The Coulomb sliding rule (docs/model-sliding.md): friction never does positive work on the slip.

Oblique impacts of a glass grain on a plane (d = 1 mm, E = 70 GPa, mu = 0.2, clamped normal force,
|V| = 3.9 m/s) are followed step by step through Simulation.contacts(), which rebuilds each contact's
forces from what the kernel stored; a sphere sliding down an incline and the impulse ratio of gross
sliding check the rule against the rigid-body results.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pyclog import Material, Plane, Scene, Simulation
from pyclog.core import materials as mat
from pyclog.core.constants import GRAVITY as G
from pyclog.core.impact import Impact, run_impacts
from pyclog.core.reference import ReferenceSimulation

R = 0.5e-3
MU = 0.2
SPEED = 3.9
EPS = {"float64": float(np.finfo(np.float64).eps), "float32": float(np.finfo(np.float32).eps),
       "mixed": float(np.finfo(np.float32).eps)}


def gross_sliding_angle(e):
    """Incidence (from the normal) above which a sphere slides on a plane throughout the impact:
    tan(theta) > 7 mu (1 + e) / 2 (rigid-body impulse analysis), deg."""
    return math.degrees(math.atan(3.5 * MU * (1.0 + e)))


def impact_scene(angle_deg, e, steps_per_contact, sliding="elastic_cap", normal_force="clamped"):
    glass = Material(restitution=e, friction=MU)
    a = math.radians(angle_deg)
    m = glass.density * 4.0 / 3.0 * math.pi * R**3
    t_c = mat.hertz_contact_duration(mat.effective_young(glass, glass), R, m, SPEED * math.cos(a))
    # the plane passes through z = -R so that the centre stays near the origin (float32 digits)
    return Scene(positions=[[0.0, 0.0, 0.0]], radii=R, materials=(glass,),
                 velocities=[[SPEED * math.sin(a), 0.0, -SPEED * math.cos(a)]],
                 walls=(Plane(point=(0.0, 0.0, -R)),), gravity=(0, 0, 0), dt=t_c / steps_per_contact,
                 normal_force=normal_force, sliding=sliding, allow_large_dt=True)


def impact_trace(device, precision, angle_deg, e, steps_per_contact=300, sliding="elastic_cap", normal_force="clamped"):
    """Per contact step: the kernel's F_n (z) and F_t (3); from Simulation.contacts() the slip v_t the
    law saw (3), u_t before and after (3),
    the overlap and whether it slides; plus the velocities and spin before and after the impact."""
    scene = impact_scene(angle_deg, e, steps_per_contact, sliding, normal_force)
    sim = Simulation(scene, device=device, precision=precision)
    v0 = sim.velocities()[0]
    rows, u_old = [], np.zeros(3)
    for _ in range(4 * steps_per_contact):
        sim.step(1)
        c = sim.contacts()
        if len(c) == 0:
            if rows:
                break
            continue
        # the kernel's own force (one contact, n = z exactly), so that the checks see its arithmetic
        f = sim.forces()[0]
        rows.append((f[2], np.array([f[0], f[1], 0.0]), c.slip[0], u_old, c.shear[0], c.overlap[0], c.slides[0]))
        u_old = c.shear[0]
    assert rows and len(c) == 0, "the impact must end within the run"
    cols = list(zip(*rows, strict=True))
    trace = {k: np.array(v) for k, v in zip(("f_n", "f_t", "slip", "u_old", "u_new", "overlap", "slides"), cols,
                                             strict=True)}
    trace.update(dt=scene.dt, v0=v0, v1=sim.velocities()[0], w1=sim.angular_velocities()[0],
                 k_t=8.0 * mat.effective_shear(scene.materials[0], scene.materials[0]) * np.sqrt(R * trace["overlap"]))
    return trace


ANGLES = [5, 15, 30, 45, 60, 75, 85]


@pytest.mark.parametrize("e", [0.1, 0.8, 1.0])
def test_friction_never_pushes_the_slip(device, precision, e):
    """Every step of every impact: Coulomb holds; a sliding contact is at mu |F_n| and its friction
    opposes the slip (the displacement the spring does not take, u_old + v_t dt - u_new); the
    tangential force never gives back more energy than its spring stored; and in gross sliding
    (incidence above atan(7 mu (1+e)/2)) F_t . v_t <= 0 at every step, v_t the contact-point slip.

    Tolerances: the rescaling F_e mu |F_n| / |F_e| and the saturation of the viscous shear are exact to
    ~10 ulps of the contact precision (64 ulps: float64 1.4e-14, float32/mixed 7.6e-6 relative, with
    that fraction of the peak cap as an absolute floor); the sign checks allow the same relative
    rounding of |F_t| |slip|."""
    tol = 64 * EPS[precision]
    for angle in ANGLES:
        tr = impact_trace(device, precision, angle, e)
        f_t, f_n = tr["f_t"], tr["f_n"]
        ft_len = np.linalg.norm(f_t, axis=1)
        cap = MU * np.abs(f_n)
        where = f"{angle} deg, e = {e}"
        floor = tol * cap.max()  # F_n = k_n delta - gamma_n v_n cancels near the end: an absolute floor
        assert np.all(ft_len <= cap * (1 + tol) + floor), where
        sl = tr["slides"]
        np.testing.assert_allclose(ft_len[sl], cap[sl], rtol=tol, atol=floor, err_msg=where)
        # friction against the slip of a sliding contact (plane: n = z, u_old lies in the contact plane)
        slip = tr["u_old"] + tr["slip"] * tr["dt"] - tr["u_new"]
        power = np.einsum("ij,ij->i", f_t, slip)
        assert np.all(power[sl] <= tol * ft_len[sl] * np.linalg.norm(slip[sl], axis=1)), where
        # energy: the work of F_t on the contact point never exceeds what the spring gives back,
        # 1/2 k_t (|u_old|^2 - |u_new|^2) at this step's stiffness
        work = np.einsum("ij,ij->i", f_t, tr["slip"]) * tr["dt"]
        released = 0.5 * tr["k_t"] * (np.sum(tr["u_old"] ** 2, 1) - np.sum(tr["u_new"] ** 2, 1))
        scale = 0.5 * tr["k_t"] * np.sum(tr["u_old"] ** 2 + tr["u_new"] ** 2, 1) + np.abs(work)
        assert np.all(work <= released + 1e3 * tol * scale), where
        if angle > gross_sliding_angle(e) + 2:
            loaded = f_n > 0
            # at the Coulomb limit throughout: spring capped, or (early, strong damping) the viscous
            # shear of a still sticking spring saturated at mu |F_n|
            np.testing.assert_allclose(ft_len[loaded], cap[loaded], rtol=tol, atol=floor, err_msg=where)
            assert np.all(tr["slip"][loaded, 0] > 0), where  # the contact point slips forward throughout
            slip_len = np.linalg.norm(tr["slip"], axis=1)
            assert np.all(np.einsum("ij,ij->i", f_t, tr["slip"])[loaded] <= tol * (ft_len * slip_len)[loaded]), where


def test_the_old_rule_would_have_failed_here(device):
    """The check above can fail: the issue's oblique impact (e = 0.8, 60 deg) has the slip forward
    throughout, so a force along +x at any step is a push; measured with the rule that wound the spring
    against the slip, 3 to 43 of 950 steps pushed. Here: none, and F_t points along -x every step."""
    tr = impact_trace(device, "float64", 60, 0.8, steps_per_contact=1000)
    loaded = tr["f_n"] > 0
    assert np.all(tr["f_t"][loaded, 0] < 0)


def impulse_ratio(tr):
    """Tangential over normal impulse of the impact, from the velocities before and after it."""
    return (tr["v0"][0] - tr["v1"][0]) / (tr["v1"][2] - tr["v0"][2])


@pytest.mark.parametrize("e", [0.1, 0.8, 1.0])
def test_gross_sliding_impulse_ratio_is_mu(device, precision, e):
    """Gross sliding (60 and 85 deg, above atan(7 mu (1+e)/2) for every e here): |F_t| = mu |F_n| at
    every step, so J_t / J_n = mu to 1e-6 at t_contact / 1000. The impulses are the sums of the
    forces over the steps (velocity Verlet kicks by exactly dt F per step), exact to the force rounding
    in every precision; in float64 the velocities before and after give the same ratio to 1e-6 (in
    float32 the ~1000 rounded additions to a 3.9 m/s velocity alone reach ~1e-5 of the impulse)."""
    for angle in (60, 85):
        tr = impact_trace(device, precision, angle, e, steps_per_contact=1000)
        j_t = -tr["f_t"][:, 0].sum()
        j_n = tr["f_n"].sum()
        assert j_t / j_n == pytest.approx(MU, rel=1e-6), (angle, e)
        assert np.all(np.abs(tr["f_t"][:, 1]) <= 1e-12 * np.abs(tr["f_t"][:, 0]).max())  # stays in the x-z plane
        if precision == "float64":
            assert impulse_ratio(tr) == pytest.approx(MU, rel=1e-6), (angle, e)


def test_gross_sliding_impulse_ratio_with_the_attractive_force(device):
    """normal_force = "attractive" (docs/model.md, "Friction while the normal force pulls"): the cap stays
    mu |F_n| while the damped F_n pulls, so in gross sliding J_t = mu sum |F_n| dt (to 1e-6, as above) and
    J_t / J_n = mu sum |F_n| / sum F_n: 1.0090 mu measured (e = 0.8, 60 and 85 deg, 64-75 steps of pull)."""
    for angle in (60, 85):
        tr = impact_trace(device, "float64", angle, 0.8, steps_per_contact=1000, normal_force="attractive")
        pull = tr["f_n"] < 0
        assert 30 < pull.sum() < 150, pull.sum()
        j_t, j_n = -tr["f_t"][:, 0].sum(), tr["f_n"].sum()
        assert j_t / (MU * np.abs(tr["f_n"]).sum()) == pytest.approx(1.0, rel=1e-6), angle
        assert j_t / j_n == pytest.approx(MU * np.abs(tr["f_n"]).sum() / j_n, rel=1e-6)
        assert j_t / (MU * j_n) == pytest.approx(1.0090, abs=5e-4), angle
        assert impulse_ratio(tr) / MU == pytest.approx(j_t / (MU * j_n), rel=1e-6)


def test_reference_follows_the_kernel_rule(device, precision):
    """The float64 NumPy reference applies the same rule: an impact at 20 deg (stick, then slip, then the
    spring recoiling under a shrinking cap) and one at 60 deg agree step by step; tolerances as in
    test_contact_law (float64 1e-10, float32 3e-4, mixed 1e-5 of the scale of each quantity: the peak
    force, |V| for the velocities and spins)."""
    tol = {"float64": 1e-10, "float32": 3e-4, "mixed": 1e-5}[precision]
    for angle in (20, 60):
        for sliding in ("elastic_cap", "yade"):
            scene = impact_scene(angle, 0.1, 200, sliding)
            sim = Simulation(scene, device=device, precision=precision)
            ref = ReferenceSimulation(scene)
            f, fr = [], []
            for _ in range(300):
                sim.step(1)
                ref.step(1)
                f.append(sim.forces()[0])
                fr.append(ref.f[0].copy())
            f, fr = np.array(f), np.array(fr)
            # against the peak force of the impact (float32: the overlap's cancellation, see conftest)
            np.testing.assert_allclose(f, fr, rtol=0, atol=tol * np.abs(fr).max(), err_msg=f"{angle} {sliding}")
            np.testing.assert_allclose(sim.velocities()[0], ref.v[0], rtol=0, atol=tol * SPEED)
            np.testing.assert_allclose(sim.angular_velocities()[0] * R, ref.w[0] * R, rtol=0, atol=tol * SPEED)


def test_yade_rule_lets_viscous_shear_exceed_coulomb(device):
    """sliding = "yade" tests only the spring and adds the viscous shear while sticking (YADE's Mindlin
    law), so with strong damping (e = 0.1) |F_t| exceeds mu |F_n| early in a 30 deg impact, and the
    gross-sliding impulse ratio comes out above mu; "elastic_cap" keeps both at mu."""
    tr = impact_trace(device, "float64", 30, 0.1, sliding="yade")
    loaded = tr["f_n"] > 0
    over = np.linalg.norm(tr["f_t"][loaded], axis=1) / (MU * tr["f_n"][loaded])
    assert over.max() > 1.5
    tr = impact_trace(device, "float64", 60, 0.1, steps_per_contact=1000, sliding="yade")
    assert impulse_ratio(tr) > 1.01 * MU


INCLINE = math.radians(45.0)  # steeper than atan(7 mu / 2) = 35 deg: a sphere slides


@pytest.mark.parametrize("young", [70e6, 70e9], ids=["soft", "glass"])
def test_sliding_down_an_incline(device, precision, young):
    """A sphere released at its static overlap on a 45 deg incline (mu = 0.2) slides: its centre
    accelerates at g (sin theta - mu cos theta) and the contact point keeps slipping forward.

    float64: 1e-6 (measured 2e-11 per step; F_t = mu F_n exactly, F_n = m g cos theta to 1e-10 once the
    normal motion has died out). mixed and float32 keep velocities in float32: each step's increment
    dv = a dt is rounded to half an ulp of v, which over the 2000-step window reaches up to 4e-4 of the
    velocity gained (glass, measured 1.5e-4 in mixed): 1e-3. In every precision the force itself is at
    the limit, |F_t| = mu F_n to 1e-6 (float32 rounding of the cap), pointing uphill. float32 glass is
    skipped: its 5e-10 m static overlap is ~10 float32 ulps of R."""
    if precision == "float32" and young > 1e9:
        pytest.skip("glass's 5e-10 m static overlap is ~10 float32 ulps of R (see test_rest_incline)")
    n = np.array([math.sin(INCLINE), 0.0, math.cos(INCLINE)])
    downhill = np.array([math.cos(INCLINE), 0.0, -math.sin(INCLINE)])
    material = Material(young=young, restitution=0.1, friction=MU)
    m = 4.0 / 3.0 * math.pi * R**3 * material.density
    delta = (m * G * math.cos(INCLINE) / (4.0 / 3.0 * mat.effective_young(material, material) * math.sqrt(R))) ** (2 / 3)
    dt = 0.1 * mat.rayleigh_time(material, R)
    scene = Scene(positions=[-delta * n], radii=R, materials=(material,),
                  walls=(Plane(point=tuple(-R * n), normal=tuple(n)),), dt=dt)
    sim = Simulation(scene, device=device, precision=precision)
    sim.step(3000)
    v1, t1 = sim.velocities()[0] @ downhill, sim.time
    sim.step(2000)
    v2, t2 = sim.velocities()[0] @ downhill, sim.time
    tol = 1e-6 if precision == "float64" else 1e-3
    assert (v2 - v1) / (t2 - t1) == pytest.approx(G * (math.sin(INCLINE) - MU * math.cos(INCLINE)), rel=tol)
    f = sim.forces()[0]
    f_n = f @ n
    f_t = f - f_n * n
    assert np.linalg.norm(f_t) == pytest.approx(MU * f_n, rel=1e-6)
    np.testing.assert_allclose(f_t / np.linalg.norm(f_t), -downhill, rtol=0, atol=1e-6)
    c = sim.contacts()
    assert len(c) == 1 and c.slides[0] and c.slip[0] @ downhill > 0


def test_bad_sliding_setting_is_refused_naming_the_field():
    from pyclog.errors import ParameterError
    from pyclog.hopper import config

    with pytest.raises(ParameterError, match="sliding"):
        Scene(positions=[[0, 0, 0]], radii=R, sliding="coulomb")
    with pytest.raises(ParameterError, match="sliding"):
        config.load("[numerics]\nsliding = \"coulomb\"\n", is_text=True)
    # the default stays out of a stored scene, so that earlier scenes keep their digests
    assert "sliding" not in config.load("", is_text=True).to_toml()
    assert 'sliding = "yade"' in config.load("[numerics]\nsliding = \"yade\"\n", is_text=True).to_toml()


@pytest.mark.parametrize("angle", [60, 85])
def test_gross_sliding_rebound_is_the_rigid_body_solution(backend, angle):
    """On every backend (the NumPy reference, each device x precision): a glass sphere hitting a plane at
    3.9 m/s beyond the gross-sliding angle slides throughout, |F_t| = mu F_n at every step, so with
    the measured e_n the tangential restitution is the rigid-body one, e_t = 1 - mu (1 + e_n) v_n/v_t,
    to rounding (float64 1e-12; float32 arithmetic 2e-5: ~500 float32 force roundings accumulated in
    the velocity, measured <= 1e-6), and the spin is omega = 5 mu (1 + e_n) v_n / (2R) less the lever
    arm's share: the torque arm is R - delta/2, so the spin falls short by between 0 and
    delta_peak / (2R) relative (measured 1.5e-3 of 1.8e-3 at 60 deg)."""
    assert angle > gross_sliding_angle(0.8)
    glass = Material(restitution=0.8, friction=MU)
    a = math.radians(angle)
    v_n, v_t = SPEED * math.cos(a), SPEED * math.sin(a)
    im = Impact("sw", glass, R, v_n, wall=glass, v_t=v_t)
    r = run_impacts([im], im.hertz()[0] / 500, "clamped", "calibrated", device=backend.device,
                    precision=backend.precision, refuse=False, allow_large_dt=True)[0]
    e_n = r["e_measured"]
    tol = 1e-12 if backend.precision == "float64" else 2e-5
    assert r["v_t_after"] / v_t == pytest.approx(1.0 - MU * (1.0 + e_n) * v_n / v_t, abs=tol)
    omega_rigid = 2.5 * MU * (1.0 + e_n) * v_n / R
    shortfall = (omega_rigid - r["omega_after"]) / omega_rigid
    assert -tol <= shortfall <= r["peak_overlap"] / (2 * R) + tol, shortfall
