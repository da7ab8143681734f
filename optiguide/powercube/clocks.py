"""The driver's clocks: simulated time for stepped runs, the wall clock for real time.
Every clock offers what the driver and the runs use (:class:`Clock`): ``realtime``,
``now()``, ``wait_until(t)``, ``wait(duration)``; a run's time 0 is the start of the
run, the start-up runs at negative times before it.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """What the driver, the driver process and the runs need of a clock."""

    # True: the wall clock (timing is measured and reported); False: simulated time.
    realtime: bool

    def now(self) -> float: ...

    def wait_until(self, t: float) -> None: ...

    def wait(self, duration: float) -> None: ...


class SteppedClock:
    """Simulated time. ``wait`` lets the hardware (an emulator's ``advance_to``) run."""

    realtime = False

    def __init__(self, start: float = 0.0, hardware=None):
        self.time = float(start)
        self.hardware = hardware

    def now(self) -> float:
        return self.time

    def wait_until(self, t: float) -> None:
        self.time = max(self.time, t)
        if self.hardware is not None:
            self.hardware(self.time)

    def wait(self, duration: float) -> None:
        self.wait_until(self.time + duration)


class WallClock:
    """``time.perf_counter()`` with its zero at ``-start`` seconds from now, so that a
    start-up can run at negative times and the run begin at 0."""

    realtime = True

    def __init__(self, start: float = 0.0):
        self.t0 = time.perf_counter() - float(start)

    def now(self) -> float:
        return time.perf_counter() - self.t0

    def wait_until(self, t: float) -> None:
        # Sleeps only (the diagram's pacing; the driver process spins, see SpinClock): a
        # sleep may wake late, by the timer slack and, on a VM, by milliseconds.
        while True:
            remaining = t - self.now()
            if remaining <= 0.0:
                return
            time.sleep(remaining)

    def wait(self, duration: float) -> None:
        self.wait_until(self.now() + duration)


class SpinClock(WallClock):
    """A WallClock that waits by spinning: on this kind of machine (a VM) a sleeping thread
    wakes up to several ms late (measured idle: >0.5 ms in 0.5-1 % of 1 ms sleeps, max 7 ms;
    spinning: max 0.09 ms). It costs the waiting thread's core. With ``sleep_margin`` it
    sleeps until that long before ``t`` and spins only the rest (on a machine shared with
    other work; see realtime.SLEEP_MARGIN). While it spins it calls ``hardware(now)``
    (an emulator polled beside the driver)."""

    def __init__(self, start: float = 0.0, hardware=None, sleep_margin: float | None = None):
        super().__init__(start)
        self.hardware = hardware
        self.sleep_margin = sleep_margin

    def wait_until(self, t: float) -> None:
        hardware = self.hardware
        if self.sleep_margin is not None:
            if hardware is not None:
                hardware(self.now())
            remaining = t - self.now() - self.sleep_margin
            if remaining > 0.0:
                time.sleep(remaining)
        while True:
            now = self.now()
            if hardware is not None:
                hardware(now)
            if now >= t:
                return


def fine_timer_slack() -> None:
    """1 us timer slack for the calling thread (Linux; the default 50 us makes every sleep
    wake up to 50 us late). Elsewhere a no-op."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK, ns
    except (OSError, AttributeError):
        pass


__all__ = ["Clock", "SpinClock", "SteppedClock", "WallClock", "fine_timer_slack"]
