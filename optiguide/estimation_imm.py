"""Two motion models for the object-motion filter, mixed by their evidence: an
interacting multiple model (IMM) estimator (Blom & Bar-Shalom 1988; Bar-Shalom, Li &
Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, §11.6) over
the error-state filter of :mod:`optiguide.estimation`. Pure numpy.

Why (issue 14, docs/tracking.md "At rest, the estimator's noise"): one white-acceleration
density cannot serve both the slide's accelerations, which need q ~ 0.003 m^2/s^3 for a
small lag, and the rests and constant-speed stretches, where the constant-velocity
model is exact and a small q averages the camera's noise over seconds. Measured with the
100 ms camera at rest (``stationary_no_deadband``, feed-forward, per_diode, Vel/Acc
100 %, camera seed 0), last-second RMS: q = 0.003 0.944 mm, 3e-4 0.507 mm, 3e-5
0.466 mm (the issue's bound is 0.5 mm).

The two models are the constant-velocity filter with the scenario's q (model 1,
"manoeuvre") and with ``rest_acceleration_noise`` (model 0, "steady"); both see the
same measurements. Once per camera cycle:

1. *Mixing.* With the Markov switch matrix Pi (``switch_probability`` per cycle either
   way), c_j = sum_i Pi_ij mu_i and mu_{i|j} = Pi_ij mu_i / c_j; each model starts the
   cycle from the mixture of both estimates with the weights mu_{.|j}, moment-matched
   on SE(3): the differences d_i = x_i (-) x_j in model j's error coordinates (dp,
   dtheta with R_i = Exp(dtheta) R_j, dv, domega), their weighted mean d, the estimate
   x_j (+) d and the covariance sum_i mu_{i|j} (P_i + (d_i - d)(d_i - d)^T) (the
   tangent spaces taken as one: the two estimates differ by far less than a radian).
2. *Filtering.* Each model runs the cycle's sequential single-diode updates
   (:func:`optiguide.estimation.update_cycle`, its gate and re-acquisition per model)
   and sums the innovations' log-likelihoods.
3. *Model probabilities.* mu_j proportional to c_j times the cycle's likelihood of model j.
4. *Output.* The moment-matched mixture of the two estimates with weights mu.

With the per-slot updates (``visual.feedforward.updates: slot``) the steps run once per
diode slot, on that diode alone, with the fourth root of the cycle's switch matrix
(``ImmConfig.switch_matrix(4)``). The
constant-acceleration model and the colour camera's per-sample updates are not covered
(the scenario refuses them with ``noise_adaptation: imm``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from optiguide.estimation import (REACQUIRE_AFTER_GATED_CYCLES, ObjectMotionFilterConfig, ObjectMotionState,
                                  UpdateCounts, so3_exp, state_size, update_cycle)
from optiguide.kinematics import rotation_vector

NUM_MODELS = 2


@dataclass(frozen=True)
class ImmConfig:
    """The steady model's white-acceleration density [m^2/s^3] (the manoeuvre model's
    is the filter's ``acceleration_noise``) and the probability per camera cycle that
    the object switches from one model to the other.

    **Decision** (2026-12-16, the runs of docs/tracking.md): 3e-5 from the single
    filter's q at rest (above); the steady model's angular density 1e-6 (at first the
    manoeuvre model's 1e-4: camera seed 1 then held 0.517 mm / 0.327 deg at rest, with
    1e-6 0.479 mm / 0.182 deg); switch probability 0.05 (0.1 changed Exp. 1's
    constant-speed max by 0.1 mm)."""

    rest_acceleration_noise: float = 3e-5
    switch_probability: float = 0.05
    # The steady model's angular white-acceleration density [rad^2/s^3] (the manoeuvre
    # model's is the filter's angular_acceleration_noise).
    rest_angular_acceleration_noise: float = 1e-6

    def __post_init__(self):
        for name in ("rest_acceleration_noise", "rest_angular_acceleration_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"IMM: {name} must be finite and > 0, got {value}")
        if not (math.isfinite(self.switch_probability) and 0.0 < self.switch_probability < 0.5):
            raise ValueError(f"IMM: switch_probability must lie in (0, 0.5), got {self.switch_probability}")

    def switch_matrix(self, frames_per_cycle: int = 1) -> np.ndarray:
        """Pi_ij: the probability of model j in a frame after model i in the one before.
        A frame is a camera cycle, or (``frames_per_cycle`` n > 1, the per-slot updates:
        one frame per diode slot) the n-th root of the cycle's matrix, so that n frames
        switch as one cycle does: the symmetric chain's n-step switch probability is
        (1 - (1 - 2 p_f)^n) / 2, hence p_f = (1 - (1 - 2 p)^(1 / n)) / 2."""
        p = 0.5 * (1.0 - (1.0 - 2.0 * self.switch_probability) ** (1.0 / frames_per_cycle))
        return np.array([[1.0 - p, p], [p, 1.0 - p]])


def model_configs(config: ObjectMotionFilterConfig, imm: ImmConfig) -> tuple[ObjectMotionFilterConfig, ...]:
    """The two models' filter configurations: (steady, manoeuvre)."""
    if config.motion_model != "constant_velocity":
        raise ValueError(f"IMM: the models are constant-velocity ones, got motion_model {config.motion_model!r}")
    steady = dataclasses.replace(config, acceleration_noise=imm.rest_acceleration_noise,
                                 angular_acceleration_noise=imm.rest_angular_acceleration_noise)
    return steady, config


def difference(a: ObjectMotionState, b: ObjectMotionState) -> np.ndarray:
    """a (-) b in b's error coordinates (dp, dtheta, dv, domega): a = b (+) the result."""
    return np.concatenate([a.p - b.p, rotation_vector(a.R @ b.R.T), a.v - b.v, a.w - b.w])


def mixture(states, weights, reference: ObjectMotionState) -> ObjectMotionState:
    """The moment-matched mixture of ``states`` (all at one time) with ``weights``
    (summing to 1), in ``reference``'s error coordinates."""
    weights = np.asarray(weights, dtype=float)
    for state in states:
        if abs(state.time - reference.time) > 1e-9:
            raise ValueError(f"IMM: the models' estimates are at different times ({state.time}, {reference.time})")
    deltas = np.array([difference(state, reference) for state in states])
    mean = weights @ deltas
    P = np.zeros_like(reference.P)
    for weight, state, delta in zip(weights, states, deltas):
        spread = delta - mean
        P += weight * (state.P + np.outer(spread, spread))
    return ObjectMotionState(reference.time, reference.p + mean[0:3], so3_exp(mean[3:6]) @ reference.R,
                             reference.v + mean[6:9], reference.w + mean[9:12], 0.5 * (P + P.T), reference.a.copy())


@dataclass
class ImmState:
    """The two models' estimates (steady, manoeuvre) and their probabilities."""

    models: list
    probabilities: np.ndarray

    @staticmethod
    def initial(state: ObjectMotionState, probabilities=(0.5, 0.5)) -> "ImmState":
        return ImmState([dataclasses.replace(state, P=state.P.copy()) for _ in range(NUM_MODELS)],
                        np.asarray(probabilities, dtype=float).copy())

    def combined(self) -> ObjectMotionState:
        """The output estimate: the mixture with weights mu, in the more probable model's
        coordinates."""
        return mixture(self.models, self.probabilities, self.models[int(np.argmax(self.probabilities))])

    def pack(self) -> np.ndarray:
        return np.concatenate([*(model.pack() for model in self.models), self.probabilities])

    @staticmethod
    def unpack(vector) -> "ImmState":
        x = np.asarray(vector, dtype=float)
        size = state_size("constant_velocity")
        if x.shape != (NUM_MODELS * size + NUM_MODELS,):
            raise ValueError(f"a packed IMM state has {NUM_MODELS * size + NUM_MODELS} entries, got {x.shape}")
        return ImmState([ObjectMotionState.unpack(x[i * size:(i + 1) * size]) for i in range(NUM_MODELS)],
                        x[NUM_MODELS * size:].copy())


def packed_size() -> int:
    return NUM_MODELS * state_size("constant_velocity") + NUM_MODELS


def mixing_weights(probabilities, switch_matrix) -> tuple[np.ndarray, np.ndarray]:
    """(c, W): the models' predicted probabilities c_j = sum_i Pi_ij mu_i and the mixing
    weights W[i, j] = mu_{i|j} = Pi_ij mu_i / c_j (each column sums to 1)."""
    mu, Pi = np.asarray(probabilities, dtype=float), np.asarray(switch_matrix, dtype=float)
    predicted = Pi.T @ mu
    return predicted, Pi * mu[:, None] / predicted[None, :]


def model_probabilities(predicted, log_likelihoods) -> np.ndarray:
    """mu_j proportional to c_j exp(l_j), computed in logs. A model whose likelihood is
    not finite (an innovation covariance that is not positive definite) gets none; if
    neither has one the prediction c stands."""
    log_likelihoods = np.asarray(log_likelihoods, dtype=float)
    log_likelihoods = np.where(np.isfinite(log_likelihoods), log_likelihoods, -np.inf)
    if not np.isfinite(log_likelihoods).any():
        return np.asarray(predicted, dtype=float) / np.sum(predicted)
    log_mu = np.log(predicted) + log_likelihoods
    log_mu -= log_mu.max()
    probabilities = np.exp(log_mu)
    return probabilities / probabilities.sum()


def imm_cycle(imm_state: ImmState, gated_cycles, times, p_OL, p_BL, covariances_O,
              configs, imm: ImmConfig, frames_per_cycle: int = 1) -> tuple[ImmState, UpdateCounts, list]:
    """One camera cycle (the module docstring's steps 1-3). ``gated_cycles``: each
    model's count of fully gated cycles in a row (update_cycle's re-acquisition).
    Returns (the new state, the more probable model's counts, the new gated counts).

    ``frames_per_cycle``: the measurements are one of that many frames of a cycle (the
    per-slot updates: a diode slot each, ``NUM_DIODES``); the switch probability is
    then the frame's (:meth:`ImmConfig.switch_matrix`) and a model re-acquires after
    that many frames in a row gated out entirely (a cycle's worth).

    The evidence: both models see the same diodes, so a diode not seen (or a cycle
    without any) counts for neither and c carries over. A diode outside a model's gate
    counts with d^2 capped at the gate (:func:`~optiguide.estimation.update_diode`):
    when both gate it, the log det S term still favours the model with the smaller
    innovation covariance (the steady one, by ~1.4 per diode on the synthetic data of
    the tests; found in review). A model that gates every diode of a cycle re-runs it
    from the initial spread (update_cycle's re-acquisition) and is scored by that run."""
    predicted, weights = mixing_weights(imm_state.probabilities, imm.switch_matrix(frames_per_cycle))
    results = []
    for j in range(NUM_MODELS):
        start = mixture(imm_state.models, weights[:, j], imm_state.models[j])
        results.append(update_cycle(start, times, p_OL, p_BL, covariances_O, configs[j], int(gated_cycles[j]),
                                    reacquire_after=frames_per_cycle * REACQUIRE_AFTER_GATED_CYCLES))
    probabilities = model_probabilities(predicted, [counts.log_likelihood for _, counts, _ in results])
    new_state = ImmState([state for state, _, _ in results], probabilities)
    return new_state, results[int(np.argmax(probabilities))][1], [gated for _, _, gated in results]


__all__ = ["ImmConfig", "ImmState", "NUM_MODELS", "difference", "imm_cycle", "mixing_weights", "mixture",
           "model_configs", "model_probabilities", "packed_size"]
