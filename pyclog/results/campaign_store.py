"""The campaign store: a store (pyclog.results.store) of kind "campaign", and the rules for reusing one.

The store is written by the campaign driver only, through one Writer (one process at a time: the
store's lock). Runs are keyed by run id (configuration digest + seed): a run already stored is never
run or written again, so a killed campaign resumes with no run lost and none counted twice.

A campaign may grow: rerun with more seeds (the stored seed range must lie inside the new one) or
more grid points (every stored configuration must still be one of the campaign's), and only the new
runs are run; the stored description becomes the new one. A store whose campaign has another name,
or whose configurations or seeds the description no longer holds, is another campaign's: refused
(StoreMismatch) and left untouched. So is a store holding runs computed under another contact model
(pyclog.core.model_id: the previous sliding rule, or a store from before the model was recorded), unless
the writer is asked to replace them (on_stale="replace": they are run again under this model) or to
keep them (on_stale="keep-both": they count as done, and the new runs go beside them). A complete
campaign adds nothing, so rerunning it is never refused for its models.
"""

from __future__ import annotations

from pathlib import Path

from pyclog.errors import PyclogError
from pyclog.results.model_check import CAMPAIGN_OPTIONS, stale_runs
from pyclog.results.store import (
    Config,
    State,
    StoreMismatch,
    Writer,
    check_models,
    config_entry,
    read_runs,
    read_state,
    result_row,
    scalar_columns,
)

__all__ = ["CampaignStore", "StoreMismatch", "read_campaign", "scalar_columns"]


def read_campaign(path) -> list[dict]:
    """Every run as a dict: the run columns, exit_times_s and the scene values of its configuration."""
    return read_runs(path)


def _describe(campaign) -> dict:
    return {"name": campaign.name, "toml": campaign.text, "first_seed": campaign.seeds[0],
            "seeds": len(campaign.seeds)}


def check_matches(path: Path, state: State, campaign):
    """Refuse (StoreMismatch) a store this campaign cannot grow from."""
    if state.kind is None:
        return
    if state.kind != "campaign":
        raise StoreMismatch(f"{path} is a run store (pyclog run --out), not a campaign store; choose another --out")
    old = state.campaign
    if old.get("name") != campaign.name:
        raise StoreMismatch(f"{path} was written by another campaign ({old.get('name')!r}, this one "
                            f"{campaign.name!r}); use another --out, or the campaign file that made it")
    digests = set(campaign.config_digests)
    for k, c in enumerate(state.configs):
        if c.digest not in digests:
            grid = ", ".join(f"{a} = {v}" for a, v in c.grid.items()) or "its scene"
            raise StoreMismatch(
                f"{path} was written by another campaign description: its configuration {k} ({grid}) is not in "
                "this one (a campaign may gain grid points and seeds, not lose or change them); use another "
                "--out, or the campaign file that made it")
    first, n = int(old.get("first_seed", 1)), int(old.get("seeds", 0))
    if n and not (campaign.seeds[0] <= first and first + n - 1 <= campaign.seeds[-1]):
        raise StoreMismatch(
            f"{path} was written by another campaign description: it holds seeds {first}..{first + n - 1}, this "
            f"one asks for {campaign.seeds[0]}..{campaign.seeds[-1]} (a campaign may gain seeds, not lose them); "
            "use another --out, or the campaign file that made it")


def done_runs(path: Path, state: State, campaign, on_stale: str) -> set[str]:
    """The stored run ids that count as done. Runs another contact model computed (pyclog.core.model_id)
    are run again (replace), kept as done (keep-both), or, when the campaign has runs to add beside
    them, refused (StoreMismatch)."""
    if on_stale not in ("refuse", "replace", "keep-both"):
        raise ValueError(on_stale)
    done = set(state.runs) - (set(stale_runs(state)) if on_stale == "replace" else set())
    if on_stale == "refuse" and campaign.tasks(done):
        check_models(path, state, CAMPAIGN_OPTIONS)
    return done


class CampaignStore:
    """`with CampaignStore(path).writer(campaign) as w: ... w.append(rows)`; `open` only checks."""

    def __init__(self, path: str | Path, log=None):
        self.path = Path(path)
        self.log = log

    def open(self, campaign, on_stale: str = "refuse") -> set[str]:
        """Check the store can hold this campaign; return the run ids done (as the writer counts them).
        Creates and changes nothing."""
        state = read_state(self.path)
        check_matches(self.path, state, campaign)
        return done_runs(self.path, state, campaign, on_stale)

    def writer(self, campaign, on_stale: str = "refuse") -> CampaignWriter:
        return CampaignWriter(self.path, campaign, self.log, on_stale)

    def read(self) -> list[dict]:
        return read_campaign(self.path)


class CampaignWriter:
    """The driver's handle on the store: the lock held, the campaign checked, rows committed."""

    def __init__(self, path: Path, campaign, log=None, on_stale: str = "refuse"):
        self.campaign = campaign
        self.on_stale = on_stale
        self._w = Writer(path, "campaign", log)
        self.done: set[str] = set()

    def __enter__(self):
        self._w.__enter__()
        try:
            state = self._w.state
            check_matches(self._w.path, state, self.campaign)
            self.done = done_runs(self._w.path, state, self.campaign, self.on_stale)
            n_old = len(state.configs)
            self._pending: list[Config] = []
            self.index = []  # campaign configuration k -> its index in the store
            for k, digest in enumerate(self.campaign.config_digests):
                j = state.config_index(digest)
                if j is None:
                    j = n_old + len(self._pending)
                    self._pending.append(config_entry(self.campaign.configs[k], self.campaign.grid_values[k], digest))
                self.index.append(j)
        except BaseException as exc:
            self._w.__exit__(type(exc), exc, None)
            raise
        return self

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)

    @property
    def path(self) -> Path:
        """The store's real path (links resolved): its checkpoints folder goes beside it."""
        return self._w.path

    @property
    def migrated(self) -> bool:
        return self._w.migrated

    def row(self, task, result: dict, worker: str) -> dict:
        rid = self.campaign.run_id(task.config, result["seed"])
        return result_row(result, rid, self.index[task.config], worker)

    def append(self, rows: list[dict]) -> int:
        """Commit runs (from row()); ids already stored are skipped. Returns the number written."""
        rows = [r for r in rows if r["run_id"] not in self.done]
        if not rows:
            return 0
        if len({r["run_id"] for r in rows}) != len(rows):
            raise PyclogError("one commit holds a run twice")
        self._w.commit(rows, self._pending, _describe(self.campaign))
        self._pending = []
        self.done.update(r["run_id"] for r in rows)
        return len(rows)
