"""Closed-loop records (hydroservo.closed_loop.COLUMNS) as traces in the exchange format."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from hydroservo.closed_loop import COLUMNS

__all__ = ["TRACE_COLUMNS", "record_columns", "write_record", "file_sha256"]

#: record columns written to a trace: the sensors' view plus the references
TRACE_COLUMNS = ("time", "u", "x", "p1", "p2", "x_ref", "F_ref")


def record_columns(rec: np.ndarray, names: tuple = TRACE_COLUMNS) -> dict:
    """{column: array} of a record.

    Parameters
    ----------
    rec : numpy.ndarray
        A record (n_samples, len(COLUMNS)).
    names : tuple of str
        Columns to take.

    Returns
    -------
    dict
        {name: 1-D array}.
    """
    return {name: rec[:, COLUMNS.index(name)] for name in names}


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (ties the files of one output set together).

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    str
        64 hex digits.
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_record(path: str | Path, rec: np.ndarray, rig, scenario, controller: str | None = None,
                 notes: str = "") -> Path:
    """Write a record as a trace CSV (what the sensors gave) with its JSON sidecar.

    Parameters
    ----------
    path : str or Path
        The CSV; the sidecar is NAME.json beside it.
    rec : numpy.ndarray
        The record.
    rig : hydroservo.rig.Rig
        The rig (its sampling rate goes into the sidecar).
    scenario : bench.experiment.scenarios.Scenario
        The experiment.
    controller : str, optional
        The law that ran (default the scenario's).
    notes : str
        Free text for the sidecar.

    Returns
    -------
    Path
        ``path``.
    """
    from bench.traces import write_trace
    sidecar = {"experiment": scenario.name, "rate": rig["rate"],
               "controller": controller or scenario.controller,
               "description": scenario.description, "notes": notes}
    return write_trace(path, record_columns(rec),
                       comments=[f"scenario {scenario.name}: {scenario.description}"],
                       sidecar=sidecar)
