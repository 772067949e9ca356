"""The tangential spring's update (numerics.tangential_spring, docs/model.md "The tangential spring"):
total (u_t), incremental (YADE's: the history is the shear force, dF_t = -k_t du_t) and rescaled (the force
scaled as k_t while the overlap falls, Thornton, Cummins & Cleary 2011). Each in the kernel follows its
float64 twin; each does to a stuck spring what its rule says; the rescaled one never creates energy on
a closed loading cycle nor in an elastic oblique impact, where the other two can; the incremental one
gives YADE's elastic oblique impacts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_contacts import cluster_scene

from pyclog import Simulation
from pyclog.core import law, model_id
from pyclog.core.reference import ReferenceSimulation
from pyclog.hopper import config
from pyclog.validation.common import Context, load_json, rows_of
from pyclog.validation.oblique_elastic import ENERGY_TOL, YADE_TOL, elastic_impacts

SPRINGS = law.term("spring").choices
PAIR = (1e11, 4e10, 0.0, 1e9)  # Y*, G* (Pa), beta, mu: a friction too large to slide in the cycles below
R_EFF = 1e-3
N = np.array([0.0, 0.0, 1.0])
X = np.array([1.0, 0.0, 0.0])


@pytest.mark.parametrize("spring", SPRINGS)
def test_kernel_follows_the_reference_and_the_read_back_sums_to_it(device, spring):
    """A compressed cluster of 27 grains between two planes (contacts turning, sticking and sliding) for
    150 steps in float64: the device's forces are the reference's to 1e-10 of the largest (the two
    integrate identically; test_contacts measures 1e-13), and the contacts read back from each stored
    history (Simulation.contacts) sum to the device's forces to 1e-11."""
    scene = cluster_scene(1)
    scene = type(scene)(**{**{k: getattr(scene, k) for k in scene.__dataclass_fields__}, "tangential_spring": spring})
    sim, ref = Simulation(scene, device=device, precision="float64"), ReferenceSimulation(scene)
    assert sim.features.spring == spring
    sim.step(150)
    ref.step(150)
    f = sim.forces()
    np.testing.assert_allclose(f, ref.f, rtol=0, atol=1e-10 * np.abs(ref.f).max())
    c = sim.contacts()
    assert c.slides.any() and (~c.slides).any()
    total = np.zeros_like(f)
    np.add.at(total, c.grain, c.force)
    pair = c.other >= 0
    np.add.at(total, c.other[pair], -c.force[pair])
    np.testing.assert_allclose(total, f, rtol=0, atol=1e-11 * np.abs(f).max())
    # the reported u_t is the displacement the spring's force stands for: F_e = -k_t u_t (sliding contacts)
    k_t = law.mindlin_stiffness(scene.pair_table()[0, 0, 1], np.sqrt(c.overlap * np.where(
        pair, 0.5 * scene.radii[0], scene.radii[0])))
    s = c.slides
    np.testing.assert_allclose(c.tangential_force[s], -k_t[s, None] * c.shear[s], rtol=0,
                               atol=1e-12 * np.abs(c.tangential_force).max())


def spring_steps(spring, deltas, du, h=None):
    """Drive one stuck contact (normal along z, no rotation term) through the overlaps `deltas` (m) with the
    tangential displacement increments du (m, along x) per step, dt = 1 s (so v_t = du, v_n = the overlap's
    fall per step). Returns the spring force F_e (N, along x) after each step, the work done on the spring
    sum(-F_e du) (J, the force after each increment: exact to O(du) of the loop) and the last history."""
    h = np.zeros(3) if h is None else h
    forces, work = [], 0.0
    prev = deltas[0]
    for delta, d in zip(deltas, du, strict=True):
        k_t = law.mindlin_stiffness(PAIR[1], math.sqrt(R_EFF * delta))
        h = law.tangential_history(h, N, d * X, d * X + (prev - delta) * N, prev - delta, delta, 0.0, k_t, 1.0, spring)
        f = law.spring_of_history(h, k_t, spring)[0]
        work += -f * d
        forces.append(f)
        prev = delta
    return np.array(forces), work, h


def test_a_stuck_spring_follows_its_rule_while_the_overlap_changes():
    """The tangential displacement held while the overlap falls from 4 um to 1 um in 300 steps (and rises
    back): total keeps u_t, so F_e scales as k_t ~ sqrt(delta) both ways; incremental keeps F_e both ways;
    rescaled scales F_e as k_t while the overlap falls (the step ratios multiply out to exactly
    sqrt(delta_end / delta_start): the estimate delta + v_n dt is exact for a uniform fall) and keeps it
    while the overlap rises. 1e-12 relative: float64 rounding of 300 factors."""
    d_hi, d_lo = 4e-6, 1e-6
    k_hi = law.mindlin_stiffness(PAIR[1], math.sqrt(R_EFF * d_hi))
    u0 = 1e-7
    fall, rise = np.linspace(d_hi, d_lo, 301)[1:], np.linspace(d_lo, d_hi, 301)[1:]
    for spring, ratio_fall, ratio_rise in (("total", 0.5, 2.0), ("incremental", 1.0, 1.0), ("rescaled", 0.5, 1.0)):
        h0 = law.history_of_spring(-k_hi * u0 * X, k_hi, spring)
        f, _, h = spring_steps(spring, np.concatenate([[d_hi], fall]), np.zeros(301), h0)
        assert f[-1] / (-k_hi * u0) == pytest.approx(ratio_fall, rel=1e-12), spring
        f2, _, _ = spring_steps(spring, np.concatenate([[d_lo], rise]), np.zeros(301), h)
        assert f2[-1] / f[-1] == pytest.approx(ratio_rise, rel=1e-12), spring


def loading_cycle(spring, delta_load, delta_unload, steps=20000):
    """A closed cycle of one stuck contact: wind the spring by U = 1e-7 m at delta_load, change the overlap
    to delta_unload holding the displacement, unwind until the spring force is back to 0, return the overlap.
    Returns (work done on the spring over the cycle, the work put in while winding), J; a negative cycle
    work is energy the spring created."""
    U = 1e-7
    du = np.full(steps, U / steps)
    f, w_in, h = spring_steps(spring, np.full(steps, delta_load), du)
    path = np.linspace(delta_load, delta_unload, 201)[1:]
    _, w_hold, h = spring_steps(spring, np.concatenate([[delta_load], path]), np.zeros(201), h)
    k_t = law.mindlin_stiffness(PAIR[1], math.sqrt(R_EFF * delta_unload))
    f_now = law.spring_of_history(h, k_t, spring)[0]
    back = f_now / k_t  # the displacement that unwinds the spring at delta_unload (F_e + k_t du = 0)
    _, w_out, h = spring_steps(spring, np.full(steps, delta_unload), np.full(steps, back / steps), h)
    return w_in + w_hold + w_out, w_in


@pytest.mark.parametrize("spring, creates", [("total", "load"), ("incremental", "unload"), ("rescaled", None)])
def test_only_the_rescaled_spring_never_creates_energy_on_a_cycle(spring, creates):
    """Two closed cycles with the overlap between 1 um and 4 um (k_t halves or doubles): wound where the
    overlap is large and unwound where it is small ("unload"), and the reverse ("load"). A total spring
    gains energy when the overlap grows under it (its force grows with no work done); YADE's incremental
    spring when it falls (the force is kept while k_t drops, and unwinding returns F^2/(2 k_t)): each
    returns twice what was put in (the cycle work is minus what was put in, to 1e-3: the O(du) of the
    loop at 2e4 increments is 5e-5). The rescaled spring is the incremental one where the overlap grows and the total one
    where it falls: it never gains (the cycle work >= 0)."""
    for name, (d_load, d_unload) in (("unload", (4e-6, 1e-6)), ("load", (1e-6, 4e-6))):
        w_cycle, w_in = loading_cycle(spring, d_load, d_unload)
        if name == creates:
            assert w_cycle / w_in == pytest.approx(-1.0, abs=1e-3), (spring, name)
        else:
            assert w_cycle >= -1e-3 * w_in, (spring, name)


@pytest.fixture(scope="module")
def elastic(device):
    ctx = Context(device=device)
    return {(spring, steps): elastic_impacts(ctx, spring, steps) for spring in SPRINGS for steps in (500, 4000)}


@pytest.mark.slow  # 89 angles x 3 springs x 2 steps (16 s): CI runs it with the slow set
def test_no_elastic_oblique_impact_gains_energy_under_the_rescaled_spring(elastic):
    """Chung & Ooi's alumina sphere on a rigid plane at 3.9 m/s, e = 1, every degree from 1 to 89, at t_H/500
    and t_H/4000 (float64): with the rescaled spring no impact leaves with more tangential energy than it
    brought, to float64 rounding (ENERGY_TOL); the normal part is the integrator's, that of the head-on
    impact. The total spring gains up to +2.6e-5 of the energy at 1-4 deg at t_H/4000 (the test can
    fail); the incremental one gains nowhere here (its gain needs a contact unwinding after the overlap
    fell with the force held: the cycle test above)."""
    oblique = slice(1, None)
    for steps in (500, 4000):
        for spring in ("rescaled", "incremental"):
            gain_t = np.array(elastic[(spring, steps)]["gain_t"])[oblique]
            assert gain_t.max() <= ENERGY_TOL, (spring, steps, float(gain_t.max()))
        head_on = elastic[("rescaled", steps)]["gain"][0]
        gain = np.array(elastic[("rescaled", steps)]["gain"])[oblique]
        normal = gain - np.array(elastic[("rescaled", steps)]["gain_t"])[oblique]
        assert np.all(gain <= max(head_on, normal.max()) + ENERGY_TOL)
    assert max(elastic[("total", 4000)]["gain_t"][1:6]) > 1e-6


@pytest.mark.slow  # the same 89-angle sweep as the test above (13 s): CI runs it with the slow set
def test_the_incremental_spring_gives_yades_elastic_oblique_impacts(elastic):
    """data/yade/oblique_elastic.json (YADE 2023.02a, the same impacts on a hertzian facet, t_H/500): the
    incremental spring, YADE's law, gives its e_t and omega R/v_t0 within YADE_TOL (absolute; measured
    1.3e-2 at 1 deg, below 5e-3 from 5 deg), where the total and the rescaled springs are off by up to 0.19 and 0.26 at 1-4 deg."""
    rows = [r for r in rows_of(load_json("oblique_elastic.json")["rows"]) if r["obstacle"] == "facet"]
    k = np.array([int(r["angle_deg"]) for r in rows])
    y_et = np.array([r["e_t"] for r in rows])
    y_w = np.array([r["omega_after"] * 2.5e-3 / r["v_t0"] for r in rows])
    dev = {}
    for spring in SPRINGS:
        run = elastic[(spring, 500)]
        dev[spring] = np.maximum(np.abs(np.array(run["e_t"])[k] - y_et), np.abs(np.array(run["omega_R"])[k] - y_w))
    assert dev["incremental"].max() <= YADE_TOL
    assert dev["incremental"][k >= 5].max() <= 5e-3
    assert dev["total"].max() > 2 * YADE_TOL and dev["rescaled"].max() > 2 * YADE_TOL


def test_the_setting_is_named_in_scenes_and_identities_only_off_its_default():
    assert "tangential_spring" not in config.load("", is_text=True).to_toml()
    cfg = config.load('[numerics]\ntangential_spring = "rescaled"\n', is_text=True)
    assert 'tangential_spring = "rescaled"' in cfg.to_toml()
    assert model_id.model_identity(cfg) == f"hertz-mindlin-{model_id.LAW_VERSION}/elastic_cap/rescaled"
    assert model_id.model_identity(config.load("", is_text=True)) == f"hertz-mindlin-{model_id.LAW_VERSION}/elastic_cap"
