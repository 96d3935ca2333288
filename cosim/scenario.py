"""Scenario files (TOML): parsed once into typed, validated objects that the master runs.

    name = "p_sine_10hz"            # optional; default: the file's stem
    duration = 1.0                  # s, a whole number of steps
    step_size = 1e-4                # s, optional (10 kHz)
    algorithm = "gauss-seidel"      # or "jacobi"
    record = ["plant.*", "r"]       # optional; default: the reference, every input and output

    [[fmu]]                         # stepped in the order listed
    name = "plant"
    path = "PmpPlant.fmu"           # relative: the caller's build dir first, then this file's dir
    parameter_file = "params.toml"  # optional: tables [bouc_wen] d = ... from identification
    parameter_prefix = { bouc_wen = "" }    # optional: table -> prefix of the FMU's names
    output_timing = "auto"          # or "feedthrough" / "state", or { y = "state" }
    [fmu.parameters]                # applied after the parameter file
    tau = 1e-3

    [[connection]]
    from = "plant.y"
    to = "controller.y"

    [reference]
    kind = "sine"                   # and its parameters (cosim.references)
    amplitude = 18.0
    frequency = 10.0
    to = "controller.r"             # one input or a list
    ahead = "controller.r_next"     # optional: gets r[k+1]; found by name if not given

    [expect]                        # or [[expect]] for several
    actual = "plant.y"              # e = desired - actual; desired defaults to the reference
    max_percent = 5.0
    rms_um = 0.5

Every error is one line: `<file>: <key>: <what was wrong> (<what is accepted>)`.
"""
from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from . import references
from .errors import ScenarioError
from .fmu import ModelInfo, read_model_info

STEP_SIZE = 1e-4
ALGORITHMS = ("gauss-seidel", "jacobi")
TIMINGS = ("auto", "feedthrough", "state")
TOP_KEYS = ("name", "description", "duration", "step_size", "algorithm", "record", "fmu",
            "connection", "reference", "expect")
FMU_KEYS = ("name", "path", "parameters", "parameter_file", "parameter_prefix", "output_timing")
CONNECTION_KEYS = ("from", "to")
REFERENCE_KEYS = ("kind", "name", "to", "ahead")
EXPECT_KEYS = ("desired", "actual", "error", "span", "max_percent", "rms_um", "max_abs_um",
               "skip")
BOUNDS = ("max_percent", "rms_um", "max_abs_um")
SETTABLE = ("parameter", "input")
FIT_FIGURES = ("rms_um", "max_percent")  # fit quality in identification parameter files
RESERVED_NAMES = ("reference", "t")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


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


@dataclass(frozen=True)
class Scenario:
    """A validated scenario; `with_*` return validated copies."""
    source: str
    text: str
    name: str
    duration: float
    fmus: tuple
    connections: tuple = ()
    reference: ReferenceSpec | None = None
    record: tuple | None = None
    expect: tuple = ()
    step_size: float = STEP_SIZE
    algorithm: str = "gauss-seidel"
    description: str = ""
    base_dir: Path = Path(".")
    build_dir: Path | None = None

    # --- construction -----------------------------------------------------------------------------
    @classmethod
    def load(cls, path, build_dir=None) -> "Scenario":
        """Read and validate a scenario file; FMU paths resolve against build_dir, then the file."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as e:
            raise ScenarioError(path, "", f"cannot read the scenario ({e.strerror or e})") from None
        return cls.from_text(text, source=str(path), base_dir=path.parent, build_dir=build_dir,
                             default_name=path.stem)

    @classmethod
    def from_text(cls, text, source="<scenario>", base_dir=".", build_dir=None,
                  default_name="scenario") -> "Scenario":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ScenarioError(source, "", f"not valid TOML: {e}") from None
        return _Parser(source, Path(base_dir), build_dir and Path(build_dir)).scenario(
            data, text, default_name)

    # --- derived copies ---------------------------------------------------------------------------
    def with_parameters(self, values: dict) -> "Scenario":
        """Override parameter (or constant input) values: {"controller.mode": 3}."""
        fmus = {f.name: f for f in self.fmus}
        new = {name: dict(f.parameters) for name, f in fmus.items()}
        for key, value in values.items():
            where = f"override {key}"
            if not isinstance(key, str) or "." not in key:
                raise ScenarioError(self.source, where, "expected 'fmu.variable' "
                                    f"(FMUs: {', '.join(fmus)})")
            fname, var = key.split(".", 1)
            if fname not in fmus:
                raise ScenarioError(self.source, where, f"unknown FMU {fname!r} "
                                    f"(FMUs: {', '.join(fmus)})")
            new[fname][var] = _typed_value(self.source, where, fmus[fname].model, var, value)
            if key in self.drivers():
                raise ScenarioError(self.source, where, _driven(fname, var, self.drivers()))
        return dataclasses.replace(self, fmus=tuple(
            dataclasses.replace(f, parameters=new[f.name]) for f in self.fmus))

    def with_duration(self, duration) -> "Scenario":
        d = _duration(self.source, "duration (override)", duration, self.step_size)
        if self.reference is not None:
            _check_reference_duration(self.source, self.reference.signal, d)
        return dataclasses.replace(self, duration=d)

    def with_reference(self, **params) -> "Scenario":
        """Change reference parameters, e.g. with_reference(frequency=50)."""
        if self.reference is None:
            raise ScenarioError(self.source, "reference", "the scenario has no [reference]")
        d = self.reference.signal.describe()
        kind = d.pop("kind")
        d.update(params)
        try:
            sig = references.make_reference(kind, d, self.base_dir)
        except references.ParameterError as e:
            raise ScenarioError(self.source, f"reference.{e.key} (override)", e.detail) from None
        _check_reference_duration(self.source, sig, self.duration)
        return dataclasses.replace(self, reference=dataclasses.replace(self.reference,
                                                                        signal=sig))

    def with_name(self, name) -> "Scenario":
        return dataclasses.replace(self, name=str(name))

    # --- queries ----------------------------------------------------------------------------------
    def drivers(self) -> dict:
        """Driven input -> what drives it (an output, the reference, or the reference ahead)."""
        d = {c.target: c.source for c in self.connections}
        if self.reference is not None:
            d.update({t: self.reference.name for t in self.reference.targets})
            d.update({t: f"{self.reference.name}[k+1]" for t in self.reference.ahead})
        return d

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.step_size))

    def fmu(self, name) -> FmuSpec:
        for f in self.fmus:
            if f.name == name:
                return f
        raise KeyError(name)

    def skip_seconds(self, exp: Expectation | None = None) -> float:
        """Transient left out of the metrics: the expectation's skip, else the first period."""
        if exp is not None and exp.skip is not None:
            return exp.skip
        return self.reference.signal.period if self.reference is not None else 0.0

    def signal_names(self):
        """Every name that can be recorded: the reference, and each FMU's inputs, outputs and
        locals (Real, Integer, Boolean)."""
        names = []
        if self.reference is not None:
            names.append(self.reference.name)
        for f in self.fmus:
            for v in f.model.variables.values():
                if v.causality in ("input", "output", "local") and v.type != "String":
                    names.append(f"{f.name}.{v.name}")
        return names

    def recorded_names(self):
        """The signals to record, in order: the `record` patterns (or the reference and every
        input and output), then any signal an expectation needs."""
        all_names = self.signal_names()
        if self.record is None:
            out = [self.reference.name] if self.reference is not None else []
            for f in self.fmus:
                for v in f.model.variables.values():
                    if v.causality in ("input", "output") and v.type != "String":
                        out.append(f"{f.name}.{v.name}")
        else:
            out = []
            for pattern in self.record:
                for n in all_names:
                    if fnmatch.fnmatchcase(n, pattern) and n not in out:
                        out.append(n)
        for x in self.expect:  # the metrics need their signals whatever `record` says
            for n in (x.desired, x.actual, x.error, x.span):
                if n is not None and n not in out:
                    out.append(n)
        return out


# --- parsing --------------------------------------------------------------------------------------

def _type_name(v):
    return {bool: "boolean", int: "integer", float: "number", str: "string", dict: "table",
            list: "array"}.get(type(v), type(v).__name__)


def _unknown_keys(source, where, table, accepted):
    for key in table:
        if key not in accepted:
            near = difflib.get_close_matches(key, accepted, n=1)
            hint = f"did you mean {near[0]!r}? " if near else ""
            raise ScenarioError(source, f"{where}.{key}" if where else key,
                                f"unknown key ({hint}accepted: {', '.join(accepted)})")


def _duration(source, key, value, h):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(source, key, f"expected a number of seconds, got {value!r} "
                            f"({_type_name(value)})")
    d = float(value)
    if not math.isfinite(d) or d <= 0:
        raise ScenarioError(source, key, f"{d:g} s must be > 0")
    n = d / h
    if abs(n - round(n)) > 1e-6:
        raise ScenarioError(source, key, f"{d:g} s is not a whole number of {h:g} s steps "
                            f"({n:.4g} steps; e.g. {round(n) * h:.10g} s)")
    return round(n) * h if abs(round(n) * h - d) < 1e-12 * max(1.0, d) else d


def _check_reference_duration(source, sig, duration):
    try:
        sig.check_duration(duration)
    except references.ParameterError as e:
        raise ScenarioError(source, f"reference.{e.key}", e.detail) from None


def _driven(fname, var, drivers):
    return (f"{fname}.{var} is driven by {drivers[f'{fname}.{var}']}: a value given here would be "
            "overwritten every step (only unconnected inputs hold a given value)")


def _typed_value(source, where, model: ModelInfo, var: str, value):
    """A parameter value checked against the model description's type and causality."""
    v = model.variables.get(var)
    if v is None:
        names = model.names(SETTABLE)
        near = difflib.get_close_matches(var, names, n=1)
        hint = f"did you mean {near[0]!r}? " if near else ""
        raise ScenarioError(source, where, f"unknown variable {var!r} ({hint}"
                            f"{model.has(SETTABLE)})")
    if v.causality not in SETTABLE or v.variability == "constant":
        raise ScenarioError(source, where, f"{var!r} is {v.variability} {v.causality}: only "
                            "parameters and inputs can be given values "
                            f"({model.has(SETTABLE)})")
    if v.type == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(source, where, f"{var} is Real: expected a number, got "
                                f"{value!r} ({_type_name(value)})")
        return float(value)
    if v.type == "Integer":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(source, where, f"{var} is Integer: expected a whole number, got "
                                f"{value!r} ({_type_name(value)})")
        if not -2**31 <= value < 2**31:
            raise ScenarioError(source, where, f"{var} is Integer: {value} is out of 32-bit range")
        return int(value)
    if v.type == "Boolean":
        if not isinstance(value, bool):
            raise ScenarioError(source, where, f"{var} is Boolean: expected true or false, got "
                                f"{value!r} ({_type_name(value)})")
        return value
    if not isinstance(value, str):
        raise ScenarioError(source, where, f"{var} is String: expected a string, got {value!r} "
                            f"({_type_name(value)})")
    return value


class _Parser:
    def __init__(self, source, base_dir: Path, build_dir: Path | None):
        self.source = source
        self.base_dir = base_dir
        self.build_dir = build_dir

    def err(self, key, message):
        return ScenarioError(self.source, key, message)

    def need(self, table, key, where, types, what):
        if key not in table:
            raise self.err(f"{where}.{key}" if where else key, f"missing (expected {what})")
        return self.typed(table[key], f"{where}.{key}" if where else key, types, what)

    def typed(self, value, key, types, what):
        if isinstance(value, bool) and bool not in types:
            ok = False
        else:
            ok = isinstance(value, types)
        if not ok:
            raise self.err(key, f"expected {what}, got {value!r} ({_type_name(value)})")
        return value

    def string_list(self, value, key, what="a string or a list of strings"):
        if isinstance(value, str):
            return (value,)
        if isinstance(value, list) and all(isinstance(x, str) for x in value):
            return tuple(value)
        raise self.err(key, f"expected {what}, got {value!r} ({_type_name(value)})")

    # -- top level
    def scenario(self, data, text, default_name):
        _unknown_keys(self.source, "", data, TOP_KEYS)
        name = self.typed(data.get("name", default_name), "name", (str,), "a string")
        description = self.typed(data.get("description", ""), "description", (str,), "a string")
        h = self.typed(data.get("step_size", STEP_SIZE), "step_size", (int, float), "a number")
        if not (h > 0 and math.isfinite(h)):
            raise self.err("step_size", f"{h!r} must be > 0")
        h = float(h)
        if "duration" not in data:
            raise self.err("duration", "missing (expected the run's length in seconds)")
        duration = _duration(self.source, "duration", data["duration"], h)
        algorithm = self.typed(data.get("algorithm", "gauss-seidel"), "algorithm", (str,),
                               "a string")
        if algorithm not in ALGORITHMS:
            raise self.err("algorithm", f"{algorithm!r} is not one of {', '.join(ALGORITHMS)}")
        raw_fmus = data.get("fmu")
        if raw_fmus is None:
            raise self.err("fmu", "missing: at least one [[fmu]] entry (name, path)")
        if not isinstance(raw_fmus, list) or not raw_fmus:
            raise self.err("fmu", "expected an array of tables: [[fmu]] entries")
        fmus = []
        for i, t in enumerate(raw_fmus):
            fmus.append(self.fmu(i, t, [f.name for f in fmus]))
        by_name = {f.name: f for f in fmus}
        connected: dict = {}
        connections = []
        raw_conns = data.get("connection", [])
        if not isinstance(raw_conns, list):
            raise self.err("connection", "expected an array of tables: [[connection]] entries")
        for i, t in enumerate(raw_conns):
            connections.append(self.connection(i, t, by_name, connected))
        reference = None
        if "reference" in data:
            reference = self.reference(data["reference"], by_name, connected, duration)
        for i, f in enumerate(fmus):
            for var in f.parameters:
                if f"{f.name}.{var}" in connected:
                    raise self.err(f"fmu[{i}].parameters.{var}", _driven(f.name, var, connected))
        sc = Scenario(source=self.source, text=text, name=name, duration=duration,
                      fmus=tuple(fmus), connections=tuple(connections), reference=reference,
                      step_size=h, algorithm=algorithm, description=description,
                      base_dir=self.base_dir, build_dir=self.build_dir)
        if reference is not None and reference.name in by_name:
            raise self.err("reference.name", f"{reference.name!r} is also an FMU's name")
        names = sc.signal_names()
        record = None
        if "record" in data:
            record = self.string_list(data["record"], "record",
                                      "a list of signal names or patterns")
            for j, pattern in enumerate(record):
                if not any(fnmatch.fnmatchcase(n, pattern) for n in names):
                    raise self.err(f"record[{j}]", f"{pattern!r} matches no signal "
                                   f"({self.known(names)})")
        expect = ()
        if "expect" in data:
            raw = data["expect"]
            many = isinstance(raw, list)
            items = raw if many else [raw]
            expect = tuple(self.expectation(j, t, names, reference, many)
                           for j, t in enumerate(items))
        return dataclasses.replace(sc, record=record, expect=expect)

    def known(self, names, limit=14):
        return "signals: " + ", ".join(names[:limit]) + (", ..." if len(names) > limit else "")

    # -- [[fmu]]
    def fmu(self, i, t, taken):
        where = f"fmu[{i}]"
        if not isinstance(t, dict):
            raise self.err(where, "expected a table ([[fmu]] with name and path)")
        _unknown_keys(self.source, where, t, FMU_KEYS)
        name = self.need(t, "name", where, (str,), "a name such as \"plant\"")
        if not _NAME.match(name) or name in RESERVED_NAMES:
            raise self.err(f"{where}.name", f"{name!r}: expected letters, digits and _ (not "
                           "starting with a digit, no dots), and not "
                           f"{' or '.join(RESERVED_NAMES)}")
        if name in taken:
            raise self.err(f"{where}.name",
                           f"{name!r} is already the name of fmu[{taken.index(name)}]")
        path = self.resolve_fmu(self.need(t, "path", where, (str,), "the path of a .fmu file"),
                                f"{where}.path")
        try:
            model = read_model_info(path)
        except Exception as e:
            raise self.err(f"{where}.path", f"{path}: not a readable FMI 2.0 co-simulation FMU "
                           f"({e})") from None
        if not str(model.fmi_version).startswith("2."):
            raise self.err(f"{where}.path", f"{path}: FMI {model.fmi_version}; this master runs "
                           "FMI 2.0 co-simulation FMUs")
        params = {}
        pfile = None
        prefix = None
        if "parameter_prefix" in t:
            prefix = self.typed(t["parameter_prefix"], f"{where}.parameter_prefix", (dict,),
                                "a table: { table = \"prefix\" }")
            for k, v in prefix.items():
                self.typed(v, f"{where}.parameter_prefix.{k}", (str,), "a prefix string")
        if "parameter_file" in t:
            pfile = self.base_dir / self.typed(t["parameter_file"], f"{where}.parameter_file",
                                               (str,), "a path")
            params.update(self.parameter_file(pfile, prefix, model, f"{where}.parameter_file"))
        elif prefix is not None:
            raise self.err(f"{where}.parameter_prefix", "given without parameter_file")
        table = self.typed(t.get("parameters", {}), f"{where}.parameters", (dict,),
                           "a table of variable = value")
        for var, value in table.items():
            params[var] = _typed_value(self.source, f"{where}.parameters.{var}", model, var, value)
        timing, per_output = "auto", {}
        if "output_timing" in t:
            raw = t["output_timing"]
            key = f"{where}.output_timing"
            if isinstance(raw, str):
                if raw not in TIMINGS:
                    raise self.err(key, f"{raw!r} is not one of {', '.join(TIMINGS)}")
                timing = raw
            elif isinstance(raw, dict):
                for out, mode in raw.items():
                    if out not in model.outputs:
                        raise self.err(f"{key}.{out}", f"unknown output "
                                       f"({model.has(('output',))})")
                    if mode not in TIMINGS:
                        raise self.err(f"{key}.{out}", f"{mode!r} is not one of "
                                       f"{', '.join(TIMINGS)}")
                    per_output[out] = mode
            else:
                raise self.err(key, f"expected one of {', '.join(TIMINGS)} or a table "
                               "{ output = \"state\" }")
        return FmuSpec(name=name, path=path, model=model, parameters=params, parameter_file=pfile,
                       timing=timing, output_timing=per_output)

    def resolve_fmu(self, given, key):
        p = Path(given)
        if p.is_absolute():
            tried = [p]
        else:
            tried = ([self.build_dir / p] if self.build_dir is not None else []) + \
                    [self.base_dir / p]
        for c in tried:
            if c.is_file():
                return c
        where = ", ".join(str(c.parent) or "." for c in tried)
        raise self.err(key, f"FMU file not found: {given!r} (looked in {where})")

    def parameter_file(self, path, prefix, model, key):
        """Identification results: TOML tables of name = value, each table's names prefixed.

        With parameter_prefix only the tables it maps are applied. Inside a table, arrays (ARX
        coefficients) and fit figures (rms_um, max_percent) are skipped; any other name must be a
        variable of the FMU.
        """
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as e:
            raise self.err(key, f"{path}: cannot read ({e.strerror or e})") from None
        except tomllib.TOMLDecodeError as e:
            raise self.err(key, f"{path}: not valid TOML: {e}") from None
        out = {}
        tables = {k: v for k, v in data.items() if isinstance(v, dict)}
        if prefix is not None:
            for tname in prefix:
                if tname not in tables:
                    raise self.err(f"{key[:-len('parameter_file')]}parameter_prefix.{tname}",
                                   f"{path} has no table [{tname}] (tables: "
                                   f"{', '.join(tables) or 'none'})")
        for tname, table in tables.items():
            if prefix is not None and tname not in prefix:
                continue  # tables the scenario does not map (e.g. fit figures) are not applied
            pre = "" if prefix is None else prefix[tname]
            for name, value in table.items():
                if isinstance(value, dict):
                    raise self.err(key, f"{path}: [{tname}.{name}]: nested tables are not "
                                   "parameters")
                if isinstance(value, list) or name in FIT_FIGURES:
                    continue  # arrays (ARX coefficients) and fit figures describe, not set
                var = pre + name
                where = f"{key}: {path}: [{tname}] {name}" + (f" -> {var!r}" if pre else "")
                if var not in model.variables:
                    near = difflib.get_close_matches(var, model.names(SETTABLE), n=1)
                    hint = f"did you mean {near[0]!r}? " if near else ""
                    raise ScenarioError(self.source, where, f"unknown variable {var!r} ({hint}"
                                        f"{model.has(SETTABLE)}; map tables to prefixes with "
                                        "parameter_prefix)")
                out[var] = _typed_value(self.source, where, model, var, value)
        return out

    # -- [[connection]]
    def endpoint(self, text, key, by_name, causality):
        if "." not in text:
            raise self.err(key, f"{text!r}: expected 'fmu.variable' (FMUs: {', '.join(by_name)})")
        fname, var = text.split(".", 1)
        f = by_name.get(fname)
        if f is None:
            raise self.err(key, f"{text!r}: unknown FMU {fname!r} (FMUs: {', '.join(by_name)})")
        v = f.model.variables.get(var)
        if v is None or v.causality != causality:
            names = f.model.names((causality,))
            near = difflib.get_close_matches(var, names, n=1)
            hint = f"did you mean {near[0]!r}? " if near else ""
            has = f.model.has((causality,))
            if v is None:
                raise self.err(key, f"unknown {causality} {var!r} of {fname} ({hint}{has})")
            a = "an" if v.causality[0] in "aeiou" else "a"
            raise self.err(key, f"{var!r} of {fname} is {a} {v.causality} variable, not an "
                           f"{causality} ({hint}{has})")
        if v.type == "String":
            raise self.err(key, f"{text}: String variables cannot be connected")
        return f, v

    def connection(self, i, t, by_name, connected):
        where = f"connection[{i}]"
        if not isinstance(t, dict):
            raise self.err(where, "expected a table with from and to")
        _unknown_keys(self.source, where, t, CONNECTION_KEYS)
        src = self.need(t, "from", where, (str,), "an output, \"fmu.variable\"")
        dst = self.need(t, "to", where, (str,), "an input, \"fmu.variable\"")
        _, sv = self.endpoint(src, f"{where}.from", by_name, "output")
        _, dv = self.endpoint(dst, f"{where}.to", by_name, "input")
        if sv.type != dv.type:
            raise self.err(f"{where}.to", f"{dst} is {dv.type}, {src} is {sv.type}: types must "
                           "match")
        if dst in connected:
            raise self.err(f"{where}.to", f"{dst} is already driven by {connected[dst]}")
        connected[dst] = src
        return Connection(src, dst)

    # -- [reference]
    def reference(self, t, by_name, connected, duration):
        if not isinstance(t, dict):
            raise self.err("reference", "expected a table: [reference] kind = ..., to = ...")
        kind = self.need(t, "kind", "reference", (str,),
                         f"one of {', '.join(references.KINDS)}")
        name = self.typed(t.get("name", "r"), "reference.name", (str,), "a signal name")
        if not _NAME.match(name):
            raise self.err("reference.name", f"{name!r}: expected letters, digits and _")
        params = {k: v for k, v in t.items() if k not in REFERENCE_KEYS}
        try:
            sig = references.make_reference(kind, params, self.base_dir)
        except references.ParameterError as e:
            raise self.err(f"reference.{e.key}", e.detail) from None
        _check_reference_duration(self.source, sig, duration)
        if "to" not in t:
            raise self.err("reference.to", "missing (expected the input(s) it drives, "
                           "e.g. \"controller.r\")")
        targets = self.string_list(t["to"], "reference.to")
        ahead = self.string_list(t["ahead"], "reference.ahead") if "ahead" in t else None

        def claim(inputs, field, driver):
            """Each input the reference drives: a Real input, not driven by anything else."""
            for j, dst in enumerate(inputs):
                key = f"reference.{field}[{j}]" if len(inputs) > 1 else f"reference.{field}"
                _, v = self.endpoint(dst, key, by_name, "input")
                if v.type != "Real":
                    raise self.err(key, f"{dst} is {v.type}: the reference is Real")
                if dst in connected:
                    raise self.err(key, f"{dst} is already driven by {connected[dst]}")
                connected[dst] = driver

        claim(targets, "to", name)
        if ahead is None:
            # an unconnected input named r_next on an FMU the reference drives gets r[k+1]
            auto = []
            for dst in targets:
                f = by_name[dst.split(".", 1)[0]]
                cand = f"{f.name}.r_next"
                v = f.model.variables.get("r_next")
                if v is not None and v.causality == "input" and v.type == "Real" \
                        and cand not in connected and cand not in auto:
                    auto.append(cand)
            ahead = tuple(auto)
        claim(ahead, "ahead", f"{name}[k+1]")
        return ReferenceSpec(name=name, signal=sig, targets=targets, ahead=tuple(ahead))

    # -- [expect]
    def expectation(self, j, t, names, reference, many):
        where = f"expect[{j}]" if many else "expect"
        if not isinstance(t, dict):
            raise self.err(where, "expected a table of bounds")
        _unknown_keys(self.source, where, t, EXPECT_KEYS)
        vals = {}
        for k in ("desired", "actual", "error", "span"):
            if k in t:
                vals[k] = self.typed(t[k], f"{where}.{k}", (str,), "a signal name")
                if vals[k] not in names:
                    raise self.err(f"{where}.{k}", f"unknown signal {vals[k]!r} "
                                   f"({self.known(names)})")
        for k in BOUNDS + ("skip",):
            if k in t:
                v = self.typed(t[k], f"{where}.{k}", (int, float), "a number")
                if not (math.isfinite(v) and v >= 0):
                    raise self.err(f"{where}.{k}", f"{v!r} must be >= 0")
                vals[k] = float(v)
        if "error" in vals:
            if "actual" in vals:
                raise self.err(f"{where}.actual", "give either error or desired/actual")
            if "span" not in vals and "desired" not in vals and reference is None:
                raise self.err(f"{where}.span", "missing: the signal whose range scales "
                               "max_percent")
        else:
            if "actual" not in vals:
                raise self.err(f"{where}.actual", "missing (the measured signal, e.g. "
                               "\"plant.y\"; or give error)")
            if "desired" not in vals:
                if reference is None:
                    raise self.err(f"{where}.desired", "missing (there is no [reference])")
                vals["desired"] = reference.name
        if not any(k in vals for k in BOUNDS):
            raise self.err(where, f"no bound given (expected one of {', '.join(BOUNDS)})")
        if "error" in vals and "desired" not in vals and "span" not in vals:
            vals["span"] = reference.name
        return Expectation(index=j, **vals)
