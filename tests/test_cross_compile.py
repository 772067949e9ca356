"""The kernels compile for NVIDIA and AMD GPUs, without a GPU: every precision x feature combination.

pyclog has been run on PoCL (a CPU) only; a GPU driver's compiler is stricter and different (address
spaces, implicit conversions, double support). clang-15 compiles OpenCL C for the targets the GPU
drivers use, so each combination of build switches is compiled here with the very text the engine
builds (`device.program_source`) for

* NVIDIA, `-target nvptx64-nvidia-nvcl` (PTX, what NVIDIA's OpenCL driver consumes), and
* AMD, `-target amdgcn-amd-amdhsa -mcpu=gfx90a` (MI200's ISA; `-nogpulib`: no device library needed),

failing on any warning (-Werror, and stderr must be empty), in two passes:

* every combination through the front end for each target (`-fsyntax-only`: parsing and the target's
  semantic checks, where address spaces, conversions and double support are judged and every warning
  is raised; 0.05-0.08 s a build), and
* code generation at -O2 (the optimiser and the target's back end run, so code it cannot lower fails
  here; 0.5-1.4 s a build) for a covering set: every pair of switch values in at least one build
  (`covering_combinations`, greedy), and in every precision the build with every switch on and the one
  with every switch off. The back end sees each function a switch adds; a failure that needs three
  switches at once, and only in code generation, would pass here.

The combinations come from the `Features` dataclass itself, so a new switch is covered the day it is
added. clang-15 is installed by `.ci/setup`; without it the two slow tests skip, naming it.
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
from functools import cache
from pathlib import Path

import pytest

from pyclog.core import constants, law, walls
from pyclog.core import device as devmod
from pyclog.core.features import Features
from pyclog.core.scene import PRECISIONS
from pyclog.core.walls import SHAPES

CLANG = "clang-15"
COMMON = ["-cl-std=CL1.2", "-Xclang", "-finclude-default-header", "-Werror"]
PASSES = {"front end": ["-fsyntax-only"], "code generation": ["-O2", "-S"]}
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
# Packing a build's contacts per grain (CPUs) instead of per work-group touches only the build, and
# prefetching (CPUs) only the sums: each compiled with friction on, in every precision.
ADDED = tuple(t.switch for t in law.added_terms())
OTHER_VALUES = {
    "group_pack": ((False,), {"friction": (True,)}),
    "prefetch": ((True,), {"friction": (True,)}),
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


@cache
def factors() -> tuple[tuple[str, tuple], ...]:
    """The build switches as factors of a covering design: (name, values), a wall shape and an added term
    each a factor of its own (in or out)."""
    out = [("precision", tuple(PRECISIONS))]
    for f in dataclasses.fields(Features):
        if f.name in ("precision", "walls", "terms"):
            continue
        if f.type in (bool, "bool"):
            out.append((f.name, (False, True)))
        else:  # a choice: its default first, then the values OTHER_VALUES lists
            out.append((f.name, (f.default, *OTHER_VALUES[f.name][0])))
    out += [(f"wall:{k}", (False, True)) for k in SHAPES]
    out += [(f"term:{t}", (False, True)) for t in ADDED]
    return tuple(out)


def _needs_friction(name: str, value) -> bool:
    """A value compiled only inside the friction branch (as OTHER_VALUES builds them: with friction on)."""
    if name.startswith("term:"):
        return bool(value)
    return name in ("sliding", "spring") and value != dict(factors())[name][0]


def _consistent(row: dict) -> bool:
    return row.get("friction", True) or not any(_needs_friction(k, v) for k, v in row.items())


def row_of(f: Features) -> dict:
    """A build as factor values (features_of's inverse)."""
    return {"precision": f.precision, **{k.name: getattr(f, k.name) for k in dataclasses.fields(Features)
                                         if k.name not in ("precision", "walls", "terms")},
            **{f"wall:{k}": k in f.walls for k in SHAPES}, **{f"term:{t}": t in f.terms for t in ADDED}}


def pairs_of(row: dict) -> set:
    """The pairs of (factor, value) a (partial) build holds, each in factor order as required_pairs() holds it."""
    names = [name for name, _ in factors() if name in row]
    return {((m, row[m]), (n, row[n])) for i, m in enumerate(names) for n in names[i + 1:]}


def features_of(row: dict) -> Features:
    return Features(precision=row["precision"], walls=tuple(k[5:] for k, v in row.items() if k.startswith("wall:") and v),
                    terms=tuple(k[5:] for k, v in row.items() if k.startswith("term:") and v),
                    **{k: v for k, v in row.items() if ":" not in k and k != "precision"})


def required_pairs() -> set:
    """Every pair of values of two factors that some consistent build holds."""
    fs = factors()
    return {((a, x), (b, y)) for i, (a, xs) in enumerate(fs) for b, ys in fs[i + 1:] for x in xs for y in ys
            if _consistent({a: x, b: y})}


def covering_combinations() -> list[Features]:
    """Builds that hold every required pair at least once (a greedy covering design: each build starts
    from the first pair not yet held and takes for each further factor the value that holds most new
    pairs with the factors already set; deterministic), then in every precision the build with every
    switch on and the one with every switch off."""
    fs = factors()
    order = {name: k for k, (name, _) in enumerate(fs)}

    def gain(row, name, value, left):  # the pairs not yet held that name = value adds to row
        return len(pairs_of({**row, name: value}) & left)

    todo = sorted(required_pairs(), key=lambda p: (order[p[0][0]], order[p[1][0]], str(p)))
    left = set(todo)
    rows = []
    while left:
        (a, x), (b, y) = next(p for p in todo if p in left)
        row = {a: x, b: y}
        for name, values in fs:
            if name not in row:
                row[name] = max((v for v in values if _consistent({**row, name: v})),
                                key=lambda v, name=name, row=row: gain(row, name, v, left))
        rows.append(row)
        left -= pairs_of(row)
    combos = [features_of(r) for r in rows]
    for p in PRECISIONS:
        combos += [Features(precision=p, friction=True, damping=True, attractive=True, group_pack=True,
                            walls=tuple(SHAPES), terms=ADDED),
                   Features(precision=p, friction=False, damping=False, attractive=False, group_pack=False, walls=())]
    return list(dict.fromkeys(combos))


def test_the_covering_builds_hold_every_pair_of_switch_values():
    """Every consistent pair of two switches' values is in some build compiled to code, and the set stays
    small (a handful of builds, against the full product's hundreds)."""
    combos = covering_combinations()
    held = set()
    for f in combos:
        row = row_of(f)
        assert _consistent(row) and features_of(row) == f
        held |= pairs_of(row)
    assert required_pairs() <= held
    assert ((("friction", False), ("sliding", "yade"))) not in required_pairs()  # compiled with friction on only
    assert len(combos) < len(every_combination()) / 10


def _compile(job):
    target, index, path, flags = job
    out = path.with_suffix(f".{target}.s")
    cmd = [CLANG, *COMMON, *flags, *TARGETS[target], str(path), "-o", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    ok = proc.returncode == 0 and not proc.stderr.strip() and ("-fsyntax-only" in flags or out.stat().st_size > 0)
    return target, index, ok, proc.stderr.strip()


def _compile_all(combos, stage: str, measurements):
    """Compile each build for every target through stage (a key of PASSES); assert none failed or warned."""
    assert len({devmod.program_source(f) for f in combos}) == len(combos)  # no build repeated
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for k, features in enumerate(combos):
            p = Path(tmp) / f"prog{k}.cl"
            p.write_text(devmod.program_source(features))
            paths.append(p)
        jobs = [(t, k, paths[k], PASSES[stage]) for k in range(len(combos)) for t in TARGETS]
        with ThreadPoolExecutor(max_workers=max(os.cpu_count() or 1, 1)) as pool:
            results = list(pool.map(_compile, jobs))
    elapsed = time.perf_counter() - t0
    failures = [f"{target} {combos[k]}:\n{err[:2000]}" for target, k, ok, err in results if not ok]
    measurements.add(f"cross-compile, {stage}", f"{len(jobs)} clang-15 {' '.join(PASSES[stage])} builds ({len(combos)} "
                     f"feature sets x {len(TARGETS)} targets) in {elapsed:.1f} s on {os.cpu_count()} cores")
    assert not failures, f"{len(failures)} of {len(jobs)} GPU builds failed or warned:\n" + "\n\n".join(failures[:5])


NO_CLANG = f"{CLANG} is not installed (apt-get install clang-15): the GPU cross-compile check cannot run"


@pytest.mark.skipif(shutil.which(CLANG) is None, reason=NO_CLANG)
@pytest.mark.slow
def test_every_feature_combination_passes_the_gpu_front_ends(measurements):
    combos = every_combination()
    n_switches = len(dataclasses.fields(Features)) - 2 - len(OTHER_VALUES)  # less precision and walls
    extra = sum(len(values) * math.prod(len(v) for v in w.values()) for values, w in OTHER_VALUES.values())
    assert len(combos) == len(PRECISIONS) * (2 ** n_switches * 2 ** len(SHAPES) + extra)
    _compile_all(combos, "front end", measurements)


@pytest.mark.skipif(shutil.which(CLANG) is None, reason=NO_CLANG)
@pytest.mark.slow
def test_the_covering_builds_compile_to_gpu_code(measurements):
    _compile_all(covering_combinations(), "code generation", measurements)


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
