"""Figures of a closed-loop record (matplotlib, Agg backend: no display needed)."""
from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def plot_record(record, path, title=None):
    """Write a PNG of a record: tracking (position or force) and its error,
    the chamber pressures and the valve command.  Returns the path."""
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
