"""The report page, DIR/index.html: the headline table, then one section per
group of the paper's figures with its claims, its sentences and its figure
next to them, the identification, and every run with units."""
import html
from pathlib import Path

from hydroservo.friction import slip_force

from bench.traces import atomic_write

from .catalogue import COLUMN_TITLES, FRICTION_LEVELS
from .claims import SECTIONS
from .figures import true_plant
from .results import METRIC_COLUMNS, run_row
from .tuning_report import tuning_html

__all__ = ["write_index"]

_STYLE = ("body{font-family:sans-serif;max-width:1250px;margin:auto;padding:1em;line-height:1.35}"
          "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;"
          "padding:3px 6px;font-size:90%;vertical-align:top}th{background:#eee}"
          "img{max-width:100%}figure{margin:1em 0}figcaption{font-size:95%;color:#333}"
          "section{border-top:2px solid #ddd;margin-top:1.5em}"
          "td.num{text-align:right;white-space:nowrap}"
          "div.wide{overflow-x:auto;max-width:100%}div.wide td,div.wide th{font-size:80%}")


def _table(headers, rows, num_from=None):
    h = "".join(f"<th>{html.escape(x)}</th>" for x in headers)
    body = []
    for r in rows:
        cells = []
        for i, c in enumerate(r):
            cls = " class='num'" if num_from is not None and i >= num_from else ""
            cells.append(f"<td{cls}>{html.escape('' if c is None else str(c))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{h}</tr>{''.join(body)}</table>"


#: Background of each verdict's cell.
_VERDICT_COLOURS = {"reproduced": "#dff0d8", "partly": "#fcf8e3", "not reproduced": "#f2dede",
                    "no paper value": "#f5f5f5"}


def _verdict_cell(r):
    return (f"<td style='background:{_VERDICT_COLOURS.get(r['verdict'], '#fff')}'>"
            f"<b>{html.escape(r['verdict'])}</b><br><small>tolerance: {html.escape(r['tolerance'])}"
            f"<br>{html.escape(r['verdict_note'])}</small></td>")


def _verdict_counts(rows):
    n = {}
    for r in rows:
        n[r["verdict"]] = n.get(r["verdict"], 0) + 1
    told = ", ".join(f"{k} {v}" for v, k in n.items())
    return (f"<p>Verdicts of the {len(rows)} rows: {html.escape(told)} ('no paper value': the "
            f"bench's own context rows). Each verdict names the tolerance that decided it, on the "
            f"emulated rig (the paper's experiments); rows that differ from the paper say why.</p>")


def _claim_rows(rows):
    heads = ["claim", "paper", COLUMN_TITLES["nominal"], COLUMN_TITLES["rig"],
             "verdict (decided on the emulated rig)"]
    h = "".join(f"<th>{html.escape(x)}</th>" for x in heads)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in
                                    (r["claim"], r["paper"], r["nominal"], r["rig"]))
                   + _verdict_cell(r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _num(v, unit, name=""):
    """A metric cell: settling 0 -> "at move end", inf -> "never"."""
    if v is None:
        return "-"
    if name == "settling_time":
        if v == 0.0:
            return "at move end"
        return "never" if v == float("inf") else f"{v:.3f}"
    return f"{v:.4g}"


def _identification(res):
    idn = res.identification
    parts = [
        f"<p>{idn.runs} emulated open-loop runs: the <code>open_loop_sweep</code> scenario (chirp on "
        f"the valve command) for beta and c1..c4 by the least squares of eqs. (19)-(21), and "
        f"constant-command runs at |u| = {', '.join(f'{u:g}' for u in FRICTION_LEVELS)} for the "
        f"friction curve (bench/identification.py). Table observer number Ts*S/m = "
        f"{idn.slope_number:.2f} (limit 1).</p>",
        _table(["parameter", "true (emulator)", "identified", "error"],
               [(k, f"{idn.true[k]:.5g}", f"{idn.identified[k]:.5g}",
                 f"{100 * (idn.identified[k] / idn.true[k] - 1):+.2f} %") for k in idn.identified]),
    ]
    Pt = true_plant(res)
    parts.append(_table(["table breakpoint v, m/s", "identified g_hat, N", "true slip friction, N"],
                        [(f"{v:+.4f}", f"{g:+.1f}",
                          f"{slip_force(float(v), 1 if v > 0 else -1, Pt):+.1f}")
                         for v, g in zip(idn.table.v, idn.table.g)]))
    return "".join(parts)


def _gains(res):
    pc = res.p_context or {}
    kp = res.linear_gains.get("p")
    txt = (f"<p><b>P baseline gain.</b> The headline P results use kP = {kp:g} 1/m, chosen to "
           f"match the paper's 0.4 s settling (the bench's one default, "
           f"<code>hydroservo.controller.CONTROLLER_SETTINGS</code>). The paper's own procedure "
           f"(section VIII.B: raise kP until a step oscillates, keep the value that works at "
           f"every position) run on the bench keeps ")
    items = []
    for col in ("nominal", "rig"):
        k = pc.get("paper_kP", {}).get(col)
        s = pc.get("paper_settling", {}).get(col)
        if k is not None:
            st = ("inside the band when the move ends" if s == 0.0 else f"{s:.3f} s")
            items.append(f"kP = {k:g} 1/m {('on the nominal model' if col == 'nominal' else 'on the emulated rig')}"
                         f" (settling {st})")
    return txt + ("; ".join(items) or "no gain (not measured)") + ".</p>"


def write_index(res, out) -> object:
    """DIR/index.html: claims by section with their figures, identification, all runs.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    out : pathlib.Path
        Output folder.
    """
    out = Path(out)
    eff = "; ".join(f"{n} ({', '.join(f'{k}={v:g}' for k, v in p.items())})"
                    for n, p in res.effects.items()) or "none"
    by_sec = {}
    for r in res.claims:
        by_sec.setdefault(r["section"], []).append(r)
    sent = {}
    for sec, txt in res.differences:
        sent.setdefault(sec, []).append(txt)
    figs = {}
    for name, cap, sec in res.figures:
        figs.setdefault(sec, []).append((name, cap))
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        "<title>Sohl &amp; Bobrow (1999) reproduced</title>",
        f"<style>{_STYLE}</style></head><body>",
        "<h1>Experiments and Simulations on the Nonlinear Control of a Hydraulic Servosystem "
        "(Sohl &amp; Bobrow, IEEE TCST 1999): reproduced on the bench</h1>",
        f"<p>Generated by <code>python -m bench paper</code> in {res.seconds:.0f} s"
        f"{' (reduced catalogue: --quick)' if res.quick else ''}. Every run is the in-process "
        f"closed loop (the kernels the FMUs run), sampled at {res.rate:g} Hz, with the "
        f"held-input form of eq. (10) (controller setting sampling = 1). Machine-readable: "
        f"<a href='results.json'>results.json</a> (headline table with units), "
        f"<a href='metrics.csv'>metrics.csv</a> (every run). Units throughout: positions and "
        f"position errors in mm, forces in N, times in s, phase in deg, pressures in kPa.</p>",
        "<ul><li><b>nominal model</b> (the paper's simulation, section IV): nominal rig, ideal "
        "sensors, controller with perfect knowledge.</li>"
        f"<li><b>emulated rig</b> (the paper's experiments, sections VII-VIII): effects "
        f"{html.escape(eff)}; sensors with noise and 16-bit quantisation; the controller uses the "
        "identified beta, c1..c4, Coulomb levels and (piecewise runs) the identified friction "
        "table.</li><li>Figs. 3-4: nominal rig with the Fig. 6 friction (stiction effect), ideal "
        "sensors.</li></ul>",
        "<h2>Headline claims</h2>",
        _verdict_counts(res.claims),
        _claim_rows(res.claims),
        _gains(res),
    ]
    for sec, title in SECTIONS:
        parts.append(f"<section id='{sec}'><h2>{html.escape(title)}</h2>")
        if sec in by_sec:
            parts.append(_claim_rows(by_sec[sec]))
        if sec in sent:
            parts.append("<ul>" + "".join(f"<li>{html.escape(s)}</li>" for s in sent[sec]) + "</ul>")
        if sec == "identification":
            parts.append(_identification(res))
        if sec == "tuning":
            parts.append(tuning_html(res))
        for name, cap in figs.get(sec, []):
            parts.append(f"<figure><img src='{html.escape(name)}' alt='{html.escape(cap)}'>"
                         f"<figcaption>{html.escape(cap)}</figcaption></figure>")
        parts.append("</section>")
    if res.fmu_check:
        fc = res.fmu_check
        if "error" in fc:
            parts.append(f"<p>FMU check ({html.escape(fc['scenario'])}): skipped: "
                         f"{html.escape(fc['error'])}</p>")
        else:
            parts.append(f"<p>FMU check: {html.escape(fc['scenario'])} on the nominal model through "
                         f"the FMUs and in process, largest relative difference "
                         + ", ".join(f"{k} {v:.1e}" for k, v in fc["diff"].items()) + "</p>")
    parts.append("<section id='runs'><h2>All runs</h2>")
    heads = ["column", "run", "scenario", "controller", "friction", "paper"]
    heads += [f"{name.replace('_', ' ')} [{unit}]" for name, unit, _ in METRIC_COLUMNS]
    rows = []
    for col in ("nominal", "rig", "sim"):
        for key, run in res.runs[col].items():
            r = run_row(col, key, run)
            rows.append([col, key, run.item.scenario, run.item.controller, run.item.friction,
                         run.item.figures]
                        + [_num(r[f"{name} [{unit}]"], unit, name) for name, unit, _ in METRIC_COLUMNS])
    parts.append("<div class='wide'>" + _table(heads, rows, num_from=6) + "</div>")
    parts.append("<p>settling time: \"at move end\" = inside the 2 % band when the move ends; "
                 "\"never\" = not inside the band within the run. '-': the metric does not apply "
                 "to the run.</p></section>")
    parts.append("</body></html>")
    path = out / "index.html"
    atomic_write(path, "\n".join(parts))
    return path
