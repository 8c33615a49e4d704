"""dipr_ros.app.signals: the first SIGINT / SIGTERM is noted, a second one interrupts (or is noted
too), and the previous handlers come back."""

import os
import signal
import threading

import pytest

from dipr_ros.app.signals import StopSignals


def test_first_signal_is_noted_a_second_interrupts():
    before = signal.getsignal(signal.SIGINT)
    calls = []
    s = StopSignals(on_first=lambda: calls.append(1)).install()
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        assert s.requested and s.received == [signal.SIGTERM] and calls == [1]
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    finally:
        s.restore()
    assert signal.getsignal(signal.SIGINT) is before


def test_only_noted_and_ignored():
    s = StopSignals(interrupt_on_repeat=False).install()
    try:
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        assert s.received == [signal.SIGINT, signal.SIGINT]
        s.ignore()
        os.kill(os.getpid(), signal.SIGTERM)  # ignored: neither noted nor fatal
        assert len(s.received) == 2
    finally:
        s.restore()


def test_not_installed_off_the_main_thread():
    before = signal.getsignal(signal.SIGINT)
    out = []
    t = threading.Thread(target=lambda: out.append(StopSignals().install()))
    t.start()
    t.join()
    assert signal.getsignal(signal.SIGINT) is before
    out[0].restore()
