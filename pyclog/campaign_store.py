"""The campaign store: one HDF5 file, one row per run, the campaign's memory.

Only the campaign driver writes it. Each committed batch of runs is written into a temporary copy of
the file, flushed to disk and moved over the store with os.replace (atomic on POSIX), so a kill at any
moment (kill -9 included) leaves either the store before the batch or the store after it: never a
half-written batch. A leftover temporary copy is discarded on the next start. Runs are keyed by
run id (configuration digest + seed): a run already in the store is never written twice.

Layout: attributes format, campaign_digest, campaign_toml; /configs/<k> with the scene of
configuration k (scene_toml, digest and each value as scene.<section>.<key>); /runs/<column>, one
entry per run (RUN_COLUMNS), and /runs/exit_times_s (variable length, s after the opening).
"""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import h5py
import numpy as np

from .errors import PyclogError

FORMAT = "pyclog-campaign-1"

RUN_COLUMNS = {  # name: numpy dtype of the column (strings are stored as UTF-8)
    "run_id": "str", "config": np.int32, "seed": np.int64, "avalanche_size": np.int64,
    "clogged": np.bool_, "censored": np.bool_, "end_reason": "str", "clog_time_s": np.float64,
    "open_time_s": np.float64, "settled": np.bool_, "end_time_s": np.float64, "n_grains": np.int64,
    "exited": np.int64, "remaining": np.int64, "conservation_ok": np.bool_, "outlet_d": np.float64,
    "theta_deg": np.float64, "precision": "str", "device": "str", "steps": np.int64, "wall_s": np.float64,
    "version": "str", "git_commit": "str", "worker": "str",
}
_STR = h5py.string_dtype("utf-8")
_VLEN = h5py.vlen_dtype(np.float64)


class StoreMismatch(PyclogError):
    """The store at this path was written by another campaign description."""


def _dtype(kind):
    return _STR if kind == "str" else kind


class CampaignStore:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".tmp")

    # ---- opening ---------------------------------------------------------------------------------
    def open(self, campaign) -> set[str]:
        """Check the store belongs to this campaign (creating it if new); return the done run ids.

        Nothing is written to an existing store here; a mismatching store is an error, untouched.
        """
        if self.tmp.exists():
            self.tmp.unlink()  # a batch that was being written when the driver died: redone
        if not self.path.exists():
            self._create(campaign)
            return set()
        try:
            with h5py.File(self.path, "r") as f:
                if f.attrs.get("format") != FORMAT:
                    raise StoreMismatch(f"{self.path} is not a pyclog campaign store (format "
                                        f"{f.attrs.get('format')!r}); choose another --out")
                digest = f.attrs["campaign_digest"]
                if digest != campaign.digest:
                    raise StoreMismatch(
                        f"{self.path} was written by another campaign description (digest {digest}, this "
                        f"one {campaign.digest}): its configurations or seeds differ. Use another --out, or "
                        "the campaign file that made it.")
                return {s.decode() if isinstance(s, bytes) else s for s in f["runs/run_id"][()]}
        except OSError as exc:
            raise PyclogError(f"cannot read the campaign store {self.path}: {exc}") from exc

    def _create(self, campaign):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(self.tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["campaign_digest"] = campaign.digest
            f.attrs["campaign_toml"] = campaign.text
            f.attrs["campaign_name"] = campaign.name
            configs = f.create_group("configs")
            for k, cfg in enumerate(campaign.configs):
                g = configs.create_group(str(k))
                g.attrs["scene_toml"] = cfg.to_toml()
                g.attrs["digest"] = campaign.config_digests[k]
                for key, value in cfg.flat().items():
                    g.attrs["scene." + key] = value
                for key, value in campaign.grid_values[k].items():
                    g.attrs["grid." + key] = value if not isinstance(value, str) else value
            runs = f.create_group("runs")
            for name, kind in RUN_COLUMNS.items():
                runs.create_dataset(name, shape=(0,), maxshape=(None,), dtype=_dtype(kind), chunks=(256,))
            runs.create_dataset("exit_times_s", shape=(0,), maxshape=(None,), dtype=_VLEN, chunks=(256,))
        self._commit()

    def _commit(self):
        with open(self.tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(self.tmp, self.path)

    # ---- writing ---------------------------------------------------------------------------------
    def append(self, rows: list[dict]):
        """Add runs (dicts with RUN_COLUMNS keys and exit_times_s) atomically; skip ids already stored."""
        shutil.copyfile(self.path, self.tmp)
        with h5py.File(self.tmp, "a") as f:
            runs = f["runs"]
            done = {s.decode() if isinstance(s, bytes) else s for s in runs["run_id"][()]}
            rows = [r for r in rows if r["run_id"] not in done]
            if rows:
                n0 = runs["run_id"].shape[0]
                for name in [*RUN_COLUMNS, "exit_times_s"]:
                    ds = runs[name]
                    ds.resize((n0 + len(rows),))
                    for k, r in enumerate(rows):
                        v = r[name]
                        if name == "exit_times_s":
                            v = np.asarray(v, np.float64)
                        elif v is None:
                            v = math.nan
                        ds[n0 + k] = v
            f.flush()
        self._commit()
        return len(rows)

    # ---- reading ---------------------------------------------------------------------------------
    def read(self) -> list[dict]:
        return read_campaign(self.path)


def read_campaign(path) -> list[dict]:
    """Every run as a dict: the run columns, exit_times_s and the scene values of its configuration."""
    out = []
    with h5py.File(path, "r") as f:
        configs = {int(k): {a: (v.item() if hasattr(v, "item") else v) for a, v in g.attrs.items()}
                   for k, g in f["configs"].items()}
        runs = f["runs"]
        cols = {name: runs[name][()] for name in RUN_COLUMNS}
        exits = runs["exit_times_s"][()]
        for i in range(len(cols["run_id"])):
            row = {}
            for name, values in cols.items():
                v = values[i]
                v = v.decode() if isinstance(v, bytes) else (v.item() if hasattr(v, "item") else v)
                row[name] = v
            if isinstance(row["clog_time_s"], float) and math.isnan(row["clog_time_s"]):
                row["clog_time_s"] = None
            row["exit_times_s"] = np.asarray(exits[i])
            row.update({k: v for k, v in configs[row["config"]].items() if k.startswith(("scene.", "grid."))})
            out.append(row)
    return out
