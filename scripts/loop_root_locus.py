#!/usr/bin/env python
"""The loop model's poles over the gain k (docs/loop_stability.md §2), as a figure: for
the seed's timing at each robot Vel/Acc % the model identified on the diagram's own
blocks (``loop_model``: the robot's response to a small correction step, the diode fit's
sensitivities), and for ``visual.timing: per_diode`` its closed form z = 1 - k.

Left: the root locus in the z-plane (k from --k-min to --k-max), the unit circle, the
seed's k = 1 marked on each branch. Right: the largest |z| against k, with |z| = 1 (the
margin) and the stability verdict's 0.97 (docs/loop_stability.md §5); the k where each
curve crosses 1 is the model's small-signal k_crit.

This is the small-signal model (0.1 mm / 0.05 deg steps); from a start of millimetres
the robot's response is slower and the boundary lower (§3, §4.1).

    .venv/bin/python scripts/loop_root_locus.py --out results/loop_root_locus

Writes root_locus.png and root_locus.json into --out (about 1 min)."""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import json
from pathlib import Path

import numpy as np

REPOSITORY = Path(__file__).resolve().parents[1]


def models(scenario_path: str, percents) -> dict:
    """{label: LoopModel}: the seed timing at each Vel/Acc %, and per_diode; each scenario
    configured as the k_crit comparison configures it (``comparison_scenario``: object at
    rest at C, noise off, deadband 0), as ``model_critical_gain`` does."""
    from optiguide.analysis.gain_search import comparison_scenario
    from optiguide.analysis.loop_model import loop_model
    from optiguide.scenario import load_scenario

    result = {}
    for percent in percents:
        scenario = load_scenario(scenario_path, [f"robot.velocity_percent={percent}",
                                                 f"robot.acceleration_percent={percent}"])
        result[f"seed timing, Vel/Acc {percent:g} %"] = loop_model(comparison_scenario(scenario, 1.0))
        print(f"identified the robot's response at {percent:g} %", flush=True)
    result["per_diode"] = loop_model(comparison_scenario(load_scenario(scenario_path, ["visual.timing=per_diode"]), 1.0))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default=str(REPOSITORY / "diagrams" / "stationary_no_deadband.yaml"))
    parser.add_argument("--percents", type=float, nargs="+", default=[25.0, 50.0, 100.0],
                        help="robot Vel/Acc %% for the seed timing's models")
    parser.add_argument("--k-min", type=float, default=0.05)
    parser.add_argument("--k-max", type=float, default=2.2)
    parser.add_argument("--points", type=int, default=120)
    parser.add_argument("--out", default="results/loop_root_locus")
    arguments = parser.parse_args()
    if not (0.0 < arguments.k_min < 1.0 < arguments.k_max) or arguments.points < 10 \
            or any(not 0.0 < p <= 100.0 for p in arguments.percents):
        raise SystemExit("loop_root_locus: need 0 < --k-min < 1 < --k-max, --points >= 10, percents in (0, 100]")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(arguments.out)
    out.mkdir(parents=True, exist_ok=True)
    gains = np.linspace(arguments.k_min, arguments.k_max, arguments.points)
    figure, (locus, radius) = plt.subplots(1, 2, figsize=(12, 5.5))
    circle = np.linspace(0.0, 2.0 * np.pi, 400)
    locus.plot(np.cos(circle), np.sin(circle), color="0.6", lw=1)
    summary = {}
    for (label, model), colour in zip(models(arguments.scenario, arguments.percents).items(),
                                      ("tab:blue", "tab:orange", "tab:red", "tab:green", "tab:purple")):
        poles = [model.poles(k) for k in gains]
        spectral = np.array([np.max(np.abs(p)) if p.size else 0.0 for p in poles])
        every = np.concatenate(poles)
        locus.scatter(every.real, every.imag, s=1, color=colour, alpha=0.25)
        # The slowest pole of each k (and its conjugate), the branch that decides.
        slowest = np.array([p[np.argmax(np.abs(p))] for p in poles])
        slowest = np.where(slowest.imag < 0.0, slowest.conj(), slowest)
        locus.plot(slowest.real, slowest.imag, color=colour, lw=2)
        locus.plot(slowest.real, -slowest.imag, color=colour, lw=2)
        at_one = model.poles(1.0)
        locus.scatter(at_one.real, at_one.imag, s=40, marker="x", color=colour, label=f"{label}: k = 1")
        k_crit = model.critical_gain()
        radius.plot(gains, spectral, color=colour, label=f"{label} (k_crit {k_crit:.3f})")
        dominant = model.dominant_pole(1.0)
        summary[label] = {"k_crit": k_crit, "k_at_0_97": model.critical_gain(radius=0.97),
                          "dominant_pole_at_k_1": [dominant.real, dominant.imag],
                          "period_cycles_at_k_1": model.period_cycles(1.0)}
        period = (f" (period {summary[label]['period_cycles_at_k_1']:.1f} cycles)" if abs(dominant) > 1e-6
                  else " (deadbeat)")
        print(f"{label}: k_crit {k_crit:.3f}, |z| = 0.97 at k = {summary[label]['k_at_0_97']:.3f}, "
              f"at k = 1 the dominant pole {abs(dominant):.3f}{period}", flush=True)
    locus.set(xlabel="Re z", ylabel="Im z", aspect="equal", xlim=(-1.3, 1.3), ylim=(-1.3, 1.3),
              title=f"root locus, k = {arguments.k_min:g} ... {arguments.k_max:g} (bold: the slowest pole)")
    locus.axhline(0.0, color="0.85", lw=0.8)
    locus.axvline(0.0, color="0.85", lw=0.8)
    locus.legend(fontsize=8, loc="lower left")
    radius.axhline(1.0, color="k", lw=1, ls="--", label="|z| = 1 (the margin)")
    radius.axhline(0.97, color="0.5", lw=1, ls=":", label="|z| = 0.97 (the verdict)")
    radius.axvline(1.0, color="0.8", lw=1)
    radius.set(xlabel="gain k", ylabel="largest |z|", ylim=(0.0, 1.5),
               title="the loop's slowest pole (small-signal model, object at rest)")
    radius.legend(fontsize=8, loc="lower right")
    figure.tight_layout()
    figure.savefig(out / "root_locus.png", dpi=120)
    (out / "root_locus.json").write_text(json.dumps({"scenario": arguments.scenario, "models": summary}, indent=2))
    print(f"wrote {out / 'root_locus.png'} and root_locus.json")


if __name__ == "__main__":
    main()
