"""The fast random fill is the one-by-one fill (fill version 1), bit for bit.

`fill.random_fill` computes the sequential rule of `fill.random_fill_one_by_one` (attempt by
attempt, each kept if it overlaps no grain kept before) in numpy batches for equal grains and in a tight
loop for unequal ones. Stored references (the YADE hopper runs) carry checksums of version 1 fills, and
runs are compared seed by seed, so the fills must be identical, not merely alike: every array is
compared with `np.array_equal`, no tolerance.
"""

import numpy as np
import pytest
from tiny_hopper import tiny

from pyclog.errors import ParameterError
from pyclog.hopper import presets
from pyclog.hopper.fill import random_fill, random_fill_one_by_one

CASES = {
    # the paper's bed (equal grains, many rejections late in the fill)
    "paper-flat-D3": ("paper-flat-D3", {}),
    # equal grains at the densest fill allowed (most rejections)
    "dense-equal": ("small", {"protocol.fill_fraction": 0.35}),
    # unequal grains: the position of an attempt depends on the grain it is for
    "spread": ("small", {"grains.size_spread": 0.3, "protocol.fill_fraction": 0.35, "numerics.allow_large_dt": True}),
    "tiny": (None, {}),
}


def _config(case):
    name, changes = CASES[case]
    cfg = tiny() if name is None else presets.get(name)
    return cfg.with_changes(changes) if changes else cfg


@pytest.mark.parametrize("case", list(CASES))
def test_fast_fill_equals_the_one_by_one_fill_bitwise(case):
    cfg = _config(case)
    for seed in (1, 7) if case != "paper-flat-D3" else (3,):
        fast, slow = random_fill(cfg, seed), random_fill_one_by_one(cfg, seed)
        for a, b, what in zip(fast, slow, ("positions", "diameters", "velocities"), strict=True):
            assert a.shape == b.shape and np.array_equal(a, b), f"{case} seed {seed}: {what} differ"


def test_fill_without_overlap_in_region():
    cfg = _config("spread")
    pos, diam, _ = random_fill(cfg, 5)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    contact = 0.5 * (diam[:, None] + diam[None])
    np.fill_diagonal(d, np.inf)
    assert (d >= contact).all()
    assert len(np.unique(diam)) == len(diam)  # unequal grains indeed


def test_an_impossible_fill_is_refused_naming_the_field(monkeypatch):
    """Too few attempts to place every grain: the same error as the one-by-one fill, same count placed."""
    import pyclog.hopper.fill as fill_module

    cfg = _config("dense-equal")
    n = cfg["grains"]["count"]
    monkeypatch.setattr(fill_module, "_attempt_limit", lambda n: n // 2)
    messages = []
    for fill in (random_fill, random_fill_one_by_one):
        with pytest.raises(ParameterError, match="grains.count") as err:
            fill(cfg, 1)
        messages.append(str(err.value))
    assert messages[0] == messages[1] and "could place only" in messages[0] and f"{n // 2} grains" not in messages[0]
