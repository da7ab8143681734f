"""The exception hierarchy (``optiguide/errors.py``): every exception class the package
defines derives from ``OptiGuideError`` through one branch, and the command line turns
any of them into one line on stderr."""

import importlib
import pkgutil

import pytest

import optiguide
from optiguide.cli import main
from optiguide.errors import ConfigurationError, HardwareError, OptiGuideError, ProtocolError
from optiguide.experiments import hil_run

BRANCHES = (ConfigurationError, HardwareError, ProtocolError)
# Exceptions that are not failures, with the reason they stay outside the root.
NOT_FAILURES = {
    "optiguide.stop_signals.Terminated": "SIGTERM / SIGHUP as an exception, so the run halts the modules",
}
# The branch of each class that existed before the root, as the issue assigned them.
EXPECTED_BRANCH = {
    # Defined with the sections, each of which raises it; importable from
    # optiguide.scenario as before.
    "optiguide.scenario_sections.ScenarioError": ConfigurationError,
    "optiguide.scenario.UnreachablePoseError": ConfigurationError,
    "optiguide.experiments.sweep_grid.SweepError": ConfigurationError,
    "optiguide.experiments.seed_experiments.ExperimentsError": ConfigurationError,
    "optiguide.experiments.console_run.OperatorHostRefused": ConfigurationError,
    "optiguide.cli._UsageError": ConfigurationError,
    # Defined with the RobotDriver protocol (both drivers raise it); importable from
    # optiguide.powercube.driver as before.
    "optiguide.powercube.robot_driver.StartupRefused": HardwareError,
    "optiguide.powercube.config.CanConfigError": ConfigurationError,
    "optiguide.powercube.protocol.MalformedFrame": ProtocolError,
}


def _exception_classes() -> dict[str, type]:
    """Every exception class defined at module level in the package, by qualified name."""
    classes = {}
    for module_info in pkgutil.walk_packages(optiguide.__path__, "optiguide."):
        if module_info.name == "optiguide.__main__":  # importing it runs the command line
            continue
        module = importlib.import_module(module_info.name)
        for value in vars(module).values():
            if (isinstance(value, type) and issubclass(value, BaseException)
                    and value.__module__ == module.__name__):
                classes[f"{value.__module__}.{value.__qualname__}"] = value
    return classes


def test_every_project_exception_has_the_root_and_one_branch():
    classes = _exception_classes()
    assert set(EXPECTED_BRANCH) <= set(classes), "the walk must find the known classes"
    for name, cls in classes.items():
        if name in NOT_FAILURES or cls in (OptiGuideError, *BRANCHES):
            continue
        assert issubclass(cls, OptiGuideError), f"{name} is not an OptiGuideError: the CLI would print a traceback"
        branches = [branch for branch in BRANCHES if issubclass(cls, branch)]
        assert len(branches) == 1, f"{name} must derive from exactly one of {BRANCHES}, has {branches}"
        if name in EXPECTED_BRANCH:
            assert branches[0] is EXPECTED_BRANCH[name], f"{name} belongs under {EXPECTED_BRANCH[name].__name__}"


def test_branches_keep_the_builtin_bases_callers_catch():
    assert issubclass(ConfigurationError, ValueError) and issubclass(ProtocolError, ValueError)
    assert issubclass(HardwareError, RuntimeError)


@pytest.mark.parametrize("arguments, fragment", [
    (["simulate", "--scenario", "experiment1", "--set", "visual.gainz=1"], "gainz"),  # ScenarioError
    (["experiments", "--only", "nope"], "unknown experiment 'nope'"),  # ExperimentsError
    (["hil", "--scenario", "experiment1", "--fault", "bogus"], "unknown fault 'bogus'"),  # Fault.parse
])
def test_cli_prints_one_line_for_a_configuration_error(arguments, fragment, tmp_path, capsys):
    code = main([*arguments, "--out", str(tmp_path)])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2, "exit code 2: bad input"
    assert len(lines) == 1 and lines[0].startswith("optiguide: error: ") and fragment in lines[0], lines


def test_cli_prints_one_line_for_a_hardware_error(monkeypatch, tmp_path, capsys):
    """The console over a CAN interface with no such channel: the driver process cannot
    open its bus, a HardwareError raised inside the command."""
    monkeypatch.setattr(hil_run, "warm_up", lambda scenario: None)  # only loads compiled kernels
    code = main(["console", "--scenario", "stationary", "--interface", "socketcan", "--channel", "og-absent0",
                 "--out", str(tmp_path)])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 1, "exit code 1: a failure of the robot side, not of the input"
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert lines[0].startswith("optiguide: error: the driver process failed to start"), lines[0]
