"""Geometry of the reference cell (SPEC §9, Tables 6.2 and 7.1): pure numpy.

Frames (Drake monogram notation): B robot base = world, E end effector (DH frame 7),
O object (rides on the slide carriage), K1 and K2 the cameras, L1..L4 the diodes.

* Cameras: ``X_OK`` per Table 6.2, read as the camera pose in O; camera z is the
  optical axis. The two axes pass within 11 mm of each other, about 120 mm in front of
  the cameras; the midpoint of their closest approach is the *sweet spot*.
* Diodes (**decision**, SPEC §5.2): a regular tetrahedron of 40 mm edge in frame E, base
  triangle 10 mm in front of the flange, apex towards the cameras (E's z points from
  the flange to the object). Not coplanar, as eq. 6.73 requires.
* Object frame (**decision**): O's x axis is the slide axis, O's z axis points up. At
  the slide origin B the EE is in its Table 7.1 home pose ``X_BE_home`` and the diode
  centroid sits at the sweet spot; that fixes ``X_OE_desired`` (the set relative pose
  the controller holds) and ``X_BO`` at the slide origin.

Geometry only: when the diodes are lit, and when the camera samples them, is
:mod:`optiguide.camera.multiplexing`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from optiguide.kinematics import AMTEC_R7, forward_kinematics, rotation_from_euler

# Table 6.2: camera poses in O, position [m] and (alpha, beta, gamma) [rad].
CAMERA_POSES_TABLE_6_2 = (
    (np.array([0.0, -0.06831, 0.0384]), np.radians([36.33, 5.49, -179.1])),
    (np.array([0.0, 0.07123, 0.03732]), np.radians([-33.32, -0.24, 179.8])),
)


def transform(R: np.ndarray, p) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def inverse(X: np.ndarray) -> np.ndarray:
    X_inv = np.eye(4)
    X_inv[:3, :3] = X[:3, :3].T
    X_inv[:3, 3] = -X[:3, :3].T @ X[:3, 3]
    return X_inv


def camera_poses_in_object() -> tuple[np.ndarray, np.ndarray]:
    """X_OK1, X_OK2 (4x4) of Table 6.2."""
    return tuple(transform(rotation_from_euler(*euler), p) for p, euler in CAMERA_POSES_TABLE_6_2)


def optical_axes_sweet_spot(X_OK1: np.ndarray, X_OK2: np.ndarray) -> np.ndarray:
    """Midpoint of the closest approach of the two optical axes (camera z), in O [m]."""
    p1, d1 = X_OK1[:3, 3], X_OK1[:3, 2]
    p2, d2 = X_OK2[:3, 3], X_OK2[:3, 2]
    A = np.array([[d1 @ d1, -(d1 @ d2)], [d1 @ d2, -(d2 @ d2)]])
    s, t = np.linalg.solve(A, [(p2 - p1) @ d1, (p2 - p1) @ d2])
    return 0.5 * (p1 + s * d1 + p2 + t * d2)


def tetrahedron_diodes(edge: float = 0.040, standoff: float = 0.010) -> np.ndarray:
    """p_EL for L1..L4 (4x3) [m]: base triangle at z = standoff, apex further along +z."""
    circumradius = edge / math.sqrt(3.0)
    height = edge * math.sqrt(2.0 / 3.0)
    corners = [
        (circumradius * math.cos(a), circumradius * math.sin(a), standoff)
        for a in np.radians([90.0, 210.0, 330.0])
    ]
    return np.array(corners + [(0.0, 0.0, standoff + height)])


def slide_frame_rotation(direction) -> np.ndarray:
    """R_BO: x along the slide direction, z as close to world up as the axis allows."""
    x = np.asarray(direction, dtype=float)
    x = x / np.linalg.norm(x)
    up = np.array([0.0, 0.0, 1.0])
    z = up - (up @ x) * x
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("the slide direction must not be vertical")
    z /= np.linalg.norm(z)
    return np.column_stack([x, np.cross(z, x), z])


@dataclass(frozen=True)
class CellGeometry:
    """Everything fixed in the cell; 4x4 transforms, metres."""

    # X_OK1, X_OK2.
    X_OK: tuple[np.ndarray, np.ndarray]
    # p_EL, 4x3.
    p_EL: np.ndarray
    # The set pose of E relative to O that the controller holds.
    X_OE_desired: np.ndarray
    # Pose of O when the slide is at its origin (position 0).
    X_BO_at_origin: np.ndarray

    def __post_init__(self):
        # Contiguous copies for the compiled kernels (the camera's sample record).
        object.__setattr__(self, "R_BO", np.ascontiguousarray(self.X_BO_at_origin[:3, :3], dtype=float))
        object.__setattr__(self, "p_BO_at_origin", np.ascontiguousarray(self.X_BO_at_origin[:3, 3], dtype=float))

    def X_BO(self, slide_position: float) -> np.ndarray:
        """Object pose with the slide at ``slide_position`` [m] along O's x axis."""
        X = self.X_BO_at_origin.copy()
        X[:3, 3] += slide_position * X[:3, 0]
        return X


def reference_cell(X_BE_home: np.ndarray, slide_direction, p_EL: np.ndarray | None = None
                   ) -> CellGeometry:
    """The cell of SPEC §9 around the EE home pose (see module docstring)."""
    X_OK = camera_poses_in_object()
    p_EL = tetrahedron_diodes() if p_EL is None else np.asarray(p_EL, dtype=float)
    R_BO = slide_frame_rotation(slide_direction)
    R_OE = R_BO.T @ X_BE_home[:3, :3]
    p_OE = optical_axes_sweet_spot(*X_OK) - R_OE @ p_EL.mean(axis=0)
    X_OE = transform(R_OE, p_OE)
    X_BO = X_BE_home @ inverse(X_OE)
    return CellGeometry(X_OK=X_OK, p_EL=p_EL, X_OE_desired=X_OE, X_BO_at_origin=X_BO)


def scenario_cell(scenario) -> CellGeometry:
    """The cell of a scenario: :func:`reference_cell` around the true arm's pose at the
    scenario's start configuration (the plant keeps Table 5.1's DH parameters, whatever
    the controller believes), the slide along ``scenario.slide.direction``. The one
    place that builds it from a scenario: the station, the control diagram, the loop
    model and the speed limits all take it from here."""
    return reference_cell(forward_kinematics(scenario.q_start, AMTEC_R7), scenario.slide.direction)
