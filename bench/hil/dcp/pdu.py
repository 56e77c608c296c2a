"""DCP 1.0 PDUs: byte layouts, encoding and decoding, value payloads and the
fast DAT_input_output codec (see :mod:`bench.hil.dcp` for the table)."""
import ipaddress
import socket
import struct
from dataclasses import dataclass, field

from bench.hil.dcp.constants import DataType, PduType

__all__ = ["LAYOUTS", "TYPE_CODES", "MalformedPdu", "Pdu", "encode", "decode", "encode_value",
           "decode_value", "ip_to_u32", "u32_to_ip", "DataCodec"]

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
    PduType.CFG_scope: ("<HBHB", ("seq", "receiver", "data_id", "scope")),
    PduType.INF_state: ("<HB", ("seq", "receiver")),
    PduType.INF_error: ("<HB", ("seq", "receiver")),
    PduType.RSP_ack: ("<HB", ("resp_seq", "sender")),
    PduType.RSP_nack: ("<HBHH", ("resp_seq", "sender", "exp_seq", "error")),
    PduType.RSP_state_ack: ("<HBB", ("resp_seq", "sender", "state_id")),
    PduType.RSP_error_ack: ("<HBH", ("resp_seq", "sender", "error")),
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


class MalformedPdu(ValueError):
    """A datagram that is not a valid PDU of the implemented subset.

    ``header``: (type, seq, receiver) when the datagram is a control PDU of a
    known type whose common header could be read (a PDU of a wrong length:
    a slave answers it with RSP_nack INVALID_LENGTH), else None.
    """

    def __init__(self, message: str, header: tuple | None = None):
        """
        Parameters
        ----------
        message : str
            What is wrong with the datagram.
        header : tuple or None
            (type, seq, receiver) of a control PDU of a known type, else None.
        """
        super().__init__(message)
        self.header = header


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


def encode(ptype: int, **fields) -> bytes:
    """Bytes of a PDU of a fixed layout (or CFG_parameter with ``value`` bytes).

    Parameters
    ----------
    ptype : PduType
        The PDU type; ``fields`` are the names of :data:`LAYOUTS` (``payload``
        bytes for DAT_input_output, ``value`` bytes for CFG_parameter).
    """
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


def decode(data: bytes) -> Pdu:
    """The :class:`Pdu` of a datagram; :class:`MalformedPdu` if it is none.

    Parameters
    ----------
    data : bytes
        One UDP datagram (no length prefix).
    """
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
    header = None
    if 0x01 <= ptype <= 0x82 and len(data) >= 4:
        header = (ptype, *struct.unpack_from("<HB", data, 1))
    if ptype == PduType.CFG_parameter:
        if len(data) < 1 + _PARAM_HEAD.size:
            raise MalformedPdu(f"CFG_parameter of {len(data)} bytes", header)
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
        raise MalformedPdu(f"{ptype.name} of {len(data)} bytes (expected {1 + st.size})", header)
    return Pdu(ptype, dict(zip(names, st.unpack_from(data, 1))))


def encode_value(dtype: int, value) -> bytes:
    """Payload bytes of one value of a DCP numeric type.

    Parameters
    ----------
    dtype : DataType
        A numeric DCP type.
    value : int or float
        The value.
    """
    return struct.pack("<" + TYPE_CODES[DataType(dtype)], value)


def decode_value(dtype: int, raw: bytes) -> int | float:
    """The value of ``raw`` bytes of a DCP numeric type (MalformedPdu if the size is wrong).

    Parameters
    ----------
    dtype : DataType
        A numeric DCP type.
    raw : bytes
        Its little-endian bytes.
    """
    code = "<" + TYPE_CODES[DataType(dtype)]
    if len(raw) != struct.calcsize(code):
        raise MalformedPdu(f"value of {len(raw)} bytes for {DataType(dtype).name}")
    return struct.unpack(code, raw)[0]


def ip_to_u32(host: str) -> int:
    """The u32 of an IPv4 address (as the network information fields carry it).

    Parameters
    ----------
    host : str
        A host name or dotted address.
    """
    return int(ipaddress.IPv4Address(socket.gethostbyname(host)))


def u32_to_ip(value: int) -> str:
    """The dotted address of a u32 of the network information.

    Parameters
    ----------
    value : int
        The u32.
    """
    return str(ipaddress.IPv4Address(value))


class DataCodec:
    """Fast DAT_input_output encode/decode for one data id with fixed types.

    Parameters
    ----------
    data_id : int
        The data id.
    dtypes : sequence of DataType
        The numeric types of the payload, in position order.
    """

    def __init__(self, data_id, dtypes):
        self.data_id = int(data_id)
        self.dtypes = tuple(DataType(d) for d in dtypes)
        self.struct = struct.Struct("<BHH" + "".join(TYPE_CODES[d] for d in self.dtypes))
        self.size = self.struct.size
        self._head = struct.Struct("<BHH")

    def pack(self, seq, values):
        """The datagram of ``values`` with sequence id ``seq`` (mod 2**16)."""
        return self.struct.pack(PduType.DAT_input_output, seq & 0xFFFF, self.data_id, *values)

    def unpack(self, data):
        """(seq, values) of a datagram of this data id; MalformedPdu otherwise."""
        if len(data) != self.size:
            raise MalformedPdu(f"DAT_input_output of {len(data)} bytes for data id "
                               f"{self.data_id} (expected {self.size})")
        vals = self.struct.unpack(data)
        if vals[0] != PduType.DAT_input_output or vals[2] != self.data_id:
            raise MalformedPdu(f"not a DAT_input_output of data id {self.data_id}")
        return vals[1], vals[3:]

