"""What a store's records are: the columns (the fields of the run record, with units), run ids, and
the in-memory state of a store (its configs and runs). Shared by the store (pyclog.results.store) and the
reader of the older formats (pyclog.results.store_legacy), which the store calls: so neither imports the
other's module for these.
"""

from __future__ import annotations

import dataclasses
import json
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

from pyclog.hopper.arch import ARCH_AXES, ARCH_FIELDS
from pyclog.hopper.config import config_digest, scene_text_digest  # noqa: F401 - read as store.X

if TYPE_CHECKING:  # annotations only
    from pyclog.hopper.config import HopperConfig

# ---- the columns: the fields of the run record, with units and descriptions -----------------------
COLUMN_DOCS = {  # name: (units, description); every field of protocol.RunResult must be here
    "run_id": ("", "run identifier: configuration digest and seed (unique in the store)"),
    "config": ("", "index of the run's scene configuration in /configs"),
    "worker": ("", "the process that ran it (host:pid, or the Dask worker name)"),
    "seed": ("", "random seed of the run (the fill positions and velocities)"),
    "avalanche_size": ("grains", "avalanche size s: grains that exited before the first clog (a lower bound "
                       "when censored)"),
    "clogged": ("", "the run ended in a clog"),
    "censored": ("", "the run ended without a clog (see end_reason)"),
    "end_reason": ("", "clogged, max_discharge_time, drained, emptied or plate_closed"),
    "clog_time_s": ("s", "time of the last exit before the clog, after the opening (NaN when censored)"),
    "open_time_s": ("s", "simulated time at which the plate was removed (the filling time)"),
    "settled": ("", "the fill settled before protocol.max_fill_time"),
    "end_time_s": ("s", "simulated time, from t = 0, at which the run ended"),
    "exit_times_s": ("s", "exit times of the grains, after the opening, in order"),
    "n_grains": ("grains", "number of grains N"),
    "exited": ("grains", "grains that crossed the exit depth"),
    "remaining": ("grains", "grains still in the hopper at the end"),
    "conservation_ok": ("", "exited + remaining == n_grains"),
    "outlet_d": ("grain diameters", "outlet diameter D / d"),
    "theta_deg": ("deg", "cone angle from the horizontal"),
    "precision": ("", "floating-point precision of the run (float32, float64, mixed)"),
    "device": ("", "OpenCL device that ran it, with its platform and driver version"),
    "steps": ("", "time steps of the batch when the run ended"),
    "wall_s": ("s", "wall-clock time from the start of the batch to the end of the run"),
    "version": ("", "pyclog version"),
    "git_commit": ("", "git commit of the code (-dirty: with local changes); from an installed wheel "
                       "source-<digest of the installed modules and kernels>"),
    "restarts": ("", "flow restarts seen during protocol.confirm_time after a detected stop (0 when not confirmed)"),
    "arch_load_grains": ("grains", "grains carrying the arch's load onto the outlet rim at the first clog "
                         "(pyclog.hopper.arch; -1 when the run did not clog)"),
    "model": ("", "contact law that computed the run (pyclog.core.model_id; empty: stored before it was recorded)"),
    "arch": ("", "the arch record at the first clog (pyclog.hopper.arch): the group /runs/arch"),
    "arch/stored": ("", "the run has an arch record (it clogged, and was stored with its arch)"),
    **{f"arch/offsets_{axis}": ("", f"run i's {axis} entries of /runs/arch are [offsets_{axis}[i], "
                                    f"offsets_{axis}[i+1])") for axis in ARCH_AXES},
    **{f"arch/{name}": (units, doc + f", all runs end to end (one entry per {axis})")
       for name, (_, _, axis, units, doc) in ARCH_FIELDS.items()},
}
EXTRA_COLUMNS = {"run_id": "str", "config": "int", "worker": "str"}


@lru_cache(maxsize=1)
def columns() -> dict[str, str]:
    """{column: kind} with kind int, float, optional float (None stored as NaN), optional int (None
    stored as -1: counts, never negative), bool, str, list (the exit times) or arch (the arch
    record: named arrays of three ragged lengths, pyclog.hopper.arch.ARCH_FIELDS),
    read off protocol.RunResult (late import: the record lives beside the engine)."""
    from pyclog.hopper.protocol import RunResult

    kinds = {"int": "int", "float": "float", "bool": "bool", "str": "str", "list": "list",
             "float | None": "float?", "int | None": "int?", "dict | None": "arch"}
    out = dict(EXTRA_COLUMNS)
    for f in dataclasses.fields(RunResult):
        t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        if t not in kinds:
            raise TypeError(f"RunResult.{f.name}: the store has no column kind for type {t!r}")
        out[f.name] = kinds[t]
    return out


@lru_cache(maxsize=1)
def field_defaults() -> dict:
    """{field: default} of the run record's fields that have a plain default."""
    from pyclog.hopper.protocol import RunResult

    return {f.name: f.default for f in dataclasses.fields(RunResult) if f.default is not dataclasses.MISSING}


def scalar_columns() -> list[str]:
    return [k for k, kind in columns().items() if kind not in ("list", "arch")]


# ---- run ids ---------------------------------------------------------------------------------------
def make_run_id(digest: str, seed: int) -> str:
    return f"{digest}-seed{seed:08d}"


def run_id(cfg: HopperConfig, seed: int) -> str:
    return make_run_id(config_digest(cfg), seed)


# ---- the state of a store --------------------------------------------------------------------------
@dataclass
class Config:
    digest: str
    scene_toml: str
    grid: dict = field(default_factory=dict)
    scene: dict = field(default_factory=dict)  # "section.key": value


@dataclass
class State:
    """What a store holds: read from the base and the journal together."""

    kind: str | None = None  # None: no store yet
    format: str | None = None
    campaign: dict = field(default_factory=dict)  # name, toml, first_seed, seeds
    configs: list[Config] = field(default_factory=list)
    runs: dict[str, dict] = field(default_factory=dict)  # run_id -> row (insertion order kept)
    journal_end: int = 0  # bytes of the journal that hold whole records
    journal_records: int = 0
    renewed: bool = False  # configuration digests renewed on reading (store_digests): rewrite at the next commit

    def config_index(self, digest: str) -> int | None:
        for k, c in enumerate(self.configs):
            if c.digest == digest:
                return k
        return None


def _crc_of(obj) -> int:
    return zlib.crc32(json.dumps(obj, sort_keys=True, default=str).encode())


def _py(v):
    if isinstance(v, bytes):
        return v.decode()
    return v.item() if hasattr(v, "item") else v
