"""A DCP 1.0 master for one slave with one Float64 input u and one Float64 output y (UDP_IPv4).

The sequence is the one DCPLib's master uses (docs/rig.md, "What a master sends"): STC_register,
eight CFG PDUs acked back to back, STC_prepare, STC_configure, STC_initialize and
STC_send_outputs (y at the start), STC_run twice; per sample DAT u, STC_do_step(1),
STC_send_outputs and DAT y (NRT) or DAT u and the rig's next DAT y (SRT); STC_stop,
STC_deregister. Every request waits for its RSP_ack and the target state, in either order.

Every failure raises `DcpMasterError` with one line naming the master, the rig's address and what
happened (timeout, NACK with its error code, error state, malformed or unexpected PDU). No call
blocks longer than `timeout` seconds: each exchange has one deadline.
"""
import socket
import time

from . import pdu as P

DATA_ID_IN, DATA_ID_OUT = 1, 2   # DAT master -> slave (u), slave -> master (y)
SLAVE_ID = 1


class DcpMasterError(RuntimeError):
    """kind: timeout, refused, nack, error_state, malformed, unexpected or socket."""

    def __init__(self, message, kind):
        super().__init__(message)
        self.kind = kind


def local_address_for(host, port):
    """The local IPv4 address the kernel routes to host (so the rig can send y back)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect((host, port))
        return probe.getsockname()[0]
    finally:
        probe.close()


class DcpMaster:
    def __init__(self, host, port, uuid, op_mode=P.OP_NRT, timeout=1.0, u_vr=2, y_vr=1,
                 name="DCP master", resolution=(1, 10000)):
        self.host, self.port, self.uuid = host, int(port), uuid
        self.op_mode, self.timeout, self.u_vr, self.y_vr = op_mode, float(timeout), u_vr, y_vr
        self.name, self.resolution = name, resolution
        self.sock = None
        self.dead = False   # no point in saying goodbye: the rig timed out or is gone
        self.seq = 0
        self.dat_seq = 0
        self.y_seq = None
        self.state = P.ALIVE
        self.y = 0.0
        self.extra_dat = 0
        self.y_gaps = 0
        self.stale = 0

    @property
    def where(self):
        return f"{self.name}: rig at {self.host}:{self.port}"

    def fail(self, what, kind="unexpected"):
        self.dead = self.dead or kind in ("timeout", "refused", "socket")
        raise DcpMasterError(f"{self.where}: {what}", kind)

    # ---- socket -----------------------------------------------------------------------------
    def open(self):
        try:
            local = local_address_for(self.host, self.port)
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((local, 0))
            # connected: only the rig's datagrams reach us, and a dead rig's ICMP errors do
            s.connect((self.host, self.port))
        except OSError as exc:
            self.fail(f"cannot open a UDP socket to it ({exc.strerror or exc})", "socket")
        self.sock = s
        self.local = s.getsockname()

    def close(self):
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def _send(self, data):
        try:
            self.sock.send(data)
        except OSError as exc:
            self.fail(f"sending failed ({exc.strerror or exc})", "refused" if isinstance(
                exc, ConnectionRefusedError) else "socket")

    def _request(self, type_id, *fields):
        seq = self.seq
        self.seq = (seq + 1) & 0xFFFF
        self._send(P.encode(type_id, seq, SLAVE_ID, *fields))
        return seq

    # ---- receiving --------------------------------------------------------------------------
    def _recv(self, deadline, what):
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            self.fail(f"timeout: no reply within {self.timeout * 1e3:.0f} ms while waiting for {what}", "timeout")
        self.sock.settimeout(remaining)
        try:
            return self.sock.recv(65536)
        except socket.timeout:
            self.fail(f"timeout: no reply within {self.timeout * 1e3:.0f} ms while waiting for {what}", "timeout")
        except ConnectionRefusedError:
            self.fail(f"connection refused (nothing listens there any more) while waiting for {what}", "refused")
        except OSError as exc:
            self.fail(f"receive failed ({exc.strerror or exc}) while waiting for {what}", "socket")

    def _expect(self, what, acks, target=None, passing=(), want_dat=False, deadline=None):
        """Receive until every ack in acks, the target state and (want_dat) one DAT y arrived."""
        acks = set(acks)
        first = self._first_seq(acks)
        deadline = deadline if deadline is not None else time.monotonic() + self.timeout
        while acks or target is not None or want_dat:
            msg = self._decode(self._recv(deadline, what), what)
            t = msg.type
            if t in (P.RSP_ACK, P.RSP_NACK) and msg.resp_seq not in acks and self._stale(msg.resp_seq, first):
                self.stale += 1   # the answer to a request given up on before (a failed step)
                continue
            if t == P.RSP_ACK:
                if msg.resp_seq not in acks:
                    self.fail(f"unexpected RSP_ack for seq {msg.resp_seq} while waiting for {what}")
                acks.discard(msg.resp_seq)
            elif t == P.RSP_NACK:
                self.fail(f"NACK {P.error_name(msg.error_code)} for seq {msg.resp_seq} "
                          f"(expected seq {msg.exp_seq}) while waiting for {what}", "nack")
            elif t == P.NTF_STATE_CHANGED:
                self.state = msg.state_id
                if msg.state_id == target:
                    target = None
                elif msg.state_id in (P.ERROR_HANDLING, P.ERROR_RESOLVED):
                    self.fail(f"rig entered {P.state_name(msg.state_id)} while waiting for {what}", "error_state")
                elif msg.state_id not in passing:
                    self.fail(f"unexpected state {P.state_name(msg.state_id)} while waiting for {what}")
            elif t == P.DAT_INPUT_OUTPUT:
                if self._take_dat(msg, what):
                    want_dat = False
                else:
                    self.extra_dat += 1
            else:
                self.fail(f"unexpected {P.pdu_name(t)} while waiting for {what}")

    def _decode(self, data, what):
        try:
            return P.decode(data)
        except P.PduError as exc:
            self.fail(f"malformed reply ({exc}) while waiting for {what}", "malformed")

    def _first_seq(self, acks):
        """The oldest seq of this exchange (the counter before it when there is none)."""
        if not acks:
            return self.seq
        return min(acks, key=lambda q: (q - self.seq) & 0xFFFF)

    @staticmethod
    def _stale(seq, first):
        """seq was sent before `first` (mod 2^16, within half the counter)."""
        return 0 < ((first - seq) & 0xFFFF) < 0x8000

    def _take_dat(self, msg, what):
        """Store y from a DAT PDU; True if one was wanted (False: counted as extra)."""
        if msg.data_id != DATA_ID_OUT or len(msg.payload) != 8:
            self.fail(f"malformed DAT_input_output (data_id {msg.data_id}, {len(msg.payload) + 5} bytes; "
                      f"expected data_id {DATA_ID_OUT}, 13 bytes) while waiting for {what}", "malformed")
        if self.y_seq is not None and msg.seq != (self.y_seq + 1) & 0xFFFF:
            if self.op_mode == P.OP_NRT:
                self.fail(f"DAT y out of sequence (seq {msg.seq}, expected {(self.y_seq + 1) & 0xFFFF}) "
                          f"while waiting for {what}")
            self.y_gaps += 1
        self.y_seq = msg.seq
        self.y = P.dat_values(msg)[0]
        return True

    def _stc(self, type_id, name, target, passing=(), want_dat=False, *extra):
        seq = self._request(type_id, self.state, *extra)
        self._expect(f"{name} -> {P.state_name(target)}", {seq}, target, passing, want_dat)

    # ---- lifecycle --------------------------------------------------------------------------
    def start(self):
        """Register, configure and initialise the rig, start it running; returns y at the start."""
        if self.sock is None:
            self.open()
        ip = P.ip_to_int(self.local[0])
        rig_ip = P.ip_to_int(socket.gethostbyname(self.host))
        seq = self._request(P.STC_REGISTER, P.ALIVE, P.uuid_bytes(self.uuid), self.op_mode, 1, 0)
        self._expect(f"STC_register({P.OP_MODE_NAMES[self.op_mode]}) -> CONFIGURATION", {seq}, P.CONFIGURATION)
        acks = [self._request(P.CFG_TIME_RES, *self.resolution),
                self._request(P.CFG_SCOPE, DATA_ID_IN, P.SCOPE_INIT_RUN),
                self._request(P.CFG_SCOPE, DATA_ID_OUT, P.SCOPE_INIT_RUN),
                self._request(P.CFG_INPUT, DATA_ID_IN, 0, self.u_vr, P.FLOAT64),
                self._request(P.CFG_OUTPUT, DATA_ID_OUT, 0, self.y_vr),
                self._request(P.CFG_STEPS, 1, DATA_ID_OUT),
                self._request(P.CFG_SOURCE_NETWORK_INFORMATION, DATA_ID_IN, P.UDP_IPV4, self.port, rig_ip),
                self._request(P.CFG_TARGET_NETWORK_INFORMATION, DATA_ID_OUT, P.UDP_IPV4, self.local[1], ip)]
        self._expect("the RSP_acks of 8 CFG PDUs", acks)
        self._stc(P.STC_PREPARE, "STC_prepare", P.PREPARED, (P.PREPARING,))
        return self._configure_and_run()

    def _configure_and_run(self):
        """PREPARED -> RUNNING (configure, initialise, the initial y, run); returns that y."""
        self._stc(P.STC_CONFIGURE, "STC_configure", P.CONFIGURED, (P.CONFIGURING,))
        self._stc(P.STC_INITIALIZE, "STC_initialize", P.INITIALIZED, (P.INITIALIZING,))
        self._stc(P.STC_SEND_OUTPUTS, "STC_send_outputs (initial y)", P.CONFIGURED, (P.SENDING_I,), True)
        y0 = self.y
        self._stc(P.STC_RUN, "STC_run", P.SYNCHRONIZED, (P.SYNCHRONIZING,), False, 0)
        self._stc(P.STC_RUN, "STC_run", P.RUNNING, (), False, 0)
        return y0

    def send_u(self, u):
        seq = self.dat_seq
        self.dat_seq = (seq + 1) & 0xFFFF
        self._send(P.encode_dat(seq, DATA_ID_IN, (u,)))

    def step(self, u, steps=1):
        """u held over `steps` samples; returns y after them (NRT: STC_do_step(steps) in lockstep;
        SRT: the rig clocks itself, this returns its newest y once a new one has come)."""
        deadline = time.monotonic() + self.timeout
        self.send_u(u)
        if self.op_mode == P.OP_NRT:
            seq = self._request(P.STC_DO_STEP, P.RUNNING, steps)
            self._expect("STC_do_step -> COMPUTED", {seq}, P.COMPUTED, (P.COMPUTING,), deadline=deadline)
            seq = self._request(P.STC_SEND_OUTPUTS, P.COMPUTED)
            self._expect("STC_send_outputs -> RUNNING + DAT y", {seq}, P.RUNNING, (P.SENDING_D,), True,
                         deadline=deadline)
        else:
            self._expect("the rig's next DAT y", (), None, (), True, deadline=deadline)
            self._drain()
        return self.y

    def _queued(self, while_doing=""):
        """The datagrams already queued, until none is (the caller sets the socket non-blocking)."""
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.fail(f"receive failed ({exc.strerror or exc}){while_doing}", "socket")
            yield data

    def _drain(self):
        """SRT: take every y already queued, keep the newest."""
        self.sock.setblocking(False)
        try:
            for data in self._queued():
                msg = self._decode(data, "the rig's next DAT y")
                if msg.type == P.DAT_INPUT_OUTPUT:
                    self._take_dat(msg, "the rig's next DAT y")
                elif msg.type == P.NTF_STATE_CHANGED:
                    self.state = msg.state_id
                    if msg.state_id in (P.ERROR_HANDLING, P.ERROR_RESOLVED):
                        self.fail(f"rig entered {P.state_name(msg.state_id)} while running", "error_state")
        finally:
            self.sock.setblocking(True)

    def _flush(self, settle=None):
        """Before stopping: read what is queued (stale replies, y), keep the rig's last state;
        settle: also wait (within the timeout) until the rig reaches this state."""
        deadline = time.monotonic() + self.timeout
        self.sock.setblocking(False)
        try:
            while True:
                for data in self._queued(" while stopping"):
                    try:
                        msg = P.decode(data)
                    except P.PduError:
                        continue  # not a state: the stop exchange after this answers for the rig
                    if msg.type == P.NTF_STATE_CHANGED:
                        self.state = msg.state_id
                if settle is None or self.state == settle or time.monotonic() > deadline:
                    return
                time.sleep(0.001)
        finally:
            self.sock.setblocking(True)

    def stop(self):
        """STC_stop (from a running state) and STC_deregister; a rig in error is deregistered."""
        if self.sock is None:
            return
        self._flush(P.ERROR_RESOLVED if self.state == P.ERROR_HANDLING else None)
        if self.state not in (P.ALIVE, P.STOPPED, P.ERROR_RESOLVED, P.ERROR_HANDLING):
            self._stc(P.STC_STOP, "STC_stop", P.STOPPED, (P.STOPPING,))
        if self.state in (P.STOPPED, P.ERROR_RESOLVED):
            self._stc(P.STC_DEREGISTER, "STC_deregister", P.ALIVE)

    def ping(self):
        """INF_state -> RSP_state_ack: the rig's state (also a heartbeat)."""
        seq = self._request(P.INF_STATE)
        deadline = time.monotonic() + self.timeout
        while True:
            msg = self._decode(self._recv(deadline, "RSP_state_ack"), "RSP_state_ack")
            if msg.type == P.RSP_STATE_ACK and msg.resp_seq == seq:
                return msg.state_id
            if msg.type == P.DAT_INPUT_OUTPUT:
                self._take_dat(msg, "RSP_state_ack")
