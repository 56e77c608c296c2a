"""Sweep a controller gain and plot the tracking error against it.

    python examples/sweep_gain.py [--gain kF] [--values 50 100 150 200 300] [--scenario position_sine_4hz]
                                  [--out out/sweep_gain.png] [--fmus]

Each point is one run of the scenario with ``--set GAIN=VALUE`` (in process by
default, through the FMUs with ``--fmus``); the figure shows the max and the
steady-state position error (from the second period on).
"""
import argparse
import sys
from pathlib import Path

from bench import metrics
from bench.experiment.experiment import experiment, run_in_process
from bench.fmi.loop import run_fmus


def sweep(gain, values, scenario="position_sine_4hz", duration=None, fmus=False) -> list:
    """[(value, tracking summary)] of the scenario for each gain value."""
    rows = []
    for v in values:
        exp = experiment(scenario, duration=duration, overrides={gain: v})
        rec = run_fmus(exp) if fmus else run_in_process(exp)
        rows.append((v, metrics.tracking_summary(rec["time"], rec["x"], rec["x_ref"],
                                                 exp.scenario)))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--gain", default="kF")
    p.add_argument("--values", type=float, nargs="+", default=[50, 100, 150, 200, 300])
    p.add_argument("--scenario", default="position_sine_4hz")
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--fmus", action="store_true", help="run through the FMUs (default in process)")
    p.add_argument("--out", default="out/sweep_gain.png")
    a = p.parse_args(argv)
    rows = sweep(a.gain, a.values, a.scenario, a.duration, a.fmus)
    print(f"{a.gain:>10s} {'max error mm':>14s} {'steady mm':>10s}")
    for v, s in rows:
        print(f"{v:10.4g} {s['max_error'] * 1e3:14.4f} {s['steady_state_error'] * 1e3:10.4f}")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    ax.plot([v for v, _ in rows], [s["max_error"] * 1e3 for _, s in rows], "o-", label="max")
    ax.plot([v for v, _ in rows], [s["steady_state_error"] * 1e3 for _, s in rows], "s-",
            label="steady state (from the 2nd period)")
    ax.set_xlabel(a.gain)
    ax.set_ylabel("position error, mm")
    ax.set_title(f"{a.scenario}: tracking error against {a.gain}")
    ax.legend()
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=150)
    print(f"figure: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
