"""The rig server's configuration: a TOML file (docs/rig.md, "Configuration"), the command line
on top, checked whole before anything is driven. Every error is one ValueError line naming the
file (or option), the key and what is accepted.

    [rig]            backend, host, port, watchdog_ms, release_ms, u_min, u_max, log_dir,
                     late_burst, spin_us, cpu, rt_priority (target mode's loop)
    [sim]            plant parameters by PmpPlant.fmu's names (d, alpha, ..., noise_std, ...)
    [replay]         file, column_t, column_u, column_y
    [nidaqmx]        see rig/nidaqmx_backend.py
"""
import inspect
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from fmus.pmp_model import PlatformExtras, RBWPlant
from fmus.pmp_model.plant import AMPLIFIER  # the amplifier's range: the default drive limits
from fmus.start_values import from_parameter_file

BACKENDS = ("sim", "replay", "nidaqmx")
SIM_PARAMETERS = tuple([n for n in inspect.signature(RBWPlant.from_parameters).parameters
                        if n not in ("cls", "dt", "extras")] + [f.name for f in fields(PlatformExtras)])
# the sim backend's test hook (rig/backends.py): a stall of stall_ms in the sample stall_at
SIM_HOOKS = ("stall_at", "stall_ms")
# PmpPlant.fmu's kinds, as its wrapper types them: an integer default (the extras' noise_seed,
# from_parameters' delay) is Integer, the rest Real
_INTEGER = {n for n, p in inspect.signature(RBWPlant.from_parameters).parameters.items()
            if isinstance(p.default, int) and not isinstance(p.default, bool)}
SIM_KINDS = {n: "real" for n in SIM_PARAMETERS} | {
    f.name: "integer" for f in fields(PlatformExtras) if f.type in (int, "int")} | {
    n: "integer" for n in _INTEGER}


@dataclass
class RigConfig:
    backend: str = "sim"
    host: str = "127.0.0.1"
    port: int = 8080
    watchdog_ms: float = 500.0    # master silent this long while running: 0 V, error state
    release_ms: float = 3000.0    # a registered master silent this long (not running) is let go
    u_min: float = AMPLIFIER["u_min"]  # V: drive limits, enforced whatever the master sends
    u_max: float = AMPLIFIER["u_max"]
    log_dir: str = "rig-logs"
    late_burst: int = 200         # target mode: this many late samples in a row: 0 V, error state
    spin_us: float = 50.0         # target mode: the last µs before a deadline are spun, not slept
    cpu: int = -1                 # target mode: pin the loop to this CPU (-1: any)
    rt_priority: int = 0          # target mode: SCHED_FIFO priority 1..99 (0: not asked)
    sim: dict = field(default_factory=dict)
    replay: dict = field(default_factory=dict)
    nidaqmx: dict = field(default_factory=dict)
    source: str = "<defaults>"

    def check(self):
        src = self.source
        if self.backend not in BACKENDS:
            raise ValueError(f"{src}: rig.backend = {self.backend!r}: accepted are {', '.join(BACKENDS)}")
        if not self.host.strip():  # '' would bind every interface: say so instead
            raise ValueError(f"{src}: rig.host = {self.host!r}: an address to listen on (127.0.0.1, the "
                             "default, is loopback only; 0.0.0.0 is every interface)")
        if not isinstance(self.port, int) or isinstance(self.port, bool) or not 1 <= self.port <= 65535:
            raise ValueError(f"{src}: rig.port = {self.port!r}: a whole number 1..65535")
        for name in ("watchdog_ms", "release_ms", "u_min", "u_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{src}: rig.{name} = {v!r}: a finite number")
            setattr(self, name, float(v))
        if self.watchdog_ms <= 0 or self.release_ms <= 0:
            raise ValueError(f"{src}: rig.watchdog_ms and rig.release_ms must be > 0")
        if not self.u_min < self.u_max:
            raise ValueError(f"{src}: rig.u_min = {self.u_min!r} must be < rig.u_max = {self.u_max!r}")
        self._check_loop(src)
        if not (self.u_min <= 0.0 <= self.u_max):
            raise ValueError(f"{src}: rig.u_min..u_max = {self.u_min!r}..{self.u_max!r} V must contain "
                             "0 V, the safe output the watchdog drives")
        if self.backend == "sim":
            check_sim_parameters(self.sim, src)
        return self


    def _check_loop(self, src):
        for name, lo, hi in (("late_burst", 1, 10**9), ("cpu", -1, 4095), ("rt_priority", 0, 99)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{src}: rig.{name} = {v!r}: a whole number {lo}..{hi}")
        v = self.spin_us
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1000:
            raise ValueError(f"{src}: rig.spin_us = {v!r}: a number of µs 0..1000")
        self.spin_us = float(v)


def check_sim_parameters(params, where):
    for name in params:
        if name not in SIM_PARAMETERS and name not in SIM_HOOKS:
            raise ValueError(f"{where}: sim parameter {name!r} is unknown; accepted are "
                             f"{', '.join(SIM_PARAMETERS)} (and the test hook {', '.join(SIM_HOOKS)})")
    for name in SIM_HOOKS:
        v = params.get(name, 0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1e9:
            raise ValueError(f"{where}: sim {name} = {v!r}: a number >= 0 (test hook)")
    params = {k: v for k, v in params.items() if k not in SIM_HOOKS}
    try:
        RBWPlant.from_parameters(**params)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: sim parameters: {exc}") from None


def _table(data, name, src):
    t = data.get(name, {})
    if not isinstance(t, dict):
        raise ValueError(f"{src}: [{name}] must be a table")
    return dict(t)


def load_config(path=None):
    """RigConfig from a TOML file (None: the defaults)."""
    cfg = RigConfig()
    if path is None:
        return cfg
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"--config {path}: no such file") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path}: not a readable TOML file ({exc})") from None
    cfg.source = str(path)
    unknown = set(data) - {"rig", "sim", "replay", "nidaqmx"}
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {sorted(unknown)}; accepted are [rig], [sim], "
                         "[replay], [nidaqmx]")
    rig = _table(data, "rig", path)
    known = {f.name for f in fields(RigConfig)} - {"sim", "replay", "nidaqmx", "source"}
    for key, value in rig.items():
        if key not in known:
            raise ValueError(f"{path}: rig.{key}: unknown key; accepted are {', '.join(sorted(known))}")
        setattr(cfg, key, value)
    cfg.sim, cfg.replay, cfg.nidaqmx = (_table(data, n, path) for n in ("sim", "replay", "nidaqmx"))
    if not isinstance(cfg.log_dir, str) or not isinstance(cfg.host, str):
        raise ValueError(f"{path}: rig.host and rig.log_dir are strings")
    if cfg.log_dir and not Path(cfg.log_dir).is_absolute():
        cfg.log_dir = str(p.parent / cfg.log_dir)
    if isinstance(cfg.replay.get("file"), str) and not Path(cfg.replay["file"]).is_absolute():
        cfg.replay["file"] = str(p.parent / cfg.replay["file"])
    return cfg


def parse_set(items):
    """--set NAME=VALUE ... -> {name: value} with TOML values (3 int, 3.0 float, true, text)."""
    out = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--set {item!r}: expected NAME=VALUE")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out[name.strip()] = value
    return out


def plant_table(path):
    """The [plant] table of a parameter file (identified.toml) as `pmp build --parameters` bakes
    it into PmpPlant.fmu (fmus.start_values.from_parameter_file, over the one reader
    files.read_fmu_tables): PmpPlant's parameters, each of its type; an error names the file.
    The combination with [sim] and --set is checked by RigConfig.check."""
    try:
        return from_parameter_file(path, {"PmpPlant": SIM_KINDS})["PmpPlant"]
    except ValueError as exc:
        raise ValueError(f"--parameters {exc}") from None


def rig_options(args, cfg):
    """Apply the command line (host, port, backend, --parameters, --set) to a loaded config."""
    for name in ("backend", "host", "port", "watchdog_ms", "log_dir", "late_burst", "cpu",
                 "rt_priority"):
        v = getattr(args, name, None)
        if v is not None:
            setattr(cfg, name, v)
    if getattr(args, "parameters", None):
        cfg.sim.update(plant_table(args.parameters))
    overrides = parse_set(getattr(args, "set", None))
    # --set goes to the chosen backend's table (an unknown backend is reported by check())
    {"replay": cfg.replay, "nidaqmx": cfg.nidaqmx}.get(cfg.backend, cfg.sim).update(overrides)
    if cfg.source == "<defaults>":
        cfg.source = "command line"
    return cfg.check()
