"""dipr_ros.app.jobs: the bounded drop-oldest queue between the callbacks and the worker."""

import pytest

from dipr_ros.app.jobs import DropOldestQueue


def test_drop_oldest_queue_is_bounded_and_counts_drops():
    q = DropOldestQueue(2)
    assert q.put(1) is None and q.put(2) is None
    assert q.put(3) == 1 and q.put(4) == 2
    assert len(q) == 2 and q.dropped == 2 and q.put_count == 4 and q.high_water == 2
    assert q.get(0.01) == 3 and q.get(0.01) == 4 and q.get(0.01) is None
    assert q.taken == 2 and q.put_count == q.taken + q.dropped
    q.close()
    assert q.get(10.0) is None  # returns at once once closed
    with pytest.raises(ValueError):
        DropOldestQueue(0)


def test_queue_get_wakes_on_put():
    import threading
    import time

    q = DropOldestQueue(1)
    threading.Timer(0.05, q.put, args=("x",)).start()
    t = time.monotonic()
    assert q.get(5.0) == "x"
    assert time.monotonic() - t < 2.0
