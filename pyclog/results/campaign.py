"""Campaigns: a grid of scene configurations times a number of seeds, run in batches, resumable.

A campaign file (TOML):

    [campaign]
    name = "small-fig5"
    scene = "default"          # "default", "preset:NAME", or a scene file (relative to this file)
    seeds = 300                # seeds per configuration: first_seed .. first_seed + seeds - 1
    first_seed = 1
    batch = 16                 # replicas per task (one set of device buffers)
    [campaign.set]             # changes to the scene for every configuration
    "numerics.precision" = "float64"
    [campaign.grid]            # the cartesian product of these values
    "hopper.outlet" = ["2.5 d", "3 d", "3.5 d", "4 d"]
    [executor]                 # how tasks are run: see pyclog/results/executors.py
    kind = "local"

A task is a batch of seeds of one configuration. The driver (run_campaign) is the only writer of the
store (it holds the store's lock); it writes each task's runs as the task finishes, in any order, and
a restart skips every run the store holds, so a killed campaign resumes with no run lost and none
counted twice. Raising `seeds` or adding grid values to a campaign with a store runs only the new
runs (see pyclog.results.campaign_store for what counts as growth).
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from pyclog.errors import ParameterError
from pyclog.hopper import config as config_mod
from pyclog.hopper import presets
from pyclog.hopper.estimate import plural
from pyclog.hopper.progress import CampaignProgress
from pyclog.results.campaign_store import CampaignStore
from pyclog.results.store import config_digest, make_run_id

CAMPAIGN_KEYS = {"name", "scene", "seeds", "first_seed", "batch", "set", "grid"}
SEEDS_MAX = 10_000_000  # seeds per configuration
NAME_MAX = 200  # characters of a campaign's name


@dataclass(frozen=True)
class Task:
    config: int
    seeds: tuple[int, ...]


@dataclass
class Campaign:
    name: str
    text: str
    configs: list
    grid_values: list
    seeds: tuple[int, ...]
    batch: int
    executor: dict = field(default_factory=dict)
    digests: list[str] | None = None  # config_digest of each configuration, computed once

    @property
    def config_digests(self) -> list[str]:
        if self.digests is None:  # a SHA-256 of the scene text each: once per campaign, not per run id
            self.digests = [config_digest(c) for c in self.configs]
        return self.digests

    @property
    def digest(self) -> str:
        """What the store must match: the configurations (their full scenes) and the seeds."""
        key = json.dumps({"configs": self.config_digests, "seeds": [self.seeds[0], len(self.seeds)]})
        return hashlib.sha256(key.encode()).hexdigest()[:16]

    @property
    def total_runs(self) -> int:
        return len(self.configs) * len(self.seeds)

    def run_id(self, config: int, seed: int) -> str:
        return make_run_id(self.config_digests[config], seed)

    def tasks(self, done: set[str]) -> list[Task]:
        """Batches of the seeds not yet in the store, configuration by configuration."""
        out = []
        for k in range(len(self.configs)):
            todo = [s for s in self.seeds if self.run_id(k, s) not in done]
            for i in range(0, len(todo), self.batch):
                out.append(Task(k, tuple(todo[i:i + self.batch])))
        return out


def _scene_for(spec, base_dir: Path):
    if not isinstance(spec, str) or not spec.strip():
        raise ParameterError("campaign.scene", spec, '"default", "preset:NAME" or a scene file name')
    if spec == "default":
        return config_mod.default_scene()
    if spec.startswith("preset:"):
        name = spec.split(":", 1)[1]
        if name not in presets.names():
            raise ParameterError("campaign.scene", spec, f"no such preset; the presets: {', '.join(presets.names())}")
        return presets.get(name)
    path = Path(spec)
    if not path.is_absolute():
        path = base_dir / path
    if path.is_file() and _is_campaign_file(path):
        raise ParameterError("campaign.scene", spec, "is a campaign file, not a scene file")
    return config_mod.load(path)


def _is_campaign_file(path: Path) -> bool:
    try:
        return "campaign" in tomllib.loads(path.read_text(encoding="utf-8").removeprefix("\ufeff"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


def _check_int(name: str, v, lo: int, hi: int):
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ParameterError(name, v, f"must be an integer in [{lo}, {hi}]")


def check_name(v) -> str:
    """A campaign's name: a non-empty line of printable text (it names the store's campaign and the
    configurations), at most NAME_MAX characters."""
    if not isinstance(v, str) or not v.strip() or len(v) > NAME_MAX or not v.isprintable():
        raise ParameterError("campaign.name", v, f"must be a non-empty line of text of at most {NAME_MAX} characters "
                             "(no newlines, tabs or other control characters)")
    return v


def load_dict(raw: dict, text: str, base_dir: Path = Path(".")) -> Campaign:
    if "campaign" not in raw:
        hint = ("this is a scene file: run it with `pyclog run FILE`" if set(raw) & set(config_mod.SCHEMA) else None)
        raise ParameterError("campaign", None, "a campaign file needs a [campaign] section", hint)
    for key in raw:
        if key not in ("campaign", "executor") and not isinstance(raw[key], dict):
            raise ParameterError(key, raw[key], "a key outside any [section]: every key of a campaign file belongs to "
                                 "[campaign] or [executor]")
        if key not in ("campaign", "executor"):
            raise ParameterError(key, "[section]", "unknown section; allowed: [campaign], [executor]")
    c = raw["campaign"]
    if not isinstance(c, dict):
        raise ParameterError("campaign", c, "must be a [campaign] table")
    for key in c:
        if key not in CAMPAIGN_KEYS:
            raise ParameterError(f"campaign.{key}", c[key], f"unknown key; allowed: {sorted(CAMPAIGN_KEYS)}")
    seeds = c.get("seeds", 100)
    first = c.get("first_seed", 1)
    batch = c.get("batch", 8)
    name = check_name(c.get("name", "campaign"))
    _check_int("campaign.seeds", seeds, 1, SEEDS_MAX)
    _check_int("campaign.first_seed", first, 0, config_mod.SEED_MAX)
    _check_int("campaign.batch", batch, 1, config_mod.BATCH_MAX)
    if first + seeds - 1 > config_mod.SEED_MAX:
        raise ParameterError("campaign.seeds", seeds, f"the last seed first_seed + seeds - 1 = {first + seeds - 1} must "
                             f"be <= {config_mod.SEED_MAX}")
    base = _scene_for(c.get("scene", "default"), base_dir)
    for key in ("set", "grid"):
        if not isinstance(c.get(key, {}), dict):
            raise ParameterError(f"campaign.{key}", c[key], f'must be a table: [campaign.{key}] then "section.key" = ...')
    if c.get("set"):
        base = base.with_changes(dict(c["set"]))
    grid = c.get("grid", {})
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ParameterError(f"campaign.grid.{key}", values, "must be a non-empty list of values")
    keys = list(grid)
    configs, grid_values = [], []
    for combo in itertools.product(*(grid[k] for k in keys)):
        changes = dict(zip(keys, combo, strict=True))
        cfg = base.with_changes(changes) if changes else base
        configs.append(config_mod.HopperConfig(cfg.values, f"{name} {changes}"))
        grid_values.append(changes)
    config_mod.check_batch("campaign.batch", batch, max(x["grains"]["count"] for x in configs))
    digests = [config_digest(x) for x in configs]
    if len(set(digests)) != len(digests):
        raise ParameterError("campaign.grid", grid, "two grid points give the same scene")
    from pyclog.results.executors import check_spec

    executor = check_spec(dict(raw.get("executor", {})), "executor")
    return Campaign(name=name, text=text, configs=configs, grid_values=grid_values,
                    seeds=tuple(range(first, first + seeds)), batch=batch, executor=executor, digests=digests)


def load(path_or_name: str | Path) -> Campaign:
    """A campaign file, or a named campaign preset (`pyclog campaign --list`)."""
    p = Path(path_or_name)
    if not p.exists() and str(path_or_name) in campaign_presets():
        p = campaign_presets()[str(path_or_name)]
        text = p.read_text()
    elif not p.exists():
        raise ParameterError("campaign", str(path_or_name),
                             f"no such file, and not a campaign preset ({', '.join(campaign_presets())})")
    elif p.is_dir():
        raise ParameterError("campaign", str(path_or_name), "is a folder: give a campaign file (TOML)")
    else:
        text = config_mod.read_toml_text(p, "campaign")
    text = text.removeprefix("\ufeff")  # a byte-order mark: not part of the TOML
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError("campaign", str(path_or_name), f"is not valid TOML: {exc}") from exc
    return load_dict(raw, text, p.parent)


def campaign_presets() -> dict[str, Path]:
    from pyclog.datafiles import find

    d = find("data", "campaigns")
    return {p.stem: p for p in sorted(d.glob("*.toml"))}


def run_campaign(campaign: Campaign, out: str | Path, executor=None, progress: CampaignProgress | None = None,
                 log=None, on_stale: str = "refuse", store=None) -> dict:
    """Run every missing run of the campaign and write it to the store at out. Returns a summary.

    Before any work: the store's lock is taken (StoreLocked if another process writes it) and the store
    checked against the campaign (StoreMismatch), its stored runs included: runs computed under another
    contact model (pyclog.core.model_id) are refused when there are runs to add, run again (on_stale=
    "replace", each replacing its stored run), or kept (on_stale="keep-both", the new runs beside
    them). The executor is then started (its devices, or its scheduler, checked). Nothing is created
    until the first task's runs are committed. store: the campaign's writer, already open (the caller
    took the lock before its own checks), else opened here."""
    from pyclog.results.executors import make_executor

    with contextlib.nullcontext(store) if store is not None else CampaignStore(out, log).writer(campaign, on_stale) as store:
        done = store.done
        tasks = campaign.tasks(done)
        progress = progress or CampaignProgress(campaign.total_runs, len(done), mode="none")
        if log:
            log(f"campaign {campaign.name}: {plural(len(campaign.configs), 'configuration')} x "
                f"{plural(len(campaign.seeds), 'seed')} = {plural(campaign.total_runs, 'run')}; {len(done)} already in "
                f"{out}; {plural(len(tasks), 'task')} to run")
        folder = checkpoint_folder(store.path)
        _drop_stale_checkpoints(campaign, tasks, folder, log)
        try:
            written = _run_tasks(campaign, tasks, store, executor or make_executor(campaign.executor), progress,
                                 folder, log) if tasks else 0
        finally:
            with contextlib.suppress(OSError):
                folder.rmdir()  # gone once no task has a checkpoint left in it (also after a disk-full stop)
        progress.close()
    return {"runs_written": written, "runs_in_store": len(done), "total": campaign.total_runs}  # done grows with each commit


def _run_tasks(campaign: Campaign, tasks: list[Task], store, executor, progress, folder: Path, log) -> int:
    """Run the tasks on the executor, committing each one's runs as it ends; returns the runs written."""
    written = 0
    with executor:
        if log and getattr(executor, "dashboard_link", None):
            log(f"Dask dashboard: {executor.dashboard_link}")
        if hasattr(executor, "progress"):
            executor.progress = progress.task_progress() if progress.enabled else None
        if hasattr(executor, "checkpoints"):
            executor.checkpoints = str(folder)
        if hasattr(executor, "log"):
            executor.log = log
        for task, results, worker in executor.run(campaign, tasks):
            rows = [store.row(task, r, worker) for r in results]
            written += store.append(rows)
            _remove_checkpoint(campaign, task, folder)  # its runs are committed
            progress.add(len(rows), worker)
    return written


def store_bytes(campaign: Campaign, spec: dict) -> int:
    """Free bytes to ask for before a campaign: its first commits (store.bytes_for_runs) and the
    checkpoints of the tasks that may run at once (one per worker), when it checkpoints."""
    from pyclog.hopper.checkpoint import checkpoint_bytes
    from pyclog.results.executors import concurrent_tasks
    from pyclog.results.store import bytes_for_runs

    n_grains = max(c["grains"]["count"] for c in campaign.configs)
    need = bytes_for_runs(3 * campaign.batch, n_grains)
    if any(c["output"]["checkpoint_minutes"] > 0 for c in campaign.configs):
        need += concurrent_tasks(spec) * checkpoint_bytes(n_grains, campaign.batch)
    return need


def checkpoint_folder(out: str | Path) -> Path:
    """OUT.checkpoints: where the running tasks of the campaign with store OUT keep their checkpoints."""
    out = Path(out)
    return out.with_name(out.name + ".checkpoints")


def _remove_checkpoint(campaign: Campaign, task: Task, folder: Path):
    from pyclog.hopper.checkpoint import task_file, tmp_of

    path = task_file(folder, campaign.config_digests[task.config], task.seeds)
    for p in (path, tmp_of(path)):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def _drop_stale_checkpoints(campaign: Campaign, tasks: list[Task], folder: Path, log=None):
    """Remove the checkpoints of tasks this run will not run (their runs are stored, or the campaign
    changed so that its tasks are other batches): they could never be resumed."""
    from pyclog.hopper.checkpoint import task_file

    if not folder.is_dir():
        return
    wanted = {task_file(folder, campaign.config_digests[t.config], t.seeds).name for t in tasks}
    for p in sorted(folder.iterdir()):
        if p.name not in wanted and p.is_file():
            p.unlink()
            if log and not p.name.endswith(".tmp"):
                log(f"removed checkpoint {p}: no task of this campaign run resumes from it")
