"""The real rig through an NI DAQ and NI's `nidaqmx` package (optional: pip install
'pmp-cosim[nidaqmx]'): hardware-timed single-point AO and AI at 10 kHz (docs/rig.md).

    [nidaqmx]
    device = "Dev1"              # the AI sample clock /Dev1/ai/SampleClock also clocks the AO
    ao_channel = "Dev1/ao0"      # to the piezo amplifier's input
    ai_channel = "Dev1/ai0"      # from the displacement sensor's conditioner
    amplifier_gain = 15.0        # V at the piezo per V of AO: v_ao = u / amplifier_gain
    ao_min = 0.0                 # V: the AO range the task is created with
    ao_max = 10.0
    sensor_gain = 10.0           # um per V of AI: y = sensor_gain * v_ai + sensor_offset
    sensor_offset = 0.0          # um
    ai_min = -10.0               # V: the AI range
    ai_max = 10.0
    ai_terminal = "DIFF"         # DIFF, RSE, NRSE, PSEUDO_DIFF or DEFAULT
    rate = 10000.0               # Hz: must be the description's 1/10000 s resolution

Every key is checked (and the rig's u_min..u_max against the AO range through the gain) before a
task is created; the first thing written to the AO is 0 V.
"""
import math

DEFAULTS = {"device": "Dev1", "ao_channel": "Dev1/ao0", "ai_channel": "Dev1/ai0",
            "amplifier_gain": 15.0, "ao_min": 0.0, "ao_max": 10.0, "sensor_gain": 10.0,
            "sensor_offset": 0.0, "ai_min": -10.0, "ai_max": 10.0, "ai_terminal": "DIFF",
            "rate": 10000.0}
TERMINALS = {"DIFF": ("DIFF", "DIFFERENTIAL"), "RSE": ("RSE",), "NRSE": ("NRSE",),
             "PSEUDO_DIFF": ("PSEUDO_DIFF", "PSEUDODIFFERENTIAL"), "DEFAULT": ("DEFAULT",)}


def check_nidaqmx_config(options, rig):
    """The [nidaqmx] table completed with defaults and checked; ValueError names the key."""
    where = f"{rig.source}: [nidaqmx]"
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; accepted are {', '.join(DEFAULTS)}")
    c = {**DEFAULTS, **options}
    for key in ("device", "ao_channel", "ai_channel", "ai_terminal"):
        if not isinstance(c[key], str) or not c[key].strip():
            raise ValueError(f"{where} {key} = {c[key]!r}: a non-empty string")
    for key in ("ao_channel", "ai_channel"):
        if "/" not in c[key]:
            raise ValueError(f"{where} {key} = {c[key]!r}: a physical channel like 'Dev1/ao0'")
    for key in ("amplifier_gain", "ao_min", "ao_max", "sensor_gain", "sensor_offset", "ai_min", "ai_max", "rate"):
        v = c[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{where} {key} = {v!r}: a finite number")
        c[key] = float(v)
    if c["amplifier_gain"] <= 0 or c["sensor_gain"] == 0:
        raise ValueError(f"{where} amplifier_gain must be > 0 and sensor_gain nonzero")
    for lo, hi in (("ao_min", "ao_max"), ("ai_min", "ai_max")):
        if not c[lo] < c[hi]:
            raise ValueError(f"{where} {lo} = {c[lo]!r} must be < {hi} = {c[hi]!r}")
    if c["ai_terminal"] not in TERMINALS:
        raise ValueError(f"{where} ai_terminal = {c['ai_terminal']!r}: accepted are {', '.join(TERMINALS)}")
    if c["rate"] != 10000.0:
        raise ValueError(f"{where} rate = {c['rate']!r}: the rig's DCP resolution is 1/10000 s; use 10000")
    g = c["amplifier_gain"]
    for u, lim, inside in ((rig.u_min, "ao_min", lambda v, l: v >= l - 1e-12),
                           (rig.u_max, "ao_max", lambda v, l: v <= l + 1e-12)):
        if not inside(u / g, c[lim]):
            raise ValueError(f"{where}: rig u limit {u!r} V needs {u / g:g} V of AO at amplifier_gain {g:g}, "
                             f"outside {lim} = {c[lim]!r}; narrow rig.u_min/u_max or widen the AO range")
    if not c["ao_min"] <= 0.0 <= c["ao_max"]:
        raise ValueError(f"{where}: the AO range {c['ao_min']!r}..{c['ao_max']!r} V must contain 0 V (the safe output)")
    return c


class NidaqmxBackend:
    name = "nidaqmx"

    def __init__(self, config, nidaqmx_module=None):
        if nidaqmx_module is None:
            try:
                import nidaqmx as nidaqmx_module  # optional dependency: only when a DAQ is asked for
            except ImportError:
                raise ValueError("backend nidaqmx needs NI's nidaqmx package: "
                                 "pip install 'pmp-cosim[nidaqmx]' (and NI-DAQmx itself)") from None
        self.c, self.ni = config, nidaqmx_module
        self.ao = self.ai = self.wd = None
        self.late = 0
        try:
            self._setup()
        except Exception as exc:  # NI's DaqError (no such device, a channel in use, ...): one line
            self._abandon()
            text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            code = getattr(exc, "error_code", None)
            raise ValueError(f"nidaqmx: setting up AO {config['ao_channel']} and AI {config['ai_channel']} "
                             f"failed: {text}" + (f" (status {code})" if code is not None else "")) from None

    def describe(self):
        c = self.c
        return (f"nidaqmx (AO {c['ao_channel']} x{c['amplifier_gain']:g}, AI {c['ai_channel']} "
                f"{c['sensor_gain']:g} um/V, HW-timed single point at {c['rate']:g} Hz)")

    def _terminal(self):
        tc = self.ni.constants.TerminalConfiguration
        for name in TERMINALS[self.c["ai_terminal"]]:
            if hasattr(tc, name):
                return getattr(tc, name)
        raise ValueError(f"nidaqmx has no TerminalConfiguration for {self.c['ai_terminal']}")

    def _setup(self):
        c, ni = self.c, self.ni
        single_point = ni.constants.AcquisitionType.HW_TIMED_SINGLE_POINT
        self.ai = ni.Task("pmp_rig_ai")
        self.ai.ai_channels.add_ai_voltage_chan(c["ai_channel"], terminal_config=self._terminal(),
                                                min_val=c["ai_min"], max_val=c["ai_max"])
        self.ai.timing.cfg_samp_clk_timing(c["rate"], sample_mode=single_point)
        self.ao = ni.Task("pmp_rig_ao")
        self.ao.ao_channels.add_ao_voltage_chan(c["ao_channel"], min_val=c["ao_min"], max_val=c["ao_max"])
        # the AO updates on the AI's sample clock: u[k] out and y[k] in on one hardware edge
        self.ao.timing.cfg_samp_clk_timing(c["rate"], source=f"/{c['device']}/ai/SampleClock",
                                           sample_mode=single_point)
        self.ao.start()
        self.ao.write(0.0)
        self.ai.start()
        self._y = self._read()

    def _read(self):
        return self.c["sensor_gain"] * float(self.ai.read()) + self.c["sensor_offset"]

    def _write(self, u):
        v = u / self.c["amplifier_gain"]
        self.ao.write(min(max(v, self.c["ao_min"]), self.c["ao_max"]))

    def arm_watchdog(self, timeout_s, folder=None):
        """The device's hardware watchdog timer (an NI-DAQmx watchdog task, on the devices that
        have one): the AO goes to 0 V when this process has not kicked it for `timeout_s`,
        whatever it does (a SIGSTOP, a hang); every sample and every turn of the server's loop
        resets the timer. A device without one is said
        so: then only the server's own watchdog acts, which a stopped process cannot."""
        ni, c = self.ni, self.c
        try:
            wd = ni.system.WatchdogTask(c["device"], "pmp_rig_watchdog", timeout=timeout_s)
        except Exception as exc:  # NI's DaqError: no watchdog on this device, ...
            text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            return (f"no hardware watchdog on {c['device']} ({text}): only the server's own "
                    "watchdog acts, and it cannot while this process is stopped")
        try:
            wd.cfg_watchdog_ao_expir_states([ni.system.watchdog.AOExpirationState(
                physical_channel=c["ao_channel"], expiration_state=0.0,
                output_type=ni.constants.WatchdogAOExpirState.VOLTAGE)])
            wd.start()
        except Exception as exc:
            wd.close()
            text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            return (f"no hardware watchdog for {c['ao_channel']} ({text}): only the server's "
                    "own watchdog acts, and it cannot while this process is stopped")
        self.wd = wd
        return (f"hardware watchdog: {c['device']} drives {c['ao_channel']} to 0 V when this "
                f"server has not run for {timeout_s * 1e3:g} ms, whatever it is doing")

    def kick(self):
        if self.wd is not None:
            self.wd.reset_timer()

    def tripped(self):
        return self.wd is not None and bool(self.wd.expired)

    def reset(self):
        if self.wd is not None and self.wd.expired:  # re-armed for the new run
            self.wd.clear_expiration()
        self._write(0.0)

    def apply(self, u):
        if self.wd is not None:
            self.wd.reset_timer()
        self._write(u)
        if self.ai.wait_for_next_sample_clock():
            self.late += 1
        self._y = self._read()
        return self._y

    def output(self):
        return self._y

    def safe(self):
        self._write(0.0)

    # SRT: the hardware clock paces the rig (apply waits for the next sample clock itself)
    paced_by_hardware = True

    def _abandon(self):
        """Close the tasks a failed set-up made (the AO has written nothing but 0 V)."""
        for task in (self.ao, self.ai):
            try:
                if task is not None:
                    task.close()
            except Exception:  # the set-up's own error is the one to report
                pass
        self.ao = self.ai = self.wd = None

    def close(self):
        for task in (self.ao, self.ai, self.wd):
            if task is None:
                continue
            try:
                if task is self.ao:
                    self._write(0.0)
                task.stop()
            finally:
                task.close()
        self.ao = self.ai = self.wd = None
