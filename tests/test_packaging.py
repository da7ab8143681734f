"""A regular (non-editable) install finds its models and scenarios (issue 16).

The wheel is built from the repository offline (no build isolation), unpacked into a
temporary folder that comes first on the path, and ``optiguide simulate`` is run from
an empty directory with a packaged scenario's name: nothing may be read from the
source tree.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built from a clean copy of the working tree (no build/ or egg-info of
    earlier builds can slip stale files into it)."""
    out = tmp_path_factory.mktemp("wheel")
    source = tmp_path_factory.mktemp("source") / "optiguide"
    shutil.copytree(REPOSITORY, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "dist", "results", "*.egg-info", "__pycache__", ".pytest_cache"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(out),
                    str(source)], check=True, cwd=out, timeout=300)
    (built,) = out.glob("optiguide-*.whl")
    return built


def test_every_package_is_listed_in_pyproject():
    """pyproject.toml lists the packages explicitly (two map folders outside
    optiguide/): a new subpackage must be added there or a regular install lacks it."""
    listed = set(tomllib.loads((REPOSITORY / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(path.parent.relative_to(REPOSITORY).parts)
             for path in (REPOSITORY / "optiguide").rglob("__init__.py")}
    assert found <= listed, f"not in pyproject.toml's packages: {sorted(found - listed)}"


def test_wheel_carries_the_models_and_every_scenario(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for model in ("amtec_r7.urdf", "slide.urdf", "package.xml"):
        assert f"optiguide/models/{model}" in names
    for scenario in (REPOSITORY / "diagrams").glob("*.yaml"):
        assert f"optiguide/scenarios/{scenario.name}" in names


def test_installed_package_simulates_a_packaged_scenario_by_name(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    work = tmp_path / "empty"
    work.mkdir()
    environment = {**os.environ, "PYTHONPATH": str(site)}
    where = subprocess.run(
        [sys.executable, "-c", "import optiguide, optiguide.resources as r; "
         "print(optiguide.__file__); print(r.models_directory()); print(r.scenarios_directory())"],
        cwd=work, env=environment, capture_output=True, text=True, check=True).stdout.split()
    assert all(Path(path).is_relative_to(site) for path in where), where
    run = subprocess.run(
        [sys.executable, "-m", "optiguide", "simulate", "--scenario", "experiment1", "--out", "r",
         "--set", "duration=0.5"],
        cwd=work, env=environment, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    summary = json.loads((work / "r" / "summary.json").read_text())
    assert summary["scenario"] == "experiment1"


def test_a_source_checkout_on_the_path_finds_its_data_without_an_install(tmp_path):
    """``PYTHONPATH=<checkout>`` with no install at all (``-S``: not even the venv's
    editable finder): the models and scenarios are the checkout's own folders."""
    code = (f"import sys; sys.path.insert(0, {str(REPOSITORY)!r}); import optiguide.resources as r; "
            "print(r.models_directory()); print(r.scenarios_directory()); print(len(r.scenario_names()))")
    printed = subprocess.run([sys.executable, "-S", "-c", code], cwd=tmp_path, capture_output=True, text=True,
                             check=True).stdout.split()
    assert printed[:2] == [str(REPOSITORY / "models"), str(REPOSITORY / "diagrams")]
    assert int(printed[2]) == len(list((REPOSITORY / "diagrams").glob("*.yaml")))
