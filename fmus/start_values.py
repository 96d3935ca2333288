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
from pathlib import Path

from .pmp_model import Controller, RBWPlant
from .pmp_model.files import read_fmu_tables

GAINS_FILE = Path(__file__).resolve().parent.parent / "scenarios" / "gains.toml"
# FMU -> its table in a parameter file
TABLES = {"PmpPlant": "plant", "PmpController": "controller"}
# FMU -> the core's constructor its script calls: what it refuses, the FMU could not instantiate
CORE = {"PmpPlant": RBWPlant.from_parameters, "PmpController": Controller.from_parameters}
# PmpController parameter -> (gains.toml table, key)
FROZEN = {"kp": ("ibw_pid", "kp"), "ki": ("ibw_pid", "ki"), "kd": ("ibw_pid", "kd"),
          "mu": ("ibw_mrac", "mu")}


def frozen_gains(path=GAINS_FILE):
    """{kp, ki, kd, mu} from the gains file, or {} when it is not there (an installed package)."""
    if not Path(path).exists():
        return {}
    data = read_fmu_tables(path, sorted({table for table, _ in FROZEN.values()}))
    out = {}
    for name, (table, key) in FROZEN.items():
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


def start_values(names, parameters, parameter_file=None):
    """{FMU name: {parameter: start value}} to bake into the FMUs `names`."""
    out = {n: {} for n in names}
    if "PmpController" in out:
        out["PmpController"].update(frozen_gains())
    if parameter_file is not None:
        for fmu, values in from_parameter_file(parameter_file, parameters).items():
            out[fmu].update(values)
            # the values together, as the FMU's script will make its model (beta > |gamma|, ...)
            try:
                CORE[fmu](**out[fmu])
            except ValueError as e:
                raise ValueError(f"{parameter_file}: [{TABLES[fmu]}] {e}") from None
    return out
