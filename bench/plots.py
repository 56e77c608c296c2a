"""Figures of a closed-loop record or of any trace (matplotlib, Agg backend: no display needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_record", "plot_trace", "DEFAULT_VARS"]

#: Columns :func:`plot_trace` draws when none are named (those the trace has).
DEFAULT_VARS = ("x", "x_ref", "F", "F_ref", "p1", "p2", "u")
#: Display scale of each SI unit: (factor, shown unit).
_DISPLAY = {"m": (1e3, "mm"), "Pa": (1e-5, "bar"), "N": (1.0, "N"), "m/s": (1.0, "m/s"),
            "1": (1.0, "1"), "s": (1.0, "s")}


def _pyplot():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path, plt, dpi=100):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
    try:
        fig.savefig(tmp, dpi=dpi)
        tmp.replace(path)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return path


def plot_trace(trace, path: str | Path, variables: list[str] | None = None,
               title: str | None = None) -> Path:
    """Write a figure (PNG or SVG, by the suffix of ``path``) of a trace's columns.

    Parameters
    ----------
    trace : bench.traces.Trace
        Any trace the bench wrote or read.
    path : str or Path
        ``.png`` (drawn at 2x, 200 dpi) or ``.svg``; written atomically.
    variables : list of str, optional
        Columns to draw (default: those of :data:`DEFAULT_VARS` the trace
        has, leaving out optional columns that are zero throughout).
        Columns of one unit share a panel; positions are shown in mm and
        pressures in bar.
    title : str, optional
        Figure title (default the file name and the sidecar's experiment).

    Returns
    -------
    Path
        ``path``.
    """
    from hydroservo.errors import TraceError

    from bench.traces import UNITS

    plt = _pyplot()
    names = list(variables) if variables else [
        v for v in DEFAULT_VARS if v in ("u", "x", "p1", "p2")
        or (v in trace.extra and np.any(trace.extra[v] != 0.0))]   # an all-zero reference: left out
    units = dict(UNITS)
    if trace.sidecar and isinstance(trace.sidecar.get("units"), dict):
        units.update({k: str(v) for k, v in trace.sidecar["units"].items()})
    for n in names:
        if n == "time":
            raise TraceError(f"{trace.path}: --vars: 'time' is the x axis, not a variable")
        trace.column(n)  # a TraceError names the missing column and the ones there are
    panels = {}
    for n in names:
        panels.setdefault(units.get(n, "?"), []).append(n)
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.2 * len(panels) + 0.8), sharex=True,
                             squeeze=False, constrained_layout=True)
    for ax, (unit, cols) in zip(axes[:, 0], panels.items()):
        scale, shown = _DISPLAY.get(unit, (1.0, unit))
        for n in cols:
            ax.plot(trace.time, trace.column(n) * scale, lw=1.0,
                    ls="--" if n.endswith("_ref") else "-", label=n)
        ax.set_ylabel(f"{', '.join(cols)} [{shown}]" if shown not in ("1", "?") else ", ".join(cols),
                      fontsize=10)
        ax.legend(loc="best", fontsize=9)
        ax.grid(True, lw=0.3)
        ax.tick_params(labelsize=9)
    axes[-1, 0].set_xlabel("time [s]", fontsize=10)
    exp = (trace.sidecar or {}).get("experiment")
    fig.suptitle(title or (f"{Path(trace.path).name}" + (f" ({exp})" if exp else "")), fontsize=11)
    return _save(fig, path, plt, dpi=200)


def plot_record(record, path: str | Path, title: str | None = None) -> Path:
    """Write a PNG of a record: tracking (position or force) and its error,
    the chamber pressures and the valve command.

    Parameters
    ----------
    record : bench.experiment.experiment.Record
        A run (columns by name, ``meta`` with scenario, controller, runner).
    path : str or Path
        The PNG; written atomically.
    title : str, optional
        Figure title.

    Returns
    -------
    Path
        ``path``.
    """
    plt = _pyplot()
    path = Path(path)
    t = record["time"]
    force = record.meta.get("controller") == "force"
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True, constrained_layout=True)
    ax = axes[0]
    if force:
        ax.plot(t, record["F_ref"], "k--", lw=1.0, label="F_ref")
        ax.plot(t, record["F"], lw=1.0, label="F")
        if "F_d" in record:
            ax.plot(t, record["F_d"], ":", lw=0.8, label="F_d (controller)")
        ax.set_ylabel("force, N")
        err, unit, scale = record["F"] - record["F_ref"], "N", 1.0
    else:
        ax.plot(t, record["x_ref"], "k--", lw=1.0, label="x_ref")
        ax.plot(t, record["x"], lw=1.0, label="x")
        ax.set_ylabel("position, m")
        err, unit, scale = record["x"] - record["x_ref"], "mm", 1e3
    ax.legend(loc="best", fontsize=8)
    ax = axes[1]
    ax.plot(t, err * scale, lw=1.0, color="C3")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_ylabel(f"{'F - F_ref' if force else 'x - x_ref'}, {unit}")
    rms = float(np.sqrt(np.mean(err * err))) * scale
    ax.set_title(f"max |e| = {np.max(np.abs(err)) * scale:.4g} {unit}, rms {rms:.4g} {unit}",
                 fontsize=9)
    ax = axes[2]
    ax.plot(t, record["p1"] / 1e6, lw=1.0, label="p1 (cap end)")
    ax.plot(t, record["p2"] / 1e6, lw=1.0, label="p2 (rod end)")
    ax.set_ylabel("pressure, MPa")
    ax.legend(loc="best", fontsize=8)
    ax = axes[3]
    ax.plot(t, record["u"], lw=0.8)
    ax.set_ylabel("valve command u")
    ax.set_xlabel("time, s")
    for a in axes:
        a.grid(True, lw=0.3)
    m = record.meta
    fig.suptitle(title or f"{m.get('scenario', '')}: {m.get('controller', '')} controller "
                          f"- {m.get('runner', '')}", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    try:
        fig.savefig(tmp, dpi=100)
        tmp.replace(path)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return path
