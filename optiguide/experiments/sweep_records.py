"""The files a stability sweep (:mod:`optiguide.experiments.sweep`) keeps its finished
runs in: ``results.csv``, one complete line per run, and ``twins.jsonl``, the noise-free
twins' verdicts; each line flushed and fsync'ed as the run finishes, a line cut by a
killed sweep dropped when the file is opened again."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from optiguide.experiments.sweep_grid import SweepError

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


def number_or_blank(value):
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
