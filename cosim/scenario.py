"""Scenario files (TOML): parsed once into typed, validated objects that the master runs.

    name = "p_sine_10hz"            # optional; default: the file's stem
    duration = 1.0                  # s, a whole number of steps
    step_size = 1e-4                # s, optional (10 kHz)
    algorithm = "gauss-seidel"      # or "jacobi"
    stop_time_row = false           # true: one more row, t = duration (docs/master.md)
    record = ["plant.*", "r"]       # optional; default: the reference, every input and output

    [[fmu]]                         # stepped in the order listed
    name = "plant"
    path = "PmpPlant.fmu"           # relative: the caller's build dir first, then this file's dir
    parameter_file = "params.toml"  # optional: the table [plant] (the FMU's name) applies
    parameter_prefix = { bouc_wen = "" }    # optional: the tables that apply, -> name prefix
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
import fnmatch
import hashlib
import tomllib
from dataclasses import dataclass
from pathlib import Path

from fmus.build import default_build_dir as _built_fmus_dir

from . import references
from .errors import ScenarioError
from .parser import Parser
from .spec import (STEP_SIZE, Connection, Expectation, FmuSpec, ReferenceSpec, did_you_mean,
                   driven, duration, reference_covers, signal_names, typed_value)

__all__ = ["default_build_dir", "Scenario", "FmuSpec", "Connection", "ReferenceSpec",
           "Expectation", "STEP_SIZE"]


def default_build_dir(given=None) -> Path:
    """--build-dir, else fmus.build.default_build_dir() ($PMP_BUILD_DIR, else the FMU cache
    folder keyed by version and sources; never the current folder)."""
    return Path(given) if given else _built_fmus_dir()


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
    stop_time_row: bool = False  # the row at t = duration: the outputs after the last step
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
        fields = Parser(source, Path(base_dir), build_dir and Path(build_dir)).fields(
            data, default_name)
        return cls(source=source, text=text, base_dir=Path(base_dir),
                   build_dir=build_dir and Path(build_dir), **fields)

    # --- derived copies ---------------------------------------------------------------------------
    def with_parameters(self, values: dict) -> "Scenario":
        """Override parameter (or constant input) values: {"controller.mode": 3}. The copy gets a
        derived name (see `derived_name`), so its files do not overwrite the base scenario's."""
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
                                    f"({did_you_mean(fname, fmus)}FMUs: {', '.join(fmus)})")
            new[fname][var] = typed_value(self.source, where, fmus[fname].model, var, value)
            if key in self.drivers():
                raise ScenarioError(self.source, where, driven(fname, var, self.drivers()))
        if not values:
            return self
        return dataclasses.replace(self, name=self.derived_name(values), fmus=tuple(
            dataclasses.replace(f, parameters=new[f.name]) for f in self.fmus))

    def derived_name(self, changes: dict) -> str:
        """`<name>+<key>=<value>,...` (its file-safe form names the result files); long lists
        of changes become `<name>+<10 hex digits of their SHA-1>`."""
        text = ",".join(f"{k}={v!r}" if isinstance(v, str) else f"{k}={v}"
                        for k, v in changes.items())
        if len(text) > 48:
            text = hashlib.sha1(text.encode()).hexdigest()[:10]
        return f"{self.name}+{text}"

    def with_duration(self, seconds) -> "Scenario":
        d = duration(self.source, "duration (override)", seconds, self.step_size)
        if self.reference is not None:
            reference_covers(self.source, self.reference.signal, d)
        return dataclasses.replace(self, duration=d)

    def with_reference(self, **params) -> "Scenario":
        """Change reference parameters, e.g. with_reference(frequency=50)."""
        if self.reference is None:
            raise ScenarioError(self.source, "reference", "the scenario has no [reference]")
        if "kind" in params:  # the other parameters belong to a kind: override them, not it
            raise ScenarioError(self.source, "reference.kind (override)", "the kind is the "
                                "scenario's; only its parameters can be overridden")
        d = self.reference.signal.describe()
        kind = d.pop("kind")
        d.update(params)
        try:
            sig = references.make_reference(kind, d, self.base_dir)
        except references.ParameterError as e:
            raise ScenarioError(self.source, f"reference.{e.key} (override)", e.detail) from None
        reference_covers(self.source, sig, self.duration)
        changes = {f"reference.{k}": v for k, v in params.items()}
        return dataclasses.replace(self, name=self.derived_name(changes) if changes else self.name,
                                   reference=dataclasses.replace(self.reference, signal=sig))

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
        return signal_names(self.reference, self.fmus)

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
