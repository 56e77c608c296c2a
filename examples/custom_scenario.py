"""Run scenarios of your own file, in process and through the FMUs, and plot one.

    python examples/custom_scenario.py [--file examples/my_scenarios.toml] [--out out/custom.png]

Loads the file (errors name the file, the line and the key), runs every
scenario in it both ways, checks that the two runs agree sample for sample,
and plots the first scenario's position against its reference.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

from bench.experiment.experiment import run_in_process
from bench.experiment.scenarios import load_scenarios
from bench.fmi.loop import run_fmus

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--file", default=str(HERE / "my_scenarios.toml"))
    p.add_argument("--out", default="out/custom.png")
    a = p.parse_args(argv)
    first = None
    for name, sc in load_scenarios(a.file).items():
        ip, fm = run_in_process(sc), run_fmus(sc)
        same = all(np.array_equal(ip[c], fm[c]) for c in ip.columns)
        err = np.max(np.abs(ip["x"] - ip["x_ref"]))
        print(f"{name}: {sc.description}; max |x - x_ref| {err * 1e3:.3f} mm; "
              f"FMUs {'bit-identical to' if same else 'DIFFER from'} in process")
        if not same:
            return 1
        first = first or (name, ip)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    name, rec = first
    fig, ax = plt.subplots(figsize=(7, 3.5), constrained_layout=True)
    ax.plot(rec["time"], rec["x_ref"] * 1e3, label="x_ref")
    ax.plot(rec["time"], rec["x"] * 1e3, "--", label="x")
    ax.set_xlabel("time, s")
    ax.set_ylabel("position, mm")
    ax.set_title(name)
    ax.legend()
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=150)
    print(f"figure: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
