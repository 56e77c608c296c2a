"""The DCP slave state machine: which control PDU is allowed in which state,
and where it leads."""
from bench.hil.dcp.constants import Error, PduType, State

__all__ = ["TRANSITIONS", "AUTOMATIC", "DATA_STATES", "check_transition"]

S = State  # noqa: E741 (short names in the tables below)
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

