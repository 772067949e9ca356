"""The store rows of runs started from a settled bed (`pyclog run --from-bed`): their configuration's
scene text names the bed (pyclog.hopper.bed.bed_scene_text), so it has its own digest and run ids, and
its grid names the bed too: runs from one bed are never pooled with, or mistaken for, independent
fills of the same scene."""

from __future__ import annotations

from pyclog.hopper.bed import bed_scene_text
from pyclog.hopper.config import scene_text_digest
from pyclog.results.store import Config, entry_rows


def bed_entry(cfg, bed, jitter: float, grid: dict) -> Config:
    """The configuration of runs of scene cfg from the bed: the scene text naming the bed, its digest, the grid."""
    text = bed_scene_text(cfg, bed, jitter)
    return Config(scene_text_digest(text), text, dict(grid), cfg.flat())


def bed_rows(writer, entry: Config, results, on_existing: str, worker: str):
    """(rows, configuration entry) for Writer.commit, as pyclog.results.store.run_rows makes them for
    independent fills, under the bed's configuration entry (bed_entry)."""
    return entry_rows(writer, entry, results, on_existing, worker, "from this bed")
