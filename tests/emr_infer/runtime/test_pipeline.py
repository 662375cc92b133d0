"""``staged``: the three-stage batch loop gives the plain loop's results, order and failures."""

import random
import threading
import time

import pytest

from emr_infer.runtime.pipeline import staged


class Stages:
    """read / run / write that record what they saw, on which thread, with jittered timing."""

    def __init__(self, fail_read=None, fail_write=None, slow_write=None, slow_run=False, seed=0):
        self.fail_read, self.fail_write, self.slow_write = fail_read, fail_write, slow_write
        self.slow_run = slow_run
        self.rng = random.Random(seed)
        self.lock = threading.Lock()
        self.reads, self.runs, self.writes = [], [], []
        self.threads = {"read": set(), "run": set(), "write": set()}
        self.ahead = []  # items read (beyond the one running) as each run ends

    def _pause(self):
        with self.lock:
            delay = self.rng.uniform(0, 0.004)
        time.sleep(delay)

    def read(self, k):
        self.threads["read"].add(threading.current_thread().name)
        self._pause()
        if k == self.fail_read:
            raise ValueError(f"bad frame {k}")
        with self.lock:
            self.reads.append(k)
        return ("read", k)

    def run(self, value):
        self.threads["run"].add(threading.current_thread().name)
        time.sleep(0.02) if self.slow_run else self._pause()
        with self.lock:
            self.runs.append(value[1])
            self.ahead.append(len(self.reads) - len(self.runs))
        return ("ran", value[1])

    def write(self, value):
        k = value[1]
        self.threads["write"].add(threading.current_thread().name)
        if k == self.slow_write:
            time.sleep(0.2)
        self._pause()
        if k == self.fail_write:
            raise OSError(28, f"disk full at {k}")
        with self.lock:
            self.writes.append(k)
        return k * 10


@pytest.mark.parametrize("depth", [0, 1, 2, 4])
def test_results_come_in_item_order_as_the_plain_loop_gives_them(depth):
    stages = Stages(seed=depth)
    out = list(staged(range(12), stages.read, stages.run, stages.write, depth))
    assert out == [k * 10 for k in range(12)]
    assert stages.reads == stages.runs == stages.writes == list(range(12))


@pytest.mark.parametrize("depth", [1, 2, 3])
def test_reads_stay_at_most_depth_items_ahead_of_the_model(depth):
    stages = Stages(slow_run=True, seed=10 + depth)  # a slow model: the reader runs ahead to its limit
    list(staged(range(12), stages.read, stages.run, stages.write, depth))
    assert max(stages.ahead) == depth


def test_each_stage_has_its_own_thread_and_the_model_runs_on_the_callers():
    stages = Stages()
    list(staged(range(6), stages.read, stages.run, stages.write, 2))
    assert stages.threads["run"] == {threading.current_thread().name}
    assert len(stages.threads["read"]) == len(stages.threads["write"]) == 1
    assert stages.threads["read"].isdisjoint(stages.threads["write"] | stages.threads["run"])
    assert stages.threads["write"].isdisjoint(stages.threads["run"])


def test_depth_zero_is_the_plain_loop_on_one_thread():
    stages = Stages()
    list(staged(range(4), stages.read, stages.run, stages.write, 0))
    assert stages.threads["read"] == stages.threads["write"] == {threading.current_thread().name}


@pytest.mark.parametrize("depth", [0, 2])
def test_a_read_error_is_raised_after_every_earlier_item_is_written(depth):
    stages = Stages(fail_read=5)
    with pytest.raises(ValueError, match="bad frame 5"):
        list(staged(range(10), stages.read, stages.run, stages.write, depth))
    assert stages.writes == [0, 1, 2, 3, 4] and stages.runs == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("depth", [0, 1, 3])
def test_a_write_error_stops_the_writes_behind_it(depth):
    stages = Stages(fail_write=3)
    with pytest.raises(OSError, match="disk full at 3"):
        list(staged(range(10), stages.read, stages.run, stages.write, depth))
    assert stages.writes == [0, 1, 2]


def test_an_earlier_write_error_wins_over_a_later_read_error():
    stages = Stages(fail_read=3, fail_write=1, slow_write=1)
    with pytest.raises(OSError, match="disk full at 1"):
        list(staged(range(10), stages.read, stages.run, stages.write, 3))
    assert stages.writes == [0]


def test_the_items_are_iterated_on_the_reader_thread_only():
    seen = set()

    def items():
        for k in range(5):
            seen.add(threading.current_thread().name)
            yield k

    assert list(staged(items(), lambda k: k, lambda k: k, lambda k: k, 2)) == list(range(5))
    assert seen and threading.current_thread().name not in seen


def test_closing_the_generator_early_waits_for_the_queued_writes():
    stages = Stages()
    gen = staged(range(50), stages.read, stages.run, stages.write, 2)
    assert next(gen) == 0
    gen.close()
    assert stages.writes == stages.runs and len(stages.writes) <= 4
