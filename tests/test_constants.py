"""One copy of each constant the kernels share with Python: pyclog.core.constants, generated into the
program prelude (device.program_source), with no second copy typed in clkernels/."""

from __future__ import annotations

import re

import numpy as np

from pyclog.core import constants
from pyclog.core import device as devmod
from pyclog.core.features import Features


def _code(source: str) -> str:
    """The kernel source without its comments."""
    return re.sub(r"/\*.*?\*/|//[^\n]*", "", source, flags=re.S)


def test_the_kernels_type_no_copy_of_a_shared_constant_and_use_each():
    code = _code(devmod.kernel_source())
    for name in constants.KERNEL_SHARED:
        assert not re.search(rf"#\s*define\s+{name}\b", code), f"clkernels/ defines {name} again"
        assert re.search(rf"\b{name}\b", code), f"{name} is shared with the kernels, which do not use it"


def test_the_kernel_reads_the_python_values_bitwise(device):
    """A kernel built with the engine's prelude writes back each shared constant: the integers and the
    reals (as float64, so SQRT_5_6 = sqrt(5/6), SPHERE_INERTIA and the mesh walls' cosines must come back as
    the very doubles)."""
    import pyopencl as cl

    ints = [n for n in constants.KERNEL_SHARED if isinstance(getattr(constants, n), int)]
    reals = [n for n in constants.KERNEL_SHARED if isinstance(getattr(constants, n), float)]
    assert reals == ["SPHERE_INERTIA", "SQRT_5_6", "MESH_MATCH_COS", "MESH_MERGE_COS"]
    prelude = devmod.program_source(Features(precision="float64")).split("/* ---- common.h")[0]
    body = "".join(f"i[{k}] = {n};\n" for k, n in enumerate(ints)) + "".join(
        f"r[{k}] = {n};\n" for k, n in enumerate(reals))
    src = prelude + ("#pragma OPENCL EXTENSION cl_khr_fp64 : enable\n__kernel void k(__global int *i, "
                     "__global double *r) {\n" + body + "}\n")
    if not device.double_fp_config:
        src = src.replace("double", "float")
    ctx, queue = devmod.context_and_queue(device)
    prog = cl.Program(ctx, src).build(options=list(devmod.BUILD_OPTIONS))
    dtype = np.float64 if device.double_fp_config else np.float32
    i_out, r_out = np.zeros(len(ints), np.int32), np.zeros(len(reals), dtype)
    i_buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, i_out.nbytes)
    r_buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, r_out.nbytes)
    prog.k(queue, (1,), None, i_buf, r_buf)
    cl.enqueue_copy(queue, i_out, i_buf)
    cl.enqueue_copy(queue, r_out, r_buf, is_blocking=True)
    assert i_out.tolist() == [getattr(constants, n) for n in ints]
    assert r_out.tolist() == [dtype(getattr(constants, n)) for n in reals]


def test_the_program_cache_key_covers_the_shared_constants(monkeypatch):
    """The build text, whose digest keys the program cache, changes with a shared constant."""
    f = Features()
    before = devmod.source_digest(f)
    monkeypatch.setattr(constants, "STUCK_STEPS", constants.STUCK_STEPS + 1)
    assert devmod.source_digest(f) != before
    assert f"#define STUCK_STEPS {constants.STUCK_STEPS}\n" in devmod.program_source(f)
