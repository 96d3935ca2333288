"""PmpBridge.fmu: the real rig in place of PmpPlant.fmu, as a DCP 1.0 master (FMI 2.0 co-simulation).

The plant's interface: input u [V] (clamped to u_min..u_max before it is sent, held over the
step; a NaN is not sent: the step fails) and output y [um] (no direct feedthrough: after doStep(t, h) it is y(t+h), as the plant's;
y at the start is the rig's initial output). Parameters: host, port (the rig's DCP control
port), timeout_ms (no call waits longer), u_min, u_max, op_mode ("nrt": one STC_do_step per
communication step; "srt": the rig clocks itself at 10 kHz and each step returns its newest y),
uuid (the rig's, from its slave description; default the `pmp rig serve` one).

Initialisation registers and configures the rig and starts it (pmp_dcp.DcpMaster.start); each
doStep exchanges u for y; terminate stops and deregisters it. On a timeout, NACK, error state or
malformed reply doStep logs one fmi2Error line naming the bridge and the rig's address and
returns fmi2Discard (pythonfmu's status for False); a failed initialisation is fmi2Fatal after
the same line. See docs/rig.md.
"""
from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

import pmp_fmi_glue as glue
from pmp_dcp import PMP_RIG_UUID, DcpMaster, DcpMasterError
from pmp_dcp import pdu as P
from pmp_fmi_glue import Var  # fmus/build.py reads units and causalities from SPECS
from pmp_model import DT  # the platform's one sample time
from pmp_model.plant import AMPLIFIER  # the amplifier's range: the default limits

SPECS = [
    Var("u", "input", "real", 0.0, "V", "piezo drive voltage, clamped to u_min..u_max and sent to the rig"),
    Var("y", "output", "real", 0.0, "um", "displacement measured by the rig"),
    Var("host", "parameter", "string", "127.0.0.1", None, "the rig's DCP host (IPv4 address or name)"),
    Var("port", "parameter", "integer", 8080, None, "the rig's DCP control port (UDP)"),
    Var("timeout_ms", "parameter", "integer", 1000, None, "longest wait for the rig in any call [ms]"),
    Var("u_min", "parameter", "real", AMPLIFIER["u_min"], "V", "lower limit of the voltage sent"),
    Var("u_max", "parameter", "real", AMPLIFIER["u_max"], "V", "upper limit of the voltage sent"),
    Var("op_mode", "parameter", "string", "nrt", None, "nrt (lockstep) or srt (the rig's 10 kHz clock)"),
    Var("uuid", "parameter", "string", PMP_RIG_UUID, None, "the rig's uuid (its DCP slave description)"),
]
DEPENDENCIES = {"y": []}
OP_MODES = {"nrt": P.OP_NRT, "srt": P.OP_SRT}


class PmpBridge(Fmi2Slave):
    author = "pmp-cosim"
    description = "Bridge to the PMP rig over DCP 1.0 (UDP_IPv4): u out, y in, in place of PmpPlant"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=DT)
    SPECS = SPECS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        glue.hold_script_globals(self, kwargs)  # pythonfmu 0.7.0's findClass (docs/fmi-hosts.md)
        self.master = None
        glue.declare(self, SPECS)

    get_real, set_real = glue.get_real, glue.set_real
    get_integer, set_integer = glue.get_integer, glue.set_integer

    def _error(self, text):
        self.log(text, Fmi2Status.error)

    def _check(self):
        where = f"PmpBridge '{self.instance_name}'"
        if str(self.op_mode).lower() not in OP_MODES:
            raise ValueError(f"{where}: parameter op_mode = {self.op_mode!r}: accepted are nrt, srt")
        if not float(self.u_min) < float(self.u_max):
            raise ValueError(f"{where}: parameters u_min = {self.u_min!r}, u_max = {self.u_max!r}: "
                             "u_min must be < u_max")
        if int(self.timeout_ms) <= 0:
            raise ValueError(f"{where}: parameter timeout_ms = {self.timeout_ms!r}: must be > 0")
        if not 1 <= int(self.port) <= 65535:
            raise ValueError(f"{where}: parameter port = {self.port!r}: must be 1..65535")
        try:
            P.uuid_bytes(str(self.uuid))
        except ValueError:
            raise ValueError(f"{where}: parameter uuid = {self.uuid!r}: not a UUID") from None

    def exit_initialization_mode(self):
        try:
            self._check()
            self.master = DcpMaster(str(self.host), int(self.port), str(self.uuid),
                                    OP_MODES[str(self.op_mode).lower()], int(self.timeout_ms) * 1e-3,
                                    name=f"PmpBridge '{self.instance_name}'")
            self.y = self.master.start()
        except (ValueError, DcpMasterError) as exc:
            self._error(str(exc))
            self._close()
            raise

    def do_step(self, current_time, step_size):
        m = self.master
        if m is None:
            self._error(f"PmpBridge '{self.instance_name}': not connected to a rig")
            return False
        n = glue.substeps(self, step_size, DT)
        if n is None:
            return False
        u, lo, hi = self.u, self.u_min, self.u_max
        if u != u:  # NaN is no voltage to clamp: send nothing (the rig then stops on terminate)
            self._error(f"{m.where}: input u = nan at t = {current_time:.6g} s: not sent")
            return False
        u = hi if u > hi else lo if u < lo else u
        try:
            self.y = m.step(u, n)
        except DcpMasterError as exc:
            self._error(f"{exc} (at t = {current_time:.6g} s)")
            return False
        return True

    def terminate(self):
        m = self.master
        if m is not None and not m.dead:
            try:
                m.stop()
            except DcpMasterError as exc:
                self.log(f"{exc} (while stopping)", Fmi2Status.warning)
        self._close()

    def _close(self):
        if self.master is not None:
            self.master.close()
            self.master = None

    def _get_fmu_state(self):
        raise RuntimeError(f"PmpBridge '{self.instance_name}': a rig's state cannot be saved or restored")

    def _set_fmu_state(self, state):
        raise RuntimeError(f"PmpBridge '{self.instance_name}': a rig's state cannot be saved or restored")
