#!/usr/bin/env python
"""Writes models/amtec_r7.urdf and models/slide.urdf from optiguide's kinematics and
cell geometry (the only way these files should change)."""

import argparse
from pathlib import Path

from optiguide.model_files import model_file_texts

REPOSITORY = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default=str(REPOSITORY / "models"), help="output directory")
    arguments = parser.parse_args()
    out = Path(arguments.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, text in model_file_texts().items():
        (out / name).write_text(text)
        print(f"wrote {out / name}")


if __name__ == "__main__":
    main()
