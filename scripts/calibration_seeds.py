"""The calibration over noise seeds (issue 18): the IKP + OKP + 3-D check at the default
noise for seeds 0..N-1 (one run each), and two runs without noise: the ideal camera with
k2 fitted (every parameter to 0.1 %) and the default light model without its Gaussian
noise and A/D (the procedure's deterministic bias). Writes
``results/calibration_seeds.json`` and ``results/calibration_seeds.md``.

    PYTHONPATH=. python scripts/calibration_seeds.py [--seeds 20] [--out results]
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

from optiguide.camera.calibration import (
    IKP_PARAMETERS,
    CameraCycles,
    calibration_camera,
    run_intrinsic_calibration,
)
from optiguide.camera.optics import TABLE_6_1
from optiguide.camera.calibration_plan import noise_free
from optiguide.experiments.calibration_run import (
    IKP_RIG_OFFSETS,
    K1_WITHIN_SIGMAS,
    SEED_RECONSTRUCTION_MM,
    SEED_REPEATABILITY_PERCENT,
    camera_model,
    default_designs,
    run_calibration,
)

JUDGED = ("focal_length", "c_x", "c_y", "t_x", "t_y", "t_z")


def seed_table(seeds: int, directory: Path) -> list[dict]:
    rows = []
    for seed in range(seeds):
        start = time.perf_counter()
        s = run_calibration(None, directory / f"seed_{seed}", noise="default", seed=seed,
                            repeats=1, progress=False)
        row = {"seed": seed, "wall_time_s": time.perf_counter() - start, "cameras": [],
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
        rows.append(row)
        print(f"seed {seed}: " + "; ".join(
            f"camera {k + 1} k1 {c['relative_error_percent']['k1']:+.2f} ± "
            f"{c['k1_standard_error_percent']:.2f} %, worst of f/c/t "
            f"{max(abs(c['relative_error_percent'][n]) for n in JUDGED):.3f} %"
            for k, c in enumerate(row["cameras"]))
            + " ; 3-D " + " / ".join(f"{v:.3f}" for v in row["reconstruction_max_mm"])
            + f" mm ({row['wall_time_s']:.1f} s)", flush=True)
    return rows


def deterministic_bias(fit_k2: bool) -> list[dict]:
    """The IKP with the default light model minus its Gaussian noise and A/D: what the
    procedure's estimate converges to (one cycle per orientation says it all)."""
    loop_config, _ = camera_model(None, "default")
    config = noise_free(calibration_camera(loop_config))
    design = dataclasses.replace(default_designs("off", fit_k2)[0])
    out = []
    for k in range(2):
        result = run_intrinsic_calibration(CameraCycles(config, np.random.default_rng(0)), k,
                                           IKP_RIG_OFFSETS[k], design)
        truth = np.array([*dataclasses.astuple(TABLE_6_1[k])[:5], *IKP_RIG_OFFSETS[k]])
        errors = (result.parameter_vector() - truth) / np.abs(truth) * 100
        out.append({n: float(e) for n, e in zip(IKP_PARAMETERS, errors)})
    return out


def summarise(rows: list[dict]) -> dict:
    summary = {"seeds": len(rows), "cameras": []}
    for k in range(2):
        cams = [row["cameras"][k] for row in rows]
        k1 = np.array([c["relative_error_percent"]["k1"] for c in cams])
        sigma = np.array([c["k1_standard_error_percent"] for c in cams])
        worst = {n: float(max(abs(c["relative_error_percent"][n]) for c in cams)) for n in JUDGED}
        within = {n: int(sum(abs(c["relative_error_percent"][n]) <= SEED_REPEATABILITY_PERCENT
                             for c in cams)) for n in JUDGED}
        summary["cameras"].append({
            "camera": k + 1,
            "k1_mean_error_percent": float(k1.mean()),
            "k1_mean_error_standard_error_percent": float(k1.std(ddof=1) / math.sqrt(len(k1))),
            "k1_spread_percent": float(k1.std(ddof=1)),
            "k1_mean_standard_error_percent": float(sigma.mean()),
            "k1_expected_standard_error_percent": float(cams[0]["k1_expected_standard_error_percent"]),
            "k1_within_2_sigma": int(sum(c["k1_within_2_sigma"] for c in cams)),
            "max_abs_relative_error_percent": worst,
            "within_1.2_percent": within,
            "X_OK_position_error_max_mm": float(max(c["X_OK_position_error_mm"] for c in cams)),
            "X_OK_rotation_error_max_deg": float(max(c["X_OK_rotation_error_deg"] for c in cams)),
        })
    reconstruction = np.array([row["reconstruction_max_mm"] for row in rows])
    summary["reconstruction_max_mm"] = reconstruction.max(axis=0).tolist()
    summary["reconstruction_pass_count"] = int(sum(all(row["reconstruction_pass"]) for row in rows))
    return summary


def markdown(summary: dict, rows: list[dict], bias: dict, ideal: list[dict], command: str) -> str:
    n = summary["seeds"]
    lines = ["# Calibration over noise seeds (issue 18)", "",
             f"`{command}`: IKP + OKP + 3-D check at the default noise, seeds 0..{n - 1}, "
             "one run each (the default designs; k2 held at 0).", "",
             "| Camera | max abs. rel. error % f / c_x / c_y / t_x / t_y / t_z | within 1.2 % (of "
             f"{n}) | k1 mean error ± s.e. of the mean % | k1 spread (std) % | k1 mean σ (fit) % "
             f"| k1 σ planned % | k1 within {K1_WITHIN_SIGMAS:g}σ |",
             "|---|---|---|---|---|---|---|---|"]
    for cam in summary["cameras"]:
        worst = cam["max_abs_relative_error_percent"]
        within = cam["within_1.2_percent"]
        lines.append(
            f"| {cam['camera']} | " + " / ".join(f"{worst[k]:.3f}" for k in JUDGED)
            + " | " + " / ".join(str(within[k]) for k in JUDGED)
            + f" | {cam['k1_mean_error_percent']:+.2f} ± {cam['k1_mean_error_standard_error_percent']:.2f}"
            f" | {cam['k1_spread_percent']:.2f} | {cam['k1_mean_standard_error_percent']:.2f} "
            f"| {cam['k1_expected_standard_error_percent']:.2f} | {cam['k1_within_2_sigma']} of {n} |")
    rec = summary["reconstruction_max_mm"]
    lines += ["", f"3-D reconstruction, max |error| over all seeds: {rec[0]:.3f} / {rec[1]:.3f} / "
              f"{rec[2]:.3f} mm in X / Y / Z (seed: {' / '.join(str(v) for v in SEED_RECONSTRUCTION_MM)});"
              f" within the seed's in {summary['reconstruction_pass_count']} of {n} runs.", "",
              "Without noise (k1 error %, camera 1 / 2): "]
    for label, key in (("default light model minus its noise and A/D, k2 held at 0", "held"),
                       ("same, k2 fitted", "fitted")):
        lines.append(f"- {label}: " + "; ".join(
            " ".join(f"{name} {e[name]:+.3f}" for name in IKP_PARAMETERS if name != "k2"
                     or key == "fitted") for e in bias[key]))
    lines.append("- ideal camera, k2 fitted: max |relative error| over all parameters "
                 + " / ".join(f"{max(abs(v) for v in e.values()):.2e} %" for e in ideal))
    lines += ["", "| seed | cam 1 k1 % | cam 1 σ % | cam 2 k1 % | cam 2 σ % | worst f/c/t % | 3-D X / Y / Z mm |",
              "|---|---|---|---|---|---|---|"]
    for row in rows:
        c1, c2 = row["cameras"]
        worst = max(abs(c["relative_error_percent"][n]) for c in row["cameras"] for n in JUDGED)
        lines.append(f"| {row['seed']} | {c1['relative_error_percent']['k1']:+.2f} | "
                     f"{c1['k1_standard_error_percent']:.2f} | {c2['relative_error_percent']['k1']:+.2f} | "
                     f"{c2['k1_standard_error_percent']:.2f} | {worst:.3f} | "
                     + " / ".join(f"{v:.3f}" for v in row["reconstruction_max_mm"]) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", default="results")
    arguments = parser.parse_args()
    out = Path(arguments.out)
    out.mkdir(parents=True, exist_ok=True)
    command = f"python scripts/calibration_seeds.py --seeds {arguments.seeds}"
    with tempfile.TemporaryDirectory() as directory:
        rows = seed_table(arguments.seeds, Path(directory))
        ideal_summary = run_calibration(None, Path(directory) / "off", noise="off", fit_k2=True,
                                        repeats=1, progress=False)
    ideal = [{n: p["relative_error_percent"] for n, p in cam["intrinsics"].items()}
             for cam in ideal_summary["cameras"]]
    bias = {"held": deterministic_bias(False), "fitted": deterministic_bias(True)}
    summary = summarise(rows)
    payload = {"command": command, "summary": summary, "deterministic_bias_percent": bias,
               "ideal_camera_relative_error_percent": ideal, "rows": rows}
    (out / "calibration_seeds.json").write_text(json.dumps(payload, indent=2, allow_nan=False))
    text = markdown(summary, rows, bias, ideal, command)
    (out / "calibration_seeds.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
