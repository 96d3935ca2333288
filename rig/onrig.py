"""`pmp run SCENARIO --on-rig HOST:PORT`: the scenario's closed loop on the rig (docs/rig.md,
"Target mode"). The master's side of rig/target.py's profile:

- the scenario must be a rig scenario's loop: a PmpController and the PmpBridge that stands for
  the rig, wired plant.y -> controller.y and controller.u -> plant.u, the reference into
  controller.r and (ahead) controller.r_next, the controller stepped first, at 10 kHz; anything
  else is refused in one line before the rig is contacted;
- over DCP 1.0 it registers (SRT), configures y[0] and the record output, sends the controller's
  parameter values (the scenario's, else PmpController.fmu's defaults) and the whole reference as
  CFG_parameter PDUs, prepares, configures, initialises (y[0]) and runs the rig;
- it takes the rig's blocks of samples, sends a heartbeat (INF_state) every 20 ms so that the
  rig's watchdog sees it alive, and stops and deregisters the rig at the end;
- the result is the scenario's result set with the FMU run's signal names (the buffer is laid
  out by cosim.Plan, as the master's), and "real_time" in its manifest from the rig's
  per-sample times. A run the rig ends early (late burst, watchdog, an error) raises
  RigRunError with the samples so far (written as the incomplete set).
"""
import socket
import time

import numpy as np

from cosim import Plan, Result
from cosim.errors import FMUError, ScenarioError
from cosim.realtime import timing_report
from engine import models
from fmus.pmp_dcp import PMP_RIG_UUID, DcpMaster, DcpMasterError
from fmus.pmp_dcp import pdu as P
from fmus.pmp_model import Controller
from fmus.pmp_model.linear import DT

from . import target as T

Y_DATA, RECORD_DATA = 2, 3
HEARTBEAT_S = 0.02
RCVBUF = 16 << 20
PREPARE_S = 120.0   # the rig compiles (or loads) the controller's loop at STC_prepare


class RigRunError(FMUError):
    """The rig failed or ended the run early; `result` holds the samples so far (or None)."""

    def __init__(self, text, result=None):
        RuntimeError.__init__(self, text)
        self.instance, self.model, self.function, self.status, self.t = "plant", "PmpBridge", "", 0, None
        self.messages, self.result = [text], result


def check_scenario(sc):
    """(controller spec, bridge spec) of a scenario the rig can run, else ScenarioError (one line)."""
    kinds = {f.name: f.model.model_name for f in sc.fmus}
    ctl = [f for f in sc.fmus if f.model.model_name == "PmpController"]
    bridge = [f for f in sc.fmus if f.model.model_name == "PmpBridge"]
    if len(ctl) != 1 or len(sc.fmus) != 2:
        raise ScenarioError(sc.source, "fmu", f"--on-rig runs one PmpController on the rig; this "
                            f"scenario has {', '.join(f'{n} ({k})' for n, k in kinds.items())}")
    if len(bridge) != 1:
        other = next(f for f in sc.fmus if f is not ctl[0])
        raise ScenarioError(sc.source, f"fmu {other.name}", f"is {other.model.model_name}, not the "
                            "rig (PmpBridge.fmu): --on-rig takes a rig scenario (scenarios/rig/)")
    c, b = ctl[0].name, bridge[0].name
    want = {(f"{b}.y", f"{c}.y"), (f"{c}.u", f"{b}.u")}
    got = {(x.source, x.target) for x in sc.connections}
    if got != want:
        raise ScenarioError(sc.source, "connection", f"--on-rig needs exactly {b}.y -> {c}.y and "
                            f"{c}.u -> {b}.u; given {sorted(got)}")
    ref = sc.reference
    if ref is None or tuple(ref.targets) != (f"{c}.r",) or tuple(ref.ahead) != (f"{c}.r_next",):
        raise ScenarioError(sc.source, "reference", f"--on-rig needs to = \"{c}.r\" and ahead = "
                            f"\"{c}.r_next\"")
    if sc.algorithm != "gauss-seidel" or sc.fmus[0] is not ctl[0]:
        raise ScenarioError(sc.source, "algorithm", "--on-rig runs the controller first in each "
                            "sample (Gauss-Seidel, the controller listed first)")
    if abs(sc.step_size - DT) > 1e-15:
        raise ScenarioError(sc.source, "step_size", f"{sc.step_size:g} s; the rig samples at {DT:g} s")
    return ctl[0], bridge[0]


def parse_address(text):
    host, sep, port = str(text).rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = 0
    if not sep or not host or not 1 <= number <= 65535:
        raise ScenarioError("--on-rig", str(text), "expected HOST:PORT, e.g. 127.0.0.1:8080")
    try:
        socket.inet_aton(socket.gethostbyname(host))
    except OSError:
        raise ScenarioError("--on-rig", str(text), f"host {host!r} does not resolve") from None
    return host, number


class TargetMaster(DcpMaster):
    """DcpMaster with the target profile: its configuration and the record's blocks."""

    def start_target(self, values, r, n, block):
        """Register and configure the rig with the controller and the reference; run it; y[0]."""
        self.open()
        # room for seconds of blocks (the kernel caps it at net.core.rmem_max): a master that is
        # descheduled for a while loses none
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        ip = P.ip_to_int(self.local[0])
        self.rows, self.row_seq, self.lost, self.beats, self.got = [], None, 0, set(), 0
        seq = self._request(P.STC_REGISTER, P.ALIVE, P.uuid_bytes(self.uuid), P.OP_SRT, 1, 0)
        self._expect("STC_register(SRT) -> CONFIGURATION", {seq}, P.CONFIGURATION)
        acks = [self._request(P.CFG_TIME_RES, *self.resolution),
                self._request(P.CFG_SCOPE, Y_DATA, P.SCOPE_INIT),
                self._request(P.CFG_SCOPE, RECORD_DATA, P.SCOPE_RUN),
                self._request(P.CFG_OUTPUT, Y_DATA, 0, T.Y_VR),
                self._request(P.CFG_OUTPUT, RECORD_DATA, 0, T.RECORD_VR),
                self._request(P.CFG_STEPS, 1, Y_DATA),
                self._request(P.CFG_STEPS, block, RECORD_DATA),
                self._request(P.CFG_TARGET_NETWORK_INFORMATION, Y_DATA, P.UDP_IPV4, self.local[1], ip),
                self._request(P.CFG_TARGET_NETWORK_INFORMATION, RECORD_DATA, P.UDP_IPV4, self.local[1], ip)]
        for name, value in [*values.items(), ("samples", n)]:
            acks.append(self._parameter(*T.encode_value(name, value)))
        self._expect(f"the RSP_acks of {len(acks)} CFG PDUs", acks)
        for i, chunk in enumerate(T.reference_chunks(r)):  # one at a time: a rig's socket buffer
            self._expect(f"the RSP_ack of reference chunk {i}",
                         {self._parameter(T.REFERENCE_VR, P.BINARY, chunk)})
        timeout, self.timeout = self.timeout, max(self.timeout, PREPARE_S)
        try:
            self._stc(P.STC_PREPARE, "STC_prepare (the rig makes the controller)", P.PREPARED, (P.PREPARING,))
        finally:
            self.timeout = timeout
        return self._configure_and_run()

    def _parameter(self, vr, kind, configuration):
        seq = self.seq
        self.seq = (seq + 1) & 0xFFFF
        self._send(P.encode_parameter(seq, 1, vr, kind, configuration))
        return seq

    def _take_dat(self, msg, what):
        if msg.data_id != RECORD_DATA:
            return super()._take_dat(msg, what)
        if len(msg.payload) % (8 * T.ROW):
            self.fail(f"malformed record block of {len(msg.payload)} bytes while {what}", "malformed")
        if self.row_seq is not None and msg.seq != (self.row_seq + 1) & 0xFFFF:
            self.lost += (msg.seq - self.row_seq - 1) & 0xFFFF
        self.row_seq = msg.seq
        self.rows.append(np.frombuffer(msg.payload, dtype="<f8").reshape(-1, T.ROW))
        self.got += len(self.rows[-1])
        return False

    def collect(self, n):
        """The rig's rows until n samples came; heartbeats meanwhile. DcpMasterError on an error
        state, a lost block or silence (self.rows keeps what came)."""
        got, last = 0, time.monotonic()
        beat = last + HEARTBEAT_S
        while got < n:
            now = time.monotonic()
            if now >= beat:
                self.beats.add(self._request(P.INF_STATE))
                beat = now + HEARTBEAT_S
            self.sock.settimeout(max(1e-4, min(beat, last + self.timeout) - now))
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                if time.monotonic() - last > self.timeout:
                    self.fail(f"timeout: no samples within {self.timeout * 1e3:.0f} ms after sample {got}", "timeout")
                continue
            except OSError as exc:
                self.fail(f"receive failed ({exc.strerror or exc}) after sample {got}", "socket")
            msg = self._decode(data, "the rig's samples")
            if msg.type == P.DAT_INPUT_OUTPUT:
                self._take_dat(msg, "taking the rig's samples")
                got, last = self.got, time.monotonic()
                if self.lost:
                    self.fail(f"{self.lost} block(s) of samples lost before sample {got}", "unexpected")
            elif msg.type == P.NTF_STATE_CHANGED:
                self.state = msg.state_id
                if msg.state_id in (P.ERROR_HANDLING, P.ERROR_RESOLVED):
                    self.fail(f"rig entered {P.state_name(msg.state_id)} after sample {got}", "error_state")
            elif msg.type == P.RSP_STATE_ACK:
                self.beats.discard(msg.resp_seq)
            elif msg.type == P.RSP_NACK:
                self.fail(f"NACK {P.error_name(msg.error_code)} for seq {msg.resp_seq} while running", "nack")

    def settle(self):
        """Before stopping: the answers to the heartbeats still out (within the timeout), so that
        none comes in the middle of STC_stop's exchange."""
        deadline = time.monotonic() + self.timeout
        while getattr(self, "beats", None) and time.monotonic() < deadline:
            self.sock.settimeout(max(1e-4, deadline - time.monotonic()))
            try:
                msg = P.decode(self.sock.recv(65536))
            except (OSError, P.PduError):
                return
            if msg.type == P.RSP_STATE_ACK:
                self.beats.discard(msg.resp_seq)
            elif msg.type == P.NTF_STATE_CHANGED:
                self.state = msg.state_id

    def record(self):
        return np.concatenate(self.rows) if self.rows else np.zeros((0, T.ROW))


def _result(sc, plan, r, rows, y0, initial, complete, stopped, wall):
    """cosim.Result of the rig's rows, laid out as engine.fast lays out a run (row 1 + k + offset
    holds sample k + offset)."""
    c, b = sc.fmus[0].name, sc.fmus[1].name
    n = len(rows)
    buf = np.zeros((sc.n_steps + 2, plan.ncols), order="F")
    plan.fill(buf, r)
    columns = {f"{c}.u": 2, f"{c}.e": 4, f"{c}.ym": 5, f"{c}.kc": 6, f"{b}.y": 1}
    start = {f"{c}.{v}": initial[v] for v in ("u", "e", "ym", "kc")} | {f"{b}.y": y0}
    for name, i in columns.items():
        try:
            col, _ = plan.column(name)
        except KeyError:
            continue
        off = plan.node(name).offset
        buf[1 if off else 0, col] = start[name]
        buf[1 + off:1 + off + n, col] = rows[:, i]
    res = Result.from_run(sc, plan, buf, n, complete=complete, stopped=stopped, guids={},
                          wall=wall, loop_wall=n * DT, warnings=0)
    res.metadata["engine"] = "rig"
    res.metadata["real_time"] = timing_report(rows[:, 7].astype(np.int64), T.PERIOD_NS,
                                              rows[:, 8].astype(np.int64))
    return res


def run_on_rig(sc, address, progress=None, block=T.BLOCK, **_):
    """Run the scenario's loop on the rig at HOST:PORT; a cosim.Result (see the module doc)."""
    started = time.perf_counter()
    ctl, bridge = check_scenario(sc)
    host, port = parse_address(address)
    values = models.values(ctl)
    try:
        Controller.from_parameters(**values)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(sc.source, f"fmu {ctl.name}", str(exc)) from None
    _, initial = T.controller_arguments(values)
    plan = Plan(sc)
    r = plan.reference_samples()
    bv = models.values(bridge)
    m = TargetMaster(host, port, bv.get("uuid") or PMP_RIG_UUID, op_mode=P.OP_SRT,
                     timeout=bv.get("timeout_ms", 1000.0) * 1e-3, name=f"--on-rig {bridge.name}")
    y0, error = None, None
    try:
        y0 = m.start_target(values, r, sc.n_steps, block)
        m.collect(sc.n_steps)
    except (DcpMasterError, KeyboardInterrupt) as exc:  # Ctrl-C: the rig is stopped (0 V) too
        error = exc
    finally:
        _stop(m)
    interrupted = isinstance(error, KeyboardInterrupt)
    if y0 is None:
        if interrupted:
            raise error
        raise RigRunError(str(error))
    rows = m.record()[:sc.n_steps]
    stopped = None if error is None else "KeyboardInterrupt" if interrupted else f"rig: {error}"
    res = _result(sc, plan, r, rows, y0, initial, error is None, stopped, time.perf_counter() - started)
    if interrupted:
        error.args = (f"interrupted after {len(rows)} of {sc.n_steps} samples",)
        error.result = res
        raise error
    if error is not None:
        raise RigRunError(f"{error}{_why(rows)}", res)
    return res


def _why(rows):
    """What the rows say about an early end: a burst of late samples at their tail."""
    late = rows[:, 7] > T.PERIOD_NS if len(rows) else np.zeros(0, bool)
    tail = len(late) - (np.flatnonzero(~late)[-1] + 1 if (~late).any() else 0)
    return f" (its last {tail} samples started more than one period late: a late burst)" if tail else ""


def _stop(m):
    try:
        if m.sock is not None and not m.dead:
            m.settle()
            m.stop()
    except DcpMasterError:
        pass  # the run's own error is the one to report
    finally:
        m.close()
