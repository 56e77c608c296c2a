"""The HIL plant slave answers raw DCP PDUs as DCPLib's slave does (issue 11,
points 2-12) and keeps the bench's safety rules (issue 17, HIL items).

Loopback only.  One ``python -m bench hil plant --backend core`` serves every
test of this module one session after the other (the in-process physics core
behind the FMU's interface: no FMU build needed, the protocol is the same
code); each test talks to it through its own socket with hand-built PDUs
(:class:`Raw`), so the answers checked are the bytes on the wire.  Every
test ends its session (STC_stop/STC_deregister), so the next starts in ALIVE.
"""
import json
import math
import os
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bench.hil import dcp
from bench.hil.dcp import DataType, Error, PduType, Scope, State

pytestmark = pytest.mark.hil

ROOT = Path(__file__).resolve().parent.parent
SLAVE_ID = 1


def _env():
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), str(ROOT / "fmu_src"), os.environ.get("PYTHONPATH", "")]))


class SlaveProcess:
    """``python -m bench hil ROLE ARGS`` in a subprocess; its stderr collected."""

    def __init__(self, tmp, *args, role="plant"):
        tmp = Path(tmp)
        self.sd = tmp / f"sd_{id(self)}.xml"
        self.report = tmp / f"report_{id(self)}.json"
        cmd = [sys.executable, "-m", "bench", "hil", role, "--bind", "127.0.0.1:0",
               "--describe", str(self.sd), "--report", str(self.report), "--idle", "120", *args]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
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
        ready.wait(90)
        assert self.addr, "slave did not start:\n" + "".join(self.lines)
        self.desc = dcp.parse_slave_description(self.sd.read_text())

    @property
    def log(self):
        return "".join(self.lines)

    def reports(self, n, timeout=10.0):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.report.is_file():
                r = json.loads(self.report.read_text())
                if len(r) >= n:
                    return r
            time.sleep(0.05)
        raise AssertionError(f"fewer than {n} session reports:\n{self.log}")

    def n_reports(self):
        return len(json.loads(self.report.read_text())) if self.report.is_file() else 0

    def close(self):
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.thread.join(5)


class Raw:
    """A hand-driven DCP master on its own socket (loopback)."""

    def __init__(self, slave):
        self.slave = slave
        self.peer = slave.addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.addr = self.sock.getsockname()
        self.seq = 0

    def send(self, data):
        self.sock.sendto(data, self.peer)

    def rx(self, quiet=0.25, limit=2.0):
        """Decoded PDUs received until ``quiet`` s without one (at most ``limit`` s)."""
        out = []
        t_end = time.monotonic() + limit
        while time.monotonic() < t_end:
            self.sock.settimeout(quiet)
            try:
                data, _ = self.sock.recvfrom(65536)
            except TimeoutError:
                break
            out.append(dcp.decode(data))
        return out

    def tx(self, ptype, quiet=0.25, **fields):
        """Send a PDU (seq = ``fields['seq']`` or the next one) and return the answers."""
        if "seq" not in fields:
            self.seq = (self.seq + 1) & 0xFFFF
            fields["seq"] = self.seq
        if ptype != PduType.DAT_input_output:
            fields.setdefault("receiver", SLAVE_ID)
        self.send(dcp.encode(ptype, **fields))
        return self.rx(quiet)

    def register(self, seq=100):
        self.seq = seq
        r = self.tx(PduType.STC_register, seq=seq, state_id=State.ALIVE,
                    uuid=self.slave.desc.uuid.bytes, op_mode=dcp.OpMode.SRT, major=1, minor=0)
        assert _kinds(r) == [("RSP_ack", seq), ("NTF", State.CONFIGURATION)], r
        return r

    def configure(self, outputs=("x", "v", "p1", "p2", "F"), scope=True, u_type=DataType.float64):
        d = self.slave.desc
        ip = dcp.ip_to_u32("127.0.0.1")
        pdus = [(PduType.CFG_time_res, dict(numerator=1, denominator=500)),
                (PduType.CFG_input, dict(data_id=1, pos=0, target_vr=d.var("u").vr,
                                         source_data_type=u_type))]
        pdus += [(PduType.CFG_output, dict(data_id=2, pos=i, source_vr=d.var(n).vr))
                 for i, n in enumerate(outputs)]
        pdus += [(PduType.CFG_steps, dict(steps=1, data_id=1)),
                 (PduType.CFG_steps, dict(steps=1, data_id=2)),
                 (PduType.CFG_source_network_information,
                  dict(data_id=1, transport_protocol=0, port=self.peer[1], ip=ip)),
                 (PduType.CFG_target_network_information,
                  dict(data_id=2, transport_protocol=0, port=self.addr[1], ip=ip))]
        if scope:
            pdus += [(PduType.CFG_scope, dict(data_id=i, scope=Scope.Initialization_Run_NonRealTime))
                     for i in (1, 2)]
        for ptype, f in pdus:
            r = self.tx(ptype, quiet=0.1, **f)
            assert _kinds(r) == [("RSP_ack", self.seq)], (ptype, r)

    def stc(self, ptype, state, quiet=0.3, until=None, **fields):
        """An STC_* PDU; with ``until``, the answers up to the NTF of that state."""
        if until is None:
            return self.tx(ptype, quiet=quiet, state_id=state, **fields)
        out = self.tx(ptype, quiet=0.05, state_id=state, **fields)
        t_end = time.monotonic() + 60
        while ("NTF", until) not in _kinds(out) and time.monotonic() < t_end:
            if any(p.type == PduType.RSP_nack for p in out):
                break
            out += self.rx(quiet=0.5)
        return out

    def finish(self):
        """End the session whatever its state (the next test starts in ALIVE)."""
        if self.sock.fileno() < 0:
            return
        for _ in range(6):
            r = self.tx(PduType.INF_state, quiet=0.2)
            acks = [p for p in r if p.type == PduType.RSP_state_ack]
            nacks = [p for p in r if p.type == PduType.RSP_nack]
            if nacks and not acks:
                self.seq = (nacks[-1].exp_seq - 1) & 0xFFFF
                continue
            if not acks:
                return
            st = State(acks[-1].state_id)
            if st == State.ALIVE:
                return
            if st in dcp.TRANSITIONS[PduType.STC_stop]:
                self.stc(PduType.STC_stop, st)
            elif st in dcp.TRANSITIONS[PduType.STC_deregister]:
                self.stc(PduType.STC_deregister, st)
        self.sock.close()


def _kinds(pdus):
    """A readable summary: (RSP_ack, resp_seq), (RSP_nack, error, exp_seq), (NTF, state)."""
    out = []
    for p in pdus:
        if p.type == PduType.RSP_ack:
            out.append(("RSP_ack", p.resp_seq))
        elif p.type == PduType.RSP_nack:
            out.append(("RSP_nack", Error(p.error), p.exp_seq))
        elif p.type == PduType.NTF_state_changed:
            out.append(("NTF", State(p.state_id)))
        elif p.type == PduType.RSP_state_ack:
            out.append(("RSP_state_ack", State(p.state_id)))
        elif p.type == PduType.RSP_error_ack:
            out.append(("RSP_error_ack", Error(p.error)))
        elif p.type == PduType.DAT_input_output:
            out.append(("DAT", p.data_id, p.seq, len(p.payload)))
    return out


@pytest.fixture(scope="module")
def slave(tmp_path_factory):
    s = SlaveProcess(tmp_path_factory.mktemp("dcp"), "--backend", "core", "--sessions", "0",
                     "--release", "2")
    yield s
    s.close()


@pytest.fixture
def raw(slave):
    r = Raw(slave)
    yield r
    r.finish()


# --- issue 11 ------------------------------------------------------------------------

def test_description_parameters_are_fixed_and_outputs_declare_steps(slave):
    """Point 1 (the schema rules DCPLib's reader enforces; DCPLib itself reads it
    in tests/test_dcp_interop.py)."""
    import xml.etree.ElementTree as ET
    root = ET.fromstring(slave.sd.read_text())
    params = [v for v in root.iter("Variable") if v.find("Parameter") is not None]
    assert params and all(v.get("variability") == "fixed" for v in params)
    for v in root.iter("Variable"):
        if v.find("Output") is not None:
            out = v.find("Output")
            assert v.get("variability") == "continuous"
            assert (out.get("fixedSteps"), out.get("defaultSteps")) == ("true", "1")
            assert out.find("Dependencies") is not None
    flags = root.find("CapabilityFlags")
    assert flags.get("canMonitorHeartbeat") == "false" and root.find("Heartbeat") is None


def test_cfg_scope_is_acked_and_required_at_prepare(raw):
    """Point 2: CFG_scope ACKed; STC_prepare without it INCOMPLETE_CONFIG_SCOPE (0x3007)."""
    assert Error.INCOMPLETE_CONFIG_SCOPE == 0x3007
    raw.register()
    raw.configure(scope=False)
    r = raw.stc(PduType.STC_prepare, State.CONFIGURATION)
    assert _kinds(r) == [("RSP_nack", Error.INCOMPLETE_CONFIG_SCOPE, raw.seq + 1)]
    r = raw.tx(PduType.CFG_scope, data_id=1, scope=Scope.Initialization_Run_NonRealTime)
    assert _kinds(r) == [("RSP_ack", raw.seq)]
    r = raw.tx(PduType.CFG_scope, data_id=2, scope=3)
    assert _kinds(r) == [("RSP_nack", Error.INVALID_SCOPE, raw.seq + 1)]
    r = raw.stc(PduType.STC_prepare, State.CONFIGURATION)
    assert _kinds(r) == [("RSP_nack", Error.INCOMPLETE_CONFIG_SCOPE, raw.seq + 1)]
    raw.tx(PduType.CFG_scope, data_id=2, scope=Scope.Run_NonRealTime)
    r = raw.stc(PduType.STC_prepare, State.CONFIGURATION)
    assert _kinds(r) == [("RSP_ack", raw.seq), ("NTF", State.PREPARING), ("NTF", State.PREPARED)]


def _to_running(raw, **kw):
    raw.register()
    raw.configure(**kw)
    for ptype, st, until in ((PduType.STC_prepare, State.CONFIGURATION, State.PREPARED),
                             (PduType.STC_configure, State.PREPARED, State.CONFIGURED),
                             (PduType.STC_initialize, State.CONFIGURED, State.INITIALIZED)):
        r = raw.stc(ptype, st, until=until)
        assert ("RSP_ack", raw.seq) in _kinds(r), (ptype, r)
    r = raw.stc(PduType.STC_send_outputs, State.INITIALIZED)
    init = [p for p in r if p.type == PduType.DAT_input_output]
    raw.stc(PduType.STC_run, State.CONFIGURED, start_time=0)
    return init


def test_output_sequence_ids_count_on_from_the_initial_outputs(raw):
    """Point 3: one counter per data id, the initial-outputs sample is id 0 and
    the running samples go on from 1 (not 0 again); the slave's ids are its own,
    whatever the master's ids are."""
    init = _to_running(raw)
    assert [(p.data_id, p.seq) for p in init] == [(2, 0)]
    raw.seq += 1
    raw.send(dcp.encode(PduType.STC_run, seq=raw.seq, receiver=1, state_id=State.SYNCHRONIZED,
                        start_time=0))
    seqs = []
    t_end = time.monotonic() + 1.0
    raw.sock.settimeout(0.05)
    k = 5000  # the master's own counter, far from the slave's
    while time.monotonic() < t_end:
        try:
            data, _ = raw.sock.recvfrom(256)
        except TimeoutError:
            continue
        p = dcp.decode(data)
        if p.type == PduType.DAT_input_output:
            seqs.append(p.seq)
            raw.send(dcp.encode(PduType.DAT_input_output, seq=k, data_id=1,
                                payload=struct.pack("<d", 0.0)))
            k += 1
    r = raw.stc(PduType.STC_stop, State.RUNNING)
    assert ("RSP_ack", raw.seq) in _kinds(r)
    assert len(seqs) > 100 and seqs[0] == 1
    assert seqs == list(range(1, 1 + len(seqs)))  # no restart, no repeat, no gap


def test_numbering_restarts_after_cfg_clear(raw):
    """Point 4: after the ACK of CFG_clear the next expected id is the register's
    + 1 (as DCPLib's master numbers); a CFG_input with it is executed (ACK),
    the old numbering is refused."""
    raw.register(seq=40)
    raw.tx(PduType.CFG_time_res, numerator=1, denominator=500)      # 41
    r = raw.tx(PduType.CFG_clear)                                   # 42
    assert _kinds(r) == [("RSP_ack", 42)]
    r = raw.tx(PduType.CFG_input, seq=43, data_id=1, pos=0, target_vr=raw.slave.desc.var("u").vr,
               source_data_type=DataType.float64)
    assert _kinds(r) == [("RSP_nack", Error.INVALID_SEQUENCE_ID, 41)]
    raw.seq = 40
    raw.configure()  # 41, 42, ... all ACKed and executed: prepare then succeeds
    r = raw.stc(PduType.STC_prepare, State.CONFIGURATION)
    assert _kinds(r)[0] == ("RSP_ack", raw.seq)


def test_repeated_sequence_id_with_another_pdu_is_refused(raw):
    """Point 5: not a replay of the old response: INVALID_SEQUENCE_ID."""
    raw.register(seq=7)
    r = raw.tx(PduType.CFG_time_res, seq=8, numerator=1, denominator=500)
    assert _kinds(r) == [("RSP_ack", 8)]
    r = raw.tx(PduType.CFG_clear, seq=8)
    assert _kinds(r) == [("RSP_nack", Error.INVALID_SEQUENCE_ID, 9)]
    raw.seq = 8


def test_nack_carries_the_next_expected_id(raw):
    """Point 6: the NACK's exp_seq is the next id the slave expects, not the
    rejected one; a refused in-order PDU still advances the counter (DCPLib)."""
    raw.register(seq=200)
    r = raw.tx(PduType.STC_configure, seq=201, state_id=State.CONFIGURATION)
    assert _kinds(r) == [("RSP_nack", Error.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE, 202)]
    r = raw.tx(PduType.STC_prepare, seq=210, state_id=State.CONFIGURATION)
    assert _kinds(r) == [("RSP_nack", Error.INVALID_SEQUENCE_ID, 202)]
    raw.seq = 201


def test_wrong_length_is_answered_invalid_length(raw):
    """Point 7: not dropped silently."""
    r = raw.tx(PduType.STC_prepare, seq=0, state_id=State.ALIVE)  # in ALIVE: the state error
    raw.register(seq=300)
    raw.send(dcp.encode(PduType.STC_prepare, seq=301, receiver=1, state_id=1) + b"\0")
    assert _kinds(raw.rx()) == [("RSP_nack", Error.INVALID_LENGTH, 302)]
    raw.send(dcp.encode(PduType.CFG_time_res, seq=302, receiver=1, numerator=1,
                        denominator=500)[:-2])
    assert _kinds(raw.rx()) == [("RSP_nack", Error.INVALID_LENGTH, 303)]
    raw.seq = 302
    assert _kinds(r) == [("RSP_nack", Error.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE, 1)]


def test_master_silence_changes_no_state_without_a_heartbeat(raw):
    """Point 8 (no heartbeat declared): 2.5 s of silence in CONFIGURATION and in
    RUNNING leave the state alone; in RUNNING the watchdog closes the valve."""
    raw.register()
    time.sleep(2.5)
    r = raw.tx(PduType.INF_state)
    assert _kinds(r) == [("RSP_state_ack", State.CONFIGURATION)]
    raw.seq = 100   # and on, from a fresh register
    raw.stc(PduType.STC_deregister, State.CONFIGURATION, seq=raw.seq + 2)
    raw.seq += 2
    _to_running(raw)
    raw.stc(PduType.STC_run, State.SYNCHRONIZED, start_time=0)
    time.sleep(2.5)
    raw.rx(quiet=0.2, limit=3.0)       # the outputs of 2.5 s (a full socket buffer drops more)
    raw.seq += 1
    raw.send(dcp.encode(PduType.INF_state, seq=raw.seq, receiver=1))
    r = raw.rx(quiet=0.1, limit=0.5)
    assert [k for k in _kinds(r) if k[0] != "DAT"] == [("RSP_state_ack", State.RUNNING)], \
        (len(r), raw.slave.log[-3000:])
    assert len(r) > 20   # it keeps running and sending
    rep_before = raw.slave.n_reports()
    raw.stc(PduType.STC_stop, State.RUNNING, until=State.STOPPED)
    raw.finish()
    rep = raw.slave.reports(rep_before + 1)[-1]
    assert rep["watchdog"]["trips"] == 1 and rep["ended"] == "deregistered"


def test_heartbeat_missed_takes_the_error_path_and_inf_error_answers(tmp_path):
    """Point 8 (heartbeat declared) and point 9: no INF_state for the declared
    interval -> ERROR_HANDLING -> ERROR_RESOLVED, announced; INF_error answered
    RSP_error_ack with PROTOCOL_ERROR_HEARTBEAT_MISSED; STC_reset goes back to
    CONFIGURATION.  INF_error outside the error states: PDU_NOT_ALLOWED (DCPLib)."""
    s = SlaveProcess(tmp_path, "--backend", "core", "--heartbeat", "0.5")
    raw = Raw(s)
    try:
        assert s.desc.heartbeat == 0.5
        raw.register()
        r = raw.tx(PduType.INF_error)
        assert _kinds(r) == [("RSP_nack", Error.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE,
                              raw.seq + 1)]
        got = raw.rx(quiet=1.5)
        assert _kinds(got) == [("NTF", State.ERROR_HANDLING), ("NTF", State.ERROR_RESOLVED)]
        r = raw.tx(PduType.INF_error)
        assert _kinds(r) == [("RSP_error_ack", Error.PROTOCOL_ERROR_HEARTBEAT_MISSED)]
        r = raw.stc(PduType.STC_reset, State.ERROR_RESOLVED)
        assert _kinds(r) == [("RSP_ack", raw.seq), ("NTF", State.CONFIGURATION)]
        raw.seq = 100   # after STC_reset the numbering restarts at the register's id + 1
        r = raw.tx(PduType.INF_state, quiet=0.05)  # the heartbeat, in time
        assert _kinds(r) == [("RSP_state_ack", State.CONFIGURATION)]
        r = raw.stc(PduType.STC_deregister, State.CONFIGURATION, quiet=0.05)
        assert _kinds(r) == [("RSP_ack", 102), ("NTF", State.ALIVE)]
        assert "heartbeat missed: no INF_state from 127.0.0.1:" in s.log
    finally:
        raw.sock.close()
        s.close()


def test_a_failing_model_takes_the_error_path(raw):
    """A parameter the model refuses at STC_initialize (stroke < 0): ERROR_HANDLING
    -> ERROR_RESOLVED, announced; INF_error gives PROTOCOL_ERROR_GENERIC, the
    log the model's message; STC_deregister from ERROR_RESOLVED ends the session."""
    raw.register()
    raw.configure()
    d = raw.slave.desc
    r = raw.tx(PduType.CFG_parameter, parameter_vr=d.var("stroke").vr,
               source_data_type=DataType.float64, value=struct.pack("<d", -1.0))
    assert _kinds(r) == [("RSP_ack", raw.seq)]
    raw.stc(PduType.STC_prepare, State.CONFIGURATION, until=State.PREPARED)
    raw.stc(PduType.STC_configure, State.PREPARED, until=State.CONFIGURED)
    r = raw.stc(PduType.STC_initialize, State.CONFIGURED, until=State.ERROR_RESOLVED)
    assert _kinds(r) == [("RSP_ack", raw.seq), ("NTF", State.INITIALIZING),
                         ("NTF", State.ERROR_HANDLING), ("NTF", State.ERROR_RESOLVED)]
    r = raw.tx(PduType.INF_error)
    assert _kinds(r) == [("RSP_error_ack", Error.PROTOCOL_ERROR_GENERIC)]
    r = raw.stc(PduType.STC_deregister, State.ERROR_RESOLVED)
    assert _kinds(r) == [("RSP_ack", raw.seq), ("NTF", State.ALIVE)]
    assert "STC_initialize failed:" in raw.slave.log and "stroke = -1.0 must be > 0" in raw.slave.log


def test_time_resolution_other_than_the_fixed_one_is_refused(raw):
    """Point 10 (and issue 17: 1/1 cannot make the slave run at Ts = 1 s)."""
    raw.register()
    for num, den in ((1, 1000), (1, 1), (0, 500), (1, 0), (0, 0)):
        r = raw.tx(PduType.CFG_time_res, numerator=num, denominator=den)
        assert _kinds(r) == [("RSP_nack", Error.INVALID_TIME_RESOLUTION, raw.seq + 1)], (num, den)
    r = raw.tx(PduType.CFG_time_res, numerator=2, denominator=1000)   # the same ratio
    assert _kinds(r) == [("RSP_ack", raw.seq)]


def test_steps_other_than_one_are_invalid_steps(raw):
    """Point 11: INVALID_STEPS (not NOT_SUPPORTED_VARIABLE_STEPS), on CFG_steps for
    configured outputs and on CFG_output after CFG_steps 2."""
    raw.register()
    d = raw.slave.desc
    raw.tx(PduType.CFG_output, data_id=2, pos=0, source_vr=d.var("x").vr)
    r = raw.tx(PduType.CFG_steps, steps=2, data_id=2)
    assert _kinds(r) == [("RSP_nack", Error.INVALID_STEPS, raw.seq + 1)]
    r = raw.tx(PduType.CFG_steps, steps=2, data_id=3)       # no outputs there yet: taken
    assert _kinds(r) == [("RSP_ack", raw.seq)]
    r = raw.tx(PduType.CFG_output, data_id=3, pos=0, source_vr=d.var("v").vr)
    assert _kinds(r) == [("RSP_nack", Error.INVALID_STEPS, raw.seq + 1)]


def test_any_layout_with_numeric_conversion(raw):
    """Point 12: two output data ids in any order, outputs in the initialization
    scope or not, an input on data id 7 sent as float32 (DCPLib converts)."""
    d = raw.slave.desc
    n0 = raw.slave.n_reports()
    raw.register()
    ip = dcp.ip_to_u32("127.0.0.1")
    cfg = [(PduType.CFG_input, dict(data_id=7, pos=0, target_vr=d.var("u").vr,
                                    source_data_type=DataType.float32)),
           (PduType.CFG_output, dict(data_id=3, pos=1, source_vr=d.var("x").vr)),
           (PduType.CFG_output, dict(data_id=3, pos=0, source_vr=d.var("p2").vr)),
           (PduType.CFG_output, dict(data_id=4, pos=0, source_vr=d.var("v").vr)),
           (PduType.CFG_steps, dict(steps=1, data_id=3)), (PduType.CFG_steps, dict(steps=1, data_id=4)),
           (PduType.CFG_source_network_information, dict(data_id=7, transport_protocol=0,
                                                         port=raw.peer[1], ip=ip))]
    for data_id in (3, 4):
        cfg.append((PduType.CFG_target_network_information,
                    dict(data_id=data_id, transport_protocol=0, port=raw.addr[1], ip=ip)))
    cfg += [(PduType.CFG_scope, dict(data_id=3, scope=Scope.Initialization_Run_NonRealTime)),
            (PduType.CFG_scope, dict(data_id=4, scope=Scope.Run_NonRealTime)),
            (PduType.CFG_scope, dict(data_id=7, scope=Scope.Run_NonRealTime))]
    for ptype, f in cfg:
        assert _kinds(raw.tx(ptype, quiet=0.1, **f)) == [("RSP_ack", raw.seq)], (ptype, f)
    r = raw.tx(PduType.CFG_input, data_id=8, pos=0, target_vr=d.var("u").vr,
               source_data_type=DataType.uint64)   # float64 <- uint64: not allowed (DCPLib)
    assert _kinds(r) == [("RSP_nack", Error.INVALID_SOURCE_DATA_TYPE, raw.seq + 1)]
    for ptype, st, until in ((PduType.STC_prepare, State.CONFIGURATION, State.PREPARED),
                             (PduType.STC_configure, State.PREPARED, State.CONFIGURED),
                             (PduType.STC_initialize, State.CONFIGURED, State.INITIALIZED)):
        r = raw.stc(ptype, st, until=until)
        assert ("RSP_ack", raw.seq) in _kinds(r), (ptype, r)
    r = raw.stc(PduType.STC_send_outputs, State.INITIALIZED)
    dats = [p for p in r if p.type == PduType.DAT_input_output]
    assert [(p.data_id, p.seq, len(p.payload)) for p in dats] == [(3, 0, 16)]  # init scope only
    p2, x = struct.unpack("<dd", dats[0].payload)
    assert x == pytest.approx(0.61) and p2 > 1e6
    raw.stc(PduType.STC_run, State.CONFIGURED, start_time=0)
    raw.seq += 1
    raw.send(dcp.encode(PduType.STC_run, seq=raw.seq, receiver=1, state_id=State.SYNCHRONIZED,
                        start_time=0))
    got = {3: [], 4: []}
    raw.sock.settimeout(0.05)
    t_end = time.monotonic() + 0.6
    k = 0
    while time.monotonic() < t_end:
        try:
            data, _ = raw.sock.recvfrom(256)
        except TimeoutError:
            continue
        p = dcp.decode(data)
        if p.type == PduType.DAT_input_output:
            got[p.data_id].append((p.seq, len(p.payload)))
            if p.data_id == 4:
                raw.send(dcp.encode(PduType.DAT_input_output, seq=k, data_id=7,
                                    payload=struct.pack("<f", 0.5)))
                k += 1
    raw.stc(PduType.STC_stop, State.RUNNING)
    assert got[3][0] == (1, 16) and got[4][0] == (0, 8)
    assert [s for s, _ in got[3]] == list(range(1, 1 + len(got[3])))
    assert [s for s, _ in got[4]] == list(range(len(got[4])))
    raw.finish()
    rep = raw.slave.reports(n0 + 1)[-1]
    assert rep["inputs"]["7"]["fresh"] > 50 and rep["inputs"]["7"]["malformed"] == 0


# --- issue 17 (HIL) -------------------------------------------------------------------

def _run_raw(raw, seconds, send=None):
    """STC_run to RUNNING, answer every output with u (``send(k)`` -> (seq, u) or None)."""
    raw.seq += 1
    raw.send(dcp.encode(PduType.STC_run, seq=raw.seq, receiver=1, state_id=State.SYNCHRONIZED,
                        start_time=0))
    raw.sock.settimeout(0.05)
    t_end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < t_end:
        try:
            data, _ = raw.sock.recvfrom(256)
        except TimeoutError:
            continue
        p = dcp.decode(data)
        if p.type == PduType.DAT_input_output:
            out = send(k) if send else (k, 0.0)
            if out is not None:
                raw.send(dcp.encode(PduType.DAT_input_output, seq=out[0] & 0xFFFF, data_id=1,
                                    payload=struct.pack("<d", out[1])))
            k += 1


def test_data_and_control_from_another_sender_are_ignored(raw):
    """Issue 17.1: DAT_input_output and control PDUs from a socket that is not the
    master do nothing (counted, logged with the sender); the run goes on."""
    n0 = raw.slave.n_reports()
    _to_running(raw)
    hostile = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hostile.bind(("127.0.0.1", 0))
    try:
        def send(k):
            if k % 20 == 5:
                hostile.sendto(dcp.encode(PduType.DAT_input_output, seq=30000 + k, data_id=1,
                                          payload=struct.pack("<d", 1.0)), raw.peer)
                hostile.sendto(dcp.encode(PduType.STC_stop, seq=raw.seq + 1, receiver=1,
                                          state_id=State.RUNNING), raw.peer)
            return k, 0.0
        _run_raw(raw, 1.0, send)
        r = raw.stc(PduType.STC_stop, State.RUNNING)
        assert ("RSP_ack", raw.seq) in _kinds(r)
    finally:
        hostile.close()
    raw.finish()
    rep = raw.slave.reports(n0 + 1)[-1]
    assert rep["ended"] == "deregistered" and rep["foreign"] >= 20
    assert rep["commands"]["highest_seq"] < 30000 and rep["watchdog"]["trips"] == 0
    assert rep["malformed"] == 0
    assert re.search(r"from 127\.0\.0\.1:\d+ (ignored|dropped): not the master", raw.slave.log)
    assert "from ?:0" not in raw.slave.log


def test_a_far_ahead_sequence_id_does_not_stall_the_loop(raw):
    """Issue 17.1: the master's id jumps 30000 ahead once, then goes on; the slave
    keeps reading (STC_stop answered at once), takes the commands again, and the
    watchdog never trips."""
    n0 = raw.slave.n_reports()
    _to_running(raw)

    def send(k):
        return (30000 + k, 0.0) if k == 100 else (k, 0.0)
    _run_raw(raw, 1.0, send)
    t0 = time.monotonic()
    r = raw.stc(PduType.STC_stop, State.RUNNING, quiet=0.2)
    assert ("RSP_ack", raw.seq) in _kinds(r) and time.monotonic() - t0 < 1.0
    raw.finish()
    rep = raw.slave.reports(n0 + 1)[-1]
    assert rep["watchdog"]["trips"] == 0 and rep["commands"]["resyncs"] == 1
    assert rep["commands"]["fresh"] > 300


def test_a_second_master_is_told_the_slave_is_busy(raw):
    """Issue 17.8: a controller that registers while a session runs gets a message
    that the slave is busy (not 'is ... running?')."""
    from bench.experiment.scenarios import get_scenario
    from bench.hil.controller_master import HilError, run_hil
    raw.register()
    with pytest.raises(HilError, match=r"is busy: it serves another master \(state CONFIGURATION\)"):
        run_hil(get_scenario("position_sine_2hz"), raw.peer, duration=0.1, backend="core",
                log=lambda m: None)
    r = raw.tx(PduType.INF_state)                    # the session is unharmed
    assert _kinds(r) == [("RSP_state_ack", State.CONFIGURATION)]
    assert re.search(r"STC_register from 127\.0\.0\.1:\d+ refused: busy, serving the master "
                     r"127\.0\.0\.1:\d+", raw.slave.log)


def test_datagrams_between_sessions_are_not_charged_to_the_next(raw):
    """Issue 17.8: garbage read while no master is registered is counted apart."""
    for i in range(30):
        raw.send(bytes([0x7F, i]))
        raw.send(dcp.encode(PduType.DAT_input_output, seq=i, data_id=1, payload=b"\0" * 8))
    time.sleep(0.3)
    n = raw.slave.n_reports()
    raw.register()
    raw.stc(PduType.STC_deregister, State.CONFIGURATION)
    rep = raw.slave.reports(n + 1)[-1]
    assert rep["malformed"] == 0 and rep["commands"]["received"] == 0
    assert rep["before_register"] >= 60
    assert re.search(r"malformed datagram from 127\.0\.0\.1:\d+ dropped", raw.slave.log)


@pytest.mark.parametrize("args, message", [
    (["plant", "--watchdog", "-1"], "--watchdog -1.0: must be a finite number > 0"),
    (["plant", "--watchdog", "nan"], "--watchdog nan: must be a finite number > 0"),
    (["plant", "--heartbeat", "inf"], "--heartbeat inf: must be a finite number > 0"),
    (["plant", "--window", "1.5"], "--window 1.5: a fraction of Ts in (0, 1]"),
    (["controller", "--duration", "nan", "--out", "x"], "--duration nan: must be a finite number"),
    (["controller", "--timeout", "-2", "--out", "x"], "--timeout -2.0: must be a finite number > 0"),
    (["plant", "--drop", "nan"], "--drop nan: a probability in [0, 1]"),
    (["plant", "--effects", "leakage"], "--effects is for `hil rig`"),
    (["rig", "--effects", "nonsense"], "unknown effect 'nonsense'"),
])
def test_bad_settings_are_refused_with_one_line(args, message, tmp_path):
    """Issue 17.8: --watchdog -1 (every step fail-safe, yet success) and NaN settings."""
    p = subprocess.run([sys.executable, "-m", "bench", "hil", *args, "--bind", "127.0.0.1:0",
                        "--idle", "0.1"], cwd=tmp_path, env=_env(), capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert message in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_input_channel_resyncs_after_a_jump():
    from bench.hil.plant_slave import InputChannel
    ch = InputChannel()
    for s in range(10):
        ch.accept(s, (float(s),), 0, s)
    ch.accept(30000, (9e9,), 0, 10)        # far ahead: taken once
    for s in range(10, 20):
        ch.accept(s, (float(s),), 0, s)
    assert ch.value == (19.0,) and ch.counts["resyncs"] == 1
    assert ch.counts["reordered"] == 2 and all(math.isfinite(v) for v in ch.value)


@pytest.mark.parametrize("name", ["bench.hil.dcp", "bench.hil.dcp.constants", "bench.hil.dcp.pdu",
                                  "bench.hil.dcp.description", "bench.hil.dcp.states",
                                  "bench.hil.dcp.link"])
def test_dcp_package_documents_its_api(name):
    """Issue 13: the DCP room has the API standard of the library rooms
    (tests/test_api.py's checker)."""
    from test_api import test_module_declares_all_and_documents_its_api as check
    check(name)
