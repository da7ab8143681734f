"""Shared fixtures. Every python-can bus a test opens must be shut down by the end of the
test (SPEC §7.2: the CAN interface and the emulator own their buses' lifetimes)."""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import contextlib
import fcntl
import os
import pathlib
import shutil
import tempfile
import weakref

import can
import pytest
from can.interfaces import virtual

_buses: "weakref.WeakSet[can.BusABC]" = weakref.WeakSet()
_original_init = can.BusABC.__init__


def _tracking_init(self, *args, **kwargs):
    _original_init(self, *args, **kwargs)
    _buses.add(self)


can.BusABC.__init__ = _tracking_init


def open_buses() -> list:
    """The python-can buses created so far and not shut down."""
    return [bus for bus in list(_buses) if not getattr(bus, "_is_shutdown", True)]


@pytest.fixture(autouse=True)
def no_can_bus_left_open():
    yield
    leaked = open_buses()
    names = [str(bus.channel_info) for bus in leaked]
    for bus in leaked:
        bus.shutdown()
    assert not leaked, f"python-can buses left open by this test: {names}"
    assert not virtual.channels, f"virtual CAN channels still in use: {list(virtual.channels)}"


@pytest.fixture(scope="session")
def experiment1_main_job(tmp_path_factory):
    """The README's main job, run as the README runs it (``optiguide simulate --scenario
    experiment1 --out DIR``): (DIR, its summary). Its tests (tests/test_main_job.py) and
    the HIL run that must track like it (tests/test_hil.py) share it: it is
    deterministic (camera seed 0). Once per test process: with two xdist workers the two
    files may land on different workers, and then each runs it once."""
    import json

    from optiguide.cli import main

    out = tmp_path_factory.mktemp("experiment1")
    assert main(["simulate", "--scenario", "experiment1", "--out", str(out), "--quiet"]) == 0
    return out, json.loads((out / "summary.json").read_text())


LOCK_DIR_PREFIX = "optiguide-pytest-"


def pytest_configure(config):
    """The controller of an xdist run makes the folder of the real-time lock (below),
    with its process id in it, and removes the folders of earlier runs whose controller
    is gone (a run killed before its ``pytest_unconfigure``)."""
    if getattr(config, "workerinput", None) is None and getattr(config.option, "numprocesses", None):
        _remove_orphaned_lock_dirs()
        config.optiguide_lock_dir = tempfile.mkdtemp(prefix=LOCK_DIR_PREFIX)
        (pathlib.Path(config.optiguide_lock_dir) / "controller.pid").write_text(str(os.getpid()))


def _remove_orphaned_lock_dirs() -> None:
    for folder in pathlib.Path(tempfile.gettempdir()).glob(LOCK_DIR_PREFIX + "*"):
        try:
            pid = int((folder / "controller.pid").read_text())
        except (OSError, ValueError):
            continue  # not one of ours, or still being made: left alone
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
        except PermissionError:
            pass  # another user's run, alive


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):
    """(xdist) Hands the lock's folder to each worker."""
    node.workerinput["optiguide_lock_dir"] = node.config.optiguide_lock_dir


def pytest_unconfigure(config):
    folder = getattr(config, "optiguide_lock_dir", None)
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


def _is_realtime(item) -> bool:
    return item is not None and item.get_closest_marker("realtime") is not None


def pytest_collection_modifyitems(session, config, items):
    """Within each file its real-time tests first, in their order, then the others: with
    two workers the real-time tests of a file then run as one block (below), which waits
    once for the other worker's test in progress, not once per test (measured
    2026-12-17: 52 s of such waits before test_hil.py's 9 real-time tests)."""
    files: dict = {}
    for item in items:
        files.setdefault(item.nodeid.split("::", 1)[0], []).append(item)
    items[:] = [item for group in files.values()
                for item in sorted(group, key=lambda member: not _is_realtime(member))]


# The turnstile and lock a worker holds across consecutive real-time tests (None between).
_exclusive_locks: contextlib.ExitStack | None = None


def _release_exclusive() -> None:
    global _exclusive_locks
    if _exclusive_locks is not None:
        _exclusive_locks.close()
        _exclusive_locks = None


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With two xdist workers, a test marked ``realtime`` (the bus on the wall clock: 1 ms
    ticks, 5 ms reply timeouts) runs while no other test does, as it did in one process;
    every other test runs beside any other but a real-time one. Around the whole protocol
    (setup, call, teardown), so the session and module fixtures a test sets up are inside
    it too. Measured without it, beside a busy process: a real-time HIL run halted itself
    at 0.48 s in one of three runs of the suite (2026-12-17).

    Two file locks in the run's own folder (made and removed by the controller): a
    real-time test takes the turnstile, then the lock exclusively, and keeps both while
    the test after it on its worker is a real-time one too; any other test passes the
    turnstile (so it waits while a real-time test is waiting or running) and takes the
    lock shared."""
    global _exclusive_locks
    workerinput = getattr(item.config, "workerinput", None)  # set by xdist in its workers
    if workerinput is None:
        yield
        return
    root = pathlib.Path(workerinput["optiguide_lock_dir"])
    if not _is_realtime(item):
        _release_exclusive()
        with contextlib.ExitStack() as stack:
            turnstile = stack.enter_context(open(root / "realtime.turnstile", "a"))
            lock = stack.enter_context(open(root / "realtime.lock", "a"))
            fcntl.flock(turnstile, fcntl.LOCK_EX)
            fcntl.flock(turnstile, fcntl.LOCK_UN)
            fcntl.flock(lock, fcntl.LOCK_SH)
            try:
                yield
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
        return
    if _exclusive_locks is None:
        with contextlib.ExitStack() as stack:  # closed again if taking the locks is interrupted
            turnstile = stack.enter_context(open(root / "realtime.turnstile", "a"))
            lock = stack.enter_context(open(root / "realtime.lock", "a"))
            fcntl.flock(turnstile, fcntl.LOCK_EX)
            stack.callback(fcntl.flock, turnstile, fcntl.LOCK_UN)
            fcntl.flock(lock, fcntl.LOCK_EX)
            stack.callback(fcntl.flock, lock, fcntl.LOCK_UN)
            _exclusive_locks = stack.pop_all()
    try:
        yield
    finally:
        if not _is_realtime(nextitem):
            _release_exclusive()


def pytest_sessionfinish(session, exitstatus):
    _release_exclusive()


# What each test file takes [s], summed over its tests' setup, call and teardown
# (``--durations=0``, one idle run on two workers, 2026-12-17), for the scheduler below. A
# file not listed weighs 0.1 s per test; a stale number only spoils the balance.
FILE_SECONDS = {
    "tests/test_hil.py": 153, "tests/test_console.py": 145, "tests/test_sweep.py": 112,
    "tests/test_tracking_closed_loop.py": 77, "tests/test_loop_stability.py": 51, "tests/test_main_job.py": 31,
    "tests/test_calibration.py": 25, "tests/test_packaging.py": 24, "tests/test_scenario_and_cli.py": 22,
    "tests/test_control.py": 21, "tests/test_seed_experiments.py": 20, "tests/test_sweep_boundary.py": 20,
    "tests/test_station.py": 17, "tests/test_colour_camera.py": 11, "tests/test_trajectory.py": 10,
    "tests/test_slot_updates.py": 9, "tests/test_powercube_emulator.py": 9,
}
# Files run on the worker of another, for a session fixture both use (each worker sets
# up its own): the README's main job (``experiment1_main_job``, 31 s).
SAME_WORKER = {"tests/test_main_job.py": "tests/test_hil.py"}


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """(xdist, ``--dist loadfile``) Each file on one worker, as loadfile does, handed out
    longest first (loadfile's own order is by number of tests, so a long file of few
    tests can start last and keep one worker busy while the other has nothing left),
    with the files of :data:`SAME_WORKER` together."""
    if config.getvalue("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class LongestFileFirst(LoadFileScheduling):
        def _split_scope(self, nodeid):
            scope = super()._split_scope(nodeid)
            return SAME_WORKER.get(scope, scope)

        def _assign_work_unit(self, node):
            # The base class hands out the queue's first file: put the longest there.
            def seconds(scope):
                files = {nodeid.split("::", 1)[0] for nodeid in self.workqueue[scope]}
                return sum(FILE_SECONDS.get(name, 0.0) for name in files) + 0.1 * len(self.workqueue[scope])

            self.workqueue.move_to_end(max(self.workqueue, key=seconds), last=False)
            super()._assign_work_unit(node)

    return LongestFileFirst(config, log)
