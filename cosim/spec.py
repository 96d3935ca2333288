"""The scenario's value types (one `[[fmu]]`, a connection, the reference, an expectation) and the
value checks that both the parser and `Scenario.with_*` apply.

Every check raises `ScenarioError`: one line, `<file>: <key>: <what was wrong> (<what is
accepted>)`.
"""
from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from . import references
from fmus.pmp_model._check import shown

from .errors import ScenarioError
from .fmu import ModelInfo

STEP_SIZE = 1e-4
ALGORITHMS = ("gauss-seidel", "jacobi")
TIMINGS = ("auto", "feedthrough", "state")
BOUNDS = ("max_percent", "rms_um", "max_abs_um")
SETTABLE = ("parameter", "input")
RESERVED_NAMES = ("reference", "t")
NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class FmuSpec:
    """One `[[fmu]]` entry with its parameter values merged and typed."""
    name: str
    path: Path
    model: ModelInfo
    parameters: dict = field(default_factory=dict)  # variable -> typed value
    parameter_file: Path | None = None
    timing: str = "auto"  # FMU-wide output timing
    output_timing: dict = field(default_factory=dict)  # output -> "feedthrough" | "state"

    def output_row_offset(self, output: str) -> int:
        """Recording row of an output after step k: k (0, feedthrough) or k+1 (1, state).

        auto: an output that depends on inputs (ModelStructure) is computed from the inputs of
        step k, so it is sample k; one that depends on none is the state at the end of the step."""
        mode = self.output_timing.get(output, self.timing)
        if mode == "auto":
            mode = "feedthrough" if self.model.output_depends_on_inputs(output) else "state"
        return 0 if mode == "feedthrough" else 1


@dataclass(frozen=True)
class Connection:
    source: str  # "fmu.output"
    target: str  # "fmu.input"

    @property
    def endpoints(self):
        (a, b), (c, d) = self.source.split(".", 1), self.target.split(".", 1)
        return a, b, c, d


@dataclass(frozen=True)
class ReferenceSpec:
    name: str
    signal: references.Reference
    targets: tuple = ()  # inputs that get r[k]
    ahead: tuple = ()  # inputs that get r[k+1]


@dataclass(frozen=True)
class Expectation:
    """Regression bounds on e = desired - actual (or a named error signal)."""
    index: int
    desired: str | None = None
    actual: str | None = None
    error: str | None = None
    span: str | None = None
    max_percent: float | None = None
    rms_um: float | None = None
    max_abs_um: float | None = None
    skip: float | None = None  # s; None = the reference's first period

    def bounds(self):
        return {k: getattr(self, k) for k in BOUNDS if getattr(self, k) is not None}

    def label(self):
        if self.error:
            return self.error
        return f"{self.desired} - {self.actual}"


# --- checks ---------------------------------------------------------------------------------------

def did_you_mean(name, accepted) -> str:
    """The one "did you mean" hint: "did you mean 'x'? " or ""."""
    near = difflib.get_close_matches(str(name), list(accepted), n=1)
    return f"did you mean {near[0]!r}? " if near else ""


def type_name(v):
    return {bool: "boolean", int: "integer", float: "number", str: "string", dict: "table",
            list: "array"}.get(type(v), type(v).__name__)


def unknown_keys(source, where, table, accepted):
    for key in table:
        if key not in accepted:
            raise ScenarioError(source, f"{where}.{key}" if where else key,
                                f"unknown key ({did_you_mean(key, accepted)}accepted: "
                                f"{', '.join(accepted)})")


def duration(source, key, value, h):
    """A run length: finite, > 0, a whole number of steps of h."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(source, key, f"expected a number of seconds, got {shown(value)} "
                            f"({type_name(value)})")
    d = float(value)
    if not math.isfinite(d):
        raise ScenarioError(source, key, f"{d:g} s: must be finite")
    if d <= 0:
        raise ScenarioError(source, key, f"{d:g} s must be > 0")
    n = d / h
    if abs(n - round(n)) > 1e-6:
        raise ScenarioError(source, key, f"{d:g} s is not a whole number of {h:g} s steps "
                            f"({n:.4g} steps; e.g. {round(n) * h:.10g} s)")
    return round(n) * h if abs(round(n) * h - d) < 1e-12 * max(1.0, d) else d


def reference_covers(source, sig, run_duration):
    try:
        sig.check_duration(run_duration)
    except references.ParameterError as e:
        raise ScenarioError(source, f"reference.{e.key}", e.detail) from None


def skip_within(source, key, skip, run_duration):
    """An [expect] skip must leave samples of the run to judge."""
    if skip >= run_duration:
        raise ScenarioError(source, key, f"{skip:g} s leaves nothing of the {run_duration:g} s run "
                            f"to check (expected < {run_duration:g} s)")


def driven(fname, var, drivers):
    return (f"{fname}.{var} is driven by {drivers[f'{fname}.{var}']}: a value given here would be "
            "overwritten every step (only unconnected inputs hold a given value)")


def typed_value(source, where, model: ModelInfo, var: str, value, hint=""):
    """A parameter value checked against the model description's type and causality."""
    v = model.variables.get(var)
    if v is None:
        raise ScenarioError(source, where, f"unknown variable {var!r} ("
                            f"{did_you_mean(var, model.names(SETTABLE))}{model.has(SETTABLE)}"
                            f"{hint})")
    if v.causality not in SETTABLE or v.variability == "constant":
        raise ScenarioError(source, where, f"{var!r} is {v.variability} {v.causality}: only "
                            "parameters and inputs can be given values "
                            f"({model.has(SETTABLE)})")
    checks = {"Real": (lambda x: not isinstance(x, bool) and isinstance(x, (int, float)),
                       "a number", float),
              "Integer": (lambda x: not isinstance(x, bool) and isinstance(x, int),
                          "a whole number", int),
              "Boolean": (lambda x: isinstance(x, bool), "true or false", bool),
              "String": (lambda x: isinstance(x, str), "a string", str)}
    ok, what, conv = checks[v.type]
    if not ok(value):
        raise ScenarioError(source, where, f"{var} is {v.type}: expected {what}, got "
                            f"{shown(value)} "
                            f"({type_name(value)})")
    if v.type == "Integer" and not -2**31 <= value < 2**31:
        raise ScenarioError(source, where, f"{var} is Integer: {value} is out of 32-bit range")
    return conv(value)


def signal_names(reference, fmus):
    """Every name that can be recorded: the reference, and each FMU's inputs, outputs and locals
    (Real, Integer, Boolean)."""
    names = [reference.name] if reference is not None else []
    for f in fmus:
        names.extend(f"{f.name}.{v.name}" for v in f.model.variables.values()
                     if v.causality in ("input", "output", "local") and v.type != "String")
    return names
