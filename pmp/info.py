"""`pmp info FMU`: what an FMU offers, read from its modelDescription.xml (FMI 2.0 sec. 2.2).

Every variable with its causality, type, unit, start value and description; the controller's
modes by name (read from the `mode` variable's description, which the FMU build writes from the
model core's MODES: "0 icc, 1 ibw_pid, ..."); and a warning for each feedback mode whose gains
are all 0 at their start values: PID modes need kp, ki or kd, MRAC modes need mu
(docs/export.md). Such an FMU, loaded in another tool as it is, runs that mode open loop.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

from cosim.fmu import read_model_info

FEEDBACK_GAINS = {"pid": ("kp", "ki", "kd"), "mrac": ("mu",)}  # mode name suffix -> its gains
MODE = re.compile(r"(\d+)\s+([A-Za-z_][A-Za-z0-9_]*)")


def mode_prefixes(model) -> list[str]:
    """"" for a controller FMU's own `mode`; "controller." etc. for a loop exported as one FMU
    (`pmp export`: container variables are `<instance>.<variable>`)."""
    return [n[:-len("mode")] for n in model.variables if n == "mode" or n.endswith(".mode")]


def modes_of(model, prefix="") -> dict:
    """{number: name} from the `mode` variable's description, or {} (no mode variable)."""
    v = model.variables.get(prefix + "mode")
    if v is None or not v.description:
        return {}
    text = v.description.split(":", 1)[-1]
    return {int(n): name for n, name in MODE.findall(text)}


def gain_warnings(model, values=None) -> list[str]:
    """One line for each feedback mode whose gains are all 0 (start values, or `values`)."""
    values = values or {}
    out = []
    for prefix in mode_prefixes(model):
        for number, name in modes_of(model, prefix).items():
            kind = name.rsplit("_", 1)[-1]
            gains = [prefix + g for g in FEEDBACK_GAINS.get(kind, ())
                     if prefix + g in model.variables]
            if gains and all(float(values.get(g, model.variables[g].start) or 0.0) == 0.0
                             for g in gains):
                out.append(f"warning: {prefix}mode {number} ({name}): {' = '.join(gains)} = 0: "
                           "no feedback (the loop runs open); set them, e.g. from "
                           "scenarios/gains.toml")
    return out


def _fmt(value):
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.10g}"
    return str(value).lower() if isinstance(value, bool) else str(value)


def describe(path) -> list[str]:
    """The lines `pmp info` prints."""
    model = read_model_info(path)
    lines = [f"{Path(path).name}: {model.model_name} (FMI {model.fmi_version}, co-simulation, "
             f"guid {model.guid})"]
    rows = [(v.name, v.causality, v.type, v.unit or "", _fmt(v.start), v.description or "")
            for v in model.variables.values()]
    head = ("variable", "causality", "type", "unit", "start", "description")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(5)]
    for r in [head, *rows]:
        lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths)) + "  " + r[5])
    for prefix in mode_prefixes(model):
        modes, start = modes_of(model, prefix), model.variables[prefix + "mode"].start
        if modes:
            lines.append(f"{prefix}modes: " + ", ".join(
                f"{n} {name}" + (" (start)" if n == start else "") for n, name in modes.items()))
    lines += gain_warnings(model)
    return lines


def _info(args):
    path = Path(args.fmu)
    if not path.is_file():
        what = "is a folder" if path.is_dir() else "no such file"
        raise ValueError(f"{path}: {what}; an FMU file (.fmu) is expected")
    for line in describe(path):
        print(line)
    problem = read_model_info(path).binary_problem
    if problem:  # the description reads, but the FMU cannot run here
        print(f"pmp info: error: {problem}", file=sys.stderr)
        return 1
    return 0


def add_info_parser(subparsers):
    p = subparsers.add_parser(
        "info", help="an FMU's variables (causality, unit, start, description) and modes",
        description="List an FMU's variables with causality, type, unit, start value and "
                    "description, the controller's modes by name, and warn when a feedback "
                    "mode has all its gains 0.")
    p.add_argument("fmu", metavar="FMU", help="the .fmu file")
    p.set_defaults(func=_info)
    return p
