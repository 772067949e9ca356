"""The "step" damping map (pyclog.core.damping_step): beta calibrated for velocity Verlet at the scene's dt.

- its scalar replica of the integrator is the kernel's arithmetic: the restitution and the contact
  steps of head-on impacts agree with the OpenCL kernels (float64) and the float64 reference to 1e-11
  (measured: 3e-13; the replica computes in the scaled units delta_0, t_0, the engine in SI, so only
  rounding separates them);
- at the paper's step (glass, 70 GPa, dt = 5e-7 s, R = 0.5 mm: 6.0 steps per contact at 1 m/s) the
  requested e = 0.8 comes back on average over the phase of first touch to 1e-6 at the reference
  speed, and within the band stated in docs/tradeoff/choosing.md over a 16 x range of speeds;
- it refuses (a ParameterError naming the field) where no beta can: too few steps per contact for
  the engine, or more damping than the step can follow;
- the model identity names it; the paper's and the calibrated map keep theirs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pyclog import Material
from pyclog.core import damping_step as ds
from pyclog.core import materials as mat
from pyclog.core.backends import REFERENCE
from pyclog.core.impact import Impact, run_impacts
from pyclog.core.scene import Scene
from pyclog.errors import ParameterError

R = 0.5e-3
PAPER_DT = 5e-7
GLASS = Material(young=70e9, restitution=0.8, friction=0.0)
NORMAL_FORCES = ("attractive", "clamped")


def impacts(speed, phases, geom="ss"):
    return [Impact(geom, GLASS, R, speed, wall=GLASS if geom == "sw" else None, phase=float(p)) for p in phases]


def run(ims, normal_force, damping_map, device=None, **options):
    res = run_impacts(ims, PAPER_DT, normal_force, damping_map, device=device, precision="float64",
                      allow_large_dt=True, refuse=False, **options)
    assert all(r["ended"] for r in res)
    return np.array([r["e_measured"] for r in res]), np.array([r["contact_steps"] for r in res])


@pytest.mark.parametrize("normal_force", NORMAL_FORCES)
@pytest.mark.parametrize("device", [None, REFERENCE], ids=["opencl-float64", "reference"])
def test_the_replica_integrates_as_the_engine(normal_force, device):
    """Sphere-sphere at 1 and 5 m/s, sphere-wall at 1 m/s, 8 phases, the paper's beta and the step map's."""
    clamped = normal_force == "clamped"
    phases = ds.phase_grid(8)
    for geom, speed in (("ss", 1.0), ("ss", 5.0), ("sw", 1.0)):
        ims = impacts(speed, phases, geom)
        y, r_eff, m_eff = ims[0].effective()
        h = ds.scaled_step(PAPER_DT, y, r_eff, m_eff, speed)
        for damping_map in ("paper", "step"):
            e_run, steps_run = run(ims, normal_force, damping_map, device, damping_speed=2.0)
            beta = mat.beta_paper(0.8) if damping_map == "paper" else Scene(
                positions=[[0, 0, 0], [1, 0, 0]], radii=R, materials=(GLASS,), dt=PAPER_DT, allow_large_dt=True,
                normal_force=normal_force, damping_map="step", damping_speed=2.0).pair_table()[0, 0, 2]
            e_rep, steps_rep, _ = ds.discrete_impact(beta, h, phases, clamped)
            assert np.abs(e_run - e_rep).max() < 1e-11, (geom, speed, damping_map)
            assert (steps_run == steps_rep).all()


@pytest.mark.parametrize("normal_force", NORMAL_FORCES)
@pytest.mark.parametrize("device", [None, REFERENCE], ids=["opencl-float64", "reference"])
def test_the_requested_e_at_six_steps_per_contact(normal_force, device, measurements):
    """OpenCL float64 and the reference, 16 phases (those of the calibration), damping_speed 1 m/s (6.0 steps per contact):
    the mean e is 0.8 to 1e-6 there; from 0.25 to 4 m/s (7.9 to 4.5 steps) the mean stays within
    0.8 +- 0.02 and every impact within 0.8 +- 0.045 (measured: means 0.786-0.809, impacts 0.757-0.828;
    the paper's map gives a mean of 0.776 attractive, 0.786 clamped at 1 m/s)."""
    phases = ds.phase_grid()
    for speed in (0.25, 1.0, 4.0):
        e, _ = run(impacts(speed, phases), normal_force, "step", device, damping_speed=1.0)
        if speed == 1.0:
            assert abs(e.mean() - 0.8) < 1e-6
        assert abs(e.mean() - 0.8) < 0.02 and np.abs(e - 0.8).max() < 0.045, (speed, e.mean(), e.min(), e.max())
        measurements.add("step damping map, e = 0.8 at dt = 5e-7 s (glass, R = 0.5 mm, reference 1 m/s)",
                         f"{'reference' if device else 'opencl':9s} {normal_force:10s} v = {speed:4g} m/s: mean "
                         f"{e.mean():.4f}, {e.min():.4f} .. {e.max():.4f}")
    e_paper, _ = run(impacts(1.0, phases), normal_force, "paper", device)
    assert e_paper.mean() < 0.79  # the bias the map removes


def test_the_map_refuses_what_no_beta_can_give():
    def scene(dt=PAPER_DT, e=0.8, normal_force="clamped", speed=1.0):
        return Scene(positions=[[0, 0, 0], [1, 0, 0]], radii=R, materials=(Material(restitution=e),), dt=dt,
                     allow_large_dt=True, normal_force=normal_force, damping_map="step", damping_speed=speed)

    scene()  # 6 steps per contact
    with pytest.raises(ParameterError, match=r"^dt = .*steps per contact, omega dt"):
        scene(dt=2.0 * PAPER_DT)  # 3.0 steps per contact: the engine would stop the contact
    with pytest.raises(ParameterError, match=r"restitution = 0.1 .*strongest damping the step can follow"):
        scene(e=0.1)  # clamped e = 0.1 needs about 10 steps per contact
    scene(e=0.1, dt=0.5 * PAPER_DT)
    with pytest.raises(ParameterError, match="damping_speed"):
        scene(speed=0.0)
    # the boundary in steps per contact: 3.26 (omega dt = 1.25 at the undamped peak overlap)
    assert ds.beta_step(0.8, ds.ELASTIC_STEPS / 3.3, True) < 0
    with pytest.raises(ParameterError, match="omega dt"):
        ds.beta_step(0.8, ds.ELASTIC_STEPS / 3.2, True)


def test_the_continuum_limit_and_the_cache():
    """Many steps per contact: the step map tends to the calibrated one."""
    for clamped in (False, True):
        b = ds.beta_step(0.5, ds.ELASTIC_STEPS / 400, clamped)
        assert abs(b / mat.beta_calibrated(0.5, clamped) - 1) < 1e-4  # measured 3.5e-5, 3.7e-5
    hits = ds.beta_step.cache_info().hits
    ds.beta_step(0.5, ds.ELASTIC_STEPS / 400, True)
    assert ds.beta_step.cache_info().hits == hits + 1


def test_the_model_identity_names_the_step_map_only():
    from pyclog.core.model_id import model_of_scene

    plain = model_of_scene({})
    assert model_of_scene({"numerics.damping_map": "paper"}) == plain
    assert model_of_scene({"numerics.damping_map": "calibrated"}) == plain
    assert model_of_scene({"numerics.damping_map": "step"}) == plain.replace("/", "/step/", 1)


def test_the_hopper_reference_speed():
    from pyclog.hopper.config import load_dict
    from pyclog.hopper.geometry import damping_speed, hopper_top

    cfg = load_dict({"numerics": {"damping_map": "step"}})
    assert damping_speed(cfg) == pytest.approx(math.sqrt(2 * 9.81 * hopper_top(cfg)), rel=1e-12)
    cfg = load_dict({"numerics": {"damping_map": "step", "damping_speed": 0.5}})
    assert damping_speed(cfg) == 0.5
    with pytest.raises(ParameterError, match="numerics.damping_speed"):
        load_dict({"numerics": {"damping_speed": -1.0}})


def test_the_tradeoff_section_shows_every_map(tmp_path, monkeypatch):
    """`pyclog tradeoff --sections damping` on a reduced grid: every map under both normal forces, the
    step map at e = 0.8 where the others are low, refused below 3.26 steps per contact, and its files."""
    from pyclog.tradeoff import damping, main

    monkeypatch.setattr(damping, "STEPS", (3.0, 6.0))
    monkeypatch.setattr(damping, "SPEEDS", (1.0, 4.0))
    assert main(["--sections", "damping", "--out", str(tmp_path)]) == 0
    res = __import__("json").loads((tmp_path / "damping.json").read_text())
    assert {(r["normal_force"], r["map"]) for r in res["steps"]} == {(nf, m) for nf in NORMAL_FORCES for m in damping.MAPS}
    for r in res["steps"]:
        if r["steps_per_contact"] < 3.26 and r["map"] == "step":
            assert "refused" in r and "steps per contact" in r["refused"]
        elif r["map"] == "step":
            assert abs(r["e_mean"] - 0.8) < 1e-6
        elif r["steps_per_contact"] > 5:
            assert r["e_mean"] < 0.79
    text = (tmp_path / "damping.md").read_text()
    assert "| 6 |" in text and "refused" in text
    assert all((tmp_path / f).stat().st_size > 10_000 for f in ("damping_steps.png", "damping_speed.png"))


def test_a_hopper_scene_with_the_step_map():
    """The tiny hopper (7 MPa, 0.3 T_R): its one material pair gets the beta of a head-on impact at the
    free fall from the hopper's top between two grains of the mean size; a set damping_speed is used
    as given, and the scene's model identity names the map."""
    from tiny_hopper import tiny

    from pyclog.core.model_id import model_identity
    from pyclog.hopper.fill import build_scene
    from pyclog.hopper.geometry import damping_speed

    for changes in ({}, {"numerics.damping_speed": 0.3}):
        cfg = tiny(**{"numerics.damping_map": "step", "numerics.normal_force": "clamped", **changes})
        scene = build_scene(cfg, [1])
        assert scene.damping_speed == damping_speed(cfg)
        r, m = float(scene.radii.mean()), float(scene.masses.mean())
        h = ds.scaled_step(scene.dt, mat.effective_young(scene.materials[0], scene.materials[0]), r / 2, m / 2,
                           scene.damping_speed)
        assert scene.pair_table()[0, 0, 2] == ds.beta_step(0.8, round(h, 12), True)
        assert model_identity(cfg).split("/")[1] == "step"
