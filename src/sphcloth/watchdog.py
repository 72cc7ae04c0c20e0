"""The stall watchdog: a run in which no step or frame completes for too long prints every thread's stack and exits.

The run calls ``beat()`` after every step (every frame where a CUDA graph runs the frame's steps) and after every
frame's recorders. The time allowed between two beats is ``max(floor_s, factor * longest interval seen)``: a floor of
a minute by default, and twenty times the slowest step or frame so far, so a large run on a slow machine is not cut
short. Model building and the first compilation of the kernels happen before the watchdog starts.

Two timers watch, because a stall may hold the GIL (a deadlock inside an import holds it: no Python thread can run):
- a Python thread, which on timeout writes one line naming the stall and the time waited, then the stacks of all
  threads (``faulthandler.dump_traceback``), and ends the process with ``EXIT_STALLED``;
- ``faulthandler.dump_traceback_later``, a C thread that needs no GIL, armed a few seconds beyond the Python timer and
  re-armed by that thread while it runs; it dumps the stacks and exits with status 1.
Every file a run writes is written whole or not at all (``recorder.atomic_write_bytes``), so what was written stays
readable; ``stats.json`` holds the frames completed.

Test hook: ``SPHCLOTH_TEST_STALL=N`` stalls the run at the N-th beat (``N:gil`` stalls while holding the GIL, in C).
"""

from __future__ import annotations

import faulthandler
import os
import sys
import threading
import time

EXIT_STALLED = 4
BACKSTOP_MARGIN_S = 5.0
"""How much later than the Python timer the C timer fires."""


def stall_for_test(mode: str) -> None:
    """Block this thread forever: in Python (releasing the GIL) or in C with the GIL held."""
    if mode == "gil":
        import ctypes

        libc = ctypes.PyDLL(None)  # PyDLL calls keep the GIL
        while True:
            libc.sleep(3600)
    while True:
        time.sleep(3600)


class Watchdog:
    """Ends the process when no ``beat()`` comes for ``max(floor_s, factor * longest interval)`` seconds.

    Args:
        floor_s: the least time allowed between two beats [s].
        factor: multiple of the longest interval between beats seen so far.
        what: words for the message ("sphcloth run pour").
    """

    def __init__(self, *, floor_s: float = 60.0, factor: float = 20.0, what: str = "the run"):
        self.floor_s = float(floor_s)
        self.factor = float(factor)
        self.what = what
        self.beats = 0
        self.longest = 0.0
        self.last = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        stall = os.environ.get("SPHCLOTH_TEST_STALL", "")
        self._stall_at, _, self._stall_mode = stall.partition(":")

    @property
    def timeout(self) -> float:
        """Seconds allowed between two beats now."""
        return max(self.floor_s, self.factor * self.longest)

    def start(self) -> Watchdog:
        self.last = time.monotonic()
        self._arm_backstop(self.timeout)  # now: the run may stall before the watching thread first wakes
        self._thread = threading.Thread(target=self._watch, name="sphcloth-watchdog", daemon=True)
        self._thread.start()
        return self

    def beat(self) -> None:
        """A step or frame completed."""
        now = time.monotonic()
        self.longest = max(self.longest, now - self.last)
        self.last = now
        self.beats += 1
        if self._stall_at and self.beats == int(self._stall_at):
            stall_for_test(self._stall_mode)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        faulthandler.cancel_dump_traceback_later()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def _watch(self):
        while not self._stop.wait(1.0):
            timeout = self.timeout
            waited = time.monotonic() - self.last
            if waited > timeout:
                self._fire(waited, timeout)
            # the C backstop fires only if this thread cannot run to re-arm it (the GIL is held)
            self._arm_backstop(timeout - waited)

    @staticmethod
    def _arm_backstop(seconds: float):
        faulthandler.dump_traceback_later(max(seconds, 0.0) + BACKSTOP_MARGIN_S, exit=True, file=sys.__stderr__)

    def _fire(self, waited: float, timeout: float):
        err = sys.__stderr__
        err.write(
            f"sphcloth: error: {self.what} stalled: no step or frame completed for {waited:.0f} s (allowed "
            f"{timeout:.0f} s: the larger of {self.floor_s:.0f} s and {self.factor:g} x the slowest step or frame, "
            f"{self.longest:.3g} s); stacks of all threads follow, files written so far are kept\n"
        )
        err.flush()
        faulthandler.dump_traceback(file=err, all_threads=True)
        err.flush()
        os._exit(EXIT_STALLED)
