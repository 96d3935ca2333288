"""Target mode: the closed loop on the rig (docs/rig.md, "Target mode").

The master (`pmp run SCENARIO --on-rig HOST:PORT`, rig/onrig.py) configures, over DCP 1.0, a
controller (the parameters PmpController.fmu takes, one CFG_parameter each) and the whole
reference; at RUNNING the rig runs controller and backend I/O in one loop at 10 kHz and streams
each sample back in blocks. This module is the profile both ends share and the rig's loop:

    vr 1          y, Float64 output (initialisation scope: y[0])
    vr 10         the record: Binary output of blocks of up to CFG_steps samples, ROW floats a
                  sample (k, y[k+1], u[k], u applied, e, ym, kc, lateness ns, busy ns, start ns:
                  the sample's start after deadline 0; with a DAQ's clock the deadlines follow
                  its edges, so start - lateness is not always k periods)
    vr 90         samples N, UInt32 parameter
    vr 91         reference r[0..N], Binary parameter, in chunks: u32 first index + float64s
    vr 100 + i    the controller's parameters (Controller.from_parameters' names, in its order):
                  mode Int32, lists (pi_r, pi_w) Binary float64s, the others Float64

The controller is the model core's own `controller_step` under engine.jit, in a one-sample loop
generated and cached on disk as the fast engine's are (engine.loopgen; the FMU's to 1e-12).
The loop (TargetLoop.run) takes each sample at its absolute deadline (cosim.realtime.Pacer),
calls the backend as every backend is called (`apply(u)`, the sim backend too) and stores the
sample's row in memory it shares with rig/streamer.py's process, which sends the rows to the
master in blocks and writes them to the rig log off the loop's core; every BLOCK samples the loop
reads what the master sent (its heartbeat, STC_stop) and checks that process.
"""
import contextlib
import inspect
import mmap
import os
import socket
import struct
import subprocess
import sys
import time

import numpy as np

from cosim.realtime import Pacer, lock_memory, realtime_process
from engine import loopgen, models
from fmus.pmp_dcp import pdu as P
from fmus.pmp_model import Controller
from fmus.pmp_model.linear import DT

from . import streamer as S
from .log import LogError

Y_VR, RECORD_VR, SAMPLES_VR, REFERENCE_VR, PARAMETER_VR0 = 1, 10, 90, 91, 100
ROW = 10
BLOCK = 10          # samples a block: 1 ms at 10 kHz
CHUNK = 1024        # reference samples a CFG_parameter
PERIOD_NS = round(DT * 1e9)
CHECK_EVERY = 1000        # samples between two looks at the streamer's process
STREAM_WAIT_S = 10.0     # the streamer's last rows after the loop: its time to send and log them
CONTROLLER = tuple(n for n in inspect.signature(Controller.from_parameters).parameters
                   if n not in ("cls", "dt"))
_DEFAULTS = {n: p.default for n, p in inspect.signature(Controller.from_parameters).parameters.items()}


def _type_of(name):
    if name == "mode":
        return P.INT32
    return P.BINARY if _DEFAULTS[name] is None else P.FLOAT64


PARAMETERS = {PARAMETER_VR0 + i: (name, _type_of(name)) for i, name in enumerate(CONTROLLER)}
PARAMETERS[SAMPLES_VR] = ("samples", P.UINT32)
PARAMETERS[REFERENCE_VR] = ("reference", P.BINARY)
VR_OF = {name: vr for vr, (name, _) in PARAMETERS.items()}


# ---- the profile's encodings (both ends) --------------------------------------------------------
def encode_value(name, value):
    """(vr, data type, configuration bytes) of one controller parameter or `samples`."""
    vr = VR_OF[name]
    kind = PARAMETERS[vr][1]
    if kind == P.INT32:
        return vr, kind, struct.pack("<i", int(value))
    if kind == P.UINT32:
        return vr, kind, struct.pack("<I", int(value))
    if kind == P.BINARY:
        return vr, kind, np.asarray(value, dtype="<f8").tobytes()
    return vr, kind, struct.pack("<d", float(value))


def reference_chunks(r):
    """The CFG_parameter configurations that carry r: u32 first index + float64 values."""
    r = np.asarray(r, dtype="<f8")
    return [struct.pack("<I", i) + r[i:i + CHUNK].tobytes() for i in range(0, len(r), CHUNK)]


def decode_configuration(parameters):
    """(controller parameters, N, r[0..N]) from the slave's {vr: [configurations]}; ValueError
    names what is missing or malformed."""
    values = {}
    for vr, chunks in parameters.items():
        name, kind = PARAMETERS[vr]
        if name == "reference":
            continue
        raw = chunks[-1]
        if kind in (P.INT32, P.UINT32):
            if len(raw) != 4:
                raise ValueError(f"parameter {name} (vr {vr}): {len(raw)} bytes, expected 4")
            values[name] = struct.unpack("<i" if kind == P.INT32 else "<I", raw)[0]
        elif kind == P.FLOAT64:
            if len(raw) != 8:
                raise ValueError(f"parameter {name} (vr {vr}): {len(raw)} bytes, expected 8")
            values[name] = struct.unpack("<d", raw)[0]
        else:
            if len(raw) % 8:
                raise ValueError(f"parameter {name} (vr {vr}): {len(raw)} bytes, not float64s")
            values[name] = np.frombuffer(raw, dtype="<f8").tolist()
    n = values.pop("samples", None)
    if n is None or n < 1:
        raise ValueError("samples (vr 90): not given")
    r = np.full(n + 1, np.nan)
    for raw in parameters.get(REFERENCE_VR, ()):
        if len(raw) < 4 or (len(raw) - 4) % 8:
            raise ValueError(f"reference chunk (vr {REFERENCE_VR}) of {len(raw)} bytes")
        first = struct.unpack_from("<I", raw)[0]
        part = np.frombuffer(raw, dtype="<f8", offset=4)
        if first + len(part) > n + 1:
            raise ValueError(f"reference chunk at {first}: past sample {n}")
        r[first:first + len(part)] = part
    if not np.all(np.isfinite(r)):
        raise ValueError(f"reference (vr {REFERENCE_VR}): sample {int(np.argmax(~np.isfinite(r)))} "
                         f"of 0..{n} missing or not finite")
    return values, n, r


def controller_arguments(values):
    """controller_step's arguments (state arrays fresh) and the initial outputs of the controller
    Controller.from_parameters(**values) makes (engine.models: the fast engine's own)."""
    args, initial, _ = models.model("PmpController", models.key(values))
    return [a.copy() if isinstance(a, np.ndarray) else a for a in args], dict(initial)


# ---- the rig's loop ---------------------------------------------------------------------------
_COL = {"r": 0, "r_next": 1, "y": 2, "u": 3, "e": 4, "ym": 5, "kc": 6}


def controller_loop(mode, nargs):
    """loop(buf, k, k + 1, *args): controller_step on row k + 1 of buf's columns _COL (r, r[k+1],
    y in; u, e, ym, kc out), the mode a literal (as engine.fast generates it: one cached loop a
    mode; the first compile takes seconds, later ones load from the cache)."""
    a = [str(int(mode))] + [f"a{i}" for i in range(1, nargs)]
    ins = ", ".join(f"buf[k + 1, {_COL[v]}]" for v in ("r", "y", "r_next"))
    lines = [f"u, e, ym, kc = controller_step({', '.join(a)}, {ins})",
             *[f"buf[k + 1, {_COL[v]}] = {v}" for v in ("u", "e", "ym", "kc")]]
    return loopgen.compiled(loopgen.source([lines], nargs))


class TargetLoop:
    """One configured target run: the controller's arguments, the reference, N samples."""

    def __init__(self, values, n, r, block):
        self.args, _ = controller_arguments(values)
        self.loop = controller_loop(self.args[0], len(self.args))
        self.n, self.block = n, block
        self.buf = np.zeros((n + 2, len(_COL)))
        self.buf[1:n + 2, _COL["r"]] = r
        self.buf[1:n + 1, _COL["r_next"]] = r[1:]
        self.shared = SharedRows(n)
        self.rows, self.head = self.shared.rows, self.shared.head
        self.stream = None
        self.done = 0
        self.ended = None   # why the loop ended before N samples (None: it ran them all)
        lock_memory()  # now (STC_prepare), not when the loop starts: it faults in every page
        # compiled (or loaded) for these argument types now, not in the loop's first sample
        self.loop(np.zeros((2, len(_COL))), 0, 1, *[a.copy() if isinstance(a, np.ndarray) else a
                                                   for a in self.args])

    def run(self, server):
        s, cfg = server, server.cfg
        pacer = Pacer(PERIOD_NS, self.n, int(cfg.spin_us * 1e3))
        # started before the loop's deadlines: it comes up on the other cores while the first
        # samples are stored (it sends them when it is up, well within the master's timeout)
        self.stream = Stream(self.shared, s, self.block, cfg.cpu)
        with realtime_process(None if cfg.cpu < 0 else cfg.cpu, cfg.rt_priority) as notes:
            self._start(s, pacer, notes, s.backend.output())
            try:
                outcome = self._samples(s, pacer)
            finally:  # the rows sent and logged before anything else is said
                self._finish(s)
        if outcome is None:
            s.end_target(f"target end: {self.n} samples")
        elif outcome[0] == "fault":
            self.ended = outcome[1]
            s.target_fault(outcome[1], outcome[2])
        else:
            self.ended = outcome[1]

    def _samples(self, s, pacer):
        """The loop: None after N samples, ("fault", reason, watchdog) or ("ended", why)."""
        cfg, backend, slave = s.cfg, s.backend, s.slave
        hw = getattr(backend, "paced_by_hardware", False)
        loop, args, buf, rows, head, block = self.loop, self.args, self.buf, self.rows, self.head, self.block
        u_min, u_max, burst_limit = cfg.u_min, cfg.u_max, cfg.late_burst
        wd_samples = max(1, round(cfg.watchdog_ms * 1e-3 / DT))
        last_rx, last_rx_k, burst = slave.last_rx, 0, 0
        y = backend.output()
        clock = time.monotonic_ns
        late_hw = getattr(backend, "late", 0)
        s.outbox = self.stream.put   # the replies to what the master sends go out from the streamer
        t0, done_at = int(head[S.T0]), S.DONE   # locals: a shared-memory read a sample is ~0.4 us
        for k in range(self.n):
            if hw:  # the DAQ's clock paces apply(); deadlines from the first sample on
                start = clock()
                if k == 0:
                    pacer.t0 = head[S.T0] = t0 = start
            else:
                start = pacer.wait(k)
            buf[k + 1, 2] = y
            loop(buf, k, k + 1, *args)
            u, e, ym, kc = buf[k + 1, 3:7]
            ua = u_max if u > u_max else u_min if u < u_min else u
            if ua != ua:
                ua = 0.0
            y = s.apply(ua, k)
            busy = clock() - start
            lateness = start - pacer.deadline(k)
            if hw:  # the driver's late samples (wait_for_next_sample_clock) count as late
                late, late_hw = backend.late != late_hw, backend.late
                if late:  # it missed edges and took a later one: the deadlines go on from there
                    lateness = max(lateness, PERIOD_NS + 1)
                    pacer.t0 = start + busy - (k + 1) * PERIOD_NS
            else:
                late = lateness > PERIOD_NS
            rows[k] = (k, y, u, ua, e, ym, kc, lateness, busy, start - t0)
            head[done_at] = self.done = k + 1   # counted after the row is whole: the streamer's
            s.k, s.u = k + 1, ua
            burst = burst + 1 if late else 0
            if burst >= burst_limit:
                return ("fault", f"late burst ({burst} samples in a row started more than one "
                        f"period late, late_burst {burst_limit}; last {lateness / 1e3:.0f} us)", False)
            if self.done % block and self.done != self.n:
                continue
            if self.done == self.n:
                return None   # the master's STC_stop is handled by the server's loop
            fault = self.stream.fault(k)
            if fault:
                return ("fault", fault, False)
            s.poll()
            if s.tripped():  # the samples kick the hardware watchdog: a trip is a stall
                return ("fault", f"hardware watchdog tripped ({s.hw_trip_text()})", True)
            if slave.state != P.RUNNING:
                return ("ended", f"{P.state_name(slave.state)} at sample {self.done}")
            if slave.last_rx != last_rx:
                last_rx, last_rx_k = slave.last_rx, k
            elif k - last_rx_k > wd_samples:
                return ("fault", f"watchdog (master silent {k - last_rx_k} samples > watchdog_ms "
                        f"{cfg.watchdog_ms:g}; last master PDU before sample {last_rx_k})", True)
        return None

    def _start(self, s, pacer, notes, y):
        """Log what the loop's process got, set deadline 0 two periods from now and log it."""
        for note in notes:
            s.log.event(0, 0.0, y, f"target: {note}")
        s.say("target loop: " + "; ".join(notes))
        t0 = pacer.start(2 * PERIOD_NS)
        self.head[S.T0] = t0
        s.log.event(0, 0.0, y, f"target start: {self.n} samples, deadline k at wall_s "
                    f"{t0 * 1e-9 - s.log.t0:.6f} + k * {DT}")

    def _finish(self, s):
        """The loop ended: the streamer sends and logs the rest and exits; the DCP sequence
        numbers are the server's again. A log that failed is raised here, naming the log."""
        stream, self.stream = self.stream, None
        s.outbox = None
        seq, errno = stream.finish()
        slave, d = s.slave, s.target_data_id
        if d is not None:
            slave.dat_out_seq[d] = seq
        if errno:
            with contextlib.suppress(OSError):
                s.log.close()
            raise LogError(errno, f"{os.strerror(errno)} (the rig's sample log)", str(s.log.path))


class SharedRows:
    """The loop's side of rig/streamer.py: the rows and the counters in a memfd both map."""

    def __init__(self, n):
        self.n = n
        self.fd = os.memfd_create("pmp-target-rows", os.MFD_CLOEXEC)
        os.ftruncate(self.fd, S.size(n, ROW))
        self.map = mmap.mmap(self.fd, S.size(n, ROW))
        self.head = np.frombuffer(self.map, dtype=np.int64, count=S.HEADER)
        self.rows = np.frombuffer(self.map, dtype=np.float64, offset=S.ROWS_AT).reshape(n, ROW)


class Stream:
    """The streamer's process, seen from the server."""

    def __init__(self, shared, s, block, loop_cpu):
        self.shared, self.log_fd = shared, -1
        addr = s.slave.target_net.get(s.target_data_id) or ("127.0.0.1", 0)
        seq = s.slave.dat_out_seq.get(s.target_data_id, 0)
        if s.log.fh is not None:
            s.log.fh.flush()   # what is buffered is written once, by the server, before the child's
            self.log_fd = s.log.fh.fileno()
        fds = [shared.fd, s.sock.fileno()] + ([self.log_fd] if self.log_fd >= 0 else [])
        argv = [shared.fd, s.sock.fileno(), addr[0], addr[1], s.target_data_id or 0, seq,
                self.log_fd, repr(s.log.t0), shared.n, ROW, block, loop_cpu]
        # its own session: a Ctrl-C or SIGTERM to the server's group does not cut the log short;
        # it ends itself when the server is gone
        self.proc = subprocess.Popen([sys.executable, "-m", "rig.streamer", *map(str, argv)],
                                     pass_fds=fds, stdin=subprocess.DEVNULL, start_new_session=True)

    def fault(self, k):
        """Why the streamer cannot go on (one line), or None: checked every block by the loop (its
        process every CHECK_EVERY samples: Popen.poll costs the loop ~7 µs)."""
        code = self.proc.poll() if k % CHECK_EVERY == CHECK_EVERY - 1 else None
        if code is not None:
            return f"the streamer process (rig/streamer.py) ended with exit {code} mid-run"
        errno = int(self.shared.head[S.LOG_ERRNO])
        if errno:
            return f"the rig's sample log failed: {os.strerror(errno)}"
        return None

    def put(self, out):
        """The server's replies into the outbox (rig/streamer.py sends them); what does not fit
        (a full outbox, a PDU over OUT_BYTES) is returned, for the server to send itself."""
        shared, left = self.shared, []
        head, mem = shared.head, shared.map
        for data, addr in out:
            put = int(head[S.OUT_PUT])
            if left or put - int(head[S.OUT_SENT]) >= S.OUTBOX or len(data) > S.OUT_BYTES:
                left.append((data, addr))   # in order: nothing after one sent directly is queued
                continue
            at = S.OUT_AT + (put % S.OUTBOX) * S.SLOT
            ip = struct.unpack("!I", socket.inet_aton(addr[0]))[0]
            struct.pack_into("<qqq", mem, at, len(data), ip, int(addr[1]))
            mem[at + 24:at + 24 + len(data)] = data
            head[S.OUT_PUT] = put + 1
        return left

    def finish(self):
        """(next DAT sequence number, log errno or 0), once every counted row is sent and logged."""
        head = self.shared.head
        head[S.FINISHED] = 1
        try:
            self.proc.wait(STREAM_WAIT_S + self.shared.n * 2e-6)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return int(head[S.SEQ]), int(head[S.LOG_ERRNO])
