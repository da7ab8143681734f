"""A real-time command (``optiguide hil``, ``optiguide console``) run as a user runs it,
in a session of its own, stopped from outside once it is under way: the shared set-up of
the tests of its stop signals (tests/test_hil.py, tests/test_console.py)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]


def run_and_stop(arguments: list[str], ready: str, stop, *, settle: float, ignore_sigint: bool = False,
                 timeout: float) -> tuple[int, str]:
    """Starts ``python -m optiguide <arguments>``, reads its output until a line starts
    with ``ready``, waits ``settle`` s, calls ``stop(process)`` (e.g. a signal to its
    process group), and waits up to ``timeout`` s for it to end. Returns (exit code,
    everything it printed). ``ignore_sigint``: started with SIGINT ignored, as a
    script's background job is. A process still running at the end is killed."""
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPOSITORY), os.environ.get("PYTHONPATH", "")])}
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore_sigint else None
    process = subprocess.Popen([sys.executable, "-m", "optiguide", *arguments], stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, env=environment, start_new_session=True,
                               preexec_fn=ignore)
    try:
        lines = []
        for line in process.stdout:  # until the run is under way (or the process ends)
            lines.append(line)
            if line.startswith(ready):
                break
        assert process.poll() is None, "".join(lines)
        time.sleep(settle)
        stop(process)
        code = process.wait(timeout=timeout)
        return code, "".join(lines) + process.stdout.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def signal_group(name: str, twice: bool = False):
    """A ``stop`` for :func:`run_and_stop`: the signal ``name`` to the process group, as a
    terminal's Ctrl-C, ``timeout`` or a closed session reach the command and its children;
    ``twice``: again 20 ms later, during the shutdown."""
    def stop(process):
        os.killpg(process.pid, getattr(signal, name))
        if twice:
            time.sleep(0.02)
            os.killpg(process.pid, getattr(signal, name))

    return stop


def kill_driver_process(process) -> None:
    """A ``stop`` for :func:`run_and_stop`: SIGKILL to the command's driver process (its
    child that is not multiprocessing's resource tracker)."""
    children = Path(f"/proc/{process.pid}/task/{process.pid}/children").read_text().split()
    drivers = [int(child) for child in children
               if b"resource_tracker" not in Path(f"/proc/{child}/cmdline").read_bytes()]
    assert len(drivers) == 1, children
    os.kill(drivers[0], signal.SIGKILL)
