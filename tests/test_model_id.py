"""The model identity stored with every run, and stores that would mix two contact models refused.

A store's runs made under another contact law (the previous sliding rule, or a store from before the
model was recorded: "unknown") are never mixed with new runs silently: `pyclog run` and `pyclog
campaign` refuse such a store before any work (exit 2, the store byte for byte as it was) unless told
what to do (--replace, --keep-both), or a new --out is given.
"""

import hashlib
import os
from pathlib import Path

import pytest
from test_campaign import write_campaign
from test_store import _legacy_run_store, result
from tiny_hopper import TINY, tiny

from pyclog import cli
from pyclog.core.model_id import LAW_VERSION, model_identity
from pyclog.results.campaign import load
from pyclog.results.campaign_store import CampaignStore
from pyclog.results.model_check import stale_runs
from pyclog.results.store import StoreMismatch, read_runs, read_state, write_runs

REPO = Path(__file__).resolve().parents[1]
CURRENT = f"hertz-mindlin-{LAW_VERSION}/elastic_cap"
PREVIOUS = "hertz-mindlin-1/elastic_cap"  # what a run under the previous sliding rule would say
# sha256 of the contact-law source. When this test fails, the force law changed: if results change
# (not a bitwise-neutral rewrite), bump pyclog.core.model_id.LAW_VERSION (and say what it was in the
# module's docstring); in either case record the new digest here.
# (8ccf31f...: the law split into hertz_normal / mindlin_tangential / contact_stability, bitwise the same results;
# then each term one function, twin of pyclog/core/law.py's, viscous_damping shared: bitwise the same results;
# then numerics.tangential_spring (tangential_history): the default total spring bitwise the same, 44/44 fingerprints;
# then damping_map "step" (a new form the identity names; the law's terms unchanged, 44/44 fingerprints);
# then the added terms' declarations and call sites (rolling_resistance_at): 44/44 fingerprints, rolling runs bitwise)
LAW_SOURCES = {"clkernels/hertz_mindlin.h": "f50ea647a26c853bf4d8fcacca24da5b1021674efce0c9f92aae9674456682da",
               "pyclog/core/law.py": "c7eab3687e5d3748286f1ff920bc1d1fbcd2fec0c8b3edd270dd4eb51948f103"}


def test_the_law_sources_are_those_of_the_law_version():
    for path, digest in LAW_SOURCES.items():
        assert hashlib.sha256((REPO / path).read_bytes()).hexdigest() == digest, (
            f"{path} changed: decide whether pyclog.core.model_id.LAW_VERSION ({LAW_VERSION}) must be bumped")


def test_the_identity_names_the_law_version_and_the_sliding_rule():
    assert model_identity(tiny()) == CURRENT
    assert model_identity(tiny(**{"numerics.sliding": "yade"})) == f"hertz-mindlin-{LAW_VERSION}/yade"


def made(seed, model, s=3):
    r = result(seed, s)
    r.model = model
    return r


def snapshot(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_stale_runs_are_those_another_model_computed(tmp_path):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [made(1, PREVIOUS), made(2, CURRENT)])
    write_runs(path, tiny(**{"numerics.sliding": "yade"}), [made(3, f"hertz-mindlin-{LAW_VERSION}/yade")],
               on_existing="keep-both")
    stale = stale_runs(read_state(path))
    assert list(stale.values()) == [(PREVIOUS, CURRENT)]  # a scene's own rule is not a mix: yade is current
    assert {r["seed"]: r["model"] for r in read_runs(path)} == {1: PREVIOUS, 2: CURRENT,
                                                                3: f"hertz-mindlin-{LAW_VERSION}/yade"}


def test_writing_runs_beside_another_model_is_refused_unless_asked(tmp_path):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [made(1, PREVIOUS)])
    before = snapshot(tmp_path)
    with pytest.raises(StoreMismatch, match=f"'{PREVIOUS}'.*'{CURRENT}'.*--replace or --keep-both"):
        write_runs(path, tiny(), [made(2, CURRENT)])
    assert snapshot(tmp_path) == before
    write_runs(path, tiny(), [made(2, CURRENT)], on_existing="keep-both")
    write_runs(path, tiny(), [made(1, CURRENT)], on_existing="replace")  # the stale seed overwritten
    assert {r["seed"]: r["model"] for r in read_runs(path)} == {1: CURRENT, 2: CURRENT}
    write_runs(path, tiny(), [made(3, CURRENT)])  # no stale run left: accepted as before
    assert stale_runs(read_state(path)) == {}


def _scene(tmp_path) -> Path:
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.3, open_plate="true"))
    return scene


@pytest.mark.parametrize("stored", ["previous", "legacy"])
def test_pyclog_run_refuses_a_store_of_another_model_before_any_work(tmp_path, capsys, stored):
    folder = tmp_path / "out"
    folder.mkdir()
    out = folder / "runs.h5"
    if stored == "previous":
        write_runs(out, tiny(discharge=0.3), [made(1, PREVIOUS)])
        said = f"'{PREVIOUS}'"
    else:  # a store from before the model was recorded (the pyclog-runs-1 layout)
        _legacy_run_store(out, [made(1, "")])  # that layout had no model column
        said = "unknown (stored before pyclog recorded the model)"
    before = snapshot(folder)
    code = cli.main(["run", str(_scene(tmp_path)), "--out", str(out), "--seed", "5", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert said in err and f"'{CURRENT}'" in err and "--replace or --keep-both" in err and "new --out" in err
    assert "Traceback" not in err
    assert snapshot(folder) == before  # nothing changed, no journal or lock left


def _stale_campaign_store(tmp_path, seeds):
    """A campaign store of 1 configuration x 2 seeds holding the given seeds as runs of PREVIOUS."""
    campaign = load(write_campaign(tmp_path, seeds=2, outlets='"3 d"'))
    store = tmp_path / "store.h5"
    with CampaignStore(store).writer(campaign, on_stale="keep-both") as w:
        task = campaign.tasks(set())[0]
        w.append([w.row(task, made(s, PREVIOUS).as_dict(), "test") for s in seeds])
    return tmp_path / "campaign.toml", store


def test_pyclog_campaign_refuses_to_grow_a_store_of_another_model(tmp_path, capsys):
    path, store = _stale_campaign_store(tmp_path, [1])
    before = snapshot(tmp_path)
    code = cli.main(["campaign", str(path), "--out", str(store), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and f"'{PREVIOUS}'" in err and f"'{CURRENT}'" in err and "Traceback" not in err
    assert "--replace" in err and "--keep-both" in err
    assert snapshot(tmp_path) == before
    assert cli.main(["campaign", str(path), "--out", str(store), "--replace", "--keep-both"]) == 2


def test_a_complete_campaign_of_another_model_reruns_with_nothing_to_do(tmp_path, capsys):
    path, store = _stale_campaign_store(tmp_path, [1, 2])
    before = snapshot(tmp_path)
    assert cli.main(["campaign", str(path), "--out", str(store), "--quiet", "--json"]) == 0  # nothing added
    assert '"runs_written": 0' in capsys.readouterr().out and snapshot(tmp_path) == before


def test_keep_both_then_replace_through_the_cli(tmp_path, capsys, device):
    """--keep-both runs only the missing seed beside the stale run; --replace then runs the stale run
    again under the current model: the store ends with one model."""
    path, store = _stale_campaign_store(tmp_path, [1])
    args = ["campaign", str(path), "--out", str(store), "--quiet", "--json", "--yes"]
    assert cli.main(args + ["--keep-both"]) == 0
    assert '"runs_written": 1' in capsys.readouterr().out
    assert {r["seed"]: r["model"] for r in read_runs(store)} == {1: PREVIOUS, 2: CURRENT}
    assert cli.main(args + ["--replace"]) == 0
    assert '"runs_written": 1' in capsys.readouterr().out
    runs = read_runs(store)
    assert sorted(r["seed"] for r in runs) == [1, 2] and {r["model"] for r in runs} == {CURRENT}
    assert stale_runs(read_state(store)) == {}
    assert cli.main(args) == 0 and '"runs_written": 0' in capsys.readouterr().out
    assert not os.path.exists(str(store) + ".journal")
