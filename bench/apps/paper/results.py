"""Machine-readable outputs of ``bench paper``: ``results.json`` (the headline
table with units, the sentences, the identification, the gains) and
``metrics.csv`` (every run, one row each, the units in the header).

The per-run metrics are stored in SI inside the result; here, as in the
page, they are given in the report's units (:data:`METRIC_COLUMNS`):
position errors in mm, forces in N, times in s, phase in deg, shares in %.
"""
import csv
import io
import json
import math
from pathlib import Path

from hydroservo.controller import DEFAULT_TABLE_F, DEFAULT_TABLE_V

from bench.traces import atomic_write

from .claims import FRICTION_TABLES, claims_json
from .tuning_report import p_tuning_fields, study_json

__all__ = ["METRIC_COLUMNS", "run_row", "metrics_rows", "write_metrics_csv", "results_dict",
           "write_results_json"]


def _force(run):
    return run.item.controller == "force"


def _pos(name, scale=1e3):
    return lambda run: None if _force(run) else _scaled(run.metrics.get(name), scale)


def _frc(name, scale=1.0):
    return lambda run: _scaled(run.metrics.get(name), scale) if _force(run) else None


def _any(name, scale=1.0):
    return lambda run: _scaled(run.metrics.get(name), scale)


def _scaled(v, scale):
    return None if v is None else float(v) * scale


#: (column name, unit, getter(run)) of metrics.csv and of the page's "All runs" table.
METRIC_COLUMNS = (
    ("peak_position_error", "mm", _pos("peak_error")),
    ("rms_position_error", "mm", _pos("rms_error")),
    ("steady_peak_position_error", "mm", _pos("steady_peak_error")),
    ("settling_time", "s", _any("settling_time")),
    ("amplitude_ratio", "1", _any("amplitude_ratio")),
    ("phase_lag", "deg", _any("phase_lag")),
    ("vector_error", "%", _any("vector_error", 100.0)),
    ("peak_force_error", "N", _frc("peak_error")),
    ("rms_force_error", "N", _frc("rms_error")),
    ("rel_rms_force_error", "%", _frc("rel_rms_error", 100.0)),
    ("x_travel", "mm", _any("x_travel", 1e3)),
    ("u_saturated", "%", _any("u_saturated", 100.0)),
    ("run_time", "s", lambda run: float(run.seconds)),
)


def run_row(col, key, run) -> dict:
    """One row of metrics.csv: identity columns, then the METRIC_COLUMNS values.

    Parameters
    ----------
    col : str
        Column: 'nominal' or 'rig'.
    key : str
        Run key.
    run : Run
        The run.
    """
    row = {"column": col, "run": key, "scenario": run.item.scenario,
           "controller": run.item.controller, "friction": run.item.friction,
           "figures": run.item.figures,
           "settings": ";".join(f"{k}={v}" for k, v in run.item.settings)}
    for name, unit, get in METRIC_COLUMNS:
        row[f"{name} [{unit}]"] = get(run)
    return row


def metrics_rows(res) -> list:
    """All runs of a result, as metrics.csv rows.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    return [run_row(col, key, run) for col in ("nominal", "rig", "sim")
            for key, run in res.runs.get(col, {}).items()]


def write_metrics_csv(res, path) -> object:
    """DIR/metrics.csv (written atomically); returns the path.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    path : pathlib.Path
        The file.
    """
    rows = metrics_rows(res)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None or (isinstance(v, float) and not math.isfinite(v)) else v)
                    for k, v in r.items()})
    path = Path(path)
    atomic_write(path, buf.getvalue())
    return path


def _claims_with_study(res):
    rows = claims_json(res)
    for row in rows:
        if row["key"] == "p_tuning":
            row.update(p_tuning_fields(res))
    return rows


def _table_of(res, col):
    """The friction table a column's table runs used: {"v", "g"} (m/s, N)."""
    t = (res.tables or {}).get(col)
    return {"v": list(t["table_v"]), "g": list(t["table_f"])} if t else {}


def results_dict(res) -> dict:
    """The content of results.json.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    idn = res.identification
    pc = res.p_context or {}
    gains = {"P_matched_kP": {"value": res.linear_gains.get("p"), "unit": "1/m",
                              "note": "headline P gain, chosen to match the paper's 0.4 s settling"},
             "PD_kV": {"value": res.linear_gains.get("pd"), "unit": "s/m"}}
    for col, kp in pc.get("paper_kP", {}).items():
        gains[f"P_paper_procedure_kP_{col}"] = {
            "value": kp, "unit": "1/m",
            "note": ("largest scanned kP below the first oscillation at any position that also "
                     "settles both steps (section VIII.B)")}
    return {
        "generated_by": "python -m bench paper",
        "quick": bool(res.quick),
        "seconds": {"value": float(res.seconds), "unit": "s"},
        "rate": {"value": float(res.rate), "unit": "Hz"},
        "effects": res.effects,
        "columns": {"nominal": "nominal model (simulation, sec. IV)",
                    "rig": "emulated rig (experiments, sec. VII-VIII)"},
        "claims": _claims_with_study(res),
        "p_tuning_study": study_json(res),
        "friction_tables": {
            "nominal": {"used_by": "nominal column, table runs", "what": FRICTION_TABLES["nominal"],
                        **_table_of(res, "nominal")},
            "rig": {"used_by": "emulated rig column, table runs", "what": FRICTION_TABLES["rig"],
                    "v": [float(v) for v in idn.table.v], "g": [float(g) for g in idn.table.g]},
            "bench run": {"used_by": "python -m bench run (scenarios with friction = table)",
                          "what": FRICTION_TABLES["bench run"], "v": list(DEFAULT_TABLE_V),
                          "g": list(DEFAULT_TABLE_F)},
            "units": {"v": "m/s", "g": "N"}},
        "differences": [{"section": sec, "text": txt} for sec, txt in res.differences],
        "identification": {
            "identified": idn.identified, "true": idn.true,
            "units": {"beta": "Pa", "c1": "m^3/(s*sqrt(Pa))", "c2": "m^3/(s*sqrt(Pa))",
                      "c3": "m^3/(s*sqrt(Pa))", "c4": "m^3/(s*sqrt(Pa))", "coulomb_pos": "N",
                      "coulomb_neg": "N"},
            "table": {"v": [float(v) for v in idn.table.v], "g": [float(g) for g in idn.table.g],
                      "units": {"v": "m/s", "g": "N"}},
            "slope_number": {"value": float(idn.slope_number), "unit": "1",
                             "note": "Ts*S/m of the steepest table segment"}},
        "gains": gains,
        "fmu_check": res.fmu_check,
        "metrics_units": {name: unit for name, unit, _ in METRIC_COLUMNS},
    }


def _clean(o):
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if hasattr(o, "item") and not isinstance(o, (str, bytes)):
        try:
            return _clean(o.item())
        except (TypeError, ValueError):
            return str(o)
    return o


def write_results_json(res, path) -> object:
    """DIR/results.json (non-finite numbers as null, written atomically); returns the path.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    path : pathlib.Path
        The file.
    """
    path = Path(path)
    atomic_write(path, json.dumps(_clean(results_dict(res)), indent=1) + "\n")
    return path
