"""Sweep report: figures (tornado, metric against parameter) and DIR/report.md."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench import metrics as mt
from bench.sweep.analysis import _float, numerical_floor, paper_comparison, sensitivity
from bench.sweep.run import SweepResult, read_results
from bench.sweep.spec import Spec, grid_values
from bench.traces import atomic_write

__all__ = ["write_report", "summary_line"]


def _savefig(fig, path):
    """Save through a temporary file renamed over ``path`` (a kill leaves no half figure)."""
    import os
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp{path.suffix}")
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _figures(out, spec, rows, sens):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    figs = []
    names = list(spec.scenarios)
    labels = {p.target: p.label for p in spec.parameters}
    for m in spec.metrics:
        if spec.design == "oat":
            fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 0.6 * len(spec.parameters) + 1.8),
                                     squeeze=False)
            for ax, sname in zip(axes[0], names):
                res = sens[(sname, m)]
                order = sorted(res, key=lambda t: -1 if math.isnan(res[t]["score"]) else res[t]["score"])
                ypos = np.arange(len(order))
                low = [res[t]["low"] for t in order]
                high = [res[t]["high"] for t in order]
                ax.barh(ypos + 0.19, low, height=0.38, color="tab:blue", label="- level")
                ax.barh(ypos - 0.19, high, height=0.38, color="tab:red", label="+ level")
                ax.axvline(0.0, color="k", lw=0.8)
                ax.set_yticks(ypos, [labels[t] for t in order], fontsize=8)
                ax.set_title(f"{sname}", fontsize=9)
                ax.set_xlabel(f"change of {m}, % of nominal")
            axes[0][0].legend(fontsize=7, loc="lower right")
            fig.suptitle(f"Sensitivity of {m} to controller-model / plant errors (tornado)", fontsize=10)
            fig.tight_layout()
            path = out / f"tornado_{m}.png"
            _savefig(fig, path)
            plt.close(fig)
            figs.append(path)
        # metric against each parameter
        P = len(spec.parameters)
        fig, axes = plt.subplots(1, P, figsize=(3.2 * P, 3.0), squeeze=False, sharey=True)
        for ax, p in zip(axes[0], spec.parameters):
            for sname in names:
                srows = [r for r in rows if r["scenario"] == sname and r["status"] == "ok"]
                if spec.design == "oat":
                    srows = [r for r in srows if r["label"] == "nominal" or r["label"].startswith(p.target + " ")]
                    srows.sort(key=lambda r: _float(r[p.target]))
                    ax.plot([_float(r[p.target]) * (100 if p.relative else 1) for r in srows],
                            [_float(r[m]) for r in srows], "o-", ms=3, label=sname)
                else:
                    ax.plot([_float(r[p.target]) * (100 if p.relative else 1) for r in srows],
                            [_float(r[m]) for r in srows], ".", ms=3, label=sname)
            ax.set_xlabel(f"{p.label}" + (", change %" if p.relative else ""), fontsize=8)
            ax.set_yscale("log")
            ax.grid(True, which="both", lw=0.3)
        axes[0][0].set_ylabel(f"{m} [{mt.METRICS[m].split(' ')[0]}]")
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        path = out / f"{m}_vs_parameters.png"
        _savefig(fig, path)
        plt.close(fig)
        figs.append(path)
    return figs



def write_report(out: str | Path, spec: Spec, rows: list[dict] | None = None,
                 numerics: bool = True) -> tuple[Path, list[Path]]:
    """Figures and DIR/report.md from DIR/results.csv.

    Parameters
    ----------
    out : str or Path
        The sweep's directory.
    spec : Spec
        The sweep.
    rows : list of dict, optional
        Result rows (default: read DIR/results.csv).
    numerics : bool
        Also run the nominal point of each scenario at twice the sub-steps
        (:func:`bench.sweep.analysis.numerical_floor`) and flag effects that
        do not stand out of that floor.

    Returns
    -------
    (Path, list of Path)
        report.md and the figures.
    """
    out = Path(out)
    rows = read_results(out / "results.csv", spec.columns) if rows is None else rows
    sens = sensitivity(spec, rows)
    floor = numerical_floor(spec) if numerics else {}
    figs = _figures(out, spec, rows, sens)
    failed = [r for r in rows if r["status"] != "ok"]
    L = [f"# Sweep `{spec.name}`", ""]
    if spec.description:
        L += [spec.description, ""]
    L += [f"Design: {spec.design}; {len(spec.points())} points x {len(spec.scenarios)} scenarios "
          f"= {len(spec.cases())} cases; {len(rows)} in results.csv, {len(failed)} failed.",
          f"Metrics: {', '.join(spec.metrics)} (samples before {spec.settle:g} s left out).", "",
          "## Parameters", ""]
    for p in spec.parameters:
        L.append(f"- `{p.target}`: {p.label} ({'relative change' if p.relative else 'absolute value'})")
    L += ["", "## Ranking (most influential first)", ""]
    for (sname, m), res in sens.items():
        rank = sorted(res, key=lambda t: -(res[t]["score"] if not math.isnan(res[t]["score"]) else -1))
        if spec.design == "oat":
            base = next(iter(res.values()))["base"] if res else math.nan
            fl = floor.get((sname, m), math.nan)
            L.append(f"### {sname} / {m} (nominal {base:.4g}"
                     + (f"; numerical floor {fl:.2g} %" if not math.isnan(fl) else "") + ")")
            L += ["", "| parameter | change at - level, % | change at + level, % "
                  "| change at - level | change at + level | resolved |",
                  "|---|---|---|---|---|---|"]
            for t in rank:
                resolved = ("" if math.isnan(fl) else
                            "yes" if res[t]["score"] > 3.0 * fl else "**no** (< 3x floor)")
                L.append(f"| {t} | {res[t]['low']:+.1f} | {res[t]['high']:+.1f} "
                         f"| {res[t]['low_abs']:+.3g} | {res[t]['high_abs']:+.3g} | {resolved} |")
        else:
            L.append(f"### {sname} / {m}")
            L += ["", "| parameter | first-order index eta^2 | standardised regression coefficient |",
                  "|---|---|---|"]
            for t in rank:
                L.append(f"| {t} | {res[t]['score']:.3f} | {res[t].get('src', math.nan):+.3f} |")
        L.append("")
    if spec.design != "oat":
        n = max(1, len(spec.points()))
        nb = (max(len(grid_values(p, spec.source)) for p in spec.parameters)
              if spec.design == "grid" else int(min(10, max(2, n // 5))))
        L += [f"eta^2 of a parameter without any effect is about (bins - 1)/n = "
              f"{(nb - 1) / n:.2f} here ({nb} bins, {n} points): smaller values are noise.", ""]
    if floor:
        L += ["Numerical floor: change of the nominal metric when the RK4 sub-steps per "
              "sample are doubled (stick-slip can make the closed loop chaotic, see "
              "tests/test_numerics.py); an effect is *resolved* when it exceeds 3x the floor.", ""]
    L += ["## Comparison with the paper", ""] + paper_comparison(spec, sens) + [""]
    L += ["## Figures", ""] + [f"![{f.stem}]({f.name})" for f in figs] + [""]
    if failed:
        L += ["## Failed cases", ""]
        for r in failed[:50]:
            L.append(f"- `{r['case_id']}` ({r['label']}): {r['error']}")
        if len(failed) > 50:
            L.append(f"- ... and {len(failed) - 50} more (results.csv)")
        L.append("")
    path = out / "report.md"
    atomic_write(path, "\n".join(L))   # last: report.md present means the figures are there
    return path, figs


def summary_line(res: SweepResult) -> str:
    """One line for the command line.

    Parameters
    ----------
    res : SweepResult
        What :func:`bench.sweep.run.run_sweep` returned.

    Returns
    -------
    str
        State, counts and the results.csv path.
    """
    state = "interrupted" if res.interrupted else "complete"
    return (f"{state}: {res.n_before + res.n_run}/{res.n_cases} cases in {res.out / 'results.csv'} "
            f"({res.n_run} run now, {res.n_before} kept, {res.n_failed} failed)")
