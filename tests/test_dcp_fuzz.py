"""No datagram stops the DCP slave, and no sender but the master costs it a sample.

- In process (fast): every PDU type -- well formed, truncated at every
  length, mutated -- from the master's address and from another, in every
  state a session reaches, through :meth:`DcpPlantSlave.handle`: nothing
  escapes, nothing counts as an internal error.
- Over loopback: the datagrams of the report (a 4-byte RSP_ack, a 3-byte
  NTF_state_changed) leave ``bench hil plant`` serving; 10 000 mutated and
  truncated PDUs of every type from a second address while a master session
  runs cost it no fail-safe step and no command, and the slave then serves a
  new master; a flood of 50 000 command look-alikes in about 2 s likewise.
  The assertions are the slave's own counters (fail-safe steps, commands
  lost, internal errors), not wall-clock figures; the watchdog of these
  sessions is 0.25 s so that a scheduling pause of a loaded machine is not
  mistaken for what the tests look for (a command that never arrives).
- :class:`bench.hil.dcp.Link`: the attached master has a kernel queue of its
  own, which a flood from elsewhere cannot fill.
"""
import json
import random
import socket
import struct
import subprocess
import sys
import threading
import time

import pytest

from bench.hil import dcp
from bench.hil.dcp import DataType, PduType, State

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from test_dcp_slave import ROOT, Raw, SlaveProcess, _env, _kinds  # noqa: E402

pytestmark = pytest.mark.hil

#: Every PDU type id, and ids that are none.
TYPE_IDS = sorted(int(t) for t in PduType) + [0x00, 0x0B, 0x2C, 0x7F, 0x83, 0xB5, 0xE2, 0xF2,
                                              0xFF]


def _well_formed(r, ptype, seq=None, state=None, uuid=None):
    """A PDU of ``ptype`` with its layout's length and random (or given) fields."""
    if ptype not in PduType._value2member_map_:
        return bytes([ptype]) + r.randbytes(r.randrange(0, 30))
    t = PduType(ptype)
    if t == PduType.DAT_input_output:
        return dcp.encode(t, seq=r.randrange(65536), data_id=r.choice([1, 2, r.randrange(65536)]),
                          payload=r.randbytes(r.choice([0, 7, 8, 16, 40])))
    if t == PduType.CFG_parameter:
        return dcp.encode(t, seq=r.randrange(65536), receiver=1,
                          parameter_vr=r.randrange(200), source_data_type=r.randrange(14),
                          value=r.randbytes(r.choice([0, 1, 4, 8, 9])))
    if t not in dcp.LAYOUTS:
        return bytes([t]) + r.randbytes(r.randrange(3, 30))
    fmt, names = dcp.LAYOUTS[t]
    b = bytearray(bytes([t]) + r.randbytes(struct.calcsize(fmt)))
    if seq is not None and names[0] == "seq":
        struct.pack_into("<HB", b, 1, seq & 0xFFFF, 1)
        if "state_id" in names and state is not None:
            b[4] = state
    if uuid is not None and t == PduType.STC_register:
        b[5:21] = uuid
    return bytes(b)


def _mutated(r, data):
    b = bytearray(data)
    k = r.randrange(3)
    if k == 0 and b:
        return bytes(b[:r.randrange(len(b))])            # truncated
    if k == 1 and b:
        for _ in range(r.randrange(1, 4)):
            b[r.randrange(len(b))] = r.randrange(256)   # bytes flipped
        return bytes(b)
    return bytes(b) + r.randbytes(r.randrange(1, 12))   # too long


def fuzz_datagrams(r, n, uuid=None):
    """``n`` datagrams: every type id in turn, each well formed, truncated or mutated."""
    out = []
    for i in range(n):
        t = TYPE_IDS[i % len(TYPE_IDS)]
        data = _well_formed(r, t, uuid=uuid if r.random() < 0.5 else None)
        how = r.randrange(3)
        out.append(data if how == 0 else data[:r.randrange(len(data))] if how == 1
                   else _mutated(r, data))
    return out


# --- in process -----------------------------------------------------------------------

class _Harness:
    """A core-backend slave driven through handle(), its answers captured."""

    def __init__(self):
        from bench.hil.plant_slave import CorePlantModel, DcpPlantSlave
        self.logs = []
        self.slave = DcpPlantSlave(CorePlantModel(), log=self.logs.append)
        self.sent = []
        self.slave._send = lambda data, addr=None: self.sent.append(data)
        self.master = ("127.0.0.1", self.slave.addr[1] + 1)
        self.other = ("127.0.0.1", self.slave.addr[1] + 2)
        self.seq = 100
        self.internal = 0

    def tx(self, ptype, **f):
        self.seq = (self.seq + 1) & 0xFFFF
        f.setdefault("receiver", 1)
        self.slave.handle(dcp.encode(ptype, seq=self.seq, **f), self.master)

    def to(self, target):
        """A new session brought to ``target`` (CONFIGURATION ... SYNCHRONIZED)."""
        s, d = self.slave, self.slave.desc
        self.internal += s.internal_errors
        s._reset_session()
        self.seq = 100
        s.handle(dcp.encode(PduType.STC_register, seq=100, receiver=1, state_id=State.ALIVE,
                            uuid=d.uuid.bytes, op_mode=dcp.OpMode.SRT, major=1, minor=0),
                 self.master)
        ip = dcp.ip_to_u32("127.0.0.1")
        cfg = [(PduType.CFG_time_res, dict(numerator=1, denominator=500)),
               (PduType.CFG_input, dict(data_id=1, pos=0, target_vr=d.var("u").vr,
                                        source_data_type=DataType.float64))]
        cfg += [(PduType.CFG_output, dict(data_id=2, pos=i, source_vr=d.var(n).vr))
                for i, n in enumerate(("x", "v", "p1", "p2", "F"))]
        cfg += [(PduType.CFG_steps, dict(steps=1, data_id=1)),
                (PduType.CFG_steps, dict(steps=1, data_id=2)),
                (PduType.CFG_source_network_information,
                 dict(data_id=1, transport_protocol=0, port=s.addr[1], ip=ip)),
                (PduType.CFG_target_network_information,
                 dict(data_id=2, transport_protocol=0, port=self.master[1], ip=ip)),
                (PduType.CFG_scope, dict(data_id=1, scope=0)),
                (PduType.CFG_scope, dict(data_id=2, scope=0))]
        steps = [(PduType.STC_prepare, State.CONFIGURATION, {}),
                 (PduType.STC_configure, State.PREPARED, {}),
                 (PduType.STC_initialize, State.CONFIGURED, {}),
                 (PduType.STC_send_outputs, State.INITIALIZED, {}),
                 (PduType.STC_run, State.CONFIGURED, {"start_time": 0})]
        if target != State.CONFIGURATION:
            for ptype, f in cfg:
                self.tx(ptype, **f)
            for ptype, st, f in steps:
                if s.state == target:
                    break
                self.tx(ptype, state_id=st, **f)
        assert s.state == target, (s.state, target, self.logs[-5:])


@pytest.mark.parametrize("state", [State.ALIVE, State.CONFIGURATION, State.PREPARED,
                                   State.CONFIGURED, State.INITIALIZED, State.SYNCHRONIZED])
def test_no_datagram_escapes_the_slave_in_any_state(state):
    """Every type id, every truncation of a well-formed PDU, mutations, from the master
    and from another sender: handle() returns, and never counts an internal error."""
    h = _Harness()
    r = random.Random(int(state))
    n = 0
    for _ in range(6):                      # six sessions, each fuzzed from its state
        if state != State.ALIVE:
            h.to(state)
        else:
            h.internal += h.slave.internal_errors
            h.slave._reset_session()
        for t in TYPE_IDS:
            full = _well_formed(r, t, seq=h.seq + 1, state=int(h.slave.state))
            for data in [full[:k] for k in range(len(full) + 1)] + \
                    [_mutated(r, full) for _ in range(20)]:
                for addr in (h.master, h.other):
                    h.slave.handle(data, addr)
                    n += 1
                if h.slave.state in (State.RUNNING, State.ERROR_RESOLVED, State.ALIVE) and \
                        state != State.ALIVE:
                    h.to(state)          # a datagram of the master moved it on: again
    h.internal += h.slave.internal_errors
    assert n > 10000
    assert h.internal == 0, [m for m in h.logs if "internal error" in m][:5]


def test_the_reported_datagrams_are_dropped_and_counted():
    """The report's reproducers: a 4-byte RSP_ack and a 3-byte NTF_state_changed, in ALIVE
    and from the master in a session, raised AttributeError: seq.  Now dropped, counted."""
    h = _Harness()
    for data in (bytes.fromhex("b0010001"), bytes.fromhex("e00100")):
        h.slave.handle(data, h.other)
    assert h.slave.unattached == 2 and h.slave.state == State.ALIVE
    h.to(State.CONFIGURATION)
    for data in (bytes.fromhex("b0010001"), bytes.fromhex("e00100")):
        h.slave.handle(data, h.master)
        h.slave.handle(data, h.other)
    assert h.slave.rejected == 2 and h.slave.foreign == 2 and h.slave.internal_errors == 0
    assert h.slave.state == State.CONFIGURATION
    assert any("RSP_ack from 127.0.0.1:" in m and "not a PDU for a slave" in m for m in h.logs)


def test_a_start_time_far_ahead_is_refused():
    """A STC_run start time an hour ahead would hold the slave in RUNNING before its
    first step: INVALID_START_TIME beyond MAX_START_DELAY."""
    h = _Harness()
    h.to(State.SYNCHRONIZED)
    h.sent.clear()
    h.tx(PduType.STC_run, state_id=State.SYNCHRONIZED, start_time=int(time.time()) + 3600)
    nack = dcp.decode(h.sent[-1])
    assert nack.type == PduType.RSP_nack and nack.error == dcp.Error.INVALID_START_TIME
    assert h.slave.state == State.SYNCHRONIZED


def test_a_foreign_sender_is_answered_at_a_bounded_rate():
    """STC_register / INF_state from another address are answered (busy / the state) at
    most FOREIGN_ANSWERS_PER_S a second; everything else from it costs a counter."""
    from bench.hil.plant_slave import FOREIGN_ANSWERS_PER_S
    h = _Harness()
    h.to(State.CONFIGURATION)
    h.sent.clear()
    for i in range(1000):
        h.slave.handle(dcp.encode(PduType.INF_state, seq=i, receiver=1), h.other)
        h.slave.handle(dcp.encode(PduType.STC_stop, seq=h.seq + 1, receiver=1,
                                  state_id=State.CONFIGURATION), h.other)
    assert h.slave.foreign == 2000 and h.slave.state == State.CONFIGURATION
    assert 1 <= len(h.sent) <= 2 * FOREIGN_ANSWERS_PER_S


# --- the link -------------------------------------------------------------------------

def test_the_attached_master_has_a_queue_of_its_own():
    """A flood from another address fills the slave's socket buffer and the kernel drops
    datagrams; the master's datagrams, in their own queue, all arrive, and first."""
    link = dcp.Link(("127.0.0.1", 0))
    master = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    master.bind(("127.0.0.1", 0))
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flood.bind(("127.0.0.1", 0))
    try:
        assert link.attach(master.getsockname())
        link.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # the shared queue only
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with pytest.raises(OSError):       # the port is still nobody else's
            stranger.bind(link.addr)
        stranger.close()
        for i in range(2000):
            flood.sendto(b"F" + struct.pack("<H", i), link.addr)
        for i in range(50):
            master.sendto(b"M" + struct.pack("<H", i), link.addr)
        time.sleep(0.1)
        got = []
        while (pkt := link.recv(0.05)) is not None:
            got.append(pkt)
        from_master = [d for d, a in got if a == master.getsockname()]
        assert [struct.unpack("<H", d[1:])[0] for d in from_master] == list(range(50))
        assert got[:50] == [(d, master.getsockname()) for d in from_master]
        assert 0 < sum(1 for d, _ in got if d[:1] == b"F") < 2000   # the kernel dropped some
        link.detach()
        master.sendto(b"after", link.addr)
        assert link.recv(1.0) == (b"after", master.getsockname())
    finally:
        master.close()
        flood.close()
        link.close()


# --- over loopback --------------------------------------------------------------------

def _controller(slave, duration, tmp, name):
    return subprocess.Popen([sys.executable, "-m", "bench", "hil", "controller", "--backend",
                             "core", "--plant", f"{slave.addr[0]}:{slave.addr[1]}",
                             "--duration", str(duration), "--out", str(tmp / name)],
                            cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for(slave, text, timeout=60):
    t_end = time.monotonic() + timeout
    while text not in slave.log and time.monotonic() < t_end:
        time.sleep(0.01)
    assert text in slave.log, slave.log[-2000:]


def _send_paced(sock, addr, datagrams, seconds):
    t0 = time.perf_counter()
    n = len(datagrams)
    for i, d in enumerate(datagrams):
        sock.sendto(d, addr)
        ahead = t0 + seconds * (i + 1) / n - time.perf_counter()
        if ahead > 0.002:
            time.sleep(ahead)


def _session(tmp, make_datagrams, seconds, duration=5.0, between=()):
    """One master session with ``make_datagrams(slave)`` sent from another socket meanwhile
    (from the registration on, over ``seconds``); ``between`` sent while no master is
    registered; then a second master.  Returns the two session reports and the datagrams."""
    slave = SlaveProcess(tmp, "--backend", "core", "--sessions", "2", "--watchdog", "0.25")
    datagrams = make_datagrams(slave)
    hostile = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hostile.bind(("127.0.0.1", 0))
    try:
        ctl = _controller(slave, duration, tmp, "first")
        _wait_for(slave, "registered by master")
        sender = threading.Thread(target=_send_paced, args=(hostile, slave.addr, datagrams,
                                                            seconds))
        sender.start()
        sender.join(seconds + 30)
        out, err = ctl.communicate(timeout=120)
        assert ctl.returncode == 0, err[-2000:]
        first = slave.reports(1)[0]
        _send_paced(hostile, slave.addr, list(between), 0.5)
        time.sleep(0.2)
        ctl = _controller(slave, 0.5, tmp, "second")
        out, err = ctl.communicate(timeout=120)
        assert ctl.returncode == 0, err[-2000:]
        second = slave.reports(2)[1]
        assert slave.proc.wait(30) == 0, slave.log[-2000:]
        assert "Traceback" not in slave.log
        return first, second, datagrams
    finally:
        hostile.close()
        slave.close()


def _served(rep, duration):
    assert rep["ended"] == "deregistered", rep["ended"]
    assert rep["watchdog"]["failsafe_steps"] == 0, rep["events"]
    assert rep["commands"]["lost"] == 0, rep["commands"]
    assert rep["internal_errors"] == 0
    assert rep["steps"] >= int(duration * 500)


@pytest.mark.slow
def test_ten_thousand_fuzzed_pdus_during_a_session(tmp_path):
    """10 000 PDUs of every type, well formed (STC_register with the slave's uuid among
    them: a second master, told it is busy), truncated or mutated, from a second
    address over 3 s of a 5 s session."""
    between = fuzz_datagrams(random.Random(24), 1000)     # uuids random: none registers
    first, second, datagrams = _session(
        tmp_path, lambda slave: fuzz_datagrams(random.Random(23), 10_000, slave.desc.uuid.bytes),
        3.0, between=between)
    _served(first, 5.0)
    assert 0 < first["foreign"] <= 10_000
    _served(second, 0.5)
    assert second["foreign"] == 0 and second["before_register"] > 0
    print(f"fuzz: {len(datagrams)} sent during the session, {first['foreign']} counted as "
          f"foreign, fail-safe steps {first['watchdog']['failsafe_steps']}, commands lost "
          f"{first['commands']['lost']}, held {first['commands']['held']}; {len(between)} "
          f"between the sessions ({second['before_register']} read); second master "
          f"{second['ended']} after {second['steps']} steps")


@pytest.mark.slow
def test_a_flood_from_another_sender_costs_the_master_nothing(tmp_path):
    """50 000 DAT_input_output datagrams that look like commands (data id 1, 8 bytes)
    in about 2 s from another address: dropped at the address check; not a command of
    the master is lost, no fail-safe step."""
    first, second, datagrams = _session(
        tmp_path, lambda slave: [dcp.encode(PduType.DAT_input_output, seq=i & 0xFFFF, data_id=1,
                                            payload=struct.pack("<d", 1.0))
                                 for i in range(50_000)], 2.0)
    _served(first, 5.0)
    assert first["foreign"] > 0 and first["commands"]["highest_seq"] < 5000
    _served(second, 0.5)
    print(f"flood: {len(datagrams)} sent, {first['foreign']} read and dropped, fail-safe "
          f"steps {first['watchdog']['failsafe_steps']}, commands lost "
          f"{first['commands']['lost']}")


def test_the_report_reproducers_over_the_socket(tmp_path):
    """``b0010001`` and ``e00100`` sent to `bench hil plant` from any address ended it with
    a traceback; now it serves the next master."""
    slave = SlaveProcess(tmp_path, "--backend", "core", "--sessions", "1")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for hexa in ("b0010001", "e00100"):
            s.sendto(bytes.fromhex(hexa), slave.addr)
        raw = Raw(slave)
        raw.register()
        for hexa in ("b0010001", "e00100"):
            raw.send(bytes.fromhex(hexa))
            s.sendto(bytes.fromhex(hexa), slave.addr)
        r = raw.tx(PduType.INF_state)
        assert _kinds(r) == [("RSP_state_ack", State.CONFIGURATION)]
        raw.stc(PduType.STC_deregister, State.CONFIGURATION)
        rep = slave.reports(1)[0]
        assert rep["ended"] == "deregistered" and rep["before_register"] == 2
        assert rep["rejected_control"] == 2 and rep["foreign"] == 2
        assert rep["internal_errors"] == 0
        assert slave.proc.wait(20) == 0 and "Traceback" not in slave.log
    finally:
        s.close()
        slave.close()


def test_fuzz_datagrams_cover_every_type():
    """The generator of the loopback test sends every type id, each in all three forms."""
    r = random.Random(1)
    data = fuzz_datagrams(r, 10_000)
    assert {d[0] for d in data if d} >= set(TYPE_IDS)
    assert sum(1 for d in data if not d) > 0
    by_type = {t: [len(d) for d in data if d and d[0] == t] for t in PduType}
    for t in (PduType.RSP_ack, PduType.NTF_state_changed, PduType.STC_run):
        size = len(_well_formed(r, t))
        lens = by_type[t]
        assert size in lens and min(lens) < size and max(lens) > size, t


def test_report_json_keeps_the_new_counters(tmp_path):
    """internal_errors and master_timeout_s are in every session report."""
    from bench.hil.plant_slave import DEFAULT_MASTER_TIMEOUT, write_reports
    h = _Harness()
    rep = h.slave.session_report("deregistered")
    write_reports(tmp_path / "r.json", [rep])
    back = json.loads((tmp_path / "r.json").read_text())[0]
    assert back["internal_errors"] == 0 and back["master_timeout_s"] == DEFAULT_MASTER_TIMEOUT
