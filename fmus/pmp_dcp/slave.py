"""The DCP 1.0 slave state machine for one Float64 input and one Float64 output (docs/rig.md).

Pure protocol, no sockets: `Slave.handle(data, addr)` takes one datagram and returns the datagrams
to send as (bytes, address) pairs, calling the model hooks on the way. The checks and their order
follow DCP 1.0 as DCPLib's slave applies them (`checkForError`): type, receiver, sequence id
(control PDUs: last + 1, else NACK 0x2013), op mode support, length, the PDU allowed in the state
(else 0x1003), the state_id the master believes (else 0x200D), then each PDU's own semantics.
Every accepted request is acked before its state notifications (DCP 1.0 section 3.4).

The model hooks (an object): `configure()` resets the model at STC_configure; `step(u)` holds u
over one sample and returns y after it; `output()` is y now; `safe(reason)` drives the output to
its safe value (STC_stop, STC_deregister, a fault); optional `check()` gives the DCP error code
of a configuration the model cannot run (0: fine), asked at STC_prepare after the slave's own.
"""
import time

from . import pdu as P

# PDUs allowed per state (DCP 1.0 table 15; DCPLib's stateChangePossible). DAT outside these: dropped.
_INF = {P.INF_STATE, P.INF_ERROR}
_DAT = {P.DAT_INPUT_OUTPUT}
_CFG = {P.CFG_TIME_RES, P.CFG_STEPS, P.CFG_INPUT, P.CFG_OUTPUT, P.CFG_CLEAR, P.CFG_SCOPE,
        P.CFG_TARGET_NETWORK_INFORMATION, P.CFG_SOURCE_NETWORK_INFORMATION, P.CFG_PARAMETER}
ALLOWED = {
    P.ALIVE: {P.STC_REGISTER, P.INF_STATE},
    P.CONFIGURATION: {P.STC_DEREGISTER, P.STC_PREPARE} | _CFG | _INF,
    P.PREPARING: {P.STC_STOP} | _INF,
    P.PREPARED: {P.STC_CONFIGURE, P.STC_STOP} | _INF,
    P.CONFIGURING: {P.STC_STOP} | _INF,
    P.CONFIGURED: {P.STC_INITIALIZE, P.STC_RUN, P.STC_STOP} | _INF | _DAT,
    P.INITIALIZING: {P.STC_STOP} | _INF | _DAT,
    P.INITIALIZED: {P.STC_SEND_OUTPUTS, P.STC_STOP} | _INF | _DAT,
    P.SENDING_I: {P.STC_STOP} | _INF | _DAT,
    P.SYNCHRONIZING: {P.STC_DO_STEP, P.STC_STOP} | _INF | _DAT,
    P.SYNCHRONIZED: {P.STC_RUN, P.STC_DO_STEP, P.STC_STOP} | _INF | _DAT,
    P.RUNNING: {P.STC_DO_STEP, P.STC_STOP} | _INF | _DAT,
    P.COMPUTING: {P.STC_STOP} | _INF | _DAT,
    P.COMPUTED: {P.STC_SEND_OUTPUTS, P.STC_STOP} | _INF | _DAT,
    P.SENDING_D: {P.STC_STOP} | _INF | _DAT,
    P.STOPPING: _INF | _DAT,
    P.STOPPED: {P.STC_DEREGISTER, P.STC_RESET} | _INF | _DAT,
    P.ERROR_HANDLING: _INF | _DAT,
    P.ERROR_RESOLVED: {P.STC_RESET, P.STC_DEREGISTER} | _INF | _DAT,
}
_STC_WITH_STATE = {P.STC_REGISTER, P.STC_DEREGISTER, P.STC_PREPARE, P.STC_CONFIGURE,
                   P.STC_INITIALIZE, P.STC_RUN, P.STC_DO_STEP, P.STC_SEND_OUTPUTS, P.STC_STOP,
                   P.STC_RESET}


class SlaveInfo:
    """What the slave description declares: uuid, value references, resolution, op modes, ports;
    and the target profile's extension (docs/rig.md, "Target mode"): parameters {vr: DCP data
    type} that CFG_parameter may set, and block_vr, an output of blocks of up to max_block samples
    (CFG_steps of its data id = the samples per block)."""

    def __init__(self, uuid, port, u_vr=2, y_vr=1, resolution=(1, 10000),
                 op_modes=(P.OP_NRT, P.OP_SRT), max_steps=1000000, parameters=None,
                 block_vr=None, max_block=1000):
        self.uuid, self.uuid_raw = uuid, P.uuid_bytes(uuid)
        self.port, self.u_vr, self.y_vr = port, u_vr, y_vr
        self.resolution, self.op_modes, self.max_steps = tuple(resolution), tuple(op_modes), max_steps
        self.parameters, self.block_vr, self.max_block = dict(parameters or {}), block_vr, max_block


class Counters:
    """What the slave dropped or refused, by kind (docs/rig.md: fault handling)."""

    def __init__(self):
        self.dropped = {}
        self.nacked = {}
        self.dat_gaps = 0

    def drop(self, why):
        self.dropped[why] = self.dropped.get(why, 0) + 1

    def total_dropped(self):
        return sum(self.dropped.values())


class Slave:
    def __init__(self, info, model):
        self.info, self.model = info, model
        self.counters = Counters()
        self.state = P.ALIVE
        self.master = None          # address STC_register came from (NTFs go there)
        self.orphaned = False       # the watchdog gave up on the master (set by the server)
        self.dcp_id = 0
        self.op_mode = None
        self.u = 0.0
        self.seq = self.register_seq = 0
        self.last_rx = time.monotonic()
        self._clear_config()

    # ---- per-registration configuration (reset on register, CFG_clear, STC_reset, deregister)
    def _clear_config(self):
        self.inputs, self.outputs = {}, {}      # data_id -> vr
        self.scopes, self.steps = {}, {}        # data_id -> scope / steps
        self.source_net, self.target_net = {}, {}  # data_id -> (ip, port)
        self.dat_out_seq = {}
        self.dat_in_seq = {}
        self.parameters = {}                    # vr -> [configuration bytes] (binary: each chunk)
        self.exit_point = P.RUNNING

    # ---- outgoing ---------------------------------------------------------------------------
    def _ntf(self, out, state):
        self.state = state
        if self.master is not None:
            out.append((P.encode(P.NTF_STATE_CHANGED, self.dcp_id, state), self.master))

    def _nack(self, out, addr, seq, code, receiver=None):
        self.counters.nacked[code] = self.counters.nacked.get(code, 0) + 1
        exp = (self.seq + 1) & 0xFFFF if self.state != P.ALIVE else (seq + 1) & 0xFFFF
        sender = self.dcp_id if receiver is None else receiver
        out.append((P.encode(P.RSP_NACK, seq, sender, exp, code), addr))
        return out

    def send_outputs(self, out, scope_ok):
        y = self.model.output()
        for data_id, vr in self.outputs.items():
            if vr == self.info.y_vr and data_id in self.target_net and scope_ok(self.scopes.get(data_id)):
                seq = self.dat_out_seq.get(data_id, 0)
                self.dat_out_seq[data_id] = (seq + 1) & 0xFFFF
                out.append((P.encode_dat(seq, data_id, (y,)), self.target_net[data_id]))

    # ---- incoming ---------------------------------------------------------------------------
    def handle(self, data, addr):
        """One datagram from addr -> list of (bytes, addr) to send."""
        out = []
        try:
            msg = P.decode(data)
        except P.PduError as exc:
            return self._malformed(out, exc, addr)
        t = msg.type
        if t == P.DAT_INPUT_OUTPUT:
            return self._dat(out, msg, addr)
        if t not in P.CONTROL:  # a master's PDU only (RSP_*, NTF_*): it has no seq to NACK
            self.counters.drop(f"{P.pdu_name(t)} sent to the slave")
            return out
        if t == P.STC_REGISTER and self.orphaned and addr != self.master:
            # the master the watchdog gave up on (silent while running): the next one is taken
            # at once, not after release_ms (it would have been NACKed 0x1003 until then)
            out += self.release()
        if self.state != P.ALIVE and addr != self.master:
            # one master at a time: a second registration is refused, anything else ignored
            if t == P.STC_REGISTER:
                return self._nack(out, addr, msg.seq, P.E_NOT_ALLOWED, msg.receiver)
            self.counters.drop("foreign master")
            return out
        self.last_rx = time.monotonic()
        self.orphaned = False  # its master speaks again (or a new one registers)
        if self.state != P.ALIVE and msg.receiver != self.dcp_id:
            self.counters.drop("wrong receiver")
            return out
        if self.state != P.ALIVE:
            if msg.seq != (self.seq + 1) & 0xFFFF:
                return self._nack(out, addr, msg.seq, P.E_SEQ)
            self.seq = msg.seq
        error = self._check(msg)
        if error:
            return self._nack(out, addr, msg.seq, error, msg.receiver if t == P.STC_REGISTER else None)
        if t == P.INF_STATE:
            out.append((P.encode(P.RSP_STATE_ACK, msg.seq, self.dcp_id or msg.receiver, self.state), addr))
            return out
        if t == P.INF_ERROR:
            out.append((P.encode(P.RSP_ERROR_ACK, msg.seq, self.dcp_id or msg.receiver, 0), addr))
            return out
        out.append((P.encode(P.RSP_ACK, msg.seq, msg.receiver if t == P.STC_REGISTER else self.dcp_id), addr))
        self._act(out, msg, addr)
        return out

    def _malformed(self, out, exc, addr):
        if exc.code is None or exc.seq is None or (self.state != P.ALIVE and addr != self.master):
            self.counters.drop("empty datagram" if exc.type_id is None else f"malformed {P.pdu_name(exc.type_id)}")
            return out
        if self.state != P.ALIVE:
            if exc.seq != (self.seq + 1) & 0xFFFF:
                return self._nack(out, addr, exc.seq, P.E_SEQ)
            self.seq = exc.seq
            self.last_rx = time.monotonic()
        return self._nack(out, addr, exc.seq, exc.code, None if self.state != P.ALIVE else 0)

    def _dat(self, out, msg, addr):
        if P.DAT_INPUT_OUTPUT not in ALLOWED[self.state] or addr != self.master:
            self.counters.drop("DAT not allowed in state")
            return out
        if msg.data_id not in self.inputs:
            self.counters.drop("DAT unknown data_id")
            return out
        if len(msg.payload) != 8:
            self.counters.drop("DAT wrong length")
            return out
        last = self.dat_in_seq.get(msg.data_id)
        if last is not None and msg.seq != (last + 1) & 0xFFFF:
            self.counters.dat_gaps += 1
        self.dat_in_seq[msg.data_id] = msg.seq
        self.u = P.dat_values(msg)[0]
        self.last_rx = time.monotonic()
        return out

    def _check(self, msg):
        """The DCP error code for msg in the present state, or 0."""
        t, info = msg.type, self.info
        if t == P.STC_DO_STEP and self.op_mode != P.OP_NRT:
            return P.E_UNSUPPORTED
        if t not in ALLOWED[self.state]:
            return P.E_NOT_ALLOWED
        if t in _STC_WITH_STATE and msg.state_id != self.state:
            return P.E_STATE_ID
        if t == P.STC_REGISTER:
            if msg.uuid != info.uuid_raw:
                return P.E_UUID
            if msg.op_mode not in info.op_modes:
                return P.E_OP_MODE
            if msg.major != 1:
                return P.E_MAJOR
            if msg.minor != 0:
                return P.E_MINOR
        elif t == P.STC_PREPARE:
            return self._check_complete()
        elif t == P.STC_RUN:
            if self.op_mode != P.OP_NRT and 0 < msg.start_time < int(time.time()):
                return P.E_START_TIME
        elif t == P.STC_DO_STEP:
            if not 1 <= msg.steps <= info.max_steps:
                return P.E_STEPS
        elif t == P.CFG_TIME_RES:
            if msg.denominator == 0 or msg.numerator * info.resolution[1] != msg.denominator * info.resolution[0]:
                return P.E_TIME_RES
        elif t == P.CFG_INPUT:
            if msg.target_vr != info.u_vr or msg.pos != 0:
                return P.E_VR
            if msg.source_data_type != P.FLOAT64:
                return P.E_DATA_TYPE
        elif t == P.CFG_OUTPUT:
            if msg.source_vr not in (info.y_vr, info.block_vr) or msg.pos != 0:
                return P.E_VR
        elif t == P.CFG_STEPS:
            # y is sent after every sample (checked at STC_prepare); a block output: its samples
            if not 1 <= msg.steps <= (info.max_block if info.block_vr is not None else 1):
                return P.E_STEPS
        elif t == P.CFG_PARAMETER:
            if msg.parameter_vr not in info.parameters:
                return P.E_VR
            if msg.source_data_type != info.parameters[msg.parameter_vr]:
                return P.E_DATA_TYPE
        elif t == P.CFG_SCOPE:
            if msg.scope > 2:
                return P.E_SCOPE
        elif t in (P.CFG_SOURCE_NETWORK_INFORMATION, P.CFG_TARGET_NETWORK_INFORMATION):
            if msg.transport != P.UDP_IPV4:
                return P.E_TRANSPORT
            # DAT u only on the control socket: DAT and STC_do_step are then read in arrival order
            if t == P.CFG_SOURCE_NETWORK_INFORMATION and msg.port != info.port:
                return P.E_NETWORK
        return 0

    def _check_complete(self):
        if any(d not in self.source_net for d in self.inputs):
            return P.E_NW_INPUT
        if any(d not in self.target_net for d in self.outputs):
            return P.E_NW_OUTPUT
        if any(d not in self.steps for d in self.outputs):
            return P.E_STEPS_MISSING
        if any(self.steps[d] != 1 for d, vr in self.outputs.items() if vr == self.info.y_vr):
            return P.E_STEPS
        # no CFG_time_res needed (never 0x3009): the description's resolution is fixed and recommended
        if any(d not in self.scopes for d in list(self.inputs) + list(self.outputs)):
            return P.E_SCOPE_MISSING
        check = getattr(self.model, "check", None)  # the model's own: a target configuration
        return check() if check is not None else 0

    def _act(self, out, msg, addr):
        t, ntf = msg.type, self._ntf
        if t == P.STC_REGISTER:
            self.master, self.dcp_id, self.op_mode, self.register_seq = addr, msg.receiver, msg.op_mode, msg.seq
            self.seq = msg.seq
            self._clear_config()
            ntf(out, P.CONFIGURATION)
        elif t in _CFG:
            self._configure_pdu(msg)
        elif t == P.STC_PREPARE:
            ntf(out, P.PREPARING)
            ntf(out, P.PREPARED)
        elif t == P.STC_CONFIGURE:
            ntf(out, P.CONFIGURING)
            self.u = 0.0
            self.dat_out_seq, self.dat_in_seq = {}, {}
            self.model.configure()
            ntf(out, P.CONFIGURED)
        elif t == P.STC_INITIALIZE:
            ntf(out, P.INITIALIZING)
            ntf(out, P.INITIALIZED)
        elif t == P.STC_SEND_OUTPUTS:
            if self.state == P.INITIALIZED:
                ntf(out, P.SENDING_I)
                self.send_outputs(out, lambda s: s in (P.SCOPE_INIT_RUN, P.SCOPE_INIT))
                ntf(out, P.CONFIGURED)
            else:
                ntf(out, P.SENDING_D)
                self.send_outputs(out, lambda s: s in (P.SCOPE_INIT_RUN, P.SCOPE_RUN))
                ntf(out, self.exit_point)
        elif t == P.STC_RUN:
            if self.state == P.CONFIGURED:
                ntf(out, P.SYNCHRONIZING)
                ntf(out, P.SYNCHRONIZED)
            else:
                ntf(out, P.RUNNING)
        elif t == P.STC_DO_STEP:
            self.exit_point = self.state
            ntf(out, P.COMPUTING)
            step, u = self.model.step, self.u
            for _ in range(msg.steps):
                step(u)
            ntf(out, P.COMPUTED)
        elif t == P.STC_STOP:
            ntf(out, P.STOPPING)
            self.model.safe("STC_stop")
            ntf(out, P.STOPPED)
        elif t == P.STC_RESET:
            self._clear_config()
            self.seq = self.register_seq
            ntf(out, P.CONFIGURATION)
        elif t == P.STC_DEREGISTER:
            self.model.safe("STC_deregister")
            out += self.release()

    def _configure_pdu(self, msg):
        t = msg.type
        if t == P.CFG_CLEAR:
            self._clear_config()
            self.seq = self.register_seq
        elif t == P.CFG_INPUT:
            self.inputs[msg.data_id] = msg.target_vr
        elif t == P.CFG_OUTPUT:
            self.outputs[msg.data_id] = msg.source_vr
        elif t == P.CFG_STEPS:
            self.steps[msg.data_id] = msg.steps
        elif t == P.CFG_SCOPE:
            self.scopes[msg.data_id] = msg.scope
        elif t == P.CFG_SOURCE_NETWORK_INFORMATION:
            self.source_net[msg.data_id] = (P.int_to_ip(msg.ip), msg.port)
        elif t == P.CFG_TARGET_NETWORK_INFORMATION:
            self.target_net[msg.data_id] = (P.int_to_ip(msg.ip), msg.port)
        elif t == P.CFG_PARAMETER:
            chunks = self.parameters.setdefault(msg.parameter_vr, [])
            if msg.source_data_type != P.BINARY:
                chunks.clear()  # a scalar: the last value given counts
            chunks.append(msg.configuration)

    # ---- driven by the server's clock ---------------------------------------------------------
    @property
    def running_realtime(self):
        return self.state == P.RUNNING and self.op_mode == P.OP_SRT

    def tick(self):
        """SRT: one sample of the rig's own clock with the last u, then DAT y (steps = 1)."""
        out = []
        self.model.step(self.u)
        self.send_outputs(out, lambda s: s in (P.SCOPE_INIT_RUN, P.SCOPE_RUN))
        return out

    def fault(self, reason):
        """Safe output, then ERROR_HANDLING -> ERROR_RESOLVED (the master may reset or deregister)."""
        out = []
        self._ntf(out, P.ERROR_HANDLING)
        self.model.safe(reason)
        self._ntf(out, P.ERROR_RESOLVED)
        return out

    def release(self):
        """Forget the master (STC_deregister, or one that went away): back to ALIVE for the next one."""
        out = []
        self._clear_config()
        self._ntf(out, P.ALIVE)
        self.master, self.dcp_id, self.op_mode = None, 0, None
        self.orphaned = False
        return out
