"""pyclog clogstudy: the settings grid, the paired tail statistics and the report, on constructed runs.

(The trajectories shared by all settings are tested in test_clog_criteria: watched criteria leave a
run bitwise unchanged and a watched copy of the scene criterion decides as the run did.)
"""

import pytest
from tiny_hopper import tiny

from pyclog.clogstudy import main, render, settings, summarize, verdicts
from pyclog.errors import ParameterError


def test_settings_grid():
    crits = settings(tiny())
    assert len(crits) == 18
    c = crits["global ct=0.2 e=0.0001"]
    assert (c.name, c.clog_time, c.clog_energy) == ("global", 0.2, 1e-4)
    assert crits["local ct=0.05 v=0.03"].rest_speed == 0.03


def fake_runs(n=200, moved=20):
    """Reference: 10 runs in the tail (s = 150 drained, N = 300); setting "late": the same plus `moved`
    runs that went on to the tail (a paired shift); setting "same": identical to the reference."""
    runs = {}
    for k in range(n):
        ref = {"s": 150, "reason": "drained"} if k < 10 else {"s": 5 + k % 7, "reason": "clogged"}
        late = {"s": 160, "reason": "drained"} if k < 10 + moved else ref
        runs[k] = {"scene": {**ref, "restarts": 0}, "same": {**ref, "restarts": 0}, "late": {**late, "restarts": 0}}
    return runs


def test_summary_paired_test_finds_a_shifted_tail_and_not_a_copy():
    st = summarize(fake_runs(), ["same", "late"], 300, 40)
    assert st["thresholds"] == [100, 40]
    same, late = st["settings"]["same"], st["settings"]["late"]
    assert same["paired"][0]["mcnemar_p"] == 1.0 and same["tails"][0]["fisher_p_vs_reference"] == 1.0
    assert (late["tails"][0]["k"], st["settings"]["scene"]["tails"][0]["k"]) == (30, 10)
    assert late["paired"][0]["in_tail_only_here"] == 20 and late["paired"][0]["in_tail_only_in_reference"] == 0
    assert late["paired"][0]["mcnemar_p"] < 1e-5  # 2 * 0.5^20
    text = "\n".join(verdicts(st))
    assert "`late`" in text and "`same`" not in text
    md = render(st, {"scene": "x.toml", "n_grains": 300, "outlet_d": 3.0, "theta_deg": 0.0, "command": "c", "wall_s": 60,
                     "device": "cpu", "precision": "float64", "load": "1", "reference_label": "local"})
    assert "Size of this study: 200 runs" in md and "| late |" in md


@pytest.mark.parametrize("argv, field", [(["--runs", "0"], "--runs"), (["--clog-times", "0.1,-1"], "--clog-times"),
                                         (["--rest-speeds", "fast"], "--rest-speeds"),
                                         (["--tail-threshold", "0"], "--tail-threshold")])
def test_bad_arguments_name_the_option(argv, field, tmp_path, capsys):
    """Refused before any work, naming the option: by the study's checks (ParameterError) or, for a number
    out of its range, at parsing (exit 2, pyclog.errors.in_range)."""
    try:
        main([*argv, "--out", str(tmp_path)])
    except ParameterError as exc:
        assert field in str(exc)
    except SystemExit as stop:
        assert stop.code == 2 and f"argument {field}" in capsys.readouterr().err
    else:
        pytest.fail(f"{argv} was accepted")
