"""What the rig server drives: the virtual platform (sim), a recording (replay) or an NI DAQ
(rig/nidaqmx_backend.py). One interface, one sample at a time (docs/model.md's timing):

    reset()      fresh run at STC_configure; afterwards output() is y[0]
    apply(u)     hold u[k] over one sample; returns y[k+1]
    output()     y now [um]
    safe()       put 0 V on the output now (stop, deregister, watchdog)
    close()
and, with a hardware watchdog armed (arm_watchdog: the DAQ's own timer, or the sim's imitation):
    kick()       the server is alive: reset the timer (the server calls it at every turn of its
                 loop, at least every quarter of the timeout, not only per sample)
    tripped()    True if the timer expired and drove 0 V since the run started

In SRT the server's software clock paces sim and replay; a backend with `paced_by_hardware`
(nidaqmx) waits for its own sample clock inside apply() instead.
"""
import time

from fmus.pmp_model import RBWPlant
from fmus.pmp_model._check import shown  # numpy scalars as numbers (the log's header)
from fmus.pmp_model.recording import DEFAULT_COLUMNS, DT, load_recording

from .hwwatchdog import SimAO
from .nidaqmx_backend import NidaqmxBackend, check_nidaqmx_config


class SimBackend:
    """The model core's RBW plant with every rig effect; defaults are PmpPlant.fmu's.

    Test hook (--set stall_at=K --set stall_ms=M): apply() of sample K of every run blocks for M
    ms, as a device or a preempted loop would (tests/rig/test_target.py)."""
    name = "sim"

    def __init__(self, parameters):
        hooks = ("stall_at", "stall_ms")
        self.stall_at = int(parameters.get("stall_at", 0)) or None
        self.stall_s = float(parameters.get("stall_ms", 0)) * 1e-3
        self.parameters = {k: v for k, v in parameters.items() if k not in hooks}
        self.plant = RBWPlant.from_parameters(**self.parameters)
        self.k = 0
        self.ao = None  # the imitated DAQ output with its hardware watchdog (arm_watchdog)

    def arm_watchdog(self, timeout_s, folder):
        """Imitate a DAQ's hardware watchdog timer (rig/hwwatchdog.py): the AO voltage in a
        shared file that a process of its own drives to 0 V when no sample kicked it within
        timeout_s; returns the line the server says."""
        self.ao = SimAO(folder, timeout_s)
        return (f"hardware watchdog (sim): the AO is {self.ao.path}, driven to 0 V by process "
                f"{self.ao.proc.pid} when this server has not run for {timeout_s * 1e3:g} ms, "
                "whatever it is doing")

    def kick(self):
        if self.ao is not None:
            self.ao.kick()

    def tripped(self):
        return self.ao is not None and self.ao.expired()

    def describe(self):
        text = ", ".join(f"{k}={shown(v)}" for k, v in sorted(self.parameters.items()))
        return f"sim (RBWPlant: {text or 'PmpPlant.fmu defaults'})"

    def reset(self):
        self.plant = RBWPlant.from_parameters(**self.parameters)
        self.k = 0
        if self.ao is not None:
            self.ao.rearm()  # a new run: the hardware is re-armed after a trip

    def apply(self, u):
        if self.k == self.stall_at and self.stall_s:
            time.sleep(self.stall_s)
        self.k += 1
        if self.ao is not None:  # what is out is the AO's: 0 V after the watchdog tripped
            u = self.ao.write(u)
        self.plant.step(u)
        return self.plant.output()

    def output(self):
        return self.plant.output()

    def safe(self):
        if self.ao is not None:
            self.ao.write(0.0)
        # the model holds no voltage between samples; the server holds u = 0 V from now on

    def close(self):
        if self.ao is not None:
            self.ao.close()
            self.ao = None


class ReplayBackend:
    """A recording (CSV or .mat, as PmpDaq.fmu reads it): y[k] is the recorded sample k, whatever
    u the master sends (u is logged). Past the end the last sample is held."""
    name = "replay"
    KEYS = ("file", "column_t", "column_u", "column_y")

    def __init__(self, options):
        unknown = set(options) - set(self.KEYS)
        if unknown:
            raise ValueError(f"replay: unknown option(s) {sorted(unknown)}; accepted are {', '.join(self.KEYS)}")
        if not options.get("file"):
            raise ValueError("replay: give the recording: [replay] file = \"...\" or --set file=PATH")
        for key, value in options.items():
            if not isinstance(value, str) or not value:
                raise ValueError(f"replay: {key} = {value!r}: a file or column name as text "
                                 f"([replay] {key} = \"...\")")
        columns = {k: options.get(f"column_{k}", DEFAULT_COLUMNS[k]) for k in ("t", "u", "y")}
        self.rec = load_recording(options["file"], columns=columns, dt=DT, check_input=False)
        self.y = self.rec.y.tolist()
        self.ended = False
        self.reset()

    def describe(self):
        return f"replay ({self.rec.source}, {len(self.y)} samples)"

    def reset(self):
        self.k = 0
        self.ended = False

    def apply(self, u):
        if self.k < len(self.y) - 1:
            self.k += 1
        else:
            self.ended = True
        return self.y[self.k]

    def output(self):
        return self.y[self.k]

    def safe(self):
        pass

    def kick(self):
        pass

    def tripped(self):
        return False

    def close(self):
        pass


def make_backend(cfg, nidaqmx_module=None):
    """The backend a checked RigConfig names (its options checked before anything is driven)."""
    if cfg.backend == "sim":
        return SimBackend(cfg.sim)
    if cfg.backend == "replay":
        return ReplayBackend(cfg.replay)
    return NidaqmxBackend(check_nidaqmx_config(cfg.nidaqmx, cfg), nidaqmx_module)
