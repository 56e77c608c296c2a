"""HIL: DCP PDUs and state machine, fault accounting, and real-time loopback runs.

Loopback only (127.0.0.1), each run a few seconds.  The plant slave runs
as ``python -m bench hil plant`` in a subprocess (one slave serves the runs
of this module one after the other); the controller master runs in this
process.  Where the process may (root / CAP_SYS_NICE), both sides run under
SCHED_FIFO, as a HIL loop on a shared machine should.
"""
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bench.hil import dcp
from bench.hil.dcp import Error, PduType, State
from bench.hil.plant_slave import InputChannel
from bench.hil.realtime import Pacer, Timing, realtime_priority

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = ROOT / "build" / "fmus"
_HAVE_FMUS = pytest.mark.skipif(
    not all((FMU_DIR / f"{n}.fmu").is_file() for n in
            ("HydraulicPlant", "NonlinearController", "Trajectory")),
    reason="FMUs not built (python build_fmus.py)")


def NEEDS_FMUS(test):
    """A loopback HIL test with the FMUs (markers hil, fmu)."""
    return pytest.mark.fmu(pytest.mark.hil(_HAVE_FMUS(test)))
SCENARIO = "position_sine_2hz"


def _can_fifo():
    try:
        old = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        os.sched_setscheduler(0, *old)
        return True
    except (AttributeError, PermissionError, OSError):
        return False


RT = 20 if _can_fifo() else 0


# --- PDUs ------------------------------------------------------------------------

#: PDU sizes of the DCP 1.0 standard (and DCPLib), type id byte included.
SIZES = {
    PduType.STC_register: 24, PduType.STC_deregister: 5, PduType.STC_prepare: 5,
    PduType.STC_configure: 5, PduType.STC_initialize: 5, PduType.STC_run: 13,
    PduType.STC_send_outputs: 5, PduType.STC_stop: 5, PduType.STC_reset: 5,
    PduType.CFG_time_res: 12, PduType.CFG_steps: 10, PduType.CFG_input: 17,
    PduType.CFG_output: 16, PduType.CFG_clear: 4, PduType.CFG_target_network_information: 13,
    PduType.CFG_source_network_information: 13, PduType.INF_state: 4, PduType.RSP_ack: 4,
    PduType.RSP_nack: 8, PduType.RSP_state_ack: 5, PduType.NTF_state_changed: 3,
    PduType.CFG_scope: 7, PduType.INF_error: 4, PduType.RSP_error_ack: 6,
}


def _fields(ptype):
    _, names = dcp.LAYOUTS[ptype]
    vals = {"seq": 0xBEEF, "receiver": 7, "state_id": State.CONFIGURED, "uuid": bytes(range(16)),
            "op_mode": dcp.OpMode.SRT, "major": 1, "minor": 0, "start_time": -12345,
            "numerator": 1, "denominator": 500, "steps": 3, "data_id": 0x1234, "pos": 2,
            "target_vr": 2 ** 40 + 5, "source_vr": 9, "source_data_type": dcp.DataType.float64,
            "transport_protocol": dcp.UDP_IPv4, "port": 48500, "ip": dcp.ip_to_u32("127.0.0.1"),
            "resp_seq": 0xFFFF, "sender": 1, "exp_seq": 3, "error": Error.INVALID_UUID,
            "scope": dcp.Scope.Run_NonRealTime}
    return {n: vals[n] for n in names}


@pytest.mark.parametrize("ptype", list(SIZES), ids=lambda t: t.name)
def test_pdu_layout_and_round_trip(ptype):
    f = _fields(ptype)
    raw = dcp.encode(ptype, **f)
    assert len(raw) == SIZES[ptype]
    assert raw[0] == ptype
    pdu = dcp.decode(raw)
    assert pdu.type == ptype and pdu.fields == f
    with pytest.raises(dcp.MalformedPdu):
        dcp.decode(raw[:-1])
    with pytest.raises(dcp.MalformedPdu):
        dcp.decode(raw + b"\0")


def test_byte_layout_little_endian():
    raw = dcp.encode(PduType.DAT_input_output, seq=0x0102, data_id=0x0304, payload=b"\xAA")
    assert raw == bytes([0xF0, 0x02, 0x01, 0x04, 0x03, 0xAA])
    raw = dcp.encode(PduType.CFG_input, seq=1, receiver=2, data_id=3, pos=4, target_vr=5,
                     source_data_type=dcp.DataType.float64)
    assert raw == bytes([0x22, 1, 0, 2, 3, 0, 4, 0, 5, 0, 0, 0, 0, 0, 0, 0, 9])
    raw = dcp.encode(PduType.CFG_target_network_information, seq=1, receiver=1, data_id=2,
                     transport_protocol=0, port=0x1234, ip=dcp.ip_to_u32("127.0.0.1"))
    assert raw[-6:] == bytes([0x34, 0x12, 1, 0, 0, 0x7F])
    p = dcp.decode(dcp.encode(PduType.CFG_parameter, seq=1, receiver=1, parameter_vr=77,
                              source_data_type=dcp.DataType.float64,
                              value=dcp.encode_value(dcp.DataType.float64, 0.61)))
    assert p.parameter_vr == 77 and dcp.decode_value(p.source_data_type, p.value) == 0.61


def test_data_codec_and_malformed():
    c = dcp.DataCodec(2, [dcp.DataType.float64] * 5)
    raw = c.pack(65537, (1.0, 2.0, 3.0, 4.0, 5.0))
    assert len(raw) == 45 and c.unpack(raw) == (1, (1.0, 2.0, 3.0, 4.0, 5.0))
    for bad in (b"", b"\x00", b"\xF0\x01", raw[:-1], raw + b"\x00",
                dcp.DataCodec(3, [dcp.DataType.float64] * 5).pack(0, (0,) * 5)):
        with pytest.raises(dcp.MalformedPdu):
            c.unpack(bad)
    for bad in (b"", b"\x00\x01\x02\x03", b"\x7F" * 9, b"\xF0\x00"):
        with pytest.raises(dcp.MalformedPdu):
            dcp.decode(bad)


def test_injected_garbage_is_always_malformed():
    inj = dcp.FaultInjector(garbage=1.0, seed=3)
    cmd = dcp.DataCodec(1, [dcp.DataType.float64])
    sens = dcp.DataCodec(2, [dcp.DataType.float64] * 5)
    for k in range(2000):
        g = inj.process(b"x", k)[0]
        for codec in (cmd, sens):
            with pytest.raises(dcp.MalformedPdu):
                codec.unpack(g)
            try:
                pdu = dcp.decode(g)
            except dcp.MalformedPdu:
                continue
            # a well-formed DAT header with a payload that is no whole number of float64s
            assert pdu.type == PduType.DAT_input_output and len(pdu.payload) % 8


def test_fault_injector_is_seeded_and_counts():
    def run(seed):
        inj = dcp.FaultInjector(drop=0.05, duplicate=0.03, reorder=0.03, garbage=0.02, seed=seed)
        out = [inj.process(bytes([k % 256]), k) for k in range(5000)] + [inj.flush()]
        return inj, out
    a, out_a = run(7)
    b, out_b = run(7)
    assert out_a == out_b and a.counts == b.counts
    c = a.counts
    assert c["datagrams"] == 5000
    assert 150 < c["dropped"] < 350 and c["duplicated"] > 80 and c["reordered"] > 80
    assert len(a.dropped_seqs) == c["dropped"]
    e = a.expected()
    assert e["malformed"] == c["garbage"] and e["duplicates"] == c["duplicated"]
    assert e["lost"] in (c["dropped"], c["dropped"] - 1)
    assert 0 < e["reordered"] <= c["reordered"]


def test_input_channel_counts():
    ch = InputChannel()
    seqs = [0, 1, 1, 3, 2, 5, 4, 4, 6]  # dup 1, 2 after 3 (reordered), 4 after 5, dup 4
    for s in seqs:
        ch.accept(s, (float(s),), 0, current=s)
    r = ch.report()
    assert r["received"] == 9 and r["duplicates"] == 2 and r["reordered"] == 2
    assert r["lost"] == 0 and ch.value == (6.0,)
    ch = InputChannel()
    for s in [0, 1, 4, 5]:
        ch.accept(s, (0.0,), 0, current=s)
    assert ch.report()["lost"] == 2
    ch.accept(3, (0.0,), 0, current=6)  # arrives after a newer one: reordered, no longer lost
    assert ch.report()["lost"] == 1 and ch.report()["reordered"] == 1
    ch = InputChannel()  # wrap-around of the u16 sequence id
    for i in range(65530, 65542):
        ch.accept(i & 0xFFFF, (float(i),), 0, current=i)
    r = ch.report()
    assert r["lost"] == 0 and r["duplicates"] == 0 and r["reordered"] == 0 and r["highest_seq"] == 65541
    ch.accept(6, (0.0,), 0, current=65542)  # 65542 & 0xFFFF: a new one
    assert ch.highest == 65542 and ch.counts["late"] == 0


def test_state_machine():
    def pdu(t, state_id=None):
        f = {"seq": 1, "receiver": 1}
        if state_id is not None:
            f["state_id"] = state_id
        return dcp.Pdu(t, f)
    path = [(State.ALIVE, PduType.STC_register, State.CONFIGURATION),
            (State.CONFIGURATION, PduType.STC_prepare, State.PREPARING),
            (State.PREPARED, PduType.STC_configure, State.CONFIGURING),
            (State.CONFIGURED, PduType.STC_initialize, State.INITIALIZING),
            (State.INITIALIZED, PduType.STC_send_outputs, State.SENDING_I),
            (State.CONFIGURED, PduType.STC_run, State.SYNCHRONIZING),
            (State.SYNCHRONIZED, PduType.STC_run, State.RUNNING),
            (State.RUNNING, PduType.STC_stop, State.STOPPING),
            (State.STOPPED, PduType.STC_deregister, State.ALIVE),
            (State.STOPPED, PduType.STC_reset, State.CONFIGURATION)]
    for state, t, nxt in path:
        assert dcp.check_transition(state, pdu(t, state)) == (nxt, Error.NONE)
    for a, b in ((State.PREPARING, State.PREPARED), (State.CONFIGURING, State.CONFIGURED),
                 (State.INITIALIZING, State.INITIALIZED), (State.SENDING_I, State.CONFIGURED),
                 (State.SYNCHRONIZING, State.SYNCHRONIZED), (State.STOPPING, State.STOPPED)):
        assert dcp.AUTOMATIC[a] == b
    assert dcp.check_transition(State.RUNNING, pdu(PduType.CFG_input))[1] == \
        Error.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE
    assert dcp.check_transition(State.CONFIGURATION, pdu(PduType.CFG_steps)) == (None, Error.NONE)
    assert dcp.check_transition(State.RUNNING, pdu(PduType.STC_stop, State.CONFIGURED))[1] == \
        Error.INVALID_STATE_ID
    assert dcp.check_transition(State.RUNNING, pdu(PduType.STC_do_step, State.RUNNING))[1] == \
        Error.NOT_SUPPORTED_PDU


@NEEDS_FMUS
def test_slave_description_from_the_plant_fmu():
    from fmpy import read_model_description
    md = read_model_description(str(FMU_DIR / "HydraulicPlant.fmu"))
    desc = dcp.description_from_model(md, 500.0, "127.0.0.1", 48500)
    xml = dcp.slave_description_xml(desc)
    back = dcp.parse_slave_description(xml)
    assert back.uuid == dcp.fmu_uuid(md.guid) and back.name == "HydraulicPlant"
    assert back.Ts == 0.002 and back.port == 48500
    fmi = {v.name: v for v in md.modelVariables}
    assert back.var("u").causality == "input" and back.var("u").vr == fmi["u"].valueReference
    for name, unit in (("x", "m"), ("v", "m/s"), ("p1", "Pa"), ("p2", "Pa"), ("F", "N")):
        v = back.var(name)
        assert v.causality == "output" and v.unit == unit and v.vr == fmi[name].valueReference
        assert v.dtype == dcp.DataType.float64
    assert back.var("x0").causality == "parameter"
    assert back.var("n_sub").dtype == dcp.DataType.int32
    assert "<SoftRealTime" in xml and 'denominator="500"' in xml


def test_pacer_keeps_an_absolute_schedule():
    pacer = Pacer(0.002)
    tm = Timing(0.002)
    with realtime_priority(RT):
        t0 = pacer.start()
        tm.wall_start_ns = t0
        for k in range(150):
            now, late = pacer.wait(k)
            assert now >= pacer.deadline(k)
            if k == 50:
                time.sleep(0.006)  # an overrun: the schedule does not shift
            end = time.perf_counter_ns()
            tm.add(late, end - now, end - now, end > pacer.deadline(k + 1))
    tm.wall_end_ns = pacer.deadline(150)
    s = tm.summary()
    assert s["overruns"] >= 1 and s["steps"] == 150
    assert abs(s["rt_factor"] - 1.0) < 0.02
    # after the overrun the loop caught up: the steps start near their own deadlines again
    assert tm.lateness[50] < 2_000_000 < tm.lateness[51]
    assert np.median(tm.lateness[60:]) < 1_000_000


# --- loopback runs ------------------------------------------------------------------

class Slave:
    """``python -m bench hil ROLE`` in a subprocess, stderr collected by a thread."""

    def __init__(self, tmp, *args, role="plant", rt=RT):
        self.report = Path(tmp) / f"slave_{os.getpid()}_{id(self)}.json"
        cmd = [sys.executable, "-m", "bench", "hil", role, "--bind", "127.0.0.1:0",
               "--report", str(self.report), "--idle", "60", *args]
        if rt:
            cmd += ["--rt-priority", str(rt)]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(ROOT), str(ROOT / "fmu_src"), os.environ.get("PYTHONPATH", "")]))
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.lines = []
        self.addr = None
        ready = threading.Event()

        def drain():
            for line in self.proc.stderr:
                self.lines.append(line)
                m = re.search(r"listening on ([\d.]+):(\d+)", line)
                if m:
                    self.addr = (m.group(1), int(m.group(2)))
                    ready.set()
            ready.set()
        self.thread = threading.Thread(target=drain, daemon=True)
        self.thread.start()
        ready.wait(60)
        assert self.addr, "slave did not start:\n" + "".join(self.lines)

    def reports(self, n, timeout=15):
        if n == 0 and not self.report.is_file():
            return []
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.report.is_file():
                try:
                    r = json.loads(self.report.read_text())
                except json.JSONDecodeError:
                    r = []
                if len(r) >= n:
                    return r
            time.sleep(0.05)
        raise AssertionError("no session report:\n" + "".join(self.lines))

    @property
    def log(self):
        return "".join(self.lines)

    def close(self, timeout=10):
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.thread.join(5)
        return self.proc.returncode


@pytest.fixture(scope="module")
def slave(tmp_path_factory):
    if not (FMU_DIR / "HydraulicPlant.fmu").is_file():
        pytest.skip("FMUs not built (python build_fmus.py)")
    s = Slave(tmp_path_factory.mktemp("hil"), "--sessions", "0", "--heartbeat", "1",
              "--record-steps")
    yield s
    s.close()


def _run(slave, out=None, **kw):
    from bench.experiment.scenarios import get_scenario
    from bench.hil.controller_master import run_hil
    logs = []
    with realtime_priority(RT):
        rec, rep = run_hil(get_scenario(SCENARIO), slave.addr, out=out, log=logs.append, **kw)
    return rec, rep, logs


_RUNS = []  # (rec, controller report, plant report) of the 5 s runs of this module


def _five_seconds(slave, out):
    n_before = len(slave.reports(0))
    rec, rep, _ = _run(slave, out=out, duration=5.0)
    plant = slave.reports(n_before + 1)[-1]
    assert rep["ended"] is None and plant["ended"] == "deregistered"
    assert len(rec) == 2501 and plant["steps"] >= 2501
    for c in (rep["sensors"], plant["commands"]):
        assert c["lost"] == 0 and c["malformed"] == 0 and c["duplicates"] == 0
        assert c["reordered"] == 0
    assert plant["watchdog"]["trips"] == 0
    for name in ("trace.csv", "trace.json", "timing.txt", "timing.json", "lateness.png",
                 "slave_description.xml"):
        assert (out / name).is_file(), name
    _RUNS.append((rec, rep, plant))
    return rec, rep, plant


def _misses(rep, plant):
    return rep["sensors"]["held"] + plant["commands"]["held"]


def _experiment(duration):
    from bench.experiment.experiment import experiment
    from bench.experiment.scenarios import get_scenario
    return experiment(get_scenario(SCENARIO), duration=duration)


def _assert_same(rec, data, cols=("u", "x", "p1", "p2", "v", "F", "x_ref", "F_ref", "v_est")):
    for c in cols:
        j = rec.columns.index(c)
        ref = data[:, j]
        np.testing.assert_allclose(rec[c], ref, rtol=0, atol=1e-9 * max(1.0, np.ptp(ref)),
                                   err_msg=c)


@pytest.mark.slow
@NEEDS_FMUS
def test_loopback_run_is_the_offline_cosimulation_with_its_misses(slave, tmp_path):
    """A 5 s real-time run equals, sample by sample, the offline co-simulation
    of the same FMUs in which the samples that missed their window (recorded
    by both sides) are held as they were in the run -- whatever the load."""
    from bench.hil.controller_master import replay_offline
    rec, rep, plant = _five_seconds(slave, tmp_path)
    off = replay_offline(rec, plant["applied"], _experiment(5.0))
    _assert_same(rec, off)


@pytest.mark.slow
@NEEDS_FMUS
def test_loopback_run_matches_the_offline_cosimulation(slave, tmp_path):
    """A real-time run with nothing lost and no sample late: the offline
    co-simulation (bench.fmi.loop.run_fmus) within the csv-compare tube, in
    fact to 1e-9.  A late sample is a one-sample delay, so the run must have
    none: the module's 5 s runs, then up to four or more 2 s runs (eight runs
    in all); if none, the machine did not give real time and this is skipped
    with the figures (the test above still holds)."""
    from bench.experiment.scenarios import get_scenario
    from bench.fmi.loop import run_fmus
    from bench.verify.tube import compare_traces
    runs = [(r, 5.0) for r in _RUNS if _misses(r[1], r[2]) == 0]
    tries = [_misses(r[1], r[2]) for r in _RUNS]
    while not runs and len(tries) < 8:
        # shorter runs after the 5 s ones: fewer samples, a better chance that none is late
        n_before = len(slave.reports(0))
        rec, rep, _ = _run(slave, duration=2.0)
        plant = slave.reports(n_before + 1)[-1]
        assert rep["ended"] is None and plant["ended"] == "deregistered"
        tries.append(_misses(rep, plant))
        if tries[-1] == 0:
            runs.append(((rec, rep, plant), 2.0))
    if not runs:
        pytest.skip(f"no run kept real time on this machine (samples late per run: {tries}; "
                    f"load {os.getloadavg()}): no equivalence to check")
    (rec, _, _), duration = runs[0]
    off = run_fmus(get_scenario(SCENARIO), duration=duration)
    ref = {c: off[c] for c in ("time", "x", "p1", "p2", "u")}
    cand = {c: rec[c] for c in ("time", "x", "p1", "p2", "u")}
    results = compare_traces(ref, cand, ["x", "p1", "p2", "u"])
    assert all(r.passed for r in results), [(r.variable, r.max_excursion) for r in results]
    for c in ("x", "p1", "p2", "u"):  # same FMUs, same order: the same numbers
        np.testing.assert_allclose(cand[c], ref[c], rtol=0, atol=1e-9 * max(1, np.ptp(ref[c])))


@NEEDS_FMUS
def test_faults_are_counted_and_survived(slave):
    n_before = len(slave.reports(0))
    inj = dcp.FaultInjector(drop=0.05, duplicate=0.02, reorder=0.02, garbage=0.03, seed=11)
    rec, rep, logs = _run(slave, duration=3.0, faults=inj)
    plant = slave.reports(n_before + 1)[-1]
    assert rep["ended"] is None and plant["ended"] == "deregistered" and len(rec) == 1501
    got = plant["commands"]
    want = inj.expected()  # the plant reads every datagram up to the master's STC_stop
    assert inj.counts["dropped"] > 40 and inj.counts["garbage"] > 20
    assert {k: got[k] for k in want} == want
    # every sample the plant stepped without its own command is accounted for
    assert got["held"] >= got["lost"]
    assert plant["watchdog"]["trips"] == 0
    # and the run is the offline co-simulation with these misses
    from bench.hil.controller_master import replay_offline
    _assert_same(rec, replay_offline(rec, plant["applied"], _experiment(3.0)))


@NEEDS_FMUS
def test_faults_on_the_plant_outputs_are_counted_by_the_controller(tmp_path):
    opts = dict(drop=0.05, duplicate=0.02, reorder=0.02, garbage=0.03, seed=5)
    s = Slave(tmp_path, "--drop", "0.05", "--duplicate", "0.02", "--reorder", "0.02",
              "--garbage", "0.03", "--fault-seed", "5")
    try:
        rec, rep, _ = _run(s, duration=2.0)
        plant = s.reports(1)[-1]
    finally:
        s.close()
    assert rep["ended"] is None and len(rec) == 1001
    sent = plant["faults"]["datagrams"]
    # the same seeded decisions, replayed: what the controller must have counted
    inj = dcp.FaultInjector(**opts)
    for k in range(sent):
        inj.process(b"", k)
    inj.flush()
    assert inj.counts == plant["faults"]
    got = rep["sensors"]
    want = inj.expected(last_read=got["highest_seq"])  # the controller stops reading there
    assert {k: got[k] for k in want} == want
    assert got["held"] >= got["lost"] > 20


@NEEDS_FMUS
def test_watchdog_applies_the_failsafe_on_silence(slave):
    n_before = len(slave.reports(0))
    rec, rep, _ = _run(slave, duration=2.0, mute_after=1.0)
    plant = slave.reports(n_before + 1)[-1]
    w = plant["watchdog"]
    assert w["trips"] == 1
    # silent from t = 1 s: fail-safe from ~1.05 s to the end (~2 s)
    assert 400 <= w["failsafe_steps"] <= 500
    assert any("fail-safe u = 0" in e for e in plant["events"])
    assert plant["ended"] == "deregistered"
    # the plant's outputs show the valve closed: the piston stops
    v = rec["v"]
    assert np.max(np.abs(v[-100:])) < 1e-3


@NEEDS_FMUS
def test_wrong_slave_is_refused_with_a_message(slave, tmp_path):
    from bench.hil.controller_master import HilError, slave_descriptions
    desc = slave_descriptions()[0]
    import uuid
    desc.uuid = uuid.UUID(int=desc.uuid.int ^ 1)
    bad = tmp_path / "other.xml"
    bad.write_text(dcp.slave_description_xml(desc))
    with pytest.raises(HilError, match="INVALID_UUID"):
        _run(slave, duration=0.1, slave_description=bad)


@pytest.mark.slow
@NEEDS_FMUS
def test_vanishing_master_ends_the_plant_run_cleanly(tmp_path):
    s = Slave(tmp_path, "--heartbeat", "1", "--release", "1", role="rig")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "fmu_src")]))
    ctl = subprocess.Popen([sys.executable, "-m", "bench", "hil", "controller", "--plant",
                            f"{s.addr[0]}:{s.addr[1]}", "--duration", "30", "--out",
                            str(tmp_path / "out")], cwd=ROOT, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 30
    while "running:" not in s.log and time.monotonic() < t_end:
        time.sleep(0.05)
    time.sleep(1.0)
    ctl.kill()
    ctl.wait()
    rc = s.proc.wait(20)
    s.thread.join(5)
    log = s.log
    assert rc == 1
    assert "Traceback" not in log
    # the description declares a 1 s heartbeat: the error path, announced, then released
    assert "heartbeat missed: no INF_state from 127.0.0.1:" in log and "fail-safe" in log
    assert "in ERROR_RESOLVED; session released" in log
    if not (FMU_DIR / "HydraulicRig.fmu").is_file():
        assert "HydraulicRig.fmu is not built yet" in log
    r = json.loads(s.report.read_text())[-1]
    assert r["steps"] > 100 and r["ended"] != "deregistered"


@pytest.mark.slow
@NEEDS_FMUS
def test_vanishing_plant_ends_the_controller_run_cleanly(tmp_path):
    s = Slave(tmp_path)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "fmu_src")]))
    out = tmp_path / "out"
    ctl = subprocess.Popen([sys.executable, "-m", "bench", "hil", "controller", "--plant",
                            f"{s.addr[0]}:{s.addr[1]}", "--duration", "30", "--timeout", "0.5",
                            "--out", str(out)], cwd=ROOT, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 30
    while "running:" not in s.log and time.monotonic() < t_end:
        time.sleep(0.05)
    time.sleep(1.0)
    s.proc.kill()
    s.close()
    _, err = ctl.communicate(timeout=30)
    assert ctl.returncode == 2
    assert "Traceback" not in err
    assert re.search(r"error: plant at 127\.0\.0\.1:\d+ silent for 0\.5 s: run ended at t = ", err)
    assert (out / "trace.csv").is_file() and (out / "timing.txt").is_file()


@NEEDS_FMUS
def test_no_slave_is_a_clear_error():
    import socket

    from bench.experiment.scenarios import get_scenario
    from bench.hil.controller_master import HilError, run_hil
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    addr = s.getsockname()
    s.close()  # nobody listens there now
    with pytest.raises(HilError, match=r"no DCP slave answers at 127\.0\.0\.1:\d+ "
                                       r"\(STC_register unacknowledged"):
        run_hil(get_scenario(SCENARIO), addr, duration=0.1, log=lambda m: None)


@pytest.mark.slow
def test_plug_in_controller_fmu_over_the_link(slave, tmp_path):
    """`bench hil controller --controller-fmu`: the template PI controller FMU of
    examples/ closes the loop over DCP, as it does offline (issue 15)."""
    import sys as _sys

    from bench.fmi.loop import run_fmus
    _sys.path.insert(0, str(ROOT / "examples"))
    try:
        from build_fmu import build
    finally:
        _sys.path.remove(str(ROOT / "examples"))
    fmu = build(ROOT / "examples" / "pi_controller" / "PIController.py", tmp_path / "fmus")
    n_before = len(slave.reports(0))
    rec, rep, _ = _run(slave, duration=1.0, fmus={"controller": fmu})
    plant = slave.reports(n_before + 1)[-1]
    assert rep["ended"] is None and plant["ended"] == "deregistered"
    assert len(rec) == 501 and np.ptp(rec["u"]) > 1e-3
    off = run_fmus(SCENARIO, duration=1.0, fmus={"controller": fmu})
    err_hil = np.max(np.abs(rec["x"] - rec["x_ref"]))
    err_off = np.max(np.abs(off["x"] - off["x_ref"]))
    assert err_hil < 0.02 and err_hil == pytest.approx(err_off, rel=0.2, abs=2e-4)
    if _misses(rep, plant) == 0:   # no sample missed its window: the same numbers as offline
        np.testing.assert_allclose(rec["u"], off["u"], rtol=1e-9, atol=1e-12)
