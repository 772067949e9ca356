"""The store rows of runs started from a settled bed (`pyclog run --from-bed`): their configuration's
scene text names the bed (pyclog.hopper.bed.bed_scene_text), so it has its own digest and run ids, and
its grid names the bed too: runs from one bed are never pooled with, or mistaken for, independent
fills of the same scene."""

from __future__ import annotations

from pyclog.hopper.bed import bed_scene_text
from pyclog.hopper.config import scene_text_digest
from pyclog.results.model_check import RUN_OPTIONS
from pyclog.results.store import Config, StoreError, check_models, free_run_id, make_run_id, result_row


def bed_entry(cfg, bed, jitter: float, grid: dict) -> Config:
    """The configuration of runs of scene cfg from the bed: the scene text naming the bed, its digest, the grid."""
    text = bed_scene_text(cfg, bed, jitter)
    return Config(scene_text_digest(text), text, dict(grid), cfg.flat())


def bed_rows(writer, entry: Config, results, on_existing: str, worker: str):
    """(rows, configuration entry) for Writer.commit, as pyclog.results.store.run_rows makes them for
    independent fills, under the bed's configuration entry (bed_entry)."""
    digest = entry.digest
    if on_existing == "refuse" and any(getattr(res, "model", "") for res in results):
        check_models(writer.path, writer.state, RUN_OPTIONS)
    k = writer.state.config_index(entry.digest)
    k = len(writer.state.configs) if k is None else k
    rows = []
    for res in results:
        rid = make_run_id(digest, res.seed)
        if rid in writer.runs:
            if on_existing == "refuse":
                raise StoreError(f"{writer.path} already holds run {rid} (seed {res.seed} from this bed); "
                                 "--replace overwrites it, --keep-both keeps both")
            if on_existing == "keep-both":
                rid = free_run_id(writer.runs, rid)
        rows.append(result_row(res, rid, k, worker))
    return rows, entry
