"""python -m bench list: the named scenarios with their descriptions (-v: figure, law, gains)."""
import re

NAME = "list"
HELP = "list the scenarios (the paper's experiments) with their descriptions"

#: gains each law uses (the others are ignored by it)
_LAW_GAINS = {"nonlinear": ("kF", "kp", "kv"), "force": ("kF",), "p": ("kP",), "pd": ("kP", "kV")}


def add_arguments(p):
    # -v comes from the common parent parser of bench.cli
    p.epilog = ("-v adds, per scenario: the paper's figure(s), trajectory and duration, the "
                "controller, its friction estimate g_hat, and the gains it runs with")


def figure(description):
    """The paper's figure(s) named in a description ("Fig. 8", "Figs. 11-15"), or '-'."""
    m = re.search(r"\((Figs?\.\s*[^)]*)\)", description)
    return m.group(1) if m else "-"


def details(sc):
    """The -v line of a scenario: figure, trajectory, duration, controller, friction, gains."""
    from hydroservo.controller import DEFAULTS

    settings = sc.controller_settings()
    gains = {k: settings.get(k, DEFAULTS[k]) for k in _LAW_GAINS.get(sc.controller, ())}
    if "obs_f" in settings:
        gains["obs_f"] = settings["obs_f"]
    own = set(sc.spec.get("gains", {}))
    shown = ", ".join(f"{k} = {float(v):g}" + ("" if k in own else " (default)")
                      for k, v in gains.items())
    return (f"figure {figure(sc.description)}; {sc.trajectory}, {sc.duration:g} s; "
            f"controller {sc.controller}, friction estimate {sc.friction}; gains {shown}")


def run(args):
    from bench.experiment.scenarios import load_scenarios

    scenarios = load_scenarios()
    width = max(len(n) for n in scenarios)
    for name, sc in scenarios.items():
        print(f"{name:<{width}s}  {sc.description}")
        if getattr(args, "verbose", 0) > 0:
            print(f"{'':<{width}s}    {details(sc)}")
    return 0
