"""The kernels compile for NVIDIA and AMD GPUs, without a GPU: every precision x feature combination.

pyclog has been run on PoCL (a CPU) only; a GPU driver's compiler is stricter and different (address
spaces, implicit conversions, double support). clang-15 compiles OpenCL C for the targets the GPU
drivers use, so each combination of build switches is compiled here with the very text the engine
builds (`device.program_source`) for

* NVIDIA, `-target nvptx64-nvidia-nvcl` (PTX, what NVIDIA's OpenCL driver consumes), and
* AMD, `-target amdgcn-amd-amdhsa -mcpu=gfx90a` (MI200's ISA; `-nogpulib`: no device library needed),

at -O2 (the optimiser runs, so code it cannot lower fails here), failing on any warning (-Werror,
and stderr must be empty). The combinations come from the `Features` dataclass itself, so a new switch
is covered the day it is added. clang-15 is installed by `.ci/setup`; without it the test skips, naming it.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import shutil
import subprocess
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from pyclog.core import constants, law, walls
from pyclog.core import device as devmod
from pyclog.core.features import Features
from pyclog.core.scene import PRECISIONS
from pyclog.core.walls import SHAPES

CLANG = "clang-15"
COMMON = ["-cl-std=CL1.2", "-Xclang", "-finclude-default-header", "-O2", "-S", "-Werror"]
TARGETS = {
    "nvidia": ["-target", "nvptx64-nvidia-nvcl"],
    "amd": ["-target", "amdgcn-amd-amdhsa", "-mcpu=gfx90a", "-nogpulib"],
}


# Switches enumerated apart from the full product: their other values, and the switches whose code
# they share (every other switch compiled in). The sliding rule changes only the friction branch of the
# contact law, which no wall switch touches: each of its other values is compiled with friction on,
# over every precision x damping x attractive. The tangential spring's update (incremental, rescaled) is
# in the same friction branch, beside the sliding rule: compiled with friction on, over damping x
# attractive x each sliding rule. The law's added terms (rolling resistance, ...: pyclog.core.law.added_terms)
# are torques beside the friction branch, in the grain and the wall loops: every non-empty set of them
# compiled with friction on, over damping x attractive x no walls / every wall shape (a new term is
# covered the day it registers).
# Packing a build's contacts per grain (CPUs) instead of per work-group touches only the build: compiled
# with friction on, in every precision.
ADDED = tuple(t.switch for t in law.added_terms())
OTHER_VALUES = {
    "group_pack": ((False,), {"friction": (True,)}),
    "sliding": (("yade",), {"friction": (True,), "damping": (False, True), "attractive": (False, True)}),
    "spring": (("incremental", "rescaled"), {"friction": (True,), "damping": (False, True), "attractive": (False, True),
                                             "sliding": ("elastic_cap", "yade")}),
    "terms": (tuple(itertools.chain.from_iterable(itertools.combinations(ADDED, k) for k in range(1, len(ADDED) + 1))),
              {"friction": (True,), "damping": (False, True), "attractive": (False, True), "walls": ((), tuple(SHAPES))}),
}


def wall_subsets() -> list[tuple[str, ...]]:
    """Every subset of the registered wall shapes (pyclog.core.walls.SHAPES): a new shape is covered
    the day it registers."""
    kinds = list(SHAPES)
    return [tuple(k for k, on in zip(kinds, mask, strict=True) if on)
            for mask in itertools.product((False, True), repeat=len(kinds))]


def every_combination() -> list[Features]:
    """Every precision x every value of each boolean switch of Features x every subset of the wall
    shapes (2^k x 2^shapes x 3 builds) with the switches of OTHER_VALUES at their defaults, then each
    other value of those with the switches it interacts with."""
    fields = dataclasses.fields(Features)
    switches = [f.name for f in fields if f.type in (bool, "bool") and f.name not in OTHER_VALUES]
    others = [f.name for f in fields if f.name not in ("precision", "walls") and f.name not in switches]
    assert set(others) == set(OTHER_VALUES), "a switch outside the full product needs its values in OTHER_VALUES"
    combos = [Features(precision=p, walls=walls, **dict(zip(switches, values, strict=True)))
              for p in PRECISIONS for values in itertools.product((False, True), repeat=len(switches))
              for walls in wall_subsets()]
    for name, (values, with_switches) in OTHER_VALUES.items():
        rest = {k: True for k in switches if k not in with_switches}  # every other feature compiled in
        if "walls" not in with_switches:
            rest["walls"] = tuple(SHAPES)
        for value in values:
            for p in PRECISIONS:
                for chosen in itertools.product(*with_switches.values()):
                    combos.append(Features(precision=p, **rest, **dict(zip(with_switches, chosen, strict=True)),
                                           **{name: value}))
    return combos


def _compile(job):
    target, index, path = job
    out = path.with_suffix(f".{target}.s")
    cmd = [CLANG, *COMMON, *TARGETS[target], str(path), "-o", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    ok = proc.returncode == 0 and not proc.stderr.strip() and out.stat().st_size > 0
    return target, index, ok, proc.stderr.strip()


@pytest.mark.skipif(shutil.which(CLANG) is None,
                    reason=f"{CLANG} is not installed (apt-get install clang-15): the GPU cross-compile check cannot run")
@pytest.mark.slow
def test_every_feature_combination_compiles_for_nvidia_and_amd(measurements):
    combos = every_combination()
    n_switches = len(dataclasses.fields(Features)) - 2 - len(OTHER_VALUES)  # less precision and walls
    extra = sum(len(values) * math.prod(len(v) for v in w.values()) for values, w in OTHER_VALUES.values())
    assert len(combos) == len(PRECISIONS) * (2 ** n_switches * 2 ** len(SHAPES) + extra)
    assert len({devmod.program_source(f) for f in combos}) == len(combos)  # no build repeated
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for k, features in enumerate(combos):
            p = Path(tmp) / f"prog{k}.cl"
            p.write_text(devmod.program_source(features))
            paths.append(p)
        jobs = [(t, k, paths[k]) for k in range(len(combos)) for t in TARGETS]
        with ThreadPoolExecutor(max_workers=max(os.cpu_count() or 1, 1)) as pool:
            results = list(pool.map(_compile, jobs))
    elapsed = time.perf_counter() - t0
    failures = [f"{target} {combos[k]}:\n{err[:2000]}" for target, k, ok, err in results if not ok]
    measurements.add("cross-compile", f"{len(jobs)} clang-15 -O2 builds ({len(combos)} feature sets x "
                     f"{len(TARGETS)} targets) in {elapsed:.1f} s on {os.cpu_count()} cores")
    assert not failures, f"{len(failures)} of {len(jobs)} GPU builds failed or warned:\n" + "\n\n".join(failures[:5])


def test_the_source_compiled_is_the_source_built():
    """The cross-compiled text is the engine's build text: the defines of the features, the constants
    shared with Python (pyclog.core.constants), then the kernels."""
    f = Features(precision="mixed", friction=False, walls=("cone",))
    src = devmod.program_source(f)
    assert src.endswith(devmod.kernel_source())
    prelude = src[: len(src) - len(devmod.kernel_source())].splitlines()
    switches = [f"#define {k} {v}" for k, v in sorted(f.defines().items())]
    shared = [f"#define {k} {v}" for k, v in {**constants.kernel_defines(), **walls.kernel_defines()}.items()]
    terms = law.kernel_prelude(()).rstrip("\n").splitlines()
    dispatch = prelude[-1 - len(terms)]
    assert prelude == switches + shared + [walls.kernel_dispatch(("cone",)).rstrip("\n")] + terms
    assert "cone_contact" in dispatch and "plane_contact" not in dispatch
    assert "#define PYCLOG_MIXED 1" in prelude and "#define PYCLOG_FRICTION 0" in prelude
    assert "#define STATUS_UNRESOLVED 64" in prelude and "#define WALL_KIND_CONE 3" in prelude
