"""SIGINT / SIGTERM as a request to stop, the same for dipr_replay, dipr_play and register_node:
the first signal is noted (the caller stops at its next safe point), a second one raises
KeyboardInterrupt (stop now) unless the caller only wants them noted."""

from __future__ import annotations

import signal
import threading
from typing import Callable

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """Handlers for SIGINT and SIGTERM: `received` lists the signals in order; `on_first()` runs on
    the first; a later one raises KeyboardInterrupt when `interrupt_on_repeat`. The handlers take
    no locks (a signal may arrive anywhere). Installed only on the main thread (elsewhere Python
    delivers no signals): `install()`, then `restore()` puts the previous handlers back."""

    def __init__(self, on_first: Callable[[], None] | None = None, interrupt_on_repeat: bool = True):
        self.on_first = on_first
        self.interrupt_on_repeat = interrupt_on_repeat
        self.received: list[int] = []
        self._previous: dict = {}

    @property
    def requested(self) -> bool:
        """A stop was asked for."""
        return bool(self.received)

    def install(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._previous = {sig: signal.signal(sig, self._handle) for sig in SIGNALS}
        return self

    def ignore(self) -> None:
        """Ignore both signals until `restore()` (e.g. while outputs are finalised)."""
        for sig in self._previous:
            signal.signal(sig, signal.SIG_IGN)

    def restore(self) -> None:
        for sig, old in self._previous.items():
            if old is not None:  # None: a handler installed outside Python
                signal.signal(sig, old)
        self._previous = {}

    def _handle(self, signum, frame) -> None:
        if self.received and self.interrupt_on_repeat:
            raise KeyboardInterrupt
        first = not self.received
        self.received.append(signum)
        if first and self.on_first is not None:
            self.on_first()
