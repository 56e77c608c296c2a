"""diagnosis.json and report.html (with PNG figures) of a diagnosis, written whole or not at all."""
import errno
import html
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
from hydroservo.errors import BenchError

from . import analysis

RECAL_NAMES = ('c1', 'c2', 'c3', 'c4', 'beta', 'mass', 'coulomb_pos', 'coulomb_neg', 'ps', 'V10', 'V20')


def _label(name):
    return name.replace("_", " ").replace("+", " + ")


def worst_windows(result, n=3):
    """Indices of the held-out windows with the largest nominal gap, with where they lie."""
    arr = result["_arrays"]
    rb = arr["r_before"]
    e = np.sum(rb ** 2, axis=(1, 2))
    ks = [int(k) for k in np.argsort(e)[::-1][:n]]
    held = arr["held"]
    traces = result["data"]["traces"]
    held_trace = traces[-1]
    out = []
    for k in ks:
        t0 = float(held.starts[k] * held.Ts)
        out.append({"window": k, "trace": held_trace, "t_start": t0, "t_end": t0 + held.W * held.Ts,
                    "share_of_gap": float(e[k] / max(e.sum(), 1e-300))})
    return out


def _overlay_predictions(result, ks):
    """Measured and replayed x, p1, p2 (physical units) of held-out windows ks: nominal and chosen model."""
    from .replay import predict
    arr = result["_arrays"]
    win = arr["held"].subset(np.array(ks))
    nom = predict(win, arr["P_nominal"][None, :], [0], 3)[0]
    cho = predict(win, arr["P_chosen"][None, :], [arr["delay"]], arr["n_sub"])[0]
    return win, nom, cho


def _figures(result, folder):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 10, "legend.fontsize": 9, "axes.titlesize": 11,
                         "svg.fonttype": "none", "path.simplify": True})
    arr = result["_arrays"]
    chosen = _label(arr["chosen"])
    figs = []
    # 1. measured vs model in physical units, worst held-out windows
    ww = worst_windows(result)
    win, nom, cho = _overlay_predictions(result, [w["window"] for w in ww])
    fig, axes = plt.subplots(3, len(ww), figsize=(4.0 * len(ww), 7.0), squeeze=False, sharex="col")
    t = (np.arange(1, win.W + 1)) * win.Ts
    units = (("x", 0, 0, 1e3, "position (mm)"), ("p1", 1, 2, 1e-5, "p1 (bar)"), ("p2", 2, 3, 1e-5, "p2 (bar)"))
    for j, w in enumerate(ww):
        for i, (_sig, mi, pi, sc, lab) in enumerate(units):
            ax = axes[i, j]
            tt = w["t_start"] + t
            ax.plot(tt, win.meas[j, :, mi] * sc, "k", lw=1.2, label="measured")
            ax.plot(tt, nom[j, :, pi] * sc, color="tab:red", lw=1.0, ls="--", label="nominal model")
            ax.plot(tt, cho[j, :, pi] * sc, color="tab:blue", lw=1.0, label=f"chosen model ({chosen})")
            if j == 0:
                ax.set_ylabel(lab)
            if i == 0:
                ax.set_title(f"t = {w['t_start']:.2f}-{w['t_end']:.2f} s ({100 * w['share_of_gap']:.0f} % of gap)")
            ax.locator_params(nbins=4)
            if i == 2:
                ax.set_xlabel(f"time in {Path(w['trace']).name} (s)")
    axes[0, 0].legend(loc="best")
    fig.subplots_adjust(left=0.08, right=0.98, top=0.95, bottom=0.08, wspace=0.3, hspace=0.25)  # fixed margins: tight_layout costs 0.2 s a figure
    fig.savefig(folder / "overlay.svg")
    plt.close(fig)
    where = "; ".join(f"{Path(w['trace']).name} at {w['t_start']:.2f}-{w['t_end']:.2f} s "
                      f"({100 * w['share_of_gap']:.0f} % of the nominal model's gap)" for w in ww)
    figs.append(("overlay.svg", f"The {len(ww)} held-out windows where the nominal model misses most, "
                 f"in physical units: the measured position (mm) and pressures (bar) in black, the nominal "
                 f"model replayed from the measured start state in red, the chosen model ({chosen}) in blue. "
                 f"They lie in {where}."))
    # 2. gap per signal, before and after
    fig, ax = plt.subplots(figsize=(6, 3.4))
    sig = analysis.SIGNALS
    b = [result["gap_before"]["signals"][s] for s in sig]
    a = [result["gap_after"]["signals"][s] for s in sig]
    xs = np.arange(len(sig))
    ax.bar(xs - 0.2, b, 0.4, label="nominal model")
    ax.bar(xs + 0.2, a, 0.4, label=f"chosen model ({chosen})")
    ax.axhline(result["noise_floor"]["gap"], color="k", lw=0.8, ls="--", label="noise floor")
    ax.set_xticks(xs, sig)
    ax.set_ylabel("held-out gap (scaled RMS)")
    ax.legend()
    fig.subplots_adjust(left=0.12, right=0.97, top=0.95, bottom=0.1)  # fixed margins: tight_layout costs 0.2 s a figure
    fig.savefig(folder / "gap_signals.svg")
    plt.close(fig)
    figs.append(("gap_signals.svg", f"The held-out gap per measured signal, for the nominal model and the "
                 f"chosen model ({chosen}); the dashed line is the noise floor a perfect model would leave "
                 f"(x in units of 0.1 mm, pressures in units of 0.3 bar)."))
    # 3. residual spectra
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    f, sb = analysis.spectra(arr["r_before"], arr["Ts"])
    _, sa = analysis.spectra(arr["r_after"], arr["Ts"])
    for i, ax in enumerate(axes):
        # log10 on a linear axis: the same picture as semilogy without mathtext tick labels (0.5 s)
        ax.plot(f, np.log10(sb[:, i] + 1e-12), label="nominal model")
        ax.plot(f, np.log10(sa[:, i] + 1e-12), label=f"chosen model ({chosen})")
        ax.set_ylabel(f"log10 power, {sig[i]}")
        ax.locator_params(nbins=4)
        for lo, _hi in analysis.BANDS[1:]:
            ax.axvline(lo, color="0.85", lw=0.6)
    axes[0].legend()
    axes[-1].set_xlabel("frequency (Hz)")
    fig.subplots_adjust(left=0.12, right=0.97, top=0.96, bottom=0.09, hspace=0.1)  # fixed margins: tight_layout costs 0.2 s a figure
    fig.savefig(folder / "spectra.svg")
    plt.close(fig)
    figs.append(("spectra.svg", "Power spectra (log10) of the held-out residuals (Hann window, mean over "
                 "windows) for the nominal and the chosen model; vertical lines mark the bands of the gap table."))
    # 4. regime map
    regimes = analysis.per_regime(arr["r_before"], arr["masks"])
    fig, ax = plt.subplots(figsize=(7, 3.4))
    keys = list(regimes)
    xs = np.arange(len(keys))
    ax.bar(xs - 0.2, [regimes[k]["share_of_samples"] for k in keys], 0.4, label="share of samples")
    ax.bar(xs + 0.2, [regimes[k]["share_of_gap"] for k in keys], 0.4, label="share of the nominal gap")
    ax.set_xticks(xs, [k.replace("_", "\n") for k in keys], fontsize=9)
    ax.legend()
    fig.subplots_adjust(left=0.08, right=0.98, top=0.95, bottom=0.22)  # fixed margins: tight_layout costs 0.2 s a figure
    fig.savefig(folder / "regimes.svg")
    plt.close(fig)
    figs.append(("regimes.svg", "How the nominal model's held-out gap is spread over operating regimes: "
                 "a regime whose share of the gap exceeds its share of the samples holds the gap."))
    # 5. ranking (one entry per candidate class)
    rk = result["ranking"]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.barh([_label(e["effect"]) for e in rk][::-1], [e["held_out_excess"] for e in rk][::-1])
    ax.axvline(result["gap_before"]["excess"], color="r", lw=1, label="nominal model")
    ax.set_xlabel("held-out gap above the noise floor (lower is better)")
    ax.legend()
    fig.subplots_adjust(left=0.22, right=0.97, top=0.95, bottom=0.14)  # fixed margins: tight_layout costs 0.2 s a figure
    fig.savefig(folder / "ranking.svg")
    plt.close(fig)
    figs.append(("ranking.svg", "Every candidate class (its best variant), each fitted with the "
                 "recalibration on the training trace(s) and judged on the held-out trace."))
    return figs


def _fmt(v, unit=""):
    if v is None:
        return "-"
    return f"{v:.4g}" + (f" {unit}" if unit and unit != "1" else "")


def _html(result, figs):
    e = html.escape
    r = result
    rows = "".join(
        f"<tr><td>{e(_label(c['effect']))}</td><td>{c['held_out_excess']:.3f}</td><td>{c['shrink']:.2f}</td>"
        f"<td>{e(', '.join(f'{k} = {v:.4g}' for k, v in c['parameters'].items()) or '-')}</td>"
        f"<td>{e(c['evidence'])}</td></tr>" for c in r["ranking"])
    prow = []
    for k, v in r["parameters"].items():
        ci = v.get("ci95")
        pl = v.get("plausible")
        change = "" if v.get("change") is None else f"{100 * v['change']:+.1f} %"
        ci_s = f"{ci[0]:.4g} .. {ci[1]:.4g}" if ci else "-"
        pl_s = f"{pl[0]:.4g} .. {pl[1]:.4g}" if pl else "-"
        prow.append(f"<tr><td>{e(k)}</td><td>{e(v['role'])}</td><td>{e(_fmt(v.get('nominal'), v['unit']))}</td>"
                    f"<td>{e(_fmt(v['value'], v['unit']))}</td><td>{change}</td><td>{e(ci_s)}</td>"
                    f"<td>{e(pl_s)}</td><td>{e('; '.join(v['flags'])) or 'ok'}</td></tr>")
    params = "".join(prow)
    amb = "".join(f"<li>{e(_label(a['effect']))}: {e(a['reason'])}</li>" for a in r["ambiguous_with"]) or "<li>none</li>"
    steps = "".join(f"<li>{i + 1}. {e(_label(s['effect']))} (candidate {e(s['candidate'])}): held-out gap above "
                    f"the floor {s['held_out_excess']:.3f}, shrink {s['shrink']:.2f} of the nominal gap, "
                    f"{100 * s['gain_over_previous']:.0f} % better than the step before</li>"
                    for i, s in enumerate(r.get("effects", []))) or "<li>no effect accepted</li>"
    findings = "".join(f"<li>{e(f)}</li>" for f in r.get("findings", [])) or \
        "<li>every parameter of the chosen model lies in its plausible range and is determined by the data</li>"
    where = r["where"]
    wl = "".join(f"<li>{e(_label(k))}: {100 * v:.0f} % of the gap</li>" for k, v in where["regimes"].items()) \
        or "<li>no regime holds a disproportionate share</li>"
    sig = ", ".join(f"{k} {100 * v:.0f} %" for k, v in where["signals"].items())
    bands = ", ".join(f"{k} {100 * v:.0f} %" for k, v in where["bands"].items())
    rem = r["remaining"]
    rw = rem["where"]
    top_sig = max(rw["signals"], key=rw["signals"].get)
    top_band = max(rw["bands"], key=rw["bands"].get)
    remaining = (f"The chosen model leaves {rem['excess']:.3f} above the noise floor, "
                 f"{100 * rem['share_of_recalibrated']:.0f} % of what the recalibrated nominal model leaves; "
                 f"it lies mostly in {top_sig} ({100 * rw['signals'][top_sig]:.0f} %), in the band {top_band} "
                 f"({100 * rw['bands'][top_band]:.0f} %)"
                 + (", concentrated in " + ", ".join(_label(k) for k in rw["regimes"]) if rw["regimes"] else "")
                 + ".")
    imgs = "".join(f'<figure><img src="{f}" alt="{e(cap)}"><figcaption>Figure {i + 1}. {e(cap)}</figcaption></figure>'
                   for i, (f, cap) in enumerate(figs))
    verdict = " + ".join(_label(s["effect"]) for s in r.get("effects", [])) or _label(r["effect"])
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>Sim-to-real diagnosis</title>
<style>body{{font-family:sans-serif;max-width:1150px;margin:2em auto;color:#222;line-height:1.4}}
table{{border-collapse:collapse;font-size:14px}}td,th{{border:1px solid #ccc;padding:3px 6px}}
figure{{margin:14px 0}}img{{max-width:100%}}figcaption{{font-size:14px;color:#333}}.verdict{{font-size:1.4em}}</style></head><body>
<h1>Sim-to-real gap diagnosis</h1>
<p class="verdict">Verdict: <b>{e(verdict)}</b> (confidence {r['confidence']:.2f})</p>
<p><b>What the confidence means:</b> {e(r['confidence_meaning'])}. Raw score {r['raw_confidence']:.2f}.</p>
<p>{e(r['summary'])}</p>
<p>Held-out gap above the noise floor: {r['gap_before']['excess']:.3f} (nominal model) &rarr; {r['gap_after']['excess']:.3f}
(chosen model {e(_label(r['model']['name']))}); shrink {r['shrink']['overall']:.2f} (raw gap {r['gap_before']['overall']:.3f} &rarr; {r['gap_after']['overall']:.3f},
noise floor {r['noise_floor']['gap']:.3f}). {e(r['units']['gap'])}.</p>
<h2>Effects accepted, in order (forward selection)</h2><ul>{steps}</ul>
<h2>Findings on the parameters</h2><ul>{findings}</ul>
<h2>Ambiguous with</h2><ul>{amb}</ul>
<h2>Where the gap lies (nominal model, held-out data)</h2>
<p>Signals: {e(sig)}.<br>Bands: {e(bands)}.</p><ul>{wl}</ul>
<h2>What is left</h2><p>{e(remaining)}</p>
{imgs}
<h2>Parameters of the chosen model</h2>
<p>Recalibrated nominal parameters and the effect's parameters, fitted together on the training data; 95 % intervals
from the Gauss-Newton covariance, made robust to correlated residuals (sandwich over windows). A value outside its
plausible range (what drawings, gauges and datasheets allow) or poorly determined is flagged, not reported as the rig's value.</p>
<table><tr><th>parameter</th><th>role</th><th>nominal</th><th>fitted</th><th>change</th><th>95 % interval</th><th>plausible</th><th>flag</th></tr>{params}</table>
<h2>Candidates (one entry per class)</h2><table><tr><th>candidate</th><th>held-out gap above floor</th><th>shrink</th><th>effect parameters</th><th>evidence</th></tr>{rows}</table>
<h2>Data</h2><p>{e(r['data']['split'])}; {r['data']['train_windows']} training and {r['data']['held_out_windows']} held-out windows of {r['data']['window_s']:.2f} s; rig {e(r['data']['rig'])}; {r['seconds']:.1f} s.</p>
</body></html>"""


def public(result):
    """The JSON-serialisable part of a diagnosis result."""
    return {k: v for k, v in result.items() if not k.startswith("_")}


TMP_PREFIX = ".diagnosis-"


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale(folder):
    """Remove ``.diagnosis-PID-*`` folders in ``folder`` left by runs that are gone (killed)."""
    removed = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return removed
    for p in entries:
        if not (p.name.startswith(TMP_PREFIX) and p.is_dir()):
            continue
        parts = p.name[len(TMP_PREFIX):].split("-")
        try:
            pid = int(parts[0])
        except ValueError:
            pid = None
        if pid is not None and pid != os.getpid() and _pid_alive(pid):
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


class OutputError(BenchError):
    """The output folder cannot be written (one line naming the path)."""


def prepare_output(out_dir):
    """Check that ``out_dir`` can receive the outputs, before any computation; returns a temp dir.

    The temporary folder is made on the target's own filesystem (inside
    ``out_dir`` when it exists, so a mount point works; else beside it), so
    the final moves never cross filesystems (EXDEV).  Stale temporary folders
    of killed runs are removed first.  Raises :class:`OutputError`.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"--out {out_dir}: exists and is not a directory (--out names a folder)")
    base = out_dir if out_dir.is_dir() else out_dir.parent
    probe = base
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise OutputError(f"--out {out_dir}: {probe} is not a directory")
    try:
        base.mkdir(parents=True, exist_ok=True)
        clean_stale(base)
        tmp = Path(tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{os.getpid()}-", dir=base))
        (tmp / ".probe").write_bytes(b"x")
        (tmp / ".probe").unlink()
    except OSError as exc:
        raise OutputError(f"--out {out_dir}: cannot write there ({exc.strerror or exc})") from None
    return tmp


def write(result, out_dir, tmp=None, export=None):
    """Write diagnosis.json, report.html and the figures into out_dir (and the rig TOML ``export``).

    Everything is produced in a temporary folder first (on the target's
    filesystem) and moved into place only when complete, so a failure leaves
    out_dir as it was.  ``tmp``: the folder from :func:`prepare_output`.
    """
    out_dir = Path(out_dir)
    tmp = prepare_output(out_dir) if tmp is None else Path(tmp)
    try:
        try:
            figs = _figures(result, tmp)
            (tmp / "diagnosis.json").write_text(json.dumps(public(result), indent=2) + "\n", encoding="utf-8")
            (tmp / "report.html").write_text(_html(result, figs), encoding="utf-8")
            ex_tmp = None
            if export is not None:
                from .export import rig_toml
                ex_tmp = tmp / ".export.toml"
                ex_tmp.write_text(rig_toml(result), encoding="utf-8")
            out_dir.mkdir(exist_ok=True)
            for f in tmp.iterdir():
                if f.name != ".export.toml":
                    os.replace(f, out_dir / f.name)
            if ex_tmp is not None:
                export = Path(export)
                try:
                    os.replace(ex_tmp, export)
                except OSError as exc:
                    if exc.errno != errno.EXDEV:
                        raise
                    part = export.with_name(f".{export.name}.part")
                    shutil.copyfile(ex_tmp, part)
                    os.replace(part, export)
        except OSError as exc:
            raise OutputError(f"--out {out_dir}: cannot write the outputs "
                              f"({exc.strerror or exc}{': ' + str(exc.filename) if exc.filename else ''})") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir / "diagnosis.json", out_dir / "report.html"
