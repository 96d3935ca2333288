"""`pmp rig serve`: the rig as a DCP 1.0 slave over UDP_IPv4 (docs/rig.md).

One socket, one thread: DAT u and the STC_do_step after it are read in arrival order (so u[k] is
applied to step k). The protocol is `fmus.pmp_dcp.Slave`; this module adds what a rig needs
whatever the master does:

- u is clamped to [u_min, u_max] before the backend sees it (the log keeps both values);
- watchdog: a master silent for watchdog_ms while the rig runs gets 0 V and ERROR_HANDLING ->
  ERROR_RESOLVED (NRT: measured on the wall clock to within the poll's precision; SRT: counted in
  the rig's own samples, so 0 V is out within watchdog_ms plus one sample);
- a hardware watchdog (the DAQ's timer, or the sim's imitation in a process of its own) is
  kicked at every turn of the loop, at least every quarter of watchdog_ms, and with every
  sample: it acts only when this process does not run (SIGSTOP, a hang); a trip found when it
  runs again puts the run in ERROR_RESOLVED with a line saying so, never 0 V in silence;
- one master at a time (a second STC_register gets a NACK), a master silent for release_ms
  while not running is let go so that the next one can register;
- every sample applied and measured is written to the rig's own log (rig/log.py).

NRT: one STC_do_step(n) = n samples. SRT: the rig clocks itself at 10 kHz once RUNNING (software
clock, or the DAQ's sample clock), applies the last u received and sends y after every sample.
Target mode (an SRT run configured with a controller and a reference, rig/target.py): the rig
runs the closed loop itself and streams the samples back in blocks.
"""
import signal
import socket
import time

from fmus.pmp_dcp import Slave, rig_info
from fmus.pmp_dcp import pdu as P
from fmus.pmp_model.linear import DT  # the platform's one sample time

from . import target as T
from .log import SampleLog

class BackendError(RuntimeError):
    """The backend failed while serving (NI's DaqError, a device unplugged): one line; the server
    stops with 0 V out and the run's log marked incomplete."""


DRIVING = {P.SYNCHRONIZING, P.SYNCHRONIZED, P.RUNNING, P.COMPUTING, P.COMPUTED, P.SENDING_D}


class _Hooks:
    """The model side of the slave: limits, backend, log."""

    def __init__(self, server):
        self.s = server

    def check(self):
        """STC_prepare: a target configuration (controller parameters, reference, the record
        output) is decoded and its controller made now; the DCP error code if it cannot run."""
        s = self.s
        s.target = None
        slave = s.slave
        record = [d for d, vr in slave.outputs.items() if vr == T.RECORD_VR]
        if not slave.parameters and not record:
            return 0
        if not slave.parameters or not record or slave.op_mode != P.OP_SRT:
            s.say("target mode refused: it needs SRT, the controller's parameters and the record output")
            return P.E_INCOMPLETE
        try:
            values, n, r = T.decode_configuration(slave.parameters)
            s.target = T.TargetLoop(values, n, r, slave.steps[record[0]])
        except ValueError as exc:
            s.say(f"target mode refused: {exc}")
            return P.E_PAYLOAD
        finally:  # making the controller's loop may take seconds (its first compile): not silence
            slave.last_rx = time.monotonic()
        s.target_data_id = record[0]
        return 0

    def configure(self):
        s = self.s
        s.backend.reset()
        s.k, s.u = 0, 0.0
        s.target_ran = False
        path = s.log.start([f"pmp rig: {s.backend.describe()}",
                            f"master {s.slave.master[0]}:{s.slave.master[1]}, op mode "
                            f"{P.OP_MODE_NAMES.get(s.slave.op_mode, '?')}, u limits {s.cfg.u_min!r}..{s.cfg.u_max!r} V, "
                            f"watchdog {s.cfg.watchdog_ms:g} ms, dt {DT} s"])
        s.log.event(0, 0.0, s.backend.output(), "start")
        s.say(f"run {s.log.runs}: log {path}")

    def step(self, u_cmd):
        s = self.s
        cfg = s.cfg
        u = cfg.u_max if u_cmd > cfg.u_max else cfg.u_min if u_cmd < cfg.u_min else u_cmd
        if u != u:  # NaN from a master: the safe value
            u = 0.0
        y = s.apply(u, s.k)
        s.log.sample(s.k, u_cmd, u, y)
        s.k += 1
        s.u = u
        return y

    def output(self):
        return self.s.backend.output()

    def safe(self, reason):
        s = self.s
        s.backend.safe()
        s.slave.u = 0.0
        s.u = 0.0
        s.log.event(s.k, 0.0, s.backend.output(), reason)


class RigServer:
    def __init__(self, cfg, backend, say=None):
        self.cfg, self.backend = cfg, backend
        self.say = say or (lambda text: None)
        info = rig_info(cfg.port)
        info.parameters = {vr: kind for vr, (_, kind) in T.PARAMETERS.items()}  # target mode
        info.block_vr = T.RECORD_VR
        self.slave = Slave(info, _Hooks(self))
        self.log = SampleLog(cfg.log_dir)
        self.k, self.u = 0, 0.0
        self.stopping = False       # then why: a signal's name or --duration
        self.watchdog_fired = 0
        self.sent_errors = 0
        self.srt = {"ticks": 0, "misses": 0, "misses_1ms": 0, "max_late_s": 0.0}
        self.target, self.target_ran, self.target_data_id = None, False, None
        self.kick, self.tripped = backend.kick, backend.tripped  # every backend has both
        self.turn_s = min(0.25, cfg.watchdog_ms * 1e-3 / 4)  # the loop's longest wait: a kick
        self.outbox = None   # target mode: the loop's replies to the master, sent by its streamer
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((cfg.host, cfg.port))
        except OSError as exc:
            self.sock.close()
            raise ValueError(f"cannot listen on udp {cfg.host}:{cfg.port} ({exc.strerror or exc}); "
                             "choose another --port or --host") from None

    # ---- plumbing ---------------------------------------------------------------------------
    def apply(self, u, k):
        """The backend's one call a sample (NRT, SRT and target mode alike)."""
        try:
            return self.backend.apply(u)
        except Exception as exc:  # the device's own error type: named in one line, not a traceback
            text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise BackendError(f"{self.backend.name} backend failed at sample {k}: {text}") from exc

    def _send(self, out):
        if self.outbox is not None:  # target mode's loop: its replies go out from rig/streamer.py
            out = self.outbox(out)
        for data, addr in out:
            try:
                self.sock.sendto(data, addr)
            except OSError:
                self.sent_errors += 1

    def _handle(self, data, addr):
        self._send(self.slave.handle(data, addr))

    def _recv(self, until, precise):
        """One datagram before `until` (monotonic s), or None. precise: spin the last 1.5 ms."""
        sock = self.sock
        remaining = until - time.monotonic()
        if remaining > 0.002 or not precise:
            sock.settimeout(max(remaining - (0.0015 if precise else 0.0), 0.0) or 1e-6)
            try:
                return sock.recvfrom(65536)
            except (socket.timeout, BlockingIOError):
                if not precise:
                    return None
            except OSError:
                return None
        sock.setblocking(False)
        try:
            while time.monotonic() < until:
                try:
                    return sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    pass
                except OSError:
                    return None
        finally:
            sock.setblocking(True)
        return None

    # ---- timers -----------------------------------------------------------------------------
    def _watchdog(self, silent_text, what="watchdog"):
        self.watchdog_fired += 1
        self.say(f"{what}: {silent_text}; output 0 V, ERROR_RESOLVED")
        self._send(self.slave.fault(f"{what} ({silent_text})"))
        self.slave.last_rx = time.monotonic()
        self.slave.orphaned = True  # a new master may register at once

    def hw_trip_text(self):
        return (f"this server did not run for {self.cfg.watchdog_ms:g} ms (stopped, hung or "
                f"starved of CPU) and the AO went to 0 V before sample {self.k}")

    def _hw_check(self):
        """While driving: a hardware watchdog trip is a fault of the run, said in one line."""
        if self.slave.state in DRIVING and self.tripped():
            self._watchdog(self.hw_trip_text(), "hardware watchdog tripped")
            return True
        return False

    def _timers(self, now):
        st = self.slave.state
        if st == P.ALIVE:
            return None
        silent = now - self.slave.last_rx
        if st in DRIVING:
            wd = self.cfg.watchdog_ms * 1e-3
            if silent >= wd:
                self._watchdog(f"master silent {silent * 1e3:.3f} ms > watchdog_ms {self.cfg.watchdog_ms:g}")
                return self.slave.last_rx + self.cfg.release_ms * 1e-3
            return self.slave.last_rx + wd
        if silent >= self.cfg.release_ms * 1e-3:
            self.say(f"master {self.slave.master[0]}:{self.slave.master[1]} silent "
                     f"{silent * 1e3:.0f} ms in {P.state_name(st)}: released")
            self.log.event(self.k, 0.0, self.backend.output(), f"released in {P.state_name(st)}")
            self._send(self.slave.release())
            self.backend.safe()
            return None
        return self.slave.last_rx + self.cfg.release_ms * 1e-3

    # ---- loops ------------------------------------------------------------------------------
    def serve(self, duration=None):
        end = None if duration is None else time.monotonic() + duration
        try:
            while not self.stopping:
                if self.slave.running_realtime and self.target is None:
                    self._realtime()
                    continue
                if self.slave.running_realtime and not self.target_ran:
                    self.target_ran = True
                    self.target.run(self)
                    continue
                now = time.monotonic()
                if end is not None and now >= end:
                    self.stopping = "--duration"
                    break
                self.kick()  # this process runs: the hardware watchdog is not its master's
                self._hw_check()
                deadline = self._timers(now)
                until = min(x for x in (deadline, now + self.turn_s, end) if x is not None)
                precise = deadline is not None and until == deadline and self.slave.state in DRIVING
                got = self._recv(until, precise)
                if got is not None:
                    self.kick()
                    self._hw_check()  # a trip while stopped is said before the datagram acts
                    self._handle(*got)
        finally:
            self.close()

    def _realtime(self):
        """SRT: the rig's own 10 kHz clock (or the DAQ's), the watchdog counted in samples."""
        sock, slave, log = self.sock, self.slave, self.log
        hw = getattr(self.backend, "paced_by_hardware", False)
        wd_ticks = max(1, round(self.cfg.watchdog_ms * 1e-3 / DT))
        tick = last_rx_tick = 0
        last_rx = slave.last_rx
        t0 = due = time.monotonic()
        stats = self.srt
        sock.setblocking(False)
        try:
            while slave.running_realtime and not self.stopping:
                while True:
                    try:
                        data, addr = sock.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        continue
                    self._handle(data, addr)
                if not slave.running_realtime:
                    break
                if tick & 63 == 0 and self._hw_check():  # the samples kick it: a trip is a stall
                    break
                if slave.last_rx != last_rx:
                    last_rx, last_rx_tick = slave.last_rx, tick
                elif tick - last_rx_tick > wd_ticks:
                    self._watchdog(f"master silent {tick - last_rx_tick} samples > watchdog_ms "
                                   f"{self.cfg.watchdog_ms:g} ({wd_ticks} samples); last master PDU before "
                                   f"sample {self.k - (tick - last_rx_tick)}")
                    break
                self._send(slave.tick())
                tick += 1
                if hw:
                    continue
                due += DT
                now = time.monotonic()
                late = now - due
                if late > DT:
                    # a deadline missed by more than a sample: count it and take up the clock from
                    # now (the samples of the gap are not made up in a burst, as a DAQ would not)
                    stats["misses"] += 1
                    if late > 1e-3:
                        stats["misses_1ms"] += 1
                    if late > stats["max_late_s"]:
                        stats["max_late_s"] = late
                    due = now
                while time.monotonic() < due:
                    pass
        finally:
            sock.setblocking(True)
            stats["ticks"] += tick
            elapsed = time.monotonic() - t0
            log.event(self.k, self.u, self.backend.output(),
                      f"srt end: {tick} samples in {elapsed:.6f} s, {stats['misses']} late by more "
                      f"than one sample, {stats['misses_1ms']} by more than 1 ms, max late "
                      f"{stats['max_late_s'] * 1e6:.0f} us")

    # ---- target mode (rig/target.py calls these from its loop) ---------------------------------
    def poll(self):
        """Handle every datagram already queued (the master's heartbeat, STC_stop, ...)."""
        sock = self.sock
        sock.setblocking(False)
        try:
            while True:
                try:
                    data, addr = sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    return
                except OSError:
                    continue
                self._handle(data, addr)
        finally:
            sock.setblocking(True)

    def target_fault(self, reason, watchdog=False):
        """A late burst or the watchdog in target mode: 0 V, ERROR_HANDLING -> ERROR_RESOLVED."""
        if watchdog:
            self.watchdog_fired += 1
        self.say(f"{reason}; output 0 V, ERROR_RESOLVED")
        self._send(self.slave.fault(reason))
        self.slave.last_rx = time.monotonic()
        self.slave.orphaned = watchdog  # after a watchdog trip a new master may register at once

    def end_target(self, text):
        """The target run's N samples are done: 0 V until the master stops the rig."""
        self.backend.safe()
        self.slave.u = self.u = 0.0
        self.log.event(self.k, 0.0, self.backend.output(), f"{text}: 0 V")

    def close(self):
        try:
            self.backend.safe()
            if self.slave.state not in (P.ALIVE, P.STOPPED):  # a master's run is cut short
                why = self.stopping or "error"
                self.log.event(self.k, 0.0, self.backend.output(),
                               f"server stopped ({why}) in {P.state_name(self.slave.state)}: 0 V, run incomplete")
            self.backend.close()
        finally:
            try:
                self.log.close()
            finally:
                self.sock.close()


def install_signal_handlers(server):
    def stop(signum, frame):
        server.stopping = signal.Signals(signum).name  # the log's stop event names it
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, stop)
