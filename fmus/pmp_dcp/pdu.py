"""DCP 1.0 PDUs over UDP_IPv4: ids, states, error codes and the byte layouts (docs/rig.md).

One UDP datagram is one PDU, little-endian, no padding, no length prefix. The layouts follow
DCP 1.0 section 4 (PDU definitions) as DCPLib, the reference implementation, lays them out.
`encode(kind, ...)` builds a PDU; `decode(data)` returns a namedtuple named after the PDU or
raises `PduError`, whose `code` is the DCP error a slave NACKs with (None: drop, no reply).
"""
import struct
from collections import namedtuple

# ---- PDU type ids (DCP 1.0 table 4) -------------------------------------------------------
STC_REGISTER, STC_DEREGISTER, STC_PREPARE, STC_CONFIGURE, STC_INITIALIZE = 0x01, 0x02, 0x03, 0x04, 0x05
STC_RUN, STC_DO_STEP, STC_SEND_OUTPUTS, STC_STOP, STC_RESET = 0x06, 0x07, 0x08, 0x09, 0x0A
CFG_TIME_RES, CFG_STEPS, CFG_INPUT, CFG_OUTPUT, CFG_CLEAR = 0x20, 0x21, 0x22, 0x23, 0x24
CFG_TARGET_NETWORK_INFORMATION, CFG_SOURCE_NETWORK_INFORMATION = 0x25, 0x26
CFG_PARAMETER, CFG_LOGGING, CFG_SCOPE = 0x27, 0x2A, 0x2B
INF_STATE, INF_ERROR, INF_LOG = 0x80, 0x81, 0x82
RSP_ACK, RSP_NACK, RSP_STATE_ACK, RSP_ERROR_ACK = 0xB0, 0xB1, 0xB2, 0xB3
NTF_STATE_CHANGED, NTF_LOG = 0xE0, 0xE1
DAT_INPUT_OUTPUT, DAT_PARAMETER = 0xF0, 0xF1

# ---- states (DCP 1.0 section 3.3) ---------------------------------------------------------
STATE_NAMES = ("ALIVE", "CONFIGURATION", "PREPARING", "PREPARED", "CONFIGURING", "CONFIGURED",
               "INITIALIZING", "INITIALIZED", "SENDING_I", "SYNCHRONIZING", "SYNCHRONIZED",
               "RUNNING", "COMPUTING", "COMPUTED", "SENDING_D", "STOPPING", "STOPPED",
               "ERROR_HANDLING", "ERROR_RESOLVED")
(ALIVE, CONFIGURATION, PREPARING, PREPARED, CONFIGURING, CONFIGURED, INITIALIZING, INITIALIZED,
 SENDING_I, SYNCHRONIZING, SYNCHRONIZED, RUNNING, COMPUTING, COMPUTED, SENDING_D, STOPPING,
 STOPPED, ERROR_HANDLING, ERROR_RESOLVED) = range(19)

# ---- op modes, scopes, data types, transport -----------------------------------------------
OP_HRT, OP_SRT, OP_NRT = 0, 1, 2
OP_MODE_NAMES = {OP_HRT: "HRT", OP_SRT: "SRT", OP_NRT: "NRT"}
SCOPE_INIT_RUN, SCOPE_INIT, SCOPE_RUN = 0, 1, 2
UINT32, INT32, FLOAT64, BINARY = 2, 6, 9, 11   # DCP data types (DCPLib's DcpDataType)
UDP_IPV4 = 0

# ---- error codes (DCP 1.0 table 33, as DCPLib uses them) ----------------------------------
ERRORS = {
    0x1001: "PROTOCOL_ERROR_GENERIC", 0x1002: "PROTOCOL_ERROR_HEARTBEAT_MISSED",
    0x1003: "PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE", 0x2001: "INVALID_LENGTH",
    0x2005: "INVALID_MAJOR_VERSION", 0x2006: "INVALID_MINOR_VERSION",
    0x2007: "INVALID_NETWORK_INFORMATION", 0x2008: "INVALID_OP_MODE", 0x2009: "INVALID_PAYLOAD",
    0x200A: "INVALID_SCOPE", 0x200B: "INVALID_SOURCE_DATA_TYPE", 0x200C: "INVALID_START_TIME",
    0x200D: "INVALID_STATE_ID", 0x200E: "INVALID_STEPS", 0x200F: "INVALID_TIME_RESOLUTION",
    0x2010: "INVALID_TRANSPORT_PROTOCOL", 0x2011: "INVALID_UUID", 0x2012: "INVALID_VALUE_REFERENCE",
    0x2013: "INVALID_SEQUENCE_ID", 0x3004: "INCOMPLETE_CONFIG_NW_INFO_INPUT",
    0x3005: "INCOMPLETE_CONFIG_NW_INFO_OUTPUT", 0x3007: "INCOMPLETE_CONFIG_SCOPE",
    0x3008: "INCOMPLETE_CONFIG_STEPS", 0x3009: "INCOMPLETE_CONFIG_TIME_RESOLUTION",
    0x300A: "INCOMPLETE_CONFIGURATION",
    0x4003: "NOT_SUPPORTED_VARIABLE_STEPS", 0x4005: "NOT_SUPPORTED_PDU",
}
E_NOT_ALLOWED, E_LENGTH, E_MAJOR, E_MINOR, E_NETWORK = 0x1003, 0x2001, 0x2005, 0x2006, 0x2007
E_OP_MODE, E_SCOPE, E_DATA_TYPE, E_START_TIME, E_STATE_ID = 0x2008, 0x200A, 0x200B, 0x200C, 0x200D
E_STEPS, E_TIME_RES, E_TRANSPORT, E_UUID, E_VR, E_SEQ = 0x200E, 0x200F, 0x2010, 0x2011, 0x2012, 0x2013
E_NW_INPUT, E_NW_OUTPUT, E_SCOPE_MISSING, E_STEPS_MISSING, E_TIME_RES_MISSING = (
    0x3004, 0x3005, 0x3007, 0x3008, 0x3009)
E_PAYLOAD, E_INCOMPLETE = 0x2009, 0x300A
E_UNSUPPORTED = 0x4005


def error_name(code):
    return f"0x{code:04X} {ERRORS.get(code, 'UNKNOWN_ERROR')}"


def state_name(state):
    return STATE_NAMES[state] if 0 <= state < len(STATE_NAMES) else f"state {state}"


# ---- layouts: type -> (name, struct after nothing, field names) ----------------------------
_STC = ("type", "seq", "receiver", "state_id")
_LAYOUTS = {
    STC_REGISTER: ("STC_register", "<BHBB16sBBB", _STC + ("uuid", "op_mode", "major", "minor")),
    STC_RUN: ("STC_run", "<BHBBq", _STC + ("start_time",)),
    STC_DO_STEP: ("STC_do_step", "<BHBBI", _STC + ("steps",)),
    CFG_TIME_RES: ("CFG_time_res", "<BHBII", ("type", "seq", "receiver", "numerator", "denominator")),
    CFG_STEPS: ("CFG_steps", "<BHBIH", ("type", "seq", "receiver", "steps", "data_id")),
    CFG_INPUT: ("CFG_input", "<BHBHHQB",
                ("type", "seq", "receiver", "data_id", "pos", "target_vr", "source_data_type")),
    CFG_OUTPUT: ("CFG_output", "<BHBHHQ", ("type", "seq", "receiver", "data_id", "pos", "source_vr")),
    CFG_CLEAR: ("CFG_clear", "<BHB", ("type", "seq", "receiver")),
    CFG_SCOPE: ("CFG_scope", "<BHBHB", ("type", "seq", "receiver", "data_id", "scope")),
    INF_STATE: ("INF_state", "<BHB", ("type", "seq", "receiver")),
    INF_ERROR: ("INF_error", "<BHB", ("type", "seq", "receiver")),
    RSP_ACK: ("RSP_ack", "<BHB", ("type", "resp_seq", "sender")),
    RSP_NACK: ("RSP_nack", "<BHBHH", ("type", "resp_seq", "sender", "exp_seq", "error_code")),
    RSP_STATE_ACK: ("RSP_state_ack", "<BHBB", ("type", "resp_seq", "sender", "state_id")),
    RSP_ERROR_ACK: ("RSP_error_ack", "<BHBH", ("type", "resp_seq", "sender", "error_code")),
    NTF_STATE_CHANGED: ("NTF_state_changed", "<BBB", ("type", "sender", "state_id")),
}
for _t, _n in ((STC_DEREGISTER, "STC_deregister"), (STC_PREPARE, "STC_prepare"),
               (STC_CONFIGURE, "STC_configure"), (STC_INITIALIZE, "STC_initialize"),
               (STC_SEND_OUTPUTS, "STC_send_outputs"), (STC_STOP, "STC_stop"), (STC_RESET, "STC_reset")):
    _LAYOUTS[_t] = (_n, "<BHBB", _STC)
for _t, _n in ((CFG_TARGET_NETWORK_INFORMATION, "CFG_target_network_information"),
               (CFG_SOURCE_NETWORK_INFORMATION, "CFG_source_network_information")):
    _LAYOUTS[_t] = (_n, "<BHBHBHI", ("type", "seq", "receiver", "data_id", "transport", "port", "ip"))

_KINDS = {}
for _t, (_n, _fmt, _fields) in _LAYOUTS.items():
    _KINDS[_t] = (_n, struct.Struct(_fmt), namedtuple(_n, _fields))
Dat = namedtuple("DAT_input_output", "type seq data_id payload")
_DAT_HEAD = struct.Struct("<BHH")
# CFG_parameter: type, seq, receiver, parameter_vr u64, source_data_type u8, then the value
# (DCPLib's DcpPduCfgParameter: the configuration from byte 13 to the end of the datagram)
CfgParameter = namedtuple("CFG_parameter", "type seq receiver parameter_vr source_data_type configuration")
_PARAM_HEAD = struct.Struct("<BHBQB")

NAMES = {t: k[0] for t, k in _KINDS.items()}
NAMES.update({DAT_INPUT_OUTPUT: "DAT_input_output", DAT_PARAMETER: "DAT_parameter",
              CFG_PARAMETER: "CFG_parameter", CFG_LOGGING: "CFG_logging", INF_LOG: "INF_log",
              NTF_LOG: "NTF_log"})
SIZES = {t: k[1].size for t, k in _KINDS.items()}
CONTROL = frozenset(t for t in NAMES if t < 0x90)  # STC, CFG and INF: one seq counter per slave


def pdu_name(type_id):
    return NAMES.get(type_id, f"unknown PDU type 0x{type_id:02X}")


class PduError(ValueError):
    """A datagram that is not a valid PDU. code: DCP error to NACK with (None: drop it);
    seq: the request's sequence id when it could be read."""

    def __init__(self, message, code=None, type_id=None, seq=None):
        super().__init__(message)
        self.code, self.type_id, self.seq = code, type_id, seq


def encode(type_id, *fields):
    """The bytes of one PDU from its fields after the type (in the layout's order)."""
    return _KINDS[type_id][1].pack(type_id, *fields)


def encode_parameter(seq, receiver, vr, data_type, configuration):
    """CFG_parameter setting parameter vr to `configuration` (the value's little-endian bytes)."""
    return _PARAM_HEAD.pack(CFG_PARAMETER, seq & 0xFFFF, receiver, vr, data_type) + bytes(configuration)


def encode_dat(seq, data_id, values):
    """DAT_input_output carrying float64 values in pos order."""
    return _DAT_HEAD.pack(DAT_INPUT_OUTPUT, seq & 0xFFFF, data_id) + struct.pack(f"<{len(values)}d", *values)


def dat_values(pdu):
    """The float64 values of a DAT_input_output payload (INVALID_PAYLOAD if not a multiple of 8)."""
    n, rest = divmod(len(pdu.payload), 8)
    if rest:
        raise PduError(f"DAT_input_output payload of {len(pdu.payload)} bytes is not float64 values",
                       0x2009, DAT_INPUT_OUTPUT, pdu.seq)
    return struct.unpack(f"<{n}d", pdu.payload)


def decode(data):
    """One PDU from a datagram: a namedtuple with the layout's fields, or PduError."""
    if not data:
        raise PduError("empty datagram")
    t = data[0]
    if t == DAT_INPUT_OUTPUT:
        if len(data) < 5:
            raise PduError(f"DAT_input_output of {len(data)} bytes (at least 5)", None, t)
        head = _DAT_HEAD.unpack_from(data)
        return Dat(t, head[1], head[2], bytes(data[5:]))
    kind = _KINDS.get(t)
    seq = struct.unpack_from("<H", data, 1)[0] if len(data) >= 3 and t in CONTROL else None
    if t == CFG_PARAMETER:
        if len(data) < _PARAM_HEAD.size:
            raise PduError(f"CFG_parameter of {len(data)} bytes (at least {_PARAM_HEAD.size})",
                           E_LENGTH if seq is not None and len(data) >= 4 else None, t, seq)
        return CfgParameter(*_PARAM_HEAD.unpack_from(data), bytes(data[_PARAM_HEAD.size:]))
    if kind is None:
        if t in NAMES:  # a DCP PDU this profile does not support: NACK it (DCPLib: 0x4005)
            raise PduError(f"{NAMES[t]} is not supported", E_UNSUPPORTED if seq is not None else None, t, seq)
        raise PduError(f"unknown PDU type 0x{t:02X}", None, t)
    name, st, tup = kind
    if len(data) != st.size:
        code = E_LENGTH if seq is not None and len(data) >= 4 else None
        raise PduError(f"{name} of {len(data)} bytes, expected {st.size}", code, t, seq)
    return tup._make(st.unpack(data))


def ip_to_int(host):
    """'127.0.0.1' -> 0x7F000001: the host-order integer CFG_*_network_information carries."""
    parts = [int(p) for p in host.split(".")]
    if len(parts) != 4 or not all(0 <= p < 256 for p in parts):
        raise ValueError(f"not an IPv4 address: {host!r}")
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | parts[3]


def int_to_ip(value):
    return ".".join(str((value >> s) & 0xFF) for s in (24, 16, 8, 0))


def uuid_bytes(text):
    """A textual UUID as the 16 bytes STC_register carries (textual byte order)."""
    raw = bytes.fromhex(text.replace("-", ""))
    if len(raw) != 16:
        raise ValueError(f"not a UUID: {text!r}")
    return raw


def uuid_text(raw):
    h = raw.hex()
    return f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:]}"
