"""The trace format (shared/data/FORMAT.md): reading, writing, every error."""
import json
from pathlib import Path

import numpy as np
import pytest
from hydroservo.errors import TraceError

from bench.traces import MIN_ROWS, REQUIRED, read_trace, sidecar_path, write_trace

#: ../shared beside the checkout (CI lays a copy there); when it is there the examples must be
SHARED = Path(__file__).resolve().parents[1].parent / "shared"
EXAMPLES = SHARED / "data" / "examples"
EXCITE = sorted(EXAMPLES.glob("*/excite.csv")) if SHARED.is_dir() else []
needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason="../shared is not beside the checkout")


@needs_shared
def test_shared_examples_are_there():
    """With ../shared present a missing example is a failure, not a silent skip."""
    assert len(EXCITE) >= 9, f"{EXAMPLES}: expected the nine example traces, found {len(EXCITE)}"


def columns(n=50, rate=500.0):
    t = np.arange(n) / rate
    rng = np.random.default_rng(1)
    q = 1.22 / 65536
    return {
        "time": t,
        "u": np.round(0.1 * np.sin(7 * t), 6),
        "x": np.round((0.61 + 0.01 * np.sin(3 * t)) / q) * q,
        "p1": 3.1e6 + 1e5 * rng.standard_normal(n),
        "p2": 4.1e6 + 1e5 * rng.standard_normal(n),
        "x_ref": 0.61 + 0.01 * np.sin(3 * t),
        "F_d": 100.0 * np.cos(3 * t),
    }


def write_csv(path, header, rows, comments=()):
    lines = [f"#{c}" for c in comments] + [header] + rows
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def good_rows(n=20, step=0.002):
    return [f"{k * step:.6f},0.01,0.61,3100000.0,4100000.0" for k in range(n)]


@needs_shared
@pytest.mark.parametrize("path", EXCITE, ids=lambda p: p.parent.name)
def test_example_traces_read(path):
    tr = read_trace(path)
    assert tr.rate == pytest.approx(500.0, rel=1e-9)
    assert len(tr) == 7000
    assert tr.time[0] == 0.0 and tr.time[-1] == pytest.approx(13.998)
    assert "x_ref" in tr.extra
    assert 1e6 < np.max(tr.p1) < 7e6
    assert np.all(np.abs(tr.u) <= 1.0)


def test_roundtrip_preserves_values_and_quantisation(tmp_path):
    cols = columns()
    side = {"experiment": "unit test", "rate": 500.0}
    p = write_trace(tmp_path / "a.csv", cols, comments=["made by a test", "second line"],
                    sidecar=side)
    tr = read_trace(p)
    assert tr.comments == ["made by a test", "second line"]
    # metadata, comments and units live in the sidecar; the CSV starts with its header
    assert tr.sidecar == {**side, "comments": ["made by a test", "second line"],
                          "units": {"time": "s", "u": "1", "x": "m", "p1": "Pa", "p2": "Pa",
                                    "x_ref": "m", "F_d": "N"}}
    assert p.read_text().splitlines()[0] == "time,u,x,p1,p2,x_ref,F_d"
    assert tr.rate == pytest.approx(500.0, rel=1e-12)
    np.testing.assert_array_equal(tr.time, cols["time"])
    np.testing.assert_array_equal(tr.u, cols["u"])
    # positions keep 0.1 um: every 16-bit level of a 1.22 m range stays distinct and exact
    q = 1.22 / 65536
    np.testing.assert_allclose(tr.x, cols["x"], atol=5e-8, rtol=0)
    np.testing.assert_array_equal(np.round(tr.x / q), np.round(cols["x"] / q))
    np.testing.assert_allclose(tr.p1, cols["p1"], atol=0.05, rtol=0)
    np.testing.assert_allclose(tr.extra["F_d"], cols["F_d"], rtol=1e-8)
    # required columns first in the format's order, extras after
    header = [ln for ln in p.read_text().splitlines() if not ln.startswith("#")][0]
    assert header.split(",") == list(REQUIRED) + ["x_ref", "F_d"]
    # no temporary files left behind
    assert sorted(f.name for f in tmp_path.iterdir()) == ["a.csv", "a.json"]


def test_write_reorders_required_columns(tmp_path):
    cols = columns()
    shuffled = {k: cols[k] for k in ("x_ref", "p2", "x", "time", "u", "p1")}
    tr = read_trace(write_trace(tmp_path / "b.csv", shuffled))
    assert list(tr.extra) == ["x_ref"]
    assert tr.sidecar is None


@needs_shared
def test_example_roundtrip(tmp_path):
    a = read_trace(EXCITE[0])
    cols = {"time": a.time, "u": a.u, "x": a.x, "p1": a.p1, "p2": a.p2, **a.extra}
    b = read_trace(write_trace(tmp_path / "copy.csv", cols))
    for name in REQUIRED:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.extra["x_ref"], b.extra["x_ref"])


def test_write_rejects_missing_column_and_ragged(tmp_path):
    cols = columns()
    del cols["p2"]
    with pytest.raises(TraceError, match="p2"):
        write_trace(tmp_path / "c.csv", cols)
    cols = columns()
    cols["x_ref"] = cols["x_ref"][:-1]
    with pytest.raises(TraceError, match="'x_ref' has 49 values"):
        write_trace(tmp_path / "c.csv", cols)
    assert not list(tmp_path.iterdir())


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    p = write_trace(tmp_path / "d.csv", columns())
    before = p.read_text()

    class Boom:  # a column that fails while being formatted
        def __array__(self, dtype=None, copy=None):
            raise RuntimeError("boom")

    cols = columns()
    cols["bad"] = Boom()
    with pytest.raises(RuntimeError):
        write_trace(p, cols)
    assert p.read_text() == before
    assert [f.name for f in tmp_path.iterdir()] == ["d.csv"]


# --- errors: each names the file, the column and the line ----------------------

def check_error(path, *fragments):
    with pytest.raises(TraceError) as exc:
        read_trace(path)
    msg = str(exc.value)
    assert str(path) in msg
    for f in fragments:
        assert f in msg, f"{f!r} not in {msg!r}"
    assert "\n" not in msg
    return msg


def test_missing_required_column(tmp_path):
    rows = [r.rsplit(",", 1)[0] for r in good_rows()]
    p = write_csv(tmp_path / "t.csv", "time,u,x,p1", rows)
    check_error(p, "line 1", "missing required column", "'p2'")


def test_non_numeric_cell(tmp_path):
    rows = good_rows()
    rows[4] = "0.008000,0.01,abc,3100000.0,4100000.0"
    p = write_csv(tmp_path / "t.csv", "time,u,x,p1,p2", rows, comments=[" a comment"])
    # comment = line 1, header = line 2, rows[0] = line 3, rows[4] = line 7
    check_error(p, "line 7", "column 'x'", "'abc' is not a number")


def test_nan_and_inf(tmp_path):
    rows = good_rows()
    rows[3] = "0.006000,0.01,0.61,nan,4100000.0"
    check_error(write_csv(tmp_path / "n.csv", "time,u,x,p1,p2", rows),
                "line 5", "column 'p1'", "not a finite number")
    rows = good_rows()
    rows[9] = "0.018000,0.01,0.61,3100000.0,inf"
    check_error(write_csv(tmp_path / "i.csv", "time,u,x,p1,p2", rows),
                "line 11", "column 'p2'", "not a finite number")


def test_nan_in_optional_column(tmp_path):
    rows = [r + ",0.61" for r in good_rows()]
    rows[2] = rows[2][:-4] + "nan"
    check_error(write_csv(tmp_path / "o.csv", "time,u,x,p1,p2,x_ref", rows),
                "line 4", "column 'x_ref'")


def test_other_columns_are_ignored_when_not_numeric(tmp_path):
    rows = [r + ",phase_a" for r in good_rows()]
    tr = read_trace(write_csv(tmp_path / "x.csv", "time,u,x,p1,p2,label", rows))
    assert tr.ignored == ["label"] and "label" not in tr.extra


def test_time_not_starting_at_zero(tmp_path):
    rows = good_rows()
    rows = [f"{0.5 + k * 0.002:.6f}" + r[8:] for k, r in enumerate(rows)]
    check_error(write_csv(tmp_path / "t.csv", "time,u,x,p1,p2", rows),
                "line 2", "column 'time'", "starts at time 0")


def test_time_not_increasing(tmp_path):
    rows = good_rows()
    rows[6] = rows[5]
    check_error(write_csv(tmp_path / "t.csv", "time,u,x,p1,p2", rows),
                "line 8", "column 'time'", "not after")


def test_time_not_uniform(tmp_path):
    rows = good_rows()
    del rows[12]  # one sample missing
    check_error(write_csv(tmp_path / "t.csv", "time,u,x,p1,p2", rows),
                "line 14", "column 'time'", "uniform")


def test_time_jitter_below_tolerance_is_accepted(tmp_path):
    rows = [f"{k * 0.002 + (1e-10 if k % 2 else 0):.12f},0.01,0.61,3100000.0,4100000.0"
            for k in range(20)]
    tr = read_trace(write_csv(tmp_path / "j.csv", "time,u,x,p1,p2", rows))
    assert tr.rate == pytest.approx(500.0)


def test_pressures_in_bar_or_mpa(tmp_path):
    rows = [f"{k * 0.002:.6f},0.01,0.61,31.0,41.0" for k in range(20)]
    check_error(write_csv(tmp_path / "bar.csv", "time,u,x,p1,p2", rows),
                "'p1'", "'p2'", "look like bar", "wants Pa")
    rows = [f"{k * 0.002:.6f},0.01,0.61,3.1,4.1" for k in range(20)]
    check_error(write_csv(tmp_path / "mpa.csv", "time,u,x,p1,p2", rows), "look like MPa")


def test_positions_in_mm(tmp_path):
    rows = [f"{k * 0.002:.6f},0.01,610.0,3100000.0,4100000.0" for k in range(20)]
    check_error(write_csv(tmp_path / "mm.csv", "time,u,x,p1,p2", rows),
                "line 2", "column 'x'", "mm")


def test_command_outside_unit_range(tmp_path):
    rows = good_rows()
    rows[7] = "0.014000,5.0,0.61,3100000.0,4100000.0"
    check_error(write_csv(tmp_path / "u.csv", "time,u,x,p1,p2", rows),
                "line 9", "column 'u'", "[-1, 1]")


def test_too_few_rows(tmp_path):
    check_error(write_csv(tmp_path / "s.csv", "time,u,x,p1,p2", good_rows(MIN_ROWS - 1)),
                f"only {MIN_ROWS - 1} data row")


def test_ragged_row_and_blank_line(tmp_path):
    rows = good_rows()
    rows[3] = "0.006000,0.01,0.61,3100000.0"
    check_error(write_csv(tmp_path / "r.csv", "time,u,x,p1,p2", rows), "line 5", "4 cells")
    rows = good_rows()
    rows[3] = ""
    check_error(write_csv(tmp_path / "b.csv", "time,u,x,p1,p2", rows), "line 5", "empty line")


def test_duplicate_and_empty_header(tmp_path):
    check_error(write_csv(tmp_path / "d.csv", "time,u,x,p1,p2,x", [r + ",0.6" for r in good_rows()]),
                "line 1", "'x' appears twice")
    check_error(write_csv(tmp_path / "e.csv", "", []), "no header")


def test_unreadable_file(tmp_path):
    check_error(tmp_path / "nope.csv", "cannot read trace")


def test_bad_sidecar(tmp_path):
    p = write_csv(tmp_path / "s.csv", "time,u,x,p1,p2", good_rows())
    sidecar_path(p).write_text("{not json")
    with pytest.raises(TraceError, match=r"s\.json: not valid JSON \(line 1"):
        read_trace(p)
    sidecar_path(p).write_text(json.dumps({"rate": 1000.0}))
    with pytest.raises(TraceError, match="rate = 1000.0 Hz disagrees"):
        read_trace(p)
    sidecar_path(p).write_text(json.dumps([1, 2]))
    with pytest.raises(TraceError, match="JSON object"):
        read_trace(p)


def test_written_trace_is_read_by_fmpy_numpy_and_pandas(tmp_path):
    """Issue 15: no '#' preamble by default, so other tools read the CSV as it is."""
    import pandas as pd
    from fmpy.util import read_csv

    cols = columns()
    p = write_trace(tmp_path / "t.csv", cols, comments=["a note"], sidecar={"rate": 500.0})
    names = list(REQUIRED) + ["x_ref", "F_d"]
    fm = read_csv(p)
    assert list(fm.dtype.names) == names
    gen = np.genfromtxt(p, delimiter=",", names=True)
    assert list(gen.dtype.names) == names
    df = pd.read_csv(p)
    assert list(df.columns) == names
    for name in names:
        np.testing.assert_allclose(fm[name], gen[name], rtol=0, atol=0)
        np.testing.assert_allclose(df[name].to_numpy(), gen[name], rtol=0, atol=0)
    np.testing.assert_allclose(fm["p1"], cols["p1"], atol=0.05, rtol=0)
    # the units are in the sidecar, where the format documents them
    side = json.loads(sidecar_path(p).read_text())
    assert side["units"]["p1"] == "Pa" and side["units"]["x"] == "m" and side["units"]["F_d"] == "N"
    assert side["comments"] == ["a note"]


def test_preamble_is_written_only_when_asked_and_still_read(tmp_path):
    p = write_trace(tmp_path / "old.csv", columns(), comments=["old style"], preamble=True)
    assert p.read_text().startswith("# old style\ntime,")
    assert read_trace(p).comments == ["old style"]


def test_gzip_trace_is_read_with_its_sidecar(tmp_path):
    import gzip
    p = write_trace(tmp_path / "g.csv", columns(), sidecar={"experiment": "gz", "rate": 500.0})
    gz = tmp_path / "g.csv.gz"
    gz.write_bytes(gzip.compress(p.read_bytes()))
    p.unlink()
    assert sidecar_path(gz) == tmp_path / "g.json"
    tr = read_trace(gz)
    ref = columns()
    np.testing.assert_array_equal(tr.time, ref["time"])
    assert tr.sidecar["experiment"] == "gz"
    # a gzip file that is cut is one clear error, not "not UTF-8"
    cut = tmp_path / "cut.csv.gz"
    cut.write_bytes(gz.read_bytes()[:40])
    with pytest.raises(TraceError, match="not a readable gzip file"):
        read_trace(cut)


def test_all_zero_pressures_are_not_mistaken_for_a_unit(tmp_path):
    rows = [f"{k * 0.002:.6f},0.01,0.61,0.0,0.0" for k in range(20)]
    p = write_csv(tmp_path / "z.csv", "time,u,x,p1,p2", rows)
    with pytest.raises(TraceError) as exc:
        read_trace(p)
    msg = str(exc.value)
    assert "every pressure is 0" in msg and "MPa" not in msg


def test_sidecar_units_must_be_the_formats(tmp_path):
    p = write_trace(tmp_path / "u.csv", columns(), sidecar={"rate": 500.0})
    side = json.loads(sidecar_path(p).read_text())
    side["units"]["p1"] = "bar"
    sidecar_path(p).write_text(json.dumps(side))
    with pytest.raises(TraceError, match="column 'p1' is in 'bar'; the format wants 'Pa'"):
        read_trace(p)


def test_binary_file_is_one_error(tmp_path):
    p = tmp_path / "b.csv"
    p.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(TraceError, match="not UTF-8 text"):
        read_trace(p)


def test_public_api_of_the_output_modules_is_documented():
    """__all__ in each module; every public function has a numpydoc Parameters section."""
    import importlib
    import inspect
    for name in ("bench.traces", "bench.recording", "bench.plots", "bench.identification",
                 "bench.outputs", "bench.progress", "bench.cli"):
        mod = importlib.import_module(name)
        assert mod.__all__, name
        for attr in mod.__all__:
            obj = getattr(mod, attr)
            if inspect.isfunction(obj):
                doc = inspect.getdoc(obj) or ""
                assert "Parameters\n----------" in doc or not inspect.signature(obj).parameters, \
                    f"{name}.{attr}"
