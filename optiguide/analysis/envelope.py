"""Window amplitudes of an error component: the envelope check and the decay at rest of
:mod:`optiguide.analysis.verdict` (docs/loop_stability.md §5). Pure numpy."""

from __future__ import annotations

import math

import numpy as np


def window_amplitudes(sequence, cycles_per_window, hop=None):
    """RMS of the linearly detrended signal in windows of ``cycles_per_window`` every
    ``hop`` cycles (default: back to back), aligned so that the last window ends with
    the run (a partial window at the start is dropped)."""
    hop = cycles_per_window if hop is None else hop
    if len(sequence) < cycles_per_window:
        return np.zeros(0)
    starts = np.arange(len(sequence) - cycles_per_window, -1, -hop)[::-1]
    windows = np.stack([sequence[start:start + cycles_per_window] for start in starts])
    steps = np.arange(cycles_per_window, dtype=float)
    steps -= steps.mean()
    means = windows.mean(axis=1, keepdims=True)
    slopes = (windows - means) @ steps / np.dot(steps, steps)
    residuals = windows - means - slopes[:, None] * steps[None, :]
    return np.sqrt(np.mean(residuals**2, axis=1))


def rest_decay(sequence, cycles_per_window, hop):
    """(decay factor per cycle, last window's amplitude) of an oscillation at rest: the
    amplitudes (RMS of the linearly detrended signal) of windows of ``cycles_per_window``
    every ``hop`` cycles, aligned to the end; without the first window, the log-linear
    fit of the others (or, with two windows, their ratio). (0, 0) when too short."""
    if len(sequence) < cycles_per_window + hop:
        return 0.0, 0.0
    amplitudes = window_amplitudes(sequence, cycles_per_window, hop)
    last = float(amplitudes[-1])
    if last <= 0.0:
        return 0.0, 0.0
    used = amplitudes[1:] if len(amplitudes) >= 3 else amplitudes
    if np.any(used <= 0.0):
        return 0.0, last
    centres = hop * np.arange(len(used), dtype=float)
    slope = np.polyfit(centres, np.log(used), 1)[0]  # per cycle
    return float(math.exp(slope)), last


def envelope(amplitudes, window_s):
    """(ratio of the last window to the median of the earlier ones, growth rate [1/s])."""
    if len(amplitudes) < 2:
        return math.nan, math.nan
    earlier = float(np.median(amplitudes[:-1]))
    last = float(amplitudes[-1])
    if earlier > 0:
        ratio = last / earlier
    else:
        ratio = math.inf if last > 0 else 1.0
    positive = amplitudes > 0
    if positive.sum() < 2:
        return ratio, 0.0
    centres = window_s * np.arange(len(amplitudes))[positive]
    slope = np.polyfit(centres, np.log(amplitudes[positive]), 1)[0]
    return ratio, float(slope)
