"""The camera's own noise on the pose it delivers, per camera cycle (time multiplexing)
or per A/D sample (colour): what excites the loop when the object rests (the verdict's
rule 6 compares the oscillation at rest with what this noise can drive through the
loop's identified dynamics)."""

from __future__ import annotations

import numpy as np

from optiguide.camera.colour_camera import background_estimate, process_colour_sample
from optiguide.camera.cycle_processing import process_cycle
from optiguide.camera.light_model import accumulate_samples, colour_sample
from optiguide.camera.multiplexing import NUM_DIODES, NUM_SLOTS
from optiguide.camera.parameters import NUM_CAMERAS
from optiguide.kinematics import pose_difference, pose_vector

# Cycles of the estimate (20 s of camera): the standard deviation to ~5 %.
NOISE_CYCLES = 200


def camera_pose_noise(config, X_OE: np.ndarray, cycles: int = NOISE_CYCLES, seed: int = 12345) -> np.ndarray:
    """Standard deviation (6) of the camera's per-cycle X_OE about its noise-free value,
    the EE still at X_OE: x, y, z in mm and alpha, beta, gamma in deg (the tracking
    error's units). Zero for a noise-free camera. For the colour camera
    (``config.multiplexing.colour``) per lit A/D sample instead: :func:`colour_pose_noise`."""
    if config.multiplexing.colour:
        return colour_pose_noise(config, X_OE, samples=cycles, seed=seed)
    X_OE = np.asarray(X_OE, dtype=float)
    per_cycle = config.multiplexing.samples_per_cycle

    def estimate(cycle: int, noise: np.ndarray):
        result = process_cycle(cycle_slot_means(config, X_OE, cycle, noise), config)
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


def cycle_slot_means(config, X_OE: np.ndarray, cycle: int, noise: np.ndarray) -> np.ndarray:
    """The time-multiplexed camera's slot means (2, 5, 3) of cycle ``cycle``, the EE still
    at X_OE, with the standard-normal draws ``noise`` (samples per cycle, 2, 3)."""
    per_cycle = config.multiplexing.samples_per_cycle
    poses = np.repeat(np.asarray(X_OE, dtype=float)[None], per_cycle, axis=0)
    sums, counts, times = np.zeros((NUM_CAMERAS, NUM_SLOTS, 3)), np.zeros(NUM_SLOTS), np.zeros(NUM_SLOTS)
    accumulate_samples(cycle * per_cycle, poses, noise, config, sums, counts, times)
    return sums / counts[None, :, None]


def colour_pose_noise(config, X_OE: np.ndarray, samples: int = NOISE_CYCLES, seed: int = 12345) -> np.ndarray:
    """Standard deviation (6; mm and deg) of the colour camera's per-sample X_OE about its
    noise-free value, the EE still at X_OE: each of ``samples`` lit samples compensated
    against its own background estimate from ``config.background_samples`` noisy dark
    samples (as the camera forms it), so that the background estimate's share of the
    noise is in it."""
    X_OE = np.asarray(X_OE, dtype=float)
    per_cycle = config.multiplexing.samples_per_cycle
    lit = config.multiplexing.dark_samples  # the first lit sample of a cycle

    def estimate(index: int, noise, reference_background) -> np.ndarray | None:
        result = process_colour_sample(colour_sample(index, X_OE, config, noise), reference_background, config)
        return None if not result.valid else pose_vector(result.X_OE)

    first = first_full_background_cycle(config)
    reference = estimate(first * per_cycle + lit, np.zeros((NUM_CAMERAS, NUM_DIODES, 3)),
                         colour_background(config, X_OE, first, None))
    if reference is None:
        raise ValueError("the camera does not see the diodes at this pose: no noise level")
    rng = np.random.default_rng(seed)
    errors = []
    for n in range(first, first + samples):
        seen = estimate(n * per_cycle + lit, rng.standard_normal((NUM_CAMERAS, NUM_DIODES, 3)),
                        colour_background(config, X_OE, n, rng))
        if seen is not None:
            errors.append(pose_difference(seen, reference))
    errors = np.array(errors)
    scale = np.r_[np.full(3, 1e3), np.full(3, 180.0 / np.pi)]
    return errors.std(axis=0) * scale


def first_full_background_cycle(config) -> int:
    """The first cycle of the colour camera with a full background window behind it."""
    schedule = config.multiplexing
    dark = sum(1 for i in range(schedule.samples_per_cycle) if schedule.measures_background(i))
    return -(-config.background_samples // dark)


def colour_background(config, X_OE: np.ndarray, cycle: int, rng) -> np.ndarray:
    """The colour camera's background estimate for the lit samples of ``cycle``, the EE
    still at X_OE: the settled dark samples of the cycles up to and including ``cycle``
    (a lit sample comes after its own cycle's dark interval), newest last, as the
    camera's window holds them; each with its own noise draw from ``rng`` (None:
    noise-free)."""
    schedule = config.multiplexing
    per_cycle = schedule.samples_per_cycle
    dark = [i for i in range(per_cycle) if schedule.measures_background(i)]
    draws = []
    cycles_back = first_full_background_cycle(config)  # the cycles the window reaches back over
    for k in range(config.background_samples):
        index = (cycle - cycles_back + 1 + k // len(dark)) * per_cycle + dark[k % len(dark)]
        noise = np.zeros((NUM_CAMERAS, NUM_DIODES, 3)) if rng is None else rng.standard_normal(
            (NUM_CAMERAS, NUM_DIODES, 3))
        draws.append(colour_sample(index, X_OE, config, noise))
    return background_estimate(np.array(draws))
