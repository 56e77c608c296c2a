"""Build the template PI controller FMU and run it against the bench's plant FMU.

    python examples/plug_in_controller.py [--scenario position_sine_2hz] [--duration 2]

Builds examples/pi_controller/PIController.py (examples/build_fmu.py), runs it
in place of the bench's controller (the same as ``bench run SCENARIO
--controller-fmu PIController.fmu``) with two integral times, and prints its
tracking beside the bench's P and nonlinear laws.
"""
import argparse
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from build_fmu import build  # noqa: E402

from bench import metrics  # noqa: E402
from bench.experiment.experiment import experiment  # noqa: E402
from bench.fmi.loop import run_fmus  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="position_sine_2hz")
    p.add_argument("--duration", type=float, default=2.0)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        fmu = build(HERE / "pi_controller" / "PIController.py", tmp)
        runs = {"bench P law (LinearController)": run_fmus(a.scenario, controller="p",
                                                           duration=a.duration),
                "bench nonlinear law": run_fmus(a.scenario, controller="nonlinear",
                                                duration=a.duration)}
        for Ti in (0.2, 0.05):
            runs[f"template PI, Ti = {Ti} s"] = run_fmus(
                a.scenario, duration=a.duration, fmus={"controller": fmu},
                extra={"controller": {"Ti": Ti}})
    sc = experiment(a.scenario, duration=a.duration).scenario
    print(f"{a.scenario}, {a.duration:g} s: position tracking error")
    for name, rec in runs.items():
        s = metrics.tracking_summary(rec["time"], rec["x"], rec["x_ref"], sc)
        print(f"  {name:32s} max {s['max_error'] * 1e3:7.3f} mm, steady state "
              f"{s['steady_state_error'] * 1e3:7.3f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
