"""Reliability, round 2: absurd sizes, wrong rates, signals, shared outputs, full disks.

One section per kind of fault; each test fails on the code before its fix:

- HIL: a master that aborts or goes silent never holds the slave; an absurd
  ``--duration`` is refused before any session starts;
- sizes: every run size is checked against the memory it needs before
  anything is allocated (one line: how much, and what limit);
- one validation of scenario values for the in-process and the FMU paths;
- traces at another rate than the rig's are refused by ``identify``;
- SIGINT and SIGTERM: one line, exit 130 / 143, nothing left behind, long
  runs stop at once;
- output sets: a second writer is refused, a full disk names the path and
  the figure belongs to the set, the probe files of a killed run are removed.
"""
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))


def _env():
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), str(ROOT / "fmu_src"), os.environ.get("PYTHONPATH", "")]),
        BENCH_PROGRESS="0")


def bench(*args, timeout=300, cwd=ROOT):
    r = subprocess.run([sys.executable, "-m", "bench", *map(str, args)], cwd=cwd, env=_env(),
                       capture_output=True, text=True, timeout=timeout)
    return r.returncode, r.stdout, r.stderr


def one_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# --- HIL: the slave is never held ---------------------------------------------------

@pytest.mark.hil
def test_a_silent_master_is_released_in_any_state(tmp_path):
    """Without --heartbeat, a master that sends nothing for --master-timeout seconds
    (in CONFIGURATION, and in RUNNING) is taken as gone: ERROR_HANDLING,
    ERROR_RESOLVED, ALIVE, announced; the next master is served."""
    from test_dcp_slave import Raw, SlaveProcess, _kinds, _run_raw, _to_running

    from bench.hil.dcp import PduType, State
    s = SlaveProcess(tmp_path, "--backend", "core", "--sessions", "3", "--master-timeout", "1")
    try:
        raw = Raw(s)
        raw.register()
        got = raw.rx(quiet=2.5, limit=6)
        assert _kinds(got) == [("NTF", State.ERROR_HANDLING), ("NTF", State.ERROR_RESOLVED),
                               ("NTF", State.ALIVE)]
        rep = s.reports(1)[0]
        assert re.match(r"master 127\.0\.0\.1:\d+ gone: nothing from it for 1 s in state "
                        r"CONFIGURATION", rep["ended"]), rep["ended"]
        raw = Raw(s)
        _to_running(raw)
        _run_raw(raw, 1.0)             # a second of commands, then the master falls silent
        t_end = time.monotonic() + 10
        while s.n_reports() < 2 and time.monotonic() < t_end:
            time.sleep(0.05)
        rep = s.reports(2)[1]
        assert "in state RUNNING at t = " in rep["ended"] and rep["steps"] > 200
        assert rep["error_code"] == "PROTOCOL_ERROR_HEARTBEAT_MISSED"
        raw = Raw(s)
        raw.register()                 # not busy: served
        r = raw.stc(PduType.STC_deregister, State.CONFIGURATION)
        assert ("NTF", State.ALIVE) in _kinds(r)
        assert s.proc.wait(20) == 1    # sessions 1 and 2 ended without a deregistration
    finally:
        s.close()


def test_the_master_timeout_has_a_documented_default(monkeypatch):
    """The default is used when --master-timeout is not given, and --help and
    docs/HIL.md say what it is."""
    from bench.cli import build_parser
    from bench.commands import hil
    from bench.hil import plant_slave
    seen = {}

    class Probe:
        def __init__(self, model, bind, **kw):
            seen.update(kw)
            raise OSError(98, "stop here")

    monkeypatch.setattr(plant_slave, "DcpPlantSlave", Probe)
    args = build_parser().parse_args(["hil", "plant", "--backend", "core", "--bind",
                                      "127.0.0.1:0"])
    args.scheduling = ""
    with pytest.raises(Exception, match="cannot bind"):
        hil.run_plant(args)
    assert seen["master_timeout"] == plant_slave.DEFAULT_MASTER_TIMEOUT == 30.0
    helptext = " ".join(build_parser()._subparsers._group_actions[0].choices["hil"]
                        .format_help().split())
    assert "--master-timeout" in helptext and "(default 30, with or without --heartbeat)" in \
        helptext
    doc = " ".join((ROOT / "docs" / "HIL.md").read_text().split())
    assert "`--master-timeout` seconds (default 30)" in doc


class _FailingSide:
    """A core controller side that raises at sample ``at`` of the run."""

    def __new__(cls, exp, at):
        from bench.hil.controller_master import CoreControllerSide

        class Side(CoreControllerSide):
            def compute(self, k, t, y, row):
                if k == at:
                    raise RuntimeError("controller failed here")
                return super().compute(k, t, y, row)
        return Side(exp)


@pytest.mark.hil
@pytest.mark.parametrize("where", ["compute", "after STC_run(CONFIGURED)"])
def test_an_aborted_master_stops_and_frees_the_slave(where, tmp_path, monkeypatch):
    """A master failing in the run -- or between the two STC_run, with a sequence id
    taken but not sent (the case of the report) -- stops the slave with the right
    sequence and state ids and deregisters: the next master is served at once, not
    told `is busy (state SYNCHRONIZED)`."""
    from test_dcp_slave import SlaveProcess

    from bench.experiment.experiment import experiment
    from bench.hil import controller_master as cm
    s = SlaveProcess(tmp_path, "--backend", "core", "--sessions", "2")
    try:
        exp = experiment("position_sine_2hz", duration=1.0)
        side = _FailingSide(exp, 100) if where == "compute" else cm.CoreControllerSide(exp)
        if where != "compute":
            def broken(*a, **k):
                raise MemoryError("Unable to allocate 65.5 TiB")
            monkeypatch.setattr(cm, "Pacer", broken)
        master = cm.HilMaster(exp, side, s.addr, log=lambda m: None)
        with pytest.raises((RuntimeError, MemoryError)):
            try:
                master.connect(cm.slave_descriptions(backend="core"))
                master.run()
            except BaseException:
                master.abort()
                raise
            finally:
                master.close()
        rep = s.reports(1, timeout=5)[0]
        assert rep["ended"] == "deregistered", rep["ended"]
        assert rep["nacks"] == 0 or "INVALID_SEQUENCE_ID" in s.log
        monkeypatch.undo()
        rec, report = cm.run_hil(exp, s.addr, duration=0.5, backend="core", log=lambda m: None)
        assert report["samples"] == 251
    finally:
        s.close()


@pytest.mark.hil
def test_an_absurd_duration_is_refused_before_any_session(tmp_path):
    """`hil controller --duration 1e9` failed with `Unable to allocate 65.5 TiB` after
    registering; now one line, before any PDU is sent, and the slave stays free."""
    from test_dcp_slave import SlaveProcess
    s = SlaveProcess(tmp_path, "--backend", "core", "--sessions", "1")
    try:
        code, out, err = bench("hil", "controller", "--backend", "core", "--plant",
                               f"{s.addr[0]}:{s.addr[1]}", "--duration", "1e9", "--out",
                               tmp_path / "out")
        line = one_line(err)
        assert code == 2 and line.startswith("error: --duration 1e+09 s at 500 Hz")
        assert re.search(r"500000000001 samples need about [\d.]+ TiB of memory", line)
        time.sleep(0.3)
        assert "registered by master" not in s.log and s.n_reports() == 0
        code, out, err = bench("hil", "controller", "--backend", "core", "--plant",
                               f"{s.addr[0]}:{s.addr[1]}", "--duration", "0.3", "--out",
                               tmp_path / "out")
        assert code == 0, err
        assert s.reports(1)[0]["ended"] == "deregistered"
    finally:
        s.close()
