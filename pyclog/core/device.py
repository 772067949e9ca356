"""OpenCL devices: listing, choosing, and building pyclog's program (cached per device and features).

A device is chosen by ``PYCLOG_DEVICE`` (an index from ``pyclog devices`` or part of a device or
platform name), by argument, or by default: the first GPU, else the first CPU. A device whose
compiler cannot build a trivial kernel is skipped with a note (the PyPI PoCL 3.0 ships LLVM 14,
which does not know some recent CPUs and then fails with "unknown target CPU 'generic'").
"""

from __future__ import annotations

import hashlib
import os
import warnings
from dataclasses import dataclass
from functools import cache, lru_cache
from pathlib import Path

from pyclog import datafiles
from pyclog.core import constants, law, walls
from pyclog.errors import DeviceError

KERNEL_FILES = ("common.h", "walls.h", "hertz_mindlin.h", "mesh.h", "cells.cl", "integrate.cl", "forces.cl", "step_block.cl",
                "observe.cl", "reorder.cl")

NO_DEVICE_HELP = (
    "no OpenCL device found. Install an OpenCL driver: `pip install 'pyclog-dem[pocl]'` "
    "(that is `pip install pocl-binary-distribution`: PoCL, a CPU driver from PyPI) or, on Debian/Ubuntu, "
    "`apt-get install pocl-opencl-icd`; "
    "GPUs need their vendor's OpenCL driver."
)


def _cl():
    try:
        import pyopencl as cl
    except ImportError as exc:  # pragma: no cover - dependency is mandatory
        raise DeviceError(f"pyopencl is not installed ({exc}); `pip install pyopencl`") from exc
    return cl


@dataclass(frozen=True)
class DeviceInfo:
    index: int
    platform: str
    name: str
    kind: str  # "GPU", "CPU", "other"
    fp64: bool
    driver: str
    compute_units: int
    memory_mb: int

    def describe(self) -> str:
        return (f"[{self.index}] {self.name} ({self.kind}, {self.compute_units} CU, {self.memory_mb} MiB, "
                f"fp64 {'yes' if self.fp64 else 'no'}) on {self.platform}, driver {self.driver}")


def _all_devices():
    cl = _cl()
    out = []
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        platforms = []
    for p in platforms:
        try:
            devs = p.get_devices()
        except cl.Error:
            continue
        out.extend(devs)
    return out


def _info(index, dev) -> DeviceInfo:
    cl = _cl()
    t = dev.type
    kind = "GPU" if t & cl.device_type.GPU else "CPU" if t & cl.device_type.CPU else "other"
    return DeviceInfo(index, dev.platform.name.strip(), dev.name.strip(), kind, bool(dev.double_fp_config),
                      dev.driver_version.strip(), dev.max_compute_units, dev.global_mem_size // 2**20)


def list_devices() -> list[DeviceInfo]:
    """Every OpenCL device on every platform, in a stable order."""
    return [_info(k, d) for k, d in enumerate(_all_devices())]


@cache
def _builds(index: int) -> bool:
    cl = _cl()
    dev = _all_devices()[index]
    try:
        ctx = cl.Context([dev])
        cl.Program(ctx, "__kernel void probe(__global int *a) { a[0] = 1; }").build()
        return True
    except cl.Error as exc:
        warnings.warn(f"skipping OpenCL device {dev.name.strip()!r} on {dev.platform.name.strip()!r}: "
                      f"it cannot build kernels ({str(exc).strip().splitlines()[-1][:200]})", stacklevel=3)
        return False


def select_device(spec: str | int | None = None):
    """The pyopencl.Device for spec (index or name fragment), $PYCLOG_DEVICE, or the default."""
    devices = _all_devices()
    if not devices:
        raise DeviceError(NO_DEVICE_HELP)
    spec = os.environ.get("PYCLOG_DEVICE") if spec is None else spec
    infos = list_devices()
    if spec is not None and str(spec).strip() != "":
        s = str(spec).strip()
        if s.isdigit():
            k = int(s)
            if k >= len(devices):
                raise DeviceError(f"device index {k} does not exist; `pyclog devices` lists 0..{len(devices) - 1}")
            return devices[k]
        matches = [i for i in infos if s.lower() in (i.name + " " + i.platform).lower()]
        if not matches:
            raise DeviceError(f"no OpenCL device matches {s!r}; `pyclog devices` lists: "
                              + "; ".join(i.describe() for i in infos))
        for m in matches:
            if _builds(m.index):
                return devices[m.index]
        raise DeviceError(f"the device(s) matching {s!r} cannot build OpenCL kernels")
    for kind in ("GPU", "CPU", "other"):
        for i in infos:
            if i.kind == kind and _builds(i.index):
                return devices[i.index]
    raise DeviceError("no OpenCL device can build kernels. " + NO_DEVICE_HELP)


def usable_devices() -> list[DeviceInfo]:
    """The devices that build kernels, GPUs first (the order workers are given devices in)."""
    infos = list_devices()
    order = {"GPU": 0, "CPU": 1, "other": 2}
    return sorted((i for i in infos if _builds(i.index)), key=lambda i: (order[i.kind], i.index))


def device_label(dev) -> str:
    return f"{dev.name.strip()} ({dev.platform.name.strip()})"


def device_description(dev) -> str:
    """device_label with the driver's version, as a run records its device: the same seed gives the same
    bits only on the same device, precision and driver."""
    return f"{device_label(dev)}, driver {dev.driver_version.strip()}"


def default_precision(dev) -> str:
    """float64 where the device supports it, else float32."""
    return "float64" if dev.double_fp_config else "float32"


def check_precision(dev, precision: str):
    if precision in ("float64", "mixed") and not dev.double_fp_config:
        raise DeviceError(f"precision {precision} was asked for, but {device_label(dev)} has no fp64 support; "
                          "use precision = 'float32' or another device (`pyclog devices`)")


def kernel_dir() -> Path:
    """Where the OpenCL sources are: $PYCLOG_KERNELS, the installed package data, or clkernels/."""
    if os.environ.get("PYCLOG_KERNELS"):
        return Path(os.environ["PYCLOG_KERNELS"])
    return datafiles.find("clkernels", KERNEL_FILES[0]).parent


@lru_cache(maxsize=1)
def kernel_source() -> str:
    d = kernel_dir()
    parts = []
    for name in KERNEL_FILES:
        parts.append(f"/* ---- {name} ---- */\n" + (d / name).read_text())
    return "\n".join(parts)


def constants_prelude() -> str:
    """The `#define` lines of the constants the kernels share with Python (pyclog.core.constants, then
    the wall shapes' ids, pyclog.core.walls), in their order there: the kernels keep no copy of their own."""
    shared = {**constants.kernel_defines(), **walls.kernel_defines()}
    return "".join(f"#define {k} {v}\n" for k, v in shared.items())


def program_source(features) -> str:
    """The OpenCL program text built for features: one `#define` line per switch, the shared
    constants, the wall shapes' dispatch and the added terms' call sites (pyclog.core.law.kernel_prelude),
    then the kernels.

    The one place the build text is assembled: the cross-compile test (NVIDIA and AMD targets) compiles
    exactly this string, and the program cache key is its digest."""
    prelude = "".join(f"#define {k} {v}\n" for k, v in sorted(features.defines().items()))
    return (prelude + constants_prelude() + walls.kernel_dispatch(features.walls) + law.kernel_prelude(features.terms)
            + kernel_source())


# -cl-kernel-arg-info: the kernels report their parameter names, by which the host binds them (kernel_args.py)
BUILD_OPTIONS = ("-cl-std=CL1.2", "-cl-kernel-arg-info")


def source_digest(features) -> str:
    """The digest of the whole build text of features: switches, shared constants and kernels."""
    return hashlib.sha256(program_source(features).encode()).hexdigest()[:16]


_contexts: dict = {}
_programs: dict = {}


def context_and_queue(dev):
    cl = _cl()
    key = dev.int_ptr
    if key not in _contexts:
        ctx = cl.Context([dev])
        _contexts[key] = (ctx, cl.CommandQueue(ctx))
    return _contexts[key]


_lanes: dict = {}


def cpu_lanes(dev, wanted: int) -> list:
    """Up to `wanted` sub-devices of CPU dev, each an equal share of its cores (at least one): the devices of
    the lanes of a batch (pyclog.hopper.lanes), each lane an engine with its own context and queue; [dev]
    itself on a GPU, for one lane, or where the driver cannot partition.

    Why: PoCL's threads wait on a condition variable between two launches of one queue, and a step is a
    handful of short launches, so one queue keeps a second core only partly busy (1.0x-1.3x on two
    cores). Two queues give the threads a second stream of launches: 1.3x-1.4x the runs per hour of one
    engine (docs/bench/cpu-workers.md). On PoCL 3.1 a sub-device's queue still runs on every thread of the
    device (measured with perf), so lanes do not reach two processes (1.6x); a driver that keeps a
    sub-device's work on its own cores would. The partition is made once per (device, lanes) and kept:
    each lane's context and program are cached by device like any other."""
    cl = _cl()
    units = dev.max_compute_units
    if wanted <= 1 or units < 2 or not dev.type & cl.device_type.CPU:
        return [dev]
    lanes = min(int(wanted), units)
    key = (dev.int_ptr, lanes)
    if key not in _lanes:
        try:
            parts = dev.create_sub_devices([cl.device_partition_property.EQUALLY, units // lanes])
        except (cl.Error, cl.LogicError, cl.RuntimeError):
            parts = [dev]  # the driver cannot partition: one lane
        _lanes[key] = parts[:lanes]
    return _lanes[key]


def build_program(dev, features):
    """The compiled program for (device, features), built once per process (this cache: 0.003 s).

    Across processes the driver's cache is what counts: PoCL keeps compiled kernels in its own cache
    (0.02 s instead of 0.6 s; POCL_KERNEL_CACHE=0 turns it off), and pyopencl leaves caching to it
    there (PYOPENCL_NO_CACHE changes nothing on PoCL; measured in docs/tradeoff/builds.csv)."""
    cl = _cl()
    check_precision(dev, features.precision)
    ctx, _ = context_and_queue(dev)
    key = (dev.int_ptr, dev.driver_version, features, source_digest(features))
    if key not in _programs:
        try:
            prog = cl.Program(ctx, program_source(features)).build(options=list(BUILD_OPTIONS))
        except cl.RuntimeError as exc:
            # from None: the pyopencl error is in the message and does not pickle (Dask workers)
            raise DeviceError(f"building the pyclog kernels failed on {device_label(dev)} for {features}:\n{exc}") from None
        _programs[key] = prog
    return _programs[key]
