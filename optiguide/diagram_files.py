"""The diagrams as Graphviz files (``optiguide render-diagrams``): the control diagram and
the station of a scenario written to ``diagrams/*.dot`` (and ``.png`` where Graphviz's
``dot`` is installed), in a form that does not change from run to run, so that the
committed files can be checked for staleness (``tests/test_render_diagrams.py``)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path


def normalised_graphviz(text: str) -> str:
    """Drake's Graphviz text with its system ids (``_132``, ``cluster132...``, ``s109``,
    ``clusters109in``: numbers that depend on how many systems the process built before)
    renumbered from 1 in order of first appearance, and each run of edge lines sorted (Drake lists the
    connections in an order that depends on the systems' addresses), so the same diagram
    always gives the same file and a committed ``diagrams/*.dot`` can be checked for
    staleness."""
    numbers: dict[str, int] = {}

    def renumber(match):
        number = numbers.setdefault(match.group(2), len(numbers) + 1)
        return f"{match.group(1)}{number}"

    def natural(line: str):
        return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", line)]

    lines = re.sub(r"(?<![A-Za-z0-9])(_|clusters|cluster|s)(\d+)", renumber, text).split("\n")
    result, edges = [], []
    for line in lines + [None]:
        if line is not None and " -> " in line:
            edges.append(line)
            continue
        result.extend(sorted(edges, key=natural))
        edges = []
        if line is not None:
            result.append(line)
    return "\n".join(result)


def render_diagrams(scenario_file, out: Path) -> list[Path]:
    """Writes ``control_diagram`` and ``station`` (depth 1) of ``scenario_file``'s diagram
    to ``out``; returns the files written."""
    from optiguide.control_diagram import build_control_diagram
    from optiguide.scenario import load_scenario

    control = build_control_diagram(load_scenario(scenario_file))
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for name, diagram, depth in (("control_diagram", control.diagram, 1),
                                 ("station", control.station.diagram, 1)):
        dot = out / f"{name}.dot"
        dot.write_text(normalised_graphviz(diagram.GetGraphvizString(max_depth=depth)))
        written = [dot]
        if shutil.which("dot"):
            subprocess.run(["dot", "-Tpng", str(dot), "-o", str(out / f"{name}.png")], check=True)
            written.append(out / f"{name}.png")
        else:
            print("optiguide: Graphviz 'dot' not found (apt-get install graphviz): wrote .dot only")
        print(f"wrote {', '.join(path.name for path in written)} to {out}")
        files.extend(written)
    return files
