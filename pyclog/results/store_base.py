"""The base of a store (PATH): the HDF5 file, read with every checksum checked and written whole,
atomically (PATH.tmp, fsync, rename over PATH, fsync of the folder). Layout: docs/stores.md.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path

import h5py
import numpy as np

from pyclog.hopper.arch import ARCH_AXES, ARCH_FIELDS, arch_sizes
from pyclog.results.store_digests import digest_is_known
from pyclog.results.store_files import (
    _FULL_ERRNOS,
    FORMAT,
    LEGACY_FORMATS,
    DiskFull,
    StoreCorrupt,
    StoreError,
    StoreMismatch,
    _free_bytes,
    _fsync_dir,
    tmp_path,
)
from pyclog.results.store_schema import (
    COLUMN_DOCS,
    Config,
    State,
    _crc_of,
    _py,
    columns,
    field_defaults,
    scalar_columns,
)


def _read_checked(path: Path, ds, run_ids=None):
    """A whole dataset; a Fletcher32 failure is located chunk by chunk and reported."""
    try:
        return ds[()]
    except OSError as exc:
        chunk = ds.chunks[0] if ds.chunks else len(ds)
        bad = []
        for a in range(0, ds.shape[0], chunk):
            try:
                ds[a:a + chunk]
            except OSError:
                bad.append((a, min(a + chunk, ds.shape[0])))
        where = ", ".join(f"entries {a}..{b - 1}" for a, b in bad) or "its metadata"
        if run_ids is not None and bad and ds.name != "/runs/exit_times_s":
            ids = [run_ids[i] for a, b in bad for i in range(a, b) if i < len(run_ids)][:4]
            where += f" (runs {', '.join(ids)}{', ...' if len(ids) == 4 else ''})"
        raise StoreCorrupt(f"{path}: dataset {ds.name} fails its checksum in {where}: the file was damaged after "
                           f"it was written ({exc}). Restore it from a copy") from exc


def _read_base(path: Path, state: State):
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        return
    except OSError as exc:
        raise StoreError(f"{path} is not a readable HDF5 file ({exc}); give another --out") from exc
    with f:
        fmt = _py(f.attrs.get("format", ""))
        state.format = fmt
        if fmt in LEGACY_FORMATS:
            from pyclog.results.store_legacy import read_legacy

            return read_legacy(f, fmt, state)
        if fmt != FORMAT:
            raise StoreMismatch(f"{path} is an HDF5 file but not a pyclog store (format {fmt!r}); give another --out")
        state.kind = _py(f.attrs["kind"])
        if "campaign" in f.attrs:
            state.campaign = json.loads(_py(f.attrs["campaign"]))
            if _crc_of(state.campaign) != int(f.attrs["campaign_crc32"]):
                raise StoreCorrupt(f"{path}: the campaign description fails its checksum: the file was damaged")
        for k in range(len(f["configs"])):
            g = f["configs"][str(k)]
            meta = json.loads(_py(g.attrs["meta"]))
            if _crc_of(meta) != int(g.attrs["crc32"]) or not digest_is_known(meta["scene_toml"], meta["digest"]):
                raise StoreCorrupt(f"{path}: configuration {k} fails its checksum: the file was damaged")
            state.configs.append(Config(meta["digest"], meta["scene_toml"], meta["grid"], meta["scene"]))
        runs = f["runs"]
        ids = [_py(x) for x in _read_checked(path, runs["run_id"])]
        cols = {name: _read_checked(path, runs[name], ids) for name in scalar_columns() if name in runs}
        offsets = _read_checked(path, runs["exit_times_offsets"], ids)
        flat = _read_checked(path, runs["exit_times_s"])
        kinds = columns()
        lists = {}
        for name, values in cols.items():  # whole columns to Python at once: 100,000 runs read in seconds
            values = values.tolist()
            if kinds[name] == "str":
                values = [v.decode() for v in values]
            elif kinds[name] == "float?":
                values = [None if v != v else v for v in values]
            elif kinds[name] == "int?":
                values = [None if v < 0 else v for v in values]
            lists[name] = values
        names = list(lists)
        arches = _read_arches(path, runs, ids)
        for i, rid in enumerate(ids):
            row = {name: lists[name][i] for name in names}
            row["exit_times_s"] = flat[offsets[i]:offsets[i + 1]]
            row["arch"] = arches[i]
            state.runs[rid] = row


def _read_arches(path: Path, runs, ids: list) -> list:
    """Each run's arch record (None: no arch; also every run of a store written before arches were
    stored, which has no /runs/arch)."""
    if "arch" not in runs:
        return [None] * len(ids)
    g = runs["arch"]
    stored = _read_checked(path, g["stored"], ids)
    offsets = {axis: _read_checked(path, g[f"offsets_{axis}"], ids) for axis in ARCH_AXES}
    data = {name: _read_checked(path, g[name]) for name in ARCH_FIELDS}
    out = []
    for i in range(len(ids)):
        if not stored[i]:
            out.append(None)
            continue
        out.append({name: data[name][offsets[axis][i]:offsets[axis][i + 1]]
                    for name, (_, _, axis, _, _) in ARCH_FIELDS.items()})
    return out


def _base_bytes_estimate(state: State) -> int:
    n = len(state.runs)
    exits = sum(len(r["exit_times_s"]) for r in state.runs.values())
    arches = sum(_arch_bytes(r.get("arch")) for r in state.runs.values())
    return 64 * 1024 + n * 600 + 8 * exits + arches + sum(len(c.scene_toml) * 3 for c in state.configs)


def _arch_bytes(arch) -> int:
    return 0 if arch is None else sum(np.asarray(a).nbytes for a in arch.values())


def write_base(path: Path, state: State, mode: int | None = None):
    """Write the state as a new base, atomically (tmp, fsync, rename, fsync of the directory)."""
    tmp = tmp_path(path)
    kinds = columns()
    rows = list(state.runs.values())
    n = len(rows)
    chunk = (min(max(n, 1), 4096),)
    try:
        with h5py.File(tmp, "w", libver=("v108", "v110")) as f:  # v108+: HDF5 checksums its own metadata too
            f.attrs["format"] = FORMAT
            f.attrs["kind"] = state.kind
            from pyclog import __version__

            f.attrs["written_by"] = f"pyclog {__version__}"
            if state.campaign:
                f.attrs["campaign"] = json.dumps(state.campaign)
                f.attrs["campaign_crc32"] = _crc_of(state.campaign)
                f.attrs["campaign_name"] = state.campaign.get("name", "")
            cg = f.create_group("configs")
            for k, c in enumerate(state.configs):
                g = cg.create_group(str(k))
                meta = {"digest": c.digest, "scene_toml": c.scene_toml, "grid": c.grid, "scene": c.scene}
                g.attrs["meta"] = json.dumps(meta)
                g.attrs["crc32"] = _crc_of(meta)
                g.attrs["scene_toml"] = c.scene_toml
                g.attrs["digest"] = c.digest
            runs = f.create_group("runs")
            runs.attrs["description"] = "one entry per run; exit times of run i: exit_times_s[offsets[i]:offsets[i+1]]"

            def put(name, data, units, description):
                ds = runs.create_dataset(name, data=data, maxshape=(None,), chunks=chunk if len(data) else (1024,),
                                         fletcher32=True)
                ds.attrs["units"] = units
                ds.attrs["description"] = description

            ids = [rid for rid in state.runs]
            for name in scalar_columns():
                kind = kinds[name]
                values = ids if name == "run_id" else [r.get(name) for r in rows]
                if kind == "str":
                    enc = [("" if v is None else str(v)).encode() for v in values]
                    data = np.array(enc, dtype=f"S{max([len(e) for e in enc] + [1])}")
                elif kind == "bool":
                    data = np.array([bool(v) for v in values], dtype=np.bool_)
                elif kind == "int":  # a run stored before the field existed gets the field's default
                    data = np.array([int(field_defaults().get(name, 0) if v is None else v) for v in values],
                                    dtype=np.int64)
                elif kind == "int?":
                    data = np.array([-1 if v is None else int(v) for v in values], dtype=np.int64)
                else:
                    data = np.array([math.nan if v is None else float(v) for v in values], dtype=np.float64)
                units, doc = COLUMN_DOCS.get(name, ("", name))
                put(name, data, units, doc + (" (UTF-8)" if kind == "str" else ""))
            lengths = [len(r["exit_times_s"]) for r in rows]
            offsets = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)]).astype(np.int64)
            flat = (np.concatenate([np.asarray(r["exit_times_s"], np.float64) for r in rows])
                    if rows else np.zeros(0, np.float64))
            put("exit_times_s", flat, "s", COLUMN_DOCS["exit_times_s"][1] + ", all runs end to end")
            put("exit_times_offsets", offsets, "", "run i's exit times are exit_times_s[offsets[i]:offsets[i+1]]")
            _write_arches(runs.create_group("arch"), [r.get("arch") for r in rows])
        if mode is not None:
            os.chmod(tmp, mode)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_dir(path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and (exc.errno in _FULL_ERRNOS or _free_bytes(path.parent) < 1 << 20):
            raise DiskFull(f"disk full: cannot write {path} (the store before this write is intact, "
                           "the partial file removed)") from exc
        raise


def _write_arches(g, arches: list):
    """/runs/arch: every run's arch record, field by field, all runs end to end (Fletcher32, units)."""
    g.attrs["description"] = ("the arch record of each clogged run (pyclog.hopper.arch); run i's grain fields are "
                              "[offsets_grain[i], offsets_grain[i+1]), and so on for contact and load")
    present = [a for a in arches if a is not None]

    def put(name, data):
        shape = (None, *data.shape[1:])
        rows = max(1, min(len(data), 4096))
        # shuffle + gzip: the ids and flags are small integers in int64 (most bytes zero); the checksum
        # is over the compressed bytes, so damage is still reported before anything is decompressed
        ds = g.create_dataset(name, data=data, maxshape=shape, chunks=(rows, *data.shape[1:]), fletcher32=True,
                              shuffle=True, compression="gzip", compression_opts=4)
        ds.attrs["units"], ds.attrs["description"] = COLUMN_DOCS["arch/" + name]

    put("stored", np.array([a is not None for a in arches], np.bool_))
    sizes = np.array([arch_sizes(a) if a is not None else (0, 0, 0) for a in arches], np.int64).reshape(-1, 3)
    for k, axis in enumerate(ARCH_AXES):
        put(f"offsets_{axis}", np.concatenate([[0], np.cumsum(sizes[:, k])]).astype(np.int64))
    for name, (dtype, comps, _, _, _) in ARCH_FIELDS.items():
        empty = np.zeros((0, 3) if comps == 3 else 0, dtype)
        put(name, np.concatenate([a[name] for a in present] + [empty]).astype(dtype))

