"""Stability sweeps over the P-controller's gain k and the deadband (seed ch. 7, SPEC §8–§9).

The seed found its stable settings by trying k and the deadband by hand; a sweep runs the
closed loop of :mod:`optiguide.experiments.closed_loop` on every point of a grid
(k × deadband position × deadband angle × camera seed) and keeps one record per run.

- Execution goes through any ``concurrent.futures.Executor``: local processes by default,
  or a Dask distributed cluster (``Client.get_executor()``). Only the driver writes files.
- Every finished run is appended to ``results.csv`` at once as one complete line (flushed
  and fsync'ed), keyed by its parameters, so a killed sweep loses only the runs in flight
  and re-running the same command skips the finished ones. A failed run (bad parameters,
  an exception in the simulation) is a finished run: it is recorded with
  ``status=failed`` and its error message, and the sweep goes on. A run lost with its
  worker (the executor's failure, not the run's) is not recorded: the next run retries it.
- With camera noise each run is judged with its noise-free twin (docs/loop_stability.md
  §5). The twin does not depend on the camera seed, so each (k, deadband) point's twin
  is simulated once, kept in ``twins.jsonl``, and handed to its seeds' runs.
- The same camera seed gives the same record whatever the executor: the simulation is
  deterministic (noise is a function of seed and cycle), the record excludes nothing but
  wall-clock fields.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import dataclasses
import hashlib
import json
import math
import multiprocessing
import os
import re
import socket
import time
import traceback
from pathlib import Path

import numpy as np

from optiguide.errors import ConfigurationError
from optiguide.scenario import Scenario, ScenarioError, apply_override

RESULTS_FILE = "results.csv"
SWEEP_FILE = "sweep.json"
TWINS_FILE = "twins.jsonl"

# The record of one run, in the CSV's column order. Wall-clock columns (the last four)
# differ between runs of the same point; everything before them must not.
COLUMNS = (
    "key", "gain", "deadband_position_m", "deadband_angle_rad", "seed", "status", "error",
    "stable", "max_position_mm", "rms_position_mm", "max_angle_deg", "rms_angle_deg",
    "final_rms_position_mm", "final_rms_angle_deg", "camera_cycles", "invalid_camera_cycles",
    "ik_max_iterations", "ik_not_converged_cycles", "simulated_time_s",
    "pole_radius", "stability_reason",
    "wall_time_s", "real_time_factor", "worker", "finished_at",
)
WALL_CLOCK_COLUMNS = ("wall_time_s", "real_time_factor", "worker", "finished_at")

# The settings the seed tried (ch. 7), marked on the maps: (k, deadband [m], what it saw).
SEED_SETTINGS = (
    (1.0, 0.001, "Exp. 1: tracks"),
    (1.0, 0.0005, "Exp. 1, 0.5 mm: unstable"),
    (1.0, 0.002, "at rest: still"),
    (1.0, 0.0, "no deadband: jitters"),
    (1.2, 0.001, "k = 1.2: wider range"),
)

_UNITS = {"m": 1.0, "mm": 1e-3, "rad": 1.0, "deg": math.pi / 180.0, "": 1.0}


class SweepError(ConfigurationError):
    """A sweep's grid, options or output directory are unusable; the message says why."""


def parse_range(text: str, name: str) -> list[float]:
    """``START:STOP:N`` -> N evenly spaced values (both ends included; N = 1 gives START),
    or a single ``VALUE``. Each bound may carry a unit, ``mm`` / ``m`` / ``deg`` / ``rad``
    (converted to SI); without one it is SI."""
    parts = text.split(":")
    if len(parts) not in (1, 3):
        raise SweepError(f"--{name} {text!r}: expected START:STOP:N or a single VALUE")

    def number(part: str) -> float:
        match = re.fullmatch(r"\s*([-+0-9.eE]+)\s*(mm|m|deg|rad)?\s*", part)
        if match is None:
            raise SweepError(f"--{name} {text!r}: {part!r} is not a number (units: mm, m, deg, rad)")
        try:
            value = float(match.group(1)) * _UNITS[match.group(2) or ""]
        except ValueError:
            raise SweepError(f"--{name} {text!r}: {part!r} is not a number") from None
        if not math.isfinite(value):
            raise SweepError(f"--{name} {text!r}: {part!r} is not finite")
        return value

    if len(parts) == 1:
        return [number(parts[0])]
    start, stop = number(parts[0]), number(parts[1])
    try:
        count = int(parts[2])
    except ValueError:
        raise SweepError(f"--{name} {text!r}: N = {parts[2]!r} is not an integer") from None
    if count < 1:
        raise SweepError(f"--{name} {text!r}: N must be >= 1, got {count}")
    if count == 1:
        return [start]
    return [float(v) for v in np.linspace(start, stop, count)]


def _canonical(value: float) -> float:
    # linspace's last bits differ between start/stop spellings; 12 significant digits
    # make the key (and the value the run uses) the same for the same grid point.
    return float(f"{value:.12g}") + 0.0  # + 0.0: -0.0 is the point 0.0


@dataclasses.dataclass(frozen=True)
class SweepPoint:
    gain: float
    deadband_position: float  # [m]
    deadband_angle: float  # [rad]
    seed: int

    @property
    def key(self) -> str:
        return (f"k={self.gain!r};dbp={self.deadband_position!r};"
                f"dba={self.deadband_angle!r};seed={self.seed}")

    @property
    def twin_key(self) -> str:
        """The point without its camera seed: the noise-free twin's key (with the camera
        noise off the seed changes nothing, so the seeds of a point share one twin)."""
        return (f"k={self.gain!r};dbp={self.deadband_position!r};"
                f"dba={self.deadband_angle!r}")

    def overrides(self) -> list[str]:
        return [f"visual.gain={self.gain!r}",
                f"visual.deadband_position={self.deadband_position!r}",
                f"visual.deadband_angle={self.deadband_angle!r}",
                f"camera.seed={self.seed}"]


def make_grid(gains, deadband_positions, deadband_angles, seeds) -> list[SweepPoint]:
    """The grid in a fixed order (gain slowest, seed fastest), duplicates removed."""
    points, seen = [], set()
    for gain in gains:
        for position in deadband_positions:
            for angle in deadband_angles:
                for seed in seeds:
                    point = SweepPoint(_canonical(gain), _canonical(position),
                                       _canonical(angle), int(seed))
                    if point.key not in seen:
                        seen.add(point.key)
                        points.append(point)
    return points


def _configured(scenario: Scenario, point: SweepPoint) -> Scenario:
    configured = scenario
    for override in point.overrides():
        configured = apply_override(configured, override)
    return configured.validate()


def run_sweep_twin(scenario: Scenario, point: SweepPoint) -> dict:
    """The noise-free twin of ``point`` (docs/loop_stability.md §5), shared by its seeds:
    ``{"twin_key", "stability"}`` (the twin's verdict, as ``summary["stability"]``), or
    ``{"twin_key", "error"}`` when it could not be run (the seeds then run their own
    twins and record the failure). Never raises; top-level so that executors pickle it."""
    from optiguide.experiments.closed_loop import noise_free_twin, run_closed_loop

    start = time.perf_counter()
    try:
        twin = noise_free_twin(_configured(scenario, point))
        summary = run_closed_loop(twin, out_dir=None, progress=False, twin=False)
    except Exception as error:  # noqa: BLE001 -- the seeds' own runs record the failure
        return {"twin_key": point.twin_key, "error": f"{type(error).__name__}: {error}"}
    return {"twin_key": point.twin_key, "stability": summary["stability"],
            "wall_time_s": time.perf_counter() - start}


def run_sweep_point(scenario: Scenario, point: SweepPoint, twin="auto") -> dict:
    """One run of the grid: the closed loop with the point's gain, deadband and seed,
    judged with its noise-free twin (``twin``: a verdict from :func:`run_sweep_twin`,
    or "auto" to simulate it here). Never raises: an error becomes a record with
    ``status=failed`` and the message. A top-level function so that process pools and
    Dask workers can pickle it."""
    from optiguide.experiments.closed_loop import run_closed_loop

    record = {column: "" for column in COLUMNS}
    record.update(key=point.key, gain=point.gain, deadband_position_m=point.deadband_position,
                  deadband_angle_rad=point.deadband_angle, seed=point.seed,
                  worker=f"{socket.gethostname()}:{os.getpid()}")
    start = time.perf_counter()
    try:
        summary = run_closed_loop(_configured(scenario, point), out_dir=None, progress=False, twin=twin)
    except ScenarioError as error:
        record.update(status="failed", error=f"scenario: {error}")
    except Exception as error:  # noqa: BLE001 -- any failure of one run is recorded, the sweep goes on
        last = traceback.extract_tb(error.__traceback__)[-1]
        record.update(status="failed",
                      error=f"{type(error).__name__}: {error} (at {Path(last.filename).name}:{last.lineno})")
    else:
        on = summary["tracking_error"]["loop_on"] or {}
        final = summary["tracking_error"]["final_second"]
        record.update(
            status="ok", stable=summary["stable"],
            max_position_mm=on.get("max_position_mm", ""), rms_position_mm=on.get("rms_position_mm", ""),
            max_angle_deg=on.get("max_angle_deg", ""), rms_angle_deg=on.get("rms_angle_deg", ""),
            final_rms_position_mm=final["rms_position_mm"], final_rms_angle_deg=final["rms_angle_deg"],
            camera_cycles=summary["camera_cycles"], invalid_camera_cycles=summary["invalid_camera_cycles"],
            ik_max_iterations=summary["ik_max_iterations"],
            ik_not_converged_cycles=summary["ik_not_converged_cycles"],
            simulated_time_s=summary["simulated_time_s"],
            pole_radius=_number_or_blank((summary["stability"] or {}).get("pole_radius")),
            stability_reason=(summary["stability"] or {}).get("reason", ""),
            real_time_factor=summary["real_time_factor"],
        )
    record["wall_time_s"] = time.perf_counter() - start
    record["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    return record


def _number_or_blank(value):
    """A verdict's number for the CSV: None (NaN in the verdict's JSON) is blank."""
    return "" if value is None or value == "" else float(value)


def _read_complete_lines(path: Path) -> str:
    """The file's text up to its last newline; a last line without one (cut by a killed
    sweep: a run in flight) is truncated away first, so that the next append starts a
    line of its own."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with open(path, "r+b") as handle:
            handle.truncate(cut)
        data = data[:cut]
    return data.decode("utf-8")


class ResultsFile:
    """``results.csv``: one complete line per finished run, appended as it finishes.

    A process killed mid-write can leave a last line without its newline; opening the
    file drops that fragment (it was a run in flight) before anything is appended.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.records: dict[str, dict] = {}
        if self.path.exists():
            self._load()
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._write_line(COLUMNS)

    def _load(self) -> None:
        lines = _read_complete_lines(self.path).splitlines(keepends=True)
        if not lines:
            self._write_line(COLUMNS)
            return
        reader = csv.DictReader(lines)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise SweepError(f"{self.path}: its columns are not those of this version's sweep "
                             f"records; use a new --out directory")
        for row in reader:
            self.records.setdefault(row["key"], row)

    def _write_line(self, values) -> None:
        from io import StringIO

        buffer = StringIO()
        csv.writer(buffer, lineterminator="\n").writerow(values)
        with open(self.path, "a", encoding="utf-8") as handle:
            handle.write(buffer.getvalue())
            handle.flush()
            os.fsync(handle.fileno())

    def append(self, record: dict) -> None:
        self._write_line([_format(record[column]) for column in COLUMNS])
        self.records[record["key"]] = {column: _format(record[column]) for column in COLUMNS}


def _format(value) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)


@contextlib.contextmanager
def open_executor(workers: int = 1, scheduler: str | None = None, host: str = "127.0.0.1"):
    """An Executor: ``workers`` local processes (spawned, so each has its own Drake and
    numba), or with ``scheduler`` a Dask cluster: ``"local"`` starts a LocalCluster of
    ``workers`` single-threaded worker processes, anything else is a scheduler address.
    The LocalCluster's scheduler, its workers and nannies (and the scheduler's HTTP
    endpoints, port 8787 or a free one; its dashboard is off) listen on ``host``, by
    default the loopback address only (README: "Servers and the network")."""
    if workers < 1:
        raise SweepError(f"--workers must be >= 1, got {workers}")
    if scheduler is None:
        executor = concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
        try:
            yield executor
        finally:
            executor.shutdown(wait=True, cancel_futures=True)
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise SweepError("--scheduler needs Dask: pip install -e '.[distributed]'") from None
    with contextlib.ExitStack() as stack:
        if scheduler == "local":
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host=host,
                dashboard_address=None, silence_logs=40))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(scheduler, timeout=30))
            except OSError as error:
                raise SweepError(f"--scheduler {scheduler}: cannot connect: {error}") from None
        executor = client.get_executor()
        try:
            yield executor
        finally:
            executor.shutdown(wait=False)


class TwinsFile:
    """``twins.jsonl``: the noise-free twins' verdicts, one JSON line per twin as it
    finishes (flushed and fsync'ed), so that a resumed sweep does not simulate them again.
    A twin that could not be run is not kept (the next invocation retries it)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.verdicts: dict[str, dict] = {}
        if self.path.exists():
            for line in _read_complete_lines(self.path).splitlines():
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(entry, dict) and "twin_key" in entry and "stability" in entry:
                    self.verdicts[entry["twin_key"]] = entry["stability"]

    def append(self, twin_key: str, stability: dict) -> None:
        with open(self.path, "a", encoding="utf-8") as handle:
            handle.write(json.dumps({"twin_key": twin_key, "stability": stability}) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        self.verdicts[twin_key] = stability


def run_sweep(scenario: Scenario, points: list[SweepPoint], out_dir: Path, *, workers: int = 1,
              scheduler: str | None = None, progress: bool = True, scenario_source: str = "",
              overrides: tuple[str, ...] = ()) -> dict:
    """Runs the grid points not yet in ``out_dir/results.csv``; returns
    ``{"records": {key: row}, "ran": n, "skipped": n, "failed": n, "lost": n,
    "twins_ran": n (simulated and kept), "twins_failed": n, "wall_time_s": s}``.

    With camera noise every run is judged with its noise-free twin; the twin does not
    depend on the camera seed, so each (k, deadband) point's twin is simulated once
    (kept in ``twins.jsonl``) and its seeds' runs start when it is done.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _check_same_sweep(out_dir, scenario, scenario_source, overrides)
    results = ResultsFile(out_dir / RESULTS_FILE)
    todo = [point for point in points if point.key not in results.records]
    skipped = len(points) - len(todo)
    from optiguide.experiments.closed_loop import camera_noise_on

    shared_twins = camera_noise_on(scenario)
    twins = TwinsFile(out_dir / TWINS_FILE) if shared_twins else None
    waiting: dict[str, list[SweepPoint]] = {}
    ready: list[tuple[SweepPoint, object]] = []
    for point in todo:
        if not shared_twins:
            ready.append((point, "auto"))
        elif point.twin_key in twins.verdicts:
            ready.append((point, twins.verdicts[point.twin_key]))
        else:
            waiting.setdefault(point.twin_key, []).append(point)
    if progress:
        print(f"sweep: {len(points)} runs in the grid, {skipped} already in {results.path}, "
              f"running {len(todo)} (and {len(waiting)} noise-free twins) on "
              f"{_describe(workers, scheduler)}")
    failed = lost = twins_ran = twins_failed = 0
    last_loss = ""
    bar = None
    if progress and (todo or waiting):
        from tqdm import tqdm

        bar = tqdm(total=len(todo) + len(waiting), desc="sweep", unit="run", dynamic_ncols=True)

    def tick(count=1):
        if bar is not None:
            postfix = {"done": bar.n + count, "failed": failed}
            if lost:
                postfix["lost"] = lost
            bar.set_postfix(postfix, refresh=False)
            bar.update(count)

    start = time.perf_counter()
    with open_executor(workers, scheduler) as executor:
        # A future maps to ("twin", its group's points) or ("run", its point).
        pending: dict[concurrent.futures.Future, tuple] = {}

        def submit_runs(points_and_twins) -> None:
            nonlocal lost, last_loss
            for index, (point, twin) in enumerate(points_and_twins):
                try:
                    pending[executor.submit(run_sweep_point, scenario, point, twin)] = ("run", point)
                except Exception as error:  # noqa: BLE001 -- e.g. a broken pool: these runs are lost
                    rest = len(points_and_twins) - index
                    lost += rest
                    last_loss = f"{type(error).__name__}: {error}"
                    tick(rest)
                    return

        for twin_key, group in waiting.items():
            pending[executor.submit(run_sweep_twin, scenario, group[0])] = ("twin", group)
        submit_runs(ready)
        try:
            while pending:
                done, _ = concurrent.futures.wait(pending, return_when=concurrent.futures.FIRST_COMPLETED)
                for future in done:
                    kind, payload = pending.pop(future)
                    try:
                        outcome = future.result()
                    except Exception as error:  # noqa: BLE001 -- a lost worker loses its runs, not the sweep
                        # Not the run's failure (run_sweep_point records those) but the executor's,
                        # e.g. a worker killed: not recorded, so that the next invocation retries it.
                        last_loss = f"{type(error).__name__}: {error}"
                        tick()
                        if kind == "twin":
                            # The twin's worker was lost: its seeds simulate their own twins
                            # (or, with the executor broken, are lost too).
                            twins_failed += 1
                            submit_runs([(point, "auto") for point in payload])
                        else:
                            lost += 1
                        continue
                    if kind == "twin":
                        if "stability" in outcome:
                            twins_ran += 1
                            twins.append(outcome["twin_key"], outcome["stability"])
                            twin = outcome["stability"]
                        else:
                            twins_failed += 1
                            twin = "auto"  # each seed runs (and records the failure of) its own
                        tick()
                        submit_runs([(point, twin) for point in payload])
                        continue
                    results.append(outcome)
                    failed += outcome["status"] != "ok"
                    tick()
        except KeyboardInterrupt:
            for future in pending:
                future.cancel()
            if bar is not None:
                bar.close()
            print(f"\nsweep interrupted: {len(results.records)} runs are in {results.path}; "
                  f"run the same command again to complete the rest")
            raise
    if bar is not None:
        bar.close()
    if lost:
        print(f"sweep: {lost} runs lost to the executor ({last_loss}); they are not in {results.path}: "
              f"run the same command again to complete them")
    return {"records": results.records, "ran": len(todo) - lost, "skipped": skipped, "failed": failed,
            "lost": lost, "twins_ran": twins_ran, "twins_failed": twins_failed,
            "wall_time_s": time.perf_counter() - start}


def _describe(workers: int, scheduler: str | None) -> str:
    if scheduler is None:
        return f"{workers} local worker process{'es' if workers > 1 else ''}"
    if scheduler == "local":
        return f"a Dask LocalCluster of {workers} worker{'s' if workers > 1 else ''}"
    return f"the Dask scheduler at {scheduler}"


def _check_same_sweep(out_dir: Path, scenario: Scenario, source: str, overrides) -> None:
    """Refuses to mix runs of different scenarios in one results file."""
    described = json.dumps(dataclasses.asdict(scenario), sort_keys=True, default=str)
    fingerprint = hashlib.sha256(described.encode()).hexdigest()[:16]
    path = out_dir / SWEEP_FILE
    if path.exists():
        previous = json.loads(path.read_text())
        if previous.get("scenario_fingerprint") != fingerprint:
            raise SweepError(
                f"{out_dir} holds a sweep of another scenario ({previous.get('scenario_source')}, "
                f"overrides {previous.get('overrides')}); use a new --out directory")
        return
    path.write_text(json.dumps({
        "scenario": scenario.name, "scenario_source": source, "overrides": list(overrides),
        "scenario_fingerprint": fingerprint,
    }, indent=2) + "\n")


def records_for(points: list[SweepPoint], records: dict) -> list[dict]:
    """The records of ``points`` (in grid order) with numbers parsed back from the CSV;
    points without a record (lost with a worker) are left out."""
    rows = []
    for point in points:
        if point.key not in records:
            continue
        row = dict(records[point.key])
        for column in COLUMNS:
            if column in ("key", "status", "error", "worker", "finished_at", "stable", "stability_reason"):
                continue
            row[column] = float(row[column]) if row[column] != "" else math.nan
        row["seed"] = int(row["seed"])
        row["stable"] = row["stable"] == "True"
        rows.append(row)
    return rows


def _cell_edges(values: list[float], scale: float) -> np.ndarray:
    """Cell boundaries around sorted grid values (midway between neighbours)."""
    v = np.asarray(values, dtype=float) * scale
    if v.size == 1:
        half = 0.5 * abs(v[0]) if v[0] != 0.0 else 0.5
        return np.array([v[0] - half, v[0] + half])
    middle = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (middle[0] - v[0])], middle, [v[-1] + (v[-1] - middle[-1])]])


def deadband_channel_gains(position_deadband: float, angle_deadband: float, amplitude_m: float,
                           amplitude_rad: float) -> np.ndarray:
    """The deadband's describing function per component of Delta P_o (6,): N(A / s) of
    the gate (:func:`~optiguide.analysis.loop_model.deadband_describing_function`) for
    the position components at ``amplitude_m`` against ``position_deadband`` and for the
    angle components at ``amplitude_rad`` against ``angle_deadband``."""
    from optiguide.analysis.loop_model import deadband_describing_function

    return np.array([deadband_describing_function(position_deadband, amplitude_m)] * 3
                    + [deadband_describing_function(angle_deadband, amplitude_rad)] * 3)


def deadband_boundary(model, position_deadband: float, angle_deadband: float, amplitude_m: float,
                      amplitude_rad: float, radius: float | None = None) -> float:
    """k where ``model`` (a :class:`~optiguide.analysis.loop_model.LoopModel`) with the
    deadband's describing function on each component (:func:`deadband_channel_gains`)
    has its dominant pole at ``radius`` (default: the verdict's RHO_UNSTABLE). The
    position and the angle deadband act on their own components, so the loop is the
    model with u = k diag(N) Delta P_o, not k_crit / N of either alone: where a
    channel's amplitude is inside its band (N = 0) that channel is open and the loop
    is the model's other channel alone (docs/loop_stability.md §8)."""
    from optiguide.analysis.verdict import RHO_UNSTABLE

    gains = deadband_channel_gains(position_deadband, angle_deadband, amplitude_m, amplitude_rad)
    return model.critical_gain(radius=RHO_UNSTABLE if radius is None else radius, channel_gain=gains)


def analytic_boundary(scenario: Scenario, deadband_positions, deadband_angles) -> dict:
    """The loop's k_crit from its linear model (:mod:`optiguide.analysis.loop_model`,
    the small-signal linearisation; ``k_crit_range`` over the step sizes of
    docs/loop_stability.md §3), taken where the model's dominant pole reaches the
    verdict's |z| = 0.97 (the boundary a sweep judged by the verdict finds, §4; the
    margin |z| = 1 as ``k_margin``), the object resting at B, and, per deadband, the
    model with the deadband's describing function on each component
    (:func:`deadband_boundary`) for the amplitudes the loop is taken to see: positions
    the object's motion in one camera cycle at the program's top speed (at rest: the
    1 mm of the camera's noise band), angles the camera's stationary band 1.5 deg (SPEC
    §5.3; the slide does not turn O). Returns {"k_crit", "k_crit_range", "k_margin",
    "amplitude_m", "amplitude_rad", "timing", "boundary": {angle: [(position, k), ...]},
    "band": {angle: [(position, k_low, k_high), ...]} (the same over the step sizes),
    "channel_gains": {angle: [(position, N_position, N_angle), ...]}}."""
    from optiguide.analysis.gain_search import model_critical_gain
    from optiguide.analysis.loop_model import DEFAULT_STEP_POSITION

    # Linearised where the program's last rest is (B), where the verdict's noise-free
    # twin judges whether an oscillation outlasts the motion.
    model = model_critical_gain(scenario, rest_at=scenario.slide.position_b, keep_models=True)
    k_crit = model["small_signal_judged_critical_gain"]
    family = model["per_amplitude"]
    k_range = (min(item["judged_critical_gain"] for item in family),
               max(item["judged_critical_gain"] for item in family))
    # The small-signal model (per_diode has one, independent of the step).
    small = min(family, key=lambda item: abs(item["amplitude_m"] - DEFAULT_STEP_POSITION))["model"]
    cycle_period = model["cycle_period"]
    slide = scenario.slide
    moving = len({slide.position_c, slide.position_b, slide.position_a}) > 1
    speed = max(slide.speed_c_to_b, slide.speed_b_to_a, slide.speed_a_to_b) if moving else 0.0
    amplitude = max(speed * cycle_period, 1.0e-3)
    # Angles: the camera's stationary band (1.5 deg, SPEC §5.3); the slide does not turn O.
    amplitude_angle = math.radians(1.5)
    boundary, band, channel_gains = {}, {}, {}
    for angle in deadband_angles:
        boundary[angle], band[angle], channel_gains[angle] = [], [], []
        for position in deadband_positions:
            boundary[angle].append((position, float(deadband_boundary(small, position, angle, amplitude,
                                                                      amplitude_angle))))
            over_sizes = [deadband_boundary(item["model"], position, angle, amplitude, amplitude_angle)
                          for item in family]
            band[angle].append((position, float(min(over_sizes)), float(max(over_sizes))))
            gains = deadband_channel_gains(position, angle, amplitude, amplitude_angle)
            channel_gains[angle].append((position, float(gains[0]), float(gains[3])))
    return {"k_crit": k_crit, "k_margin": model["small_signal_critical_gain"],
            "k_crit_range": (float(k_range[0]), float(k_range[1])), "amplitude_m": amplitude, "amplitude_rad": amplitude_angle, "boundary": boundary,
            "band": band, "channel_gains": channel_gains, "timing": scenario.visual.timing}


def write_maps(rows: list[dict], out_dir: Path, boundary: dict | None = None) -> list[str]:
    """Stability maps over (deadband position, k), one PNG per deadband angle: the
    fraction of seeds that ran stable, the max and the RMS position error and the max
    angle error (means over seeds); failed runs hatched; the seed's settings marked;
    ``boundary`` (:func:`analytic_boundary`) drawn as the line k_crit(deadband)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patheffects as effects
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize

    out_dir = Path(out_dir)
    gains = sorted({row["gain"] for row in rows})
    positions = sorted({row["deadband_position_m"] for row in rows})
    angles = sorted({row["deadband_angle_rad"] for row in rows})
    x_edges, y_edges = _cell_edges(positions, 1e3), _cell_edges(gains, 1.0)
    written = []
    for angle in angles:
        shape = (len(gains), len(positions))
        panels = {name: np.full(shape, np.nan)
                  for name in ("stable", "max_position_mm", "rms_position_mm", "max_angle_deg")}
        failed = np.zeros(shape, dtype=int)
        for i, gain in enumerate(gains):
            for j, position in enumerate(positions):
                cell = [row for row in rows if row["gain"] == gain
                        and row["deadband_position_m"] == position and row["deadband_angle_rad"] == angle]
                ok = [row for row in cell if row["status"] == "ok"]
                failed[i, j] = len(cell) - len(ok)
                for name in panels:
                    if ok:
                        panels[name][i, j] = np.mean([float(row[name]) for row in ok])
        figure, axes = plt.subplots(2, 2, figsize=(11, 8.5))
        titles = {"stable": "fraction of seeds stable", "max_position_mm": "max position error [mm]",
                  "rms_position_mm": "RMS position error [mm]", "max_angle_deg": "max angle error [deg]"}
        for axis, (name, values) in zip(axes.flat, panels.items()):
            finite = values[np.isfinite(values)]
            if name == "stable":
                cmap, norm = "RdYlGn", Normalize(0.0, 1.0)
            else:
                cmap = "viridis"
                floored = np.maximum(finite, 1e-3)
                if floored.size and floored.max() / floored.min() > 20.0:
                    # Errors that span decades (a still and a shaking robot): log colours,
                    # floored at 1 um / 0.001 deg (a perfectly still run shows as the floor).
                    norm = LogNorm(vmin=floored.min(), vmax=max(floored.max(), 2e-3))
                    values = np.where(np.isfinite(values), np.maximum(values, 1e-3), np.nan)
                else:
                    low = float(floored.min()) if floored.size else 0.0
                    high = float(floored.max()) if floored.size else 1.0
                    norm = Normalize(low, high if high > low else low + 1.0)
            mesh = axis.pcolormesh(x_edges, y_edges, values, cmap=cmap, norm=norm)
            figure.colorbar(mesh, ax=axis, label=titles[name])
            for i, gain in enumerate(gains):
                for j, position in enumerate(positions):
                    x0, x1, y0, y1 = x_edges[j], x_edges[j + 1], y_edges[i], y_edges[i + 1]
                    if failed[i, j]:
                        axis.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False,
                                                     hatch="xx", edgecolor="grey", linewidth=0))
                    if np.isfinite(panels[name][i, j]):
                        text = axis.text(position * 1e3, gain, f"{panels[name][i, j]:.2g}",
                                         ha="center", va="center", fontsize=7, color="black")
                        text.set_path_effects([effects.withStroke(linewidth=2, foreground="white")])
            axis.set_xticks([p * 1e3 for p in positions], [f"{p * 1e3:.3g}" for p in positions], fontsize=8)
            axis.set_yticks(gains, [f"{g:.3g}" for g in gains], fontsize=8)
            axis.set_xlabel("deadband position [mm]")
            axis.set_ylabel("gain k")
            axis.set_title(titles[name])
            if boundary is not None:
                # The grid's angles are canonicalised (rounded): match the nearest.
                nearest = min(boundary["boundary"], key=lambda a: abs(a - angle), default=None)
                points = boundary["boundary"][nearest] if nearest is not None and abs(nearest - angle) < 1e-9 else []
                line = [(p, k) for p, k in points if math.isfinite(k)]
                if line:
                    xs, ks = zip(*line)
                    axis.plot([x * 1e3 for x in xs], ks, color="black", linewidth=2.0, linestyle="--",
                              label=f"line: linear model, {boundary['timing']} timing, small signal, "
                                    f"|z| = 0.97, deadband DF per component")
                    bands = (boundary.get("band") or {}).get(nearest, [])
                    shaded = [(p, low, high) for p, low, high in bands if math.isfinite(low) and math.isfinite(high)]
                    if shaded and any(high > low for _p, low, high in shaded):
                        bx, blow, bhigh = zip(*shaded)
                        axis.fill_between([x * 1e3 for x in bx], blow, bhigh, facecolor="black", alpha=0.2,
                                          linewidth=0, label="the same over the step sizes 0.03-1.15 mm")
                        for edge in (blow, bhigh):
                            axis.plot([x * 1e3 for x in bx], edge, color="black", linewidth=0.8, linestyle=":")
                    axis.set_ylim(y_edges[0], y_edges[-1])
            for gain, position, label in SEED_SETTINGS:
                if (x_edges[0] <= position * 1e3 <= x_edges[-1]) and (y_edges[0] <= gain <= y_edges[-1]):
                    axis.plot(position * 1e3, gain, marker="*", markersize=13, markeredgecolor="black",
                              linestyle="none", label=f"k={gain:g}, {position * 1e3:g} mm: {label}")
        handles, labels = axes.flat[0].get_legend_handles_labels()
        if handles:
            figure.legend(handles, labels, loc="lower center", ncol=2, fontsize=8,
                          title="the analytic line; the seed's settings (ch. 7), where inside the grid")
        figure.suptitle(f"stability map, deadband angle {math.degrees(angle):.3g} deg "
                        f"(hatched: a run failed; numbers: mean over seeds)")
        figure.tight_layout(rect=(0, 0.1 if handles else 0, 1, 0.96))
        name = f"stability_map_angle_{math.degrees(angle):.3g}deg.png"
        figure.savefig(out_dir / name, dpi=110)
        plt.close(figure)
        written.append(name)
    return written


def _pole_text(value) -> str:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return "-"
    return f"{value:.3f}" if math.isfinite(value) else "-"


def edges_against_line(rows: list[dict], boundary: dict) -> list[dict]:
    """Per (deadband angle, deadband position) column of the grid: the verdict along k
    (a gain is stable when every seed's run there is: "s", else "U"; "-" no ok run), the
    last gain of the stable run from the lowest gain and the next gain (the edge lies
    between them; None when the column is stable throughout), the analytic line there,
    and how far the line is from the edge's midpoint in grid steps ("within one grid
    step" of the issue: at most 1). ``contiguous``: no stable gain above the first
    unstable one."""
    result = []
    angles = sorted({row["deadband_angle_rad"] for row in rows})
    positions = sorted({row["deadband_position_m"] for row in rows})
    gains = sorted({row["gain"] for row in rows})
    step = (gains[-1] - gains[0]) / (len(gains) - 1) if len(gains) > 1 else math.nan
    for angle in angles:
        nearest = min(boundary["boundary"], key=lambda a: abs(a - angle), default=None)
        line = dict(boundary["boundary"][nearest]) if nearest is not None and abs(nearest - angle) < 1e-9 else {}
        for position in positions:
            verdicts = []
            for gain in gains:
                cell = [row for row in rows if row["status"] == "ok" and row["gain"] == gain
                        and row["deadband_position_m"] == position and row["deadband_angle_rad"] == angle]
                verdicts.append("-" if not cell else ("s" if all(row["stable"] for row in cell) else "U"))
            first_unstable = next((i for i, v in enumerate(verdicts) if v == "U"), None)
            last_stable = None if first_unstable in (None, 0) else first_unstable - 1
            k_line = next((k for p, k in line.items() if abs(p - position) < 1e-12), math.nan)
            if first_unstable is None or last_stable is None:
                middle, distance = math.nan, math.nan
            else:
                middle = 0.5 * (gains[last_stable] + gains[first_unstable])
                distance = abs(k_line - middle) / step if math.isfinite(k_line) else math.inf
            result.append({
                "deadband_angle_rad": angle, "deadband_position_m": position, "verdicts": "".join(verdicts),
                "last_stable_gain": gains[last_stable] if last_stable is not None else None,
                "first_unstable_gain": gains[first_unstable] if first_unstable is not None else None,
                "line_gain": k_line, "distance_steps": distance,
                "contiguous": first_unstable is None or "s" not in verdicts[first_unstable:],
            })
    return result


def write_report(rows: list[dict], out_dir: Path, summary: dict, maps: list[str], title: str,
                 boundary: dict | None = None) -> Path:
    """``report.md``: the grid's verdicts, the failed runs with their messages, the maps."""
    ok = [row for row in rows if row["status"] == "ok"]
    lines = [
        f"# Stability sweep: {title}", "",
        f"{len(rows)} runs: {sum(row['stable'] for row in ok)} stable, "
        f"{sum(not row['stable'] for row in ok)} unstable, {len(rows) - len(ok)} failed. "
        f"This invocation ran {summary['ran']} (skipped {summary['skipped']} already recorded) in "
        f"{summary['wall_time_s']:.1f} s.", "",
        "Stable: the verdict of `optiguide.analysis.verdict` (docs/loop_stability.md): the",
        "dominant pole of the per-cycle tracking error, divergence, sustained oscillation.", "",
    ]
    if boundary is not None:
        low, high = boundary["k_crit_range"]
        lines += [f"Analytic boundary (dashed on the maps): the linear model ({boundary['timing']} timing, "
                  f"small-signal linearisation, where its dominant pole reaches the verdict's |z| = 0.97) with "
                  f"the deadband's describing function on each component of Delta P_o, for oscillations of "
                  f"{boundary['amplitude_m'] * 1e3:.3g} mm / {math.degrees(boundary['amplitude_rad']):.3g} deg. "
                  f"Without a deadband it is k_crit = {boundary['k_crit']:.3f} (the margin |z| = 1 at "
                  f"k = {boundary['k_margin']:.3f}; over the step sizes of docs/loop_stability.md §3 "
                  f"{low:.3f}-{high:.3f}).", ""]
        band = boundary.get("band") or {}
        for angle, points in boundary["boundary"].items():
            gains = dict((p, (n_p, n_a)) for p, n_p, n_a in (boundary.get("channel_gains") or {}).get(angle, []))
            ranges = dict((p, (lo, hi)) for p, lo, hi in band.get(angle, []))
            lines += [f"Deadband angle {math.degrees(angle):.3g} deg:", "",
                      "| deadband mm | N position | N angle | k (small signal) | k over the step sizes (shaded) |",
                      "|---|---|---|---|---|"]
            for position, k in points:
                n_p, n_a = gains.get(position, (math.nan, math.nan))
                lo, hi = ranges.get(position, (math.nan, math.nan))
                lines.append(f"| {position * 1e3:.3g} | {n_p:.3f} | {n_a:.3f} | {k:.3f} | {lo:.3f}-{hi:.3f} |")
            lines.append("")
    if boundary is not None and rows:
        lines += ["Edge against the line, per deadband (verdicts along k from the lowest gain, s stable on "
                  "every seed, U not; the edge lies between the last stable gain and the next; distance: "
                  "from the line to the edge's midpoint, in grid steps):", "",
                  "| deadband mm | deadband deg | verdicts along k | last stable k | first unstable k | line k | distance (steps) | contiguous |",
                  "|---|---|---|---|---|---|---|---|"]
        for edge in edges_against_line(rows, boundary):
            def text(value):
                return "-" if value is None else f"{value:.3g}"
            lines.append(f"| {edge['deadband_position_m'] * 1e3:.3g} | {math.degrees(edge['deadband_angle_rad']):.3g} | "
                         f"`{edge['verdicts']}` | {text(edge['last_stable_gain'])} | {text(edge['first_unstable_gain'])} | "
                         f"{edge['line_gain']:.3f} | {edge['distance_steps']:.2f} | {'yes' if edge['contiguous'] else '**no**'} |")
        lines.append("")
    lines += [
        "| k | deadband mm | deadband deg | seed | status | stable | pole abs(z) | max mm | RMS mm | max deg | last-second RMS mm | RTF |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        if row["status"] == "ok":
            lines.append(
                f"| {row['gain']:.3g} | {row['deadband_position_m'] * 1e3:.3g} | "
                f"{math.degrees(row['deadband_angle_rad']):.3g} | {row['seed']} | ok | "
                f"{'yes' if row['stable'] else '**no**'} | {_pole_text(row.get('pole_radius'))} | "
                f"{row['max_position_mm']:.2f} | "
                f"{row['rms_position_mm']:.2f} | {row['max_angle_deg']:.2f} | "
                f"{row['final_rms_position_mm']:.2f} | {row['real_time_factor']:.2f} |")
        else:
            lines.append(
                f"| {row['gain']:.3g} | {row['deadband_position_m'] * 1e3:.3g} | "
                f"{math.degrees(row['deadband_angle_rad']):.3g} | {row['seed']} | **failed** | "
                f"| | | | | | |")
    failures = [row for row in rows if row["status"] != "ok"]
    if failures:
        lines += ["", "Failed runs:", ""]
        lines += [f"- k={row['gain']:.3g}, {row['deadband_position_m'] * 1e3:.3g} mm, seed {row['seed']}: "
                  f"{row['error']}" for row in failures]
    lines += ["", "The seed's settings (ch. 7), marked with stars on the maps where inside the grid:", ""]
    lines += [f"- k = {gain:g}, deadband {position * 1e3:g} mm: {label}" for gain, position, label in SEED_SETTINGS]
    lines += ["", "Maps:", ""] + [f"![{name}]({name})" for name in maps] + [""]
    path = Path(out_dir) / "report.md"
    path.write_text("\n".join(lines))
    return path
