"""The OKP (seed §6.3.2, eq. 6.45-6.53): the poses X_OK of both cameras in the object
frame. Pure numpy.

With the intrinsics known, the diode is moved over an octagon (Fig. 6.15)
in front of both cameras and each camera's pose X_OK is fitted to the observations: a
coarse pass with the flange at its set orientation finds the lenses, a final pass per
camera aims the flange at that camera's lens (as the IKP does, :mod:`.measurement`).
**Decision:** the seed solves the homogeneous eq. 6.49/6.52 with t_x fixed from the
IKP (to rule out the zero solution) and bound constraints on r_1..r_9; here X_OK is
parameterised by a rotation (vector) and a translation, which has no zero solution and
no non-orthonormal R, and fitted by Levenberg-Marquardt on eq. 6.47-6.48's residual in
ideal image coordinates, started from a linear estimate (DLT, or a homography when the
points are coplanar). The IKP's t_x belongs to the IKP rig, not to the mounting on the
object, so it is not reused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from optiguide.camera.calibration.least_squares import (
    LevenbergMarquardtResult,
    levenberg_marquardt,
    whitening,
)
from optiguide.camera.calibration.measurement import (
    CALIBRATION_DIODE,
    CameraCycles,
    measure_diode_at,
)
from optiguide.camera.optics import Intrinsics, project, undistort
from optiguide.camera.parameters import NUM_CAMERAS
from optiguide.cell import transform


def rotation_from_vector(w) -> np.ndarray:
    """Rodrigues' formula: the rotation by |w| about w/|w|."""
    w = np.asarray(w, dtype=float)
    angle = float(np.linalg.norm(w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-8:
        return np.eye(3) + W + 0.5 * W @ W
    return (np.eye(3) + math.sin(angle) / angle * W
            + (1.0 - math.cos(angle)) / angle**2 * W @ W)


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
    (n, 2), the intrinsics known (module docstring); the chip points' covariance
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
