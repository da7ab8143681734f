"""How the operator's and the system's stop requests reach a run that can move the real
modules (``optiguide hil``, ``optiguide console``): while a run is under way, Ctrl-C
raises KeyboardInterrupt even when the process was started with SIGINT ignored (a
background job of a script), and SIGTERM and SIGHUP (``timeout``, ``systemctl stop``,
``docker stop``, a closed terminal or ssh session) raise :class:`Terminated`; either
way the run unwinds through its shutdown, which HALTs every module and writes the
report. The driver process ignores all three (its parent asks for the shutdown; a
parent that dies closes the pipe, and the driver process HALTs on that), so a signal
sent to the whole process group ends the run the same way as one sent to the parent
(found in review: SIGTERM to the group killed the driver process first, and no HALT
was sent).
"""

from __future__ import annotations

import contextlib
import signal
import threading

# The signals that stop a run (the driver process ignores them all): Ctrl-C, and those
# raised as Terminated.
TERMINATING_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
STOP_SIGNALS = (signal.SIGINT, *TERMINATING_SIGNALS)


class Terminated(BaseException):
    """SIGTERM or SIGHUP, turned into an exception so that the modules are halted. Not a
    failure (the root exception hierarchy leaves it out), and, as KeyboardInterrupt, not
    an Exception: no ``except Exception`` on the way may swallow it."""

    def __init__(self, signum: int):
        self.signal_name = signal.Signals(signum).name
        super().__init__(self.signal_name)


def _raise_terminated(signum, frame):
    raise Terminated(signum)


def _main_thread() -> bool:
    """Python sets signal handlers in the main thread only; elsewhere these do nothing."""
    return threading.current_thread() is threading.main_thread()


def install_stop_signals() -> None:
    """Installs the run's handlers (inside :func:`scope`, which puts those from before
    back)."""
    if _main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for signum in TERMINATING_SIGNALS:
            signal.signal(signum, _raise_terminated)


def ignore_stop_signals() -> None:
    """Once the run is shutting down: Ctrl-C, SIGTERM and SIGHUP ignored, so that a
    second one cannot cut the HALT, the driver's report or the run's report short (found
    in review: a second Ctrl-C 20 ms after the first left a traceback and no report).
    :func:`scope` puts the handlers from before back."""
    if _main_thread():
        for signum in STOP_SIGNALS:
            signal.signal(signum, signal.SIG_IGN)


@contextlib.contextmanager
def scope():
    """Within: a run may install its handlers and ignore the signals while it shuts down;
    on leaving, the handlers from before are back (main thread only)."""
    if not _main_thread():
        yield
        return
    saved = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in saved.items():
            signal.signal(signum, handler)


def ignore_in_driver_process() -> None:
    """The driver process's signal dispositions: Ctrl-C, SIGTERM and SIGHUP ignored."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
