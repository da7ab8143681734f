"""Camera calibration (seed §6.3, SPEC §5.5): the inner parameters of each camera (IKP,
§6.3.1, eq. 6.24-6.44) and the camera poses in the object frame (OKP, §6.3.2, eq.
6.45-6.53), measured through the same camera model the closed loop uses. Pure numpy.

Measurements. One measurement of a diode at a known position is a number of full 100 ms
camera cycles with the EE standing still (the seed measures "im Stillstand"): per cycle
the settled A/D samples of :func:`~optiguide.camera.stereo_camera.sample` are averaged
per slot and :func:`~optiguide.camera.stereo_camera.process_cycle` compensates the
background (eq. 6.15); the corrected chip points of the cycles are averaged. The robot is
trusted to reach the commanded pose exactly, as in the seed, which takes the diode's
position from the forward kinematics; so the EE pose is set directly (X_OE).

**Decision, the measurement protocol.** The default light model (SPEC §5.3) has two
systematic effects that shift a diode's chip point by as much as the lens distortion
that the IKP is after, so the protocol is chosen to cancel them (numbers measured in the
IKP rig of camera 1, 95 mm in front of it, at the trajectory's points, each effect alone):

* the reflection, a 1 % mirror image of the lit diode in the flange plane: with the
  flange looking along the optical axis it pulls L4's chip point inwards by up to 45 µm
  at the chip's corner (0.4 % of the radius there, 0.1 % at the centre: the mirror
  image's power falls off less with the angle), which alone makes k1 come out ~90 %
  too large. With the flange's axis pointed at the lens (``aim``), diode, mirror image
  and lens are collinear and the shift is <= 0.5 µm;
* the afterglow of the diode lit before (in its slot and, for L4, in the pause slot):
  the calibration diode is L4 (index 3), the tetrahedron's apex on E's z axis. Its own
  afterglow in the pause slot lands on its own chip point and cancels in eq. 6.15; L3's
  afterglow in L4's slot, a near-constant pull of 2-4 µm that would go into c, is
  cancelled to first order by measuring each position in two flange orientations 180
  deg apart about the axis through L4 (``flip``: L4 stays put, L3 swaps sides); what is
  left is <= 0.15 µm, and <= 2 µm at three chip corners. (L1, which has no afterglow
  in its own slot, is worse: eq. 6.15 subtracts L4's pause-slot afterglow from it, up to
  16 µm, and L4 sits 33 mm nearer the lens, so the flip cannot cancel it.)

Left over at the loop's 4 ms settling: ~1-3 µm from the afterglow and the background
together (eq. 6.15 works on slot means of ratios, exact only for constant light), which
biased k1 by +4 to +10 %. **The calibration therefore reads the camera with a 10 ms
settling time** (CALIBRATION_SETTLING_TIME): the afterglow is gone from the pause slot
and from L4's slot, and without noise k1 comes out within 0.02 % (k2 fitted). The 0.3 µm
steps of the A/D stay, against ~15 µm of noise per cycle. The sum signal saturates
nearer than ~88 mm from a lens on the axis; such measurements are refused
(SATURATION_VOLTS).

IKP (§6.3.1). The camera looks "perpendicular to the EE" (Fig. 6.10): its axes are
parallel to the rig frame W in which the robot moves the diode (eq. 6.24 with gamma = 0,
which the seed also sets by mounting, eq. 6.35), but the offset t, p_K = p_W + t, is
unknown and estimated with the intrinsics:

0. a coarse pass over the points of a and b (4 cycles each) finds the lens, at which the
   flange is then aimed (aimed at the drawing's lens, 2 mm off, the reflection pulled
   camera 1's c_y by +0.66 %);
a. f and t_z from the relative displacement of pairs of points at known lateral distance
   at >= 2 (seed: 3) known depths, eq. 6.35-6.36 (linear);
b. t_x, t_y, c_x, c_y from points along the (nominal) optical axis at several depths,
   eq. 6.40-6.41 (linear). **At one depth c_x and f t_x / (z + t_z) both shift the image
   by the same constant and cannot be told apart**: the design needs >= 2 depths (seed:
   5 points at 5 depths n Δz) and is refused otherwise;
c. k1, k2 from a trajectory over the chip (Fig. 6.13; planned for k1, IntrinsicDesign and
   calibration_plan: 12 targets away from the centre, each placed where its sum signal
   reaches 8 V and again 1.5 times as far), eq. 6.42-6.44 with
   the other parameters fixed (E is quadratic in k1, k2, so its minimum is a linear
   least-squares solve), then a Levenberg-Marquardt refinement of all eight parameters
   (f, c_x, c_y, k1, k2, t_x, t_y, t_z) jointly over all points of a-c, minimising eq.
   6.44's residual (ideal image coordinates).

OKP (§6.3.2). With the intrinsics known, the diode is moved over an octagon (Fig. 6.15)
in front of both cameras and each camera's pose X_OK is fitted to the observations: a
coarse pass with the flange at its set orientation finds the lenses, a final pass per
camera aims the flange at that camera's lens (as above).
**Decision:** the seed solves the homogeneous eq. 6.49/6.52 with t_x fixed from the
IKP (to rule out the zero solution) and bound constraints on r_1..r_9; here X_OK is
parameterised by a rotation (vector) and a translation, which has no zero solution and
no non-orthonormal R, and fitted by Levenberg-Marquardt on eq. 6.47-6.48's residual in
ideal image coordinates, started from a linear estimate (DLT, or a homography when the
points are coplanar). The IKP's t_x belongs to the IKP rig, not to the mounting on the
object, so it is not reused.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from optiguide.camera.calibration_plan import (
    ExpectedPrecision,
    adc_floor,
    chip_covariance_per_cycle,
    expected_precision,
    noise_free,
)
from optiguide.camera.optics import Intrinsics, project, undistort
from optiguide.camera.pose_estimation import triangulate
from optiguide.camera.stereo_camera import (
    NUM_CAMERAS,
    NUM_DIODES,
    NUM_SLOTS,
    PAUSE_SLOT,
    StereoCameraConfig,
    accumulate_samples,
    process_cycle,
)
from optiguide.cell import transform

# The diode on E's z axis (the tetrahedron's apex, L4) that the calibration moves.
CALIBRATION_DIODE = 3
INTRINSIC_NAMES = ("focal_length", "c_x", "c_y", "k1", "k2")
# Order of the IKP's parameter vector.
IKP_PARAMETERS = ("focal_length", "c_x", "c_y", "k1", "k2", "t_x", "t_y", "t_z")
# k2 is kept only if it is this many standard errors away from 0 (refine_intrinsics).
K2_SIGNIFICANCE = 5.0
# A slot whose mean sum signal S reaches this [V] is saturated (OT-301 clips at 10 V),
# and its diode's chip point is not used.
SATURATION_VOLTS = 9.95
# Where the IKP's trajectory points go along their rays (IntrinsicDesign).
TRAJECTORY_PLACEMENTS = ("depth", "common", "signal")
# Depths closer than this [m] count as equal when checking a design.
DEPTH_RESOLUTION = 1e-4


# --- Levenberg-Marquardt ------------------------------------------------------------

@dataclass
class LevenbergMarquardtResult:
    x: np.ndarray
    # Sum of squared residuals at x.
    cost: float
    iterations: int
    converged: bool
    # Residuals and Jacobian at x.
    residuals: np.ndarray
    jacobian: np.ndarray

    def standard_errors(self) -> np.ndarray:
        """1-sigma standard errors of x from the Jacobian, with the noise variance
        estimated from the residuals (cost / (n - p))."""
        n, p = self.jacobian.shape
        variance = self.cost / max(n - p, 1)
        scale = np.linalg.norm(self.jacobian, axis=0)
        scale[scale == 0.0] = 1.0
        Js = self.jacobian / scale
        covariance = np.linalg.pinv(Js.T @ Js) / np.outer(scale, scale)
        return np.sqrt(np.maximum(np.diag(covariance) * variance, 0.0))


def numeric_jacobian(residual, x: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Central differences with one step per parameter."""
    columns = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = step[i]
        columns.append((residual(x + dx) - residual(x - dx)) / (2.0 * step[i]))
    return np.column_stack(columns)


def levenberg_marquardt(residual, x0, jacobian=None, step=None, max_iterations: int = 100,
                        tolerance: float = 1e-14) -> LevenbergMarquardtResult:
    """Minimises |residual(x)|^2 (Marquardt's scaling: damping lambda diag(J^T J)).

    ``jacobian(x)`` gives the Jacobian; without it, central differences with ``step``.
    Each step solves the damped problem as a least-squares system in column-scaled
    variables (not through the normal equations, which would square its condition
    number: k2's column is nearly parallel to k1's and f's). Stops when the relative
    decrease of the cost falls below ``tolerance``, or no damping improves it.
    """
    x = np.array(x0, dtype=float)
    if jacobian is None:
        if step is None:
            raise ValueError("levenberg_marquardt needs a jacobian or finite-difference steps")
        step = np.asarray(step, dtype=float)

        def jacobian(point):
            return numeric_jacobian(residual, point, step)

    r = residual(x)
    cost = float(r @ r)
    damping = 1e-3
    converged = False
    iterations = 0
    J = jacobian(x)
    for iterations in range(1, max_iterations + 1):
        scale = np.linalg.norm(J, axis=0)
        scale[scale == 0.0] = 1.0
        Js = J / scale
        improved = False
        while damping < 1e16:
            augmented = np.vstack([Js, math.sqrt(damping) * np.eye(len(x))])
            rhs = np.concatenate([-r, np.zeros(len(x))])
            dx = np.linalg.lstsq(augmented, rhs, rcond=None)[0] / scale
            x_new = x + dx
            r_new = residual(x_new)
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                improved = True
                break
            damping *= 10.0
        if not improved:
            converged = True  # no step along any damping lowers the cost: a minimum
            break
        decrease = cost - cost_new
        x, r, cost = x_new, r_new, cost_new
        damping = max(damping / 10.0, 1e-12)
        J = jacobian(x)
        if decrease <= tolerance * max(cost, 1e-300) or cost == 0.0:
            converged = True
            break
    return LevenbergMarquardtResult(x, cost, iterations, converged, r, J)


# --- Rotations ----------------------------------------------------------------------

def rotation_from_vector(w) -> np.ndarray:
    """Rodrigues' formula: the rotation by |w| about w/|w|."""
    w = np.asarray(w, dtype=float)
    angle = float(np.linalg.norm(w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-8:
        return np.eye(3) + W + 0.5 * W @ W
    return (np.eye(3) + math.sin(angle) / angle * W
            + (1.0 - math.cos(angle)) / angle**2 * W @ W)


def flip_about_diode(X_OE: np.ndarray, p_E: np.ndarray) -> np.ndarray:
    """X_OE turned by 180 deg about the line through the diode at p_E parallel to E's z:
    the diode stays where it is, the others swap sides (see the module docstring)."""
    X_flip = transform(np.diag([-1.0, -1.0, 1.0]), [2.0 * p_E[0], 2.0 * p_E[1], 0.0])
    return X_OE @ X_flip


# --- The calibration's camera ------------------------------------------------------

# **Decision (issue 18), the calibration's settling time [s].** The loop's camera skips
# 4 ms of each slot; the calibration, standing still, skips 10 ms: the afterglow of the
# diode before (0.3 at switch-off, 1.5 ms) has then fallen to 4e-4, so the pause slot
# holds the background alone (eq. 6.15 is exact for it) and L3's afterglow is gone from
# L4's slot. Measured without noise (Gaussian noise and A/D off, the rest of the light
# model on) over the default IKP, k1's error camera 1 / 2: 4 ms settling +9.3 / +11.7 %
# with k2 held at 0 (+22 / +9 % with k2 fitted); 10 ms +0.71 / +0.88 % held, which is the
# bias of holding k2 at 0 alone (the ideal camera: +0.72 / +0.84 %), and +0.016 / +0.010
# % with k2 fitted (c_y +0.04 %, f and t < 0.01 %). The cost: 10 instead of 16 samples
# per slot, 1.26x the noise of a cycle (scripts/calibration_seeds.py, tests).
CALIBRATION_SETTLING_TIME = 0.010


def calibration_camera(config: StereoCameraConfig,
                       settling_time: float = CALIBRATION_SETTLING_TIME) -> StereoCameraConfig:
    """The camera as the calibration reads it: the same light, a longer settling time."""
    return dataclasses.replace(config, settling_time=settling_time)


# --- Measurements through the camera model --------------------------------------------

class CameraCycles:
    """Full camera cycles of the simulated cell with the EE standing still.

    Keeps the cell's clock (cycles elapsed) so that each measurement has its own sample
    indices, and draws the noise of every sample of a cycle, settled or not (the same
    values as ``rng.standard_normal((2, 3))`` per sample, in sample order), from the
    caller's generator.
    """

    def __init__(self, config: StereoCameraConfig, rng: np.random.Generator,
                 noise_config: StereoCameraConfig | None = None):
        self.config = config
        self.rng = rng
        self.cycles_run = 0
        # The camera whose noise levels the predicted covariances use: the camera itself,
        # or, for a plan run on its noise-free twin (calibration_plan.noise_free), the
        # real one.
        self.noise_config = noise_config or config

    def cycle(self, X_OE: np.ndarray):
        """One 100 ms cycle with the EE at X_OE: the CycleResult of process_cycle."""
        config = self.config
        per_cycle = config.samples_per_cycle
        noise = self.rng.standard_normal((per_cycle, NUM_CAMERAS, 3))
        sums, counts = np.zeros((NUM_CAMERAS, NUM_SLOTS, 3)), np.zeros(NUM_SLOTS)
        accumulate_samples(self.cycles_run * per_cycle, np.repeat(np.asarray(X_OE, dtype=float)[None], per_cycle, 0),
                           noise, config, sums, counts, np.zeros(NUM_SLOTS))
        self.cycles_run += 1
        return process_cycle(sums / counts[None, :, None], config)

    def measure(self, poses, cycles: int) -> "Measurement":
        """``cycles`` cycles at each of the EE poses ``poses``, all cycles pooled."""
        points, valid = [], np.ones((NUM_CAMERAS, NUM_DIODES), dtype=bool)
        predicted = np.zeros((NUM_CAMERAS, NUM_DIODES, 2, 2))
        signal = np.zeros((NUM_CAMERAS, NUM_DIODES))
        lit_sum = np.zeros((NUM_CAMERAS, NUM_DIODES))
        for X_OE in poses:
            for _ in range(cycles):
                result = self.cycle(X_OE)
                valid &= result.diode_valid
                valid &= result.raw[:, :NUM_DIODES, 2] < SATURATION_VOLTS
                points.append(np.where(result.diode_valid[..., None], result.corrected, 0.0))
                predicted += chip_covariance_per_cycle(result.raw, self.noise_config)
                signal += result.raw[:, :NUM_DIODES, 2] - result.raw[:, PAUSE_SLOT, None, 2]
                lit_sum += result.raw[:, :NUM_DIODES, 2]
        points = np.array(points)
        n = len(points)
        mean = points.mean(axis=0)
        covariance = np.zeros((NUM_CAMERAS, NUM_DIODES, 2, 2))
        if n > 1:
            deviation = points - mean
            covariance = np.einsum("nkdi,nkdj->kdij", deviation, deviation) / (n - 1) / n
        floor = self.floor**2 * np.eye(2)
        return Measurement(mean, valid, covariance + floor, predicted / n**2 + floor, signal / n,
                           lit_sum / n)

    @property
    def floor(self) -> float:
        """Standard error [m] a chip coordinate keeps however many cycles are averaged:
        the A/D step over sqrt(12) (a deterministic rounding when nothing else is
        noisy), or 1 pm without quantisation."""
        return adc_floor(self.config)


@dataclass
class Measurement:
    """Camera cycles pooled: per camera and diode the mean corrected chip point (2, 4, 2)
    [m], whether every cycle saw the diode without saturating its sum signal (2, 4), and
    the covariance of the mean (2, 4, 2, 2) [m^2] from the cycles' scatter (plus
    CameraCycles.floor^2 on the diagonal). At the chip's corners the noise is mostly
    radial: eq. 6.15 scales the whole radius by the sum signals' noise. Also the
    covariance of the mean that the light model predicts from the cycles' slot means
    (calibration_plan.chip_covariance_per_cycle, same floor), the mean signal
    S_i - S_0 and the mean lit slot's sum S_i [V] (2, 4)."""

    chip: np.ndarray
    valid: np.ndarray
    covariance: np.ndarray
    predicted_covariance: np.ndarray | None = None
    signal: np.ndarray | None = None
    lit_sum: np.ndarray | None = None

    @property
    def standard_error(self) -> np.ndarray:
        return np.sqrt(np.diagonal(self.covariance, axis1=-2, axis2=-1))


def whitening(covariance) -> np.ndarray:
    """Per point the matrix W (n, 2, 2) with W^T W = covariance^-1, normalised so that
    its largest entry over all points is about 1: residuals r -> W r are then white."""
    W = np.linalg.inv(np.linalg.cholesky(np.asarray(covariance, dtype=float)))
    return W / np.abs(W).max()


def diode_poses(X_OE: np.ndarray, p_E: np.ndarray, flip: bool) -> list[np.ndarray]:
    """The flange orientations a position is measured in (one, or two with ``flip``)."""
    return [X_OE, flip_about_diode(X_OE, p_E)] if flip else [X_OE]


def cycles_per_orientation(cycles_per_point: int, flip: bool) -> int:
    """Cycles at each flange orientation so that a position gets >= cycles_per_point."""
    orientations = 2 if flip else 1
    return max(1, -(-int(cycles_per_point) // orientations))


# --- IKP (§6.3.1) ---------------------------------------------------------------------

def _default_trajectory() -> tuple[tuple[float, float], ...]:
    # Fig. 6.13 planned for k1 (calibration_plan): the chip's four corners, the four edge
    # midpoints and four points halfway out, as fractions of the chip's half size in
    # sensor coordinates (so the spots stay on the chip whatever the principal-point
    # offset); radii 0.64, 0.75 and 1.06 half sizes. Points near the centre carry no k1
    # (its effect grows as r^3) and are left to steps a and b.
    # **Decision** (the plan at 400 cycles per point, k2 held at 0, camera 1 / 2, with the
    # plan's k2 = 1000 m^-4 scaled to Table 6.1's 1000 / 1200): corners at 0.85 half
    # sizes know k1 to 2.9 / 2.8 % but holding k2 at 0 puts +0.93 / +0.99 % into it (k1
    # takes up k2 r^2); at 0.75, 3.6 / 3.4 % and +0.74 / +0.80 %; at 0.65, 4.7 / 4.4 %
    # and +0.58 / +0.63 %. 0.75 keeps that bias below 1 % (measured without noise:
    # +0.71 / +0.88 %).
    return ((0.75, 0.75), (-0.75, 0.75), (-0.75, -0.75), (0.75, -0.75),
            (0.75, 0.0), (-0.75, 0.0), (0.0, 0.75), (0.0, -0.75),
            (0.45, 0.45), (-0.45, -0.45), (0.45, -0.45), (-0.45, 0.45))


@dataclass(frozen=True)
class IntrinsicDesign:
    """Where the robot puts the calibration diode in the IKP (Fig. 6.10-6.13).

    Depths are distances in front of the camera *as the rig drawing says*: a point at
    nominal camera coordinates q is commanded at p_W = q - nominal_offset, and lands at
    p_K = p_W + t with the unknown true offset t.
    """

    # The rig drawing's offset t between W and the camera [m] (the truth differs by mm).
    nominal_offset: tuple[float, float, float] = (0.403, 0.046, 0.072)
    # Eq. 6.35-6.36: depths of the displacement pairs [m] (seed: three) and the
    # distance between the two points of a pair along x and along y [m]. The depths
    # span what the light model allows: nearer than ~90 mm the sum signal S saturates
    # (the measurement refuses), at 200 mm the spot is a third of its nominal power.
    displacement_depths: tuple[float, ...] = (0.095, 0.14, 0.20)
    displacement: float = 0.03
    # Eq. 6.40-6.41: depths of the points on the nominal optical axis [m] (seed: five).
    axis_depths: tuple[float, ...] = (0.095, 0.12, 0.145, 0.17, 0.20)
    # Eq. 6.42-6.44: the trajectory's targets on the chip (sensor coordinates as
    # fractions of the half size), and where along each target's ray the diode is put
    # (``trajectory_placement``): "depth": at ``trajectory_depth`` in front of the camera,
    # as in the seed (Fig. 6.13); "signal": each at the distance where the sum signal S
    # of a pilot measurement at that depth scales (1/d^2 along the ray, the flange aimed
    # at the lens) to ``trajectory_sum_volts``; "common": all at the depth where the
    # brightest one does. Never nearer than ``trajectory_minimum_distance`` to the lens.
    # Then each point again at each of ``trajectory_distance_factors`` times that
    # distance. **Decision** (the plan, calibration_plan, at 200 cycles per point,
    # camera 1 / 2): "depth" knows k1 to 5.5 / 6.1 % (1 sigma); "signal" alone, 69 / 59 %
    # (the corners, brighter, are nearer: their depth follows their radius, and t_z's
    # scale change at a depth mimics k1); "signal" at 1 and 1.5 times, 4.0 / 3.9 % with
    # f and t_z known 20x better (the pilot's S and the factors break that tie).
    trajectory_depth: float = 0.10
    trajectory_chip_points: tuple[tuple[float, float], ...] = field(
        default_factory=_default_trajectory)
    trajectory_placement: str = "signal"
    trajectory_sum_volts: float = 8.0
    trajectory_minimum_distance: float = 0.060
    trajectory_distance_factors: tuple[float, ...] = (1.0, 1.5)
    # Camera cycles per position of steps a and b, and of the trajectory (which carries
    # k1), split over the flange orientations; and whether to measure each position in
    # two orientations 180 deg apart (module docstring). The pilot of a trajectory
    # point takes ``pilot_cycles`` more.
    # **Decision** (the plan): 200 and 400 cycles (20 s and 40 s standing still) know
    # camera 1's c_y (100 µm) to 0.5 µm and k1 to 3.6 % (1 sigma); 40 and 200, to 0.8
    # µm and 5.1 %.
    cycles_per_point: int = 200
    trajectory_cycles_per_point: int = 400
    pilot_cycles: int = 2
    # Cycles per position of a coarse pass over steps a and b that finds the lens to aim
    # at (0: aim at the drawing's lens).
    coarse_cycles_per_point: int = 4
    flip: bool = True
    # Which diode the robot moves (index into p_EL), and whether the flange points its
    # axis at the lens (module docstring) or keeps E's z along -K's z.
    diode: int = CALIBRATION_DIODE
    aim: bool = True
    # k2: "never" fitted (held at 0; the default, SPEC §5.5), "always" fitted, or "auto":
    # only if significant (refine_intrinsics).
    fit_k2: str = "never"
    # The k2 [m^-4] the plan assumes when it states the bias that holding k2 at 0 puts
    # into k1 (the size of Table 6.1's: 1000 and 1200 m^-4).
    k2_assumed: float = 1000.0

    def __post_init__(self):
        _require_depths(self.displacement_depths, 2, "displacement_depths (eq. 6.36)",
                        "a displacement Δx_s = f Δx / (z + t_z) at one depth fixes only the "
                        "ratio f / (z + t_z), not f and t_z")
        _require_depths(self.axis_depths, 2, "axis_depths (eq. 6.40-6.41)",
                        "at one depth the principal-point offset c_x and the term "
                        "f t_x / (z + t_z) shift the image by the same constant")
        radii = {round(math.hypot(*p), 6) for p in self.trajectory_chip_points}
        if len(self.trajectory_chip_points) < 3 or len(radii) < 3:
            raise ValueError(
                "trajectory_chip_points (eq. 6.44) need >= 3 points at >= 3 distances from "
                "the chip centre: k1 r^2 and k2 r^4 cannot be separated otherwise"
            )
        if not self.displacement > 0.0 or min(self.cycles_per_point, self.pilot_cycles,
                                                self.trajectory_cycles_per_point) < 1:
            raise ValueError("displacement must be > 0 and the cycles per point >= 1")
        if self.fit_k2 not in ("auto", "always", "never"):
            raise ValueError(f"fit_k2 must be 'auto', 'always' or 'never', got {self.fit_k2!r}")
        if self.trajectory_placement not in TRAJECTORY_PLACEMENTS:
            raise ValueError(f"trajectory_placement must be one of {TRAJECTORY_PLACEMENTS}, "
                             f"got {self.trajectory_placement!r}")
        if not min(self.trajectory_distance_factors, default=0.0) > 0.0:
            raise ValueError("trajectory_distance_factors must be > 0 (and at least one)")
        if not (0.0 < self.trajectory_sum_volts < SATURATION_VOLTS):
            raise ValueError(f"trajectory_sum_volts must lie in (0, {SATURATION_VOLTS}) V (the "
                             f"sum signal saturates), got {self.trajectory_sum_volts}")
        depths = (*self.displacement_depths, *self.axis_depths, self.trajectory_depth)
        if min(depths) <= 0.0:
            raise ValueError(f"all depths must lie in front of the camera (> 0), got {depths}")


def _require_depths(depths, minimum: int, name: str, reason: str) -> None:
    distinct = len(np.unique(np.round(np.asarray(depths, dtype=float) / DEPTH_RESOLUTION)))
    if distinct < minimum:
        raise ValueError(
            f"degenerate IKP design: {name} has {distinct} distinct depth(s), needs >= "
            f"{minimum}: {reason}"
        )


def focal_length_and_depth_offset(z_w, delta_w, delta_s) -> tuple[float, float]:
    """Eq. 6.35-6.36: f and t_z from pairs of points at rig depth z_w [m], a known
    lateral distance delta_w [m] apart, seen delta_s [m] apart on the chip:
    delta_s t_z - f delta_w = -delta_s z_w, one row per pair (least squares)."""
    z_w, delta_w, delta_s = (np.asarray(v, dtype=float) for v in (z_w, delta_w, delta_s))
    _require_depths(z_w, 2, "the displacement pairs (eq. 6.36)",
                    "a displacement at one depth fixes only the ratio f / (z + t_z)")
    A = np.column_stack([delta_s, -delta_w])
    (t_z, f), *_ = np.linalg.lstsq(A, -delta_s * z_w, rcond=None)
    return float(f), float(t_z)


def principal_point_and_offset(p_W, chip, focal_length: float, t_z: float
                               ) -> tuple[float, float, float, float]:
    """Eq. 6.40-6.41: (t_x, t_y, c_x, c_y) from points p_W (n, 3) seen at chip (n, 2),
    with f and t_z known: x_s (z_w + t_z) - f x_w = f t_x + c_x (z_w + t_z)."""
    p_W, chip = np.asarray(p_W, dtype=float), np.asarray(chip, dtype=float)
    _require_depths(p_W[:, 2], 2, "the principal-point points (eq. 6.40-6.41)",
                    "at one depth c_x and f t_x / (z + t_z) shift the image by the same constant")
    Z = p_W[:, 2] + t_z
    A = np.column_stack([np.full(len(Z), focal_length), Z])
    (t_x, c_x), *_ = np.linalg.lstsq(A, chip[:, 0] * Z - focal_length * p_W[:, 0], rcond=None)
    (t_y, c_y), *_ = np.linalg.lstsq(A, chip[:, 1] * Z - focal_length * p_W[:, 1], rcond=None)
    return float(t_x), float(t_y), float(c_x), float(c_y)


def distortion_linear(p_W, chip, focal_length, c_x, c_y, offset) -> tuple[float, float]:
    """Eq. 6.42-6.44 with f, c and t fixed: E is quadratic in (k1, k2), so its minimum is
    the least-squares solution of x_d r^2 k1 + x_d r^4 k2 = f x_k / z_k - x_d (and y)."""
    p_K = np.asarray(p_W, dtype=float) + np.asarray(offset, dtype=float)
    d = np.asarray(chip, dtype=float) - [c_x, c_y]
    r2 = np.sum(d * d, axis=1)
    ideal = focal_length * p_K[:, :2] / p_K[:, 2:3]
    A = np.column_stack([(d * r2[:, None]).ravel(), (d * (r2 * r2)[:, None]).ravel()])
    (k1, k2), *_ = np.linalg.lstsq(A, (ideal - d).ravel(), rcond=None)
    return float(k1), float(k2)


def ikp_residuals(theta, p_W, chip) -> np.ndarray:
    """Eq. 6.44's residuals for all points: f x_k / z_k - x_d (1 + k1 r^2 + k2 r^4), and
    the same for y, with p_K = p_W + t and x_d = x_s - c_x (2n,)."""
    f, c_x, c_y, k1, k2, t_x, t_y, t_z = theta
    p_K = p_W + [t_x, t_y, t_z]
    d = chip - [c_x, c_y]
    r2 = np.sum(d * d, axis=1)
    factor = 1.0 + k1 * r2 + k2 * r2 * r2
    return (f * p_K[:, :2] / p_K[:, 2:3] - d * factor[:, None]).ravel()


def ikp_jacobian(theta, p_W, chip) -> np.ndarray:
    """Analytic Jacobian of :func:`ikp_residuals` (2n, 8)."""
    f, c_x, c_y, k1, k2, t_x, t_y, t_z = theta
    p_K = p_W + [t_x, t_y, t_z]
    d = chip - [c_x, c_y]
    r2 = np.sum(d * d, axis=1)
    factor = 1.0 + k1 * r2 + k2 * r2 * r2
    slope = k1 + 2.0 * k2 * r2  # d factor / d r2
    Z = p_K[:, 2]
    n = len(p_W)
    J = np.zeros((n, 2, 8))
    for axis in range(2):
        other = 1 - axis
        J[:, axis, 0] = p_K[:, axis] / Z
        # d/dc: d_axis = x_s - c, and r2 depends on both c.
        J[:, axis, 1 + axis] = factor + 2.0 * d[:, axis] ** 2 * slope
        J[:, axis, 1 + other] = 2.0 * d[:, axis] * d[:, other] * slope
        J[:, axis, 3] = -d[:, axis] * r2
        J[:, axis, 4] = -d[:, axis] * r2 * r2
        J[:, axis, 5 + axis] = f / Z
        J[:, axis, 7] = -f * p_K[:, axis] / Z**2
    return J.reshape(2 * n, 8)


def refine_intrinsics(p_W, chip, theta0, fit_k2="auto", covariance=None
                      ) -> tuple[LevenbergMarquardtResult, bool, tuple[float, float]]:
    """Levenberg-Marquardt over all IKP points (eq. 6.44 for every point) for the eight
    parameters IKP_PARAMETERS, from theta0.

    With ``fit_k2`` "auto", k2 is kept only if it comes out at least K2_SIGNIFICANCE
    standard errors away from 0; otherwise it is fixed at 0 and the other seven are
    refitted (the seed: "in den meisten Fällen wird nur k1 ermittelt").
    ``covariance`` (n, 2, 2) of the chip points weights the residuals (generalised least
    squares, see :func:`whitening`): the noise differs a lot between points (more
    cycles on the trajectory; at the chip's corners the noise is larger and radial).

    Returns the fit (over all eight; k2's column zero when fixed), whether k2 was
    fitted, and k2 with its standard error from the fit of all eight.
    """
    p_W, chip = np.asarray(p_W, dtype=float), np.asarray(chip, dtype=float)
    W = np.broadcast_to(np.eye(2), (len(p_W), 2, 2)) if covariance is None else whitening(covariance)

    def white(r):  # r (2n,) or J (2n, m) -> whitened per point
        shaped = r.reshape(len(p_W), 2, -1)
        return np.einsum("nij,njm->nim", W, shaped).reshape(r.shape)

    def fit_with(free, start):
        def expand(x):
            theta = start.copy()
            theta[free] = x
            return theta
        result = levenberg_marquardt(
            lambda x: white(ikp_residuals(expand(x), p_W, chip)), start[free],
            jacobian=lambda x: white(ikp_jacobian(expand(x), p_W, chip)[:, free]))
        theta = expand(result.x)
        J = np.zeros((len(result.residuals), len(start)))
        J[:, free] = result.jacobian
        return LevenbergMarquardtResult(theta, result.cost, result.iterations,
                                        result.converged, result.residuals, J)

    theta0 = np.asarray(theta0, dtype=float)
    if fit_k2 not in ("auto", "always", "never"):
        raise ValueError(f"fit_k2 must be 'auto', 'always' or 'never', got {fit_k2!r}")
    full = fit_with(np.arange(8), theta0)
    k2_full = (float(full.x[4]), float(full.standard_errors()[4]))
    if fit_k2 == "always" or (fit_k2 == "auto" and abs(k2_full[0]) >= K2_SIGNIFICANCE * k2_full[1]):
        return full, True, k2_full
    start = full.x.copy()
    start[4] = 0.0
    return fit_with(np.array([0, 1, 2, 3, 5, 6, 7]), start), False, k2_full


@dataclass
class IntrinsicResult:
    """What the IKP of one camera found."""

    camera: int
    intrinsics: Intrinsics
    # The rig offset t, p_K = p_W + t [m].
    offset: np.ndarray
    # The linear estimates of steps a-c before the joint refinement.
    steps: dict
    # Standard errors (1 sigma, from the final fit's Jacobian) in the order IKP_PARAMETERS.
    standard_errors: np.ndarray
    # Chip residuals [m] of all points with the recovered parameters (n, 2).
    chip_residuals: np.ndarray
    # Eq. 6.44 residuals in ideal image coordinates [m] (2n,).
    ideal_residuals: np.ndarray
    points: int
    cycles: int
    fit: LevenbergMarquardtResult
    # False when k2 was held at 0 (refine_intrinsics).
    k2_fitted: bool = True
    # The points of the joint fit: rig positions (n, 3) [m], mean chip points (n, 2)
    # [m], their covariance from the cycles' scatter and as the light model predicts it
    # (n, 2, 2) [m^2], the cycles spent on each (n,), its step ("a", "b", "c"), and the
    # mean signal S_i - S_0 [V] (n,).
    p_W: np.ndarray | None = None
    chip: np.ndarray | None = None
    chip_covariance: np.ndarray | None = None
    predicted_chip_covariance: np.ndarray | None = None
    point_cycles: np.ndarray | None = None
    point_steps: tuple = ()
    signal: np.ndarray | None = None

    @property
    def chip_rms(self) -> float:
        return float(np.sqrt(np.mean(self.chip_residuals**2)))

    def parameter_vector(self) -> np.ndarray:
        i = self.intrinsics
        return np.array([i.focal_length, i.c_x, i.c_y, i.k1, i.k2, *self.offset])


def aimed_rotation(direction, reference=(1.0, 0.0, 0.0)) -> np.ndarray:
    """A rotation whose z axis is ``direction`` and whose x axis is as close to
    ``reference`` as that allows (the flange's roll about its axis is free)."""
    z = np.asarray(direction, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.asarray(reference, dtype=float) - (np.asarray(reference) @ z) * z
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def ikp_rig_pose(X_OK: np.ndarray, offset: np.ndarray, p_W: np.ndarray, p_E: np.ndarray,
                 aim_W: np.ndarray | None = None) -> np.ndarray:
    """X_OE that puts the diode at p_E (in E) at p_W in the IKP rig of a camera at X_OK
    whose true offset is ``offset`` (p_K = p_W + offset). E's z points at ``aim_W`` (the
    lens as the rig drawing has it), or along -K's z when None."""
    X_OW = X_OK @ transform(np.eye(3), offset)
    if aim_W is None:
        R_WE = np.diag([1.0, -1.0, -1.0])
    else:
        R_WE = aimed_rotation(np.asarray(aim_W) - p_W)
    return X_OW @ transform(R_WE, p_W - R_WE @ p_E)


def run_intrinsic_calibration(cycles: CameraCycles, camera: int, true_offset, design:
                              IntrinsicDesign, progress=None) -> IntrinsicResult:
    """The IKP of one camera (module docstring, steps a-c) in the simulated rig: the
    camera at its place in the cell, the rig frame W at the true ``true_offset`` from it
    (which the procedure does not know; it aims with ``design.nominal_offset``)."""
    config = cycles.config
    X_OK = config.X_OK[camera]
    diode = design.diode
    p_E = config.p_EL[diode]
    true_offset = np.asarray(true_offset, dtype=float)
    nominal = np.asarray(design.nominal_offset, dtype=float)
    say = progress or (lambda message: None)
    first_cycle = cycles.cycles_run

    def measure_one(p_W, label, cycles_per_point, lens_W):
        X_OE = ikp_rig_pose(X_OK, true_offset, p_W, p_E, lens_W if design.aim else None)
        m = cycles.measure(diode_poses(X_OE, p_E, design.flip),
                           cycles_per_orientation(cycles_per_point, design.flip))
        if not m.valid[camera, diode]:
            raise ValueError(
                f"IKP step {label}: camera {camera + 1} does not see the diode (or its "
                f"sum signal saturates) at rig position {np.round(p_W * 1e3, 2)} mm; "
                "move the design point into view or further away"
            )
        return m

    measured = {"chip": [], "covariance": [], "predicted": [], "cycles": [], "signal": []}

    def measure(points_W, label, cycles_per_point, lens_W, record=True):
        chips = []
        for p_W in points_W:
            m = measure_one(p_W, label, cycles_per_point, lens_W)
            chips.append(m.chip[camera, diode])
            if not record:
                continue
            measured["chip"].append(m.chip[camera, diode])
            measured["covariance"].append(m.covariance[camera, diode])
            measured["predicted"].append(m.predicted_covariance[camera, diode])
            measured["signal"].append(m.signal[camera, diode])
            measured["cycles"].append((2 if design.flip else 1)
                                      * cycles_per_orientation(cycles_per_point, design.flip))
        return np.array(chips)

    def nominal_point(q):  # rig coordinates of the nominal camera-frame point q
        return np.asarray(q, dtype=float) - nominal

    # a. Eq. 6.35-6.36: pairs along x and along y at each depth.
    half = 0.5 * design.displacement
    pair_points, pair_depths = [], []
    for depth in design.displacement_depths:
        for axis in range(2):
            for sign in (1.0, -1.0):
                q = np.array([0.0, 0.0, depth])
                q[axis] = sign * half
                pair_points.append(nominal_point(q))
            pair_depths.append(depth - nominal[2])
    pair_points = np.array(pair_points)
    axes = np.tile([0, 1], len(design.displacement_depths))
    axis_points = np.array([nominal_point([0.0, 0.0, depth]) for depth in design.axis_depths])

    def steps_a_b(cycles_per_point, lens_W, record):
        chips = measure(pair_points, "a", cycles_per_point, lens_W, record)
        delta_s = np.array([chips[2 * j, axes[j]] - chips[2 * j + 1, axes[j]]
                            for j in range(len(axes))])
        f, t_z = focal_length_and_depth_offset(
            pair_depths, np.full(len(axes), design.displacement), delta_s)
        # b. Eq. 6.40-6.41: points along the nominal optical axis.
        axis_chips = measure(axis_points, "b", cycles_per_point, lens_W, record)
        return (f, t_z, *principal_point_and_offset(axis_points, axis_chips, f, t_z))

    # The coarse pass only finds the lens to aim at (module docstring: aimed at the
    # drawing's lens, 2 mm off, the reflection pulls c_y of camera 1 by 0.5 µm).
    lens_W = -nominal
    if design.aim and design.coarse_cycles_per_point > 0:
        _, t_z_coarse, t_x_coarse, t_y_coarse, _, _ = steps_a_b(design.coarse_cycles_per_point,
                                                                lens_W, False)
        lens_W = -np.array([t_x_coarse, t_y_coarse, t_z_coarse])
    f_a, t_z_a, t_x_b, t_y_b, c_x_b, c_y_b = steps_a_b(design.cycles_per_point, lens_W, True)
    say(f"  IKP camera {camera + 1}, a (eq. 6.36): f = {f_a * 1e3:.4f} mm, t_z = {t_z_a * 1e3:.2f} mm"
        f" from {len(axes)} pairs at {len(design.displacement_depths)} depths")
    say(f"  IKP camera {camera + 1}, b (eq. 6.41): c = ({c_x_b * 1e3:.4f}, {c_y_b * 1e3:.4f}) mm, "
        f"t_x, t_y = ({t_x_b * 1e3:.2f}, {t_y_b * 1e3:.2f}) mm from {len(axis_points)} points")

    # c. Eq. 6.42-6.44: the trajectory, aimed with the estimates of a and b (the lens at
    # -offset_ab in W), each point along its target's ray (IntrinsicDesign).
    offset_ab = np.array([t_x_b, t_y_b, t_z_a])
    trajectory_points = _trajectory_points(
        f_a, (c_x_b, c_y_b), offset_ab, config.intrinsics[camera].half_size, design,
        lambda p_W: measure_one(p_W, "c (pilot)", design.pilot_cycles, -offset_ab), camera)
    trajectory_chips = measure(trajectory_points, "c", design.trajectory_cycles_per_point, -offset_ab)
    k1_c, k2_c = distortion_linear(trajectory_points, trajectory_chips, f_a, c_x_b, c_y_b, offset_ab)
    distances = np.linalg.norm(trajectory_points + offset_ab, axis=1)
    say(f"  IKP camera {camera + 1}, c (eq. 6.44): k1 = {k1_c:.3f} m^-2, k2 = {k2_c:.1f} m^-4 "
        f"from {len(trajectory_points)} trajectory points {distances.min() * 1e3:.0f}-"
        f"{distances.max() * 1e3:.0f} mm from the lens")

    # Joint refinement of all eight parameters over all points.
    p_W = np.vstack([pair_points, axis_points, trajectory_points])
    chip = np.array(measured["chip"])
    theta0 = np.array([f_a, c_x_b, c_y_b, k1_c, k2_c, *offset_ab])
    covariance = np.array(measured["covariance"])
    fit, k2_fitted, (k2_full, k2_full_error) = refine_intrinsics(p_W, chip, theta0,
                                                                 design.fit_k2, covariance)
    if not k2_fitted:
        say(f"  IKP camera {camera + 1}: k2 held at 0 (fit_k2 = {design.fit_k2!r})")
    f, c_x, c_y, k1, k2, t_x, t_y, t_z = fit.x
    intrinsics = Intrinsics(focal_length=f, c_x=c_x, c_y=c_y, k1=k1, k2=k2,
                            half_size=config.intrinsics[camera].half_size)
    offset = np.array([t_x, t_y, t_z])
    x_s, y_s, _ = project(p_W + offset, intrinsics)
    chip_residuals = np.column_stack([x_s, y_s]) - chip
    steps = {
        "a_focal_length": f_a, "a_t_z": t_z_a,
        "b_t_x": t_x_b, "b_t_y": t_y_b, "b_c_x": c_x_b, "b_c_y": c_y_b,
        "c_k1": k1_c, "c_k2": k2_c,
        "k2_all_eight": k2_full, "k2_all_eight_standard_error": k2_full_error,
    }
    labels = ["a"] * len(pair_points) + ["b"] * len(axis_points) + ["c"] * len(trajectory_points)
    result = IntrinsicResult(
        camera=camera, intrinsics=intrinsics, offset=offset, steps=steps,
        standard_errors=fit.standard_errors(), chip_residuals=chip_residuals,
        ideal_residuals=fit.residuals, points=len(p_W),
        cycles=cycles.cycles_run - first_cycle, fit=fit,
        k2_fitted=k2_fitted, p_W=p_W, chip=chip, chip_covariance=covariance,
        predicted_chip_covariance=np.array(measured["predicted"]),
        point_cycles=np.array(measured["cycles"]), point_steps=tuple(labels),
        signal=np.array(measured["signal"]),
    )
    say(f"  IKP camera {camera + 1}, joint LM ({fit.iterations} iterations): f = {f * 1e3:.4f} mm, "
        f"c = ({c_x * 1e3:.4f}, {c_y * 1e3:.4f}) mm, k1 = {k1:.3f} ± {result.standard_errors[3]:.3f}, "
        f"k2 = {k2:.1f}, chip rms {result.chip_rms * 1e6:.2f} µm")
    return result


def _trajectory_points(focal_length, principal_point, offset, half_size,
                       design: IntrinsicDesign, pilot, camera: int) -> np.ndarray:
    """Rig positions (n, 3) of the trajectory points for the chip targets of
    ``design.trajectory_chip_points`` (fractions of the half size), with the camera as
    estimated (f, c, offset): each on its target's ray, at the distance the design's
    placement says (IntrinsicDesign), then at each of ``trajectory_distance_factors``
    times it. ``pilot(p_W)`` measures there (a Measurement); the spot's power goes as
    1/d^2 along the ray, the background stays."""
    directions = np.array([[(u * half_size - principal_point[0]) / focal_length,
                            (v * half_size - principal_point[1]) / focal_length, 1.0]
                           for u, v in design.trajectory_chip_points])
    q = directions * design.trajectory_depth  # camera-frame points, as estimated
    if design.trajectory_placement == "depth":
        scales = np.ones(len(q))
    else:
        scales = []
        for point in q:
            m = pilot(point - offset)
            signal = float(m.signal[camera, design.diode])
            background = float(m.lit_sum[camera, design.diode]) - signal
            wanted = design.trajectory_sum_volts - background
            if not wanted > 0.0:
                raise ValueError(f"trajectory_sum_volts {design.trajectory_sum_volts} V is below "
                                 f"the background's sum signal {background:.2f} V")
            scales.append(math.sqrt(signal / wanted))
        scales = np.array(scales)
        if design.trajectory_placement == "common":
            scales = np.full(len(q), scales.max())  # the brightest target sets the depth
    scales = np.maximum(scales, design.trajectory_minimum_distance / np.linalg.norm(q, axis=1))
    points = [q * (scales * factor)[:, None] - offset for factor in design.trajectory_distance_factors]
    return np.vstack(points)


@dataclass
class IntrinsicPlan:
    """What an IKP design is expected to give before it is run (calibration_plan)."""

    camera: int
    design: IntrinsicDesign
    # At the design's cycles per point.
    expected: ExpectedPrecision
    # Expected 1-sigma standard error of k1 [m^-2] with the trajectory's cycles per
    # point set to each of the keys (the other steps as designed).
    k1_standard_error_by_trajectory_cycles: dict
    # The planned points' distances from the lens [m] and predicted signals [V] (n,).
    distances: np.ndarray
    signal: np.ndarray
    point_steps: tuple


def plan_intrinsic_calibration(config: StereoCameraConfig, camera: int, true_offset,
                               design: IntrinsicDesign,
                               trajectory_cycles=(25, 50, 100, 200, 400, 800)) -> IntrinsicPlan:
    """The design's expected precision (calibration_plan): the IKP run once on the
    camera's noise-free twin (what a pilot measurement would show: where the points
    land, their signals), the noise of each point predicted by the light model for the
    cycles the design spends on it, and the joint fit's Fisher information from that."""
    twin = noise_free(config)
    quick = dataclasses.replace(design, cycles_per_point=1, trajectory_cycles_per_point=1,
                                pilot_cycles=1, coarse_cycles_per_point=min(1, design.coarse_cycles_per_point),
                                fit_k2="always")
    result = run_intrinsic_calibration(CameraCycles(twin, np.random.default_rng(0), config),
                                       camera, true_offset, quick)
    floor = adc_floor(config) ** 2 * np.eye(2)
    per_cycle = (result.predicted_chip_covariance - adc_floor(twin) ** 2 * np.eye(2)) \
        * result.point_cycles[:, None, None]
    orientations = 2 if design.flip else 1
    steps = np.array(result.point_steps)
    fit_k2 = design.fit_k2 == "always"
    theta = result.parameter_vector()
    if not fit_k2:
        theta[4] = 0.0

    def precision(trajectory_cycles_per_point):
        n = np.where(steps == "c",
                     orientations * cycles_per_orientation(trajectory_cycles_per_point, design.flip),
                     orientations * cycles_per_orientation(design.cycles_per_point, design.flip))
        covariance = per_cycle / n[:, None, None] + floor
        return expected_precision(theta, result.p_W, result.chip, covariance, ikp_jacobian,
                                  fit_k2, design.k2_assumed)

    sweep = {int(n): float(precision(n).standard_errors[3]) for n in trajectory_cycles}
    return IntrinsicPlan(
        camera=camera, design=design, expected=precision(design.trajectory_cycles_per_point),
        k1_standard_error_by_trajectory_cycles=sweep,
        distances=np.linalg.norm(result.p_W + result.offset, axis=1), signal=result.signal,
        point_steps=result.point_steps)


# --- OKP (§6.3.2) ---------------------------------------------------------------------

@dataclass(frozen=True)
class ExtrinsicDesign:
    """The octagon of Fig. 6.15: the diode at the vertices of a regular octagon in a plane
    of constant z in O around its place at the EE's set pose, at each of ``heights``
    along O's z.

    Two passes (module docstring): a coarse one with the flange at its set orientation
    (both cameras at once), and, with ``aim``, a final one per camera with the flange's
    axis pointed at that camera's lens as the coarse pass found it.
    """

    radius: float = 0.018
    vertices: int = 8
    # Offsets of the octagon's plane along O's z [m]. **Decision:** one plane, as in the
    # seed. With the true intrinsics and the default light model, 8 points x 40 cycles
    # give X_OK to ~0.1 mm and ~0.06 deg; a second plane 15 mm higher gives the same
    # (measured over 5 seeds), and one 12 mm lower brings the diode nearer than 88 mm to
    # camera 2, where the sum signal saturates.
    heights: tuple[float, ...] = (0.0,)
    # Cycles per position in the final pass (per camera when aiming) and the coarse one.
    # **Decision** (issue 18): 200 (20 s per position and camera): with 40 the 3-D
    # check's max X error came out 0.121 mm (seed 0, against 0.071 mm with the true
    # parameters and the seed's 0.11 mm).
    cycles_per_point: int = 200
    coarse_cycles_per_point: int = 4
    flip: bool = True
    aim: bool = True
    diode: int = CALIBRATION_DIODE

    def __post_init__(self):
        if self.vertices * len(self.heights) < 6:
            raise ValueError("the OKP needs >= 6 diode positions (6 unknowns per camera)")
        if not self.radius > 0.0 or min(self.cycles_per_point, self.coarse_cycles_per_point) < 1:
            raise ValueError("radius must be > 0 and the cycles per point >= 1")

    def positions(self, p_O_centre) -> np.ndarray:
        """The diode positions in O (n, 3) [m] around p_O_centre."""
        points = []
        for height in self.heights:
            for k in range(self.vertices):
                angle = 2.0 * math.pi * k / self.vertices
                points.append(np.asarray(p_O_centre, dtype=float)
                              + [self.radius * math.cos(angle), self.radius * math.sin(angle), height])
        return np.array(points)


def measure_diode_at(cycles: CameraCycles, p_O, R_OE: np.ndarray, diode: int,
                     cycles_per_point: int, flip: bool, aim_points=None) -> Measurement:
    """``diode`` placed at p_O (in O) seen by both cameras: a Measurement with chip
    (2, 2), valid (2,) and covariance (2, 2, 2), one row per camera.

    Without ``aim_points`` the flange has the orientation R_OE and both cameras read the
    same cycles. With ``aim_points`` (one point in O per camera: its lens as far as it
    is known) each camera is read in its own cycles with the flange's axis pointed at
    it (module docstring); the diode stays at p_O either way.
    """
    p_E = cycles.config.p_EL[diode]
    p_O = np.asarray(p_O, dtype=float)
    per_orientation = cycles_per_orientation(cycles_per_point, flip)
    if aim_points is None:
        X_OE = transform(R_OE, p_O - R_OE @ p_E)
        m = cycles.measure(diode_poses(X_OE, p_E, flip), per_orientation)
        return Measurement(m.chip[:, diode], m.valid[:, diode], m.covariance[:, diode])
    out = Measurement(np.empty((NUM_CAMERAS, 2)), np.empty(NUM_CAMERAS, dtype=bool),
                      np.empty((NUM_CAMERAS, 2, 2)))
    for k in range(NUM_CAMERAS):
        R = aimed_rotation(np.asarray(aim_points[k], dtype=float) - p_O, R_OE[:, 0])
        X_OE = transform(R, p_O - R @ p_E)
        m = cycles.measure(diode_poses(X_OE, p_E, flip), per_orientation)
        out.chip[k], out.valid[k] = m.chip[k, diode], m.valid[k, diode]
        out.covariance[k] = m.covariance[k, diode]
    return out


def _linear_camera_pose(p_O: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """A linear first guess of X_OK from points p_O (n, 3) and their normalised image
    rays (x_f / f, y_f / f) (n, 2): the DLT of [R_KO | p_KO] when the points span 3-D,
    a homography of their plane when they are (nearly) coplanar."""
    centroid = p_O.mean(axis=0)
    _, singular, Vt = np.linalg.svd(p_O - centroid)
    u, v = rays[:, 0], rays[:, 1]
    n = len(p_O)
    if singular[2] > 1e-3 * singular[0]:
        P = np.column_stack([p_O - centroid, np.ones(n)])
        A = np.zeros((2 * n, 12))
        A[0::2, 0:4] = P
        A[0::2, 8:12] = -u[:, None] * P
        A[1::2, 4:8] = P
        A[1::2, 8:12] = -v[:, None] * P
        M = np.linalg.svd(A)[2][-1].reshape(3, 4)  # = lambda [R_KO | t_KO]
        M *= np.sign(np.linalg.det(M[:, :3]))  # lambda > 0
        U, s, Wt = np.linalg.svd(M[:, :3])
        R_KO, t_KO = U @ Wt, M[:, 3] / s.mean()
    else:
        # Plane coordinates (a, b) along the first two principal directions.
        plane = Vt[:2]
        ab = (p_O - centroid) @ plane.T
        Q = np.column_stack([ab, np.ones(n)])
        A = np.zeros((2 * n, 9))
        A[0::2, 0:3] = Q
        A[0::2, 6:9] = -u[:, None] * Q
        A[1::2, 3:6] = Q
        A[1::2, 6:9] = -v[:, None] * Q
        H = np.linalg.svd(A)[2][-1].reshape(3, 3)
        scale = 2.0 / (np.linalg.norm(H[:, 0]) + np.linalg.norm(H[:, 1]))
        if H[2, 2] * scale < 0.0:  # centroid in front of the camera
            scale = -scale
        r1, r2, t_KO = scale * H[:, 0], scale * H[:, 1], scale * H[:, 2]
        U, _, Wt = np.linalg.svd(np.column_stack([r1, r2, np.cross(r1, r2)]))
        R_plane = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Wt)]) @ Wt
        normal = np.cross(plane[0], plane[1])
        R_KO = R_plane @ np.vstack([plane, normal])
    # X_KO maps p_O to p_K = R_KO (p_O - centroid) + t_KO; X_OK is its inverse.
    p_OK = centroid - R_KO.T @ t_KO
    return transform(R_KO.T, p_OK)


def okp_residuals(parameters, X_OK_start, p_O, ideal, focal_length) -> np.ndarray:
    """Eq. 6.47 minus eq. 6.48: f x_k / z_k - x_f for the camera pose X_OK_start turned
    by the rotation vector parameters[:3] (in K) and placed at parameters[3:] (2n,)."""
    R_OK = X_OK_start[:3, :3] @ rotation_from_vector(parameters[:3])
    p_K = (p_O - parameters[3:]) @ R_OK
    return (focal_length * p_K[:, :2] / p_K[:, 2:3] - ideal).ravel()


def solve_camera_pose(p_O, chip, intrinsics: Intrinsics, covariance=None
                      ) -> tuple[np.ndarray, LevenbergMarquardtResult]:
    """X_OK of one camera from diode positions p_O (n, 3) in O and their chip points
    (n, 2), the intrinsics known (module docstring, OKP); the chip points' covariance
    (n, 2, 2) weights the residuals (:func:`whitening`)."""
    p_O, chip = np.asarray(p_O, dtype=float), np.asarray(chip, dtype=float)
    if len(p_O) < 6:
        raise ValueError(f"the OKP needs >= 6 points per camera, got {len(p_O)}")
    x_f, y_f = undistort(chip[:, 0] - intrinsics.c_x, chip[:, 1] - intrinsics.c_y, intrinsics)
    ideal = np.column_stack([x_f, y_f])  # eq. 6.48
    X_start = _linear_camera_pose(p_O, ideal / intrinsics.focal_length)
    x0 = np.concatenate([np.zeros(3), X_start[:3, 3]])
    f = intrinsics.focal_length
    W = np.broadcast_to(np.eye(2), (len(p_O), 2, 2)) if covariance is None else whitening(covariance)

    def residual(x):
        r = okp_residuals(x, X_start, p_O, ideal, f).reshape(-1, 2)
        return np.einsum("nij,nj->ni", W, r).ravel()

    fit = levenberg_marquardt(residual, x0, step=np.full(6, 1e-7))
    R_OK = X_start[:3, :3] @ rotation_from_vector(fit.x[:3])
    return transform(R_OK, fit.x[3:]), fit


@dataclass
class ExtrinsicResult:
    X_OK: tuple[np.ndarray, np.ndarray]
    # Chip residuals [m] per camera (n, 2), with the recovered intrinsics and pose.
    chip_residuals: tuple[np.ndarray, np.ndarray]
    # Standard errors (1 sigma) of (rotation vector [rad], position [m]) per camera.
    standard_errors: tuple[np.ndarray, np.ndarray]
    points: int
    cycles: int

    def chip_rms(self, camera: int) -> float:
        return float(np.sqrt(np.mean(self.chip_residuals[camera] ** 2)))


def run_extrinsic_calibration(cycles: CameraCycles, X_OE_set: np.ndarray,
                              intrinsics: tuple[Intrinsics, Intrinsics],
                              design: ExtrinsicDesign, progress=None) -> ExtrinsicResult:
    """The OKP: the diode over the octagon around its place at the EE's set pose
    X_OE_set, then X_OK of each camera with its recovered ``intrinsics``."""
    say = progress or (lambda message: None)
    diode = design.diode
    R_OE = X_OE_set[:3, :3]
    p_O = design.positions(X_OE_set[:3, :3] @ cycles.config.p_EL[diode] + X_OE_set[:3, 3])

    def octagon(cycles_per_point, aim_points, label):
        chips, covariances = [], []
        for p in p_O:
            m = measure_diode_at(cycles, p, R_OE, diode, cycles_per_point, design.flip, aim_points)
            if not m.valid.all():
                raise ValueError(f"OKP ({label}): the diode at {np.round(p * 1e3, 2)} mm is "
                                 "not seen by both cameras (or saturates); shrink the octagon")
            chips.append(m.chip)
            covariances.append(m.covariance)
        chips, covariances = np.array(chips), np.array(covariances)
        fits = [solve_camera_pose(p_O, chips[:, k], intrinsics[k], covariances[:, k])
                for k in range(NUM_CAMERAS)]
        return chips, fits

    # The coarse pass only finds the lenses to aim at; without aiming it is the only one.
    passes = [("coarse", design.coarse_cycles_per_point), ("final", design.cycles_per_point)]
    if not design.aim:
        passes = [("final", design.cycles_per_point)]
    first_cycle = cycles.cycles_run
    aim_points = None
    for label, cycles_per_point in passes:
        chips, fits = octagon(cycles_per_point, aim_points, label)
        aim_points = [X_OK[:3, 3] for X_OK, _ in fits]
        for k, (X_OK, fit) in enumerate(fits):
            say(f"  OKP camera {k + 1}, {label}: p_OK = {np.round(X_OK[:3, 3] * 1e3, 3)} mm "
                f"({fit.iterations} LM iterations, {len(p_O)} points)")
    poses, residuals, errors = [], [], []
    for k, (X_OK, fit) in enumerate(fits):
        p_K = (p_O - X_OK[:3, 3]) @ X_OK[:3, :3]
        x_s, y_s, _ = project(p_K, intrinsics[k])
        poses.append(X_OK)
        residuals.append(np.column_stack([x_s, y_s]) - chips[:, k])
        errors.append(fit.standard_errors())
    return ExtrinsicResult(
        X_OK=tuple(poses), chip_residuals=tuple(residuals), standard_errors=tuple(errors),
        points=len(p_O), cycles=cycles.cycles_run - first_cycle,
    )


# --- 3-D reconstruction check (end of §6.3.1) -----------------------------------------

def reconstruction_positions(p_O_centre, count: int, half_extent, rng: np.random.Generator,
                             lenses=(), minimum_distance: float = 0.092) -> np.ndarray:
    """``count`` diode positions (n, 3) uniformly at random within a box of half edges
    ``half_extent`` (x, y, z in O) [m] around p_O_centre, none nearer than
    ``minimum_distance`` to any of ``lenses`` (where the sum signal would saturate)."""
    points = []
    while len(points) < count:
        p = np.asarray(p_O_centre, dtype=float) + rng.uniform(-1.0, 1.0, 3) * half_extent
        if all(np.linalg.norm(p - np.asarray(lens)) >= minimum_distance for lens in lenses):
            points.append(p)
    return np.array(points)


def reconstruction_errors(cycles: CameraCycles, p_O, R_OE: np.ndarray, parameter_sets: dict,
                          cycles_per_point: int, flip: bool, aim_points=None,
                          diode: int = CALIBRATION_DIODE) -> dict:
    """Triangulated minus true position (n, 3) [m] of ``diode`` placed at each of p_O,
    measured as :func:`measure_diode_at` does and triangulated (eq. 6.63-6.65) with each
    of ``parameter_sets`` (name -> (intrinsics, X_OK)) from the same measurements."""
    errors = {name: [] for name in parameter_sets}
    for p in np.asarray(p_O, dtype=float):
        m = measure_diode_at(cycles, p, R_OE, diode, cycles_per_point, flip, aim_points)
        if not m.valid.all():
            raise ValueError(f"3-D check: the diode at {np.round(p * 1e3, 2)} mm is not seen "
                             "by both cameras (or saturates); shrink the test volume")
        for name, (intrinsics, X_OK) in parameter_sets.items():
            p_est, _ = triangulate(m.chip[0], m.chip[1], intrinsics, X_OK)
            errors[name].append(p_est - p)
    return {name: np.array(values) for name, values in errors.items()}
