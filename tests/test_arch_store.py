"""The arch record stored with the run: round trip through the journal and the base (bitwise, dtypes
included), a flipped byte reported, stores without arches read as "no arch", the reader and the
analysis reading the stored arrays.

No OpenCL here: the arch records are made up with the layout of pyclog.hopper.arch (the store keeps whatever
it is given, bitwise). tests/test_snapshots.py stores the arches of real clogged runs.
"""

import h5py
import numpy as np
import pytest
from test_store import _flip, result
from tiny_hopper import tiny

from pyclog.hopper.arch import ARCH_FIELDS, ROLE_LOAD_CARRIER, as_arch, same_arch
from pyclog.results import store as store_mod
from pyclog.results.store import StoreCorrupt, StoreMismatch, Writer, read_arches, read_runs, read_state, write_runs


def made_up_arch(seed, n_grains=7, n_contacts=11, n_load=2):
    """An arch record of the stored layout with random contents (every field, every dtype)."""
    rng = np.random.default_rng(seed)
    ids = np.sort(rng.choice(150, n_grains, replace=False))
    role = rng.integers(0, 2, n_grains)
    role[:n_load] = ROLE_LOAD_CARRIER
    other = rng.choice(np.concatenate([ids, [-1]]), n_contacts)
    return as_arch({
        "grain_id": ids, "position": rng.normal(0, 1e-3, (n_grains, 3)), "radius": rng.uniform(4e-4, 6e-4, n_grains),
        "role": role, "contact_grain": rng.choice(ids, n_contacts), "contact_other": other,
        "contact_wall": np.where(other < 0, rng.integers(0, 3, n_contacts), -1),
        "contact_point": rng.normal(0, 1e-3, (n_contacts, 3)), "contact_normal": rng.normal(0, 1, (n_contacts, 3)),
        "contact_force": rng.normal(0, 1e-3, (n_contacts, 3)), "contact_normal_force": rng.uniform(0, 1e-3, n_contacts),
        "contact_slides": rng.random(n_contacts) < 0.3, "load_grains": ids[:n_load]})


def with_arch(seed, **sizes):
    r = result(seed)
    r.arch = made_up_arch(seed, **sizes)
    r.arch_load_grains = len(r.arch["load_grains"])
    return r


def runs_of_every_kind():
    """A clog with an arch, a censored run (no arch), an arch without contacts, and one with
    a single grain: the ragged lengths 0 and 1 on every axis."""
    return [with_arch(1), result(2, 5, clogged=False), with_arch(3, n_contacts=0), with_arch(4, n_grains=1, n_contacts=1,
                                                                                            n_load=1)]


def check_arches(runs, got):
    for r in runs:
        assert same_arch(got[r.seed], r.arch), r.seed


def test_arches_round_trip_bitwise_through_the_journal_and_the_base(tmp_path):
    path = tmp_path / "r.h5"
    runs = runs_of_every_kind()
    with Writer(path, "runs") as w:
        store_mod.add_runs(w, tiny(), runs[:2])
        store_mod.add_runs(w, tiny(), runs[2:])
        # the runs are in the journal now (the base is the empty one): read back from there
        assert store_mod.journal_path(path).exists()
        check_arches(runs, {r["seed"]: r["arch"] for r in read_state(path).runs.values()})
    assert not store_mod.journal_path(path).exists()  # compacted into the base
    check_arches(runs, {r["seed"]: r["arch"] for r in read_runs(path)})
    back = read_arches(path)  # the reader: clogged runs with a stored arch, by run id
    assert sorted(back) == sorted(store_mod.run_id(tiny(), s) for s in (1, 3, 4))
    for r in runs:
        if r.arch is not None:
            assert same_arch(back[store_mod.run_id(tiny(), r.seed)], r.arch)
    with h5py.File(path) as f:  # the layout the docs describe
        g = f["runs/arch"]
        assert list(g["stored"][()]) == [True, False, True, True]
        assert list(g["offsets_contact"][()]) == [0, 11, 11, 11, 12]
        assert g["position"].shape == (7 + 7 + 1, 3) and g["position"].attrs["units"] == "m"
        assert g["contact_force"].attrs["units"] == "N"


def test_a_replaced_run_takes_its_new_arch(tmp_path):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [with_arch(1)])
    new = with_arch(1)
    new.arch = made_up_arch(99, n_grains=3, n_contacts=2, n_load=1)
    write_runs(path, tiny(), [new], on_existing="replace")
    (row,) = read_runs(path)
    assert same_arch(row["arch"], new.arch) and not same_arch(row["arch"], with_arch(1).arch)


@pytest.mark.parametrize("dataset", ["contact_force", "offsets_grain", "stored"])
def test_a_flipped_byte_in_a_stored_arch_is_reported_naming_the_dataset(tmp_path, dataset):
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [with_arch(k, n_contacts=40) for k in range(1, 6)])
    with h5py.File(path) as f:
        ds = f["runs/arch"][dataset]
        offset = ds.id.get_chunk_info(0).byte_offset
    _flip(path, offset + 2, 1)
    with pytest.raises(StoreCorrupt, match=f"r.h5: dataset /runs/arch/{dataset} fails its checksum"):
        read_runs(path)


def test_a_flipped_byte_in_a_journal_arch_is_reported(tmp_path):
    path = tmp_path / "r.h5"
    w = Writer(path, "runs").__enter__()
    store_mod.add_runs(w, tiny(), [with_arch(1, n_contacts=200)])
    store_mod.add_runs(w, tiny(), [with_arch(2)])
    w._lock.release()  # as if killed: the journal stays
    jp = store_mod.journal_path(path)
    first = jp.read_bytes()
    length = int.from_bytes(first[4:8], "little")
    _flip(jp, 16 + length - 100, 1)  # inside the first record's arch arrays (its tail)
    with pytest.raises(StoreCorrupt, match="r.h5.journal: record 1 .* fails its CRC-32"):
        read_runs(path)


def test_a_store_without_arches_reads_every_run_as_without_one(tmp_path):
    """A store written before the arch was stored (no /runs/arch, no model column) reads as arch None
    and model "" (unknown); its first new commit writes the arch group with the old runs' "none"."""
    path = tmp_path / "r.h5"
    write_runs(path, tiny(), [with_arch(1), result(2)])
    with h5py.File(path, "a") as f:  # what a store of the previous version holds
        del f["runs/arch"], f["runs/model"]
    old = {r["seed"]: r for r in read_runs(path)}
    assert old[1]["arch"] is None and old[1]["model"] == "" and read_arches(path) == {}
    assert old[1]["arch_load_grains"] == 2  # the count was a column already
    with pytest.raises(StoreMismatch, match="unknown"):  # runs of an unknown model: not mixed unless asked
        write_runs(path, tiny(), [with_arch(3)])
    write_runs(path, tiny(), [with_arch(3)], on_existing="keep-both")
    new = {r["seed"]: r for r in read_runs(path)}
    assert new[1]["arch"] is None and same_arch(new[3]["arch"], with_arch(3).arch)
    assert new[1]["exit_times_s"].tobytes() == old[1]["exit_times_s"].tobytes()


def test_the_committed_legacy_stores_read_without_arches_and_model():
    from test_store import REPO

    path = REPO / "data" / "campaigns" / "results" / "small-fig5.h5"
    if not path.exists():
        pytest.skip("no committed campaign store")
    runs = read_runs(path)
    assert runs and all(r["arch"] is None and r["model"] == "" for r in runs)
    assert read_arches(path) == {}


def test_the_analysis_reads_the_stored_arches(tmp_path):
    from pyclog.analysis.arches import arch_distributions

    path = tmp_path / "r.h5"
    runs = runs_of_every_kind()
    write_runs(path, tiny(), runs)
    (row,) = arch_distributions(read_runs(path))
    assert row["n_clogged"] == 3 and row["n_arrays"] == 3 and row["counts"] == {"1": 1, "2": 2}
    assert row["mean_grains"] == pytest.approx((7 + 7 + 1) / 3) and row["mean_contacts"] == pytest.approx(12 / 3)
    slides = sum(int(r.arch["contact_slides"].sum()) for r in runs if r.arch is not None)
    assert row["sliding_fraction"] == pytest.approx(slides / 12)
    # the count comes from the stored arch when there is one (it is the arch's own load carriers)
    clone = [dict(r, arch_load_grains=5) for r in read_runs(path)]
    assert arch_distributions(clone)[0]["counts"] == {"1": 1, "2": 2}


def test_the_arch_layout_names_its_units_and_refuses_a_bad_record():
    assert set(ARCH_FIELDS) <= {k.split("/", 1)[1] for k in store_mod.COLUMN_DOCS if k.startswith("arch/")}
    bad = dict(made_up_arch(1))
    bad["contact_force"] = bad["contact_force"][:-1]
    with pytest.raises(ValueError, match="contact_force"):
        as_arch(bad)
    del bad["radius"]
    with pytest.raises(ValueError, match="radius"):
        as_arch(bad)
