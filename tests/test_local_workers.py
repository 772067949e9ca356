"""dask-local's layout on this machine (pyclog.results.executors.local_workers): one worker per GPU, or on a
machine without one, one worker per core with PoCL's threads shared out; and a run's bits do not depend on
how many threads PoCL runs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pyclog.results.executors import concurrent_tasks, local_workers


@pytest.mark.parametrize("workers, gpus, cores, environ, want", [
    (None, 0, 2, {}, (2, {"POCL_MAX_PTHREAD_COUNT": "1"})),   # a worker per core, one thread each
    (1, 0, 2, {}, (1, {"POCL_MAX_PTHREAD_COUNT": "2"})),      # one worker: every core's thread
    (2, 0, 8, {}, (2, {"POCL_MAX_PTHREAD_COUNT": "4"})),
    (3, 0, 2, {}, (3, {"POCL_MAX_PTHREAD_COUNT": "1"})),      # more workers than cores: still one thread
    (None, 0, 8, {"POCL_MAX_PTHREAD_COUNT": "2"}, (8, {"POCL_MAX_PTHREAD_COUNT": "2"})),  # the user's own kept
    (None, 2, 8, {}, (2, {})),                                # GPUs: one worker each, nothing set
    (5, 2, 8, {}, (5, {})),
])
def test_local_workers(workers, gpus, cores, environ, want):
    assert local_workers(workers, gpus=gpus, cores=cores, environ=environ) == want


def test_concurrent_tasks_of_dask_local_is_its_worker_count():
    assert concurrent_tasks({"kind": "dask-local"}) == local_workers()[0]
    assert concurrent_tasks({"kind": "dask-local", "workers": 3}) == 3
    assert concurrent_tasks({"kind": "local"}) == 1


RUN = """
import json, sys
sys.path.insert(0, sys.argv[1])
from tiny_hopper import tiny
from pyclog.hopper.protocol import run_batch
r = run_batch(tiny(), [1, 2, 3])
print(json.dumps([[x.avalanche_size, list(x.exit_times_s)] for x in r]))
"""


def _runs_with_threads(threads: int):
    env = dict(os.environ, POCL_MAX_PTHREAD_COUNT=str(threads))
    out = subprocess.run([sys.executable, "-c", RUN, str(Path(__file__).parent)], env=env, capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out)


def test_the_same_bits_with_one_or_two_pocl_threads():
    """Every work-item's sums run in a fixed order and the only atomics are on integers, so how PoCL deals the
    work-groups to its threads changes nothing: exit times equal to the bit (json keeps every digit of a float)."""
    one, two = _runs_with_threads(1), _runs_with_threads(2)
    assert one == two
    assert sum(a for a, _ in one) > 0  # grains left: the comparison holds exit times


def test_dask_local_workers_get_the_layout():
    pytest.importorskip("distributed")
    from pyclog.results.executors import Dask

    n, env = local_workers(2)
    with Dask("dask-local", workers=2, dashboard=":0") as ex:
        seen = ex.client.run(lambda: {k: os.environ.get(k) for k in ("POCL_MAX_PTHREAD_COUNT",)})
    assert len(seen) == n == 2
    for worker_env in seen.values():
        for key, value in env.items():
            assert worker_env[key] == value


def _advice_expected() -> bool:
    import pyopencl as cl

    from pyclog.core.device import select_device

    return bool(select_device(None).type & cl.device_type.CPU) and local_workers(gpus=0)[0] >= 2


def test_a_local_campaign_on_a_cpu_is_told_of_dask_local():
    from pyclog.cli_campaign import executor_advice
    from pyclog.core.device import select_device

    said = executor_advice({"kind": "local"}, select_device(None))
    assert ("--executor dask-local" in said) == _advice_expected()
    assert executor_advice({"kind": "dask-local"}, None) == ""
    assert executor_advice({"kind": "dask", "scheduler": "tcp://x:1"}, None) == ""
