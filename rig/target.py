"""Target mode: the closed loop on the rig (docs/rig.md, "Target mode").

The master (`pmp run SCENARIO --on-rig HOST:PORT`, rig/onrig.py) configures, over DCP 1.0, a
controller (the parameters PmpController.fmu takes, one CFG_parameter each) and the whole
reference; at RUNNING the rig runs controller and backend I/O in one loop at 10 kHz and streams
each sample back in blocks. This module is the profile both ends share and the rig's loop:

    vr 1          y, Float64 output (initialisation scope: y[0])
    vr 10         the record: Binary output of blocks of up to CFG_steps samples, ROW floats a
                  sample (k, y[k+1], u[k], u applied, e, ym, kc, lateness ns, busy ns)
    vr 90         samples N, UInt32 parameter
    vr 91         reference r[0..N], Binary parameter, in chunks: u32 first index + float64s
    vr 100 + i    the controller's parameters (Controller.from_parameters' names, in its order):
                  mode Int32, lists (pi_r, pi_w) Binary float64s, the others Float64

The controller is the model core's own `controller_step` under engine.jit, in a one-sample loop
generated and cached on disk as the fast engine's are (engine.loopgen; the FMU's to 1e-12).
The loop (TargetLoop.run) takes each sample at its absolute deadline (cosim.realtime.Pacer),
calls the backend as every backend is called (`apply(u)`, the sim backend too), and sends a
block every BLOCK samples, when it also reads what the master sent (its heartbeat, STC_stop).
"""
import inspect
import struct
import time

import numpy as np

from cosim.realtime import Pacer, lock_memory, realtime_process
from engine import loopgen, models
from fmus.pmp_dcp import pdu as P
from fmus.pmp_model import Controller
from fmus.pmp_model.linear import DT

Y_VR, RECORD_VR, SAMPLES_VR, REFERENCE_VR, PARAMETER_VR0 = 1, 10, 90, 91, 100
ROW = 9
BLOCK = 10          # samples a block: 1 ms at 10 kHz
CHUNK = 1024        # reference samples a CFG_parameter
PERIOD_NS = round(DT * 1e9)
LOG_MARGIN_NS = 20_000   # a log row is written only this long before a deadline's spin starts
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
        self.rows = np.zeros((n, ROW))
        self.sent = self.logged = 0
        self.done = 0
        self.ended = None   # why the loop ended before N samples (None: it ran them all)
        lock_memory()  # now (STC_prepare), not when the loop starts: it faults in every page
        # compiled (or loaded) for these argument types now, not in the loop's first sample
        self.loop(np.zeros((2, len(_COL))), 0, 1, *[a.copy() if isinstance(a, np.ndarray) else a
                                                   for a in self.args])

    def run(self, server):
        s, cfg = server, server.cfg
        pacer = Pacer(PERIOD_NS, self.n, int(cfg.spin_us * 1e3))
        with realtime_process(None if cfg.cpu < 0 else cfg.cpu, cfg.rt_priority) as notes:
            self._start(s, pacer, notes, s.backend.output())
            try:
                outcome = self._samples(s, pacer)
            finally:  # the rows the loop had no time to log
                self._log_rows(s, pacer)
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
        loop, args, buf, rows, block = self.loop, self.args, self.buf, self.rows, self.block
        u_min, u_max, burst_limit = cfg.u_min, cfg.u_max, cfg.late_burst
        wd_samples = max(1, round(cfg.watchdog_ms * 1e-3 / DT))
        last_rx, last_rx_k, burst = slave.last_rx, 0, 0
        y = backend.output()
        clock = time.monotonic_ns
        late_hw = getattr(backend, "late", 0)
        slack = pacer.spin_ns + LOG_MARGIN_NS
        for k in range(self.n):
            if hw:  # the DAQ's clock paces apply(); deadlines from the first sample on
                start = clock()
                if k == 0:
                    pacer.t0 = start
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
                if late and lateness <= PERIOD_NS:
                    lateness = PERIOD_NS + 1
            else:
                late = lateness > PERIOD_NS
            rows[k] = (k, y, u, ua, e, ym, kc, lateness, busy)
            s.k, s.u, self.done = k + 1, ua, k + 1
            self._log_rows(s, pacer, pacer.deadline(k + 1) - slack)
            burst = burst + 1 if late else 0
            if burst >= burst_limit:
                self._send(s)
                return ("fault", f"late burst ({burst} samples in a row started more than one "
                        f"period late, late_burst {burst_limit}; last {lateness / 1e3:.0f} us)", False)
            if self.done % block and self.done != self.n:
                continue
            self._send(s)
            if self.done == self.n:
                return None   # the master's STC_stop is handled by the server's loop
            s.poll()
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
        s.log.event(0, 0.0, y, f"target start: {self.n} samples, deadline k at wall_s "
                    f"{t0 * 1e-9 - s.log.t0:.6f} + k * {DT}")

    def _send(self, s):
        """Send the samples since the last block: one DAT of the record."""
        a, b = self.sent, self.done
        if b > a:
            s.send_block(self.rows[a:b])
            self.sent = b

    def _log_rows(self, s, pacer, until=None):
        """The samples run but not yet logged go to the log (wall_s: each one's start), while the
        clock is before `until` (ns; None: all): the loop logs in its slack before a deadline's
        spin, not in a sample's time."""
        t0 = pacer.t0 * 1e-9 - s.log.t0
        clock, rows = time.monotonic_ns, self.rows
        while self.logged < self.done and (until is None or clock() < until):
            row = rows[self.logged]
            k = self.logged
            s.log.sample(k, row[2], row[3], row[1], wall=t0 + (k * PERIOD_NS + row[7]) * 1e-9)
            self.logged += 1
