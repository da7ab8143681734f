"""The calibration over noise seeds (issue 18): the IKP + OKP + 3-D check at the default
noise for seeds F..F+N-1 (one run each), and two runs without noise: the ideal camera with
k2 fitted (every parameter to 0.1 %) and the default light model without its Gaussian
noise and A/D (the procedure's deterministic bias). Writes ``results/<name>.json`` (after
every seed, so that a stopped run keeps what it did) and ``results/<name>.md``.

    PYTHONPATH=. python scripts/calibration_seeds.py [--seeds 20] [--first-seed 0]
        [--antithetic] [--out results] [--name calibration_seeds]
    PYTHONPATH=. python scripts/calibration_seeds.py --combine A.json B.json ... [--name N]

``--first-seed``: further seeds (20, 21, ...) to be combined with earlier ones without
re-running them (a seed's run is deterministic: the same seed gives the same numbers).
``--antithetic``: each seed also with its noise negated (the same draws, opposite sign,
equally likely): a pair's mean cancels what depends linearly on the noise, so the pairs
measure the k1 bias the noise adds of its own (beyond the noise-free run's) with a far
smaller standard error than the seeds' mean. ``--combine``: the rows of earlier outputs
(no seed twice) summarised together, the 20-seed table from seeds 0..19.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from optiguide.camera.calibration.intrinsic import run_intrinsic_calibration
from optiguide.camera.calibration.intrinsic_fit import IKP_PARAMETERS
from optiguide.camera.calibration.measurement import CameraCycles, calibration_camera
from optiguide.camera.calibration.noise import adc_floor, compensation_bias_per_cycle, noise_free
from optiguide.camera.calibration.plan import plan_intrinsic_calibration
from optiguide.camera.calibration.reconstruction import SEED_RECONSTRUCTION_MM
from optiguide.camera.optics import TABLE_6_1
from optiguide.experiments.calibration_run import (
    IKP_RIG_OFFSETS,
    K1_WITHIN_SIGMAS,
    SEED_REPEATABILITY_PERCENT,
    camera_model,
    default_designs,
    run_calibration,
)

JUDGED = ("focal_length", "c_x", "c_y", "t_x", "t_y", "t_z")


def seed_table(seeds, directory: Path, signs=(1,), done=None) -> list[dict]:
    """One run per seed and noise sign; ``done(rows)`` after each."""
    rows = []
    for seed in seeds:
        for sign in signs:
            rows.append(seed_row(seed, sign, directory))
            if done is not None:
                done(rows)
    return rows


def seed_row(seed: int, sign: int, directory: Path) -> dict:
    start = time.perf_counter()
    s = run_calibration(None, directory / f"seed_{seed}_{sign:+d}", noise="default",
                        seed=seed, repeats=1, progress=False, noise_sign=sign)
    row = {"seed": seed, "noise_sign": sign, "wall_time_s": time.perf_counter() - start,
           "cameras": [],
           "reconstruction_max_mm": s["reconstruction"]["calibration_protocol"]["recovered"]["max_abs_mm"],
           "reconstruction_pass": s["reconstruction"]["pass"]}
    for cam in s["cameras"]:
        p = cam["intrinsics"]
        row["cameras"].append({
            "relative_error_percent": {n: p[n]["relative_error_percent"] for n in IKP_PARAMETERS},
            "k1_standard_error_percent": p["k1"]["relative_standard_error_percent"],
            "k1_expected_standard_error_percent": (p["k1"]["expected_standard_error"]
                                                   / p["k1"]["true"] * 100),
            "k1_within_2_sigma": p["k1"]["pass"],
            "pass": {n: p[n]["pass"] for n in IKP_PARAMETERS},
            "X_OK_position_error_mm": cam["extrinsics"]["position_error_norm_mm"],
            "X_OK_rotation_error_deg": cam["extrinsics"]["rotation_error_deg"],
        })
    print(f"seed {seed}{'' if sign == 1 else ' (negated)'}: " + "; ".join(
        f"camera {k + 1} k1 {c['relative_error_percent']['k1']:+.2f} ± "
        f"{c['k1_standard_error_percent']:.2f} %, worst of f/c/t "
        f"{max(abs(c['relative_error_percent'][n]) for n in JUDGED):.3f} %"
        for k, c in enumerate(row["cameras"]))
        + " ; 3-D " + " / ".join(f"{v:.3f}" for v in row["reconstruction_max_mm"])
        + f" mm ({row['wall_time_s']:.1f} s)", flush=True)
    return row


class _WeightedTwinCycles(CameraCycles):
    """The camera without its Gaussian noise and A/D (``twin``), measured as the noisy
    runs are but deterministically: each point's covariance (the fit's weights) is the
    one the light model predicts for the real camera ``real`` and the cycles spent
    (noise.chip_covariance_per_cycle, what a noisy run's scatter estimates),
    plus its A/D floor; with ``ratio_bias`` each cycle's compensated point also carries
    the mean that eq. 6.15's division by the noisy S_i - S_0 adds, second order in the
    sum noise (noise.compensation_bias_per_cycle)."""

    def __init__(self, twin, real, ratio_bias: bool):
        super().__init__(twin, np.random.default_rng(0), real)
        self.ratio_bias = ratio_bias
        self.real_floor = adc_floor(real)

    def cycle(self, X_OE):
        result = super().cycle(X_OE)
        if not self.ratio_bias:
            return result
        shift = compensation_bias_per_cycle(result.raw, self.noise_config)
        p = result.corrected
        return dataclasses.replace(result, corrected=p + np.where(np.isfinite(p), shift, 0.0))

    def measure(self, poses, cycles):
        m = super().measure(poses, cycles)
        return dataclasses.replace(m, covariance=m.predicted_covariance
                                   + self.real_floor**2 * np.eye(2))


def deterministic_bias(fit_k2: bool, weighted: bool = False, ratio_bias: bool = False) -> list[dict]:
    """The IKP with the default light model minus its Gaussian noise and A/D: what the
    procedure's estimate converges to (one cycle per orientation says it all, the fit
    unweighted). ``weighted``: the default design's cycles, the points weighted as the
    noisy runs weight them (_WeightedTwinCycles), ``ratio_bias`` with eq. 6.15's
    second-order mean added: the noisy runs' limit to second order in the sum noise."""
    loop_config, _ = camera_model(None, "default")
    real = calibration_camera(loop_config)
    config = noise_free(real)
    design = default_designs("default" if weighted else "ideal", fit_k2)[0]
    out = []
    for k in range(2):
        cycles = (_WeightedTwinCycles(config, real, ratio_bias) if weighted
                  else CameraCycles(config, np.random.default_rng(0)))
        result = run_intrinsic_calibration(cycles, k, IKP_RIG_OFFSETS[k], design)
        truth = np.array([*dataclasses.astuple(TABLE_6_1[k])[:5], *IKP_RIG_OFFSETS[k]])
        errors = (result.parameter_vector() - truth) / np.abs(truth) * 100
        out.append({n: float(e) for n, e in zip(IKP_PARAMETERS, errors)})
    return out


def camera_statistics(rows: list[dict], k: int, noise_free_k1: float) -> dict:
    """Camera k over ``rows``: worst |relative error| of f/c/t, counts within 1.2 %, k1's
    mean error with the standard error of the mean (std / sqrt n), its spread, the mean
    fitted sigma, the count within 2 sigma, and the mean minus the noise-free run's k1
    error (the bias the noise adds of its own; same standard error)."""
    cams = [row["cameras"][k] for row in rows]
    n = len(cams)
    k1 = np.array([c["relative_error_percent"]["k1"] for c in cams])
    sigma = np.array([c["k1_standard_error_percent"] for c in cams])
    standard_error = float(k1.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
    return {
        "camera": k + 1, "runs": n,
        "k1_mean_error_percent": float(k1.mean()),
        "k1_mean_error_standard_error_percent": standard_error,
        "k1_spread_percent": float(k1.std(ddof=1)) if n > 1 else float("nan"),
        "k1_mean_standard_error_percent": float(sigma.mean()),
        "k1_expected_standard_error_percent": float(cams[0]["k1_expected_standard_error_percent"]),
        "k1_within_2_sigma": int(sum(c["k1_within_2_sigma"] for c in cams)),
        "k1_noise_free_error_percent": float(noise_free_k1),
        "k1_mean_minus_noise_free_percent": float(k1.mean() - noise_free_k1),
        "max_abs_relative_error_percent": {
            name: float(max(abs(c["relative_error_percent"][name]) for c in cams)) for name in JUDGED},
        "within_1.2_percent": {
            name: int(sum(abs(c["relative_error_percent"][name]) <= SEED_REPEATABILITY_PERCENT
                          for c in cams)) for name in JUDGED},
        "X_OK_position_error_max_mm": float(max(c["X_OK_position_error_mm"] for c in cams)),
        "X_OK_rotation_error_max_deg": float(max(c["X_OK_rotation_error_deg"] for c in cams)),
    }


def antithetic_statistics(rows: list[dict], k: int, noise_free_k1: float,
                          predicted_k1: float | None = None) -> dict | None:
    """Camera k over the seeds run with both noise signs: the pairs' mean k1 error (an
    unbiased estimate of the noisy runs' mean, -z being as likely as z) with the standard
    error from the spread of the pairs' means, and that minus the noise-free error."""
    by_seed = {}
    for row in rows:
        by_seed.setdefault(row["seed"], {})[row["noise_sign"]] = row["cameras"][k]["relative_error_percent"]["k1"]
    pairs = np.array([(v[1], v[-1]) for _, v in sorted(by_seed.items()) if 1 in v and -1 in v])
    if len(pairs) < 2:
        return None
    means = pairs.mean(axis=1)
    standard_error = float(means.std(ddof=1) / math.sqrt(len(means)))
    return {
        "camera": k + 1, "pairs": len(pairs),
        "k1_pair_mean_error_percent": float(means.mean()),
        "k1_pair_mean_error_standard_error_percent": standard_error,
        "k1_pair_mean_spread_percent": float(means.std(ddof=1)),
        "k1_half_difference_spread_percent": float((0.5 * (pairs[:, 0] - pairs[:, 1])).std(ddof=1)),
        "k1_correlation_of_the_pair": float(np.corrcoef(pairs[:, 0], pairs[:, 1])[0, 1]),
        "k1_noise_free_error_percent": float(noise_free_k1),
        "k1_noise_own_bias_percent": float(means.mean() - noise_free_k1),
        "k1_predicted_percent": predicted_k1,
        "k1_measured_minus_predicted_percent": (None if predicted_k1 is None
                                                else float(means.mean() - predicted_k1)),
    }


def block_statistics(plain: list[dict], size: int = 20) -> list[dict]:
    """The issue's must-show per block of ``size`` consecutive seeds (as drawn, complete
    blocks 0..19, 20..39, ...): per camera k1 within 2 sigma (of size) and its mean error,
    f/c/t all within 1.2 %, and the 3-D check within the seed's."""
    by_seed = {row["seed"]: row for row in plain}
    blocks = []
    for first in range(0, max(by_seed, default=-1) + 1, size):
        rows = [by_seed.get(s) for s in range(first, first + size)]
        if any(row is None for row in rows):
            continue
        block = {"first_seed": first, "cameras": []}
        for k in range(2):
            cams = [row["cameras"][k] for row in rows]
            block["cameras"].append({
                "k1_within_2_sigma": int(sum(c["k1_within_2_sigma"] for c in cams)),
                "k1_mean_error_percent": float(np.mean([c["relative_error_percent"]["k1"] for c in cams])),
                "f_c_t_within_1.2_percent": int(sum(all(abs(c["relative_error_percent"][n])
                                                        <= SEED_REPEATABILITY_PERCENT for n in JUDGED)
                                                    for c in cams)),
                "worst_f_c_t": max(JUDGED, key=lambda n: max(abs(c["relative_error_percent"][n]) for c in cams)),
                "worst_f_c_t_percent": float(max(abs(c["relative_error_percent"][n]) for c in cams for n in JUDGED)),
            })
        block["reconstruction_pass_count"] = int(sum(all(row["reconstruction_pass"]) for row in rows))
        blocks.append(block)
    return blocks


def _reconstruction(rows: list[dict]) -> dict:
    reconstruction = np.array([row["reconstruction_max_mm"] for row in rows])
    return {"reconstruction_max_mm": reconstruction.max(axis=0).tolist(),
            "reconstruction_pass_count": int(sum(all(row["reconstruction_pass"]) for row in rows))}


def summarise(rows: list[dict], bias: dict) -> dict:
    """The issue's 20-seed table (seeds 0..19, noise as drawn), all seeds as drawn, all
    runs (the negated ones too) and the antithetic pairs."""
    noise_free_k1 = [e["k1"] for e in bias["held"]]
    plain = sorted((row for row in rows if row["noise_sign"] == 1), key=lambda row: row["seed"])
    first_20 = [row for row in plain if row["seed"] < 20]
    groups = {"seeds_0_19": first_20 if len(first_20) == 20 else [],
              "seeds_as_drawn": plain, "all_runs": rows}
    summary = {"seeds": sorted({row["seed"] for row in plain}),
               "negated_seeds": sorted({row["seed"] for row in rows if row["noise_sign"] == -1})}
    for name, group in groups.items():
        if len(group) < 2:
            summary[name] = None
            continue
        summary[name] = {"runs": len(group),
                         "cameras": [camera_statistics(group, k, noise_free_k1[k]) for k in range(2)],
                         **_reconstruction(group)}
    predicted = ([e["k1"] for e in bias["held_weighted_ratio_bias"]]
                 if "held_weighted_ratio_bias" in bias else [None, None])
    summary["blocks_of_20"] = block_statistics(plain)
    antithetic = [antithetic_statistics(rows, k, noise_free_k1[k], predicted[k]) for k in range(2)]
    summary["antithetic"] = None if antithetic[0] is None else antithetic
    return summary


def _seed_range(seeds: list[int]) -> str:
    if not seeds:
        return "none"
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}..{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


def markdown(summary: dict, rows: list[dict], bias: dict, ideal: list[dict], commands) -> str:
    lines = ["# Calibration over noise seeds (issue 18)", "",
             "Commands: " + "; ".join(f"`{c}`" for c in commands) + ". IKP + OKP + 3-D check at "
             "the default noise, one run per seed (the default designs; k2 held at 0); seeds "
             f"{_seed_range(summary['seeds'])}, negated (antithetic twins) "
             f"{_seed_range(summary['negated_seeds'])}.", ""]
    table_20 = summary["seeds_0_19"]
    if table_20 is not None:
        n = table_20["runs"]
        lines += ["## Seeds 0..19 (the issue's table)", "",
                  "| Camera | max abs. rel. error % f / c_x / c_y / t_x / t_y / t_z | within 1.2 % (of "
                  f"{n}) | k1 mean error ± s.e. of the mean % | k1 spread (std) % | k1 mean σ (fit) % "
                  f"| k1 σ planned % | k1 within {K1_WITHIN_SIGMAS:g}σ |",
                  "|---|---|---|---|---|---|---|---|"]
        for cam in table_20["cameras"]:
            worst = cam["max_abs_relative_error_percent"]
            within = cam["within_1.2_percent"]
            lines.append(
                f"| {cam['camera']} | " + " / ".join(f"{worst[k]:.3f}" for k in JUDGED)
                + " | " + " / ".join(str(within[k]) for k in JUDGED)
                + f" | {cam['k1_mean_error_percent']:+.2f} ± {cam['k1_mean_error_standard_error_percent']:.2f}"
                f" | {cam['k1_spread_percent']:.2f} | {cam['k1_mean_standard_error_percent']:.2f} "
                f"| {cam['k1_expected_standard_error_percent']:.2f} | {cam['k1_within_2_sigma']} of {n} |")
        rec = table_20["reconstruction_max_mm"]
        lines += ["", f"3-D reconstruction, max |error| over seeds 0..19: {rec[0]:.3f} / {rec[1]:.3f} / "
                  f"{rec[2]:.3f} mm in X / Y / Z (seed: {' / '.join(str(v) for v in SEED_RECONSTRUCTION_MM)});"
                  f" within the seed's in {table_20['reconstruction_pass_count']} of {n} runs.", ""]
    lines += ["## All runs", "",
              "| Camera | runs | k1 mean error ± s.e. % | k1 spread % | mean − noise-free ± s.e. % "
              f"| k1 within {K1_WITHIN_SIGMAS:g}σ | max abs. rel. error % f / c_x / c_y / t_x / t_y / t_z "
              "| within 1.2 % (all six) |", "|---|---|---|---|---|---|---|---|"]
    for label in ("seeds_as_drawn", "all_runs"):
        group = summary[label]
        if group is None:
            continue
        for cam in group["cameras"]:
            worst = cam["max_abs_relative_error_percent"]
            lines.append(
                f"| {cam['camera']} | {cam['runs']} ({'seeds as drawn' if label == 'seeds_as_drawn' else 'with the negated'})"
                f" | {cam['k1_mean_error_percent']:+.3f} ± {cam['k1_mean_error_standard_error_percent']:.3f}"
                f" | {cam['k1_spread_percent']:.2f}"
                f" | {cam['k1_mean_minus_noise_free_percent']:+.3f} ± {cam['k1_mean_error_standard_error_percent']:.3f}"
                f" | {cam['k1_within_2_sigma']} of {cam['runs']} | "
                + " / ".join(f"{worst[k]:.3f}" for k in JUDGED)
                + f" | {min(cam['within_1.2_percent'].values())} of {cam['runs']} |")
    group = summary["all_runs"]
    if group is not None:
        rec = group["reconstruction_max_mm"]
        lines += ["", f"3-D reconstruction, max |error| over all {group['runs']} runs: {rec[0]:.3f} / "
                  f"{rec[1]:.3f} / {rec[2]:.3f} mm; within the seed's in "
                  f"{group['reconstruction_pass_count']} of {group['runs']}."]
    blocks = summary.get("blocks_of_20") or []
    if blocks:
        lines += ["", "The must-show per block of 20 seeds (as drawn), camera 1 / 2:", "",
                  "| seeds | k1 within 2σ (of 20) | k1 mean error % | f/c/t all within 1.2 % (of 20) "
                  "| worst of f/c/t % | 3-D within the seed's (of 20) |", "|---|---|---|---|---|---|"]
        for b in blocks:
            c = b["cameras"]
            lines.append(
                f"| {b['first_seed']}..{b['first_seed'] + 19} | "
                + " / ".join(str(x["k1_within_2_sigma"]) for x in c) + " | "
                + " / ".join(f"{x['k1_mean_error_percent']:+.2f}" for x in c) + " | "
                + " / ".join(str(x["f_c_t_within_1.2_percent"]) for x in c) + " | "
                + " / ".join(f"{x['worst_f_c_t_percent']:.3f} ({x['worst_f_c_t']})" for x in c)
                + f" | {b['reconstruction_pass_count']} |")
        good = [sum(b["cameras"][k]["k1_within_2_sigma"] >= 19 for b in blocks) for k in range(2)]
        lines += ["", f"Blocks with k1 within 2σ on ≥ 19 of 20: {good[0]} / {good[1]} of {len(blocks)} "
                  "(camera 1 / 2)."]
    if summary["antithetic"] is not None:
        lines += ["", "Antithetic pairs (each seed and its negated twin; the pair's mean cancels "
                  "what is linear in the noise):", "",
                  "| Camera | pairs | k1 pair-mean error ± s.e. % | pair-mean spread % | half-difference "
                  "spread % | correlation in a pair | noise-free % | noise's own bias ± s.e. % "
                  "| predicted (weighted, + eq. 6.15 2nd order) % | measured − predicted % |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for a in summary["antithetic"]:
            predicted = a.get("k1_predicted_percent")
            lines.append(
                f"| {a['camera']} | {a['pairs']} | {a['k1_pair_mean_error_percent']:+.3f} ± "
                f"{a['k1_pair_mean_error_standard_error_percent']:.3f} | {a['k1_pair_mean_spread_percent']:.3f} "
                f"| {a['k1_half_difference_spread_percent']:.2f} | {a['k1_correlation_of_the_pair']:+.3f} "
                f"| {a['k1_noise_free_error_percent']:+.3f} | {a['k1_noise_own_bias_percent']:+.3f} ± "
                f"{a['k1_pair_mean_error_standard_error_percent']:.3f} | "
                + ("–" if predicted is None else f"{predicted:+.3f}") + " | "
                + ("–" if predicted is None else f"{a['k1_measured_minus_predicted_percent']:+.3f}") + " |")
    lines += ["", "Without noise (k1 error %, camera 1 / 2): "]
    for label, key in (("default light model minus its noise and A/D, k2 held at 0", "held"),
                       ("same, k2 fitted", "fitted"),
                       ("held at 0, the default design's cycles, the points weighted as the noisy "
                        "runs weight them (the predicted covariances)", "held_weighted"),
                       ("same, each cycle's point with eq. 6.15's second-order mean in the sum "
                        "noise added", "held_weighted_ratio_bias")):
        if key not in bias:
            continue
        lines.append(f"- {label}: " + "; ".join(
            " ".join(f"{name} {e[name]:+.3f}" for name in IKP_PARAMETERS if name != "k2"
                     or key == "fitted") for e in bias[key]))
    lines.append("- ideal camera, k2 fitted: max |relative error| over all parameters "
                 + " / ".join(f"{max(abs(v) for v in e.values()):.2e} %" for e in ideal))
    lines += ["", "Seeds 0..19 as drawn (every run in the JSON):", "",
              "| seed | cam 1 k1 % | cam 1 σ % | cam 2 k1 % | cam 2 σ % | worst f/c/t % | 3-D X / Y / Z mm |",
              "|---|---|---|---|---|---|---|"]
    for row in sorted(rows, key=lambda row: (row["seed"], -row["noise_sign"])):
        if row["seed"] >= 20 or row["noise_sign"] != 1:
            continue
        c1, c2 = row["cameras"]
        worst = max(abs(c["relative_error_percent"][n]) for c in row["cameras"] for n in JUDGED)
        lines.append(f"| {row['seed']} | {c1['relative_error_percent']['k1']:+.2f} | "
                     f"{c1['k1_standard_error_percent']:.2f} | {c2['relative_error_percent']['k1']:+.2f} | "
                     f"{c2['k1_standard_error_percent']:.2f} | {worst:.3f} | "
                     + " / ".join(f"{v:.3f}" for v in row["reconstruction_max_mm"]) + " |")
    return "\n".join(lines) + "\n"


def noise_free_runs(directory: Path) -> tuple[dict, list[dict]]:
    ideal_summary = run_calibration(None, directory / "ideal", noise="ideal", fit_k2=True,
                                    repeats=1, progress=False)
    ideal = [{n: p["relative_error_percent"] for n, p in cam["intrinsics"].items()}
             for cam in ideal_summary["cameras"]]
    bias = {"held": deterministic_bias(False), "fitted": deterministic_bias(True),
            "held_weighted": deterministic_bias(False, weighted=True),
            "held_weighted_ratio_bias": deterministic_bias(False, weighted=True, ratio_bias=True)}
    return bias, ideal


def _trajectory_targets(corner: float, edge: float, inner: float) -> tuple:
    return ((corner, corner), (-corner, corner), (-corner, -corner), (corner, -corner),
            (edge, 0.0), (-edge, 0.0), (0.0, edge), (0.0, -edge),
            (inner, inner), (-inner, -inner), (inner, -inner), (-inner, inner))


# Variants of the default IKP trajectory for --design-study: (label, design changes).
DESIGN_VARIANTS = (
    ("default (corners, edges 0.75; inner 0.45; distances 1, 1.5; 400 cycles)", {}),
    *((f"corners and edges at {c}", {"trajectory_chip_points": _trajectory_targets(c, c, 0.45)})
      for c in (0.55, 0.65, 0.85)),
    ("corners 0.65, edges 0.85", {"trajectory_chip_points": _trajectory_targets(0.65, 0.85, 0.45)}),
    ("corners 0.75, edges 0.60", {"trajectory_chip_points": _trajectory_targets(0.75, 0.60, 0.45)}),
    ("inner points at 0.30", {"trajectory_chip_points": _trajectory_targets(0.75, 0.75, 0.30)}),
    ("distances 1, 2", {"trajectory_distance_factors": (1.0, 2.0)}),
    ("distances 1, 1.5, 2 at 267 cycles (same total)",
     {"trajectory_distance_factors": (1.0, 1.5, 2.0), "trajectory_cycles_per_point": 267}),
    ("sum signal 9.5 V", {"trajectory_sum_volts": 9.5}),
    ("corners and edges at 0.65, 800 cycles",
     {"trajectory_chip_points": _trajectory_targets(0.65, 0.65, 0.45), "trajectory_cycles_per_point": 800}),
)


def design_study() -> str:
    """The plan (Fisher information of the design on the camera's noise-free twin) for
    variants of the IKP trajectory: expected sigma(k1) and the bias of holding k2 at 0
    (linearised, with each camera's true k2 from Table 6.1), camera 1 / 2."""
    loop_config, _ = camera_model(None, "default")
    config = calibration_camera(loop_config)
    base = default_designs("default")[0]
    lines = ["| IKP trajectory | σ(k1) planned % | hold-k2 bias planned % | bias × σ %² |",
             "|---|---|---|---|"]
    for label, changes in DESIGN_VARIANTS:
        cells = []
        for k in range(2):
            design = dataclasses.replace(base, k2_assumed=TABLE_6_1[k].k2, **changes)
            plan = plan_intrinsic_calibration(config, k, IKP_RIG_OFFSETS[k], design,
                                              trajectory_cycles=(design.trajectory_cycles_per_point,))
            truth = TABLE_6_1[k].k1
            cells.append((plan.expected.standard_errors[3] / truth * 100,
                          plan.expected.k2_fixed_bias[3] / truth * 100))
        lines.append(f"| {label} | " + " / ".join(f"{s:.2f}" for s, _ in cells) + " | "
                     + " / ".join(f"{b:+.3f}" for _, b in cells) + " | "
                     + " / ".join(f"{s * b:.2f}" for s, b in cells) + " |")
    return "\n".join(lines) + "\n"


def _key(row: dict) -> tuple[int, int]:
    return row["seed"], row["noise_sign"]


def merge_rows(files) -> tuple[list[dict], list[str], int]:
    """The rows of earlier outputs, each (seed, sign) once; a run found in two files must
    agree (the runs are deterministic) to 1e-9 % in every relative error. Returns the
    rows, the files' commands and how many runs were found twice (and agreed)."""
    rows, commands, repeated = {}, [], 0
    for name in files:
        payload = json.loads(Path(name).read_text())
        commands += payload.get("commands", [payload.get("command", str(name))])
        for row in payload["rows"]:
            row.setdefault("noise_sign", 1)
            if _key(row) in rows:
                old = rows[_key(row)]
                for a, b in zip(old["cameras"], row["cameras"]):
                    for n in IKP_PARAMETERS:
                        if abs(a["relative_error_percent"][n] - b["relative_error_percent"][n]) > 1e-9:
                            raise SystemExit(f"seed {row['seed']} (sign {row['noise_sign']:+d}) differs "
                                             f"between the files in {n}: not the same code or design")
                repeated += 1
                continue
            rows[_key(row)] = row
    return sorted(rows.values(), key=_key), commands, repeated


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="how many seeds (default 20)")
    parser.add_argument("--first-seed", type=int, default=0, help="the first seed (default 0)")
    parser.add_argument("--antithetic", action="store_true",
                        help="each seed also with its noise negated")
    parser.add_argument("--combine", nargs="+", metavar="JSON",
                        help="summarise the rows of earlier outputs instead of running seeds")
    parser.add_argument("--out", default="results")
    parser.add_argument("--name", default="calibration_seeds", help="output file stem")
    parser.add_argument("--design-study", action="store_true",
                        help="only print the plan's sigma(k1) and hold-k2 bias for variants of "
                             "the IKP trajectory (seconds)")
    arguments = parser.parse_args()
    if arguments.design_study:
        print(design_study(), end="")
        return
    out = Path(arguments.out)
    out.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out / f"{arguments.name}.json", out / f"{arguments.name}.md"
    with tempfile.TemporaryDirectory() as directory:
        bias, ideal = noise_free_runs(Path(directory))

        def write(rows, commands, extra=None):
            summary = summarise(rows, bias)
            payload = {"commands": commands, "summary": summary,
                       "deterministic_bias_percent": bias,
                       "ideal_camera_relative_error_percent": ideal, **(extra or {}), "rows": rows}
            json_path.write_text(json.dumps(payload, indent=2, allow_nan=True))
            return summary

        if arguments.combine:
            rows, commands, repeated = merge_rows(arguments.combine)
            commands.append("python scripts/calibration_seeds.py --combine " + " ".join(arguments.combine)
                            + (f" --name {arguments.name}" if arguments.name != "calibration_seeds" else ""))
            print(f"combined {len(rows)} runs from {len(arguments.combine)} files "
                  f"({repeated} found twice, identical)")
            summary = write(rows, commands, {"combined_from": arguments.combine,
                                             "runs_found_twice_identical": repeated})
        else:
            command = (f"python scripts/calibration_seeds.py --seeds {arguments.seeds}"
                       + (f" --first-seed {arguments.first_seed}" if arguments.first_seed else "")
                       + (" --antithetic" if arguments.antithetic else "")
                       + (f" --name {arguments.name}" if arguments.name != "calibration_seeds" else ""))
            commands = [command]
            seeds = range(arguments.first_seed, arguments.first_seed + arguments.seeds)
            rows = seed_table(seeds, Path(directory), (1, -1) if arguments.antithetic else (1,),
                              lambda rows: write(rows, commands))
            summary = write(rows, commands)
    text = markdown(summary, rows, bias, ideal, commands)
    md_path.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
