"""The DCP slave state machine and the checks a slave makes on every PDU, as
DCPLib's ``AbstractDcpManagerSlave::checkForError`` makes them.

:class:`SlaveProtocol` is the protocol side of a slave, without a model or a
socket: it holds the state, the registered master's DCP id, the control
sequence counter and the configuration (CFG_* PDUs), and gives for every
PDU the *verdict* DCPLib gives, in DCPLib's order:

1. a DAT_input_output of a data id that is not configured as an input, or a
   control PDU whose receiver is not this slave (outside ALIVE): dropped
   silently;
2. the control sequence id (outside ALIVE): it must be the last accepted one
   + 1, else RSP_nack INVALID_SEQUENCE_ID; the counter advances on every
   in-order PDU, accepted or refused, and a NACK carries the *next* expected
   id.  At STC_register the counter starts at the register's id; CFG_clear
   and STC_reset set it back there (the master restarts numbering after
   their ACK); STC_deregister clears it;
3. PDUs the slave does not support (STC_do_step in soft real time,
   logging, tunable parameters): NOT_SUPPORTED_PDU;
4. the length: a wrong-length control PDU gets INVALID_LENGTH, a
   wrong-length DAT_input_output is dropped;
5. the state: PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE (DAT: dropped);
6. the state_id of STC_*: INVALID_STATE_ID;
7. INF_state / INF_error: answered RSP_state_ack / RSP_error_ack (no ACK);
8. the semantics (uuid, op mode, versions, time resolution, steps, value
   references, data types, network information, scope, configuration
   complete at STC_prepare, start time -- not in the past, at most
   :data:`MAX_START_DELAY` ahead): the matching error code;
9. RSP_ack.

INF_error is allowed in ERROR_HANDLING and ERROR_RESOLVED only (elsewhere
PDU_NOT_ALLOWED_IN_THIS_STATE, as in DCPLib).  Source data types convert
to the variable's type where DCPLib's ``castAllowed`` allows it.
"""
from dataclasses import dataclass, field

from bench.hil.dcp.constants import (
    MAJOR_VERSION,
    MINOR_VERSION,
    DataType,
    Error,
    OpMode,
    PduType,
    Scope,
    State,
    UDP_IPv4,
)

__all__ = ["ALLOWED", "TRANSITIONS", "AUTOMATIC", "DATA_STATES", "CAST_ALLOWED",
           "MAX_START_DELAY", "check_transition", "cast_allowed", "Verdict", "Configuration",
           "SlaveProtocol"]

#: Seconds ahead an STC_run start time may lie (INVALID_START_TIME beyond).
MAX_START_DELAY = 60.0

_STC_ALL_WORK = (State.PREPARING, State.PREPARED, State.CONFIGURING, State.CONFIGURED,
                 State.INITIALIZING, State.INITIALIZED, State.SENDING_I, State.SYNCHRONIZING,
                 State.SYNCHRONIZED, State.RUNNING)
_CFG = (PduType.CFG_time_res, PduType.CFG_steps, PduType.CFG_input, PduType.CFG_output,
        PduType.CFG_clear, PduType.CFG_target_network_information,
        PduType.CFG_source_network_information, PduType.CFG_parameter, PduType.CFG_scope,
        PduType.CFG_tunable_parameter, PduType.CFG_param_network_information,
        PduType.CFG_logging)
#: PDU -> {state it is allowed in: state it leads to (None: stays)}; DCPLib's
#: ``stateChangePossible`` for soft real time (INF_state/INF_error separately).
TRANSITIONS = {
    PduType.STC_register: {State.ALIVE: State.CONFIGURATION},
    PduType.STC_deregister: {State.CONFIGURATION: State.ALIVE, State.STOPPED: State.ALIVE,
                             State.ERROR_RESOLVED: State.ALIVE},
    PduType.STC_prepare: {State.CONFIGURATION: State.PREPARING},
    PduType.STC_configure: {State.PREPARED: State.CONFIGURING},
    PduType.STC_initialize: {State.CONFIGURED: State.INITIALIZING},
    PduType.STC_send_outputs: {State.INITIALIZED: State.SENDING_I},
    PduType.STC_run: {State.CONFIGURED: State.SYNCHRONIZING, State.SYNCHRONIZED: State.RUNNING},
    PduType.STC_stop: {s: State.STOPPING for s in _STC_ALL_WORK},
    PduType.STC_reset: {State.STOPPED: State.CONFIGURATION, State.ERROR_RESOLVED: State.CONFIGURATION},
}
for _t in _CFG:
    TRANSITIONS[_t] = {State.CONFIGURATION: None}
#: States in which DAT_input_output inputs are taken (DCPLib: CONFIGURED on).
DATA_STATES = frozenset({State.CONFIGURED, State.INITIALIZING, State.INITIALIZED, State.SENDING_I,
                         State.SYNCHRONIZING, State.SYNCHRONIZED, State.RUNNING, State.STOPPING,
                         State.STOPPED, State.ERROR_HANDLING, State.ERROR_RESOLVED})
#: state -> the PDU types allowed in it.
ALLOWED = {s: {t for t, m in TRANSITIONS.items() if s in m} | {PduType.INF_state} for s in State}
for _s in (State.ERROR_HANDLING, State.ERROR_RESOLVED):
    ALLOWED[_s].add(PduType.INF_error)
for _s in DATA_STATES:
    ALLOWED[_s].add(PduType.DAT_input_output)
#: States the slave leaves by itself when its work is done.
AUTOMATIC = {State.PREPARING: State.PREPARED, State.CONFIGURING: State.CONFIGURED,
             State.INITIALIZING: State.INITIALIZED, State.SENDING_I: State.CONFIGURED,
             State.SYNCHRONIZING: State.SYNCHRONIZED, State.STOPPING: State.STOPPED,
             State.ERROR_HANDLING: State.ERROR_RESOLVED}
_NUM = [DataType.uint8, DataType.uint16, DataType.uint32, DataType.uint64, DataType.int8,
        DataType.int16, DataType.int32, DataType.int64, DataType.float32, DataType.float64]
#: DCPLib's castAllowed: variable type -> the source data types it takes.
CAST_ALLOWED = {
    DataType.uint8: {DataType.uint8},
    DataType.uint16: {DataType.uint8, DataType.uint16},
    DataType.uint32: {DataType.uint8, DataType.uint16, DataType.uint32},
    DataType.uint64: {DataType.uint8, DataType.uint16, DataType.uint32, DataType.uint64},
    DataType.int8: {DataType.int8},
    DataType.int16: {DataType.uint8, DataType.int8, DataType.int16},
    DataType.int32: {DataType.uint8, DataType.uint16, DataType.int8, DataType.int16,
                     DataType.int32},
    DataType.int64: {DataType.uint8, DataType.uint16, DataType.uint32, DataType.int8,
                     DataType.int16, DataType.int32, DataType.int64},
    DataType.float32: {DataType.uint8, DataType.uint16, DataType.int8, DataType.int16,
                       DataType.float32},
    DataType.float64: {DataType.uint8, DataType.uint16, DataType.uint32, DataType.int8,
                       DataType.int16, DataType.int32, DataType.float32, DataType.float64},
    DataType.string: {DataType.string},
    DataType.binary: {DataType.binary},
}
_UNSUPPORTED = {PduType.STC_do_step, PduType.CFG_tunable_parameter,
                PduType.CFG_param_network_information, PduType.CFG_logging, PduType.INF_log,
                PduType.DAT_parameter}


def cast_allowed(target: DataType, source: int) -> bool:
    """Whether a value of DCP type ``source`` may be written to a ``target`` variable.

    Parameters
    ----------
    target : DataType
        The variable's type.
    source : int
        The source data type of CFG_input / CFG_parameter.
    """
    return source in CAST_ALLOWED.get(target, ())


def check_transition(state: State, pdu) -> tuple:
    """(next state or None, error) for a control PDU in ``state`` (state and state_id only).

    Parameters
    ----------
    state : State
        The slave's state.
    pdu : Pdu
        The control PDU.
    """
    if pdu.type in _UNSUPPORTED or pdu.fields.get("unsupported"):
        return None, Error.NOT_SUPPORTED_PDU
    if pdu.type not in TRANSITIONS:
        return None, Error.NOT_SUPPORTED_PDU
    allowed = TRANSITIONS[pdu.type]
    if state not in allowed:
        return None, Error.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE
    if "state_id" in pdu.fields and pdu.state_id != state:
        return None, Error.INVALID_STATE_ID
    return allowed[state], Error.NONE


@dataclass
class Verdict:
    """What a slave does with a PDU: ``drop`` it, answer ``info`` (INF_*), or
    answer RSP_ack (``error`` NONE) / RSP_nack ``error``; ``sender`` and
    ``exp_seq`` of that answer."""

    action: str            # "drop", "info", "ack", "nack"
    error: Error = Error.NONE
    sender: int = 0
    exp_seq: int = 0
    reason: str = ""


@dataclass
class Configuration:
    """What the CFG_* PDUs configured (DCPLib's tables)."""

    inputs: dict = field(default_factory=dict)     # data_id -> {pos: (vr, source type)}
    in_pos: dict = field(default_factory=dict)     # data_id -> [pos, ...] as received
    outputs: dict = field(default_factory=dict)    # data_id -> {pos: vr}
    out_pos: dict = field(default_factory=dict)
    steps: dict = field(default_factory=dict)      # data_id -> steps
    scopes: dict = field(default_factory=dict)     # data_id -> Scope
    sources: dict = field(default_factory=dict)    # data_id -> (ip, port)
    targets: dict = field(default_factory=dict)    # data_id -> (ip, port)
    parameters: dict = field(default_factory=dict)  # vr -> (source type, raw bytes)

    def running_ids(self, table):
        """The data ids of ``table`` whose scope includes Run."""
        return [d for d in sorted(table) if self.scopes.get(d) in
                (Scope.Run_NonRealTime, Scope.Initialization_Run_NonRealTime)]

    def initialization_ids(self, table):
        """The data ids of ``table`` whose scope includes Initialization."""
        return [d for d in sorted(table) if self.scopes.get(d) in
                (Scope.Initialization, Scope.Initialization_Run_NonRealTime)]


class SlaveProtocol:
    """The protocol side of one DCP slave (see the module docstring).

    Parameters
    ----------
    desc : SlaveDescription
        What the slave declares (uuid, variables, time resolution, ports).
    default_scope : bool
        Lenient, off by default (as xslave's ``--default-scope``): at
        STC_prepare a configured data id without CFG_scope gets
        Initialization_Run_NonRealTime instead of INCOMPLETE_CONFIG_SCOPE.
    """

    def __init__(self, desc, default_scope=False):
        self.desc = desc
        self.default_scope = bool(default_scope)
        self.vars = desc.by_vr()
        self.state = State.ALIVE
        self.dcp_id = 0
        self.seq_in = 0              # last accepted control sequence id (DCPLib segNumsIn)
        self.seq_at_register = 0
        self.error_code = Error.NONE
        self.config = Configuration()
        self.numerator, self.denominator = desc.numerator, desc.denominator

    # -- bookkeeping of DCPLib's receive()
    def clear(self):
        """CFG_clear / STC_reset / STC_deregister: the configuration is gone."""
        self.config = Configuration()
        self.numerator, self.denominator = self.desc.numerator, self.desc.denominator

    def registered(self, pdu):
        """An accepted STC_register: the DCP id and the start of the control numbering."""
        self.dcp_id = pdu.receiver
        self.seq_at_register = self.seq_in = pdu.seq
        self.error_code = Error.NONE

    def apply(self, pdu):
        """Record an accepted CFG_* PDU (or the counter effects of CFG_clear,
        STC_reset, STC_deregister)."""
        c, t = self.config, pdu.type
        if t == PduType.CFG_time_res:
            self.numerator, self.denominator = pdu.numerator, pdu.denominator
        elif t == PduType.CFG_steps:
            c.steps[pdu.data_id] = pdu.steps
        elif t == PduType.CFG_input:
            c.in_pos.setdefault(pdu.data_id, []).append(pdu.pos)
            c.inputs.setdefault(pdu.data_id, {})[pdu.pos] = (pdu.target_vr,
                                                            DataType(pdu.source_data_type))
        elif t == PduType.CFG_output:
            c.out_pos.setdefault(pdu.data_id, []).append(pdu.pos)
            c.outputs.setdefault(pdu.data_id, {})[pdu.pos] = pdu.source_vr
        elif t == PduType.CFG_scope:
            c.scopes[pdu.data_id] = Scope(pdu.scope)
        elif t == PduType.CFG_source_network_information:
            c.sources[pdu.data_id] = (pdu.ip, pdu.port)
        elif t == PduType.CFG_target_network_information:
            c.targets[pdu.data_id] = (pdu.ip, pdu.port)
        elif t == PduType.CFG_parameter:
            c.parameters[pdu.parameter_vr] = (DataType(pdu.source_data_type), pdu.value)
        elif t in (PduType.CFG_clear, PduType.STC_reset):
            self.clear()
            self.seq_in = self.seq_at_register
            self.error_code = Error.NONE
        elif t == PduType.STC_deregister:
            self.clear()
            self.seq_in = 0

    # -- checkForError
    def _nack(self, error, reason=""):
        return Verdict("nack", Error(error), self.dcp_id, (self.seq_in + 1) & 0xFFFF, reason)

    def check_malformed(self, header):
        """Verdict for a control PDU of a known type and a wrong length
        (``header`` = (type, seq, receiver) of :class:`~bench.hil.dcp.pdu.MalformedPdu`)."""
        ptype, seq, receiver = header
        if self.state != State.ALIVE:
            if receiver != self.dcp_id:
                return Verdict("drop", reason=f"receiver {receiver} is not this slave")
            if not self._seq_ok(seq):
                return self._nack(Error.INVALID_SEQUENCE_ID)
        if ptype in _UNSUPPORTED:
            return self._nack(Error.NOT_SUPPORTED_PDU)
        return self._nack(Error.INVALID_LENGTH, f"{PduType(ptype).name} of a wrong length")

    def _seq_ok(self, seq):
        if seq == (self.seq_in + 1) & 0xFFFF:
            self.seq_in = seq
            return True
        return False

    def check(self, pdu):
        """The :class:`Verdict` on a well-formed control PDU (advances the
        sequence counter as DCPLib does)."""
        t = pdu.type
        if "receiver" not in pdu.fields:   # a response or notification sent to a slave
            return Verdict("drop", reason=f"{t.name} is not for a slave")
        if self.state != State.ALIVE:
            if pdu.receiver != self.dcp_id:
                return Verdict("drop", reason=f"receiver {pdu.receiver} is not this slave")
            if not self._seq_ok(pdu.seq):
                return self._nack(Error.INVALID_SEQUENCE_ID,
                                  f"sequence id {pdu.seq}, expected {(self.seq_in + 1) & 0xFFFF}")
        if t in _UNSUPPORTED or pdu.fields.get("unsupported"):
            return self._nack(Error.NOT_SUPPORTED_PDU)
        if t not in ALLOWED[self.state]:
            return self._nack(Error.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE)
        if t == PduType.STC_register:
            if pdu.state_id != self.state:
                return Verdict("nack", Error.INVALID_STATE_ID, pdu.receiver, (pdu.seq + 1) & 0xFFFF)
            err = self._register_error(pdu)
            if err:
                return Verdict("nack", err, pdu.receiver, (pdu.seq + 1) & 0xFFFF)
            return Verdict("ack", Error.NONE, pdu.receiver)
        if "state_id" in pdu.fields and pdu.state_id != self.state:
            return self._nack(Error.INVALID_STATE_ID)
        if t in (PduType.INF_state, PduType.INF_error):
            return Verdict("info", sender=pdu.receiver if self.state == State.ALIVE else self.dcp_id)
        err, reason = self._semantics(pdu)
        if err:
            return self._nack(err, reason)
        return Verdict("ack", Error.NONE, self.dcp_id)

    def _register_error(self, pdu):
        if pdu.uuid != self.desc.uuid.bytes:
            return Error.INVALID_UUID
        if pdu.op_mode != OpMode.SRT:
            return Error.INVALID_OP_MODE
        if pdu.major != MAJOR_VERSION:
            return Error.INVALID_MAJOR_VERSION
        if pdu.minor != MINOR_VERSION:
            return Error.INVALID_MINOR_VERSION
        return Error.NONE

    def _output_var(self, vr):
        v = self.vars.get(vr)
        return v if v is not None and v.causality == "output" else None

    def _semantics(self, pdu):
        t, c, d = pdu.type, self.config, self.desc
        if t == PduType.CFG_time_res:
            # fixed 1/rate: any other ratio (1/1, 0/x, 1/1000) is refused
            if pdu.numerator * d.denominator != pdu.denominator * d.numerator or \
                    pdu.denominator == 0:
                return Error.INVALID_TIME_RESOLUTION, (f"time resolution {pdu.numerator}/"
                                                       f"{pdu.denominator}; fixed "
                                                       f"{d.numerator}/{d.denominator}")
        elif t == PduType.CFG_steps:
            if pdu.data_id in c.outputs and pdu.steps != 1:
                return Error.INVALID_STEPS, f"steps {pdu.steps} for outputs of fixed steps 1"
        elif t == PduType.CFG_input:
            v = self.vars.get(pdu.target_vr)
            if v is None or v.causality != "input":
                return Error.INVALID_VALUE_REFERENCE, f"no input with value reference {pdu.target_vr}"
            if not cast_allowed(v.dtype, pdu.source_data_type):
                return Error.INVALID_SOURCE_DATA_TYPE, (f"source type {pdu.source_data_type} "
                                                        f"for {v.name} ({v.dtype.name})")
        elif t == PduType.CFG_output:
            if self._output_var(pdu.source_vr) is None:
                return Error.INVALID_VALUE_REFERENCE, f"no output with value reference {pdu.source_vr}"
            if c.steps.get(pdu.data_id, 1) != 1:
                return Error.INVALID_STEPS, f"data id {pdu.data_id} has steps {c.steps[pdu.data_id]}"
        elif t == PduType.CFG_target_network_information:
            if pdu.transport_protocol != UDP_IPv4:
                return Error.INVALID_TRANSPORT_PROTOCOL, ""
        elif t == PduType.CFG_source_network_information:
            if pdu.transport_protocol != UDP_IPv4:
                return Error.INVALID_TRANSPORT_PROTOCOL, ""
            if pdu.port not in (d.data_ports or [d.port]):
                return Error.INVALID_NETWORK_INFORMATION, f"port {pdu.port} is not this slave's"
        elif t == PduType.CFG_parameter:
            size = _SIZES.get(pdu.source_data_type)
            if size is not None and len(pdu.value) != size:
                return Error.INVALID_LENGTH, f"parameter value of {len(pdu.value)} bytes"
            v = self.vars.get(pdu.parameter_vr)
            if v is None or v.causality != "parameter":
                return Error.INVALID_VALUE_REFERENCE, f"no parameter with value reference {pdu.parameter_vr}"
            if size is None or not cast_allowed(v.dtype, pdu.source_data_type):
                return Error.INVALID_SOURCE_DATA_TYPE, f"source type {pdu.source_data_type} for {v.name}"
        elif t == PduType.CFG_scope:
            if pdu.scope > 2:
                return Error.INVALID_SCOPE, f"scope {pdu.scope}"
        elif t == PduType.STC_prepare:
            return self.prepare_error()
        elif t == PduType.STC_run:
            import time
            if pdu.start_time > 0 and pdu.start_time < int(time.time()):
                return Error.INVALID_START_TIME, f"start time {pdu.start_time} is in the past"
            if pdu.start_time > time.time() + MAX_START_DELAY:
                return Error.INVALID_START_TIME, (f"start time {pdu.start_time} is more than "
                                                  f"{MAX_START_DELAY:g} s ahead")
        return Error.NONE, ""

    def prepare_error(self):
        """(error, reason) of an incomplete configuration at STC_prepare, in DCPLib's order."""
        c = self.config
        if self.default_scope:
            for data_id in list(c.inputs) + list(c.outputs):
                c.scopes.setdefault(data_id, Scope.Initialization_Run_NonRealTime)
        for pos, err in ((c.in_pos, Error.INCOMPLETE_CONFIG_GAP_INPUT_POS),
                         (c.out_pos, Error.INCOMPLETE_CONFIG_GAP_OUTPUT_POS)):
            for data_id, got in pos.items():
                if max(got) >= len(got):
                    return err, f"data id {data_id}: positions {sorted(set(got))} have a gap"
        for data_id in c.inputs:
            if data_id not in c.sources:
                return (Error.INCOMPLETE_CONFIG_NW_INFO_INPUT,
                        f"input data id {data_id}: no source network information")
        for data_id in c.outputs:
            if data_id not in c.targets:
                return (Error.INCOMPLETE_CONFIG_NW_INFO_OUTPUT,
                        f"output data id {data_id}: no target network information")
        for data_id in c.outputs:
            if data_id not in c.steps:
                return Error.INCOMPLETE_CONFIG_STEPS, f"output data id {data_id}: no CFG_steps"
        for data_id in list(c.inputs) + list(c.outputs):
            if data_id not in c.scopes:
                return Error.INCOMPLETE_CONFIG_SCOPE, f"data id {data_id}: no CFG_scope"
        return Error.NONE, ""


_SIZES = {DataType.uint8: 1, DataType.uint16: 2, DataType.uint32: 4, DataType.uint64: 8,
          DataType.int8: 1, DataType.int16: 2, DataType.int32: 4, DataType.int64: 8,
          DataType.float32: 4, DataType.float64: 8}
