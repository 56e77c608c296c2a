"""A Python implementation of the subset of DCP 1.0 the bench speaks.

DCP (Distributed Co-Simulation Protocol, Modelica Association, 1.0, 2019)
couples simulation models and real-time hardware over UDP.  Written from the
standard (type ids, PDU layouts and slave states as the standard and the
reference implementation modelica/DCPLib define them); no code copied.

PDUs on UDP carry no length indicator (that 4-byte prefix is only for stream
transports).  All fields little-endian.  Layouts implemented ("seq" = u16
pdu_seq_id, "rcv" = u8 receiver, "st" = u8 state_id, offsets from 0 = the
type id byte):

=========================  =====  =================================================
PDU                        id     fields after the type id
=========================  =====  =================================================
STC_register               0x01   seq, rcv, st, u8[16] slave_uuid, u8 op_mode,
                                  u8 major_version, u8 minor_version      (24 bytes)
STC_deregister             0x02   seq, rcv, st                            (5)
STC_prepare                0x03   seq, rcv, st                            (5)
STC_configure              0x04   seq, rcv, st                            (5)
STC_initialize             0x05   seq, rcv, st                            (5)
STC_run                    0x06   seq, rcv, st, i64 start_time            (13)
STC_send_outputs           0x08   seq, rcv, st                            (5)
STC_stop                   0x09   seq, rcv, st                            (5)
STC_reset                  0x0A   seq, rcv, st                            (5)
CFG_time_res               0x20   seq, rcv, u32 numerator, u32 denominator (12)
CFG_steps                  0x21   seq, rcv, u32 steps, u16 data_id        (10)
CFG_input                  0x22   seq, rcv, u16 data_id, u16 pos, u64 target_vr,
                                  u8 source_data_type                     (17)
CFG_output                 0x23   seq, rcv, u16 data_id, u16 pos, u64 source_vr (16)
CFG_clear                  0x24   seq, rcv                                (4)
CFG_target_network_info    0x25   seq, rcv, u16 data_id, u8 transport_protocol,
                                  u16 port, u32 ip (UDP_IPv4 only)        (13)
CFG_source_network_info    0x26   as 0x25                                 (13)
CFG_parameter              0x27   seq, rcv, u64 parameter_vr, u8 source_data_type,
                                  value bytes                             (13 + n)
INF_state                  0x80   seq, rcv                                (4)
RSP_ack                    0xB0   u16 resp_seq_id, u8 sender              (4)
RSP_nack                   0xB1   u16 resp_seq_id, u8 sender, u16 exp_seq_id,
                                  u16 error_code                          (8)
RSP_state_ack              0xB2   u16 resp_seq_id, u8 sender, u8 state_id (5)
NTF_state_changed          0xE0   u8 sender, u8 state_id                  (3)
DAT_input_output           0xF0   u16 pdu_seq_id, u16 data_id, payload    (5 + n)
=========================  =====  =================================================

The ip of the network information is the address as a u32 written
little-endian (127.0.0.1 = bytes 01 00 00 7F), as the reference
implementation does.  ``STC_run``'s start_time is UNIX time in seconds, 0 =
"now" (on reception).  Not implemented: STC_do_step (non-real-time mode
only), DAT_parameter, CFG_tunable_parameter, CFG_param_network_information,
CFG_logging, CFG_scope, INF_error, INF_log, NTF_log, RSP_error_ack,
RSP_log_ack: a slave answers them with RSP_nack NOT_SUPPORTED_PDU.

Slave states (the subset of the DCP state machine; the intermediate states
are left by the slave itself when its work is done, each change is
announced with NTF_state_changed)::

    ALIVE --STC_register--> CONFIGURATION      (CFG_* accepted here, acked)
    CONFIGURATION --STC_prepare--> PREPARING -> PREPARED
    PREPARED --STC_configure--> CONFIGURING -> CONFIGURED   (FMU parameters set)
    CONFIGURED --STC_initialize--> INITIALIZING -> INITIALIZED (FMU initialised)
    INITIALIZED --STC_send_outputs--> SENDING_I -> CONFIGURED (initial outputs sent)
    CONFIGURED --STC_run--> SYNCHRONIZING -> SYNCHRONIZED
    SYNCHRONIZED --STC_run(start_time)--> RUNNING          (paced stepping)
    any of PREPARING..RUNNING --STC_stop--> STOPPING -> STOPPED
    STOPPED --STC_reset--> CONFIGURATION;  STOPPED --STC_deregister--> ALIVE
    CONFIGURATION --STC_deregister--> ALIVE
    RUNNING, peer silent --> ERROR_HANDLING -> ERROR_RESOLVED (fail-safe applied)
    ERROR_RESOLVED --STC_reset--> CONFIGURATION, --STC_deregister--> ALIVE

INF_state is answered (RSP_state_ack) in every state.  A control PDU is
answered RSP_ack, or RSP_nack with the error code (wrong state:
PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE; state_id not the slave's:
INVALID_STATE_ID; out-of-order sequence id: INVALID_SEQUENCE_ID with the
expected one; ...).  A repeated control PDU (same sequence id as the last
one) is a retransmission: the slave sends its last response again.

Operating mode: soft real time (SRT): the slave steps on its own clock and
a missed deadline is counted, not fatal.

How the bench uses it (bench.hil.plant_slave / bench.hil.controller_master):

- one UDP socket per side carries control and data PDUs; the master
  registers with the slave's control address, configures the slave's output
  data id to its own address (CFG_target_network_information) and sends its
  commands to the slave's control port (CFG_source_network_information
  names it); one master per slave at a time;
- STC_register carries the slave description's uuid, which is the FMU's
  GUID: a master with the description of another FMU (or of an older build)
  is refused with RSP_nack INVALID_UUID;
- data id 1: master -> slave, the command (u, float64); data id 2: slave ->
  master, the plant outputs (x, v, p1, p2, F, float64); CFG_steps 1 for
  both (the only value accepted); CFG_time_res 1/rate;
- the DAT_input_output sequence id is the sample index k (mod 2**16):
  both sides send exactly one data PDU per period, so it is also the
  standard's per-data-id PDU counter; receivers unwrap it and count
  duplicates, reordered, late and lost PDUs;
- the plant's parameters (rig values, initial state) go in CFG_parameter
  (float64, int32 for FMI Integer) before STC_prepare;
- control PDUs are retransmitted by the master (5 times, 0.2 s apart); no
  heartbeat: a silent peer is detected on the data stream (timeouts).
"""
import ipaddress
import random
import socket
import struct
import uuid as _uuid
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from enum import IntEnum


class PduType(IntEnum):
    STC_register = 0x01
    STC_deregister = 0x02
    STC_prepare = 0x03
    STC_configure = 0x04
    STC_initialize = 0x05
    STC_run = 0x06
    STC_do_step = 0x07
    STC_send_outputs = 0x08
    STC_stop = 0x09
    STC_reset = 0x0A
    CFG_time_res = 0x20
    CFG_steps = 0x21
    CFG_input = 0x22
    CFG_output = 0x23
    CFG_clear = 0x24
    CFG_target_network_information = 0x25
    CFG_source_network_information = 0x26
    CFG_parameter = 0x27
    CFG_tunable_parameter = 0x28
    CFG_param_network_information = 0x29
    CFG_logging = 0x2A
    CFG_scope = 0x2B
    INF_state = 0x80
    INF_error = 0x81
    INF_log = 0x82
    RSP_ack = 0xB0
    RSP_nack = 0xB1
    RSP_state_ack = 0xB2
    RSP_error_ack = 0xB3
    RSP_log_ack = 0xB4
    NTF_state_changed = 0xE0
    NTF_log = 0xE1
    DAT_input_output = 0xF0
    DAT_parameter = 0xF1


class State(IntEnum):
    ALIVE = 0x00
    CONFIGURATION = 0x01
    PREPARING = 0x02
    PREPARED = 0x03
    CONFIGURING = 0x04
    CONFIGURED = 0x05
    INITIALIZING = 0x06
    INITIALIZED = 0x07
    SENDING_I = 0x08
    SYNCHRONIZING = 0x09
    SYNCHRONIZED = 0x0A
    RUNNING = 0x0B
    COMPUTING = 0x0C
    COMPUTED = 0x0D
    SENDING_D = 0x0E
    STOPPING = 0x0F
    STOPPED = 0x10
    ERROR_HANDLING = 0x11
    ERROR_RESOLVED = 0x12


class OpMode(IntEnum):
    HRT = 0
    SRT = 1
    NRT = 2


class DataType(IntEnum):
    uint8 = 0
    uint16 = 1
    uint32 = 2
    uint64 = 3
    int8 = 4
    int16 = 5
    int32 = 6
    int64 = 7
    float32 = 8
    float64 = 9
    string = 10
    binary = 11


class Error(IntEnum):
    NONE = 0x0000
    PROTOCOL_ERROR_GENERIC = 0x1001
    PROTOCOL_ERROR_HEARTBEAT_MISSED = 0x1002
    PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE = 0x1003
    PROTOCOL_ERROR_PROPERTY_VIOLATED = 0x1004
    PROTOCOL_ERROR_STATE_TRANSITION_IN_PROGRESS = 0x1005
    INVALID_LENGTH = 0x2001
    INVALID_MAJOR_VERSION = 0x2005
    INVALID_MINOR_VERSION = 0x2006
    INVALID_NETWORK_INFORMATION = 0x2007
    INVALID_OP_MODE = 0x2008
    INVALID_PAYLOAD = 0x2009
    INVALID_SOURCE_DATA_TYPE = 0x200B
    INVALID_START_TIME = 0x200C
    INVALID_STATE_ID = 0x200D
    INVALID_STEPS = 0x200E
    INVALID_TIME_RESOLUTION = 0x200F
    INVALID_TRANSPORT_PROTOCOL = 0x2010
    INVALID_UUID = 0x2011
    INVALID_VALUE_REFERENCE = 0x2012
    INVALID_SEQUENCE_ID = 0x2013
    INCOMPLETE_CONFIG_GAP_INPUT_POS = 0x3001
    INCOMPLETE_CONFIG_GAP_OUTPUT_POS = 0x3002
    INCOMPLETE_CONFIG_NW_INFO_OUTPUT = 0x3005
    INCOMPLETE_CONFIG_STEPS = 0x3008
    INCOMPLETE_CONFIGURATION = 0x300A
    NOT_SUPPORTED_VARIABLE_STEPS = 0x4003
    NOT_SUPPORTED_PDU = 0x4005


UDP_IPv4 = 0
MAJOR_VERSION, MINOR_VERSION = 1, 0
#: The master's DCP id (sender of control PDUs; the slave's id is assigned at register).
MASTER_ID = 0

#: Fixed layouts: type -> (struct after the type byte, field names).
LAYOUTS = {
    PduType.STC_register: ("<HBB16sBBB", ("seq", "receiver", "state_id", "uuid", "op_mode",
                                          "major", "minor")),
    PduType.STC_run: ("<HBBq", ("seq", "receiver", "state_id", "start_time")),
    PduType.STC_do_step: ("<HBBI", ("seq", "receiver", "state_id", "steps")),
    PduType.CFG_time_res: ("<HBII", ("seq", "receiver", "numerator", "denominator")),
    PduType.CFG_steps: ("<HBIH", ("seq", "receiver", "steps", "data_id")),
    PduType.CFG_input: ("<HBHHQB", ("seq", "receiver", "data_id", "pos", "target_vr",
                                    "source_data_type")),
    PduType.CFG_output: ("<HBHHQ", ("seq", "receiver", "data_id", "pos", "source_vr")),
    PduType.CFG_clear: ("<HB", ("seq", "receiver")),
    PduType.CFG_target_network_information: ("<HBHBHI", ("seq", "receiver", "data_id",
                                                         "transport_protocol", "port", "ip")),
    PduType.CFG_source_network_information: ("<HBHBHI", ("seq", "receiver", "data_id",
                                                         "transport_protocol", "port", "ip")),
    PduType.INF_state: ("<HB", ("seq", "receiver")),
    PduType.INF_error: ("<HB", ("seq", "receiver")),
    PduType.RSP_ack: ("<HB", ("resp_seq", "sender")),
    PduType.RSP_nack: ("<HBHH", ("resp_seq", "sender", "exp_seq", "error")),
    PduType.RSP_state_ack: ("<HBB", ("resp_seq", "sender", "state_id")),
    PduType.NTF_state_changed: ("<BB", ("sender", "state_id")),
}
for _t in (PduType.STC_deregister, PduType.STC_prepare, PduType.STC_configure,
           PduType.STC_initialize, PduType.STC_send_outputs, PduType.STC_stop, PduType.STC_reset):
    LAYOUTS[_t] = ("<HBB", ("seq", "receiver", "state_id"))
_STRUCTS = {t: (struct.Struct(fmt), names) for t, (fmt, names) in LAYOUTS.items()}
_PARAM_HEAD = struct.Struct("<HBQB")
_DAT_HEAD = struct.Struct("<BHH")

#: struct codes of the data types a payload may carry (numbers only).
TYPE_CODES = {DataType.uint8: "B", DataType.uint16: "H", DataType.uint32: "I",
              DataType.uint64: "Q", DataType.int8: "b", DataType.int16: "h",
              DataType.int32: "i", DataType.int64: "q", DataType.float32: "f",
              DataType.float64: "d"}
#: FMI 2 type -> DCP data type of the slave description.
FMI_TO_DCP = {"Real": DataType.float64, "Integer": DataType.int32,
              "Enumeration": DataType.int32, "Boolean": DataType.uint8}
_XML_TYPE = {DataType.float64: "Float64", DataType.int32: "Int32", DataType.uint8: "Uint8"}
_XML_TYPE_BACK = {v: k for k, v in _XML_TYPE.items()}


class MalformedPdu(ValueError):
    """A datagram that is not a valid PDU of the implemented subset."""


@dataclass
class Pdu:
    """A decoded PDU: its type and fields (``value`` raw bytes for CFG_parameter)."""

    type: PduType
    fields: dict = field(default_factory=dict)

    def __getattr__(self, name):
        try:
            return self.__dict__["fields"][name]
        except KeyError:
            raise AttributeError(name) from None

    def __repr__(self):
        inner = ", ".join(f"{k}={v!r}" for k, v in self.fields.items())
        return f"{self.type.name}({inner})"


def encode(ptype, **fields):
    """Bytes of a PDU of a fixed layout (or CFG_parameter with ``value`` bytes)."""
    ptype = PduType(ptype)
    if ptype == PduType.CFG_parameter:
        head = _PARAM_HEAD.pack(fields["seq"], fields["receiver"], fields["parameter_vr"],
                                fields["source_data_type"])
        return bytes([ptype]) + head + bytes(fields["value"])
    if ptype == PduType.DAT_input_output:
        return _DAT_HEAD.pack(ptype, fields["seq"], fields["data_id"]) + bytes(fields["payload"])
    try:
        st, names = _STRUCTS[ptype]
    except KeyError:
        raise ValueError(f"PDU {ptype.name} is not implemented") from None
    return bytes([ptype]) + st.pack(*(fields[n] for n in names))


def decode(data):
    """The :class:`Pdu` of a datagram; :class:`MalformedPdu` if it is none."""
    if not data:
        raise MalformedPdu("empty datagram")
    try:
        ptype = PduType(data[0])
    except ValueError:
        raise MalformedPdu(f"unknown PDU type id 0x{data[0]:02X}") from None
    if ptype == PduType.DAT_input_output:
        if len(data) < 5:
            raise MalformedPdu(f"DAT_input_output of {len(data)} bytes (header is 5)")
        _, seq, data_id = _DAT_HEAD.unpack_from(data)
        return Pdu(ptype, {"seq": seq, "data_id": data_id, "payload": bytes(data[5:])})
    if ptype == PduType.CFG_parameter:
        if len(data) < 1 + _PARAM_HEAD.size:
            raise MalformedPdu(f"CFG_parameter of {len(data)} bytes")
        seq, rcv, vr, dt = _PARAM_HEAD.unpack_from(data, 1)
        return Pdu(ptype, {"seq": seq, "receiver": rcv, "parameter_vr": vr,
                           "source_data_type": dt, "value": bytes(data[1 + _PARAM_HEAD.size:])})
    entry = _STRUCTS.get(ptype)
    if entry is None:
        # valid type id outside the subset: decode the common header if there is one
        if len(data) >= 4 and 0x01 <= ptype <= 0x82:
            seq, rcv = struct.unpack_from("<HB", data, 1)
            return Pdu(ptype, {"seq": seq, "receiver": rcv, "unsupported": True})
        raise MalformedPdu(f"{ptype.name} is not implemented")
    st, names = entry
    if len(data) != 1 + st.size:
        raise MalformedPdu(f"{ptype.name} of {len(data)} bytes (expected {1 + st.size})")
    return Pdu(ptype, dict(zip(names, st.unpack_from(data, 1))))


def encode_value(dtype, value):
    """Payload bytes of one value of a DCP numeric type."""
    return struct.pack("<" + TYPE_CODES[DataType(dtype)], value)


def decode_value(dtype, raw):
    code = "<" + TYPE_CODES[DataType(dtype)]
    if len(raw) != struct.calcsize(code):
        raise MalformedPdu(f"value of {len(raw)} bytes for {DataType(dtype).name}")
    return struct.unpack(code, raw)[0]


def ip_to_u32(host):
    return int(ipaddress.IPv4Address(socket.gethostbyname(host)))


def u32_to_ip(value):
    return str(ipaddress.IPv4Address(value))


class DataCodec:
    """Fast DAT_input_output encode/decode for one data id with fixed types."""

    def __init__(self, data_id, dtypes):
        self.data_id = int(data_id)
        self.dtypes = tuple(DataType(d) for d in dtypes)
        self.struct = struct.Struct("<BHH" + "".join(TYPE_CODES[d] for d in self.dtypes))
        self.size = self.struct.size
        self._head = struct.Struct("<BHH")

    def pack(self, seq, values):
        return self.struct.pack(PduType.DAT_input_output, seq & 0xFFFF, self.data_id, *values)

    def unpack(self, data):
        """(seq, values) of a datagram of this data id; MalformedPdu otherwise."""
        if len(data) != self.size:
            raise MalformedPdu(f"DAT_input_output of {len(data)} bytes for data id "
                               f"{self.data_id} (expected {self.size})")
        vals = self.struct.unpack(data)
        if vals[0] != PduType.DAT_input_output or vals[2] != self.data_id:
            raise MalformedPdu("not a DAT_input_output of data id %d" % self.data_id)
        return vals[1], vals[3:]


# --- slave description ---------------------------------------------------------

@dataclass
class SlaveVariable:
    name: str
    vr: int
    causality: str        # input, output, parameter
    dtype: DataType
    unit: str = ""
    start: object = None
    description: str = ""


@dataclass
class SlaveDescription:
    name: str
    uuid: _uuid.UUID
    variables: list
    numerator: int = 1
    denominator: int = 500
    host: str = "127.0.0.1"
    port: int = 0

    def var(self, name):
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(f"slave {self.name} has no variable '{name}'")

    def by_vr(self):
        return {v.vr: v for v in self.variables}

    @property
    def Ts(self):
        return self.numerator / self.denominator


def fmu_uuid(guid):
    """The DCP slave uuid of an FMU: its GUID if it is one, else a uuid5 of it."""
    try:
        return _uuid.UUID(str(guid).strip("{}"))
    except ValueError:
        return _uuid.uuid5(_uuid.NAMESPACE_URL, f"fmi-guid:{guid}")


def description_from_model(md, rate=500.0, host="127.0.0.1", port=0):
    """A :class:`SlaveDescription` from an FMU's model description
    (``fmpy.read_model_description``): its inputs, outputs and parameters
    with value references, types, units and start values."""
    units = {}
    for v in md.modelVariables:
        if v.causality not in ("input", "output", "parameter"):
            continue
        if v.type not in FMI_TO_DCP:
            continue
        unit = v.unit or (v.declaredType.unit if getattr(v, "declaredType", None) is not None
                          and getattr(v.declaredType, "unit", None) else "")
        units[v.name] = SlaveVariable(v.name, int(v.valueReference), v.causality,
                                      FMI_TO_DCP[v.type], unit or "", v.start, v.description or "")
    den = int(round(rate))
    return SlaveDescription(md.modelName, fmu_uuid(md.guid), list(units.values()), 1, den,
                            host, port)


def slave_description_xml(desc):
    """The DCP slave description XML (dcpSlaveDescription, DCP 1.0) of ``desc``."""
    root = ET.Element("dcpSlaveDescription", dcpMajorVersion="1", dcpMinorVersion="0",
                      dcpSlaveName=desc.name, uuid=str(desc.uuid),
                      variableNamingConvention="flat",
                      description=f"{desc.name} FMU served by python -m bench hil")
    op = ET.SubElement(root, "OpMode")
    ET.SubElement(op, "SoftRealTime")
    tr = ET.SubElement(root, "TimeRes")
    ET.SubElement(tr, "Resolution", numerator=str(desc.numerator),
                  denominator=str(desc.denominator), fixed="true")
    tp = ET.SubElement(root, "TransportProtocols")
    udp = ET.SubElement(tp, "UDP_IPv4", maxPduSize="65507")
    ET.SubElement(udp, "Control", host=desc.host, port=str(desc.port))
    dio = ET.SubElement(udp, "DAT_input_output", host=desc.host)
    ET.SubElement(dio, "AvailablePort", port=str(desc.port))
    ET.SubElement(root, "CapabilityFlags", canAcceptConfigPdus="true", canHandleReset="true",
                  canHandleVariableSteps="false", canProvideLogOnRequest="false",
                  canProvideLogOnNotification="false")
    vs = ET.SubElement(root, "Variables")
    tag = {"input": "Input", "output": "Output", "parameter": "Parameter"}
    for v in desc.variables:
        attrs = {"name": v.name, "valueReference": str(v.vr)}
        if v.description:
            attrs["description"] = v.description
        el = ET.SubElement(vs, "Variable", **attrs)
        c = ET.SubElement(el, tag[v.causality])
        t_attrs = {}
        if v.start is not None:
            t_attrs["start"] = str(v.start)
        if v.unit:
            t_attrs["unit"] = v.unit
        ET.SubElement(c, _XML_TYPE[v.dtype], **t_attrs)
        if v.causality == "output":
            ET.SubElement(c, "Dependencies")
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def parse_slave_description(text):
    """A :class:`SlaveDescription` from slave description XML."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ValueError(f"not a DCP slave description ({exc})") from None
    if root.tag != "dcpSlaveDescription":
        raise ValueError(f"root element is <{root.tag}>, expected <dcpSlaveDescription>")
    res = root.find("TimeRes/Resolution")
    num = int(res.get("numerator", "1")) if res is not None else 1
    den = int(res.get("denominator", "500")) if res is not None else 500
    ctrl = root.find("TransportProtocols/UDP_IPv4/Control")
    variables = []
    back = {"Input": "input", "Output": "output", "Parameter": "parameter"}
    for el in root.findall("Variables/Variable"):
        for child in el:
            if child.tag in back:
                tnode = next(iter(child), None)
                if tnode is None or tnode.tag not in _XML_TYPE_BACK:
                    continue
                variables.append(SlaveVariable(el.get("name"), int(el.get("valueReference")),
                                               back[child.tag], _XML_TYPE_BACK[tnode.tag],
                                               tnode.get("unit", ""), tnode.get("start"),
                                               el.get("description", "")))
    return SlaveDescription(root.get("dcpSlaveName"), _uuid.UUID(root.get("uuid")), variables,
                            num, den, ctrl.get("host", "") if ctrl is not None else "",
                            int(ctrl.get("port", "0")) if ctrl is not None else 0)


# --- the slave state machine -------------------------------------------------------

S = State
T = PduType
_CFG = (T.CFG_time_res, T.CFG_steps, T.CFG_input, T.CFG_output, T.CFG_clear,
        T.CFG_target_network_information, T.CFG_source_network_information, T.CFG_parameter)
#: PDU -> {state it is allowed in: state it leads to} (None: stays).
TRANSITIONS = {
    T.STC_register: {S.ALIVE: S.CONFIGURATION},
    T.STC_deregister: {S.CONFIGURATION: S.ALIVE, S.STOPPED: S.ALIVE, S.ERROR_RESOLVED: S.ALIVE},
    T.STC_prepare: {S.CONFIGURATION: S.PREPARING},
    T.STC_configure: {S.PREPARED: S.CONFIGURING},
    T.STC_initialize: {S.CONFIGURED: S.INITIALIZING},
    T.STC_send_outputs: {S.INITIALIZED: S.SENDING_I},
    T.STC_run: {S.CONFIGURED: S.SYNCHRONIZING, S.SYNCHRONIZED: S.RUNNING},
    T.STC_stop: {s: S.STOPPING for s in (S.PREPARING, S.PREPARED, S.CONFIGURING, S.CONFIGURED,
                                         S.INITIALIZING, S.INITIALIZED, S.SENDING_I,
                                         S.SYNCHRONIZING, S.SYNCHRONIZED, S.RUNNING)},
    T.STC_reset: {S.STOPPED: S.CONFIGURATION, S.ERROR_RESOLVED: S.CONFIGURATION},
}
for _t in _CFG:
    TRANSITIONS[_t] = {S.CONFIGURATION: None}
#: States the slave leaves by itself when its work is done.
AUTOMATIC = {S.PREPARING: S.PREPARED, S.CONFIGURING: S.CONFIGURED,
             S.INITIALIZING: S.INITIALIZED, S.SENDING_I: S.CONFIGURED,
             S.SYNCHRONIZING: S.SYNCHRONIZED, S.STOPPING: S.STOPPED,
             S.ERROR_HANDLING: S.ERROR_RESOLVED}
#: States in which DAT_input_output inputs are taken.
DATA_STATES = {S.CONFIGURED, S.INITIALIZING, S.INITIALIZED, S.SENDING_I, S.SYNCHRONIZING,
               S.SYNCHRONIZED, S.RUNNING}


def check_transition(state, pdu):
    """(next state or None, error) for a control PDU in ``state``."""
    if pdu.type not in TRANSITIONS:
        return None, Error.NOT_SUPPORTED_PDU
    allowed = TRANSITIONS[pdu.type]
    if state not in allowed:
        return None, Error.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE
    if "state_id" in pdu.fields and pdu.type != T.STC_register and pdu.state_id != state:
        return None, Error.INVALID_STATE_ID
    return allowed[state], Error.NONE


# --- the link: UDP with counters and fault injection ---------------------------------

def parse_hostport(text, default_host="127.0.0.1"):
    """(host, port) from HOST:PORT, :PORT or PORT."""
    text = str(text).strip()
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "", text
    host = host.strip("[]") or default_host
    try:
        port = int(port)
    except ValueError:
        raise ValueError(f"'{text}' is not HOST:PORT") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"port {port} out of range")
    return host, port


class FaultInjector:
    """Seeded faults on the DAT_input_output datagrams a link sends.

    Per datagram, one of: dropped (probability ``drop``), sent twice
    (``duplicate``), held back and sent after the next one (``reorder``), or
    sent as is.  Independently, with probability ``garbage``, a malformed
    datagram is sent first: an unknown type id, a truncated DAT header, a DAT
    of a wrong length, or an empty datagram -- all invalid by construction.
    Counts what it did, and the sequence ids it dropped, so a receiver's
    counters can be checked against it.
    """

    def __init__(self, drop=0.0, duplicate=0.0, reorder=0.0, garbage=0.0, seed=0):
        for name, p in (("drop", drop), ("duplicate", duplicate), ("reorder", reorder),
                        ("garbage", garbage)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"fault probability {name} = {p!r} outside [0, 1]")
        if drop + duplicate + reorder > 1.0:
            raise ValueError("drop + duplicate + reorder must not exceed 1")
        self.p = (float(drop), float(duplicate), float(reorder), float(garbage))
        self.rng = random.Random(seed)
        self.seed = seed
        self.counts = {"datagrams": 0, "dropped": 0, "duplicated": 0, "reordered": 0,
                       "garbage": 0}
        self.dropped_seqs = []
        self.events = []        # sequence ids in the order sent (None: a garbage datagram)
        self._held = None

    @property
    def active(self):
        return any(self.p)

    def _garbage(self):
        r = self.rng
        kind = r.randrange(4)
        if kind == 0:
            return bytes([r.choice([0x00, 0x50, 0x7F, 0xC0, 0xFF])]) + r.randbytes(r.randrange(0, 24))
        if kind == 1:
            return bytes([PduType.DAT_input_output]) + r.randbytes(r.randrange(0, 4))
        if kind == 2:  # header, then a payload that is no whole number of float64s
            return (bytes([PduType.DAT_input_output]) + r.randbytes(4)
                    + r.randbytes(8 * r.randrange(0, 6) + r.randrange(1, 8)))
        return b""

    def process(self, data, seq):
        """The datagrams to send (in order) for ``data`` with sequence id ``seq``."""
        out = []
        drop, dup, reorder, garbage = self.p
        r = self.rng
        ev = self.events
        self.counts["datagrams"] += 1
        if garbage and r.random() < garbage:
            out.append(self._garbage())
            ev.append(None)
            self.counts["garbage"] += 1
        x = r.random()
        if x < drop:
            self.counts["dropped"] += 1
            self.dropped_seqs.append(seq)
        elif x < drop + dup:
            self.counts["duplicated"] += 1
            out.extend((data, data))
            ev.extend((seq, seq))
        elif x < drop + dup + reorder and self._held is None:
            self.counts["reordered"] += 1
            self._held = (data, seq)
            return out
        else:
            out.append(data)
            ev.append(seq)
        if self._held is not None:
            out.append(self._held[0])
            ev.append(self._held[1])
            self._held = None
        return out

    def flush(self):
        if self._held is None:
            return []
        data, seq = self._held
        self._held = None
        self.events.append(seq)
        return [data]

    @property
    def delivered_seqs(self):
        return [e for e in self.events if e is not None]

    def expected(self, last_read=None):
        """What a receiver of the datagrams sent so far should have counted.

        ``last_read``: the receiver read the stream up to the first arrival
        of this sequence id and no further (a controller ending its run);
        None: it read everything.  Lost = dropped ids below the highest one
        read (a drop at the very end is not noticed); duplicates = second
        copies read; reordered = ids read after a newer one; malformed =
        garbage datagrams read.
        """
        ev = self.events
        if last_read is not None:
            try:
                ev = ev[:ev.index(last_read) + 1]
            except ValueError:
                pass
        seen, top = set(), -1
        dups = reordered = garbage = 0
        for e in ev:
            if e is None:
                garbage += 1
            elif e in seen:
                dups += 1
            else:
                if e < top:
                    reordered += 1
                seen.add(e)
                top = max(top, e)
        lost = sum(1 for s in set(self.dropped_seqs) if s < top and s not in seen)
        return {"lost": lost, "duplicates": dups, "reordered": reordered, "malformed": garbage}


class Link:
    """One UDP socket: control PDUs and data PDUs to/from one peer."""

    def __init__(self, bind=("127.0.0.1", 0), peer=None, faults=None, rcvbuf=1 << 20):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        except OSError:
            pass
        self.sock.bind(bind)
        self.addr = self.sock.getsockname()
        self.peer = peer
        self.faults = faults
        self.send_errors = 0
        self.sent = 0
        self._timeout = None

    def send(self, data, addr=None):
        """Send a control PDU (never fault-injected)."""
        try:
            self.sock.sendto(data, addr or self.peer)
            self.sent += 1
            return True
        except OSError:
            self.send_errors += 1
            return False

    def send_data(self, data, seq, addr=None):
        """Send a DAT PDU through the fault injector, if any."""
        if self.faults is None:
            return self.send(data, addr)
        for d in self.faults.process(data, seq):
            self.send(d, addr)
        return True

    def flush(self, addr=None):
        if self.faults is not None:
            for d in self.faults.flush():
                self.send(d, addr)

    def recv(self, timeout):
        """(data, addr), or None after ``timeout`` s (0: poll)."""
        if timeout <= 0:
            timeout = 0.0
        if timeout != self._timeout:
            self.sock.settimeout(timeout)
            self._timeout = timeout
        try:
            return self.sock.recvfrom(65536)
        except (socket.timeout, BlockingIOError):
            return None
        except OSError:  # ICMP port unreachable surfaces here on some systems
            return None

    def close(self):
        self.sock.close()
