"""The parameters of the PSD stereo camera model (seed ch. 3, 6; SPEC §5): the two
cameras' optics and poses, the diodes, the PSD chain, the disturbances of the light
(SPEC §5.3), the diode schedule and the pose estimator, in one frozen dataclass,
:class:`StereoCameraParameters`, that checks itself. Pure numpy.

Not to be confused with the scenario's ``camera:`` section
(:class:`optiguide.scenario_sections.CameraConfig`): that says *which* camera a run uses (light
model, noise seed, estimator, multiplexing mode); this is the model's every number,
made from it by ``control_diagram.make_camera_config(scenario, cell)``, which like the
calibration and the stationary-camera experiment builds it with
:func:`stereo_camera_parameters`.

One vocabulary for what the light model includes (:data:`LIGHT_MODELS`): "default" (SPEC
§5.3's disturbances, a 16-bit A/D), "noise_free" (the same light, background,
reflection and afterglow, without the Gaussian A/D noise: the camera of a run's
noise-free twin), "none" (no disturbances; the A/D still quantises: the scenario's
``camera.disturbances: none``) and "ideal" (no disturbances and no quantisation: the
calibration's noise-free reference).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from optiguide.camera.multiplexing import Multiplexing
from optiguide.camera.optics import TABLE_6_1, Intrinsics
from optiguide.camera.pose_estimation import check_diode_layout
from optiguide.camera.psd import FULL_SCALE_VOLTS, PsdConfig
from optiguide.errors import ConfigurationError

NUM_CAMERAS = 2
ESTIMATORS = ("linear", "svd")
# What the light model includes (see the module docstring).
LIGHT_MODELS = ("default", "noise_free", "none", "ideal")


@dataclass(frozen=True)
class Disturbances:
    """SPEC §5.3. Powers are relative to a nominal diode spot; volts are at the A/D."""

    # Gaussian noise of one A/D sample on X and Y, and on S [V]. **Decision** (SPEC
    # §5.3): chosen so that, object and robot still and the loop open, the visual EE pose
    # error stays within the seed's band (1 mm, 1.5 deg; Fig. 7.1-7.2) and reaches at
    # least half of it: measured over 60 s for seeds 0-3, max 0.79-0.86 mm and
    # 0.84-1.07 deg per component (tests/test_stereo_camera.py checks seed 0).
    noise_xy: float = 0.045
    noise_sum: float = 0.03
    # Background: power, chip centroid [m] (per camera), drift of power [1/s] and of the
    # centroid [m/s].
    background_power: float = 0.05
    background_centroid: tuple[tuple[float, float], tuple[float, float]] = (
        (0.004, -0.003), (-0.002, 0.005),
    )
    background_power_drift: float = 0.0
    background_centroid_drift: tuple[float, float] = (0.0, 0.0)
    # Reflection of the lit diode (relative power of its mirror image in the flange).
    reflection_power: float = 0.01
    # Afterglow of the previous diode: relative power at switch-off, time constant [s].
    afterglow_power: float = 0.3
    afterglow_time_constant: float = 0.0015

    def __post_init__(self):
        # Found in review: a negative background power or afterglow time constant was
        # taken without a word (the latter saturated every slot).
        for name in ("noise_xy", "noise_sum", "background_power", "reflection_power", "afterglow_power"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigurationError(f"Disturbances.{name} must be finite and >= 0, got {value}")
        if not (math.isfinite(self.afterglow_time_constant) and self.afterglow_time_constant > 0.0):
            raise ConfigurationError(f"Disturbances.afterglow_time_constant must be a positive number of "
                                     f"seconds, got {self.afterglow_time_constant}")

    @staticmethod
    def none() -> "Disturbances":
        """Everything off: an ideal camera (the A/D still quantises unless told not to)."""
        return Disturbances(
            noise_xy=0.0, noise_sum=0.0, background_power=0.0, reflection_power=0.0,
            afterglow_power=0.0,
        )


@dataclass(frozen=True)
class StereoCameraParameters:
    """Everything the camera model needs; SI units."""

    intrinsics: tuple[Intrinsics, Intrinsics]
    # Camera poses in the object frame, X_OK1 and X_OK2 (4x4).
    X_OK: tuple[np.ndarray, np.ndarray]
    # Diode positions in the EE frame (4x3) [m]; must not be coplanar (eq. 6.73).
    p_EL: np.ndarray
    psd: PsdConfig = field(default_factory=PsdConfig)
    disturbances: Disturbances = field(default_factory=Disturbances)
    # Distance at which a diode on the camera axis gives a nominal spot [m].
    nominal_distance: float = 0.12
    # The diode schedule, the A/D's sample period and the settled-sample rule (time or
    # colour multiplexing): the camera's whole timing, owned there.
    multiplexing: Multiplexing = field(default_factory=Multiplexing)
    # S_i - S_0 below this makes a diode invalid in that camera [V].
    minimum_signal: float = 0.5
    # "linear" (eq. 6.73, needs all four diodes) or "svd" (needs three).
    estimator: str = "linear"
    # Colour only: the background of a lit sample is the mean of the last
    # ``background_samples`` settled dark samples (Multiplexing.measures_background).
    background_samples: int = 16

    def __post_init__(self):
        if not isinstance(self.multiplexing, Multiplexing):
            raise TypeError(f"multiplexing must be an optiguide.camera.multiplexing.Multiplexing "
                            f"(e.g. Multiplexing(mode='colour')), got {self.multiplexing!r}")
        if not isinstance(self.disturbances, Disturbances):
            raise TypeError(f"disturbances must be an optiguide.camera.parameters.Disturbances "
                            f"(e.g. Disturbances.none()), got {self.disturbances!r}")
        object.__setattr__(self, "p_EL", check_diode_layout(self.p_EL))
        _check_geometry(self)
        object.__setattr__(self, "packed", _packed(self))
        if self.estimator not in ESTIMATORS:
            raise ConfigurationError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.multiplexing.colour and (int(self.background_samples) != self.background_samples
                                         or self.background_samples < 1):
            raise ConfigurationError(f"background_samples must be a whole number >= 1, "
                                     f"got {self.background_samples}")


def _check_geometry(parameters: StereoCameraParameters) -> None:
    """SI units and rigid transforms (found in review: mm-scaled poses and distances, a
    non-orthonormal X_OK and a negative minimum signal were taken without a word; with
    the last, diodes 0.5 m off the chips gave a "valid" made-up pose)."""
    if len(parameters.X_OK) != NUM_CAMERAS:
        raise ConfigurationError(f"X_OK must hold {NUM_CAMERAS} camera poses, got {len(parameters.X_OK)}")
    for k, X in enumerate(parameters.X_OK):
        X = np.asarray(X, dtype=float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise ConfigurationError(f"X_OK[{k}] must be a finite 4x4 transform, got shape {X.shape}")
        R = X[:3, :3]
        if (not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0.0
                or not np.allclose(X[3], [0.0, 0.0, 0.0, 1.0])):
            raise ConfigurationError(f"X_OK[{k}] must be a rigid transform (orthonormal, right-handed rotation)")
        if np.linalg.norm(X[:3, 3]) > 1.0:
            raise ConfigurationError(f"X_OK[{k}]'s position is in metres: {np.linalg.norm(X[:3, 3]):g} m from O "
                                     f"is beyond 1 m")
    if np.abs(parameters.p_EL).max() > 0.5:
        raise ConfigurationError(f"p_EL is in metres: a diode {np.abs(parameters.p_EL).max():g} m from E is "
                                 f"beyond 0.5 m")
    if not (math.isfinite(parameters.nominal_distance) and 0.0 < parameters.nominal_distance <= 1.0):
        raise ConfigurationError(f"nominal_distance is in metres, in (0, 1], got {parameters.nominal_distance}")
    if not (math.isfinite(parameters.minimum_signal) and parameters.minimum_signal > 0.0):
        raise ConfigurationError(f"minimum_signal must be > 0 V, got {parameters.minimum_signal}")


def _packed(parameters: StereoCameraParameters):
    """The parameters as the flat arrays the compiled sample kernels take
    (:mod:`optiguide.camera.light_model` reads them by position)."""
    d = parameters.disturbances
    X_OK = np.ascontiguousarray(np.stack(parameters.X_OK))
    intrinsics = np.array([c.as_tuple() for c in parameters.intrinsics])
    background = np.array(
        [[d.background_power, *d.background_centroid[k]] for k in range(NUM_CAMERAS)]
    )
    flat = np.array([
        d.noise_xy, d.noise_sum, d.background_power_drift, *d.background_centroid_drift,
        d.reflection_power, d.afterglow_power, d.afterglow_time_constant,
        parameters.nominal_distance, parameters.multiplexing.sample_period, parameters.psd.active_length,
        parameters.psd.sum_gain, float(parameters.psd.adc_bits), FULL_SCALE_VOLTS,
    ])
    return X_OK, intrinsics, np.ascontiguousarray(parameters.p_EL), background, flat


def light_model_parts(light_model: str, noise_scale: float = 1.0) -> tuple[Disturbances, PsdConfig]:
    """The disturbances and the PSD chain of a light model named in :data:`LIGHT_MODELS`;
    ``noise_scale`` scales the default disturbances' Gaussian A/D noise (X, Y and S)."""
    if light_model == "default":
        default = Disturbances()
        return (dataclasses.replace(default, noise_xy=default.noise_xy * noise_scale,
                                    noise_sum=default.noise_sum * noise_scale), PsdConfig())
    if light_model == "noise_free":
        return dataclasses.replace(Disturbances(), noise_xy=0.0, noise_sum=0.0), PsdConfig()
    if light_model == "none":
        return Disturbances.none(), PsdConfig()
    if light_model == "ideal":
        return Disturbances.none(), PsdConfig(adc_bits=0)
    raise ConfigurationError(f"the camera's light model must be one of {LIGHT_MODELS}, got {light_model!r}")


def stereo_camera_parameters(cell, light_model: str = "default", noise_scale: float = 1.0,
                             **fields) -> StereoCameraParameters:
    """The camera model of ``cell`` (a :class:`~optiguide.cell.CellGeometry`: its camera
    poses X_OK and diodes p_EL) with Table 6.1's intrinsics and the light model
    ``light_model`` (:func:`light_model_parts`). ``fields``: any other field of
    :class:`StereoCameraParameters` (the estimator, the multiplexing; ``disturbances``
    or ``psd`` replace the light model's)."""
    disturbances, psd = light_model_parts(light_model, noise_scale)
    fields = {"disturbances": disturbances, "psd": psd, **fields}
    return StereoCameraParameters(TABLE_6_1, cell.X_OK, cell.p_EL, **fields)
