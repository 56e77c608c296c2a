"""Closed-loop records (hydroservo.closed_loop.COLUMNS) as traces in the exchange format."""
from hydroservo.closed_loop import COLUMNS

#: record columns written to a trace: the sensors' view plus the references
TRACE_COLUMNS = ("time", "u", "x", "p1", "p2", "x_ref", "F_ref")


def record_columns(rec, names=TRACE_COLUMNS):
    """{column: array} of a record."""
    return {name: rec[:, COLUMNS.index(name)] for name in names}


def write_record(path, rec, rig, scenario, controller=None, notes=""):
    """Write a record as a trace CSV (what the sensors gave) with its JSON sidecar."""
    from bench.traces import write_trace
    sidecar = {"experiment": scenario.name, "rate": rig["rate"],
               "controller": controller or scenario.controller,
               "description": scenario.description, "notes": notes}
    write_trace(path, record_columns(rec), comments=[f"scenario {scenario.name}: {scenario.description}"],
                sidecar=sidecar)
