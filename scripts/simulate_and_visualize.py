#!/usr/bin/env python
"""Same as `optiguide simulate`: run a scenario's closed loop headless, write plots,
signals, summary.json and the Meshcat replay; --meshcat keeps the live viewer up."""

import sys

from optiguide.cli import main

if __name__ == "__main__":
    sys.exit(main(["simulate", *sys.argv[1:]]))
