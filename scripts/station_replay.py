#!/usr/bin/env python
"""Runs the simulated cell alone (robot holding its start pose, slide running its
program) and writes a self-contained Meshcat HTML replay; with --live it also keeps the
Meshcat server up and prints its URL."""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
from pathlib import Path

from optiguide.servers import make_meshcat
from optiguide.experiments.station_run import run_station
from optiguide.scenario import load_scenario
from optiguide.station import save_replay

REPOSITORY = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default=str(REPOSITORY / "diagrams" / "experiment1.yaml"))
    parser.add_argument("--duration", type=float, default=10.0, help="simulated time [s]")
    parser.add_argument("--out", default="results/station/replay.html")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--live", action="store_true", help="keep the Meshcat server running")
    parser.add_argument("--host", default=None, metavar="ADDRESS",
                        help="where Meshcat listens (default: this machine only)")
    arguments = parser.parse_args()
    scenario = load_scenario(arguments.scenario, arguments.set)
    meshcat = make_meshcat(arguments.host)
    print(f"Meshcat: {meshcat.web_url()}")
    run = run_station(scenario, arguments.duration, meshcat=meshcat, record=True, progress=True)
    path = save_replay(run.station, arguments.out)
    print(f"simulated {run.simulated_time:.2f} s in {run.wall_time:.2f} s "
          f"(real-time factor {run.real_time_factor:.1f}); replay: {path}")
    if arguments.live:
        input(f"Meshcat is live at {meshcat.web_url()}; press Enter to quit. ")


if __name__ == "__main__":
    main()
