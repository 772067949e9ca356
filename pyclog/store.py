"""HDF5 results: one group per run, every scene parameter beside the outcome.

A file is only ever replaced whole: new runs are written into a temporary copy, flushed, and moved
over the old file with os.replace (atomic on POSIX). A crash therefore leaves either the old file or
the new one, never a half-written run that looks complete.

Layout: /runs/<run id>/ with attributes (seed, avalanche_size, clogged, censored, clog_time_s, ...,
version, git_commit, device, precision, scene_toml and every scene field as "section.key") and the
dataset exit_times_s (s after the opening); a clogged run also has the group arch/ (pyclog.arch.outlet_arch).
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import h5py
import numpy as np

from .config import HopperConfig


def config_digest(cfg: HopperConfig) -> str:
    text = cfg.to_toml().split("\n", 1)[1]  # without the provenance comment
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def run_id(cfg: HopperConfig, seed: int) -> str:
    return f"{config_digest(cfg)}-seed{seed:08d}"


def _attr(v):
    if v is None:
        return "none"
    if isinstance(v, bool | np.bool_):
        return np.bool_(v)
    return v


def write_runs(path: str | Path, cfg: HopperConfig, results) -> list[str]:
    """Add (or replace) runs in the file at path, atomically. Returns the run ids written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if path.exists():
        shutil.copyfile(path, tmp)
    ids = []
    with h5py.File(tmp, "a") as f:
        f.attrs.setdefault("format", "pyclog-runs-1")
        runs = f.require_group("runs")
        for res in results:
            rid = run_id(cfg, res.seed)
            if rid in runs:
                del runs[rid]
            g = runs.create_group(rid)
            for k, v in res.as_dict().items():
                if k in ("exit_times_s", "arch"):
                    continue
                g.attrs[k] = _attr(v)
            g.attrs["scene_toml"] = cfg.to_toml()
            g.attrs["scene_digest"] = config_digest(cfg)
            for k, v in cfg.flat().items():
                g.attrs["scene." + k] = _attr(v)
            g.create_dataset("exit_times_s", data=np.asarray(res.exit_times_s, float))
            for k, v in (getattr(res, "arch", None) or {}).items():  # the arch at the clog (pyclog.arch)
                g.create_dataset(f"arch/{k}", data=np.asarray(v))
            g.attrs["complete"] = True  # written last
            ids.append(rid)
        f.flush()
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return ids


def read_runs(path: str | Path) -> list[dict]:
    """Every complete run in a `pyclog run` file or a campaign store, as dicts (attributes, the scene
    values as scene.<section>.<key>, and exit_times_s)."""
    with h5py.File(path, "r") as f:
        is_campaign = f.attrs.get("format") == "pyclog-campaign-1"
    if is_campaign:
        from .campaign_store import read_campaign

        return read_campaign(path)
    out = []
    with h5py.File(path, "r") as f:
        for rid, g in f.get("runs", {}).items():
            if not g.attrs.get("complete", False):
                continue
            d = {k: (v.item() if hasattr(v, "item") else v) for k, v in g.attrs.items()}
            d = {k: (None if v == "none" else v) for k, v in d.items()}
            d["run_id"] = rid
            d["exit_times_s"] = g["exit_times_s"][()]
            out.append(d)
    return out
