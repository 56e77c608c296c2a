"""The plant side of the HIL loop: a DCP slave stepping an FMU in real time.

``python -m bench hil plant --bind HOST:PORT`` serves HydraulicPlant.fmu
(``rig``: HydraulicRig.fmu) through fmpy as a DCP 1.0 slave in soft real
time (the DCP subset: :mod:`bench.hil.dcp`).

HIL timing convention (the same sampled-data convention as the offline
master, docs/INTERFACES.md): the slave runs its own 500 Hz clock,
``deadline_k = t0 + k*Ts`` from the moment it enters RUNNING.  At
deadline k it sends its outputs y_k (the state at t_k) as DAT_input_output
with sequence id k, then waits for the command u_k (the master's
DAT_input_output with sequence id k) until the *command deadline*
``deadline_k + window`` (default 0.8*Ts), then steps the FMU
``doStep(t_k, Ts)`` with u_k held.  So when u_k arrives in time, the run is
the offline co-simulation sample by sample (the FMU integrates [t_k,
t_k+1) in wall time [deadline_k + latency, deadline_k+1), as a rig's model
must).  When u_k is late, lost or malformed, the plant steps with the last
command it has (zero-order hold continues; counted).  When no fresh command
has come for ``watchdog`` seconds, the fail-safe u = 0 (valve closed)
is applied until commands resume (reported).  When nothing at all has come
from the master for ``timeout`` seconds, the master is taken as gone: the
run ends (ERROR_HANDLING -> ERROR_RESOLVED) with a message, the session is
closed.

Budget of one 2 ms period (defaults): y_k out at deadline_k; the master
waits for it until its own deadline_k + 0.5*Ts (its deadlines are
phase-locked to the arrival of y_k), computes (p99 ~0.3 ms) and sends u_k;
the plant takes u_k until deadline_k + 0.8*Ts and steps (p99 ~0.2 ms),
done before deadline_k+1.  The offline equivalent is the co-simulation of
bench.fmi.master.run_fmus (same FMUs, same order); a HIL run in which no
sample missed its window gives its numbers exactly.  A missed window is a
one-sample delay of that u (or y): the nonlinear force loop is sensitive to
it (kF*Ts = 0.3), so pressures move by tens of kPa per missed sample.

Counters of the command channel (received, fresh, duplicates, reordered,
late, lost, malformed, held steps, watchdog trips, fail-safe steps) and the
timing statistics are printed at the end of every session and written as
JSON with ``--report FILE``.
"""
from array import array
import json
import math
import struct
import sys
import time
from pathlib import Path

import numpy as np

from hydroservo.errors import BenchError

from bench.hil import dcp
from bench.hil.dcp import Error, PduType, State
from bench.hil.realtime import Pacer, Timing, format_summary, quiet_gc

#: The slave's DCP id given at register is the master's choice; this is ours before.
DEFAULT_WINDOW = 0.8


def log_stderr(msg):
    print(f"[hil plant] {msg}", file=sys.stderr, flush=True)


# --- the model behind the slave --------------------------------------------------

class FmuPlantModel:
    """HydraulicPlant / HydraulicRig through fmpy (bench.fmi.master.FmuUnit)."""

    backend = "fmu"

    def __init__(self, name, path):
        from bench.fmi.master import load_fmu
        self.name = name
        self.path = Path(path)
        _, self.md = load_fmu(self.path)
        self.unit = None

    def description(self, rate, host, port):
        return dcp.description_from_model(self.md, rate, host, port)

    def instantiate(self, parameters):
        """Instantiate and set ``parameters`` ({name: value})."""
        from bench.fmi.master import FmuUnit
        self.close()
        self.unit = FmuUnit(self.name, self.path, instance_name=f"{self.name}_hil")
        if parameters:
            self.unit.set_parameters(parameters)

    def initialize(self, Ts, stop_time=None):
        self.unit.initialize(Ts, stop_time)

    def io(self, in_names, out_names):
        u = self.unit
        self._in_vr, self._n_in = u.vr_array(in_names, ("input",))
        self._out_vr, self._n_out = u.vr_array(out_names, ("output",))
        self._in = np.zeros(self._n_in)
        self._out = np.zeros(self._n_out)
        self._in_addr = self._in.ctypes.data
        self._out_addr = self._out.ctypes.data

    def warm_up(self, Ts):
        """One doStep on a saved FMU state, then the state restored: the first
        step's one-off costs (imports, JIT caches) are paid before RUNNING."""
        fmu = self.unit.fmu
        state = fmu.getFMUstate()
        try:
            self.outputs()
            self.step(0.0, Ts)
            self.outputs()
        finally:
            fmu.setFMUstate(state)
            fmu.freeFMUstate(state)

    def set_inputs(self, values):
        self._in[:] = values
        s = self.unit.set_real(self.unit.c, self._in_vr, self._n_in, self._in_addr)
        if s:
            self.unit.fail(s, "fmi2SetReal")

    def step(self, t, h):
        s = self.unit.do_step(self.unit.c, t, h, 1)
        if s:
            self.unit.fail(s, "fmi2DoStep", t)

    def outputs(self):
        s = self.unit.get_real(self.unit.c, self._out_vr, self._n_out, self._out_addr)
        if s:
            self.unit.fail(s, "fmi2GetReal")
        return self._out

    def close(self):
        if self.unit is not None:
            self.unit.close()
            self.unit = None


class CorePlantModel:
    """Development stand-in with the FMU's variables: hydroservo.plant.Plant in process.

    Only for developing and testing the link without built FMUs; the bench
    serves the FMUs.
    """

    backend = "core"
    INPUTS = ("u",)
    OUTPUTS = ("x", "v", "p1", "p2", "F")

    def __init__(self, name="HydraulicPlant"):
        from hydroservo.fmu_support import PLANT_RIG_KEYS
        from hydroservo.rig import nominal_rig
        self.name = name
        rig = nominal_rig()
        self.params = {k: rig[k] for k in PLANT_RIG_KEYS}
        self.params.update(dp_lam=0.0, p_floor=0.0, n_sub=0, x0=0.5 * rig["stroke"], v0=0.0,
                           p1_0=0.0, p2_0=0.0)
        from hydroservo.parameters import EFFECTS_OFF
        self.params["dp_lam"] = EFFECTS_OFF["dp_lam"]
        self.params["p_floor"] = EFFECTS_OFF["p_floor"]
        self.plant = None

    def description(self, rate, host, port):
        variables = [dcp.SlaveVariable("u", 0, "input", dcp.DataType.float64, "1", 0.0)]
        units = {"x": "m", "v": "m/s", "p1": "Pa", "p2": "Pa", "F": "N"}
        for i, n in enumerate(self.OUTPUTS):
            variables.append(dcp.SlaveVariable(n, 1 + i, "output", dcp.DataType.float64, units[n]))
        for i, (n, v) in enumerate(self.params.items()):
            dt = dcp.DataType.int32 if n == "n_sub" else dcp.DataType.float64
            variables.append(dcp.SlaveVariable(n, 100 + i, "parameter", dt, "", v))
        import uuid
        return dcp.SlaveDescription(f"{self.name}(core)", uuid.uuid5(uuid.NAMESPACE_URL,
                                    f"hydroservo-core:{self.name}"), variables, 1,
                                    int(round(rate)), host, port)

    def instantiate(self, parameters):
        self.params.update(parameters or {})

    def initialize(self, Ts, stop_time=None):
        from hydroservo.parameters import PLANT_INDEX
        from hydroservo.plant import Plant
        from hydroservo.rig import nominal_rig
        from hydroservo.fmu_support import PLANT_RIG_KEYS
        rig = nominal_rig().with_values(**{k: self.params[k] for k in PLANT_RIG_KEYS})
        P = rig.plant_vector()
        P[PLANT_INDEX["dp_lam"]] = self.params["dp_lam"]
        P[PLANT_INDEX["p_floor"]] = self.params["p_floor"]
        n_sub = int(self.params["n_sub"]) or None
        self.plant = Plant(P, Ts, n_sub, self.params["x0"], self.params["v0"],
                           self.params["p1_0"] or None, self.params["p2_0"] or None)
        self.Ts = Ts

    def io(self, in_names, out_names):
        self._out_idx = [self.OUTPUTS.index(n) for n in out_names]
        self.u = 0.0

    def warm_up(self, Ts):
        state = self.plant.state
        self.plant.step(self.u)
        self.outputs()
        self.plant.state = state

    def set_inputs(self, values):
        self.u = float(values[0])

    def step(self, t, h):
        self.plant.step(self.u)

    def outputs(self):
        o = self.plant.outputs()
        return [float(o[i]) for i in self._out_idx]

    def close(self):
        self.plant = None


def open_plant_model(kind="plant", fmu_dir=None, backend="fmu", log=log_stderr):
    """The model a slave serves: ``plant`` = HydraulicPlant.fmu, ``rig`` =
    HydraulicRig.fmu (HydraulicPlant.fmu with a message while the rig FMU
    is not built)."""
    if backend == "core":
        return CorePlantModel()
    from bench.fmi.master import DEFAULT_FMU_DIR
    d = Path(fmu_dir) if fmu_dir else DEFAULT_FMU_DIR
    name = "HydraulicPlant"
    if kind == "rig":
        if (d / "HydraulicRig.fmu").is_file():
            name = "HydraulicRig"
        else:
            log(f"{d / 'HydraulicRig.fmu'} is not built yet: serving the nominal plant "
                f"HydraulicPlant.fmu instead (no rig effects)")
    path = d / f"{name}.fmu"
    if not path.is_file():
        raise BenchError(f"{path}: FMU not found (build the FMUs with `python build_fmus.py`, "
                         f"or pass --fmu-dir)")
    return FmuPlantModel(name, path)


# --- the command channel ---------------------------------------------------------------

class InputChannel:
    """Sequence bookkeeping of one incoming DAT_input_output data id.

    Sequence ids are u16; they are unwrapped against the highest one seen.
    Classification of a well-formed PDU: already seen -> duplicate (dropped);
    older than the highest seen -> reordered (dropped: a newer value is
    there); newer than all -> taken as the latest value, and counted late
    when it is older than the sample it arrives for.  Lost = ids below the
    highest (and above the lowest) that never arrived (known at the end).
    """

    def __init__(self):
        self.highest = -1
        self.lowest = None
        self.value = None
        self.seen = bytearray(4096)
        self.counts = {"received": 0, "fresh": 0, "duplicates": 0, "reordered": 0, "late": 0,
                       "held": 0, "malformed": 0}
        self.last_new_ns = None

    def _unwrap(self, seq):
        if self.highest < 0:
            return seq
        h = self.highest
        return h + ((seq - h + 0x8000) & 0xFFFF) - 0x8000

    def accept(self, seq, values, now_ns, current):
        """Take a PDU with ``seq``; ``current`` is the sample being waited for."""
        self.counts["received"] += 1
        idx = self._unwrap(seq)
        if idx < 0:
            self.counts["reordered"] += 1
            return
        while idx >= len(self.seen):
            self.seen.extend(bytearray(len(self.seen)))
        if self.seen[idx]:
            self.counts["duplicates"] += 1
            return
        self.seen[idx] = 1
        if self.lowest is None or idx < self.lowest:
            self.lowest = idx
        if idx < self.highest:
            self.counts["reordered"] += 1
            return
        self.highest = idx
        self.value = values
        self.last_new_ns = now_ns
        if idx < current:
            self.counts["late"] += 1

    def lost(self):
        if self.highest < 0:
            return 0
        lo = self.lowest
        return (self.highest + 1 - lo) - sum(self.seen[lo:self.highest + 1])

    def report(self):
        out = dict(self.counts)
        out["lost"] = self.lost()
        out["highest_seq"] = self.highest
        return out


# --- the slave ---------------------------------------------------------------------------

class PeerGone(Exception):
    pass


class DcpPlantSlave:
    """A DCP slave serving one plant model over one UDP socket (not the FMU class
    hydroservo.fmu_support.PlantSlave: this one serves such an FMU over DCP)."""

    def __init__(self, model, bind=("127.0.0.1", 0), rate=500.0, timeout=2.0, watchdog=0.05,
                 window=DEFAULT_WINDOW, faults=None, log=log_stderr, spin_ns=None,
                 describe=None, report_path=None, record_steps=False):
        self.model = model
        self.record_steps = record_steps
        self.report_path = report_path
        self.link = dcp.Link(bind, faults=faults)
        self.addr = self.link.addr
        self.desc = model.description(rate, self.addr[0], self.addr[1])
        if describe:
            Path(describe).write_text(dcp.slave_description_xml(self.desc), encoding="utf-8")
        self.vars = self.desc.by_vr()
        self.timeout = float(timeout)
        self.watchdog = float(watchdog)
        self.window = float(window)
        self.log = log
        self.spin_ns = spin_ns
        self.reports = []
        self._reset_session()

    # -- session state
    def _reset_session(self):
        self.state = State.ALIVE
        self.dcp_id = None
        self.master = None
        self.last_seq = None
        self.last_response = []
        self.numerator, self.denominator = self.desc.numerator, self.desc.denominator
        self.inputs = {}      # data_id -> {pos: (vr, source type)}
        self.outputs = {}     # data_id -> {pos: vr}
        self.steps = {}
        self.targets = {}     # data_id -> (host, port)
        self.parameters = {}  # name -> value
        self.u_hold = None
        self.rejected = 0
        self.malformed_control = 0
        self.failsafe = False
        self.events = []
        self.channel = InputChannel()
        self.timing = None
        self.last_rx_ns = time.perf_counter_ns()

    # -- responses
    def _send(self, data):
        self.link.send(data, self.master)

    def _ack(self, seq):
        return dcp.encode(PduType.RSP_ack, resp_seq=seq, sender=self.dcp_id or 0)

    def _nack(self, seq, error, exp_seq=None):
        exp = (self.last_seq + 1) & 0xFFFF if exp_seq is None and self.last_seq is not None \
            else (exp_seq or 0)
        return dcp.encode(PduType.RSP_nack, resp_seq=seq, sender=self.dcp_id or 0,
                          exp_seq=exp, error=error)

    def _ntf(self, state):
        return dcp.encode(PduType.NTF_state_changed, sender=self.dcp_id or 0, state_id=state)

    def _enter(self, state, out):
        self.state = state
        out.append(self._ntf(state))

    # -- control PDUs
    def handle(self, data, addr):
        """Handle one datagram outside the paced loop's DAT fast path."""
        now = time.perf_counter_ns()
        try:
            pdu = dcp.decode(data)
        except dcp.MalformedPdu as exc:
            self._malformed(exc, addr)
            return
        if pdu.type == PduType.DAT_input_output:
            self._data(pdu.seq, pdu.data_id, pdu.payload, now)
            return
        if "receiver" not in pdu.fields:  # a response/notification PDU sent to a slave
            self.rejected += 1
            return
        if self.state != State.ALIVE and addr != self.master:
            self.rejected += 1
            self.log(f"control PDU {pdu.type.name} from {addr[0]}:{addr[1]} ignored "
                     f"(registered master is {self.master[0]}:{self.master[1]})")
            return
        if self.state != State.ALIVE and pdu.receiver != self.dcp_id:
            self.rejected += 1
            return
        self.last_rx_ns = now
        if pdu.type == PduType.INF_state:
            self.link.send(dcp.encode(PduType.RSP_state_ack, resp_seq=pdu.seq,
                                      sender=self.dcp_id or pdu.receiver, state_id=self.state), addr)
            return
        if self.state != State.ALIVE:
            if pdu.seq == self.last_seq:  # retransmission: answer again
                for r in self.last_response:
                    self._send(r)
                return
            if pdu.seq != (self.last_seq + 1) & 0xFFFF:
                self._send(self._nack(pdu.seq, Error.INVALID_SEQUENCE_ID))
                return
        self._early = []
        out = self._control(pdu, addr)
        if self.state != State.ALIVE or pdu.type == PduType.STC_deregister:
            self.last_seq = pdu.seq
            self.last_response = self._early + out
        for r in out:
            self.link.send(r, addr)
        self.last_rx_ns = time.perf_counter_ns()  # silence counts from the end of our work

    def _malformed(self, exc, addr):
        self.channel.counts["malformed"] += 1
        n = self.channel.counts["malformed"]
        if n <= 5 or n % 100 == 0:
            self.log(f"malformed datagram from {addr[0]}:{addr[1]} dropped ({exc}); "
                     f"{n} so far")

    def _control(self, pdu, addr):
        if pdu.fields.get("unsupported"):
            return [self._nack(pdu.seq, Error.NOT_SUPPORTED_PDU)]
        nxt, err = dcp.check_transition(self.state, pdu)
        if err != Error.NONE:
            return [self._nack(pdu.seq, err)]
        t = pdu.type
        try:
            if t == PduType.STC_register:
                if pdu.uuid != self.desc.uuid.bytes:
                    return [dcp.encode(PduType.RSP_nack, resp_seq=pdu.seq, sender=pdu.receiver,
                                       exp_seq=0, error=Error.INVALID_UUID)]
                if pdu.op_mode != dcp.OpMode.SRT:
                    return [dcp.encode(PduType.RSP_nack, resp_seq=pdu.seq, sender=pdu.receiver,
                                       exp_seq=0, error=Error.INVALID_OP_MODE)]
                if pdu.major != dcp.MAJOR_VERSION:
                    return [dcp.encode(PduType.RSP_nack, resp_seq=pdu.seq, sender=pdu.receiver,
                                       exp_seq=0, error=Error.INVALID_MAJOR_VERSION)]
                self.dcp_id = pdu.receiver
                self.master = addr
                self.last_seq = pdu.seq
                self.log(f"registered by master {addr[0]}:{addr[1]} (DCP id {self.dcp_id})")
                out = [self._ack(pdu.seq)]
                self._enter(State.CONFIGURATION, out)
                return out
            if t in dcp.TRANSITIONS and dcp.TRANSITIONS[t][self.state] is None:
                return self._configure_pdu(pdu)
            out = [self._ack(pdu.seq)]
            if t == PduType.STC_deregister:
                self._enter(State.ALIVE, out)
                self.log("deregistered")
                return out
            if t == PduType.STC_reset:
                self._clear_config()
                self._enter(State.CONFIGURATION, out)
                return out
            if t == PduType.STC_prepare:
                self._enter(State.PREPARING, out)
                err = self._check_config()
                if err != Error.NONE:
                    out[0] = self._nack(pdu.seq, err)
                    out.pop()
                    self.state = State.CONFIGURATION
                    return out
                self._enter(State.PREPARED, out)
                return out
            if t in (PduType.STC_configure, PduType.STC_initialize):
                # ack and announce the intermediate state first: the work may take a while
                self._enter(State.CONFIGURING if t == PduType.STC_configure
                            else State.INITIALIZING, out)
                self.last_seq = pdu.seq
                for r in out:
                    self.link.send(r, addr)
                self._early = out
                out = []
            if t == PduType.STC_configure:
                self.model.instantiate(self.parameters)
                self._setup_io()
                self._enter(State.CONFIGURED, out)
                return out
            if t == PduType.STC_initialize:
                self.model.initialize(self.Ts, None)
                if self.u_hold is not None:
                    self.model.set_inputs(self.u_hold)
                self.model.warm_up(self.Ts)
                self._enter(State.INITIALIZED, out)
                return out
            if t == PduType.STC_send_outputs:
                self._enter(State.SENDING_I, out)
                self._send_outputs(0, out)
                self._enter(State.CONFIGURED, out)
                return out
            if t == PduType.STC_run:
                if self.state == State.CONFIGURED:
                    self._enter(State.SYNCHRONIZING, out)
                    self._enter(State.SYNCHRONIZED, out)
                    return out
                start = pdu.start_time
                if start and start - time.time() > 60:
                    return [self._nack(pdu.seq, Error.INVALID_START_TIME)]
                self._run_start = start
                self._enter(State.RUNNING, out)
                return out
            if t == PduType.STC_stop:
                self._enter(State.STOPPING, out)
                self._enter(State.STOPPED, out)
                return out
        except BenchError as exc:
            self.log(f"{t.name} failed: {exc}")
            self.events.append(f"{t.name} failed: {exc}")
            self.state = State.ERROR_HANDLING
            out = [self._nack(pdu.seq, Error.PROTOCOL_ERROR_GENERIC)]
            self._enter(State.ERROR_HANDLING, out)
            self._enter(State.ERROR_RESOLVED, out)
            return out
        return [self._nack(pdu.seq, Error.NOT_SUPPORTED_PDU)]

    def _configure_pdu(self, pdu):
        t = pdu.type
        seq = pdu.seq
        if t == PduType.CFG_time_res:
            if pdu.numerator == 0 or pdu.denominator == 0:
                return [self._nack(seq, Error.INVALID_TIME_RESOLUTION)]
            self.numerator, self.denominator = pdu.numerator, pdu.denominator
        elif t == PduType.CFG_steps:
            if pdu.steps != 1:
                return [self._nack(seq, Error.NOT_SUPPORTED_VARIABLE_STEPS)]
            self.steps[pdu.data_id] = pdu.steps
        elif t == PduType.CFG_input:
            v = self.vars.get(pdu.target_vr)
            if v is None or v.causality != "input":
                return [self._nack(seq, Error.INVALID_VALUE_REFERENCE)]
            if pdu.source_data_type != dcp.DataType.float64:
                return [self._nack(seq, Error.INVALID_SOURCE_DATA_TYPE)]
            self.inputs.setdefault(pdu.data_id, {})[pdu.pos] = v.name
        elif t == PduType.CFG_output:
            v = self.vars.get(pdu.source_vr)
            if v is None or v.causality != "output":
                return [self._nack(seq, Error.INVALID_VALUE_REFERENCE)]
            self.outputs.setdefault(pdu.data_id, {})[pdu.pos] = v.name
        elif t == PduType.CFG_clear:
            self._clear_config()
        elif t == PduType.CFG_target_network_information:
            if pdu.transport_protocol != dcp.UDP_IPv4:
                return [self._nack(seq, Error.INVALID_TRANSPORT_PROTOCOL)]
            self.targets[pdu.data_id] = (dcp.u32_to_ip(pdu.ip), pdu.port)
        elif t == PduType.CFG_source_network_information:
            if pdu.transport_protocol != dcp.UDP_IPv4:
                return [self._nack(seq, Error.INVALID_TRANSPORT_PROTOCOL)]
            if pdu.port not in (0, self.addr[1]):
                return [self._nack(seq, Error.INVALID_NETWORK_INFORMATION)]
        elif t == PduType.CFG_parameter:
            v = self.vars.get(pdu.parameter_vr)
            if v is None or v.causality != "parameter":
                return [self._nack(seq, Error.INVALID_VALUE_REFERENCE)]
            try:
                value = dcp.decode_value(pdu.source_data_type, pdu.value)
            except (dcp.MalformedPdu, KeyError, ValueError):
                return [self._nack(seq, Error.INVALID_PAYLOAD)]
            self.parameters[v.name] = value
        return [self._ack(seq)]

    def _clear_config(self):
        self.inputs.clear()
        self.outputs.clear()
        self.steps.clear()
        self.targets.clear()
        self.parameters.clear()

    def _check_config(self):
        for table, gap in ((self.inputs, Error.INCOMPLETE_CONFIG_GAP_INPUT_POS),
                           (self.outputs, Error.INCOMPLETE_CONFIG_GAP_OUTPUT_POS)):
            for data_id, pos in table.items():
                if sorted(pos) != list(range(len(pos))):
                    return gap
        if len(self.inputs) != 1 or len(self.outputs) != 1:
            return Error.INCOMPLETE_CONFIGURATION
        out_id = next(iter(self.outputs))
        if out_id not in self.targets:
            return Error.INCOMPLETE_CONFIG_NW_INFO_OUTPUT
        for data_id in list(self.inputs) + list(self.outputs):
            if self.steps.get(data_id, 1) != 1:
                return Error.INCOMPLETE_CONFIG_STEPS
        return Error.NONE

    def _setup_io(self):
        (self.in_id, ins), = self.inputs.items()
        (self.out_id, outs), = self.outputs.items()
        self.in_names = [ins[i] for i in range(len(ins))]
        self.out_names = [outs[i] for i in range(len(outs))]
        self.in_codec = dcp.DataCodec(self.in_id, [dcp.DataType.float64] * len(ins))
        self.out_codec = dcp.DataCodec(self.out_id, [dcp.DataType.float64] * len(outs))
        self.target = self.targets[self.out_id]
        self.model.io(self.in_names, self.out_names)

    @property
    def Ts(self):
        return self.numerator / self.denominator

    def _send_outputs(self, seq, out=None):
        data = self.out_codec.pack(seq, self.model.outputs())
        self.link.send(data, self.target)

    def _data(self, seq, data_id, payload, now, current=-1):
        if self.state not in dcp.DATA_STATES or data_id not in self.inputs:
            self._malformed(f"DAT_input_output data id {data_id} not configured as input "
                            f"(state {self.state.name})", self.master or ("?", 0))
            return
        n = len(self.in_names)
        if len(payload) != 8 * n:
            self._malformed(f"payload of {len(payload)} bytes for {n} float64", self.master)
            return
        values = list(struct.unpack(f"<{n}d", payload))
        if not all(math.isfinite(x) for x in values):
            self._malformed("non-finite command value", self.master)
            return
        self.last_rx_ns = now
        if self.state == State.RUNNING:
            self.channel.accept(seq, values, now, current)
        else:
            self.u_hold = values
            if self.state in (State.INITIALIZED, State.SYNCHRONIZED, State.CONFIGURED):
                self.channel.value = values

    # -- serving
    def serve(self, sessions=1, idle=None):
        """Serve ``sessions`` masters one after the other (0: for ever).
        ``idle``: give up after that many seconds without a master (None: wait)."""
        done = 0
        self.log(f"{self.desc.name} ({self.model.backend}) listening on "
                 f"{self.addr[0]}:{self.addr[1]} (DCP 1.0 UDP_IPv4, soft real time, "
                 f"Ts = {self.Ts * 1e3:g} ms)")
        while sessions == 0 or done < sessions:
            t_wait = time.monotonic()
            while self.state == State.ALIVE:
                pkt = self.link.recv(0.5)
                if pkt is not None:
                    self.handle(*pkt)
                elif idle is not None and time.monotonic() - t_wait > idle:
                    self.log(f"no master registered within {idle:g} s: exiting")
                    return self.reports
            report = self._session()
            if self.link.faults is not None:
                report["faults"] = dict(self.link.faults.counts)
            self.reports.append(report)
            if self.report_path:
                write_reports(self.report_path, self.reports)
            done += 1
        return self.reports

    def _session(self):
        """From registration to deregistration (or the master's disappearance)."""
        ended = "deregistered"
        try:
            while self.state != State.ALIVE:
                if self.state == State.RUNNING:
                    self._run()
                    continue
                pkt = self.link.recv(0.2)
                if pkt is not None:
                    self.handle(*pkt)
                if (time.perf_counter_ns() - self.last_rx_ns) * 1e-9 > self.timeout:
                    raise PeerGone(f"master {self.master[0]}:{self.master[1]} silent for "
                                   f"{self.timeout:g} s in state {self.state.name}")
        except PeerGone as exc:
            ended = str(exc)
            self.log(f"{exc}: session closed")
        report = self.session_report(ended)
        self.log(self.format_report(report))
        try:
            self.model.close()
        except Exception as exc:  # teardown must not hide the report
            self.log(f"closing the FMU: {exc}")
        master = self.master
        self._reset_session()
        report["master"] = master
        return report

    def _run(self):
        """The paced loop of RUNNING (see the module docstring)."""
        model, link, ch = self.model, self.link, self.channel
        Ts = self.Ts
        pacer = Pacer(Ts, **({"spin_ns": self.spin_ns} if self.spin_ns is not None else {}))
        timing = self.timing = Timing(Ts, 16384)
        clock = time.perf_counter_ns
        window_ns = int(self.window * Ts * 1e9)
        watchdog_ns = int(self.watchdog * 1e9)
        timeout_ns = int(self.timeout * 1e9)
        pack = self.out_codec.pack
        in_size = self.in_codec.size
        unpack = self.in_codec.struct.unpack
        in_id = self.in_id
        target = self.target
        u = list(ch.value) if ch.value is not None else [0.0] * len(self.in_names)
        model.set_inputs(u)
        self.applied = array("l")  # per step: sequence index of the command applied
        self.failsafe_steps = 0
        self.watchdog_trips = 0
        start = getattr(self, "_run_start", 0)
        if start:
            delay = start - time.time()
            if delay > 0:
                time.sleep(delay)
        k = 0
        recv = link.recv
        self.log(f"running: {self.in_names} in (data id {self.in_id}), {self.out_names} out "
                 f"(data id {self.out_id}) to {target[0]}:{target[1]}")
        with quiet_gc():
            t0 = pacer.start()
            timing.wall_start_ns = t0
            ch.last_new_ns = t0
            self.last_rx_ns = t0
            while self.state == State.RUNNING:
                now, late = pacer.wait(k)
                t = k * Ts
                y = model.outputs()
                link.send_data(pack(k, y), k, target)
                c1 = clock()
                compute = c1 - now
                cmd_deadline = pacer.deadline(k) + window_ns
                while ch.highest < k:
                    rest = cmd_deadline - clock()
                    if rest <= 0:
                        break
                    pkt = recv(rest * 1e-9)
                    if pkt is None:
                        break
                    data, addr = pkt
                    if len(data) == in_size and data[0] == 0xF0 and addr == self.master:
                        vals = unpack(data)
                        if vals[2] == in_id and all(map(math.isfinite, vals[3:])):
                            r = clock()
                            self.last_rx_ns = r
                            ch.accept(vals[1], vals[3:], r, k)
                            continue
                    self.handle(data, addr)
                    if self.state != State.RUNNING:
                        break
                if self.state != State.RUNNING:
                    break
                c2 = clock()
                if ch.highest == k:
                    ch.counts["fresh"] += 1
                else:
                    ch.counts["held"] += 1
                if ch.value is not None:
                    u = ch.value
                if c2 - ch.last_new_ns > watchdog_ns:
                    if not self.failsafe:
                        self.failsafe = True
                        self.watchdog_trips += 1
                        msg = (f"watchdog: no command for {(c2 - ch.last_new_ns) * 1e-6:.1f} ms "
                               f"at t = {t:.3f} s: fail-safe u = 0 applied")
                        self.events.append(msg)
                        self.log(msg)
                    u = [0.0] * len(u)
                    self.failsafe_steps += 1
                elif self.failsafe:
                    self.failsafe = False
                    msg = f"commands resumed at t = {t:.3f} s: fail-safe released"
                    self.events.append(msg)
                    self.log(msg)
                if c2 - self.last_rx_ns > timeout_ns:
                    msg = (f"master {self.master[0]}:{self.master[1]} silent for "
                           f"{self.timeout:g} s at t = {t:.3f} s: run ended, valve held at "
                           f"u = 0 (fail-safe)")
                    self.events.append(msg)
                    self.log(msg)
                    out = []
                    self._enter(State.ERROR_HANDLING, out)
                    self._enter(State.ERROR_RESOLVED, out)
                    for r in out:
                        self._send(r)
                    timing.wall_end_ns = clock()
                    self.steps_run = k
                    raise PeerGone(f"master {self.master[0]}:{self.master[1]} gone")
                model.set_inputs(u)
                model.step(t, Ts)
                self.applied.append(-1 if self.failsafe else
                                    (ch.highest if ch.value is not None else -2))
                end = clock()
                compute += end - c2
                timing.add(late, compute, end - now, end > pacer.deadline(k + 1))
                k += 1
        link.flush(target)
        timing.wall_end_ns = clock()
        self.steps_run = k

    # -- reports
    def session_report(self, ended):
        r = {"slave": self.desc.name, "backend": self.model.backend, "ended": ended,
             "commands": self.channel.report(), "rejected_control": self.rejected,
             "watchdog": {"timeout_s": self.watchdog,
                          "trips": getattr(self, "watchdog_trips", 0),
                          "failsafe_steps": getattr(self, "failsafe_steps", 0)},
             "events": list(self.events), "steps": getattr(self, "steps_run", 0),
             "window": self.window, "timing": self.timing.summary() if self.timing else None}
        if self.record_steps and hasattr(self, "applied"):
            # per step: the index of the command applied (-1 fail-safe u = 0, -2 none yet: u = 0)
            r["applied"] = self.applied.tolist()
        return r

    @staticmethod
    def format_report(r):
        c = r["commands"]
        lines = [f"session ended ({r['ended']}): {r['steps']} steps",
                 f"  commands: received {c['received']}, fresh {c['fresh']}, held {c['held']}, "
                 f"late {c['late']}, lost {c['lost']}, duplicates {c['duplicates']}, "
                 f"reordered {c['reordered']}, malformed {c['malformed']}",
                 f"  watchdog ({r['watchdog']['timeout_s'] * 1e3:g} ms): {r['watchdog']['trips']} "
                 f"trip(s), {r['watchdog']['failsafe_steps']} fail-safe step(s)"]
        if r["timing"]:
            lines.append(format_summary(r["timing"], "  plant timing"))
        return "\n".join(lines)


def write_reports(path, reports):
    Path(path).write_text(json.dumps(reports, indent=2, default=str) + "\n", encoding="utf-8")
