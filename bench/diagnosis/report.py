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


def _figures(result, folder):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arr = result["_arrays"]
    names = {}
    # 1. gap per signal, before and after
    fig, ax = plt.subplots(figsize=(6, 3.2))
    sig = analysis.SIGNALS
    b = [result["gap_before"]["signals"][s] for s in sig]
    a = [result["gap_after"]["signals"][s] for s in sig]
    xs = np.arange(len(sig))
    ax.bar(xs - 0.2, b, 0.4, label="nominal model")
    ax.bar(xs + 0.2, a, 0.4, label=f"with {result['_arrays']['chosen'].replace('_', ' ')}")
    ax.axhline(result["noise_floor"]["gap"], color="k", lw=0.8, ls="--", label="noise floor")
    ax.set_xticks(xs, sig)
    ax.set_ylabel("held-out gap (scaled RMS)")
    ax.legend(fontsize=8)
    ax.set_title("Gap per signal, held-out data")
    fig.tight_layout()
    fig.savefig(folder / "gap_signals.png", dpi=110)
    plt.close(fig)
    names["gap_signals"] = "gap_signals.png"
    # 2. residual spectra
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    f, sb = analysis.spectra(arr["r_before"], arr["Ts"])
    _, sa = analysis.spectra(arr["r_after"], arr["Ts"])
    for i, ax in enumerate(axes):
        ax.semilogy(f, sb[:, i] + 1e-12, label="nominal")
        ax.semilogy(f, sa[:, i] + 1e-12, label="after")
        ax.set_ylabel(f"{sig[i]} residual")
        for lo, hi in analysis.BANDS[1:]:
            ax.axvline(lo, color="0.85", lw=0.6)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("frequency (Hz)")
    axes[0].set_title("Residual spectra (held-out windows, Hann)")
    fig.tight_layout()
    fig.savefig(folder / "spectra.png", dpi=110)
    plt.close(fig)
    names["spectra"] = "spectra.png"
    # 3. regime map
    regimes = analysis.per_regime(arr["r_before"], arr["masks"])
    fig, ax = plt.subplots(figsize=(7, 3.2))
    keys = list(regimes)
    xs = np.arange(len(keys))
    ax.bar(xs - 0.2, [regimes[k]["share_of_samples"] for k in keys], 0.4, label="share of samples")
    ax.bar(xs + 0.2, [regimes[k]["share_of_gap"] for k in keys], 0.4, label="share of gap (nominal)")
    ax.set_xticks(xs, [k.replace("_", "\n") for k in keys], fontsize=7)
    ax.legend(fontsize=8)
    ax.set_title("Where the gap lies: operating regimes")
    fig.tight_layout()
    fig.savefig(folder / "regimes.png", dpi=110)
    plt.close(fig)
    names["regimes"] = "regimes.png"
    # 4. ranking
    rk = result["ranking"]
    fig, ax = plt.subplots(figsize=(7, 3.4))
    ax.barh([e["effect"] for e in rk][::-1], [e["held_out_excess"] for e in rk][::-1])
    ax.axvline(result["gap_before"]["excess"], color="r", lw=1, label="nominal model")
    ax.set_xlabel("held-out excess gap (lower is better)")
    ax.legend(fontsize=8)
    ax.set_title("Candidates")
    fig.tight_layout()
    fig.savefig(folder / "ranking.png", dpi=110)
    plt.close(fig)
    names["ranking"] = "ranking.png"
    # 5. the held-out window with the largest nominal gap
    rb, ra = arr["r_before"], arr["r_after"]
    k = int(np.argmax(np.sum(rb ** 2, axis=(1, 2))))
    t = np.arange(rb.shape[1]) * arr["Ts"]
    fig, axes = plt.subplots(3, 1, figsize=(7, 5.5), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, rb[k, :, i], label="nominal")
        ax.plot(t, ra[k, :, i], label="after")
        ax.set_ylabel(f"{sig[i]} residual")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time in window (s)")
    axes[0].set_title("Held-out window with the largest gap (scaled residuals)")
    fig.tight_layout()
    fig.savefig(folder / "worst_window.png", dpi=110)
    plt.close(fig)
    names["worst_window"] = "worst_window.png"
    return names


def _html(result, figs):
    e = html.escape
    r = result
    rows = "".join(
        f"<tr><td>{e(c['effect'])}</td><td>{c['held_out_excess']:.3f}</td><td>{c['shrink']:.2f}</td>"
        f"<td>{e(', '.join(f'{k}={v:.4g}' for k, v in c['parameters'].items() if k not in RECAL_NAMES) or '-')}</td>"
        f"<td>{e(c['evidence'])}</td></tr>" for c in r["ranking"])
    params = "".join(f"<tr><td>{e(k)}</td><td>{v.get('nominal', float('nan')):.4g}</td><td>{v['value']:.4g}</td>"
                     f"<td>{100 * (v.get('change') or 0):+.1f} %</td></tr>" for k, v in r["parameters"].items())
    amb = "".join(f"<li>{e(a['effect'])}: {e(a['reason'])}</li>" for a in r["ambiguous_with"]) or "<li>none</li>"
    where = r["where"]
    wl = "".join(f"<li>{e(k)}: {100 * v:.0f} % of the gap</li>" for k, v in where["regimes"].items()) \
        or "<li>no regime holds a disproportionate share</li>"
    sig = ", ".join(f"{k} {100 * v:.0f} %" for k, v in where["signals"].items())
    bands = ", ".join(f"{k} {100 * v:.0f} %" for k, v in where["bands"].items())
    imgs = "".join(f'<figure><img src="{f}"><figcaption>{e(n)}</figcaption></figure>' for n, f in figs.items())
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>Sim-to-real diagnosis</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}}
table{{border-collapse:collapse;font-size:13px}}td,th{{border:1px solid #ccc;padding:3px 6px}}
figure{{display:inline-block;margin:6px}}img{{max-width:520px}}.verdict{{font-size:1.4em}}</style></head><body>
<h1>Sim-to-real gap diagnosis</h1>
<p class="verdict">Effect: <b>{e(r['effect'])}</b> (confidence {r['confidence']:.2f})</p>
<p>{e(r['summary'])}</p>
<p>Held-out gap above the noise floor: {r['gap_before']['excess']:.3f} (nominal) &rarr; {r['gap_after']['excess']:.3f};
shrink {r['shrink']['overall']:.2f} (raw gap {r['gap_before']['overall']:.3f} &rarr; {r['gap_after']['overall']:.3f},
noise floor {r['noise_floor']['gap']:.3f}). {e(r['units']['gap'])}.</p>
<h2>Ambiguous with</h2><ul>{amb}</ul>
<h2>Where the gap lies (nominal model, held-out)</h2>
<p>Signals: {e(sig)}.<br>Bands: {e(bands)}.</p><ul>{wl}</ul>
{imgs}
<h2>Ranking</h2><table><tr><th>candidate</th><th>held-out excess gap</th><th>shrink</th><th>effect parameters</th><th>evidence</th></tr>{rows}</table>
<h2>Re-identified nominal parameters</h2><table><tr><th>parameter</th><th>nominal</th><th>identified</th><th>change</th></tr>{params}</table>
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
