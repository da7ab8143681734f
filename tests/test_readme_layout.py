"""The README's layout table names every module of the package and every script, so
that a newcomer finds each room from it (a package's row may name its modules by file
name; package ``__init__`` files are their row)."""

import re
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]


def _layout_table() -> str:
    text = (REPOSITORY / "README.md").read_text()
    section = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    return "\n".join(line for line in section.splitlines() if line.startswith("|"))


def test_every_module_and_script_is_in_the_layout_table():
    table = _layout_table()
    named = set(re.findall(r"`([^`]+)`", table))
    missing = []
    for path in sorted((REPOSITORY / "optiguide").rglob("*.py")):
        relative = path.relative_to(REPOSITORY).as_posix()
        if path.name == "__init__.py" and path.parent.name != "optiguide":
            continue
        if relative not in named and path.name not in named:
            missing.append(relative)
    missing += [path.relative_to(REPOSITORY).as_posix() for path in sorted((REPOSITORY / "scripts").glob("*.py"))
                if path.relative_to(REPOSITORY).as_posix() not in named]
    assert not missing, f"README.md's layout table does not name: {missing}"


def test_the_layout_table_names_nothing_that_is_gone():
    table = _layout_table()
    gone = [name for name in re.findall(r"`((?:optiguide|scripts|tests)/[^`]*)`", table)
            if not (REPOSITORY / name.rstrip("/")).exists()]
    assert not gone, f"README.md's layout table names paths that do not exist: {gone}"


# Issue 17: "no module in optiguide/ over 500 lines" (a room doing one job reads in one
# sitting; past that, split it by job, as estimation_kernels.py or scenario_sections.py).
MAX_MODULE_LINES = 500


def test_no_module_of_the_package_is_over_500_lines():
    long = {path.relative_to(REPOSITORY).as_posix(): n for path in sorted((REPOSITORY / "optiguide").rglob("*.py"))
            if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them by job): {long}"
