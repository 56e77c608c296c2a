"""The bench's SSP in each tool that reads it, compared with the bench's own run.

:func:`run_tool` runs an SSP file written by :func:`bench.interop.ssp.write_ssp`
in one of :data:`TOOLS`; :func:`compare_tools` runs it in several and sets
each run beside the bench's own (the Gauss-Seidel master through fmpy,
:func:`bench.fmi.loop.run_fmus`, without the Jacobi target's delay
compensation): the tracking error in each (max and steady state, x or F),
their ratio, the step the tool took (from the times it recorded) and, for
the bench's own FMUs, the largest relative difference from
:func:`bench.interop.cosim.run_jacobi`, the same Jacobi scheme through fmpy
(0 for libcosim and Ecos, the 12 printed digits for OMSimulator).  This is
``python -m bench ssp --run TOOL``.

The tools: ``omsimulator`` (OMSimulator's command line),
``omsimulator-python`` (its Python package), ``libcosim`` (libcosimpy),
``ecos`` (ecospy) and ``fmpy`` (``fmpy.simulate_ssp``, the parameter set of
:func:`bench.interop.ssp.fmpy_parameter_set`; its connectors start at 0, so
its first samples are a start transient no other tool has: judge it on the
steady state).
"""
import numpy as np
from hydroservo.errors import BenchError

from bench.interop import cosim, omsimulator

__all__ = ["TOOLS", "SAME_SCHEME_REL", "run_tool", "step_used", "tracking", "compare_tools",
           "format_comparison"]

#: The tools ``bench ssp --run`` knows.
TOOLS = ("omsimulator", "omsimulator-python", "libcosim", "ecos", "fmpy")
#: A tool that runs the bench's FMUs in the Jacobi scheme agrees with
#: :func:`bench.interop.cosim.run_jacobi` to this relative difference.
SAME_SCHEME_REL = 1e-9
_CLOCK = {"ecos": "ecos"}
_COLUMNS = ("x", "v", "p1", "p2", "F", "u")


def _needs(module, what):
    try:
        __import__(module)
    except Exception as exc:  # ecospy raises OSError without libtbb12
        raise BenchError(f"--run {what} needs {module.split('.')[0]} ({type(exc).__name__}: "
                         f"{exc}; pip install '.[tools]'"
                         + (", and Debian's libtbb12" if what == "ecos" else "") + ")") from None


def run_tool(tool, ssp, exp, fmus=None, env=None, python=None) -> object:
    """Run the SSP in ``tool``; a Record (or, for fmpy, ``{name: array}``) with
    ``time`` (the tool's times) and the outputs of the bench's layout.

    Parameters
    ----------
    tool : str
        One of :data:`TOOLS`.
    ssp : path
        An SSP file written by :func:`bench.interop.ssp.write_ssp`.
    exp : Experiment
        The experiment it was written for.
    fmus : dict, optional
        The plug-in FMUs it was written with (only fmpy runs those here).
    env, python : optional
        OMSimulator's environment and Python interpreter
        (:func:`bench.interop.omsimulator.omsimulator_record`).
    """
    if tool not in TOOLS:
        raise BenchError(f"tool {tool!r}: expected one of {', '.join(TOOLS)}")
    if fmus and tool != "fmpy":
        raise BenchError(f"--run {tool} compares the bench's own FMUs with the bench's Jacobi "
                         f"run; with plug-in FMUs use --run fmpy")
    if tool == "fmpy":
        return cosim.run_fmpy_ssp(ssp, exp, fmus)
    if tool == "libcosim":
        _needs("libcosimpy.CosimExecution", tool)
        return cosim.libcosim_record(ssp, exp)
    if tool == "ecos":
        _needs("ecospy.EcosSimulation", tool)
        return cosim.ecos_record(ssp, exp)
    api = "python" if tool == "omsimulator-python" else "cli"
    return omsimulator.omsimulator_record(ssp, exp, api=api, env=env, python=python)


def step_used(times) -> dict:
    """The steps between the times a tool recorded: ``{"step": median, "min", "max",
    "steps": count, "fixed": all equal to 1e-9 of the median}``.

    Parameters
    ----------
    times : array
        The recorded times, s.
    """
    h = np.diff(np.asarray(times, dtype=float))
    if len(h) == 0:
        raise BenchError("the tool recorded fewer than two times: no step to measure")
    med = float(np.median(h))
    return {"step": med, "min": float(h.min()), "max": float(h.max()), "steps": len(h),
            "fixed": bool(np.max(np.abs(h - med)) <= 1e-9 * abs(med))}


def _version(tool, run):
    from importlib import metadata
    meta = getattr(run, "meta", {})
    if meta.get("tool_version"):
        return meta["tool_version"]
    package = {"libcosim": "libcosimpy", "ecos": "ecospy", "fmpy": "fmpy"}[tool]
    try:
        return f"{package} {metadata.version(package)}"
    except metadata.PackageNotFoundError:
        return package


def tracking(run, exp) -> dict:
    """:func:`bench.metrics.tracking_summary` of a run: x against x_ref (F against F_ref
    for the force law).

    Parameters
    ----------
    run : Record or dict
        The run (``time`` and the outputs).
    exp : Experiment
        Its experiment (the controller, the scenario's steady-state window).
    """
    from bench import metrics
    force = exp.controller == "force"
    y, yr = ("F", "F_ref") if force else ("x", "x_ref")
    return metrics.tracking_summary(np.asarray(run["time"]), np.asarray(run[y]),
                                    np.asarray(run[yr]), exp.scenario, "N" if force else "m")


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


def compare_tools(ssp, exp, tools, bench_exp=None, fmu_dir=None, fmus=None, maps=None,
                  extra=None, env=None, python=None) -> dict:
    """Run the SSP in each of ``tools`` and compare with the bench's own run.

    Parameters
    ----------
    ssp : path
        An SSP file written by :func:`bench.interop.ssp.write_ssp`.
    exp : Experiment
        The experiment it was written for (with the Jacobi target's ``delay_comp``).
    tools : sequence of str
        Names from :data:`TOOLS`.
    bench_exp : Experiment, optional
        The bench's own experiment (default ``exp``): what the bench's
        Gauss-Seidel master runs, without the Jacobi target's compensation.
    fmu_dir, fmus, maps, extra : optional
        The FMUs (as :func:`bench.fmi.loop.run_fmus`).
    env, python : optional
        As :func:`run_tool`.

    Returns
    -------
    dict
        ``bench``: its tracking summary; ``tools``: ``{tool: {"runner", "version", "tracking",
        "max_ratio", "steady_ratio", "step": step_used(...), "jacobi_difference"}}``
        (``jacobi_difference`` None for fmpy and for plug-in FMUs).
    """
    from bench.fmi.loop import run_fmus
    bench_run = run_fmus(bench_exp or exp, fmu_dir=fmu_dir, fmus=fmus, maps=maps, extra=extra)
    base = tracking(bench_run, bench_exp or exp)
    out = {"bench": base, "tools": {}}
    jacobi = {}
    for tool in tools:
        run = run_tool(tool, ssp, exp, fmus, env=env, python=python)
        t = tracking(run, exp)
        diff = None
        if tool != "fmpy" and not fmus:
            clock = _CLOCK.get(tool, "libcosim")
            if clock not in jacobi:
                jacobi[clock] = cosim.run_jacobi(exp, fmu_dir=fmu_dir, clock=clock)
            diff = max(cosim.relative_difference(run, jacobi[clock], _COLUMNS).values())
        meta = getattr(run, "meta", {})
        out["tools"][tool] = {
            "runner": meta.get("runner", "fmpy.simulate_ssp, SSP (parameter set applied)"),
            "version": _version(tool, run),
            "tracking": t, "max_ratio": _ratio(t["max_error"], base["max_error"]),
            "steady_ratio": _ratio(t["steady_state_error"], base["steady_state_error"]),
            "step": step_used(run["time"]), "tool_step": meta.get("tool_step"),
            "jacobi_difference": diff}
    return out


def _err(value, unit):
    scale, u = (1.0, "N") if unit == "N" else (1e3, "mm")
    return f"{value * scale:.4g} {u}"


def format_comparison(result, exp) -> list:
    """The lines ``bench ssp --run`` prints for :func:`compare_tools`'s result.

    Parameters
    ----------
    result : dict
        :func:`compare_tools`'s result.
    exp : Experiment
        The experiment (the tracked variable's name).
    """
    var = "F" if exp.controller == "force" else "x"
    b = result["bench"]
    lines = [f"bench, its own Gauss-Seidel master (fmpy): {var} error max {_err(b['max_error'], b['unit'])}"
             + (f", steady state {_err(b['steady_state_error'], b['unit'])} from "
                f"{b['steady_state_from']:g} s" if b["steady_state_error"] is not None else "")]
    for tool, r in result["tools"].items():
        t, s = r["tracking"], r["step"]
        step = (f"step {s['step']:.6g} s ({s['steps']} steps)" if s["fixed"] else
                f"steps {s['min']:.6g} to {s['max']:.6g} s (median {s['step']:.6g}, {s['steps']} steps)")
        if r.get("tool_step") is not None:
            step += f", the library reports {r['tool_step']:g} s"
        line = (f"{tool} ({r['version']}): {step}; {var} error max {_err(t['max_error'], t['unit'])} "
                f"({r['max_ratio']:.2f}x the bench's)")
        if t["steady_state_error"] is not None:
            line += (f", steady state {_err(t['steady_state_error'], t['unit'])} "
                     f"({r['steady_ratio']:.2f}x)")
        lines.append(line)
        if r["jacobi_difference"] is not None:
            lines.append(f"  {tool} vs the bench's FMUs in the same Jacobi scheme (fmpy): max relative "
                         f"difference {r['jacobi_difference']:.3g}")
    return lines
