"""dipr_ros.app.worker: the two phases of a job on two threads, in order, stoppable (no timing)."""

import threading

import pytest

from dipr_ros.app.jobs import DropOldestQueue
from dipr_ros.app.worker import PipelinedWorker


def _worker(overlap, finish_gate=None):
    jobs = DropOldestQueue(100)
    published, log = [], []
    lock = threading.Lock()

    def prepare(job):
        with lock:
            log.append(("prepare", job))
        return job

    def finish(prepared, cancel):
        if finish_gate is not None:
            finish_gate(prepared)
        with lock:
            log.append(("finish", prepared))
        return prepared * 2

    w = PipelinedWorker(jobs, prepare, finish, lambda out, prepared: published.append(out), overlap, 0.05)
    return w, jobs, published, log


@pytest.mark.parametrize("overlap", [True, False])
def test_worker_processes_every_job_in_order(overlap):
    w, jobs, published, _ = _worker(overlap)
    w.start()
    for k in range(20):
        jobs.put(k)
    assert _wait(lambda: len(published) == 20)
    assert published == [2 * k for k in range(20)]
    assert w.stop(10.0) and w.prepared == w.finished == 20 and w.error is None


def test_overlap_prepares_the_next_job_while_one_is_finished():
    release = threading.Event()
    w, jobs, published, log = _worker(True, lambda prepared: prepared == 0 and release.wait(10.0))
    w.start()
    jobs.put(0)
    jobs.put(1)
    assert _wait(lambda: ("prepare", 1) in log)  # while job 0 is still in its finish phase
    assert ("finish", 0) not in log
    release.set()
    assert _wait(lambda: published == [0, 2])
    assert w.stop(10.0)


def test_stop_cancels_and_an_error_ends_the_worker():
    w, jobs, published, _ = _worker(True, lambda prepared: (_ for _ in ()).throw(RuntimeError("boom")))
    w.start()
    jobs.put(0)
    assert _wait(lambda: w.error is not None)
    assert isinstance(w.error, RuntimeError) and published == []
    assert w.stop(10.0)


def _wait(cond, timeout=10.0):
    ev = threading.Event()
    for _ in range(int(timeout / 0.01)):
        if cond():
            return True
        ev.wait(0.01)
    return cond()
