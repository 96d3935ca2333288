"""The slave state machine without sockets: states, allowed PDUs, NACK codes, one master."""
import pytest

from fmus.pmp_dcp import PMP_RIG_UUID, Slave, rig_info
from fmus.pmp_dcp import pdu as P

MASTER, OTHER, PORT = ("127.0.0.1", 50001), ("127.0.0.1", 50002), 8080


class Lag:
    """y[k+1] = y[k] + 0.1 (u[k] - y[k]); records what the hooks saw."""

    def __init__(self):
        self.y, self.calls = 0.0, []

    def configure(self):
        self.y = 0.0
        self.calls.append("configure")

    def step(self, u):
        self.y += 0.1 * (u - self.y)
        return self.y

    def output(self):
        return self.y

    def safe(self, reason):
        self.calls.append(reason)


class Driver:
    def __init__(self, slave, addr=MASTER, seq=0):
        self.slave, self.addr, self.seq, self.dat_seq = slave, addr, seq, 0

    def send(self, type_id, *fields, seq=None):
        s = self.seq if seq is None else seq
        if seq is None:
            self.seq = (self.seq + 1) & 0xFFFF
        return [(P.decode(b), a) for b, a in self.slave.handle(P.encode(type_id, s, 1, *fields), self.addr)]

    def stc(self, type_id, *fields):
        return self.send(type_id, self.slave.state, *fields)

    def u(self, value):
        out = self.slave.handle(P.encode_dat(self.dat_seq, 1, (value,)), self.addr)
        self.dat_seq += 1
        return out


def register(d, op=P.OP_NRT, uuid=PMP_RIG_UUID, major=1, minor=0):
    return d.send(P.STC_REGISTER, P.ALIVE, P.uuid_bytes(uuid), op, major, minor)


def configure(d, dat_port=PORT):
    ip = P.ip_to_int("127.0.0.1")
    replies = []
    for args in ((P.CFG_TIME_RES, 1, 10000), (P.CFG_SCOPE, 1, 0), (P.CFG_SCOPE, 2, 0),
                 (P.CFG_INPUT, 1, 0, 2, P.FLOAT64), (P.CFG_OUTPUT, 2, 0, 1), (P.CFG_STEPS, 1, 2),
                 (P.CFG_SOURCE_NETWORK_INFORMATION, 1, 0, dat_port, ip),
                 (P.CFG_TARGET_NETWORK_INFORMATION, 2, 0, MASTER[1], ip)):
        replies += d.send(*args)
    return replies


def running(op=P.OP_NRT):
    model = Lag()
    slave = Slave(rig_info(PORT), model)
    d = Driver(slave)
    register(d, op)
    configure(d)
    for t in (P.STC_PREPARE, P.STC_CONFIGURE):
        d.stc(t)
    d.stc(P.STC_RUN, 0)
    d.stc(P.STC_RUN, 0)
    assert slave.state == P.RUNNING
    return slave, d, model


def kinds(replies):
    return [(m.type, getattr(m, "state_id", None)) for m, a in replies]


def test_register_acks_then_notifies():
    slave = Slave(rig_info(PORT), Lag())
    replies = register(Driver(slave))
    assert kinds(replies) == [(P.RSP_ACK, None), (P.NTF_STATE_CHANGED, P.CONFIGURATION)]
    assert replies[0][0].sender == 1 and replies[1][1] == MASTER


def test_nrt_lifecycle_matches_the_lag():
    slave, d, model = running()
    ys, y = [], 0.0
    for k in range(5):
        d.u(0.5 * k)
        r1 = d.stc(P.STC_DO_STEP, 1)
        assert kinds(r1) == [(P.RSP_ACK, None), (P.NTF_STATE_CHANGED, P.COMPUTING), (P.NTF_STATE_CHANGED, P.COMPUTED)]
        r2 = d.stc(P.STC_SEND_OUTPUTS)
        assert [m.type for m, a in r2] == [P.RSP_ACK, P.NTF_STATE_CHANGED, P.DAT_INPUT_OUTPUT, P.NTF_STATE_CHANGED]
        dat = r2[2][0]
        assert dat.seq == k and dat.data_id == 2 and r2[2][1] == MASTER
        ys.append(P.dat_values(dat)[0])
        y = y + 0.1 * (0.5 * k - y)
        assert ys[-1] == y
    assert slave.state == P.RUNNING
    r = d.stc(P.STC_STOP)
    assert kinds(r)[-1] == (P.NTF_STATE_CHANGED, P.STOPPED) and "STC_stop" in model.calls
    r = d.stc(P.STC_DEREGISTER)
    assert kinds(r)[-1] == (P.NTF_STATE_CHANGED, P.ALIVE) and slave.master is None


def nack_code(replies):
    (msg, addr), = replies
    assert msg.type == P.RSP_NACK
    return msg.error_code, msg.exp_seq


def test_sequence_gap_is_nacked_and_changes_nothing():
    slave, d, model = running()
    code, exp = nack_code(d.send(P.STC_DO_STEP, P.RUNNING, 1, seq=(d.seq + 5) & 0xFFFF))
    assert (code, exp) == (P.E_SEQ, d.seq) and slave.state == P.RUNNING
    assert kinds(d.stc(P.STC_DO_STEP, 1))[-1] == (P.NTF_STATE_CHANGED, P.COMPUTED)


def test_state_errors():
    slave, d, model = running()
    assert nack_code(d.send(P.STC_DO_STEP, P.CONFIGURED, 1))[0] == P.E_STATE_ID
    assert nack_code(d.send(P.STC_PREPARE, P.RUNNING))[0] == P.E_NOT_ALLOWED
    assert nack_code(d.send(P.CFG_TIME_RES, 1, 10000))[0] == P.E_NOT_ALLOWED
    assert nack_code(d.send(P.STC_DO_STEP, P.RUNNING, 0))[0] == P.E_STEPS
    assert slave.state == P.RUNNING


def test_do_step_outside_nrt():
    slave, d, model = running(P.OP_SRT)
    assert nack_code(d.stc(P.STC_DO_STEP, 1))[0] == P.E_UNSUPPORTED


@pytest.mark.parametrize("kwargs,code", [({"uuid": "2f7c1e0a-5b3d-4c8e-9a61-d0c4b2e8f513"}, P.E_UUID),
                                         ({"op": P.OP_HRT}, P.E_OP_MODE), ({"major": 2}, P.E_MAJOR),
                                         ({"minor": 1}, P.E_MINOR)])
def test_register_refused(kwargs, code):
    slave = Slave(rig_info(PORT), Lag())
    assert nack_code(register(Driver(slave), **kwargs))[0] == code
    assert slave.state == P.ALIVE


def test_prepare_needs_the_whole_configuration():
    slave = Slave(rig_info(PORT), Lag())
    d = Driver(slave)
    register(d)
    d.send(P.CFG_INPUT, 1, 0, 2, P.FLOAT64)
    assert nack_code(d.stc(P.STC_PREPARE))[0] == P.E_NW_INPUT
    assert nack_code(d.send(P.CFG_SOURCE_NETWORK_INFORMATION, 1, 0, 9999, 0x7F000001))[0] == P.E_NETWORK
    d.send(P.CFG_SOURCE_NETWORK_INFORMATION, 1, 0, PORT, 0x7F000001)
    assert nack_code(d.stc(P.STC_PREPARE))[0] == P.E_SCOPE_MISSING
    assert nack_code(d.send(P.CFG_INPUT, 1, 0, 7, P.FLOAT64))[0] == P.E_VR
    assert nack_code(d.send(P.CFG_INPUT, 1, 0, 2, 8))[0] == P.E_DATA_TYPE
    assert nack_code(d.send(P.CFG_TIME_RES, 1, 1000))[0] == P.E_TIME_RES


def test_one_master_at_a_time():
    slave, d, model = running()
    other = Driver(slave, OTHER)
    (msg, addr), = register(other)
    assert msg.type == P.RSP_NACK and msg.error_code == P.E_NOT_ALLOWED and addr == OTHER
    assert other.stc(P.STC_STOP) == [] and slave.state == P.RUNNING   # ignored, counted
    assert slave.counters.dropped["foreign master"] == 1
    assert kinds(d.stc(P.STC_DO_STEP, 1))[-1] == (P.NTF_STATE_CHANGED, P.COMPUTED)


def test_malformed_control_pdu_is_nacked_garbage_dropped():
    slave, d, model = running()
    seq = d.seq
    bad = P.encode(P.STC_DO_STEP, seq, 1, P.RUNNING, 1)[:-1]
    (msg, addr), = [(P.decode(b), a) for b, a in slave.handle(bad, MASTER)]
    assert msg.type == P.RSP_NACK and msg.error_code == P.E_LENGTH and msg.resp_seq == seq
    d.seq += 1  # DCPLib counts the seq of a PDU it NACKs for its length
    assert slave.handle(b"\x99garbage", MASTER) == [] and slave.handle(b"", MASTER) == []
    assert slave.handle(P.encode_dat(0, 1, (1.0, 2.0)), MASTER) == []   # wrong DAT length
    assert slave.counters.total_dropped() == 3
    assert kinds(d.stc(P.STC_DO_STEP, 1))[-1] == (P.NTF_STATE_CHANGED, P.COMPUTED)


def test_deregister_forgets_the_configuration():
    slave, d, model = running()
    d.stc(P.STC_STOP)
    d.stc(P.STC_DEREGISTER)
    d2 = Driver(slave, OTHER, seq=100)
    register(d2)
    assert slave.outputs == {} and slave.target_net == {} and slave.master == OTHER
    d2.send(P.CFG_OUTPUT, 2, 0, 1)   # no target network information this time: not kept from before
    assert nack_code(d2.stc(P.STC_PREPARE))[0] == P.E_NW_OUTPUT


def test_fault_goes_to_error_resolved_with_safe_output():
    slave, d, model = running()
    replies = [(P.decode(b), a) for b, a in slave.fault("watchdog")]
    assert kinds(replies) == [(P.NTF_STATE_CHANGED, P.ERROR_HANDLING), (P.NTF_STATE_CHANGED, P.ERROR_RESOLVED)]
    assert model.calls[-1] == "watchdog" and slave.state == P.ERROR_RESOLVED
    assert kinds(d.stc(P.STC_DEREGISTER))[-1] == (P.NTF_STATE_CHANGED, P.ALIVE)


@pytest.mark.parametrize("type_id", [P.RSP_ACK, P.RSP_NACK, P.RSP_STATE_ACK, P.RSP_ERROR_ACK, P.NTF_STATE_CHANGED])
def test_a_masters_pdu_sent_to_the_slave_is_dropped(type_id):
    raw = bytes([type_id]) + bytes(P.SIZES[type_id] - 1)   # well formed, but a slave's own kind
    fresh = Slave(rig_info(PORT), Lag())
    assert fresh.handle(raw, OTHER) == [] and fresh.state == P.ALIVE
    slave, d, model = running()
    assert slave.handle(raw, MASTER) == [] and slave.state == P.RUNNING
    assert slave.counters.dropped == {f"{P.pdu_name(type_id)} sent to the slave": 1}
    assert kinds(d.stc(P.STC_DO_STEP, 1))[-1] == (P.NTF_STATE_CHANGED, P.COMPUTED)


def test_cfg_parameter_of_the_target_profile():
    """CFG_parameter: only the vrs the info declares, in their data type; binary chunks add up,
    a scalar's last value counts; the model's check() answers STC_prepare."""
    model = Lag()
    info = rig_info(PORT)
    info.parameters, info.block_vr = {100: P.FLOAT64, 91: P.BINARY}, 10
    slave = Slave(info, model)
    d = Driver(slave)
    register(d, P.OP_SRT)

    def param(vr, kind, raw):
        s = d.seq
        d.seq += 1
        return [(P.decode(b), a) for b, a in slave.handle(P.encode_parameter(s, 1, vr, kind, raw), d.addr)]

    assert nack_code(param(7, P.FLOAT64, b"\0" * 8))[0] == P.E_VR
    assert nack_code(param(100, P.INT32, b"\0" * 4))[0] == P.E_DATA_TYPE
    assert kinds(param(100, P.FLOAT64, b"\1" * 8)) == [(P.RSP_ACK, None)]
    param(100, P.FLOAT64, b"\2" * 8)
    param(91, P.BINARY, b"a")
    param(91, P.BINARY, b"b")
    assert slave.parameters == {100: [b"\2" * 8], 91: [b"a", b"b"]}
    # the block output: steps > 1 allowed for it, y's must stay 1
    assert kinds(d.send(P.CFG_OUTPUT, 3, 0, 10)) == [(P.RSP_ACK, None)]
    assert nack_code(d.send(P.CFG_OUTPUT, 4, 0, 11))[0] == P.E_VR
    d.send(P.CFG_STEPS, 10, 3)
    d.send(P.CFG_SCOPE, 3, 2)
    d.send(P.CFG_TARGET_NETWORK_INFORMATION, 3, 0, MASTER[1], 0x7F000001)
    model.check = lambda: P.E_PAYLOAD
    assert nack_code(d.stc(P.STC_PREPARE))[0] == P.E_PAYLOAD
    model.check = lambda: 0
    assert kinds(d.stc(P.STC_PREPARE))[-1] == (P.NTF_STATE_CHANGED, P.PREPARED)
