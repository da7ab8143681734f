"""``optiguide render-diagrams`` writes the diagrams' Graphviz files, and the committed
``diagrams/*.dot`` are what the code builds today (re-run ``optiguide render-diagrams``
after changing a block's ports or the wiring)."""

from pathlib import Path

from optiguide.cli import main
from optiguide.diagram_files import normalised_graphviz

REPOSITORY = Path(__file__).resolve().parents[1]


def test_system_ids_are_renumbered_in_order_of_appearance():
    text = ("digraph _132 {\nsubgraph cluster132diagram {\ns109 [label=<name=s_1>];\ns110 [];\n"
            "s110:y0 -> s109:u0;\ns109:y0 -> s110:u0;\n}")
    assert normalised_graphviz(text) == (
        "digraph _1 {\nsubgraph cluster1diagram {\ns2 [label=<name=s_1>];\ns3 [];\n"
        "s2:y0 -> s3:u0;\ns3:y0 -> s2:u0;\n}")


def test_committed_diagrams_are_up_to_date(tmp_path, capsys):
    from optiguide.control_diagram import build_control_diagram
    from optiguide.scenario import load_scenario

    build_control_diagram(load_scenario("stationary"))  # shifts Drake's system ids
    assert main(["render-diagrams", "--out", str(tmp_path)]) == 0
    for name in ("control_diagram.dot", "station.dot"):
        rendered = (tmp_path / name).read_text()
        committed = (REPOSITORY / "diagrams" / name).read_text()
        assert rendered == committed, f"diagrams/{name} is stale: run optiguide render-diagrams"
    assert "wrote control_diagram.dot" in capsys.readouterr().out
