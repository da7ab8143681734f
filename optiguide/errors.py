"""The project's exceptions: one root, :class:`OptiGuideError`, with a branch for each
kind of failure (after python-can's ``CanError`` hierarchy). A module raises a class of
its own derived from a branch (``ScenarioError``, ``StartupRefused``, ...) or the
branch itself; the command line catches the root and prints its message on one line."""


class OptiGuideError(Exception):
    """The root of every failure the project names itself; its message says what failed
    and, where it can, which scenario key or option to change."""


class ConfigurationError(OptiGuideError, ValueError):
    """Input refused before anything runs: a scenario file, key or override, a command-line
    option, a sweep grid, an experiment list, a fault to inject, the installed package
    data. Also a ValueError, as these were before the root existed."""


class HardwareError(OptiGuideError, RuntimeError):
    """The robot side fails: modules not fit to move, a driver process that does not
    start, answer or stay alive. Also a RuntimeError, as these were before."""


class ProtocolError(OptiGuideError, ValueError):
    """Bytes on the CAN bus that are not a PowerCube M5 message. Also a ValueError, as
    these were before."""
