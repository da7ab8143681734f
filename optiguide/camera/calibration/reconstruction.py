"""The 3-D reconstruction check (end of seed §6.3.1): the diode placed at known positions
around its set place, measured as the calibration measures (:mod:`.measurement`) and
triangulated (eq. 6.63-6.65) with a set of camera parameters, recovered or true; the
errors against the true positions say how well the calibration serves the loop. Also
the check's test volume and the seed's result it is compared with. Pure numpy.
"""

from __future__ import annotations

import numpy as np

from optiguide.camera.calibration.measurement import (
    CALIBRATION_DIODE,
    CameraCycles,
    measure_diode_at,
)
from optiguide.camera.pose_estimation import triangulate

# The seed's 3-D reconstruction errors, max |error| in X, Y, Z [mm] (end of §6.3.1).
SEED_RECONSTRUCTION_MM = (0.11, 0.13, 0.21)
# The 3-D check: points, half edges of the test box around the diode's set position
# (x, y, z in O) [m], and its seed (fixed, so all noise seeds test the same points).
CHECK_POINTS = 20
# Cycles per position of the 3-D check (at the default noise). **Decision** (issue 18):
# 40; the calibration camera's 10 ms settling leaves 1.26x the noise per cycle of the
# loop's, and with 20 the check's own noise (true parameters) reached 0.071 mm in X.
CHECK_CYCLES_PER_POINT = 40
CHECK_HALF_EXTENT = (0.020, 0.020, 0.015)
CHECK_POSITIONS_SEED = 12345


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
