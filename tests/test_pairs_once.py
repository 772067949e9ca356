"""Each contact evaluated once (clkernels/forces.cl pair_forces, the history kept once per pair by its
grain of smaller id, pyclog.core.pair_lists): the history is stored once, the host's packing and
expansion of the half lists invert each other, a pair-array overflow resumes with the same bits, the
device memory is what pyclog.core.memory states, and the profile changes no result."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pyopencl as cl
import pytest
from test_device_loop import assert_same, converging_cloud, state_of

from pyclog import Simulation
from pyclog.core import engine
from pyclog.core.memory import beyond_cache, bytes_per_grain, device_bytes, largest_n
from pyclog.core.pair_lists import expand, mirrored, pack

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))


def cluster():
    import fingerprint

    return fingerprint.cluster_scene()


def test_history_is_kept_once_per_pair(device):
    """The device holds one history row per touching pair (the read-back shows both grains' copies,
    exactly opposite, with the same Coulomb mode)."""
    sim = Simulation(cluster(), device=device)
    sim.step(200)
    count, index, shear = sim._lists_by_id()
    pairs = {(i, int(index[i, k])): shear[i, k] for i in range(sim.n) for k in range(count[i])}
    loaded = [key for key, u in pairs.items() if np.any(u[:3])]
    assert len(loaded) >= 10, "the cluster has loaded contacts"
    for i, j in loaded:
        assert np.array_equal(pairs[(j, i)][:3], -pairs[(i, j)][:3]) and pairs[(j, i)][3] == pairs[(i, j)][3]
    nb = sim._nb[sim._nb_cur]
    stored = sim._read(nb["shear"], (nb["pair_cap"], sim.history_width), sim.real)
    lower = sim._read(nb["lower"], (sim.n,), np.int32)
    counts = sim._read(nb["count"], (sim.n,), np.int32)
    n_pairs = int((counts - lower).sum())
    assert n_pairs == len(pairs) // 2  # one contact per pair, none per partner
    # the build packs the blocks from contact 0 on: the first n_pairs rows are the contacts
    assert int(np.count_nonzero(np.any(stored[:n_pairs, :3] != 0, axis=1))) == len(loaded) // 2


def test_pack_and_expand_invert_each_other():
    """Random symmetric lists in a shuffled memory order: pack keeps the owner's rows, expand gives them
    back to both grains (the partner's mirrored)."""
    rng = np.random.default_rng(3)
    n, cap = 40, 12
    ids = rng.permutation(n).astype(np.int32)  # slot -> grain id
    touching = np.triu(rng.random((n, n)) < 0.15, 1)
    touching |= touching.T
    count = touching.sum(1).astype(np.int32)
    assert count.max() <= cap
    index = np.zeros((n, cap), np.int32)
    history = np.zeros((n, cap, 8))
    owner_rows = {}
    for i in range(n):
        nbrs = sorted(np.flatnonzero(touching[i]), key=lambda j: ids[j])
        index[i, : len(nbrs)] = nbrs
        for k, j in enumerate(nbrs):
            a, b = min((i, j), key=lambda s: ids[s]), max((i, j), key=lambda s: ids[s])
            row = owner_rows.setdefault((a, b), rng.normal(size=8))
            history[i, k] = row if i == a else mirrored(row)
    lower, offset, pair, shear = pack(count, index, ids, history)
    assert len(shear) == touching.sum() // 2
    listed = np.arange(cap)[None, :] < count[:, None]
    back = expand(count, lower, offset, index, pair, shear, listed, np.ones(n, bool))
    assert np.array_equal(back[listed], history[listed])
    assert np.array_equal(lower, [(ids[index[i, : count[i]]] < ids[i]).sum() for i in range(n)])


def test_pair_overflow_resumes_with_the_same_bits(device, monkeypatch):
    """Pair arrays too small for the first builds: the host grows them and the run is bitwise that of
    arrays large enough from the start (the cloud's contacts grow as it packs)."""
    scene = converging_cloud()
    big = Simulation(scene, device=device)
    big.step(1200)
    monkeypatch.setattr(engine, "PAIRS_PER_GRAIN", 0)
    small = Simulation(scene, device=device)
    first = small.pair_cap
    small.step(1200)
    assert small.pair_cap > first and first == engine.GROUP
    assert_same(state_of(big), state_of(small))


def all_buffers(sim):
    import pyopencl as cl

    seen = {}
    for value in [*vars(sim).values(), *(v for nb in sim._nb for v in nb.values())]:
        if isinstance(value, cl.Buffer):
            seen[value.int_ptr] = value.size
    return sum(seen.values())


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_device_bytes_is_what_the_engine_allocates(device, precision):
    sim = Simulation(cluster(), device=device, precision=precision)
    sim.step(300)
    sim.reorder()  # allocates the reorder scratch
    sim.force_rebuild()
    sim.force_rebuild()  # both sets at the same capacities
    assert sim._nb[0]["cap"] == sim._nb[1]["cap"] and sim._nb[0]["pair_cap"] == sim._nb[1]["pair_cap"]
    assert all_buffers(sim) == sum(sim.device_bytes().values())


def test_largest_n_inverts_device_bytes():
    per = {"cells": 0.4, "cell_cap": 8, "neighbours": 16, "contacts": 4.0}
    sizes = {"precision": "float64", "n_walls": 3}
    for memory in (16e9, 80e9):
        n = largest_n(memory, per, **sizes)
        def total(m):
            return sum(device_bytes(m, n_walls=3, n_cells=int(per["cells"] * m) + 1, cell_cap=8, nb_cap=16,
                                    pair_cap=int(4.0 * m) + 1).values())
        assert total(n) <= memory < total(n + 1)
    # the full lists (a history copy per grain of a pair) need more memory than one copy per pair
    kw = {"n_cells": 400_000, "cell_cap": 8, "nb_cap": 16, "n_walls": 3}
    assert bytes_per_grain(10**6, pair_cap=4 * 10**6, **kw) < bytes_per_grain(10**6, layout="full_lists", **kw)


def test_profile_changes_no_result_and_counts_every_launch(device):
    plain = Simulation(cluster(), device=device)
    timed = Simulation(cluster(), device=device, profile=True)
    for sim in (plain, timed):
        sim.step(250)
    assert_same(state_of(plain), state_of(timed))
    s = timed.profile.summary()["total"]
    assert s["steps"] == 250 and s["rebuilds"] == timed.rebuilds - 1  # the host's first build is not a step's
    assert {k: v["launches"] for k, v in s["kernels"].items()} == {
        name: 250 for name in ("kick_drift", "bin_grains", "build_neighbours", "pair_forces", "forces_and_kick")}
    assert s["device_s"] > 0 and abs(sum(k["share"] for k in s["kernels"].values()) - 1) < 1e-9


def test_no_result_depends_on_the_skin(device):
    """Every touching pair is listed whatever the skin and listed pairs that do not touch add nothing,
    so the skin trades builds against list length alone: two skins, the same bits (bench/skin.py)."""
    scene = converging_cloud()
    runs = []
    for skin in (0.05, 0.3):
        sim = Simulation(scene.replace(skin=skin * 2 * float(scene.radii.max())), device=device)
        sim.step(1000)
        runs.append((sim, {k: v for k, v in state_of(sim).items() if k not in ("nb_count", "nb_shear", "rebuilds")}))
    assert runs[0][0].rebuilds > 2 * runs[1][0].rebuilds  # the small skin builds far more often
    assert_same(runs[0][1], runs[1][1])
    assert runs[0][0].contact_history().keys() == runs[1][0].contact_history().keys()


def test_packing_per_group_or_per_grain_gives_the_same_bits(device):
    """The two ways a build hands out blocks of contacts (Features.group_pack: per work-group on GPUs, per
    grain on CPUs) put the contacts elsewhere in memory and change nothing else."""
    import dataclasses

    from pyclog.core.features import Features

    scene = converging_cloud()
    runs = []
    for group in (False, True):
        sim = Simulation(scene, device=device, features=dataclasses.replace(Features.of(scene), group_pack=group))
        sim.step(1000)
        runs.append(state_of(sim))
    assert_same(*runs)


def test_prefetching_changes_no_bit(device):
    """The sums' prefetch (Features.prefetch) is a hint to the caches: with it or without, the same steps
    through rebuilds (per-grain packing, as CPUs build)."""
    import dataclasses

    from pyclog.core.features import Features

    scene = converging_cloud()
    runs = []
    for prefetch in (False, True):
        sim = Simulation(scene, device=device,
                         features=dataclasses.replace(Features.of(scene), group_pack=False, prefetch=prefetch))
        assert sim.features.defines()["PYCLOG_PREFETCH"] == prefetch
        sim.step(1000)
        assert sim.rebuilds > 0
        runs.append(state_of(sim))
    assert_same(*runs)


def test_prefetch_is_chosen_where_a_step_overflows_the_cache(device, monkeypatch):
    """beyond_cache: the buffers a step reads against a cache size (linear in N, the scratch left out); the
    engine prefetches on a CPU where they overflow its cache, and not where they fit."""
    def sizes(n):
        return {"n_cells": n, "cell_cap": 8, "nb_cap": 16, "pair_cap": 4 * n}

    per = sum(device_bytes(1000, **sizes(1000)).values()) - device_bytes(1000, **sizes(1000))["reorder scratch"]
    assert beyond_cache(per - 1, 1000, "float64", **sizes(1000))
    assert not beyond_cache(per + 1, 1000, "float64", **sizes(1000))
    assert beyond_cache(per, 2000, "float64", **sizes(2000))
    scene = converging_cloud()
    assert not Simulation(scene, device=device).features.prefetch  # a few hundred grains fit any cache
    monkeypatch.setattr(engine, "beyond_cache", lambda *a, **k: True)
    gpu = bool(device.type & cl.device_type.GPU)
    assert Simulation(scene, device=device).features.prefetch == (not gpu)  # CPUs alone
