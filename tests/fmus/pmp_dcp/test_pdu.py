"""The DCP codec against the byte layouts of DCP 1.0 as DCPLib lays them out (docs/rig.md)."""
import struct

import pytest

from fmus.pmp_dcp import pdu as P

UUID = "2f7c1e0a-5b3d-4c8e-9a61-d0c4b2e8f513"

# (type, fields after the type, the exact bytes)
CASES = [
    (P.STC_REGISTER, (0x0102, 1, P.ALIVE, P.uuid_bytes(UUID), P.OP_NRT, 1, 0),
     bytes([0x01, 0x02, 0x01, 0x01, 0x00]) + bytes.fromhex(UUID.replace("-", "")) + bytes([2, 1, 0])),
    (P.STC_DEREGISTER, (7, 1, P.STOPPED), bytes([0x02, 7, 0, 1, 16])),
    (P.STC_PREPARE, (7, 1, P.CONFIGURATION), bytes([0x03, 7, 0, 1, 1])),
    (P.STC_CONFIGURE, (7, 1, P.PREPARED), bytes([0x04, 7, 0, 1, 3])),
    (P.STC_INITIALIZE, (7, 1, P.CONFIGURED), bytes([0x05, 7, 0, 1, 5])),
    (P.STC_RUN, (9, 1, P.CONFIGURED, 0x0102030405060708), bytes([0x06, 9, 0, 1, 5, 8, 7, 6, 5, 4, 3, 2, 1])),
    (P.STC_DO_STEP, (9, 1, P.RUNNING, 3), bytes([0x07, 9, 0, 1, 11, 3, 0, 0, 0])),
    (P.STC_SEND_OUTPUTS, (9, 1, P.COMPUTED), bytes([0x08, 9, 0, 1, 13])),
    (P.STC_STOP, (9, 1, P.RUNNING), bytes([0x09, 9, 0, 1, 11])),
    (P.STC_RESET, (9, 1, P.STOPPED), bytes([0x0A, 9, 0, 1, 16])),
    (P.CFG_TIME_RES, (1, 1, 1, 10000), bytes([0x20, 1, 0, 1, 1, 0, 0, 0, 0x10, 0x27, 0, 0])),
    (P.CFG_STEPS, (2, 1, 1, 2), bytes([0x21, 2, 0, 1, 1, 0, 0, 0, 2, 0])),
    (P.CFG_INPUT, (3, 1, 1, 0, 2, P.FLOAT64), bytes([0x22, 3, 0, 1, 1, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0, 9])),
    (P.CFG_OUTPUT, (4, 1, 2, 0, 1), bytes([0x23, 4, 0, 1, 2, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0])),
    (P.CFG_TARGET_NETWORK_INFORMATION, (5, 1, 2, P.UDP_IPV4, 8081, P.ip_to_int("127.0.0.1")),
     bytes([0x25, 5, 0, 1, 2, 0, 0, 0x91, 0x1F, 0x01, 0x00, 0x00, 0x7F])),
    (P.CFG_SOURCE_NETWORK_INFORMATION, (6, 1, 1, P.UDP_IPV4, 8080, P.ip_to_int("127.0.0.1")),
     bytes([0x26, 6, 0, 1, 1, 0, 0, 0x90, 0x1F, 0x01, 0x00, 0x00, 0x7F])),
    (P.CFG_SCOPE, (7, 1, 2, P.SCOPE_RUN), bytes([0x2B, 7, 0, 1, 2, 0, 2])),
    (P.CFG_CLEAR, (8, 1), bytes([0x24, 8, 0, 1])),
    (P.INF_STATE, (8, 1), bytes([0x80, 8, 0, 1])),
    (P.RSP_ACK, (0x0304, 1), bytes([0xB0, 4, 3, 1])),
    (P.RSP_NACK, (5, 1, 4, 0x2013), bytes([0xB1, 5, 0, 1, 4, 0, 0x13, 0x20])),
    (P.RSP_STATE_ACK, (5, 1, P.RUNNING), bytes([0xB2, 5, 0, 1, 11])),
    (P.NTF_STATE_CHANGED, (1, P.COMPUTED), bytes([0xE0, 1, 13])),
]


@pytest.mark.parametrize("type_id,fields,raw", CASES, ids=[P.pdu_name(c[0]) for c in CASES])
def test_layouts(type_id, fields, raw):
    assert P.encode(type_id, *fields) == raw
    msg = P.decode(raw)
    assert tuple(msg) == (type_id,) + fields
    assert len(raw) == P.SIZES[type_id]


def test_readme_sizes():
    want = {P.STC_REGISTER: 24, P.STC_DEREGISTER: 5, P.STC_RUN: 13, P.STC_DO_STEP: 9,
            P.CFG_TIME_RES: 12, P.CFG_STEPS: 10, P.CFG_INPUT: 17, P.CFG_OUTPUT: 16,
            P.CFG_TARGET_NETWORK_INFORMATION: 13, P.CFG_SOURCE_NETWORK_INFORMATION: 13,
            P.CFG_SCOPE: 7, P.RSP_ACK: 4, P.RSP_NACK: 8, P.NTF_STATE_CHANGED: 3}
    assert {t: P.SIZES[t] for t in want} == want


def test_dat_input_output():
    raw = P.encode_dat(0x10001, 2, (9.989999999999998,))
    assert raw[:5] == bytes([0xF0, 1, 0, 2, 0]) and len(raw) == 13
    assert raw[5:] == struct.pack("<d", 9.989999999999998)
    msg = P.decode(raw)
    assert (msg.seq, msg.data_id) == (1, 2) and P.dat_values(msg) == (9.989999999999998,)


def test_ip_is_a_host_order_integer():
    assert P.ip_to_int("127.0.0.1") == 0x7F000001
    assert P.int_to_ip(0x7F000001) == "127.0.0.1"
    with pytest.raises(ValueError):
        P.ip_to_int("127.0.0")
    assert P.uuid_text(P.uuid_bytes(UUID)) == UUID


@pytest.mark.parametrize("raw,code,seq", [
    (b"", None, None),                                  # nothing to answer
    (bytes([0x55, 1, 0, 1]), None, None),               # unknown type: dropped
    (bytes([0x07, 4, 0, 1, 11, 1, 0]), P.E_LENGTH, 4),  # truncated STC_do_step: NACK 0x2001
    (bytes([0x03, 4, 0, 1, 1, 0]), P.E_LENGTH, 4),      # STC_prepare one byte long
    (bytes([0x07, 4]), None, None),                     # too short to read a seq
    (bytes([0xF0, 1, 0]), None, None),                  # DAT without data_id
    (bytes([0x27, 4, 0, 1, 0, 0]), P.E_LENGTH, 4),      # CFG_parameter shorter than its 13 bytes
    (bytes([0x2A, 4, 0, 1, 0, 0]), P.E_UNSUPPORTED, 4), # CFG_logging: not in this profile
])
def test_malformed(raw, code, seq):
    with pytest.raises(P.PduError) as info:
        P.decode(raw)
    assert (info.value.code, info.value.seq) == (code, seq)


def test_dat_payload_not_float64():
    msg = P.decode(bytes([0xF0, 0, 0, 1, 0]) + b"\x00" * 7)
    with pytest.raises(P.PduError) as info:
        P.dat_values(msg)
    assert info.value.code == 0x2009


def test_cfg_parameter_round_trip():
    raw = P.encode_parameter(7, 1, 105, P.FLOAT64, b"\x00" * 7 + b"\x40")
    assert len(raw) == 13 + 8 and raw[:4] == bytes([0x27, 7, 0, 1])
    msg = P.decode(raw)
    assert (msg.seq, msg.receiver, msg.parameter_vr, msg.source_data_type) == (7, 1, 105, P.FLOAT64)
    assert msg.configuration == b"\x00" * 7 + b"\x40"
