"""Run records to samples: the avalanche sizes of the runs of each hopper configuration.

A run record is a dict as returned by pyclog.results.store.read_runs (or pyclog.results.campaign_store.read_campaign,
or a RunResult): avalanche_size s (grains that exited from the opening of the plate to the end of the
run), clogged / censored (a censored run ended without a clog, so s is a lower bound on the avalanche
size), end_reason, outlet_d (outlet diameter D in grain diameters d), theta_deg (cone angle in
degrees: 0 = flat bottom, 90 = vertical tube), n_grains, seed.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Runs that are not discharge experiments: left out of every statistic (counted in the report).
EXCLUDED_END_REASONS = {"plate_closed": "plate kept closed (a control run, not a discharge)"}
REQUIRED = ("avalanche_size", "clogged", "outlet_d", "theta_deg", "n_grains")
KEY_DECIMALS = 3  # D and theta are rounded to 1e-3 for grouping (D = outlet / d is a float ratio)


@dataclass(frozen=True, order=True)
class Configuration:
    """One hopper configuration: outlet diameter D (grain diameters), cone angle theta (degrees), grains N."""

    outlet_d: float
    theta_deg: float
    n_grains: int

    def label(self) -> str:
        return f"D = {self.outlet_d:g} d, theta = {self.theta_deg:g} deg, N = {self.n_grains}"

    def as_dict(self) -> dict:
        return {"outlet_d": self.outlet_d, "theta_deg": self.theta_deg, "n_grains": self.n_grains}


@dataclass
class Sample:
    """The runs of one configuration.

    sizes: avalanche size s of each run (grains); clogged: True where the run ended in a clog (s is then
    exact), False where it was censored (the flow had not clogged when the run ended: s is a lower bound).
    """

    config: Configuration
    sizes: np.ndarray
    clogged: np.ndarray
    end_reasons: list[str]
    seeds: list

    @property
    def n_runs(self) -> int:
        return int(self.sizes.size)

    @property
    def n_clogged(self) -> int:
        return int(self.clogged.sum())

    @property
    def n_censored(self) -> int:
        return self.n_runs - self.n_clogged

    def censored_by_reason(self) -> dict[str, int]:
        return dict(Counter(r for r, c in zip(self.end_reasons, self.clogged, strict=True) if not c))


def _as_dict(record) -> dict:
    if isinstance(record, dict):
        return record
    if hasattr(record, "as_dict"):
        return record.as_dict()
    if dataclasses.is_dataclass(record):
        return dataclasses.asdict(record)
    return dict(record)


def _normalize(record) -> tuple[Configuration, int, bool, str, object] | str:
    """(configuration, s, clogged, end_reason, seed) of one record, or the reason it is left out."""
    try:
        rec = _as_dict(record)
    except (TypeError, ValueError):
        return "not a run record"
    missing = [k for k in REQUIRED if rec.get(k) is None]
    if missing:
        return "missing " + ", ".join(missing)
    reason = str(rec.get("end_reason") or ("clogged" if rec["clogged"] else "censored"))
    if reason in EXCLUDED_END_REASONS:
        return EXCLUDED_END_REASONS[reason]
    try:
        s_float = float(rec["avalanche_size"])
        d, theta, n = float(rec["outlet_d"]), float(rec["theta_deg"]), int(rec["n_grains"])
    except (TypeError, ValueError):
        return "non-numeric avalanche_size, outlet_d, theta_deg or n_grains"
    if not (math.isfinite(s_float) and s_float >= 0 and s_float == int(s_float)):
        return "avalanche_size not a non-negative integer"
    if not (math.isfinite(d) and math.isfinite(theta)):
        return "non-finite outlet_d or theta_deg"
    clogged = bool(rec["clogged"])
    censored = bool(rec["censored"]) if rec.get("censored") is not None else not clogged
    if clogged == censored:
        return "inconsistent flags (clogged and censored both " + ("true)" if clogged else "false)")
    cfg = Configuration(round(d, KEY_DECIMALS) + 0.0, round(theta, KEY_DECIMALS) + 0.0, n)
    return cfg, int(s_float), clogged, reason, rec.get("seed")


def group_runs(records) -> tuple[dict[Configuration, Sample], dict[str, int], int]:
    """Group run records by configuration.

    Returns (samples by configuration, sorted; {reason: number of records left out}; number of records).
    A record is left out when a required field is missing or inconsistent, or when it is not a discharge
    experiment (end_reason "plate_closed"). Records with the same run_id are counted once.
    """
    rows: dict[Configuration, list] = {}
    excluded: Counter = Counter()
    seen_ids = set()
    n_records = 0
    for record in records or []:
        n_records += 1
        try:
            rid = _as_dict(record).get("run_id")
        except (TypeError, ValueError):
            rid = None
        if rid is not None:
            if rid in seen_ids:
                excluded["duplicate run_id"] += 1
                continue
            seen_ids.add(rid)
        norm = _normalize(record)
        if isinstance(norm, str):
            excluded[norm] += 1
            continue
        cfg, s, clogged, reason, seed = norm
        rows.setdefault(cfg, []).append((s, clogged, reason, seed))
    samples = {}
    for cfg in sorted(rows):
        r = rows[cfg]
        samples[cfg] = Sample(cfg, np.array([x[0] for x in r], dtype=np.int64), np.array([x[1] for x in r], dtype=bool),
                              [x[2] for x in r], [x[3] for x in r])
    return samples, dict(excluded), n_records


def load_records(paths) -> list[dict]:
    """Run records from one or more results files.

    A pyclog-runs file (pyclog run --out) is read with pyclog.results.store.read_runs; a campaign store (HDF5
    attribute format = "pyclog-campaign-*") with pyclog.results.campaign_store.read_campaign where that exists.
    """
    import h5py

    from pyclog.results.store import read_runs

    if isinstance(paths, str | Path):
        paths = [paths]
    records: list[dict] = []
    for path in paths:
        with h5py.File(path, "r") as f:
            fmt = f.attrs.get("format", "")
        fmt = fmt.decode() if isinstance(fmt, bytes) else str(fmt)
        if fmt.startswith("pyclog-campaign"):
            from pyclog.results.campaign_store import read_campaign

            records.extend(read_campaign(path))
        else:
            records.extend(read_runs(path))
    return records
