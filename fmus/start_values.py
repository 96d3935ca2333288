"""Start values baked into the FMUs at build time (issue 9.3; docs/fmi-hosts.md, "Start values").

An FMU used in another tool starts from its model description's start values, and a host that
sets none (fmusim, fmpy's simulate_fmu) runs with the values the FMU's own code starts from. So
the build writes the same values into both: `start` in modelDescription.xml and a JSON file in
the FMU's resources that the glue reads when it declares the variables. The model core's own
defaults are not touched.

- PmpController's default: the frozen tuned gains of scenarios/gains.toml (kp, ki, kd of the IBW
  PID, mu of the IBW MRAC); the IBW parameters d', alpha', beta', gamma' are the core's, the
  paper's values. Modes 1-5 then feed back in any tool.
- `pmp build --parameters FILE`: a parameter file's FMU tables ([plant] for PmpPlant,
  [controller] for PmpController: the instance names the scenarios use, docs/master.md) over
  those. As in the master: scalars must be the FMU's parameters; arrays and nested tables
  ([plant.fit]) are descriptive and skipped.
"""
import re
from pathlib import Path

from .pmp_model import MODES, PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS, Controller, RBWPlant
from .pmp_model.files import read_fmu_tables

GAINS_FILE = Path(__file__).resolve().parent.parent / "scenarios" / "gains.toml"
# FMU -> its table in a parameter file
TABLES = {"PmpPlant": "plant", "PmpController": "controller"}
# FMU -> the core's constructor its script calls: what it refuses, the FMU could not instantiate
CORE = {"PmpPlant": RBWPlant.from_parameters, "PmpController": Controller.from_parameters}
# PmpController parameter -> (gains.toml table, key)
FROZEN = {"kp": ("ibw_pid", "kp"), "ki": ("ibw_pid", "ki"), "kd": ("ibw_pid", "kd"),
          "mu": ("ibw_mrac", "mu")}
# `pmp build --gains FILE --mode NAME`: the gains of that controller (its table in the file)
MODE_GAINS = {"ibw_pid": ("kp", "ki", "kd"), "ipi_pid": ("kp", "ki", "kd"),
              "rdi_pid": ("kp", "ki", "kd"), "ibw_mrac": ("mu",), "rdi_mrac": ("mu",)}
# PmpController's indexed PI parameters pi_r[i], pi_w[i] -> the core's lists (their defaults)
_INDEXED = re.compile(r"^(pi_r|pi_w)\[(\d+)\]$")
_PI_DEFAULTS = {"pi_r": PI_DEFAULT_THRESHOLDS, "pi_w": PI_DEFAULT_WEIGHTS}


def core_arguments(values):
    """A PmpController's FMU values as the core's constructor takes them: pi_r[i], pi_w[i]
    folded into the pi_r, pi_w lists (the FMU script does the same)."""
    out = {k: v for k, v in values.items() if not _INDEXED.match(k)}
    for k, v in values.items():
        m = _INDEXED.match(k)
        if m:
            lst = out.setdefault(m.group(1), [float(x) for x in _PI_DEFAULTS[m.group(1)]])
            if 1 <= int(m.group(2)) <= len(lst):
                lst[int(m.group(2)) - 1] = v
    return out


def frozen_gains(path=GAINS_FILE, mode=None):
    """{kp, ki, kd, mu} from the gains file, or {} when it is not there (an installed package).
    mode (a MODE_GAINS name): that controller's gains over the default ones (FROZEN), and
    "mode" its number, so that the FMU runs it from its start values."""
    if mode is not None and mode not in MODE_GAINS:
        raise ValueError(f"--mode {mode!r}: a feedback controller is expected; accepted: "
                         + ", ".join(MODE_GAINS))
    if not Path(path).exists():
        if path == GAINS_FILE:
            return {}
        raise ValueError(f"{path}: no such gains file (`pmp tune -o FILE` writes one)")
    chosen = dict(FROZEN, **{k: (mode, k) for k in MODE_GAINS.get(mode, ())})
    data = read_fmu_tables(path, sorted({table for table, _ in chosen.values()}))
    out = {"mode": MODES[mode]} if mode is not None else {}
    for name, (table, key) in chosen.items():
        value = data[table].get(key)
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ValueError(f"{path}: [{table}] {key} must be a number")
        out[name] = float(value)
    # as the FMU will make its model from them: a NaN or infinite gain baked in as the start value
    # would leave an FMU that no tool can initialise with its defaults
    try:
        CORE["PmpController"](**out)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    return out


def from_parameter_file(path, parameters):
    """{FMU name: {parameter: value}} from a parameter file's FMU tables (files.read_fmu_tables:
    the one reader). A file with none of the tables of the FMUs being built is refused: it
    would set nothing.

    parameters: {FMU name: {parameter name: "real" | "integer"}} of the FMUs being built."""
    built = {fmu: table for fmu, table in TABLES.items() if fmu in parameters}
    if not built:
        raise ValueError(f"{path}: sets " + ", ".join(f"[{t}] of {f}" for f, t in TABLES.items())
                         + "; none of these FMUs is being built")
    data = read_fmu_tables(path, built.values(), require="any")
    return {fmu: {key: _typed(path, table, fmu, key, value, parameters[fmu])
                  for key, value in data[table].items()}
            for fmu, table in built.items() if table in data}


def _typed(path, table, fmu, key, value, kinds):
    """value as `fmu`'s parameter `key`; kinds: {parameter: "real" | "integer"} of the FMU."""
    kind = kinds.get(key)
    if kind is None:
        raise ValueError(f"{path}: [{table}] {key}: not a parameter of {fmu}; accepted: "
                         + ", ".join(kinds))
    # as the master types a scenario's value (cosim.spec.typed_value): an Integer takes a TOML
    # integer in 32 bits (3, not 3.0), a Real any number but NaN (the core refuses NaN for every
    # parameter: a baked start="nan" gives an FMU that cannot instantiate); a boolean is neither
    ok = (isinstance(value, int) and -2**31 <= value < 2**31 if kind == "integer"
          else isinstance(value, (int, float)) and value == value) and not isinstance(value, bool)
    if not ok:
        what = "an integer (32-bit, 3 not 3.0)" if kind == "integer" else "a number, not NaN"
        raise ValueError(f"{path}: [{table}] {key} = {value!r}: {fmu} takes {what}")
    return int(value) if kind == "integer" else float(value)


def start_values(names, parameters, parameter_file=None, gains_file=None, mode=None):
    """{FMU name: {parameter: start value}} to bake into the FMUs `names`: the frozen gains, a
    parameter file's FMU tables over them, then a gains file's gains (`pmp build --gains`,
    with `mode`: that controller's, see frozen_gains)."""
    out = {n: {} for n in names}
    if "PmpController" in out:
        out["PmpController"].update(frozen_gains())
    if parameter_file is not None:
        for fmu, values in from_parameter_file(parameter_file, parameters).items():
            out[fmu].update(values)
            _check(fmu, out[fmu], f"{parameter_file}: [{TABLES[fmu]}]")
    if (gains_file is not None or mode is not None) and "PmpController" in out:
        out["PmpController"].update(frozen_gains(gains_file or GAINS_FILE, mode))
        _check("PmpController", out["PmpController"], f"{gains_file or GAINS_FILE}:")
    return out


def _check(fmu, values, where):
    """The values together, as the FMU's script will make its model (beta > |gamma|, ...)."""
    try:
        CORE[fmu](**(core_arguments(values) if fmu == "PmpController" else values))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where} {e}") from None
