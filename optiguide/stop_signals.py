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

# The signals that stop a run, and those the driver process ignores.
TERMINATING_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
DRIVER_IGNORED_SIGNALS = (signal.SIGINT, *TERMINATING_SIGNALS)


class Terminated(BaseException):
    """SIGTERM or SIGHUP, turned into an exception so that the modules are halted. Not a
    failure (the root exception hierarchy leaves it out), and, as KeyboardInterrupt, not
    an Exception: no ``except Exception`` on the way may swallow it."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signal_name = signal.Signals(signum).name


def _raise_terminated(signum, frame):
    raise Terminated(signum)


def install_stop_signals() -> dict | None:
    """Installs the run's handlers (main thread only; elsewhere Python cannot) and
    returns the handlers they replaced (None off the main thread); :func:`scope` puts
    those back."""
    if threading.current_thread() is not threading.main_thread():
        return None
    previous = {signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler)}
    for signum in TERMINATING_SIGNALS:
        previous[signum] = signal.signal(signum, _raise_terminated)
    return previous


def ignore_stop_signals(installed: dict | None) -> None:
    """Once the run is shutting down: Ctrl-C, SIGTERM and SIGHUP ignored (where
    :func:`install_stop_signals` installed its handlers, ``installed`` not None), so that a
    second one cannot cut the HALT, the driver's report or the run's report short (found
    in review: a second Ctrl-C 20 ms after the first left a traceback and no report).
    :func:`scope` puts the handlers from before back."""
    if installed is not None:
        for signum in installed:
            signal.signal(signum, signal.SIG_IGN)


@contextlib.contextmanager
def scope():
    """Within: a run may install its handlers and ignore the signals while it shuts down;
    on leaving, the handlers from before are back (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {signum: signal.getsignal(signum) for signum in DRIVER_IGNORED_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in saved.items():
            signal.signal(signum, handler)


def ignore_in_driver_process() -> None:
    """The driver process's signal dispositions: Ctrl-C, SIGTERM and SIGHUP ignored."""
    for signum in DRIVER_IGNORED_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
