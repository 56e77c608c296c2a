"""The report's figures in the manner of the paper's Figs. 3-26 (PNG, 2x resolution;
1x for the reduced catalogue).

Units as in the rest of the report: positions and position errors in mm,
forces in N, pressures in kPa, time in s.
"""
import numpy as np
from hydroservo.friction import slip_force
from hydroservo.rig import nominal_rig

from bench.metrics import COL

from .catalogue import COLUMN_TITLES, FORCE_FREQS, POSITION_FREQS, fmt_freq
from .claims import FRICTION_TABLES, PAPER, fmt_value
from .claims import S as SETTLING_Q
from .measures import WAVE_DETECT
from .tuning import END_ZONE

__all__ = ["DPI", "DPI_QUICK", "write_figures", "tuning_figure", "true_plant"]

#: Resolution of the PNGs: 2x the 80 dpi of a screen figure (the reduced
#: catalogue, --quick, writes them at 1x: a quick look, a quarter of the pixels).
DPI = 160
DPI_QUICK = 80


def _plt():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    plt.rcParams.update({"font.size": 10, "legend.fontsize": 9, "axes.titlesize": 10,
                         "axes.labelsize": 10})
    return plt


def _save(fig, path, dpi=DPI):
    plt = _plt()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _col(rec, name):
    return rec[:, COL[name]]


def _pos_panel(ax, run, ref=True, nominal=None, title=None):
    r = run.record
    t = _col(r, "time")
    if ref:
        ax.plot(t, 1e3 * _col(r, "x_ref"), "k--", lw=0.9, label="x_d")
    if nominal is not None:
        ax.plot(_col(nominal.record, "time"), 1e3 * _col(nominal.record, "x_true"), color="0.6",
                lw=0.8, label="x (nominal model)")
    ax.plot(t, 1e3 * _col(r, "x_true"), lw=1.0, color="C0", label="x")
    ax.set_ylabel("position, mm")
    ax.set_title(title or "", fontsize=10)
    ax.grid(True, lw=0.3)


def write_figures(res, out, say=None, dpi=None) -> list:
    """The PNGs of the report (2x resolution); returns [(file name, caption, section)].

    Parameters
    ----------
    res : PaperResult
        The measured result.
    out : pathlib.Path
        Output folder.
    say : callable or None
        Progress function.
    dpi : int or None
        Resolution (None: DPI, DPI_QUICK for a quick result).
    """
    plt = _plt()
    figs = []
    R, N, S = res.runs["rig"], res.runs["nominal"], res.runs["sim"]

    if dpi is None:
        dpi = DPI_QUICK if res.quick else DPI

    def add(name, fig, caption, section):
        _save(fig, out / name, dpi)
        figs.append((name, caption, section))
        if say:
            say(f"paper: figure {name}", flush=True)

    # Figs. 3-4
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True, constrained_layout=True)
    for j, (key, lab) in enumerate((("sim_2hz_none", "g_hat = 0 (Fig. 3)"),
                                    ("sim_2hz_table75", "g_hat = 75 % of actual friction (Fig. 4)"))):
        run = S[key]
        _pos_panel(axes[0, j], run, title=f"simulation with the Fig. 6 friction: {lab}")
        r = run.record
        axes[1, j].plot(_col(r, "time"), 1e3 * (_col(r, "x_true") - _col(r, "x_ref")), color="C3", lw=1)
        axes[1, j].set_ylabel("error, mm")
        axes[1, j].set_xlabel("time, s")
        axes[1, j].grid(True, lw=0.3)
    axes[0, 0].legend(fontsize=10)
    add("fig03_04_simulated_friction.png", fig,
        "Figs. 3-4: simulated 2 Hz position tracking on a plant with the Fig. 6 friction, "
        "friction estimate g_hat = 0 versus 75 % of the actual friction.", "sim")

    # Figs. 7-10
    fig, axes = plt.subplots(len(FORCE_FREQS), 2, figsize=(12, 10), constrained_layout=True)
    for i, f in enumerate(FORCE_FREQS):
        k = f"force_{fmt_freq(f)}"
        r, rn = R[k].record, N[k].record
        t = _col(r, "time")
        ax = axes[i, 0]
        ax.plot(t, _col(r, "F_ref"), "k--", lw=0.9, label="F_d")
        ax.plot(_col(rn, "time"), _col(rn, "F"), color="0.6", lw=0.8, label="F (nominal model)")
        ax.plot(t, _col(r, "F"), lw=0.9, color="C0", label="F (emulated rig)")
        ax.set_ylabel("force, N")
        ax.set_title(f"{R[k].item.figures}: force tracking {f:g} Hz", fontsize=10)
        ax.grid(True, lw=0.3)
        ax = axes[i, 1]
        p1 = _col(r, "p1")
        ax.plot(t, (p1 - np.mean(p1)) / 1e3, lw=0.7, color="C1", label="p1 - mean (emulated, measured)")
        p1n = _col(rn, "p1")
        ax.plot(_col(rn, "time"), (p1n - np.mean(p1n)) / 1e3, lw=0.7, color="0.5", label="nominal")
        ax.set_ylabel("kPa")
        ax.set_title("cap-end pressure (mean removed)", fontsize=10)
        ax.grid(True, lw=0.3)
    axes[0, 0].legend(fontsize=10)
    axes[0, 1].legend(fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("time, s")
    add("fig07_10_force_tracking.png", fig,
        "Figs. 7-10: force tracking at 2, 6, 20 and 30 Hz (left) and the cap-end pressure "
        "with the line waves of the emulated rig (right).", "force")

    # pressure spectrum
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    for col, kind, style in (("rig", "measured", "C0-"), ("rig", "true", "C3-"),
                             ("nominal", "true", "0.5")):
        w = res.waves[col][kind]
        hz = f"peak {w['hz']:.0f} Hz, x{w['ratio']:.1f}"
        if style.startswith("C"):
            ax.semilogy(w["f"], w["S"], style, lw=1, label=f"{col}, {kind} pressures ({hz})")
        else:
            ax.semilogy(w["f"], w["S"], color=style, lw=1, label=f"{col}, {kind} pressures ({hz})")
    ax.axvline(PAPER["wave_hz"], color="k", ls=":", lw=0.8, label="paper: 195 Hz")
    ax.axhline(WAVE_DETECT, color="k", ls="--", lw=0.6, label="detection threshold")
    ax.set_xlabel("frequency, Hz")
    ax.set_ylabel("PSD / median (averaged)")
    ax.set_title("pressure spectra of the four force tests (p1 and p2, drive harmonics masked)",
                 fontsize=10)
    ax.legend(fontsize=10)
    ax.grid(True, lw=0.3)
    add("pressure_spectrum.png", fig, "Combined spectra of the chamber pressures in the force "
        "tests: measured (noise, 16 bits) and true on the emulated rig, and the nominal model; "
        "the line mode of the emulated rig is the peak near 195 Hz.", "waves")

    # Figs. 11-13
    fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True, constrained_layout=True)
    for j, (key, lab) in enumerate((("sine_2hz_none", "Fig. 11: no friction estimate"),
                                    ("sine_2hz_coulomb", "Fig. 12: Coulomb only"),
                                    ("sine_2hz_table", "Fig. 13: piecewise table (identified)"))):
        _pos_panel(axes[0, j], R[key], title=lab)
        for col, c, lw in (("nominal", "0.6", 0.8), ("rig", "C3", 1.0)):
            r = res.runs[col][key].record
            axes[1, j].plot(_col(r, "time"), 1e3 * (_col(r, "x_true") - _col(r, "x_ref")), color=c, lw=lw,
                            label=COLUMN_TITLES[col].split(" (")[0])
        axes[1, j].set_ylabel("error, mm")
        axes[1, j].set_xlabel("time, s")
        axes[1, j].grid(True, lw=0.3)
    axes[0, 0].legend(fontsize=10)
    axes[1, 0].legend(fontsize=10)
    add("fig11_13_friction_estimates.png", fig,
        "Figs. 11-13: proposed controller at 2 Hz on the emulated rig with no friction estimate, "
        "Coulomb only and the identified piecewise table; errors on both columns (the nominal "
        "column's table is " + FRICTION_TABLES["nominal"] + "; 'bench run' uses "
        + FRICTION_TABLES["bench run"] + ").", "friction")

    # Figs. 14-15
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.5), constrained_layout=True)
    for j, key in enumerate(("sine_2hz_p", "sine_2hz_pd")):
        _pos_panel(axes[j], R[key], nominal=N[key],
                   title=f"{R[key].item.figures}: {key.split('_')[-1].upper()} controller, 2 Hz")
        axes[j].set_xlabel("time, s")
    axes[0].legend(fontsize=10)
    add("fig14_15_p_pd.png", fig, "Figs. 14-15: P and PD controllers tracking the 0.51 cm sine at 2 Hz.", "linear")

    # Figs. 13, 16-19 and a frequency response
    fig, axes = plt.subplots(3, 2, figsize=(12, 9), constrained_layout=True)
    for i, f in enumerate(POSITION_FREQS):
        ax = axes.flat[i]
        k = f"sine_{fmt_freq(f)}_table"
        _pos_panel(ax, R[k], nominal=N[k], title=f"{R[k].item.figures}: proposed controller {f:g} Hz")
        t = _col(R[k].record, "time")
        ax.set_xlim(max(t[-1] - 3.0 / f, 0.0), t[-1])
    axes.flat[0].legend(fontsize=10)
    ax = axes.flat[5]
    for col, mk in (("nominal", "o--"), ("rig", "s-")):
        ar = [res.m(col, f"sine_{fmt_freq(f)}_table", "amplitude_ratio") for f in POSITION_FREQS]
        ax.plot(POSITION_FREQS, ar, mk, label=f"amplitude ratio, {col}")
    ax2 = ax.twinx()
    for col, mk in (("nominal", "o:"), ("rig", "s:")):
        lag = [res.m(col, f"sine_{fmt_freq(f)}_table", "phase_lag") for f in POSITION_FREQS]
        ax2.plot(POSITION_FREQS, lag, mk, color="C3", alpha=0.7, label=f"phase lag, {col}")
    ax.set_xlabel("frequency, Hz")
    ax.set_ylabel("amplitude ratio")
    ax2.set_ylabel("phase lag, deg", color="C3")
    ax.axvline(PAPER["degrade_above_hz"], color="k", ls=":", lw=0.8)
    ax.legend(fontsize=9, loc="lower left")
    ax.grid(True, lw=0.3)
    ax.set_title("amplitude ratio and phase lag (fundamental)", fontsize=10)
    add("fig13_16_19_bandwidth.png", fig,
        "Figs. 13, 16-19: proposed controller at 2, 4, 6, 8.5 and 11.5 Hz (last periods), and "
        "the amplitude ratio and phase lag per frequency in both columns.", "bandwidth")

    # Figs. 20-23
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), constrained_layout=True)
    for i, rise in enumerate(("0.15s", "0.11s")):
        for j, ctrl in enumerate(("p", "proposed")):
            k = f"step_{rise}_{ctrl}"
            ax = axes[i, j]
            _pos_panel(ax, R[k], nominal=N[k],
                       title=f"{R[k].item.figures}: {'P' if ctrl == 'p' else 'proposed'} controller, "
                             f"smooth step, T = {rise[:-1]} s;\nsettling (rig): "
                             f"{fmt_value(R[k].metrics['settling_time'], SETTLING_Q)}")
            ax.set_xlim(0.0, 1.2)
            ax.set_xlabel("time, s")
    axes[0, 0].legend(fontsize=10)
    add("fig20_23_steps.png", fig, "Figs. 20-23: smooth steps (7th-order polynomial) with rise "
        "times 0.15 s and 0.11 s, P controller versus proposed controller (first move shown).",
        "steps")

    # Figs. 24-26
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True, constrained_layout=True)
    r = R["path_p"].record
    axes[0].plot(_col(r, "time"), 1e3 * _col(r, "x_ref"), "k", lw=1)
    axes[0].set_ylabel("x_d, mm")
    axes[0].set_title("Fig. 24: desired path", fontsize=10)
    for ax, key, lab in ((axes[1], "path_p", "Fig. 25: P controller"),
                         (axes[2], "path_proposed", "Fig. 26: proposed controller")):
        for col, c, lw in (("nominal", "0.6", 0.8), ("rig", "C3", 1.0)):
            rr = res.runs[col][key].record
            ax.plot(_col(rr, "time"), 1e3 * (_col(rr, "x_true") - _col(rr, "x_ref")), color=c, lw=lw,
                    label=f"{col}: peak {1e3 * res.m(col, key, 'peak_error'):.3f} mm")
        ax.set_ylabel("position error, mm")
        ax.set_title(lab, fontsize=10)
        ax.legend(fontsize=10)
    for ax in axes:
        ax.grid(True, lw=0.3)
    axes[-1].set_xlabel("time, s")
    add("fig24_26_path.png", fig, "Figs. 24-26: the path and the position error of the P and "
        "the proposed controller.", "path")

    if res.tuning:
        add("p_tuning_stroke.png", tuning_figure(res, plt),
            "P tuning along the stroke (section VIII.B): the friction-limited threshold kP of the "
            "1 cm tuning step on the nominal model (with the step's size and direction, the "
            "Coulomb level and the emulated rig), omega_h and Kv of the plant linearized at rest, "
            "and the step's ring against the velocity at which an oscillation outgrows Coulomb "
            "friction; shaded: where the paper saw the oscillation first.", "tuning")

    # identification: friction curve
    idn = res.identification
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    Ptrue = true_plant(res)
    vv = np.concatenate([-np.geomspace(0.2, 1e-4, 200), np.geomspace(1e-4, 0.2, 200)])
    ax.plot(vv, [slip_force(float(v), 1 if v > 0 else -1, Ptrue) for v in vv], color="0.5",
            lw=1, label="true slip friction (emulator)")
    pts = idn.table.points
    ax.plot([p.v for p in pts if p.used], [p.g for p in pts if p.used], "o", color="C0",
            label="constant-command runs (used)")
    ax.plot([p.v for p in pts if not p.used], [p.g for p in pts if not p.used], "x", color="C0",
            label="stick-slip runs (time averages, not used)")
    ax.plot(idn.table.v, idn.table.g, "-", color="C3", lw=1.2, label="identified table g_hat")
    ax.set_xscale("symlog", linthresh=1e-3)
    ax.set_xlabel("piston velocity, m/s")
    ax.set_ylabel("friction force, N")
    ax.set_title("Fig. 6 on the emulated rig: friction versus velocity", fontsize=10)
    ax.legend(fontsize=10)
    ax.grid(True, lw=0.3)
    add("fig06_friction_identified.png", fig, "Fig. 6: friction force versus piston velocity on "
        "the emulated rig: constant-command runs, the identified table and the true curve.",
        "identification")
    return figs


def _threshold_axis(ax, tu, scans, title):
    """Thresholds (1/m, log) against position (mm); inf drawn as a triangle at the top."""
    top = tu["gains"][-1] * 1.25
    for lab, ku, style in scans:
        xs = sorted(ku)
        y = [ku[x] if np.isfinite(ku[x]) else np.nan for x in xs]
        ax.plot([1e3 * x for x in xs], y, style.get("fmt", "o-"), label=lab,
                **{k: v for k, v in style.items() if k != "fmt"})
        none = [1e3 * x for x in xs if not np.isfinite(ku[x])]
        if none:
            ax.plot(none, [top] * len(none), "^", color=style.get("color", "k"), ms=7)
    s_mm = 1e3 * tu["stroke"]
    z = 1e3 * END_ZONE
    ax.axvspan(0, z, color="C1", alpha=0.12, lw=0)
    ax.axvspan(s_mm - z, s_mm, color="C1", alpha=0.12, lw=0,
               label="paper: oscillates first near the ends")
    ax.set_yscale("log")
    ax.set_yticks(tu["gains"][::2])
    ax.set_yticklabels([f"{g:g}" for g in tu["gains"][::2]])
    ax.minorticks_off()
    ax.set_ylim(tu["gains"][0] * 0.8, top * 1.15)
    ax.set_xlim(0, s_mm)
    ax.set_xlabel("piston position x, mm")
    ax.set_ylabel("threshold kP, 1/m")
    ax.set_title(title + " (triangle: none up to " + f"{tu['gains'][-1]:g} 1/m)", fontsize=10)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=9, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)


def tuning_figure(res, plt=None) -> object:
    """The P-tuning figure (2 x 2): thresholds along the stroke with the step's variations
    and the rig, with the Coulomb levels; omega_h and Kv; ring and friction velocities.

    Parameters
    ----------
    res : PaperResult
        The measured result (with its ``tuning`` study).
    plt : module or None
        matplotlib.pyplot (default: the report's).
    """
    plt = plt or _plt()
    tu = res.tuning
    fig, axes = plt.subplots(2, 2, figsize=(13, 10), constrained_layout=True)
    scans = [("nominal, 1 cm towards mid-stroke", tu["baseline"], {"color": "k", "lw": 2})]
    for (lab, v), c in zip(tu["steps"].items(), ("C0", "C2", "C4", "C5")):
        scans.append((lab, v["ku"], {"color": c, "fmt": "o--", "lw": 1, "ms": 4}))
    rig = ((res.p_context or {}).get("ku") or {}).get("rig")
    if rig:
        scans.append(("emulated rig (effects, sensors)", rig, {"color": "C3", "fmt": "s", "ms": 8}))
    _threshold_axis(axes[0, 0], tu, scans, "threshold of the tuning step: size, direction, rig")
    cscans = []
    for (k, ku), c in zip(sorted(tu["coulomb"].items()), ("C9", "C0", "k", "C3")):
        lab = {0.0: "Fc = 0 (at the lowest gain: an upper bound)", 1.0: "Fc (the rig's, 400 N)"}
        cscans.append((lab.get(k, f"{k:g} Fc"), ku, {"color": c, "lw": 2 if k == 1.0 else 1}))
    _threshold_axis(axes[0, 1], tu, cscans, "threshold of the 1 cm step: Coulomb level")
    lin = tu["linear"]
    xs = sorted(lin)
    xmm = [1e3 * x for x in xs]
    ax = axes[1, 0]
    h1 = ax.plot(xmm, [lin[x]["f_h"] for x in xs], "o-", color="C0", label="f_h = omega_h / 2 pi")
    ax.set_ylabel("hydraulic natural frequency f_h, Hz", color="C0")
    ax2 = ax.twinx()
    h2 = ax2.plot(xmm, [lin[x]["Kv"]["mean"] for x in xs], "s-", color="C3", label="Kv = z / k_h (mean)")
    h3 = ax2.plot(xmm, [lin[x]["Kv"]["extend"] for x in xs], ":", color="C3", label="Kv, u > 0 branch")
    h4 = ax2.plot(xmm, [lin[x]["Kv"]["retract"] for x in xs], "--", color="C3", label="Kv, u < 0 branch")
    ax2.set_ylabel("velocity gain Kv, m/s per unit command", color="C3")
    ax2.set_ylim(0.0, 0.6)
    ax.set_xlabel("piston position x, mm")
    ax.set_title("linearized at rest: omega_h rises towards the stops, Kv hardly moves", fontsize=10)
    ax.legend(handles=h1 + h2 + h3 + h4, fontsize=9, loc="upper center")
    ax.grid(True, lw=0.3)
    ax.set_xlim(0, 1e3 * tu["stroke"])
    ax = axes[1, 1]
    ax.plot(xmm, [1e3 * tu["ring"][x] for x in xs], "o-", color="C2", label="the step's ring (fast velocity)")
    ax.plot(xmm, [1e3 * lin[x]["v_friction"] for x in xs], "s--", color="C1",
            label="2 Fc / (pi m sigma): outgrows Coulomb friction")
    ax.set_ylabel("velocity amplitude, mm/s")
    ax.set_xlabel("piston position x, mm")
    ax.set_title(f"at kP = {tu['kP']:g} 1/m: linear growth sigma "
                 f"{min(lin[x]['growth']['nominal'] for x in xs):.1f}-"
                 f"{max(lin[x]['growth']['nominal'] for x in xs):.1f} 1/s", fontsize=10)
    ax.set_ylim(bottom=0.0)
    ax.set_xlim(0, 1e3 * tu["stroke"])
    ax.legend(fontsize=9, loc="center")
    ax.grid(True, lw=0.3)
    return fig


def true_plant(res) -> object:
    """The rig column's plant vector (for the true friction curve).

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    from bench.emulator import apply_effects
    P, _ = apply_effects(nominal_rig().plant_vector(), res.effects)
    return P
