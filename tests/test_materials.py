"""Materials and effective contact properties: the derived numbers of MODEL.md and the damping maps.

Numbers quoted in MODEL.md with k significant digits are checked to half a unit of their last digit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pyclog import Material, Scene
from pyclog.core import materials as mat
from pyclog.core.constants import SQRT_5_6

GLASS = Material()  # the paper's Table 1: 2500 kg/m^3, 70 GPa, nu = 0.25, e = 0.8, mu = 0.2
R = 0.5e-3  # d = 1 mm


def quoted(value, text):
    """value agrees with the number `text` (as printed) to half a unit of its last digit."""
    digits = text.split("e")[0]
    decimals = len(digits.split(".")[1]) if "." in digits else 0
    exponent = int(text.split("e")[1]) if "e" in text else 0
    half_unit = 0.5 * 10.0 ** (exponent - decimals)
    return abs(value - float(text)) <= half_unit * (1 + 1e-12)


def test_table1_defaults():
    assert (GLASS.density, GLASS.young, GLASS.poisson, GLASS.restitution, GLASS.friction) == (
        2500.0, 70e9, 0.25, 0.8, 0.2)


def test_grain_mass():
    scene = Scene(positions=[[0.0, 0.0, 0.0]], radii=R)
    assert quoted(scene.masses[0], "1.309e-6")
    assert scene.masses[0] == pytest.approx(2500 * 4 / 3 * math.pi * R**3, rel=1e-15)


def test_moduli():
    assert GLASS.shear_modulus == pytest.approx(28e9, rel=1e-15)  # 70 / (2 x 1.25) GPa, exact
    assert quoted(mat.effective_young(GLASS, GLASS) / 1e9, "37.33")
    assert mat.effective_young(GLASS, GLASS) == pytest.approx(70e9 / (2 * (1 - 0.25**2)), rel=1e-15)
    assert quoted(mat.effective_shear(GLASS, GLASS) / 1e9, "8.0")
    assert mat.effective_shear(GLASS, GLASS) == pytest.approx(8e9, rel=1e-15)


def test_effective_values_are_symmetric_and_mixed():
    a = Material("a", young=7e7, poisson=0.2, restitution=0.5, friction=0.3)
    b = Material("b", young=2e8, poisson=0.35, restitution=0.9, friction=0.6)
    y_ab = 1 / ((1 - 0.2**2) / 7e7 + (1 - 0.35**2) / 2e8)
    g_ab = 1 / (2 * (2 - 0.2) * 1.2 / 7e7 + 2 * (2 - 0.35) * 1.35 / 2e8)
    assert mat.effective_young(a, b) == mat.effective_young(b, a) == pytest.approx(y_ab, rel=1e-14)
    assert mat.effective_shear(a, b) == mat.effective_shear(b, a) == pytest.approx(g_ab, rel=1e-14)
    table = Scene(positions=[[0, 0, 0], [0, 0, 2e-3]], radii=R, materials=(a, b), material=[0, 1]).pair_table()
    assert np.array_equal(table, table.transpose(1, 0, 2))  # symmetric bit for bit
    assert table[0, 1, 2] == pytest.approx(mat.beta_paper(0.7), rel=1e-15)  # mean restitution
    assert table[0, 1, 3] == pytest.approx(0.45, rel=1e-15)  # mean friction


def test_beta_of_paper():
    assert quoted(mat.beta_paper(0.8), "-0.07085")
    assert mat.beta_paper(1.0) == 0.0
    for e in (0.05, 0.3, 0.7, 0.99):
        b = mat.beta_paper(e)
        assert -1 < b < 0
        # inverse: e = exp(pi beta / sqrt(1 - beta^2))
        assert math.exp(math.pi * b / math.sqrt(1 - b * b)) == pytest.approx(e, rel=1e-14)


def test_rayleigh_time():
    assert quoted(mat.rayleigh_time(GLASS, R), "5.12e-7")
    assert quoted(Scene(positions=[[0, 0, 0]], radii=R).rayleigh_time, "5.12e-7")
    assert quoted(mat.rayleigh_time(Material(young=70e6), R), "1.6e-5")  # grows as E^(-1/2)
    # the paper's step is about one Rayleigh time and is accepted
    Scene(positions=[[0, 0, 0]], radii=R, dt=5e-7)


@pytest.mark.parametrize("speed, text", [(0.01, "7.5e-6"), (0.1, "4.7e-6"), (1.0, "3.0e-6"), (5.0, "2.2e-6")])
def test_hertz_contact_duration(speed, text):
    m = Scene(positions=[[0, 0, 0]], radii=R).masses[0]
    t = mat.hertz_contact_duration(mat.effective_young(GLASS, GLASS), R / 2, m / 2, speed)
    assert quoted(t, text)


def elastic_collision(young_eff, radius_eff, mass_eff, speed):
    """(duration, peak overlap) of m* x'' = -4/3 Y* sqrt(R*) x^(3/2), x(0) = 0, x'(0) = v, integrated."""
    k = 4.0 / 3.0 * young_eff * math.sqrt(radius_eff)

    def out(_t, y):
        return y[0]

    def turn(_t, y):
        return y[1]

    out.terminal, out.direction = True, -1
    sol = solve_ivp(lambda _t, y: [y[1], -k / mass_eff * max(y[0], 0.0) ** 1.5], (0, 1.0), [0.0, speed],
                    events=(out, turn), rtol=1e-12, atol=1e-20, method="DOP853", max_step=1e-7, first_step=1e-12)
    return float(sol.t_events[0][0]), float(sol.y_events[1][0][0])


def test_hertz_formulas_against_integration():
    """The closed forms (2.8683 (m*^2/(R* Y*^2 v))^(1/5), (15 m* v^2/(16 Y* sqrt R*))^(2/5)) are those of
    the integrated elastic Hertz impact; the constant 2.8683 is given to 5 digits (1e-5 relative)."""
    m = Scene(positions=[[0, 0, 0]], radii=R).masses[0]
    y = mat.effective_young(GLASS, GLASS)
    for speed in (0.01, 1.0):
        t, peak = elastic_collision(y, R / 2, m / 2, speed)
        assert mat.hertz_contact_duration(y, R / 2, m / 2, speed) == pytest.approx(t, rel=2e-5)
        assert mat.hertz_peak_overlap(y, R / 2, m / 2, speed) == pytest.approx(peak, rel=1e-6)


@pytest.mark.parametrize("e", [0.05, 0.1, 0.3, 0.5, 0.8, 0.95, 0.99])
def test_paper_beta_is_exact_when_attractive(e):
    """With an attractive end of contact the paper's beta(e) gives exactly e (the ODE is solved to
    rtol 1e-11, so 1e-8 is a safe bound)."""
    assert mat.restitution_of_beta(mat.beta_paper(e), clamped=False) == pytest.approx(e, abs=1e-8)
    assert mat.beta_calibrated(e, clamped=False) == mat.beta_paper(e)


@pytest.mark.parametrize("e", [0.1, 0.3, 0.5, 0.8, 0.95])
def test_calibrated_beta_gives_e_when_clamped(e):
    beta = mat.beta_calibrated(e, clamped=True)
    assert beta < 0
    assert mat.restitution_of_beta(beta, clamped=True) == pytest.approx(e, abs=1e-8)


def test_clamping_with_the_paper_beta_gives_too_large_e():
    """Why the calibrated map exists: clamped contacts end early and keep more energy
    (materials.py quotes 0.81 for 0.8 and 0.25 for 0.1)."""
    assert mat.restitution_of_beta(mat.beta_paper(0.8), clamped=True) == pytest.approx(0.808, abs=1e-3)
    assert mat.restitution_of_beta(mat.beta_paper(0.1), clamped=True) == pytest.approx(0.253, abs=1e-3)
    assert mat.beta_calibrated(1.0, clamped=True) == 0.0


@pytest.mark.parametrize("clamped", [False, True])
def test_restitution_of_beta_matches_dimensional_collision(clamped):
    """restitution_of_beta integrates a scaled equation; integrating MODEL.md's dimensional law,
    m* x'' = -(4/3 Y* sqrt(R* x) x + 2 sqrt(5/6) |beta| sqrt(2 Y* m* sqrt(R* x)) x'), for glass at 1 m/s
    must give the same e (both solved to ~1e-10; tolerance 1e-7)."""
    m = Scene(positions=[[0, 0, 0]], radii=R).masses[0] / 2
    y, r = mat.effective_young(GLASS, GLASS), R / 2
    beta = -0.3

    def force(x, v):
        x = max(x, 0.0)
        f = 4 / 3 * y * math.sqrt(r * x) * x + 2 * SQRT_5_6 * abs(beta) * math.sqrt(2 * y * m * math.sqrt(r * x)) * v
        return max(f, 0.0) if clamped else f

    def end(_t, s):
        return force(s[0], s[1]) if clamped and s[0] > 1e-15 else s[0]

    end.terminal, end.direction = True, -1
    sol = solve_ivp(lambda _t, s: [s[1], -force(s[0], s[1]) / m], (1e-12, 1e-3), [1e-12, 1.0], events=end,
                    method="DOP853", rtol=1e-11, atol=1e-22, max_step=2e-8)
    e = -float(sol.y_events[0][0][1])
    assert e == pytest.approx(mat.restitution_of_beta(beta, clamped), abs=1e-7)
