"""What a new user meets in the first hour: the validation scenes from a wheel, the figures' legends,
the report's words, the command's help and errors, and the words of an interrupted run."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pyclog import cli
from pyclog.analysis import analyze, figures, load_records
from pyclog.datafiles import stored_campaigns


@pytest.fixture
def drawn(monkeypatch):
    """Every figure analyze() draws, kept open: {file name: Figure}."""
    kept = {}
    save = figures._save

    def keep(fig, path):
        kept[str(path).rsplit("/", 1)[-1]] = fig
        return save(fig, path)

    monkeypatch.setattr(figures, "_save", keep)
    return kept


def _check_lines(name, fig):
    """Every line drawn is in the legend, and every legend entry draws something (2+ points, or a marker)."""
    from matplotlib.lines import Line2D

    for ax in fig.axes:
        in_containers = {id(a) for c in ax.containers for a in c.get_children()}
        for line in ax.get_lines():
            if id(line) in in_containers or (line.get_linestyle() == "None" and line.get_marker() in ("None", "", None)):
                continue
            assert not line.get_label().startswith("_"), f"{name}: an unlabelled line ({line.get_linestyle()})"
        handles, labels = ax.get_legend_handles_labels()
        for h, label in zip(handles, labels, strict=True):
            if isinstance(h, Line2D) and h.get_marker() in ("None", "", None):
                assert len(h.get_xdata()) >= 2, f"{name}: the legend shows '{label}' but the line has one point"


def test_every_line_of_the_figures_is_labelled_and_drawn_even_with_three_runs(tmp_path, drawn):
    records = load_records(stored_campaigns()["small-fig5"])
    analyze(records, tmp_path / "all", n_boot=20)
    one = [r for r in records if r["config"] == records[0]["config"]]
    analyze(one[:3], tmp_path / "three", n_boot=20)  # three runs of one configuration
    analyze(load_records(stored_campaigns()["small-fig6"]), tmp_path / "angles", n_boot=20)
    assert {"fig3_ps_tails.png", "fig5_mean_size_vs_D.png", "fig7_critical_angle.png"} <= set(drawn)
    for name, fig in drawn.items():
        _check_lines(name, fig)


def test_the_report_says_what_an_unrecorded_contact_model_means(tmp_path):
    records = load_records(stored_campaigns()["small-fig5"])
    assert all(not r.get("model") for r in records)  # stored before the model was recorded
    analyze(records[:50], tmp_path, n_boot=10, draw=False)
    text = (tmp_path / "report.md").read_text()
    assert "contact model: not recorded (50 runs stored before pyclog recorded it: the contact law before the " \
           "sliding rule was fixed, hertz-mindlin-1)" in text
    assert "unknown (" not in text


def test_the_validation_scenes_come_from_the_yade_references_when_the_scene_files_are_absent():
    """A wheel has no validation/ folder: the scene is the one stored with YADE's runs of it, the same
    experiment as the repository's file."""
    import dataclasses
    from pathlib import Path

    from pyclog.validation.common import HOPPER_SCENES
    from pyclog.validation.hopper import scene_key

    for sc in HOPPER_SCENES:
        assert sc.toml.exists()
        away = dataclasses.replace(sc, toml=Path("/nonexistent") / sc.toml.name)
        assert scene_key(away.config().to_toml()) == scene_key(sc.config().to_toml())
        assert away.scene_file == sc.scene_file == f"validation/{sc.toml.name}"


def _pyclog(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "pyclog.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_pyclog_alone_shows_the_commands_and_fails():
    out = _pyclog()
    assert out.returncode == 2 and "run" in out.stderr and "devices" in out.stderr and out.stdout == ""


def test_every_option_and_command_has_help():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        if p.add_help:  # the pass-through commands print their own help
            assert p.description, f"`pyclog {name}` has no description"
        for a in p._actions:
            if a.option_strings and a.dest != "help":
                assert a.help, f"`pyclog {name} {a.option_strings[0]}` has no help text"


def test_campaign_list_gives_whole_descriptions(capsys):
    assert cli.main(["campaign", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4
    for line in lines:
        assert line.rstrip().endswith((".", ")")), f"a description cut short: {line!r}"


def test_a_long_campaign_estimate_says_what_to_do():
    from pyclog.cli_campaign import estimate_advice

    assert estimate_advice(3600) == ""
    advice = estimate_advice(1703.7 * 86400)
    assert "GPU" in advice and "--estimate" not in advice and "small-" in advice


def test_interrupted_text_says_what_was_kept_and_how_to_resume():
    from argparse import Namespace
    from pathlib import Path

    from pyclog.cli_run import interrupted_text as _interrupted_text

    args = Namespace(out="runs.h5")
    text = _interrupted_text(args, [1, 2], [3], Path("runs.h5.checkpoint"))
    assert "2 runs of this command (seeds 1-2) in runs.h5" in text
    assert "the running batch (seeds 3) saved in runs.h5.checkpoint" in text and "run the same command again" in text
    assert "no run of this command finished" in _interrupted_text(args, [], [1], None)
    assert "nothing kept" in _interrupted_text(Namespace(out=""), [], [1], None)


def test_ctrl_c_saves_the_running_batch_and_the_rerun_resumes_from_it(tmp_path, device):
    """The first Ctrl-C stops at the next poll with the batch's checkpoint written there (not only at
    the periodic saves); the message says what was kept and how to go on; the same command resumes."""
    import os
    import signal
    import time

    from tiny_hopper import TINY

    from pyclog.results.store import read_runs

    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true"))
    cmd = [sys.executable, "-m", "pyclog.cli", "run", str(scene), "--runs", "2", "--out", "r.h5", "--progress", "lines",
           "--progress-every", "0.2", "--yes"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    err = ""
    t0 = time.monotonic()
    while "run 1 of 2" not in err and time.monotonic() - t0 < 120:  # the first run is under way
        err += proc.stderr.readline()
    proc.send_signal(signal.SIGINT)
    out, rest = proc.communicate(timeout=120)
    err += rest
    assert proc.returncode == 130, err
    assert "stopping at the next poll" in err and "pyclog: interrupted: no run of this command finished" in err, err
    # the checkpoint is named by the store's real path (links resolved)
    saved = f"the running batch (seeds 1) saved in {(tmp_path / 'r.h5.checkpoint').resolve()}"
    assert saved in err and "run the same command again" in err
    assert (tmp_path / "r.h5.checkpoint").exists()
    again = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    assert "resuming seed 1 from checkpoint" in again.stderr
    assert sorted(r["seed"] for r in read_runs(tmp_path / "r.h5")) == [1, 2]


def test_every_relative_link_of_the_readme_and_docs_resolves():
    import re
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    bad = []
    for md in [repo / "README.md", *sorted((repo / "docs").rglob("*.md"))]:
        for target in re.findall(r"\]\(([^)\s]+)\)", md.read_text()):
            if "://" in target or target.startswith("#"):
                continue
            if not (md.parent / target.split("#")[0]).exists():
                bad.append(f"{md.relative_to(repo)}: {target}")
    assert not bad, bad


def test_the_readme_opens_with_the_two_commands():
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", text, re.S)
    assert blocks[0].strip() == "bash .ci/setup && .venv/bin/pyclog run"
    assert blocks[1].strip() == "bash .ci/setup && .venv/bin/python -m pytest -q -n 2"
    assert len(text.splitlines()) < 80  # short: the rest is in docs/


def test_expected_precision_warnings_become_one_note_and_others_pass(capsys):
    import warnings

    from pyclog.errors import PrecisionWarning
    from pyclog.hopper.precision_note import noted_precision_warnings

    with pytest.warns(UserWarning, match="another"):
        with noted_precision_warnings("the checks' own scenes"):
            for _ in range(3):
                warnings.warn("float32 cannot resolve this overlap", PrecisionWarning, stacklevel=1)
            warnings.warn("another warning", UserWarning, stacklevel=1)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("note: 3 float32 precision warnings about the checks' own scenes")
    assert "site-packages" not in err and ".py" not in err


def test_snapshots_without_vtk_are_refused_before_any_work(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "vtkmodules.vtkIOXML", None)  # as if VTK were not installed
    code = cli.main(["run", "--preset", "small", "--snapshots", str(tmp_path / "s"), "--out", str(tmp_path / "r.h5")])
    err = capsys.readouterr().err
    assert code == 2 and "pip install vtk" in err and "pyclog-dem[vtk]" in err and "estimate" not in err
    assert not (tmp_path / "r.h5").exists()
