"""Stores written by earlier pyclog versions, read as they are (the Writer rewrites them in the current
layout at their first new commit).

- pyclog-runs-1 (`pyclog run --out`): /runs/<run id>/ groups, the run's values as attributes ("none"
  for None), the scene text and values with every run, the dataset exit_times_s, and an attribute
  complete written last (a group without it is a run cut short by a crash: not read).
- pyclog-campaign-1 (campaign stores): the campaign text as an attribute, /configs/<k> with each
  configuration's scene, one column per field under /runs and exit_times_s as a variable-length
  column (NaN for a None clog_time_s).

Neither has checksums: damage in them cannot be detected, only in what they are rewritten into.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np

from pyclog.results.store_schema import Config, State, _py, scalar_columns, scene_text_digest


def read_legacy(f, fmt: str, state: State):
    """Fill state from the open h5py file f of format fmt."""
    if fmt == "pyclog-runs-1":
        return _read_legacy_runs(f, state)
    return _read_legacy_campaign(f, state)


def _read_legacy_runs(f, state: State):
    """pyclog-runs-1: /runs/<run id>/ groups, the values as attributes, the scene with each run."""
    state.kind = "runs"
    for rid, g in f.get("runs", {}).items():
        if not g.attrs.get("complete", False):
            continue
        attrs = {k: _py(v) for k, v in g.attrs.items()}
        attrs = {k: (None if v == "none" else v) for k, v in attrs.items()}
        toml = attrs["scene_toml"]
        digest = scene_text_digest(toml, seed_kept=True)  # the rule its run ids were made by
        k = state.config_index(digest)
        if k is None:
            state.configs.append(Config(digest, toml, {}, {a[6:]: v for a, v in attrs.items() if a.startswith("scene.")}))
            k = len(state.configs) - 1
        row = {name: attrs.get(name) for name in scalar_columns()}
        row.update(run_id=rid, config=k, worker=row.get("worker") or "")
        row["exit_times_s"] = np.asarray(g["exit_times_s"][()], np.float64)
        state.runs[rid] = row


def _read_legacy_campaign(f, state: State):
    """pyclog-campaign-1: one column per field, exit times as a variable-length column."""
    state.kind = "campaign"
    text = _py(f.attrs["campaign_toml"])
    c = tomllib.loads(text).get("campaign", {})
    state.campaign = {"name": _py(f.attrs.get("campaign_name", c.get("name", "campaign"))), "toml": text,
                      "first_seed": c.get("first_seed", 1), "seeds": c.get("seeds", 100)}
    for k in range(len(f["configs"])):
        attrs = {a: _py(v) for a, v in f["configs"][str(k)].attrs.items()}
        state.configs.append(Config(attrs["digest"], attrs["scene_toml"],
                                    {a[5:]: v for a, v in attrs.items() if a.startswith("grid.")},
                                    {a[6:]: v for a, v in attrs.items() if a.startswith("scene.")}))
    runs = f["runs"]
    cols = {name: runs[name][()] for name in scalar_columns() if name in runs}
    exits = runs["exit_times_s"][()]
    for i in range(len(cols["run_id"])):
        row = {name: _py(values[i]) for name, values in cols.items()}
        if isinstance(row["clog_time_s"], float) and math.isnan(row["clog_time_s"]):
            row["clog_time_s"] = None
        row["exit_times_s"] = np.asarray(exits[i], np.float64)
        state.runs[row["run_id"]] = row
