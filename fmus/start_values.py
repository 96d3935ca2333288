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
import tomllib
from pathlib import Path

GAINS_FILE = Path(__file__).resolve().parent.parent / "scenarios" / "gains.toml"
# FMU -> its table in a parameter file
TABLES = {"PmpPlant": "plant", "PmpController": "controller"}
# PmpController parameter -> (gains.toml table, key)
FROZEN = {"kp": ("ibw_pid", "kp"), "ki": ("ibw_pid", "ki"), "kd": ("ibw_pid", "kd"),
          "mu": ("ibw_mrac", "mu")}


def _read_toml(path):
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not TOML ({exc})") from None


def frozen_gains(path=GAINS_FILE):
    """{kp, ki, kd, mu} from the gains file, or {} when it is not there (an installed package)."""
    if not Path(path).exists():
        return {}
    data = _read_toml(path)
    out = {}
    for name, (table, key) in FROZEN.items():
        value = data.get(table, {}).get(key)
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ValueError(f"{path}: [{table}] {key} must be a number")
        out[name] = float(value)
    return out


def from_parameter_file(path, parameters):
    """{FMU name: {parameter: value}} from a parameter file's FMU tables.

    parameters: {FMU name: {parameter name: "real" | "integer"}} of the FMUs being built."""
    data = _read_toml(path)
    out = {}
    for fmu, table in TABLES.items():
        if fmu not in parameters or not isinstance(data.get(table), dict):
            continue
        values = {}
        for key, value in data[table].items():
            if isinstance(value, (dict, list)):
                continue
            kind = parameters[fmu].get(key)
            if kind is None:
                raise ValueError(f"{path}: [{table}] {key}: not a parameter of {fmu}; accepted: "
                                 + ", ".join(parameters[fmu]))
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or (kind == "integer" and value != int(value)):
                raise ValueError(f"{path}: [{table}] {key} = {value!r}: {fmu} takes "
                                 f"{'an integer' if kind == 'integer' else 'a number'}")
            values[key] = int(value) if kind == "integer" else float(value)
        out[fmu] = values
    return out


def start_values(names, parameters, parameter_file=None):
    """{FMU name: {parameter: start value}} to bake into the FMUs `names`."""
    out = {n: {} for n in names}
    if "PmpController" in out:
        out["PmpController"].update(frozen_gains())
    if parameter_file is not None:
        for fmu, values in from_parameter_file(parameter_file, parameters).items():
            out[fmu].update(values)
    return out
