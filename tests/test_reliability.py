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
import signal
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


# --- SIGINT and SIGTERM ------------------------------------------------------------

def test_sigterm_raises_like_sigint_and_a_swallowed_one_is_raised_later():
    """In process: SIGTERM raises Terminated (a KeyboardInterrupt); one that a callee
    swallowed (an FMU's Python code does) is raised by the next check_interrupt(); an
    error caused by it becomes the interruption; CPython's mark to die of SIGINT is
    cleared where the interruption is handled."""
    import ctypes

    from hydroservo.errors import BenchError

    from bench.progress import Terminated, catch_signals, check_interrupt, interrupt_status
    with pytest.raises(Terminated), catch_signals():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1)
    with pytest.raises(KeyboardInterrupt) as info, catch_signals():
        try:                                   # what the FMU's C wrapper does with it
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)
        except KeyboardInterrupt:
            pass
        check_interrupt()
    assert not isinstance(info.value, Terminated)
    with pytest.raises(Terminated), catch_signals():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)
        except KeyboardInterrupt:
            raise BenchError("FMU HydraulicPlant (fatal in fmi2DoStep): Terminated()") from None
    check_interrupt()                          # nothing pending outside
    flag = ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt")
    try:
        exec("raise KeyboardInterrupt")
    except KeyboardInterrupt as exc:
        assert flag.value == 1
        assert interrupt_status(exc) == ("interrupted", 130)
    assert flag.value == 0
    assert interrupt_status(Terminated()) == ("terminated", 143)


def _start(*args, cwd=ROOT):
    return subprocess.Popen([sys.executable, "-m", "bench", *map(str, args)], cwd=cwd,
                            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def _child_cpu_seconds(run):
    import resource
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = run()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return out, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


@pytest.mark.slow
@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"),
                                             (signal.SIGTERM, 143, "terminated")])
@pytest.mark.parametrize("how", ["fmu", "in-process"])
def test_a_long_run_stops_on_the_signal(how, sig, code, word, tmp_path):
    """`run` through the FMUs ignored SIGINT (the FMUs' Python code swallowed the
    KeyboardInterrupt: the run went on and exited 0), and `--in-process` held the
    signal until the compiled run had finished.  Now: one line, 130/143, no output;
    the CPU time spent is a small part of what the whole run needs."""
    extra = ["--duration", "400"] if how == "fmu" else ["--in-process", "--duration", "8000"]
    out = tmp_path / "out"

    def run():
        p = _start("run", "position_sine_2hz", *extra, "--no-plot", "--out", out)
        time.sleep(4.0)
        os.kill(p.pid, sig)
        _, err = p.communicate(timeout=120)
        return p.returncode, err
    (rc, err), cpu = _child_cpu_seconds(run)
    assert rc == code and one_line(err) == word, err
    assert not out.exists() or not any(out.iterdir())
    if how == "in-process":    # the whole compiled run of 8000 s takes ~30 s of CPU here
        assert cpu < 12.0, cpu


@pytest.mark.slow
def test_sigterm_to_diagnose_leaves_nothing(tmp_path):
    """SIGTERM exited 143 with no message and left an empty .diagnosis-PID-* folder
    beside --out.  Sent once that folder exists: `terminated`, 143, nothing left."""
    from test_faults import make_inputs
    inputs = make_inputs(tmp_path / "inputs")
    parent = tmp_path / "results"
    parent.mkdir()
    p = _start("diagnose", inputs / "leaky.csv", "--out", parent / "diag")
    t_end = time.monotonic() + 120
    while not list(parent.glob(".diagnosis-*")) and p.poll() is None and \
            time.monotonic() < t_end:
        time.sleep(0.01)
    assert p.poll() is None, "diagnose finished before its temporary folder was seen"
    os.kill(p.pid, signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143 and one_line(err) == "terminated", err
    assert list(parent.iterdir()) == []


def _children(pid):
    r = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    return r.stdout.split()


@pytest.mark.slow
@pytest.mark.parametrize("when", ["starting", "running"])
def test_ctrl_c_of_a_dask_sweep_is_one_line(when, tmp_path):
    """SIGINT to the whole process group (a terminal's Ctrl-C) while the Dask cluster
    starts printed a traceback of every worker still importing, and Dask's exit handler
    failed on the half-started cluster.  Now one line and the resume hint, exit 130."""
    from test_faults import SWEEP_SPEC
    spec = tmp_path / "spec.toml"
    spec.write_text(SWEEP_SPEC.replace("duration = 0.3", "duration = 20"))
    out = tmp_path / "sweep"
    p = _start("sweep", spec, "--out", out)
    t_end = time.monotonic() + 120
    if when == "starting":
        while len(_children(p.pid)) < 2 and p.poll() is None and time.monotonic() < t_end:
            time.sleep(0.01)
    else:
        rows = out / "results.csv"
        while p.poll() is None and time.monotonic() < t_end and \
                (not rows.exists() or rows.read_text().count("\n") < 2):
            time.sleep(0.05)
    assert p.poll() is None
    os.killpg(p.pid, signal.SIGINT)
    stdout, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "Error" not in err, err
    assert [line for line in err.splitlines() if line.strip() and "sweep:" not in line] == []
    assert stdout.strip().splitlines()[-1] == f"interrupted: complete it with --resume --out {out}"


# --- sizes: checked against memory before anything is allocated ------------------

def test_check_samples_says_how_much_and_what_limit(monkeypatch):
    """Boundary of the memory check on a known budget, and the message."""
    from bench.experiment import sizes
    monkeypatch.setattr(sizes, "available_memory", lambda: (1536 * 1000, "available (test)"))
    assert sizes.check_samples(1000, "x") == 1536 * 1000
    with pytest.raises(sizes.SizeError) as info:
        sizes.check_samples(1001, "--duration 2 s at 500 Hz")
    assert str(info.value) == ("--duration 2 s at 500 Hz: 1001 samples need about 1.47 MiB "
                               "of memory (1.5 KiB a sample), more than the 1.46 MiB "
                               "available (test); shorten the run or lower the rate")
    assert sizes.format_bytes(61.8 * 2 ** 40) == "61.8 TiB"


def test_available_memory_is_the_smallest_limit(monkeypatch):
    from bench.experiment import sizes
    monkeypatch.setattr(sizes, "_meminfo_available", lambda: 8 << 30)
    monkeypatch.setattr(sizes, "_cgroup_available", lambda: 2 << 30)
    monkeypatch.setattr(sizes, "_rlimit_available", lambda: None)
    assert sizes.available_memory() == (2 << 30, "left under this process's cgroup memory.max")
    monkeypatch.setattr(sizes, "_rlimit_available", lambda: 1 << 30)
    assert sizes.available_memory()[0] == 1 << 30


def _rig_file(tmp_path, **values):
    from hydroservo.rig import NOMINAL_RIG_FILE
    text = NOMINAL_RIG_FILE.read_text()
    for key, value in values.items():
        text = re.sub(rf"(?m)^{key} = \S+", f"{key} = {value}", text)
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("case, command", [
    (case, command) for case in ("--duration", "scenario file", "rig rate")
    for command in ("run", "run --in-process", "record", "hil")
    # record has no --duration; record and hil take the shipped scenarios only
    if not (command == "record" and case != "rig rate") and
    not (command == "hil" and case == "scenario file")])
def test_absurd_sizes_are_one_line_before_any_allocation(case, command, tmp_path):
    """`run --duration 1e9` (and a scenario file's duration = 1e9, a rig's rate = 1e9)
    failed with `Unable to allocate 61.8 TiB`; now one line: the samples, the memory
    they need and the limit, exit 2, nothing written."""
    out = tmp_path / "out"
    if case == "--duration":
        args = ["position_sine_2hz", "--duration", "1e9"]
        head = "--duration 1e+09 s at 500 Hz"
    elif case == "scenario file":
        sc = tmp_path / "long.toml"
        sc.write_text('[scenario.long]\ndescription = "long"\ntrajectory = "sine"\nx0 = 0.61\n'
                      'amp = 0.005\nfreq = 2.0\ncontroller = "nonlinear"\nduration = 1e9\n')
        args = ["long", "--scenario-file", sc]
        head = "scenario long: duration 1e+09 s at 500 Hz"
    else:
        args = ["check" if command == "record" else "position_sine_2hz", "--rig",
                _rig_file(tmp_path, rate="1e9")]
        head = "at 1e+09 Hz (rig"
    cmd = command.split()
    if cmd[0] == "hil":
        cmd = ["hil", "controller", "--backend", "core", "--plant", "127.0.0.1:9"]
        args = [a for a in args if a != "position_sine_2hz"]
    code, stdout, err = bench(*cmd, *args, "--out", out)
    line = one_line(err)
    assert code == 2 and head in line, line
    assert re.search(r"\d+ samples need about [\d.]+ [TP]iB of memory \(1\.5 KiB a sample\), "
                     r"more than the [\d.]+ [KMGT]iB available", line), line
    assert not out.exists()


@pytest.mark.parametrize("command", ["run", "run --in-process", "record"])
def test_adc_bits_out_of_range_is_refused_everywhere(command, tmp_path):
    """adc_bits = 100000 gave OverflowError through the emulator and was accepted in
    process; the rig emulator FMU takes [0, 64]: one line, exit 2."""
    rig = _rig_file(tmp_path, adc_bits="100000")
    scenario = "check" if command == "record" else "position_sine_2hz"
    code, out, err = bench(*command.split(), scenario, "--rig", rig, "--out", tmp_path / "o")
    assert code == 2 and one_line(err) == (f"error: {rig}: adc_bits = 100000 must be an integer "
                                           f"in [1, 64]")


def test_a_long_in_process_run_is_computed_in_a_child_with_the_same_numbers(monkeypatch):
    """Above CHILD_SAMPLES the compiled run goes to a child process (interruptible);
    the record is the same, bit for bit."""
    import numpy as np

    from bench.experiment import experiment as E
    from bench.experiment import isolated
    calls = []
    real = isolated.call_in_child
    monkeypatch.setattr(isolated, "call_in_child", lambda *a, **k: calls.append(1) or real(*a, **k))
    monkeypatch.setattr(isolated, "CHILD_SAMPLES", 10)
    a = E.run_in_process("position_sine_2hz", duration=0.5)
    monkeypatch.setattr(isolated, "CHILD_SAMPLES", 10 ** 9)
    b = E.run_in_process("position_sine_2hz", duration=0.5)
    assert calls == [1] and np.array_equal(a.data, b.data)
    with pytest.raises(ZeroDivisionError):          # what the child raises is raised here
        real(lambda: 1 / 0)


# --- one validation of scenario values (in process and FMUs alike) ----------------

BAD_VALUES = [
    ("freq = nan", "freq = nan is not a finite number"),
    ("freq = 400.0", "freq = 400.0 Hz: the sine frequency must be in [0, 250] Hz (the Nyquist "
                     "frequency of 500 Hz sampling)"),
    ("amp = 1e300", "amp = 1e+300 m: the sine x0 +- amp = [-1e+300, 1e+300] m leaves the stroke "
                    "[0, 1.22] m"),
    ("u_amp = 2.0", "command signal |u_off| + |u_amp| + |u_prbs| = 2 leaves the normalised valve "
                    "range [-1, 1]"),
]


def _scenario(tmp_path, line):
    sc = tmp_path / "bad.toml"
    key = line.split(" = ")[0]
    body = {"freq": "2.0", "amp": "0.005", "u_amp": "0.0"}
    body[key] = line.split(" = ")[1]
    sc.write_text('[scenario.bad]\ndescription = "bad"\ntrajectory = "sine"\nx0 = 0.61\n'
                  + "".join(f"{k} = {v}\n" for k, v in body.items())
                  + 'controller = "nonlinear"\nduration = 0.2\n')
    return sc


@pytest.mark.parametrize("line, message", BAD_VALUES)
def test_scenario_values_are_refused_alike_in_process_and_through_the_fmus(line, message,
                                                                           tmp_path):
    """freq = nan gave an all-NaN trace with exit 0 in process, amp = 1e300 an overflow;
    the FMU path refused some.  One validation: the same line from both paths."""
    sc = _scenario(tmp_path, line)
    lines = set()
    for extra in ([], ["--in-process"]):
        code, out, err = bench("run", "bad", "--scenario-file", sc, *extra, "--no-plot",
                               "--out", tmp_path / "out")
        assert code == 2, err
        lines.add(one_line(err))
    assert len(lines) == 1, lines
    (got,) = lines
    assert got.endswith(message), got
    assert not (tmp_path / "out").exists()


def test_set_overrides_go_through_the_same_validation():
    from hydroservo.errors import ParameterError, ScenarioError

    from bench.experiment.experiment import experiment
    with pytest.raises(ScenarioError, match=r"^--set amp: amp = 1e\+300 m: the sine"):
        experiment("position_sine_2hz", overrides={"amp": 1e300})
    with pytest.raises(ScenarioError, match=r"^--set Trajectory.freq: freq = -1.0 Hz"):
        experiment("position_sine_2hz", overrides={"Trajectory.freq": -1.0})
    with pytest.raises(ParameterError, match=r"^--set kF: kF = -5.0 is outside \[0, 10000\]"):
        experiment("position_sine_2hz", overrides={"kF": -5.0})
    with pytest.raises(ScenarioError, match=r"famp = 1000000.0 N, f0 = 0.0 N: the force "
                                            r"reference \[-1e\+06, 1e\+06\] N leaves what"):
        experiment("force_sine_2hz", overrides={"famp": 1e6})
    with pytest.raises(ScenarioError, match=r"move 0: the position reference reaches"):
        experiment("step_rise_0.15s", overrides={"move_d_0": 5.0})


def test_every_shipped_scenario_passes_the_validation():
    from bench.experiment.experiment import experiment
    from bench.experiment.scenarios import load_scenarios
    for name, sc in load_scenarios().items():
        for c in (["force"] if sc.controller == "force" else ["nonlinear", "p", "pd"]):
            experiment(name, controller=c)


# --- traces at another rate than the rig's ----------------------------------------

def test_identify_refuses_a_trace_at_another_rate(tmp_path):
    """On a 1 kHz trace identify exited 0 with c1..c4 off by +100 % and wrote
    rate = 500.0; diagnose refused it.  Now identify refuses it too, naming the file
    and the column; with the rig the trace was taken on it identifies."""
    rig = _rig_file(tmp_path, rate="1000.0")
    code, out, err = bench("record", "open_loop_sweep", "--rig", rig, "-q", "--out",
                           tmp_path / "k")
    assert code == 0, err
    trace = tmp_path / "k" / "open_loop_sweep.csv"
    dest = tmp_path / "ident"
    code, out, err = bench("identify", trace, "--out", dest)
    nominal = ROOT / "fmu_src" / "hydroservo" / "nominal.toml"
    assert code == 2 and one_line(err) == (f"error: {trace}: column 'time': sampled at 1000 Hz "
                                           f"but the rig {nominal} samples at 500 Hz")
    assert not dest.exists() or not any(dest.iterdir())
    code, out, err = bench("identify", trace, "--rig", rig, "--out", dest)
    assert code == 0, err
    text = (dest / "identified.toml").read_text()
    assert "rate = 1000.0" in text
    c1 = float(re.search(r"(?m)^c1 = (\S+)", text).group(1))
    assert abs(c1 / 3.4e-07 - 1) < 0.01       # the rig's c1, not +100 %


# --- output sets: one writer, a full disk, the probe files -------------------------

def test_a_second_writer_of_a_set_is_refused(tmp_path):
    """Two `record` runs into one --out could leave check.csv of one and
    check.effects.json of the other.  The set is locked from before the run to its
    commit: the second writer gets one line naming the holder; once it is released,
    the next run writes, and no lock file is left."""
    from test_faults import check_record

    from bench.outputs import OutputSet
    names = ["check.effects.json", "check.json", "check.csv"]

    class Abandoned(Exception):
        pass
    with pytest.raises(Abandoned), OutputSet(tmp_path, names):
        code, out, err = bench("record", "check", "--out", tmp_path)
        assert code == 2 and one_line(err) == (
            f"error: {tmp_path}: check.csv and the files that go with it are being written "
            f"by another run (process {os.getpid()}); wait for it to end, or write elsewhere")
        assert not (tmp_path / "check.csv").exists()
        raise Abandoned   # this writer gives up: nothing of its set appears
    code, out, err = bench("record", "check", "--out", tmp_path)
    assert code == 0, err
    assert check_record(tmp_path) is None
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)


def test_the_lock_of_a_killed_writer_is_free(tmp_path):
    """flock: a holder killed with SIGKILL holds nothing; the next writer takes the set
    and removes the lock file."""
    holder = subprocess.Popen([sys.executable, "-c",
                               "import sys, time\nfrom bench.outputs import OutputSet\n"
                               f"with OutputSet({str(tmp_path)!r}, ['check.json', 'check.csv']):\n"
                               "    print('held', flush=True)\n    time.sleep(60)\n"],
                              cwd=ROOT, env=_env(), stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    assert (tmp_path / ".check.csv.lock").exists()
    holder.kill()
    holder.wait()
    code, out, err = bench("record", "check", "--out", tmp_path)
    assert code == 0, err
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_concurrent_records_never_mix_their_sets(tmp_path):
    """Two records of the same set started together, three times: each time the set
    is one run's (the sidecar and effects carry the CSV's SHA-256), the other run
    having been refused with the one line, or having written after it."""
    from test_faults import check_record
    for k in range(3):
        procs = [_start("record", "check", "--seed", str(10 * k + i), "--effects", "leakage",
                        "--out", tmp_path) for i in range(2)]
        results = [p.communicate(timeout=300) + (p.returncode,) for p in procs]
        codes = sorted(r[2] for r in results)
        assert codes in ([0, 0], [0, 2]), results
        for out, err, code in results:
            if code == 2:
                assert "are being written by another run (process" in one_line(err)
        assert check_record(tmp_path) is None
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_full_disk_while_run_writes_its_figure(tmp_path, monkeypatch, capsys):
    """`run --out` on a nearly full disk left the CSV and JSON without the PNG, and said
    only `error: no space left on device`.  The figure belongs to the set: one line
    naming the destination, and the previous set stays whole."""
    import errno

    import matplotlib.figure
    from test_faults import sha256

    from bench.cli import main
    assert main(["run", "position_sine_2hz", "--in-process", "--duration", "0.5",
                 "--out", str(tmp_path)]) == 0
    before = {p.name: sha256(p) for p in tmp_path.iterdir()}
    assert set(before) == {"position_sine_2hz.csv", "position_sine_2hz.json",
                           "position_sine_2hz.png"}
    capsys.readouterr()

    def full(self, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full)
    assert main(["run", "position_sine_2hz", "--in-process", "--duration", "0.6",
                 "--out", str(tmp_path)]) == 2
    line = one_line(capsys.readouterr().err)
    assert line == (f"error: {tmp_path}: cannot write position_sine_2hz.csv and the files "
                    f"that go with it (no space left on device); nothing was written")
    assert {p.name: sha256(p) for p in tmp_path.iterdir()} == before


def test_a_full_tmpfs_while_run_writes(tmp_path):
    """The same on a real full disk (a 350 KiB tmpfs: the CSV fits, the figure not)."""
    from test_faults import tmpfs, visible
    with tmpfs(tmp_path / "full", "350k") as mnt:
        code, out, err = bench("run", "position_sine_2hz", "--in-process", "--out", mnt)
        line = one_line(err)
        assert code == 2 and str(mnt) in line and "no space left on device" in line, err
        assert visible(mnt) == set() and list(mnt.iterdir()) == []


def test_probe_files_of_killed_runs_are_removed(tmp_path):
    """A kill while check_dir probes the destination left .probe-*.tmp for ever.  Probe
    files now carry the process id: those of processes that are gone (and nameless old
    ones older than a minute) are removed by the next check; a live one is kept."""
    from bench.outputs import PROBE_STALE_S, check_dir
    dead = tmp_path / ".probe-999999999-abcd.tmp"
    old = tmp_path / ".probe-k3j2h1.tmp"
    young = tmp_path / ".probe-y0ung1.tmp"
    live = tmp_path / ".probe-1-efgh.tmp"          # pid 1 is alive
    for f in (dead, old, young, live):
        f.write_bytes(b"\0" * 1024)
    os.utime(old, (time.time() - 2 * PROBE_STALE_S,) * 2)
    check_dir(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([young.name, live.name])
    code, out, err = bench("record", "check", "--out", tmp_path / "sub")
    assert code == 0 and not [p for p in (tmp_path / "sub").iterdir()
                              if p.name.startswith(".")]


def test_the_paper_report_folders_of_killed_runs_are_removed(tmp_path):
    """`paper` writes its report in a sibling folder and renames it into place; a kill
    left `.paper.*.tmp` beside --out for ever (tools/fault_injection.py saw three in 20
    tries).  The folders carry the process id; a later run removes those of runs that
    are gone, and keeps one of a live run."""
    from bench.apps.paper.run import _output_set
    for name in (".paper.k2j3h4.tmp", ".paper.999999999-abcd.tmp", ".paper.999999999-x.old",
                 ".paper.1-efgh.tmp"):
        (tmp_path / name).mkdir()
    with _output_set(tmp_path / "paper") as tmp:
        assert tmp.name.startswith(f".paper.{os.getpid()}-") and tmp.suffix == ".tmp"
        (tmp / "index.html").write_text("report")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".paper.1-efgh.tmp", "paper"]
