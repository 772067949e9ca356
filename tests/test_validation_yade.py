"""pyclog against the stored YADE 2023.02a references (data/yade/; no YADE needed): the quick checks of
`pyclog validate` (contact forces, restitution), each with the tolerance stated in pyclog/validation/.

Every check is run once (module fixture, ~10 s of CPU on PoCL); each test asserts one group.
validation/README.md explains every difference between the two laws that a tolerance cites.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pyclog.core import materials as mat
from pyclog.core.backends import REFERENCE
from pyclog.core.impact import Impact, run_impacts
from pyclog.validation import common, forces, hopper, restitution

CALIBRATION_CHECK = "pyclog clamped+calibrated can represent every e of the reference"


@pytest.fixture(scope="module")
def quick(device):
    if not device.double_fp_config:
        pytest.skip("the YADE comparison is made in float64; this device has no fp64")
    ctx = common.Context(device=device)
    return ctx, forces.check_contact_forces(ctx), restitution.check_restitution(ctx)


def _failures(ctx, group, skip=()):
    return [f"{c.name}: {c.value:.3g} > {c.tol:.3g} ({c.why})" for c in ctx.checks
            if c.group == group and not c.passed and not any(s in c.name for s in skip)]


@pytest.mark.slow
def test_contact_forces_match_yade(quick):
    """Normal force over four decades, damping at +-0.01..5 m/s, tangential path past Coulomb, lever arms."""
    ctx, _, _ = quick
    assert not _failures(ctx, "1 forces")
    names = [c.name for c in ctx.checks if c.group == "1 forces"]
    assert len(names) >= 14


@pytest.mark.slow
def test_float64_forces_agree_to_rounding_where_the_laws_coincide(quick):
    ctx, forces, _ = quick
    el = forces["elastic"]
    rel = np.abs(np.array(el["ss_pyclog"]) / np.array(el["ss_yade"]) - 1)
    assert rel.max() < 1e-12  # the same positions, the same arithmetic up to ordering
    hz = math.sqrt(common.YADE_HERTZ_FAC / (1 + common.YADE_HERTZ_FAC))
    assert np.abs(np.array(el["sw_pyclog"]) * hz / np.array(el["sw_yade"]) - 1).max() < 1e-12


@pytest.mark.slow
def test_known_law_differences_show_up_as_documented(quick):
    """YADE's incremental spring keeps F_t when only the overlap changes; pyclog's total spring scales it
    with sqrt(delta) (README item 5); YADE's wall arm is R - delta, pyclog's R - delta/2 (item 8)."""
    _, forces, _ = quick
    ratios = forces["overlap_change"]["ratios"]
    assert ratios[0] == pytest.approx(math.sqrt(2.0), rel=1e-6)  # delta 1e-3 R -> 2e-3 R
    assert ratios[1] == pytest.approx(math.sqrt(0.7), rel=1e-6)  # -> 0.7e-3 R
    la = forces["lever_arm"]
    for k, d in enumerate(la["delta_over_R"]):
        assert la["pyclog"]["wall"][k] == pytest.approx(1 - d / 2, rel=1e-12)
        assert la["yade"]["sphere_wall"][k] == pytest.approx(1 - d, rel=1e-8)


@pytest.mark.slow
def test_restitution_matches_yade(quick):
    """e, contact duration and peak overlap at t_H/200 and at 5e-7 s, clamped (like YADE) and attractive."""
    ctx, _, _ = quick
    assert not _failures(ctx, "2 restitution")


@pytest.mark.slow
def test_clamped_calibration_covers_every_reference_e(quick):
    """e = 0.1 needs beta < -1 with the clamped force (beta = -1.243): the root bracket must reach it."""
    ctx, _, _ = quick
    check = next(c for c in ctx.checks if CALIBRATION_CHECK in c.name)
    assert check.passed, check.why


@pytest.mark.slow
def test_paper_map_is_exact_only_with_the_attractive_force(quick):
    _, _, res = quick
    for y, p in res["py"]["attractive+paper|fine"]:
        assert p["e_measured"] == pytest.approx(y["e_target"], rel=2e-3)
    clamped = {y["e_target"]: p["e_measured"] for y, p in res["py"]["clamped+paper|fine"]}
    assert clamped[0.1] > 0.25 and clamped[0.8] > 0.805  # the clamp keeps energy that the pull would take


def test_continuous_impact_elastic_limit_is_analytic_hertz():
    """beta = 0: e = 1, peak overlap (5/4)^(2/5) delta_0 and duration 2.94328 delta_max / v_0 (Hertz),
    in units of delta_0 = (m* v0^2 / K)^(2/5) and t_0 = delta_0 / v0; the ODE is solved to rtol 1e-11."""
    hertz_time = 2 * 0.4 * math.gamma(0.4) * math.gamma(0.5) / math.gamma(0.9)
    for clamped in (False, True):
        e, duration, peak = restitution.continuous_impact(0.0, clamped)
        assert e == pytest.approx(1.0, abs=1e-9)
        assert peak == pytest.approx(1.25**0.4, rel=1e-9)
        assert duration == pytest.approx(hertz_time * 1.25**0.4, rel=1e-8)


@pytest.mark.parametrize("e_target, clamped", [(0.3, False), (0.8, False), (0.3, True), (0.8, True)])
def test_continuous_impact_is_the_limit_of_the_reference_integrator(e_target, clamped):
    """The continuous solution (scipy's DOP853 on the scaled ODE) against the float64 NumPy reference
    (velocity Verlet, pyclog.core.reference, through the impact harness) at t_H/2000 and t_H/4000: the
    reference's e error is first order in dt (the damping uses the predicted velocity), so it at least
    halves with the step, and at t_H/4000 it is below 2e-4 relative (measured 1.2e-6 to 1.4e-5, largest
    for e = 0.3 attractive; 2.4-3.3 per halving)."""
    glass = common.glass(e_target, 0.0)
    beta = mat.beta_calibrated(e_target, clamped) if clamped else mat.beta_paper(e_target)
    e_cont = restitution.continuous_impact(beta, clamped)[0]
    im = Impact("sw", glass, 0.5e-3, 1.0, wall=glass)
    errors = []
    for steps in (2000, 4000):
        r = run_impacts([im], im.hertz()[0] / steps, "clamped" if clamped else "attractive",
                        "calibrated" if clamped else "paper", device=REFERENCE, allow_large_dt=True)[0]
        errors.append(abs(r["e_measured"] - e_cont) / e_cont)
    assert errors[1] < 2e-4, errors
    assert errors[1] < errors[0] / 1.8, errors  # at least first order


@pytest.mark.parametrize("scene", common.HOPPER_SCENES, ids=lambda sc: sc.key)
def test_stored_hopper_reference_is_the_validation_scene(scene):
    """data/yade/hopper_small.json (hopper_tail.json) was made from validation/hopper_small.toml (hopper_tail.toml),
    each of the scene's seeds once, every run from pyclog's fill."""
    from pyclog.hopper import config
    from pyclog.hopper.fill import random_fill

    data = json.loads((common.DATA / scene.yade_json).read_text())
    cfg = config.load(scene.toml)
    assert hopper.scene_key(data["scene_toml"]) == hopper.scene_key(cfg.to_toml())
    # YADE's file is matched to the scene as YADE ran it; pyclog's sample of a scene with pyclog_changes
    # (the facet walls) to that scene
    base = [sc for sc in common.HOPPER_SCENES if not sc.pyclog_changes]
    assert hopper.scene_of(data["scene_toml"], base) is (scene if not scene.pyclog_changes else common.HOPPER_SMALL)
    assert hopper.scene_of(scene.pyclog_config().to_toml(), common.HOPPER_SCENES) is scene
    seeds = [r["seed"] for r in data["runs"]]
    assert seeds == list(range(scene.seeds[0], scene.seeds[1]))  # each seed once (the files join two jobs)
    for run in data["runs"][:3] + data["runs"][-3:]:
        pos, diam, vel = random_fill(cfg, run["seed"])
        assert [pos.sum(), vel.sum(), diam.sum()] == pytest.approx(run["fill_checksum"], rel=1e-9)


def test_yade_runs_from_yade_own_fills_are_of_the_scene_and_not_pyclog_fills():
    """data/yade/hopper_tail_yadefill.json: validation/hopper_tail.toml in YADE from YADE's own fills
    (hopper.py --fill yade), each of the scene's seeds once; its fills are not pyclog's."""
    from pyclog.hopper import config
    from pyclog.hopper.fill import random_fill

    scene = common.HOPPER_TAIL
    data = json.loads((common.DATA / scene.yade_own_fill_json).read_text())
    cfg = config.load(scene.toml)
    assert hopper.scene_key(data["scene_toml"]) == hopper.scene_key(cfg.to_toml())
    assert data["parameters"]["fill"] == "yade"
    assert [r["seed"] for r in data["runs"]] == list(range(scene.seeds[0], scene.seeds[1]))
    for run in data["runs"][:3]:
        pos, diam, vel = random_fill(cfg, run["seed"])
        assert run["fill_checksum"][2] == pytest.approx(diam.sum(), rel=1e-9)  # the same grains
        assert abs(run["fill_checksum"][0] - pos.sum()) > 1e-6  # placed elsewhere


def test_own_fill_statistics_count_and_test_the_drained_fraction():
    """Check 5's comparison of each code from its own fill, on made-up runs with known counts."""
    from scipy import stats

    cfg = common.HOPPER_TAIL.config()

    def runs(n_drained, n):
        return [{"end_reason": "drained" if k < n_drained else "clogged", "clogged": k >= n_drained,
                 "avalanche_size": 200 if k < n_drained else 1 + k % 30, "wall_s": 1.0, "seed": k + 1} for k in range(n)]

    own = {"scene_toml": cfg.to_toml(), "parameters": {"fill": "yade"}, "runs": runs(40, 300)}
    same = {"runs": runs(60, 300)}
    st = hopper.own_fill_statistics(own, same, runs(90, 300), cfg)
    assert (st["yade_own"]["drained"], st["yade_same"]["drained"], st["pyclog"]["drained"]) == (40, 60, 90)
    assert st["drained_fisher_p"] == pytest.approx(stats.fisher_exact([[40, 260], [90, 210]]).pvalue)
    assert st["drained_fisher_p"] < 1e-4 and st["fill_effect_yade_p"] > 0.01
    assert st["yade_own"]["drained_ci"][0] < 40 / 300 < st["yade_own"]["drained_ci"][1]
    with pytest.raises(RuntimeError, match="regenerate"):
        hopper.own_fill_statistics(dict(own, parameters={"fill": "pyclog"}), same, runs(9, 30), cfg)


def test_regenerate_makes_each_yade_file_once():
    from pyclog.validation.yade import yade_jobs

    jobs = yade_jobs(quick=False)
    names = [j[0] for j in jobs]
    assert len(names) == len(set(names))
    own = next(j for j in jobs if j[0] == common.HOPPER_TAIL.yade_own_fill_json)
    assert own[2][-2:] == ["--fill", "yade"] and "hopper_tail.toml" in own[1][1]


def test_validated_hopper_scenes_are_told_apart():
    """Each pyclog sample is matched to the scene it was made from; a changed scene matches none."""
    from pyclog.hopper import config

    small, tail = (config.load(sc.toml) for sc in (common.HOPPER_SMALL, common.HOPPER_TAIL))
    facets = common.HOPPER_FACETS.pyclog_config()
    assert hopper.scene_of(facets.to_toml(), common.HOPPER_SCENES) is common.HOPPER_FACETS
    assert hopper.scene_of(small.to_toml(), common.HOPPER_SCENES) is common.HOPPER_SMALL
    assert hopper.scene_of(tail.to_toml(), common.HOPPER_SCENES) is common.HOPPER_TAIL
    assert hopper.scene_of(tail.to_toml(), [common.HOPPER_SMALL]) is None
    changed = small.with_changes({"protocol.clog_time": 0.1})
    assert hopper.scene_of(changed.to_toml(), common.HOPPER_SCENES) is None
    assert [sc.name for sc in common.HOPPER_SCENES] == ["hopper", "hopper_tail", "hopper_facets"]
    assert [sc.group for sc in common.HOPPER_SCENES] == ["4 hopper", "5 hopper tail", "6 hopper facets"]


def test_validate_refuses_unknown_hopper_scenes_and_foreign_samples(tmp_path, capsys):
    """Bad options are refused before any check runs: an unknown scene name (argparse, exit 2) and a sample
    made from no chosen scene (exit 2, naming the file)."""
    from pyclog.hopper import config
    from pyclog.validation.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--hopper-scenes", "small,big"])
    assert exc.value.code == 2 and "unknown big (allowed: small, tail, facets)" in capsys.readouterr().err
    sample = tmp_path / "sample.json"
    sample.write_text(json.dumps({"scene_toml": config.load(common.HOPPER_TAIL.toml).to_toml(), "runs": []}))
    assert main(["--hopper-scenes", "small", "--hopper-from", str(sample)]) == 2
    assert "sample.json: made from none of the chosen hopper scenes (hopper_small.toml)" in capsys.readouterr().err


def test_hopper_statistics_on_identical_and_shifted_samples():
    rng = np.random.default_rng(3)
    runs = [{"avalanche_size": int(s), "clogged": True, "end_reason": "clogged", "open_time_s": 0.1, "clog_time_s": 0.1}
            for s in rng.geometric(0.08, 300)]
    same = hopper.hopper_statistics(runs, runs)
    assert same["ks"]["p"] > 0.99 and same["chi2"]["p"] > 0.99
    shifted = [dict(r, avalanche_size=2 * r["avalanche_size"]) for r in runs]
    diff = hopper.hopper_statistics(runs, shifted)
    assert diff["ks"]["p"] < 1e-3 and diff["chi2"]["p"] < 1e-3


def test_hopper_statistics_compare_the_tail():
    """The tail rows: s >= N/3 and s >= the user's threshold, over all runs. Moving 5% of one sample's
    runs to a drained s = 150 of N = 300 leaves KS at p > 0.05 on the clogged runs (they are censored) but
    Fisher's test on s >= 100 rejects (15 of 300 against 0)."""
    rng = np.random.default_rng(3)
    runs = [{"avalanche_size": int(s), "clogged": True, "end_reason": "clogged", "open_time_s": 0.1, "clog_time_s": 0.1}
            for s in rng.geometric(0.15, 300)]
    same = hopper.hopper_statistics(runs, runs, n_grains=300, tail_threshold=40)
    assert [t["threshold"] for t in same["tail_fractions"]] == [100, 40]
    assert all(t["fisher_p"] == 1.0 for t in same["tail_fractions"])
    drained = [dict(r, avalanche_size=150, clogged=False, end_reason="drained") if k % 20 == 0 else r
               for k, r in enumerate(runs)]
    diff = hopper.hopper_statistics(runs, drained, n_grains=300, tail_threshold=40)
    assert diff["ks"]["p"] > 0.05
    t100 = diff["tail_fractions"][0]
    assert (t100["a"]["k"], t100["b"]["k"]) == (0, 15) and t100["fisher_p"] < 1e-3


def test_the_facets_check_does_not_name_the_faceting_as_a_difference():
    """Check 6 runs pyclog on YADE's own facets: its reading names the shared-edge rule, not the faceting,
    and the small hopper's (analytic walls) still names the faceting."""
    from pyclog.validation.report import hopper_discussion

    rng = np.random.default_rng(3)
    runs = [{"avalanche_size": int(s), "clogged": True, "end_reason": "clogged", "open_time_s": 0.1, "clog_time_s": 0.1,
             "exit_times_s": list(np.linspace(0.0, 0.1, int(s)))} for s in rng.geometric(0.08, 300)]
    st = hopper.hopper_statistics(runs, runs, n_grains=300)
    same = hopper_discussion(st, same_facets=("walls.layout", "yade") in common.HOPPER_FACETS.pyclog_changes)
    other = hopper_discussion(st, same_facets=("walls.layout", "yade") in common.HOPPER_SMALL.pyclog_changes)
    assert "Both codes ran on the same flat facets" in same and "YADE's walls are flat facets" not in same
    assert "YADE's walls are flat facets" in other and "same flat facets" not in other
