"""The controller side of the HIL loop: a DCP master with the trajectory and
controller FMUs, paced at 500 Hz against a remote plant slave.

``python -m bench hil controller --plant HOST:PORT --scenario NAME
--duration S --out DIR`` registers with the slave (:mod:`bench.hil.plant_slave`),
configures it through the DCP control PDUs (data ids, steps, time
resolution, network information, the plant's parameters of the scenario),
initialises it, runs it, and closes the loop in real time:

    at its deadline k (phase-locked to the arrival of the slave's y_k):
      wait for y_k (DAT_input_output, sequence id k + base: the slave numbers
      its samples from 0, base = the samples it sent before RUNNING) until
      deadline_k + window (default 0.5*Ts), else keep the last y (counted);
      read the Trajectory's references at t_k, set the controller FMU's
      inputs, doStep(t_k, Ts), read u_k; send u_k (sequence id k, this side's counter);
      Trajectory.doStep(t_k, Ts).

Row k of the trace holds the plant's samples at t_k and u_k (the offline
convention of docs/INTERFACES.md), so with no loss the trace is the offline
co-simulation (:func:`bench.fmi.loop.run_fmus`) of the same scenario.

A sample that misses its window is a one-sample delay of that y (here) or
u (at the plant); both sides record them (``y_age`` in the trace, the
slave's ``--record-steps`` report), and :func:`replay_offline` re-runs the
same FMUs offline with exactly those misses: it reproduces a HIL run's
numbers whatever the load (tests/test_hil.py); it runs in the bench's
Gauss-Seidel driver (bench.schemes.drivers) with a plant stepper that
replays the misses.

The session (issue 11): CFG_scope for both data ids, CFG_time_res, CFG_input,
CFG_output, CFG_steps, the network information, the plant's parameters;
INF_state as heartbeat; a refused STC_register (busy), an error state of the
slave (INF_error) or a NACK become one-line errors (:class:`HilError`).

Phase lock: the master's schedule ``t0 + k*Ts`` starts at the arrival of
y_0 and is pulled earlier whenever a y_k arrives earlier than its deadline
(t0 tracks the least transport delay; re-estimated every 500 steps, so a
slow drift between two machines' clocks is followed).

Outputs in ``--out DIR``: ``trace.csv`` (+ ``trace.json`` sidecar, the
exchange format), ``timing.txt`` (the timing report), ``timing.json``,
``lateness.png`` (start-lateness histogram) and
``slave_description.xml`` (the description the master configured against).
"""
import gc
import json
import struct
import sys
import time
from pathlib import Path

import numpy as np
from hydroservo.errors import BenchError

from bench.hil import dcp
from bench.hil.dcp import Error, PduType, State
from bench.hil.plant_slave import InputChannel
from bench.hil.realtime import Pacer, Timing, format_summary, lateness_histogram, quiet_gc
from bench.progress import check_interrupt

#: Data ids of the two directions.
DATA_COMMAND, DATA_SENSORS = 1, 2
SLAVE_ID = 1
PLANT_OUTPUTS = ("x", "v", "p1", "p2", "F")
DEFAULT_WINDOW = 0.5
#: Steps between phase re-estimates.
PHASE_BLOCK = 500


def log_stderr(msg):
    print(f"[hil controller] {msg}", file=sys.stderr, flush=True)


class HilError(BenchError):
    """The HIL run could not go on (peer gone, slave refused); one line, no traceback."""


# --- the controller side's models ----------------------------------------------------

class FmuControllerSide:
    """Trajectory + controller FMU (bench.fmi.unit.FmuUnit), stepped by the master."""

    backend = "fmu"

    def __init__(self, exp, fmu_dir=None, fmus=None, maps=None):
        from bench.experiment.experiment import CONTROLLER_IO
        from bench.fmi import contract
        from bench.fmi.loop import TRAJ_OUTPUTS, _by_model, open_units
        self.exp = exp
        # the same set-up as the offline loop (parameters from the experiment's slots);
        # fmus/maps: a plug-in controller FMU ({"controller": path}, docs/INTERFACES.md)
        units = open_units(exp, ("Trajectory", exp.controller_fmu), fmu_dir, suffix="_hil",
                           fmus=_by_model(exp, fmus), maps=_by_model(exp, maps))
        self.traj, self.ctrl = units["Trajectory"], units[exp.controller_fmu]
        self.units = [self.traj, self.ctrl]
        ins, outs = (contract.controller_io(self.ctrl) if self.ctrl.plug_in
                     else CONTROLLER_IO[exp.controller_fmu])
        self.ref_names = tuple(TRAJ_OUTPUTS)
        self.out_names = tuple(outs)
        self.columns = ("time", "u", "x", "p1", "p2", "v", "F") + self.ref_names + \
            tuple(outs[1:])
        self._refs = np.zeros(len(self.ref_names))
        self._in = np.zeros(len(ins))
        self._out = np.zeros(len(outs))
        self._ref_vr = self.traj.vr_array(self.ref_names, ("output",))
        self._in_vr = self.ctrl.vr_array(ins, ("input",))
        self._out_vr = self.ctrl.vr_array(outs, ("output",))
        # where each controller input comes from: ('y', i) plant output or ('r', i) reference
        self._src = []
        for n in ins:
            if n in PLANT_OUTPUTS:
                self._src.append((0, PLANT_OUTPUTS.index(n)))
            else:
                self._src.append((1, self.ref_names.index(n)))

    def compute(self, k, t, y, row):
        """u_k from the plant's y_k (x, v, p1, p2, F); fills ``row`` (self.columns)."""
        tr, ct = self.traj, self.ctrl
        refs, inp, out = self._refs, self._in, self._out
        s = tr.get_real(tr.c, self._ref_vr[0], self._ref_vr[1], refs.ctypes.data)
        if s:
            tr.fail(s, "fmi2GetReal", t)
        for j, (kind, i) in enumerate(self._src):
            inp[j] = y[i] if kind == 0 else refs[i]
        s = ct.set_real(ct.c, self._in_vr[0], self._in_vr[1], inp.ctypes.data)
        if s:
            ct.fail(s, "fmi2SetReal", t)
        s = ct.do_step(ct.c, t, self.exp.Ts, 1)
        if s:
            ct.fail(s, "fmi2DoStep", t)
        s = ct.get_real(ct.c, self._out_vr[0], self._out_vr[1], out.ctypes.data)
        if s:
            ct.fail(s, "fmi2GetReal", t)
        u = float(out[0])
        row[0] = t
        row[1] = u
        row[2], row[3], row[4], row[5], row[6] = y[0], y[2], y[3], y[1], y[4]
        nr = len(refs)
        row[7:7 + nr] = refs
        row[7 + nr:6 + nr + len(out)] = out[1:]
        return u

    def warm_up(self, y):
        """One compute + advance on saved FMU states, then restored (the first
        step's one-off costs are paid before the run)."""
        saved = [(u, u.fmu.getFMUstate()) for u in self.units]
        try:
            self.compute(0, 0.0, y, np.zeros(len(self.columns)))
            self.advance(0.0)
        finally:
            for u, st in saved:
                u.fmu.setFMUstate(st)
                u.fmu.freeFMUstate(st)

    def advance(self, t):
        tr = self.traj
        s = tr.do_step(tr.c, t, self.exp.Ts, 1)
        if s:
            tr.fail(s, "fmi2DoStep", t)

    def close(self):
        for u in reversed(self.units):
            try:
                u.close()
            except Exception:
                pass
        self.units = []


class CoreControllerSide:
    """Development stand-in: hydroservo.trajectory.evaluate + controller.control in process."""

    backend = "core"

    def __init__(self, exp, fmu_dir=None):
        from hydroservo import controller as ctl
        from hydroservo import trajectory as traj
        self.exp = exp
        self._ctl, self._traj = ctl, traj
        self.cs = ctl.new_state()
        self.ref = np.zeros(traj.N_OUT)
        self.ref_names = tuple(traj.OUTPUTS)
        self.columns = ("time", "u", "x", "p1", "p2", "v", "F") + self.ref_names + ("v_est", "F_d")

    def compute(self, k, t, y, row):
        ctl = self._ctl
        self._traj.evaluate(t, self.exp.Pt, self.ref)
        u = float(ctl.control(y[0], y[2], y[3], self.ref, self.exp.Pc, self.cs))
        row[0] = t
        row[1] = u
        row[2], row[3], row[4], row[5], row[6] = y[0], y[2], y[3], y[1], y[4]
        row[7:7 + len(self.ref)] = self.ref
        row[7 + len(self.ref)] = self.cs[ctl.S_VHAT]
        row[8 + len(self.ref)] = self.cs[ctl.S_FD]
        return u

    def warm_up(self, y):
        cs = self.cs.copy()
        self.compute(0, 0.0, y, np.zeros(len(self.columns)))
        self.cs[:] = cs

    def advance(self, t):
        pass

    def close(self):
        pass


def slave_descriptions(fmu_dir=None, backend="fmu", path=None):
    """Candidate descriptions of the slave: a given XML file, or those of the
    plant FMUs this master has (HydraulicPlant, then HydraulicRig)."""
    if path:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise BenchError(f"{path}: cannot read the slave description ({exc.strerror})") from None
        try:
            return [dcp.parse_slave_description(text)]
        except ValueError as exc:
            raise BenchError(f"{path}: {exc}") from None
    from bench.hil.plant_slave import CorePlantModel, FmuPlantModel
    if backend == "core":
        return [CorePlantModel().description(500.0, "", 0)]
    from bench.fmi.freshness import DEFAULT_FMU_DIR
    d = Path(fmu_dir) if fmu_dir else DEFAULT_FMU_DIR
    out = []
    for name in ("HydraulicPlant", "HydraulicRig"):
        p = d / f"{name}.fmu"
        if p.is_file():
            out.append(FmuPlantModel(name, p).description(500.0, "", 0))
    if not out:
        raise BenchError(f"{d}: no HydraulicPlant.fmu to describe the slave (build the FMUs "
                         f"with `python build_fmus.py`, or pass --slave-description)")
    return out


def data_address(desc, plant) -> tuple:
    """Where the slave takes the commands (DAT_input_output): ``((host, port), why)``.

    The port comes from the slave description's UDP_IPv4 ``DAT_input_output``
    (DCP 1.0: the slave binds the port of CFG_source_network_information, which
    must be one it lists): the control port if the description lists it (one
    socket for both, as the bench's slave and DCPLib's share it), else the first
    ``AvailablePort``, else the first port of the first ``AvailablePortRange``;
    a description without data ports (or the master's own, port 0) gets the
    control port.  The host is the element's ``host``, else that of the
    control address ``plant`` (where the slave listens).

    Parameters
    ----------
    desc : SlaveDescription
        The slave's description.
    plant : tuple
        (host, port) of the slave's control socket.
    """
    host = desc.data_host if desc.data_host not in ("", "0.0.0.0") else plant[0]
    ports = [p for p in desc.data_ports if p > 0]
    if desc.accepts_data_port(plant[1]):
        return (host, plant[1]), "the control port, which the slave description lists for data"
    if ports:
        return (host, ports[0]), "the first AvailablePort of the slave description"
    if desc.data_port_ranges:
        lo, hi = desc.data_port_ranges[0]
        return (host, lo), f"the first port of the description's AvailablePortRange {lo}-{hi}"
    return (host, plant[1]), "the control port (the description declares no data port)"


# --- the master ---------------------------------------------------------------------

class HilMaster:
    """DCP master of one plant slave, closing the loop with a controller side."""

    def __init__(self, exp, side, plant, bind=("127.0.0.1", 0), timeout=2.0,
                 window=DEFAULT_WINDOW, faults=None, log=log_stderr, spin_ns=None,
                 retries=5, retry_s=0.2, mute_after=None):
        self.exp = exp
        self.side = side
        self.plant = plant
        self.link = dcp.Link(bind, peer=plant, faults=faults)
        self.timeout = float(timeout)
        self.window = float(window)
        self.log = log
        self.spin_ns = spin_ns
        self.retries = retries
        self.retry_s = retry_s
        self.mute_after = mute_after
        self.data_addr = plant       # where the commands go (data_address, at connect)
        self.seq = 0
        self.slave_state = None
        self.desc = None
        self.channel = InputChannel()
        self.timing = None
        self.stale = []
        self.events = []
        self.malformed_log = 0
        self.seq_at_register = 0
        self.y_base = 0              # sequence id of the plant's output at sample 0
        self.sent_before_run = 0     # output samples the slave sent before RUNNING
        self.heartbeat_ns = None     # send INF_state this often (the slave monitors it)
        self.last_heartbeat_ns = 0
        self.nacks = 0

    # -- control transactions
    def _rx_control(self, data):
        """Bookkeeping of a response/notification; returns the decoded PDU or None.
        An output sample of the plant before RUNNING (the initial outputs of
        STC_send_outputs) goes into the sensor channel."""
        try:
            pdu = dcp.decode(data)
        except dcp.MalformedPdu as exc:
            self._malformed(exc)
            return None
        if pdu.type == PduType.NTF_state_changed:
            self.slave_state = State(pdu.state_id) if pdu.state_id in State._value2member_map_ \
                else pdu.state_id
        elif pdu.type == PduType.DAT_input_output and pdu.data_id == DATA_SENSORS and \
                len(pdu.payload) == 8 * len(PLANT_OUTPUTS):
            vals = struct.unpack(f"<{len(PLANT_OUTPUTS)}d", pdu.payload)
            self.channel.accept(pdu.seq, vals, time.perf_counter_ns(), 0)
        return pdu

    def _heartbeat(self):
        """An INF_state when the slave's heartbeat interval asks for one (it
        takes the next control sequence id; its RSP_state_ack is not awaited)."""
        now = time.perf_counter_ns()
        if self.heartbeat_ns and now - self.last_heartbeat_ns > self.heartbeat_ns:
            self.last_heartbeat_ns = now
            self.seq = (self.seq + 1) & 0xFFFF
            self.link.send(dcp.encode(PduType.INF_state, seq=self.seq, receiver=SLAVE_ID))

    def _malformed(self, exc):
        self.channel.counts["malformed"] += 1
        n = self.channel.counts["malformed"]
        if n <= 5 or n % 100 == 0:
            self.log(f"malformed datagram from the plant dropped ({exc}); {n} so far")

    def request(self, ptype, state=None, what=None, wait=None, **fields):
        """Send a control PDU, wait for its RSP_ack (retransmitting), and for the
        slave to reach ``state`` (NTF_state_changed) if given."""
        self.seq = (self.seq + 1) & 0xFFFF
        seq = self.seq
        if ptype != PduType.STC_register:
            fields.setdefault("receiver", SLAVE_ID)
        data = dcp.encode(ptype, seq=seq, **fields)
        name = what or PduType(ptype).name
        acked = False
        resyncs = 0
        for attempt in range(self.retries + 1):
            self.link.send(data)
            t_end = time.monotonic() + self.retry_s
            while time.monotonic() < t_end:
                pkt = self.link.recv(max(1e-4, t_end - time.monotonic()))
                if pkt is None:
                    continue
                pdu = self._rx_control(pkt[0])
                if pdu is None:
                    continue
                if pdu.type == PduType.RSP_ack and pdu.resp_seq == seq:
                    acked = True
                elif pdu.type == PduType.RSP_nack and pdu.resp_seq == seq:
                    err = Error(pdu.error) if pdu.error in Error._value2member_map_ else pdu.error
                    if err == Error.INVALID_SEQUENCE_ID and attempt > 0 and \
                            pdu.exp_seq == (seq + 1) & 0xFFFF:
                        acked = True   # a retransmission of a PDU the slave took already
                    elif err == Error.INVALID_SEQUENCE_ID and resyncs < 2 and \
                            pdu.exp_seq != seq:
                        resyncs += 1   # a lost heartbeat: continue where the slave expects
                        self.seq = seq = pdu.exp_seq
                        data = dcp.encode(ptype, seq=seq, **fields)
                        self.link.send(data)
                        continue
                    elif err == Error.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE and \
                            ptype == PduType.STC_register:
                        raise HilError(self._busy_message())
                    else:
                        self.nacks += 1
                        raise HilError(self._nack_message(name, err))
                if acked and (state is None or self.slave_state == state):
                    return pdu
                if self.slave_state in (State.ERROR_HANDLING, State.ERROR_RESOLVED) and \
                        ptype not in (PduType.STC_reset, PduType.STC_deregister):
                    raise HilError(self._error_message(name))
            if acked:
                break
        if not acked:
            raise HilError(f"no DCP slave answers at {self.plant[0]}:{self.plant[1]} "
                           f"({name} unacknowledged after {self.retries + 1} tries; is "
                           f"`python -m bench hil plant --bind {self.plant[0]}:{self.plant[1]}` "
                           f"running?)")
        # acked, but the state notification has not come yet
        t_end = time.monotonic() + (wait or self.timeout)
        while self.slave_state != state and time.monotonic() < t_end:
            pkt = self.link.recv(0.05)
            if pkt is None:
                continue
            pdu = self._rx_control(pkt[0])
            if pdu is not None and pdu.type == PduType.RSP_nack and pdu.resp_seq == seq:
                err = Error(pdu.error) if pdu.error in Error._value2member_map_ else pdu.error
                raise HilError(self._nack_message(name, err) + " (see the plant's log)")
            if self.slave_state in (State.ERROR_HANDLING, State.ERROR_RESOLVED) and \
                    state not in (State.ERROR_HANDLING, State.ERROR_RESOLVED):
                raise HilError(self._error_message(name))
            self._heartbeat()
        if self.slave_state != state:
            raise HilError(f"slave did not reach {state.name} after {name} (state "
                           f"{getattr(self.slave_state, 'name', self.slave_state)})")
        return None

    def _busy_message(self):
        """The slave refused STC_register: ask its state (INF_state) for the message."""
        probe_seq = 0
        self.link.send(dcp.encode(PduType.INF_state, seq=probe_seq, receiver=SLAVE_ID))
        t_end = time.monotonic() + self.retry_s
        st = None
        while time.monotonic() < t_end and st is None:
            pkt = self.link.recv(0.05)
            if pkt is None:
                continue
            try:
                pdu = dcp.decode(pkt[0])
            except dcp.MalformedPdu:
                continue
            if pdu.type == PduType.RSP_state_ack:
                st = pdu.state_id
        what = State(st).name if st in State._value2member_map_ else "not ALIVE"
        return (f"the slave at {self.plant[0]}:{self.plant[1]} is busy: it serves another "
                f"master (state {what}); STC_register refused")

    def _error_message(self, name):
        """The slave went to ERROR_HANDLING/ERROR_RESOLVED: its error code (INF_error)."""
        self.seq = (self.seq + 1) & 0xFFFF
        self.link.send(dcp.encode(PduType.INF_error, seq=self.seq, receiver=SLAVE_ID))
        t_end = time.monotonic() + self.retry_s * 2
        code = None
        while time.monotonic() < t_end and code is None:
            pkt = self.link.recv(0.05)
            if pkt is None:
                continue
            pdu = self._rx_control(pkt[0])
            if pdu is not None and pdu.type == PduType.RSP_error_ack:
                code = pdu.error
        return (f"slave went to {getattr(self.slave_state, 'name', self.slave_state)} after "
                f"{name}: error {dcp.error_name(code) if code is not None else '(no answer)'} "
                f"(see the plant's log)")

    def _nack_message(self, name, err):
        ename = getattr(err, "name", err)
        hint = ""
        if err == Error.INVALID_UUID:
            hint = " (the slave serves another model than this description)"
        return f"slave refused {name}: {ename}{hint}"

    # -- setup
    def connect(self, descriptions):
        """Register with the first description whose uuid the slave accepts, and
        configure it; the slave ends in CONFIGURED with its initial outputs sent."""
        # the first step's one-off costs here, before the session (the slave may monitor
        # a heartbeat while we are busy)
        y0 = self.exp.y0
        from hydroservo.plant import fluid_force
        self.side.warm_up((y0[0], y0[1], y0[2], y0[3], float(fluid_force(y0, self.exp.P))))
        last = None
        for desc in descriptions:
            try:
                self.request(PduType.STC_register, State.CONFIGURATION, receiver=SLAVE_ID,
                             state_id=State.ALIVE, uuid=desc.uuid.bytes, op_mode=dcp.OpMode.SRT,
                             major=dcp.MAJOR_VERSION, minor=dcp.MINOR_VERSION)
                self.desc = desc
                self.seq_at_register = self.seq
                break
            except HilError as exc:
                last = exc
                if "INVALID_UUID" not in str(exc):
                    raise
        if self.desc is None:
            raise HilError(f"{last}; tried {', '.join(d.name for d in descriptions)}")
        desc = self.desc
        self.log(f"registered with {desc.name} at {self.plant[0]}:{self.plant[1]}")
        # INF_state as heartbeat: a quarter of the interval the slave declares, else every
        # 0.25 s (a slave that does not monitor it just answers)
        self.heartbeat_ns = int(min(desc.heartbeat or 1.0, 1.0) * 1e9 / 4)
        self.last_heartbeat_ns = time.perf_counter_ns()
        st = State.CONFIGURATION
        for data_id in (DATA_COMMAND, DATA_SENSORS):
            self.request(PduType.CFG_scope, what=f"CFG_scope(data {data_id})", data_id=data_id,
                         scope=dcp.Scope.Initialization_Run_NonRealTime)
        rate = round(1.0 / self.exp.Ts)
        self.request(PduType.CFG_time_res, numerator=1, denominator=int(rate))
        self.request(PduType.CFG_input, data_id=DATA_COMMAND, pos=0, target_vr=desc.var("u").vr,
                     source_data_type=dcp.DataType.float64)
        for i, n in enumerate(PLANT_OUTPUTS):
            self.request(PduType.CFG_output, data_id=DATA_SENSORS, pos=i, source_vr=desc.var(n).vr)
        self.request(PduType.CFG_steps, steps=1, data_id=DATA_COMMAND)
        self.request(PduType.CFG_steps, steps=1, data_id=DATA_SENSORS)
        host, port = self.link.addr
        self.request(PduType.CFG_target_network_information, data_id=DATA_SENSORS,
                     transport_protocol=dcp.UDP_IPv4, port=port, ip=dcp.ip_to_u32(host))
        self.data_addr, why = data_address(desc, self.plant)
        self.log(f"data ports: commands to {self.data_addr[0]}:{self.data_addr[1]} ({why}); "
                 f"outputs to {host}:{port}; control {self.plant[0]}:{self.plant[1]}")
        self.request(PduType.CFG_source_network_information, data_id=DATA_COMMAND,
                     transport_protocol=dcp.UDP_IPv4, port=self.data_addr[1],
                     ip=dcp.ip_to_u32(self.data_addr[0]))
        for name, value in self.plant_parameters().items():
            try:
                v = desc.var(name)
            except KeyError:
                raise HilError(f"slave {desc.name} has no parameter '{name}'") from None
            raw = dcp.encode_value(v.dtype, int(value) if v.dtype != dcp.DataType.float64
                                   else float(value))
            self.request(PduType.CFG_parameter, what=f"CFG_parameter {name}",
                         parameter_vr=v.vr, source_data_type=v.dtype, value=raw)
        self.request(PduType.STC_prepare, State.PREPARED, state_id=st)
        # instantiating and initialising the FMU (and its warm-up step) may take seconds
        self.request(PduType.STC_configure, State.CONFIGURED, state_id=State.PREPARED,
                     wait=max(self.timeout, 60.0))
        self.request(PduType.STC_initialize, State.INITIALIZED, state_id=State.CONFIGURED,
                     wait=max(self.timeout, 60.0))
        self.request(PduType.STC_send_outputs, State.CONFIGURED, state_id=State.INITIALIZED)
        self.sent_before_run = 1   # the initial outputs (scope Initialization_Run), id 0

    def plant_parameters(self):
        from bench.experiment.slots import plant_parameters
        return plant_parameters(self.exp)

    # -- the run
    def run(self, n=None):
        """Run n samples (default: the experiment's) in real time; returns the record array."""
        exp, side, link, ch = self.exp, self.side, self.link, self.channel
        n = exp.n if n is None else int(n)
        Ts = exp.Ts
        # everything the run holds is allocated before the slave leaves CONFIGURED
        cols = side.columns
        rec = np.full((n, len(cols) + 1), np.nan)
        self.columns = cols + ("y_age",)
        timing = self.timing = Timing(Ts, max(1024, n))
        self.request(PduType.STC_run, State.SYNCHRONIZED, state_id=State.CONFIGURED, start_time=0)
        # output samples sent before RUNNING (the initial outputs, or a slave that steps in
        # SYNCHRONIZED) come before sample 0 of the run
        base = max(self.sent_before_run, ch.highest + 1)
        self.seq = (self.seq + 1) & 0xFFFF
        run_pdu = dcp.encode(PduType.STC_run, seq=self.seq, receiver=SLAVE_ID,
                             state_id=State.SYNCHRONIZED, start_time=0)
        cmd = dcp.DataCodec(DATA_COMMAND, [dcp.DataType.float64])
        sens = dcp.DataCodec(DATA_SENSORS, [dcp.DataType.float64] * len(PLANT_OUTPUTS))
        s_size, s_unpack = sens.size, sens.struct.unpack
        pacer = Pacer(Ts, **({"spin_ns": self.spin_ns} if self.spin_ns is not None else {}))
        clock = time.perf_counter_ns
        window_ns = int(self.window * Ts * 1e9)
        timeout_ns = int(self.timeout * 1e9)
        period = pacer.period_ns
        plant = self.plant
        mute_k = None if self.mute_after is None else int(round(self.mute_after / Ts))
        # start: STC_run, then the first y fixes the phase
        gc.collect()
        link.send(run_pdu)
        t_end = time.monotonic() + max(self.timeout, 1.0)
        y = None
        acked = False
        while y is None:
            pkt = link.recv(0.05)
            if time.monotonic() > t_end:
                raise HilError(f"plant at {plant[0]}:{plant[1]} did not start running "
                               f"(no outputs within {max(self.timeout, 1.0):g} s)")
            if pkt is None:
                if not acked:
                    link.send(run_pdu)
                continue
            data = pkt[0]
            if len(data) == s_size and data[0] == 0xF0:
                vals = s_unpack(data)
                if vals[2] == DATA_SENSORS and self.slave_state != State.RUNNING:
                    ch.accept(vals[1], vals[3:], clock(), 0)   # still before the run
                    base = max(base, ch.highest + 1)
                    continue
                if vals[2] == DATA_SENSORS and ((vals[1] - base) & 0xFFFF) < 0x8000:
                    # the first sample (y_0, or a later one if y_0 was lost) fixes the phase
                    r = clock()
                    ch.accept(vals[1], vals[3:], r, base)
                    y = vals[3:]
                    pacer.start(r - ((vals[1] - base) & 0xFFFF) * pacer.period_ns)
                    continue
            pdu = self._rx_control(data)
            if pdu is not None and pdu.type == PduType.RSP_ack and pdu.resp_seq == self.seq:
                acked = True
            elif pdu is not None and pdu.type == PduType.RSP_nack and pdu.resp_seq == self.seq:
                raise HilError(self._nack_message("STC_run", Error(pdu.error)))
        timing.wall_start_ns = pacer.t0_ns
        self.y_base = base = ch.highest - ((ch.highest - base) & 0xFFFF)
        last_rx = clock()
        block_min = None
        ended = None
        with quiet_gc(collect=False):
            for k in range(n):
                check_interrupt()   # a SIGINT/SIGTERM an FMU's Python code swallowed
                now, late = pacer.wait(k)
                deadline = pacer.deadline(k)
                c_wait_end = deadline + window_ns
                while ch.highest < k + base:
                    rest = c_wait_end - clock()
                    if rest <= 0:
                        break
                    pkt = link.recv(rest * 1e-9)
                    if pkt is None:
                        break
                    data = pkt[0]
                    if len(data) == s_size and data[0] == 0xF0:
                        vals = s_unpack(data)
                        if vals[2] == DATA_SENSORS:
                            r = clock()
                            last_rx = r
                            before = ch.highest
                            ch.accept(vals[1], vals[3:], r, k + base)
                            if ch.highest > before:
                                cand = r - (ch.highest - base) * period
                                if cand < pacer.t0_ns:
                                    pacer.t0_ns = cand
                                block_min = cand if block_min is None else min(block_min, cand)
                            continue
                    pdu = self._rx_control(data)
                    if pdu is None:
                        continue
                    if pdu.type == PduType.DAT_input_output:  # wrong data id or size
                        self._malformed(f"DAT_input_output of {len(data)} bytes, data id "
                                        f"{pdu.data_id}")
                        continue
                    last_rx = clock()
                    if pdu.type == PduType.NTF_state_changed and pdu.state_id != State.RUNNING:
                        ended = (f"plant left RUNNING (state "
                                 f"{getattr(self.slave_state, 'name', self.slave_state)}) at "
                                 f"t = {k * Ts:.3f} s")
                        break
                if ended:
                    break
                c1 = clock()
                if c1 - last_rx > timeout_ns:
                    ended = (f"plant at {plant[0]}:{plant[1]} silent for {self.timeout:g} s: "
                             f"run ended at t = {k * Ts:.3f} s")
                    break
                if ch.highest == k + base:
                    ch.counts["fresh"] += 1
                else:
                    ch.counts["held"] += 1
                y = ch.value
                row = rec[k]
                t = k * Ts
                u = side.compute(k, t, y, row)
                row[-1] = k + base - ch.highest
                if mute_k is None or k < mute_k:
                    link.send_data(cmd.pack(k, (u,)), k, self.data_addr)
                if self.heartbeat_ns:
                    self._heartbeat()
                side.advance(t)
                end = clock()
                timing.add(late, end - c1, end - now, end > deadline + period)
                if (k + 1) % PHASE_BLOCK == 0 and block_min is not None:
                    pacer.t0_ns = block_min  # follow a drift either way
                    block_min = None
        link.flush(self.data_addr)
        timing.wall_end_ns = clock()
        self.samples = k + 1 if not ended else k
        self.ended = ended
        if ended:
            self.events.append(ended)
            self.log(ended)
        return rec[:self.samples]

    def stop(self):
        """STC_stop and STC_deregister; quiet if the slave is gone already."""
        if self.ended and "silent" in self.ended:
            return
        try:
            st = self.slave_state
            if st in (State.RUNNING, State.SYNCHRONIZED, State.CONFIGURED, State.PREPARED):
                self.request(PduType.STC_stop, State.STOPPED, state_id=st)
            if self.slave_state in (State.STOPPED, State.ERROR_RESOLVED, State.CONFIGURATION):
                self.request(PduType.STC_deregister, State.ALIVE, state_id=self.slave_state)
        except HilError as exc:
            self.log(f"closing the session: {exc}")

    def abort(self):
        """Best effort after a failure here: the slave stopped and deregistered, so
        that it serves the next master at once.  The slave's state is asked first
        (INF_state; a NACK INVALID_SEQUENCE_ID gives the counter the slave
        expects), so STC_stop carries the right sequence and state ids whatever
        was sent or lost before the failure.  A short exchange (a few tenths of
        a second); a slave that does not answer is left to its master timeout."""
        if self.desc is None:
            return
        self.retries, self.retry_s = 1, 0.1
        try:
            st = self.ask_state()
            if st in dcp.TRANSITIONS[PduType.STC_stop]:
                self.request(PduType.STC_stop, State.STOPPED, state_id=st, wait=1.0)
            st = self.slave_state
            if st in dcp.TRANSITIONS[PduType.STC_deregister]:
                self.request(PduType.STC_deregister, State.ALIVE, state_id=st, wait=1.0)
        except HilError as exc:
            self.log(f"aborting the session: {exc}")

    def ask_state(self):
        """The slave's state by INF_state (None without an answer); the control
        counter follows the id a NACK says the slave expects."""
        for _ in range(3):
            self.seq = (self.seq + 1) & 0xFFFF
            seq = self.seq
            self.link.send(dcp.encode(PduType.INF_state, seq=seq, receiver=SLAVE_ID))
            t_end = time.monotonic() + self.retry_s
            while time.monotonic() < t_end:
                pkt = self.link.recv(max(1e-4, t_end - time.monotonic()))
                pdu = self._rx_control(pkt[0]) if pkt is not None else None
                if pdu is None or pdu.fields.get("resp_seq") != seq:
                    continue
                if pdu.type == PduType.RSP_state_ack:
                    st = pdu.state_id
                    self.slave_state = State(st) if st in State._value2member_map_ else st
                    return self.slave_state
                if pdu.type == PduType.RSP_nack and pdu.error == Error.INVALID_SEQUENCE_ID:
                    self.seq = (pdu.exp_seq - 1) & 0xFFFF
                    break
        return None

    def report(self):
        return {"master": "controller", "backend": self.side.backend,
                "slave": self.desc.name if self.desc else None,
                "samples": getattr(self, "samples", 0), "ended": getattr(self, "ended", None),
                "sensors": self.channel.report(), "faults": (self.link.faults.counts
                                                             if self.link.faults else None),
                "window": self.window, "events": self.events,
                "timing": self.timing.summary() if self.timing else None}

    def close(self):
        self.link.close()


def format_report(r):
    s = r["sensors"]
    lines = [f"HIL controller run against {r['slave']} ({r['backend']}): {r['samples']} samples"
             + (f" -- {r['ended']}" if r["ended"] else ""),
             f"  plant outputs: received {s['received']}, fresh {s['fresh']}, held {s['held']}, "
             f"late {s['late']}, lost {s['lost']}, duplicates {s['duplicates']}, "
             f"reordered {s['reordered']}, malformed {s['malformed']}"]
    if r["faults"]:
        lines.append(f"  injected on the commands: {r['faults']}")
    if r["timing"]:
        lines.append(format_summary(r["timing"], "  controller timing"))
    return "\n".join(lines)


def run_hil(scenario, plant, out=None, duration=None, controller=None, friction=None, rig=None,
            fmu_dir=None, backend="fmu", bind=("127.0.0.1", 0), timeout=2.0,
            window=DEFAULT_WINDOW, faults=None, slave_description=None, log=log_stderr,
            mute_after=None, spin_ns=None, fmus=None, maps=None):
    """One HIL run; returns (Record, report).  Writes the trace and the
    timing report into ``out`` if given (also after a peer vanished).
    ``fmus``/``maps``: a plug-in controller FMU (``{"controller": path}``, FMU backend)."""
    from bench.experiment.experiment import Record, experiment
    exp = experiment(scenario, rig, controller, friction, duration)
    descs = slave_descriptions(fmu_dir, backend, slave_description)
    if fmus and fmus.get("controller") and backend == "core":
        raise HilError("hil controller: --controller-fmu needs --backend fmu")
    side = (CoreControllerSide(exp, fmu_dir) if backend == "core"
            else FmuControllerSide(exp, fmu_dir, fmus=fmus, maps=maps))
    master = HilMaster(exp, side, plant, bind, timeout, window, faults, log,
                       mute_after=mute_after, spin_ns=spin_ns)
    try:
        master.connect(descs)
        data = master.run()
        master.stop()
    except BaseException:
        master.abort()
        raise
    finally:
        side.close()
        master.close()
    report = master.report()
    meta = dict(exp.describe(), runner="HIL: controller FMUs here, plant DCP slave over UDP",
                master=("real time 500 Hz; row k = plant samples at t_k (DAT sequence k + base) and "
                        "u_k computed from them (docs/INTERFACES.md); a lost y_k is held"),
                plant=f"{plant[0]}:{plant[1]}", slave=report["slave"])
    rec = Record(master.columns, np.ascontiguousarray(data), meta)
    if out is not None:
        write_outputs(out, rec, report, master, exp)
    if report["ended"]:
        raise HilError(report["ended"] + (f" (partial trace in {out})" if out else ""))
    return rec, report


def write_outputs(out, rec, report, master, exp):
    from bench.traces import write_trace
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cols = {c: rec[c] for c in rec.columns}
    sidecar = {"experiment": exp.scenario.name, "rate": 1.0 / exp.Ts,
               "controller": exp.controller, "notes": rec.meta["master"],
               "hil": {k: report[k] for k in ("slave", "samples", "ended", "sensors", "faults")}}
    if len(rec) >= 2:
        write_trace(out / "trace.csv", cols, comments=[
            f"HIL run of scenario {exp.scenario.name}: {exp.scenario.description}",
            f"plant: {rec.meta['slave']} at {rec.meta['plant']} (DCP 1.0 over UDP, soft real time)",
            "y_age: samples since the plant output used in this row was sent (0 = fresh)"],
            sidecar=sidecar)
    text = format_report(report)
    (out / "timing.txt").write_text(text + "\n", encoding="utf-8")
    (out / "timing.json").write_text(json.dumps(report, indent=2, default=str) + "\n",
                                     encoding="utf-8")
    if master.desc is not None:
        (out / "slave_description.xml").write_text(dcp.slave_description_xml(master.desc),
                                                   encoding="utf-8")
    if master.timing is not None and master.timing.n:
        lateness_histogram(out / "lateness.png", {"controller": master.timing},
                           title=f"HIL start lateness, scenario {exp.scenario.name}")


class _ReplayPlant:
    """Plant stepper of the Gauss-Seidel driver that replays a HIL run's misses:
    sample k gives the plant output the HIL master used (``age`` samples old),
    and the plant FMU steps as the slave did, step p with the command it
    applied (``applied[p]``: the bus row of that command; -1/-2: u = 0)."""

    def __init__(self, unit, bus, outputs, age, applied, Ts):
        self.unit, self.bus, self.age, self.applied, self.Ts = unit, bus, age, applied, Ts
        self.vr, self.nvr = unit.vr_array(outputs, ("output",))
        self.u_vr, _ = unit.vr_array(["u"], ("input",))
        self.cols = [bus.col[n] for n in outputs]
        self.o_u = bus.col["u"]
        self.buf = np.zeros(self.nvr)
        self.u = np.zeros(1)
        self.ys = [self._read()]
        self.p = 0

    def _read(self):
        u = self.unit
        s = u.get_real(u.c, self.vr, self.nvr, self.buf.ctypes.data)
        if s:
            u.fail(s, "fmi2GetReal")
        return self.buf.copy()

    def sample(self, k, t):
        need = k - int(self.age[k])
        unit, bus = self.unit, self.bus
        while len(self.ys) <= need:   # the plant ran ahead of the master
            j = self.applied[self.p]
            if j >= k + 1:
                raise ValueError(f"plant step {self.p} applied command {j}, not computed yet")
            self.u[0] = bus.work[j, self.o_u] if j >= 0 else 0.0
            s = unit.set_real(unit.c, self.u_vr, 1, self.u.ctypes.data)
            if s:
                unit.fail(s, "fmi2SetReal", t)
            s = unit.do_step(unit.c, self.p * self.Ts, self.Ts, 1)
            if s:
                unit.fail(s, "fmi2DoStep", t)
            self.p += 1
            self.ys.append(self._read())
        bus.work[k, self.cols] = self.ys[need]

    def step(self, k, t, h, row):
        pass   # the plant steps in sample(), as the slave stepped


def replay_offline(rec, applied, exp=None, fmu_dir=None, plant_fmu="HydraulicPlant"):
    """The offline co-simulation of a HIL run *with its timing misses*: the
    same FMUs in bench.schemes' Gauss-Seidel driver (the bench's sampled-data
    convention, bench.fmi.FmuLoop's set-up), where row k's controller reads
    the plant output the HIL master used (``y_age`` of the record) and plant
    step k applies the command the slave applied (``applied``, the slave's
    ``--record-steps`` report: command index, -1 fail-safe, -2 none yet).
    With no miss it is :func:`bench.fmi.loop.run_fmus`; with misses it must
    still give the HIL run's numbers exactly.  Returns an array like the
    record's data (without y_age)."""
    from bench.fmi.loop import FmuLoop
    from bench.schemes import drivers
    if exp is None:
        raise ValueError("replay_offline needs the experiment (bench.experiment.experiment.experiment)")
    if plant_fmu != "HydraulicPlant":
        raise ValueError("replay_offline replays the HydraulicPlant FMU")
    n = len(rec)
    loop = FmuLoop(exp, fmu_dir)
    try:
        bus = drivers.Bus(loop.work_columns, n)
        traj, ctrl, _ = loop.steppers(bus)
        plant = _ReplayPlant(loop.plant, bus, loop.plant_order, np.asarray(rec["y_age"], int),
                             applied, exp.Ts)
        times, steps = drivers.uniform_clock(n, exp.Ts)
        drivers.gauss_seidel(bus, traj, ctrl, plant, times, steps)
        return bus.data([c for c in rec.columns if c != "y_age"])
    finally:
        loop.close()
