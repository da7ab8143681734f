#!/usr/bin/env python
"""Same as `optiguide sweep`: a stability sweep over gain and deadband, resumable, with
stability maps. Example:

    scripts/sweep_gain_deadband.py --scenario diagrams/experiment1.yaml \
        --gain 0.6:1.4:5 --deadband-position 0:2mm:5 --workers 2 --out results/sweep
"""

import sys

from optiguide.cli import main

if __name__ == "__main__":
    sys.exit(main(["sweep", *sys.argv[1:]]))
