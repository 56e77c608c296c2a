"""Recorded traces: the exchange format of ``docs/FORMAT.md``.

A trace is a CSV file (one header line, one row per sample; ``#`` comment
lines before the header are still read, but not written unless asked) with
the required columns ``time, u, x, p1, p2`` in any order, and optional ones
(``x_ref``, ``F_ref``, ``v``, anything else), plus an optional sidecar
``NAME.json`` beside ``NAME.csv`` that holds the metadata, the comments and
the ``units`` of the columns.  Written traces are read as they are by
``fmpy.util.read_csv``, ``numpy.genfromtxt(names=True)`` and pandas.
Gzip-compressed traces (``NAME.csv.gz``, sidecar ``NAME.json``) are read too.

:func:`read_trace` checks a file strictly and raises
:class:`hydroservo.errors.TraceError` naming the file, the column and the
line (1-based, counting comment and header lines) at fault.
:func:`write_trace` writes the format atomically (a temporary file renamed
over the target), so a reader never sees a half-written trace.
"""
from __future__ import annotations

import gzip
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hydroservo.errors import TraceError

__all__ = ["Trace", "read_trace", "write_trace", "atomic_write", "sidecar_path", "REQUIRED",
           "OPTIONAL", "UNITS", "MIN_ROWS", "MAX_BYTES"]

#: Required columns, in the order :func:`write_trace` writes them.
REQUIRED = ("time", "u", "x", "p1", "p2")
#: Optional columns the format names; checked as strictly as the required ones.
OPTIONAL = ("x_ref", "F_ref", "v")
#: Fewest data rows a trace may have.
MIN_ROWS = 10
#: Relative tolerance of the time step's uniformity.
TIME_RTOL = 1e-6
#: Supply pressure (Pa) the unit check assumes when none is given (nominal rig).
NOMINAL_SUPPLY = 6.895e6
#: Largest plausible position, m (the longest stroke the model accepts).
X_MAX = 5.0
#: Largest trace file read, bytes (after decompression): about 2.5M rows of 8 columns.
MAX_BYTES = 256 * 1024 * 1024
#: SI unit of each column the bench writes ("1": dimensionless); the sidecar's ``units``.
UNITS = {"time": "s", "u": "1", "x": "m", "p1": "Pa", "p2": "Pa", "x_ref": "m", "F_ref": "N",
         "v": "m/s", "x_true": "m", "p1_true": "Pa", "p2_true": "Pa", "F": "N", "v_ref": "m/s",
         "a_ref": "m/s2", "j_ref": "m/s3", "F_ref_dot": "N/s", "u_ref": "1", "v_est": "m/s",
         "F_d": "N"}

_POSITION = {"x", "x_ref", "x_true"}
_PRESSURE = {"p1", "p2", "p1_true", "p2_true"}
#: Units pressures are commonly mistaken in, with their size in Pa.
_PRESSURE_UNITS = (("MPa", 1e6), ("bar", 1e5), ("psi", 6894.757), ("kPa", 1e3))


@dataclass
class Trace:
    """One recorded experiment (SI units)."""

    path: Path
    time: np.ndarray
    u: np.ndarray
    x: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    #: every other numeric column by name (x_ref, F_ref, v, ...)
    extra: dict = field(default_factory=dict)
    #: sampling rate from the time step, Hz
    rate: float = 0.0
    #: comment lines before the header, without the leading '#'
    comments: list = field(default_factory=list)
    #: the parsed sidecar NAME.json, or None
    sidecar: dict | None = None
    #: columns left out because they are not numeric (the format ignores them)
    ignored: list = field(default_factory=list)

    @property
    def Ts(self):
        """Sampling period, s."""
        return 1.0 / self.rate

    def __len__(self):
        return len(self.time)

    def column(self, name):
        """Any column by name (required or extra)."""
        if name in REQUIRED:
            return getattr(self, name)
        if name in self.extra:
            return self.extra[name]
        raise TraceError(f"{self.path}: no column '{name}' "
                         f"(has {', '.join(REQUIRED + tuple(self.extra))})")


def sidecar_path(path: str | Path) -> Path:
    """NAME.json beside NAME.csv (or NAME.csv.gz).

    Parameters
    ----------
    path : str or Path
        The trace file.

    Returns
    -------
    Path
        Its sidecar.
    """
    path = Path(path)
    if path.suffix == ".gz":
        path = path.with_suffix("")
    return path.with_suffix(".json")


def _read_text(path):
    """The text of a trace, plain or gzip, with its size bounded by MAX_BYTES."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(2)
            fh.seek(0)
            if head == b"\x1f\x8b":
                try:
                    with gzip.GzipFile(fileobj=fh) as gz:
                        data = gz.read(MAX_BYTES + 1)
                except (OSError, EOFError) as exc:
                    raise TraceError(f"{path}: not a readable gzip file ({exc})") from None
            else:
                data = fh.read(MAX_BYTES + 1)
    except TraceError:
        raise
    except OSError as exc:
        raise TraceError(f"{path}: cannot read trace ({(exc.strerror or str(exc)).lower()})") from None
    if len(data) > MAX_BYTES:
        raise TraceError(f"{path}: more than {MAX_BYTES // 2**20} MiB of text, the limit of a trace; "
                         f"cut it into shorter traces")
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TraceError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


def _guess_pressure_unit(peak, ps):
    """The unit a pressure column peaking at ``peak`` most likely is in."""
    # chamber pressures of a working rig peak between about ps/3 and ps
    target = math.log(ps / 1.7)
    return min(_PRESSURE_UNITS, key=lambda u: abs(math.log(max(peak, 1e-30) * u[1]) - target))[0]


def read_trace(path: str | Path, supply_pressure: float | None = None,
               x_max: float = X_MAX) -> Trace:
    """Read and check one trace; a :class:`TraceError` says what is wrong where.

    Parameters
    ----------
    path : str or Path
        ``NAME.csv`` or ``NAME.csv.gz`` (gzip is recognised by its magic
        bytes), with or without a ``#`` preamble; the sidecar ``NAME.json``
        is read when it is there.
    supply_pressure : float, optional
        Pa, default the nominal rig's; scales the check that pressures are
        in Pa rather than bar, MPa or kPa.
    x_max : float
        Largest plausible position, m (larger looks like mm).

    Returns
    -------
    Trace
        The checked trace in SI units.
    """
    path = Path(path)
    text = _read_text(path)
    lines = text.splitlines()
    comments = []
    i = 0
    while i < len(lines) and (lines[i].startswith("#") or not lines[i].strip()):
        if lines[i].startswith("#"):
            comments.append(lines[i][1:].strip())
        i += 1
    if i == len(lines):
        raise TraceError(f"{path}: no header line (expected columns {', '.join(REQUIRED)})")
    header_line = i + 1
    header = [h.strip() for h in lines[i].split(",")]
    for j, name in enumerate(header):
        if not name:
            raise TraceError(f"{path}, line {header_line}: column {j + 1} of the header has no name")
        if header.index(name) != j:
            raise TraceError(f"{path}, line {header_line}: column '{name}' appears twice in the header")
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise TraceError(f"{path}, line {header_line}: missing required column(s) "
                         f"{', '.join(repr(c) for c in missing)} (header: {', '.join(header)})")
    # drop trailing blank lines; a blank line inside the data is an error
    last = len(lines)
    while last > i + 1 and not lines[last - 1].strip():
        last -= 1
    rows = lines[i + 1:last]
    first_line = i + 2  # file line number of rows[0]
    if len(rows) < MIN_ROWS:
        raise TraceError(f"{path}: only {len(rows)} data row(s); a trace needs at least {MIN_ROWS}")
    ncol = len(header)
    cells = []
    for r, line in enumerate(rows):
        parts = line.split(",")
        if len(parts) != ncol:
            what = "an empty line" if not line.strip() else f"{len(parts)} cells"
            raise TraceError(f"{path}, line {first_line + r}: {what}, the header has {ncol} columns")
        cells.append(parts)
    strict = set(REQUIRED) | set(OPTIONAL)
    data = {}
    ignored = []
    for j, name in enumerate(header):
        col = [row[j] for row in cells]
        try:
            values = np.array(col, dtype=float)
        except ValueError:
            if name not in strict:
                ignored.append(name)  # a non-numeric extra column: the format ignores it
                continue
            for r, cell in enumerate(col):
                try:
                    float(cell)
                except ValueError:
                    raise TraceError(f"{path}, line {first_line + r}, column '{name}': "
                                     f"{cell.strip()!r} is not a number") from None
            raise  # pragma: no cover - numpy and float() disagree
        if name in strict:
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                r = int(bad[0])
                raise TraceError(f"{path}, line {first_line + r}, column '{name}': "
                                 f"{col[r].strip()!r} is not a finite number")
        data[name] = values

    t = data["time"]
    if abs(t[0]) > TIME_RTOL * max(abs(t[1] - t[0]), 1e-300):
        raise TraceError(f"{path}, line {first_line}, column 'time': the first sample is at "
                         f"{t[0]!r} s; a trace starts at time 0")
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0.0)
    if back.size:
        r = int(back[0]) + 1
        raise TraceError(f"{path}, line {first_line + r}, column 'time': {t[r]!r} s is not after "
                         f"the previous sample {t[r - 1]!r} s (time must increase)")
    step = float(np.median(dt))
    # the text's own resolution (e.g. %.6f) bounds how uniform it can look
    decimals = max((len(c[header.index('time')].strip().partition(".")[2]) for c in cells[:50]),
                   default=0)
    resolution = 0.5 * 10.0 ** (-decimals) if decimals else 0.0
    tol = max(TIME_RTOL * step, 2.0 * resolution)
    uneven = np.flatnonzero(np.abs(dt - step) > tol)
    if uneven.size:
        r = int(uneven[0]) + 1
        raise TraceError(f"{path}, line {first_line + r}, column 'time': step {dt[r - 1]:.9g} s from "
                         f"the previous sample differs from the trace's step {step:.9g} s "
                         f"(time must be uniform to {TIME_RTOL:g} of the step)")
    rate = (len(t) - 1) / (t[-1] - t[0])

    ps = NOMINAL_SUPPLY if supply_pressure is None else float(supply_pressure)
    peak = max(float(np.max(np.abs(data["p1"]))), float(np.max(np.abs(data["p2"]))))
    if peak == 0.0:
        raise TraceError(f"{path}, columns 'p1', 'p2': every pressure is 0: the trace holds no "
                         f"pressure measurement (the format wants gauge pressures in Pa)")
    if peak < 1e-3 * ps:
        unit = _guess_pressure_unit(peak, ps)
        raise TraceError(f"{path}, columns 'p1', 'p2': pressures peak at {peak:.6g}, far below the "
                         f"rig's supply of {ps:.4g} Pa: they look like {unit}, the format wants Pa")
    xpeak = float(np.max(np.abs(data["x"])))
    if xpeak > x_max:
        r = int(np.argmax(np.abs(data["x"])))
        raise TraceError(f"{path}, line {first_line + r}, column 'x': {data['x'][r]:.6g} is more than "
                         f"{x_max:g} m: the positions look like mm, the format wants m")
    ubad = np.flatnonzero(np.abs(data["u"]) > 1.0 + 1e-9)
    if ubad.size:
        r = int(ubad[0])
        raise TraceError(f"{path}, line {first_line + r}, column 'u': {data['u'][r]:.6g} is outside "
                         f"[-1, 1] (the valve command is normalised)")

    sidecar = _read_sidecar(path, rate)
    if sidecar is not None:
        more = sidecar.get("comments", [])
        if isinstance(more, str):
            more = [more]
        if not isinstance(more, list):
            raise TraceError(f"{sidecar_path(path)}: comments must be a list of strings")
        comments = comments + [str(c) for c in more]
    extra = {k: v for k, v in data.items() if k not in REQUIRED}
    return Trace(path, t, data["u"], data["x"], data["p1"], data["p2"], extra, rate,
                 comments, sidecar, ignored)


def _read_sidecar(path, rate):
    side = sidecar_path(path)
    if not side.is_file():
        return None
    try:
        meta = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise TraceError(f"{side}: cannot read sidecar ({exc})") from None
    except json.JSONDecodeError as exc:
        raise TraceError(f"{side}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    if not isinstance(meta, dict):
        raise TraceError(f"{side}: the sidecar must be a JSON object, not {type(meta).__name__}")
    if "rate" in meta:
        r = meta["rate"]
        if not isinstance(r, (int, float)) or isinstance(r, bool) or not r > 0:
            raise TraceError(f"{side}: rate = {r!r} is not a positive number (Hz)")
        if abs(r - rate) > TIME_RTOL * rate * 10:
            raise TraceError(f"{side}: rate = {r!r} Hz disagrees with the time step of {path.name} "
                             f"({rate:.9g} Hz)")
    units = meta.get("units", {})
    if not isinstance(units, dict):
        raise TraceError(f"{side}: units must be an object {{column: unit}}, not {type(units).__name__}")
    for col, want in UNITS.items():
        if col in units and col in set(REQUIRED) | set(OPTIONAL) and units[col] != want:
            raise TraceError(f"{side}: units: column '{col}' is in {units[col]!r}; the format "
                             f"wants {want!r} (convert the column)")
    return meta


def _format_of(name, time_fmt):
    if name == "time":
        return time_fmt
    if name in _POSITION:
        return "%.7f"
    if name in _PRESSURE:
        return "%.1f"
    return "%.9g"


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | Path, text: str) -> None:
    """Write text to path through a temporary file renamed over it (never half-written).

    Parameters
    ----------
    path : str or Path
        The file; its folder is made if missing.  The temporary file is in
        the same folder (no rename across file systems).
    text : str
        UTF-8 content.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_trace(path: str | Path, columns: dict, comments: tuple | list = (),
                sidecar: dict | None = None, units: dict | None = None,
                preamble: bool = False) -> Path:
    """Write ``columns`` ({name: 1-D array}) as a trace at ``path``.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    columns : dict
        {name: 1-D array}; required columns first in the format's order,
        then the others in the mapping's order.  Time with 6 decimals (more
        if the step needs them), positions 7 decimals (0.1 um, far below a
        16-bit step of a 1.22 m stroke), pressures 0.1 Pa, anything else 9
        significant digits.
    comments : sequence of str
        Free text; kept in the sidecar's ``comments`` (or as ``#`` lines
        before the header with ``preamble``).
    sidecar : dict, optional
        Metadata written as NAME.json beside the file, with ``units``
        ({column: SI unit}, from :data:`UNITS` and ``units``) added.  A
        sidecar is also written when there are comments.
    units : dict, optional
        Units of columns that :data:`UNITS` does not know.
    preamble : bool
        Write the comments as ``#`` lines (the old layout; fmpy and numpy's
        ``names=True`` do not read it).

    Returns
    -------
    Path
        ``path``.  The sidecar is written first, the CSV last, each
        atomically.
    """
    path = Path(path)
    missing = [c for c in REQUIRED if c not in columns]
    if missing:
        raise TraceError(f"{path}: cannot write a trace without column(s) {', '.join(missing)}")
    names = list(REQUIRED) + [c for c in columns if c not in REQUIRED]
    arrays = [np.asarray(columns[c], dtype=float).ravel() for c in names]
    n = len(arrays[0])
    for name, a in zip(names, arrays):
        if len(a) != n:
            raise TraceError(f"{path}: column '{name}' has {len(a)} values, 'time' has {n}")
        if "," in name or "\n" in name or not name.strip():
            raise TraceError(f"{path}: {name!r} is not a valid column name")
    t = arrays[0]
    time_fmt = "%.6f"
    if n > 1 and np.max(np.abs(t - np.round(t, 6))) > TIME_RTOL * abs(t[1] - t[0]):
        time_fmt = "%.12f"
    row_fmt = ",".join(_format_of(c, time_fmt) for c in names)
    out = []
    lines = [part for line in comments for part in (str(line).splitlines() or [""])]
    if preamble:
        out.extend(f"# {part}".rstrip() for part in lines)
    out.append(",".join(names))
    table = np.column_stack(arrays)
    out.extend(row_fmt % tuple(row) for row in table.tolist())
    out.append("")
    path.parent.mkdir(parents=True, exist_ok=True)
    if sidecar is not None or (lines and not preamble):
        meta = dict(sidecar or {})
        if lines and not preamble:
            meta["comments"] = list(meta.get("comments", [])) + lines
        known = {**UNITS, **(units or {})}
        meta["units"] = {**{c: known[c] for c in names if c in known}, **meta.get("units", {})}
        atomic_write(sidecar_path(path), json.dumps(meta, indent=2, sort_keys=False,
                                                    default=_json_default) + "\n")
    atomic_write(path, "\n".join(out))
    return path


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
