"""A run's stored scene: its own seed, its resolved "auto" values, and one configuration for one scene.

The seed picks a run of a configuration, never the configuration: `--seed 3` and a scene file saying
seed = 3 give one configuration digest and one run id; read_runs gives each run the scene that repeats
it (its seed, and a resolved note for hopper.height and numerics.dt when they are "auto"). Stores
written under the earlier digest rule (the seed in the digest) are renewed on reading: ids renamed,
configurations merged, nothing lost, a seed stored twice kept twice. No OpenCL: made-up run records.
"""

import tomllib

import h5py
import pytest
from test_store import result
from tiny_hopper import tiny

from pyclog.hopper import config
from pyclog.hopper.geometry import cone_height, damping_speed, hopper_dt, hopper_top
from pyclog.results import store as store_mod
from pyclog.results.store import make_run_id, read_runs, read_state, write_runs
from pyclog.results.store_digests import renew_digests
from pyclog.results.store_schema import Config, State


def test_the_seed_is_no_part_of_the_configuration_digest():
    one, three = tiny(), tiny(**{"protocol.seed": 3})
    assert config.config_digest(one) == config.config_digest(three)
    # the rule before: the first seed was in the digest; a seed = 1 scene keeps its digest, so the ids
    # of every store written with the default seed stay as they were
    assert config.scene_text_digest(three.to_toml(), seed_kept=True) != config.config_digest(three)
    assert config.scene_text_digest(one.to_toml(), seed_kept=True) == config.config_digest(one)
    # every other value still moves the digest
    assert config.config_digest(tiny(**{"protocol.clog_time": 0.07})) != config.config_digest(one)


def test_a_runs_scene_names_its_seed_and_the_resolved_auto_values():
    cfg = tiny()
    assert cfg["hopper"]["height"] == "auto" and cfg["numerics"]["dt"] == "auto"
    text = config.run_scene_text(cfg.to_toml(), 7)
    again = config.load(text, is_text=True)
    assert again["protocol"]["seed"] == 7
    assert again["hopper"]["height"] == "auto"  # the value it ran with: the notes are comments
    assert config.config_digest(again) == config.config_digest(cfg) == config.scene_text_digest(text)
    notes = {line.split(" = ")[0]: line for line in text.split("\n") if line.startswith(config.RESOLVED_NOTE)}
    height = float(notes["# resolved: height"].split(" = ")[1].split()[0])
    dt = float(notes["# resolved: dt"].split(" = ")[1].split()[0])
    assert height == hopper_top(cfg) - cone_height(cfg) and height > 0
    assert dt == hopper_dt(cfg)
    # the step damping map's reference speed, left out of the text at "auto", is noted under the map
    step = tiny(**{"numerics.damping_map": "step"})
    speed = [line for line in config.run_scene_text(step.to_toml(), 1).split("\n") if "damping_speed" in line]
    assert speed == [f"# resolved: damping_speed = {damping_speed(step)!r} m/s"]
    assert "damping_speed" not in text
    # a value the scene gave is not annotated
    fixed = tiny(**{"numerics.dt": 1e-6})
    assert "# resolved: dt" not in config.run_scene_text(fixed.to_toml(), 1)


def test_read_runs_gives_each_run_its_own_scene(tmp_path):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [result(1), result(3)])
    runs = {r["seed"]: r for r in read_runs(path)}
    for seed in (1, 3):
        scene = tomllib.loads(runs[seed]["scene_toml"])
        assert scene["protocol"]["seed"] == seed and runs[seed]["scene.protocol.seed"] == seed
        assert runs[seed]["run_id"] == make_run_id(config.scene_text_digest(runs[seed]["scene_toml"]), seed)


def test_a_scene_file_seed_and_the_seed_option_share_a_configuration(tmp_path):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [result(3)])  # as `pyclog run --seed 3` stores it
    with pytest.raises(store_mod.StoreError, match="already holds"):  # the same run, asked for again
        write_runs(path, tiny(**{"protocol.seed": 3}), [result(3)])
    write_runs(path, tiny(**{"protocol.seed": 3}), [result(4)])
    state = read_state(path)
    assert len(state.configs) == 1 and sorted(r["seed"] for r in state.runs.values()) == [3, 4]


def old_rule_store(path, monkeypatch, cfg, results):
    """A store written under the earlier digest rule (the scene's first seed in the digest)."""
    with monkeypatch.context() as m:
        m.setattr(store_mod, "config_digest", lambda c: config.scene_text_digest(c.to_toml(), seed_kept=True))
        m.setattr(store_mod, "renew_digests", lambda state: False)
        return write_runs(path, cfg, results)


def test_a_store_of_the_earlier_rule_is_renewed_with_nothing_lost(tmp_path, monkeypatch):
    path = tmp_path / "r.h5"
    three = tiny(**{"protocol.seed": 3})
    old_ids = old_rule_store(path, monkeypatch, three, [result(3), result(4, 5, clogged=False)])
    old_digest = config.scene_text_digest(three.to_toml(), seed_kept=True)
    assert all(rid.startswith(old_digest) for rid in old_ids)
    new_digest = config.config_digest(three)
    runs = read_runs(path)  # a reader renews in memory; the file is untouched
    assert sorted(r["run_id"] for r in runs) == [make_run_id(new_digest, 3), make_run_id(new_digest, 4)]
    assert sorted(r["avalanche_size"] for r in runs) == [3, 5]
    with h5py.File(path) as f:
        assert list(f["configs"]["0"].attrs["digest"].split()) == [old_digest]
    # the next writer rewrites it under the current rule and goes on with the same configuration
    write_runs(path, tiny(), [result(5)])
    state = read_state(path)
    assert not state.renewed and len(state.configs) == 1
    assert sorted(state.runs) == [make_run_id(new_digest, s) for s in (3, 4, 5)]
    with h5py.File(path) as f:
        assert f["configs"]["0"].attrs["digest"] == new_digest


def test_two_configurations_that_differed_only_by_seed_merge_and_keep_a_twice_stored_seed(tmp_path, monkeypatch):
    path = tmp_path / "r.h5"
    old_rule_store(path, monkeypatch, tiny(), [result(3), result(4)])
    old_rule_store(path, monkeypatch, tiny(**{"protocol.seed": 3}), [result(3, 6), result(7)])
    assert len(read_state(path).configs) == 1
    runs = read_runs(path)
    digest = config.config_digest(tiny())
    ids = sorted(r["run_id"] for r in runs)
    assert ids == sorted([make_run_id(digest, 3), make_run_id(digest, 3) + ".2", make_run_id(digest, 4),
                          make_run_id(digest, 7)])
    assert sorted(r["avalanche_size"] for r in runs if r["seed"] == 3) == [3, 6]  # both copies kept
    assert {r["config"] for r in runs} == {0}


def test_renewal_is_idempotent_and_leaves_a_current_store_alone():
    cfg = tiny()
    digest = config.config_digest(cfg)
    row = {"run_id": make_run_id(digest, 1), "config": 0, "seed": 1}
    state = State(configs=[Config(digest, cfg.to_toml())], runs={row["run_id"]: row})
    assert not renew_digests(state) and list(state.runs) == [make_run_id(digest, 1)]


def test_a_damaged_digest_is_still_refused(tmp_path):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [result(1)])
    with h5py.File(path, "r+") as f:
        import json

        g = f["configs"]["0"]
        meta = json.loads(g.attrs["meta"])
        meta["digest"] = "0123456789ab"
        g.attrs["meta"] = json.dumps(meta)
        g.attrs["crc32"] = store_mod._crc_of(meta)
    with pytest.raises(store_mod.StoreCorrupt, match="configuration 0"):
        read_state(path)
