"""A batch in lanes (pyclog.hopper.lanes): the seeds dealt to sub-devices of the CPU, one engine each,
polled side by side. The results are bitwise those of one engine on the whole device; a checkpoint of
lanes resumes bitwise; bad lane counts are refused before any work; where lanes are not used."""

import pytest
from test_checkpoint import Interrupted, StopAtPoll, assert_same_results
from tiny_hopper import tiny

from pyclog.core.device import cpu_lanes
from pyclog.errors import ParameterError
from pyclog.hopper import checkpoint as ck
from pyclog.hopper.clog_criteria import Criterion
from pyclog.hopper.lanes import LANES_ENV, deal, lanes_for, wanted_lanes
from pyclog.hopper.protocol import Hooks, run_batch

SEEDS = [1, 2, 3]


class Lines:
    """A progress object that keeps the status lines."""

    enabled = True

    def __init__(self):
        self.lines = []

    def update(self, text, force=False):
        self.lines.append(text)

    def close(self):
        pass


@pytest.fixture(scope="module")
def cpu(device):
    if not device.type & 2 or device.max_compute_units < 2:  # CL_DEVICE_TYPE_CPU
        pytest.skip("lanes need a CPU device of at least 2 compute units")
    return device


@pytest.fixture(scope="module")
def one_engine(cpu):
    return run_batch(tiny(), SEEDS, device=cpu, lanes=1)


def test_deal_keeps_the_seed_order_in_parts_as_equal_as_can_be():
    assert deal([1, 2, 3, 4, 5], 2) == [[1, 2, 3], [4, 5]]
    assert deal([7, 8, 9], 3) == [[7], [8], [9]]
    assert deal(list(range(10)), 4) == [[0, 1, 2], [3, 4, 5], [6, 7], [8, 9]]


def test_cpu_lanes_are_sub_devices_of_an_equal_share_of_the_cores(cpu):
    units = cpu.max_compute_units
    lanes = cpu_lanes(cpu, 2)
    assert len(lanes) == 2
    assert all(d.max_compute_units == units // 2 and d.parent_device == cpu for d in lanes)
    assert cpu_lanes(cpu, 2) is lanes  # made once per (device, lanes)
    assert cpu_lanes(cpu, 1) == [cpu]
    assert len(cpu_lanes(cpu, 10 * units)) == units  # at most one lane per core
    assert lanes_for(cpu, 1) == [cpu]  # one seed: one engine


@pytest.mark.parametrize("value", [0, -1, 2.5, True, "2"])
def test_a_bad_lane_count_is_refused_before_any_work(value):
    with pytest.raises(ParameterError, match="lanes"):
        wanted_lanes(value)
    with pytest.raises(ParameterError, match="lanes"):
        run_batch(tiny(), SEEDS, device="no such device is looked for", lanes=value)


def test_a_bad_lanes_environment_value_names_the_variable(monkeypatch):
    monkeypatch.setenv(LANES_ENV, "many")
    with pytest.raises(ParameterError, match=LANES_ENV):
        wanted_lanes()
    monkeypatch.setenv(LANES_ENV, "3")
    assert wanted_lanes() == 3
    assert wanted_lanes(2) == 2  # an argument wins


@pytest.mark.parametrize("lanes", [2, 3])
def test_lanes_give_the_results_of_one_engine_bitwise(cpu, one_engine, lanes):
    if cpu.max_compute_units < lanes:
        pytest.skip(f"{lanes} lanes need {lanes} compute units")
    lines = Lines()
    got = run_batch(tiny(), SEEDS, device=cpu, lanes=lanes, progress=lines)
    assert lines.lines and lines.lines[-1].endswith(f"in {lanes} lanes")  # the batch really ran in lanes
    assert [r.seed for r in got] == SEEDS
    assert sum(r.avalanche_size for r in got) > 0  # grains left: the comparison holds exit times
    assert_same_results(got, one_engine)


def test_lanes_follow_watched_criteria_as_one_engine_does(cpu):
    cfg = tiny()
    watch = {"global": Criterion.from_config(cfg, name="global")}
    want = run_batch(cfg, [1, 2], device=cpu, lanes=1, watch=watch)
    got = run_batch(cfg, [1, 2], device=cpu, lanes=2, watch=watch)
    assert all(r.watched is not None for r in got)
    assert_same_results(got, want)


def test_lanes_are_left_out_where_something_looks_at_the_engine(cpu):
    """Hooks, snapshots or a profile see one engine with every replica: such a batch runs on the whole device."""
    class Seen(Hooks):
        def __init__(self):
            self.sims = set()

        def ended(self, sim, replica, result):
            self.sims.add(id(sim))

    seen, lines = Seen(), Lines()
    run_batch(tiny(), [1, 2], device=cpu, lanes=2, hooks=seen, progress=lines)
    assert len(seen.sims) == 1 and not lines.lines[-1].endswith("lanes")


def test_a_batch_of_lanes_resumes_bitwise_from_its_checkpoint(cpu, one_engine, tmp_path):
    """Poll 150 (step 15,000): seeds 1 and 3 have clogged (steps 11,100 and 13,300), seed 2 flows on
    (to 16,200): lane [3] is done and lane [1, 2] running when the checkpoint is written."""
    cfg, path = tiny(), tmp_path / "lanes.ckpt"
    saving = ck.BatchCheckpoint(path, minutes=1e-9)  # every poll
    with pytest.raises(Interrupted):
        run_batch(cfg, SEEDS, device=cpu, lanes=2, progress=StopAtPoll(150), checkpoint=saving)
    meta, arrays = ck.read(path)
    assert meta["tag"]["seeds"] == SEEDS and meta["tag"]["lanes"] == [[1, 2], [3]]
    assert {name.split(".")[0] for name in arrays} == {"lane0", "lane1"}
    said = []
    got = run_batch(cfg, SEEDS, device=cpu, lanes=2, checkpoint=ck.BatchCheckpoint(path, minutes=0, log=said.append))
    assert len(said) == 1 and said[0].startswith("resuming seeds 1-3 from checkpoint at t = ")
    assert "step 14,900" in said[0]
    assert_same_results(got, one_engine)
    # another split of the seeds does not resume from it: said, and the batch starts from the beginning
    said.clear()
    again = run_batch(cfg, SEEDS, device=cpu, lanes=1, checkpoint=ck.BatchCheckpoint(path, minutes=0, log=said.append))
    assert any("split of the seeds into lanes" in m for m in said)
    assert_same_results(again, one_engine)
