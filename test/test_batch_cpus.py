"""dipr_batch's threads and CPU pinning (dipr_ros.tools.batch.cpus): each running task on CPUs
no other task holds, the pin undone afterwards, unpinned when every CPU is taken."""

from __future__ import annotations

import os

import pytest

from dipr_ros.tools.batch import cpus

pinning = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or cpus.fcntl is None, reason="no CPU affinity on this platform"
)


@pytest.fixture(autouse=True)
def own_locks(tmp_path, monkeypatch):
    """Lock files of these tests only (not those of other dipr_batch runs on the machine)."""
    monkeypatch.setenv(cpus.LOCK_DIR_VARIABLE, str(tmp_path / "locks"))


def test_thread_env():
    assert cpus.thread_env(1) == {
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "NUMBA_NUM_THREADS": "1",
    }
    assert cpus.thread_env(0)["OMP_NUM_THREADS"] == "1"


@pinning
def test_claim_pins_and_restores():
    machine = cpus.machine_cpus()
    before = os.sched_getaffinity(0)
    with cpus.claim(1) as held:
        assert len(held) == 1 and held[0] in machine
        assert os.sched_getaffinity(0) == set(held)
        assert cpus.machine_cpus() == machine  # what the process started with, not the pin
    assert os.sched_getaffinity(0) == before


@pinning
def test_claims_hold_distinct_cpus_and_run_unpinned_when_all_are_taken():
    machine = cpus.machine_cpus()
    with cpus.claim(len(machine)) as everything:
        assert sorted(everything) == machine
        with cpus.claim(1) as none:
            assert none == []  # every CPU held: runs unpinned
    if len(machine) >= 2:
        with cpus.claim(1) as a, cpus.claim(1) as b:
            assert len(a) == len(b) == 1 and a != b
    with cpus.claim(1, pin=False) as off:
        assert off == []


@pinning
def test_a_dead_holder_releases_its_cpu():
    """The lock goes with the process: a killed worker leaks no CPU."""
    machine = cpus.machine_cpus()
    pid = os.fork()
    if pid == 0:  # the child takes every CPU and dies holding them
        try:
            with cpus.claim(len(machine)):
                os._exit(0)
        finally:
            os._exit(1)
    os.waitpid(pid, 0)
    with cpus.claim(len(machine)) as held:
        assert sorted(held) == machine
