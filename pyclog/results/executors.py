"""Executors: how campaign tasks (batches of seeds of one configuration) get run.

- InProcess (kind "local", the default): one device in this process, no Dask needed.
- Dask (kinds "dask-local", "dask", "jobqueue"): a distributed.Client on a LocalCluster with one worker
  process per OpenCL device on this machine, on an existing scheduler (executor.scheduler or
  --scheduler tcp://...), or on a dask-jobqueue cluster (SLURM, PBS, ...) described in the campaign
  file. Each worker owns one OpenCL device: $PYCLOG_DEVICE on the worker if set, else device
  (worker number mod number of devices); it builds its kernels once (the program cache is per
  process) and runs tasks with run_task. A worker that dies mid-task: Dask reruns the task elsewhere;
  the driver writes by run id, so a repeated result is never stored twice.

Every executor yields (task, results, worker name) as tasks finish, in any order.
"""

from __future__ import annotations

import os
import socket
import sys

from pyclog.errors import DeviceError, PyclogError


def run_task(scene_toml: str, seeds, device=None, progress=None, checkpoint: str | None = None,
             log=None) -> tuple[list[dict], str]:
    """Run one task on this process's device; returns (the runs as dicts, worker label).
    progress: a protocol.Progress-like object for the task's status line (None: silent).
    checkpoint: the task's checkpoint file (pyclog.hopper.checkpoint.task_file): the task resumes from it
    and saves to it every output.checkpoint_minutes (None: no checkpoints); log: its messages."""
    from pyclog.hopper.checkpoint import BatchCheckpoint
    from pyclog.hopper.config import load
    from pyclog.hopper.protocol import run_batch

    cfg = load(scene_toml, is_text=True)
    minutes = cfg["output"]["checkpoint_minutes"]
    ckpt = BatchCheckpoint(checkpoint, minutes, log=log) if checkpoint and minutes > 0 else None
    results = run_batch(cfg, list(seeds), device=device, progress=progress, checkpoint=ckpt)
    return [r.as_dict() for r in results], _worker_label()


def _to_stderr(message: str):
    print(message, file=sys.stderr, flush=True)


def checkpoint_of(campaign, task, folder) -> str | None:
    """The checkpoint file of a task in the campaign's checkpoint folder (None: no folder)."""
    if folder is None:
        return None
    from pyclog.hopper.checkpoint import task_file

    return str(task_file(folder, campaign.config_digests[task.config], task.seeds))


def _worker_label() -> str:
    try:
        from distributed import get_worker

        return f"dask-worker-{get_worker().name}"
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def _worker_device(name=None):
    """The device of a Dask worker: $PYCLOG_DEVICE, else the usable devices (GPUs first) dealt out
    by worker number (all workers share the one device of a CPU-only machine)."""
    if os.environ.get("PYCLOG_DEVICE"):
        return os.environ["PYCLOG_DEVICE"]
    from pyclog.core.device import usable_devices

    usable = usable_devices()
    if not usable:
        raise DeviceError(f"the Dask worker on {socket.gethostname()} has no OpenCL device that builds kernels; "
                          "install a driver there (see README, 'OpenCL drivers')")
    if name is None:
        from distributed import get_worker

        name = get_worker().name
    k = int(name) if isinstance(name, int) or str(name).isdigit() else 0
    return usable[k % len(usable)].index


def usable_cores() -> int:
    """The CPU cores this process may use (a batch job's share of a node, not the node's)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def local_workers(workers: int | None = None, gpus: int | None = None, cores: int | None = None,
                  environ=None) -> tuple[int, dict[str, str]]:
    """How many worker processes `dask-local` starts on this machine, and the environment each starts with.

    With GPUs: `workers`, else one per GPU, each owning one. Without (the CPU's OpenCL driver, PoCL):
    `workers`, else one per core, and each worker's PoCL runs cores // workers threads
    (POCL_MAX_PTHREAD_COUNT; a value already set in the environment is kept). Measured on 2 cores
    (docs/bench/cpu-workers.md): a second PoCL thread added 1.0x-1.3x to one process's `small` runs
    per hour, a second process 2x; a 64-run campaign ran 1.37x faster on dask-local than on local (whose
    batches run in lanes, one engine per core in the one process: pyclog.hopper.lanes).
    gpus, cores, environ: this machine's (None: found here); for tests."""
    if gpus is None:
        from pyclog.core.device import list_devices

        gpus = len([d for d in list_devices() if d.kind == "GPU"])
    if gpus:
        return workers or gpus, {}
    cores = usable_cores() if cores is None else cores
    n = workers or cores
    environ = os.environ if environ is None else environ
    threads = environ.get("POCL_MAX_PTHREAD_COUNT") or str(max(cores // n, 1))
    return n, {"POCL_MAX_PTHREAD_COUNT": threads}


def dask_task(scene_toml: str, seeds, checkpoint: str | None = None):
    # the checkpoint folder is the driver's: a worker that cannot write there says so and goes on without
    return run_task(scene_toml, seeds, device=_worker_device(), checkpoint=checkpoint, log=_to_stderr)


def check_worker(dask_worker=None):
    """Run on each worker (client.run) before any task: it must have a device that builds kernels."""
    from pyclog.core.device import device_label, select_device

    return device_label(select_device(_worker_device(dask_worker.name if dask_worker else None)))


class InProcess:
    def __init__(self, device=None):
        self.device = device
        self.progress = None  # set by run_campaign: the running task's status goes there
        self.checkpoints = None  # set by run_campaign: the folder of the tasks' checkpoints
        self.log = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def run(self, campaign, tasks):
        for task in tasks:
            results, worker = run_task(campaign.configs[task.config].to_toml(), task.seeds, self.device, self.progress,
                                       checkpoint_of(campaign, task, self.checkpoints), self.log)
            yield task, results, "local"


class Dask:
    """Tasks on a Dask cluster; the caller's process stays the only writer of the store."""

    def __init__(self, kind: str, workers: int | None = None, scheduler: str | None = None,
                 dashboard: str = "127.0.0.1:8787", jobqueue: dict | None = None, client=None):
        self.kind, self.workers, self.scheduler = kind, workers, scheduler
        self.dashboard, self.jobqueue = dashboard, jobqueue or {}
        self.client, self._own = client, client is None
        self.cluster = None
        self.checkpoints = None  # set by run_campaign: the folder of the tasks' checkpoints

    def __enter__(self):
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise PyclogError("Dask executors need `pip install pyclog-dem[dask]` (distributed)") from exc
        if self.client is None:
            if self.kind == "dask-local":
                n, env = local_workers(self.workers)
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                            dashboard_address=self.dashboard, host="127.0.0.1", env=env)
                self.client = Client(self.cluster)
            elif self.kind == "dask":
                if not self.scheduler:
                    raise PyclogError("executor kind 'dask' needs a scheduler address (--scheduler tcp://host:8786)")
                try:
                    self.client = Client(self.scheduler, timeout="10s")
                except (OSError, TimeoutError) as exc:
                    raise PyclogError(f"cannot reach the Dask scheduler at {self.scheduler}: {exc}") from exc
            elif self.kind == "jobqueue":
                self.cluster = _jobqueue_cluster(self.jobqueue)
                self.client = Client(self.cluster)
        # every worker must have a device before any work starts
        try:
            labels = self.client.run(check_worker)
        except Exception as exc:  # noqa: BLE001 - the worker's error is the message
            raise DeviceError(f"a Dask worker cannot run pyclog: {exc}") from exc
        self.worker_devices = labels
        return self

    @property
    def dashboard_link(self) -> str | None:
        """The Dask dashboard's address (None when the scheduler has none)."""
        try:
            return self.client.dashboard_link if self.client is not None else None
        except (AttributeError, KeyError):
            return None

    def __exit__(self, *exc):
        if self._own and self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        return False

    def run(self, campaign, tasks):
        from distributed import as_completed

        futures = {}
        for task in tasks:
            fut = self.client.submit(dask_task, campaign.configs[task.config].to_toml(), task.seeds,
                                     checkpoint_of(campaign, task, self.checkpoints), pure=False, retries=3,
                                     key=f"pyclog-{campaign.digest}-{task.config}-{task.seeds[0]}")
            futures[fut] = task
        for fut in as_completed(futures):
            results, worker = fut.result()
            yield futures[fut], results, worker


def _jobqueue_cluster(spec: dict):
    try:
        import dask_jobqueue
    except ImportError as exc:
        raise PyclogError("executor kind 'jobqueue' needs `pip install dask-jobqueue`") from exc
    spec = dict(spec)
    system = spec.pop("system", "slurm").lower()
    jobs = int(spec.pop("jobs", 1))
    if system not in JOB_SYSTEMS:
        raise PyclogError(f"executor.jobqueue.system = {system!r}: must be one of {list(JOB_SYSTEMS)}")
    try:
        cluster = getattr(dask_jobqueue, JOB_SYSTEMS[system])(**spec)
    except (TypeError, ValueError) as exc:  # a setting dask-jobqueue refuses: its own words
        raise PyclogError(f"executor.jobqueue: dask-jobqueue's {JOB_SYSTEMS[system]} refuses these settings: {exc}") from None
    cluster.scale(jobs=jobs)
    return cluster


KINDS = ("local", "dask-local", "dask", "jobqueue")
SPEC_KEYS = ("kind", "workers", "scheduler", "dashboard", "jobqueue")
JOB_SYSTEMS = {"slurm": "SLURMCluster", "pbs": "PBSCluster", "sge": "SGECluster", "lsf": "LSFCluster",
               "htcondor": "HTCondorCluster"}
WORKERS_MAX = 4096
JOBS_MAX = 10_000


def check_spec(spec: dict, where: str = "executor") -> dict:
    """An executor description ([executor] of a campaign file, with the command line's changes), every
    key checked before any work: ParameterError naming the first bad one. Returns spec."""
    from pyclog.errors import ParameterError

    for key in spec:
        if key not in SPEC_KEYS:
            raise ParameterError(f"{where}.{key}", spec[key], f"unknown key; allowed in [{where}]: {list(SPEC_KEYS)}")
    if spec.get("kind", "local") not in KINDS:
        raise ParameterError(f"{where}.kind", spec.get("kind"), f"must be one of {list(KINDS)}")
    w = spec.get("workers")
    if w is not None and (isinstance(w, bool) or not isinstance(w, int) or not 1 <= w <= WORKERS_MAX):
        raise ParameterError(f"{where}.workers", w, f"must be an integer in [1, {WORKERS_MAX}]")
    for key in ("scheduler", "dashboard"):
        v = spec.get(key)
        if v is not None and (not isinstance(v, str) or not v.strip() or not v.isprintable()):
            raise ParameterError(f"{where}.{key}", v, "must be an address on one line, e.g. tcp://host:8786"
                                 if key == "scheduler" else "must be an address on one line, e.g. 127.0.0.1:8787")
    jq = spec.get("jobqueue")
    if jq is not None:
        if not isinstance(jq, dict):
            raise ParameterError(f"{where}.jobqueue", jq, f"must be a table: [{where}.jobqueue]")
        system = jq.get("system", "slurm")
        if not isinstance(system, str) or system.lower() not in JOB_SYSTEMS:
            raise ParameterError(f"{where}.jobqueue.system", system, f"must be one of {list(JOB_SYSTEMS)}")
        jobs = jq.get("jobs", 1)
        if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= JOBS_MAX:
            raise ParameterError(f"{where}.jobqueue.jobs", jobs, f"must be an integer in [1, {JOBS_MAX}]")
        allowed = _jobqueue_keys(system.lower())
        for key in jq:
            if allowed is not None and key not in allowed:
                raise ParameterError(f"{where}.jobqueue.{key}", jq[key], "not a setting of dask-jobqueue's "
                                     f"{JOB_SYSTEMS[system.lower()]}; allowed: {sorted(allowed)}")
    return spec


def concurrent_tasks(spec: dict) -> int:
    """How many tasks an executor may run at once (one per worker): what a campaign's disk check
    reserves checkpoints for. An existing scheduler's workers are not known before it is reached: its
    executor.workers, else 1."""
    kind = spec.get("kind", "local")
    if kind == "jobqueue":
        jq = spec.get("jobqueue") or {}
        return int(jq.get("jobs", 1)) * max(int(jq.get("processes") or 1), 1)
    if kind == "local":
        return 1
    if kind == "dask-local" and not spec.get("workers"):
        return local_workers()[0]
    return int(spec.get("workers") or 1)


def _jobqueue_keys(system: str) -> set[str] | None:
    """The keyword arguments dask-jobqueue's cluster class of this system takes, with jobs and system
    (None: dask-jobqueue is not installed, and the executor says so when it starts)."""
    try:
        import dask_jobqueue
        from dask_jobqueue.core import Job, JobQueueCluster
    except ImportError:
        return None
    import inspect

    cls = getattr(dask_jobqueue, JOB_SYSTEMS[system])
    names = {"jobs", "system"}
    for f in (cls.job_cls.__init__, Job.__init__, JobQueueCluster.__init__):
        names |= set(inspect.signature(f).parameters)
    return names - {"self", "job_cls", "job_kwargs", "base_class_kwargs", "scheduler", "config_name", "n_workers"}


def make_executor(spec: dict, device=None):
    check_spec(spec)
    kind = spec.get("kind", "local")
    if kind == "local":
        return InProcess(device)
    return Dask(kind, workers=spec.get("workers"), scheduler=spec.get("scheduler"),
                dashboard=spec.get("dashboard", "127.0.0.1:8787"), jobqueue=spec.get("jobqueue"))
