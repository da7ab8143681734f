"""The camera's own noise on the pose it delivers, per camera cycle: what excites the
loop when the object rests (the verdict's rule 6 compares the oscillation at rest with
what this noise can drive through the loop's identified dynamics)."""

from __future__ import annotations

import numpy as np

from optiguide.camera.stereo_camera import NUM_CAMERAS, NUM_SLOTS, accumulate_samples, process_cycle
from optiguide.kinematics import pose_difference, pose_vector

# Cycles of the estimate (20 s of camera): the standard deviation to ~5 %.
NOISE_CYCLES = 200


def camera_pose_noise(config, X_OE: np.ndarray, cycles: int = NOISE_CYCLES, seed: int = 12345) -> np.ndarray:
    """Standard deviation (6) of the camera's per-cycle X_OE about its noise-free value,
    the EE still at X_OE: x, y, z in mm and alpha, beta, gamma in deg (the tracking
    error's units). Zero for a noise-free camera."""
    X_OE = np.asarray(X_OE, dtype=float)
    per_cycle = config.samples_per_cycle
    poses = np.repeat(X_OE[None], per_cycle, axis=0)

    def estimate(cycle: int, noise: np.ndarray):
        sums, counts, times = np.zeros((NUM_CAMERAS, NUM_SLOTS, 3)), np.zeros(NUM_SLOTS), np.zeros(NUM_SLOTS)
        accumulate_samples(cycle * per_cycle, poses, noise, config, sums, counts, times)
        result = process_cycle(sums / counts[None, :, None], config)
        return None if not result.valid else pose_vector(result.X_OE)

    reference = estimate(1, np.zeros((per_cycle, NUM_CAMERAS, 3)))
    if reference is None:
        raise ValueError("the camera does not see the diodes at this pose: no noise level")
    rng = np.random.default_rng(seed)
    errors = []
    for cycle in range(1, cycles + 1):
        seen = estimate(cycle, rng.standard_normal((per_cycle, NUM_CAMERAS, 3)))
        if seen is not None:
            errors.append(pose_difference(seen, reference))
    errors = np.array(errors)
    scale = np.r_[np.full(3, 1e3), np.full(3, 180.0 / np.pi)]
    return errors.std(axis=0) * scale
