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
CFG_scope                  0x2B   seq, rcv, u16 data_id, u8 scope         (7)
INF_state                  0x80   seq, rcv                                (4)
INF_error                  0x81   seq, rcv                                (4)
RSP_ack                    0xB0   u16 resp_seq_id, u8 sender              (4)
RSP_nack                   0xB1   u16 resp_seq_id, u8 sender, u16 exp_seq_id,
                                  u16 error_code                          (8)
RSP_state_ack              0xB2   u16 resp_seq_id, u8 sender, u8 state_id (5)
RSP_error_ack              0xB3   u16 resp_seq_id, u8 sender, u16 error   (6)
NTF_state_changed          0xE0   u8 sender, u8 state_id                  (3)
DAT_input_output           0xF0   u16 pdu_seq_id, u16 data_id, payload    (5 + n)
=========================  =====  =================================================

The ip of the network information is the address as a u32 written
little-endian (127.0.0.1 = bytes 01 00 00 7F), as the reference
implementation does.  ``STC_run``'s start_time is UNIX time in seconds, 0 =
"now" (on reception).  Not supported (RSP_nack NOT_SUPPORTED_PDU, as DCPLib
answers a soft-real-time slave without logging): STC_do_step,
CFG_tunable_parameter, CFG_param_network_information, CFG_logging, INF_log;
DAT_parameter is dropped.

The package, one concept per module:

- :mod:`~bench.hil.dcp.constants`: type ids, states, data types, scopes,
  the full error table;
- :mod:`~bench.hil.dcp.pdu`: layouts, encode/decode, the DAT codec;
- :mod:`~bench.hil.dcp.description`: the slave description XML;
- :mod:`~bench.hil.dcp.states`: the state machine and
  :class:`SlaveProtocol`, the checks DCPLib's slave makes on every PDU, in
  its order (the module docstring lists them);
- :mod:`~bench.hil.dcp.link`: the UDP socket and the seeded fault injector.

Slave states (the intermediate states are left by the slave itself when its
work is done, each change is announced with NTF_state_changed)::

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
    heartbeat missed (if declared), failed FMU call --> ERROR_HANDLING
        -> ERROR_RESOLVED (fail-safe applied; INF_error: the error code)
    ERROR_RESOLVED --STC_reset--> CONFIGURATION, --STC_deregister--> ALIVE

Operating mode: soft real time (SRT): the slave steps on its own clock and
a missed deadline is counted, not fatal.

How the bench uses it (bench.hil.plant_slave / bench.hil.controller_master;
a user's guide for other DCP tools: docs/HIL.md):

- one UDP socket per side carries control and data PDUs; the master
  registers with the slave's control address, configures the slave's output
  data id to its own address (CFG_target_network_information) and sends its
  commands to the slave's port (CFG_source_network_information names it);
  one master per slave at a time;
- STC_register carries the slave description's uuid, which is the FMU's
  GUID: a master with the description of another FMU (or of an older build)
  is refused with RSP_nack INVALID_UUID;
- the bench's master: data id 1 master -> slave, the command (u, float64);
  data id 2 slave -> master, the plant outputs (x, v, p1, p2, F, float64);
  CFG_scope Initialization_Run_NonRealTime, CFG_steps 1 for both,
  CFG_time_res 1/rate; the plant's parameters in CFG_parameter before
  STC_prepare;
- each side numbers its DAT_input_output per data id from 0 (the slave's
  initial-outputs sample is id 0, its running samples go on from 1);
  receivers unwrap the u16 ids and count duplicates, reordered, late and
  lost PDUs;
- control sequence ids go up by one from STC_register's; after the ACK of
  CFG_clear or STC_reset they restart at the register's id + 1 (DCPLib);
  the master retransmits an unanswered control PDU (5 times, 0.2 s apart)
  and takes INVALID_SEQUENCE_ID with the next id as "already done", and
  sends INF_state as heartbeat.
"""
from bench.hil.dcp.constants import (
                                     MAJOR_VERSION,
                                     MASTER_ID,
                                     MINOR_VERSION,
                                     DataType,
                                     Error,
                                     OpMode,
                                     PduType,
                                     Scope,
                                     State,
                                     UDP_IPv4,
                                     error_name,
)
from bench.hil.dcp.description import (
                                     FMI_TO_DCP,
                                     SlaveDescription,
                                     SlaveVariable,
                                     description_from_model,
                                     fmu_uuid,
                                     parse_slave_description,
                                     slave_description_xml,
)
from bench.hil.dcp.link import FaultInjector, Link, parse_hostport
from bench.hil.dcp.pdu import (
                                     LAYOUTS,
                                     TYPE_CODES,
                                     DataCodec,
                                     MalformedPdu,
                                     Pdu,
                                     decode,
                                     decode_value,
                                     encode,
                                     encode_value,
                                     ip_to_u32,
                                     u32_to_ip,
)
from bench.hil.dcp.states import (
                                     ALLOWED,
                                     AUTOMATIC,
                                     CAST_ALLOWED,
                                     DATA_STATES,
                                     MAX_START_DELAY,
                                     TRANSITIONS,
                                     Configuration,
                                     SlaveProtocol,
                                     Verdict,
                                     cast_allowed,
                                     check_transition,
)

__all__ = ["MAJOR_VERSION", "MASTER_ID", "MINOR_VERSION", "UDP_IPv4", "DataType", "Error", "OpMode",
           "PduType", "Scope", "State", "error_name", "LAYOUTS", "TYPE_CODES", "DataCodec", "MalformedPdu", "Pdu",
           "decode", "decode_value", "encode", "encode_value", "ip_to_u32", "u32_to_ip",
           "FMI_TO_DCP", "SlaveDescription", "SlaveVariable", "description_from_model", "fmu_uuid",
           "parse_slave_description", "slave_description_xml", "ALLOWED", "AUTOMATIC",
           "CAST_ALLOWED", "DATA_STATES", "MAX_START_DELAY", "TRANSITIONS", "Configuration", "SlaveProtocol", "Verdict",
           "cast_allowed", "check_transition", "FaultInjector", "Link", "parse_hostport"]
