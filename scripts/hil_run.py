#!/usr/bin/env python
"""Same as `optiguide hil`: the control diagram driving PowerCube modules over CAN, in
real time against the module emulator (--interface virtual, the default) or real modules
(--interface socketcan --channel can0 --bitrate 1000000), with the timing report.

    scripts/hil_run.py --scenario diagrams/experiment1.yaml --out results/hil --duration 60
"""

import sys

from optiguide.cli import main

if __name__ == "__main__":
    sys.exit(main(["hil", *sys.argv[1:]]))
