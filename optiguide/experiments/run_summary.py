"""The closed-loop run's summary (``summary.json``), typed: one schema for what
:func:`optiguide.experiments.closed_loop.run_closed_loop` writes and what the CLI, the
sweep, the seed experiments' report and the hardware-in-the-loop report read.

The summary stays a JSON object (a ``dict`` in Python: it is the file's format, read by
people and other tools); these ``TypedDict`` classes say which keys it has, of what
type, in one place, so that a type checker sees a reader's wrong key, and
:func:`schema_errors` checks a summary against them at run time (the tests do, on real
runs, so the schema cannot drift from the code that writes it).

Units are in the key names (mm, deg, s); floats that are not finite are written as the
strings "inf" / "-inf" and NaN as null (:meth:`StabilityVerdict.to_dict
<optiguide.analysis.verdict.StabilityVerdict.to_dict>`).
"""

from __future__ import annotations

import types
import typing
from typing import Any, TypedDict, Union

# A float of the verdict's JSON: a number, "inf" / "-inf", or None (NaN).
JsonFloat = Union[float, str, None]


class ErrorStats(TypedDict):
    """The EE pose error over a stretch of the run (closed_loop._stats)."""

    max_position_mm: float
    rms_position_mm: float
    max_angle_deg: float
    rms_angle_deg: float
    # |component| maxima: x_mm, y_mm, z_mm, alpha_deg, beta_deg, gamma_deg.
    max_abs_component: dict[str, float]


class TrackingError(TypedDict):
    """The EE pose error after the loop is on, in its last second, per slide move, and
    after the loop is on during the slide's constant-speed stretches / accelerations /
    rests (None: none in the run)."""

    loop_on: ErrorStats | None
    final_second: ErrorStats
    per_segment: dict[str, ErrorStats]
    constant_speed: ErrorStats | None
    accelerating: ErrorStats | None
    at_rest: ErrorStats | None


class ComponentFit(TypedDict):
    """One error component's fit in the verdict (analysis.verdict.ComponentFit)."""

    component: str
    unit: str
    first_difference_rms: JsonFloat
    counted: bool
    fit_status: str
    pole_radius: JsonFloat
    pole_period_cycles: JsonFloat
    ar_order: int
    input_order: int
    amplitude: JsonFloat
    envelope_ratio: JsonFloat
    growth_rate_per_s: JsonFloat


class _StabilityRequired(TypedDict):
    stable: bool
    verdict: str  # "stable", "unstable" or "not judged"
    reason: str


class Stability(_StabilityRequired, total=False):
    """The stability verdict (docs/loop_stability.md §5): analysis.verdict.StabilityVerdict
    as a dict; "not judged" has only the three required keys. A noisy run judged with its
    noise-free twin (closed_loop.combine_with_twin) also has its own verdict under
    ``own`` and the twin's under ``noise_free_twin``."""

    decided_by: str
    pole_radius: JsonFloat
    pole_period_cycles: JsonFloat
    component: str
    unit: str
    amplitude: JsonFloat
    envelope_ratio: JsonFloat
    growth_rate_per_s: JsonFloat
    diverged: bool
    max_position_error_mm: JsonFloat
    max_angle_error_deg: JsonFloat
    analysis_cycles: int
    components: list[ComponentFit]
    own: Stability
    noise_free_twin: Stability


class _RunSummaryRequired(TypedDict):
    scenario: str
    description: str
    closed_loop: bool
    stable: bool
    stability: Stability
    stability_rule: str
    visual_timing: str
    visual_controller: str
    camera_multiplexing: str
    tracking_error: TrackingError
    # Camera cycles (colour camera: A/D samples), and those without a valid pose.
    camera_cycles: int
    invalid_camera_cycles: int
    # The controller's cycles that applied a correction, and those it skipped (invalid).
    corrections_applied: int
    corrections_skipped_invalid: int
    ik_max_iterations: int
    ik_max_residual: float
    ik_not_converged_cycles: int
    ik_step_limited_cycles: int
    tg1_duration_s: float
    visual_loop_on_at_s: float
    simulated_time_s: float
    wall_time_s: float
    real_time_factor: float
    # When the run stopped before its end (a HALT), else None.
    stopped_early_at_s: float | None
    camera_noisy: bool


class RunSummary(_RunSummaryRequired, total=False):
    """``summary.json`` of a closed-loop run."""

    # The camera's own pose noise at the set pose (1 sigma per component: x_mm ...
    # gamma_deg): per 100 ms cycle, or per 1 ms A/D sample for the colour camera.
    camera_pose_noise_per_cycle: dict[str, float]
    camera_pose_noise_per_sample: dict[str, float]
    noise_free_twin_wall_time_s: float
    # The files written beside it.
    files: list[str]
    # Set by the seed experiments (optiguide experiments): the camera's noise seed.
    camera_seed: int


def schema_errors(value: Any, schema: Any = RunSummary, path: str = "summary") -> list[str]:
    """What in ``value`` does not match ``schema`` (a TypedDict, or a type built from
    float, int, bool, str, None, ``X | Y``, ``dict[str, X]`` and ``list[X]``): missing
    required keys, keys the schema does not name, and values of the wrong type, each as
    "path: problem". Empty when it matches. An int passes for a float (JSON has one
    number type); a bool does not pass for an int or float."""
    errors: list[str] = []
    if typing.is_typeddict(schema):
        if not isinstance(value, dict):
            return [f"{path}: expected an object ({schema.__name__}), got {type(value).__name__}"]
        hints = typing.get_type_hints(schema)
        for key in sorted(schema.__required_keys__ - value.keys()):
            errors.append(f"{path}.{key}: missing")
        for key in sorted(value.keys() - hints.keys()):
            errors.append(f"{path}.{key}: not in {schema.__name__}")
        for key in sorted(value.keys() & hints.keys()):
            errors += schema_errors(value[key], hints[key], f"{path}.{key}")
        return errors
    origin = typing.get_origin(schema)
    if origin in (Union, types.UnionType):
        options = typing.get_args(schema)
        if any(not schema_errors(value, option, path) for option in options):
            return []
        return [f"{path}: {value!r:.60} matches none of {', '.join(_name(o) for o in options)}"]
    if origin is dict:
        key_type, item_type = typing.get_args(schema)
        if not isinstance(value, dict):
            return [f"{path}: expected an object, got {type(value).__name__}"]
        for key, item in value.items():
            errors += schema_errors(key, key_type, f"{path} key {key!r}")
            errors += schema_errors(item, item_type, f"{path}[{key!r}]")
        return errors
    if origin is list:
        (item_type,) = typing.get_args(schema)
        if not isinstance(value, list):
            return [f"{path}: expected a list, got {type(value).__name__}"]
        for index, item in enumerate(value):
            errors += schema_errors(item, item_type, f"{path}[{index}]")
        return errors
    if schema is type(None):
        return [] if value is None else [f"{path}: expected null, got {value!r:.60}"]
    if schema is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif schema is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif schema in (bool, str):
        ok = isinstance(value, schema)
    else:
        raise TypeError(f"schema_errors: {schema!r} is not a type it checks")
    return [] if ok else [f"{path}: expected {_name(schema)}, got {type(value).__name__} {value!r:.60}"]


def _name(schema: Any) -> str:
    return getattr(schema, "__name__", str(schema))


__all__ = ["ComponentFit", "ErrorStats", "JsonFloat", "RunSummary", "Stability", "TrackingError", "schema_errors"]
