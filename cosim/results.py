"""A run's recording: signals at 10 kHz, its metadata, the paper's metrics; its files are a result
set (cosim/resultset.py: <name>.csv, .mat and the manifest .json, written as one unit).
"""
from __future__ import annotations

import datetime
import functools
import platform
from importlib.metadata import PackageNotFoundError, version
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fmus.pmp_model.metrics import error_figures  # the one definition of the paper's figures

from .errors import ScenarioError
from .plan import Plan
from .resultset import FORMATS, read_set, write_set
from .scenario import Scenario


@functools.lru_cache(maxsize=None)  # importlib.metadata parses the METADATA file: ~0.8 ms a call
def package_version(name="pmp-cosim"):
    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True)
class Metrics:
    """The paper's error figures (docs/master.md, "Metrics and expectations"; docs/model.md):
    MAX % = 100 max|e| / (max r - min r); RMS = sqrt(mean(e^2))."""
    max_percent: float
    rms_um: float
    max_abs_um: float
    samples: int
    skipped: int

    def as_dict(self):
        return {"max_percent": self.max_percent, "rms_um": self.rms_um,
                "max_abs_um": self.max_abs_um, "samples": self.samples, "skipped": self.skipped}

    def __str__(self):
        return (f"MAX {self.max_percent:.4g} %  RMS {self.rms_um:.4g} µm  "
                f"max|e| {self.max_abs_um:.4g} µm  ({self.samples} samples after {self.skipped})")


@dataclass(frozen=True)
class Shortfall:
    """One expectation not met (or a scenario that could not be run)."""
    scenario: str
    what: str
    value: float | None = None
    bound: float | None = None
    detail: str = ""

    def __str__(self):
        if self.value is None:
            return f"{self.scenario}: {self.what}: {self.detail}"
        return (f"{self.scenario}: {self.what} = {self.value:.4g} exceeds {self.bound:g}"
                + (f" ({self.detail})" if self.detail else ""))

    def as_dict(self):
        return {"scenario": self.scenario, "what": self.what, "value": self.value,
                "bound": self.bound, "detail": self.detail}


class Result:
    """Recorded signals (`signals[name]`, numpy arrays; `t`), metadata, metrics, files.

    Made from a matrix `data` (one column a signal) or from `columns` (one array a signal, e.g.
    views of a run's buffer: Result.from_run); `data` and `t` are then built when first asked
    for (a 200 s run's recording is 176 MB: its copy cost more than the run's loop)."""

    def __init__(self, scenario, names, data, metadata, complete=True, *, columns=None):
        self.scenario = scenario  # None for a loaded set whose scenario cannot be rebuilt
        self.names = list(names)
        if columns is None:
            columns = [data[:, i] for i in range(len(self.names))]
            self._n = data.shape[0]
        else:
            self._n = len(columns[0]) if len(columns) else 0
        self._data = data
        self._t = None
        self._step = float(metadata.get("step_size") or scenario.step_size)
        self.signals = dict(zip(self.names, columns))
        self.metadata = metadata
        self.complete = complete
        self.paths = {}  # {format: path} of the files the last write() wrote

    @property
    def n(self):
        return self._n

    @property
    def t(self):
        """Sample times k * step_size (s)."""
        if self._t is None:
            self._t = np.arange(self._n) * self._step
        return self._t

    @property
    def data(self):
        """The recording as one matrix (n, signals), column-major: each signal contiguous."""
        if self._data is None:
            self._data = np.empty((self._n, len(self.names)), order="F")
            for i, name in enumerate(self.names):
                self._data[:, i] = self.signals[name]
        return self._data

    @classmethod
    def from_run(cls, sc, plan, buf, n, *, complete, stopped, guids=None, wall, loop_wall,
                 warnings=0, brief=False):
        """The n recorded samples of a run's buffer (row 1 + k = sample k): views of it when it
        is column-major (the fast engine's, which no run reuses), else copies (the master's
        row-major one, also when it has one column: views of that one crashed the process at
        exit, in the suite, after the in-process fixture FMUs had run on it). brief: the metadata
        a sweep's run needs (names, samples, times, the real-time factor), not the scenario's
        text, parameters, versions and alignment (a sweep makes thousands)."""
        names = sc.recorded_names()
        cols = [plan.column(name) for name in names]
        if buf.flags.f_contiguous and not buf.flags.c_contiguous:
            columns = [buf[1 + off:1 + off + n, col] for col, off in cols]
            data = None
        else:
            data = np.empty((n, len(names)), order="F")
            for i, (col, off) in enumerate(cols):
                data[:, i] = buf[1 + off:1 + off + n, col]
            columns = None
        meta = {"scenario": sc.name, "scenario_file": sc.source, "complete": complete,
                "stopped": stopped, "samples": n, "samples_planned": sc.n_steps,
                "step_size": sc.step_size, "wall_time_s": wall,
                "real_time_factor": (n * sc.step_size / loop_wall) if loop_wall > 0 else None}
        if not brief:
            meta = _full_metadata(meta, sc, plan, names, guids or {}, warnings)
        meta["signals"] = names
        if not brief:
            meta["scenario_text"] = sc.text
        return cls(sc, names, data, meta, complete=complete, columns=columns)

    @classmethod
    def empty(cls, sc):
        """The run of `sc` with no samples: the names and metadata its set would have (the
        .mat's field names are checked on it before the run, cosim/resultset.run_into_set)."""
        plan = Plan(sc)
        buf = np.zeros((2 + sc.stop_time_row, plan.ncols))
        return cls.from_run(sc, plan, buf, 0, complete=False, stopped=None, wall=0.0,
                            loop_wall=0.0)

    # --- metrics ----------------------------------------------------------------------------------
    def metrics(self, actual=None, desired=None, *, error=None, span=None, skip=None) -> Metrics:
        """Error figures of e = desired - actual (or the signal `error`), MAX % scaled by the range
        of `span` (default: desired). desired defaults to the reference; skip (s) defaults to the
        reference's first period (the transient). With no arguments: the first [expect]."""
        sc = self.scenario
        if sc is None:
            return self._metrics_without_scenario(actual, desired, error, span, skip)
        if actual is None and error is None:
            if not sc.expect:
                raise ValueError("metrics: name the actual signal (e.g. actual='plant.y') or "
                                 "give the scenario an [expect]")
            x = sc.expect[0]
            actual, desired, error, span = x.actual, x.desired, x.error, x.span
            skip = x.skip if skip is None else skip
        if desired is None and sc.reference is not None and error is None:
            desired = sc.reference.name
        for name in (actual, desired, error, span):
            if name is not None and name not in self.signals:
                raise KeyError(f"metrics: {name!r} was not recorded (recorded: "
                               f"{', '.join(self.names)})")
        e = (self.signals[error] if error is not None
             else self.signals[desired] - self.signals[actual])
        scale = self.signals[span or desired or (sc.reference.name if sc.reference else None)]
        skip_s = sc.skip_seconds() if skip is None else float(skip)
        k0 = int(round(skip_s / sc.step_size))
        mx, rms = error_figures(e, scale, skip=k0)
        return Metrics(mx, rms, float(np.max(np.abs(e[k0:]))), len(e) - k0, k0)

    def metrics_for(self, x) -> Metrics:
        """The figures an [expect] entry `x` bounds: its signals, its skip (else the first
        period)."""
        return self.metrics(x.actual, x.desired, error=x.error, span=x.span,
                            skip=self.scenario.skip_seconds(x))

    def _metrics_without_scenario(self, actual, desired, error, span, skip):
        ref = (self.metadata.get("reference") or {}).get("name")
        if (actual is None and error is None) or skip is None or (desired or error or ref) is None:
            raise ValueError("metrics: this result's scenario could not be rebuilt: name actual "
                             "(or error), desired and skip (s)")
        e = (self.signals[error] if error is not None
             else self.signals[desired or ref] - self.signals[actual])
        k0 = int(round(float(skip) / float(self.metadata["step_size"])))
        mx, rms = error_figures(e, self.signals[span or desired or ref], skip=k0)
        return Metrics(mx, rms, float(np.max(np.abs(e[k0:]))), len(e) - k0, k0)

    def check(self):
        """Shortfalls against the scenario's [expect] bounds (empty: all met)."""
        out = []
        sc = self.scenario
        if not self.complete:
            out.append(Shortfall(sc.source, "run", detail=f"incomplete: "
                                 f"{self.metadata.get('stopped')}"))
            return out
        for x in sc.expect:
            where = f"expect[{x.index}]" if len(sc.expect) > 1 else "expect"
            try:
                m = self.metrics_for(x)
            except ValueError as e:
                out.append(Shortfall(sc.source, where, detail=str(e)))
                continue
            for key, bound in x.bounds().items():
                value = getattr(m, key)
                if not (value <= bound):  # NaN fails too
                    out.append(Shortfall(sc.source, f"{where}.{key}", value, bound,
                                         f"e = {x.label()}"))
        return out

    # --- files ------------------------------------------------------------------------------------
    def write(self, out_dir, formats=FORMATS, name=None):
        """Write the result set <name>[.incomplete].{csv,mat,json} into out_dir as one unit
        (cosim/resultset.py); returns {format: path}."""
        self.paths = write_set(self, out_dir, formats, name)
        return dict(self.paths)

    @classmethod
    def load(cls, path) -> "Result":
        """A written result set (any of its files, or <folder>/<name>), after checking every file
        against the manifest (OutputError if they do not match). Its scenario is rebuilt from the
        recorded text and FMU paths when they still load, else it is None (then `metrics` needs
        its signals and skip named)."""
        meta, names, data = read_set(path)
        try:
            dirs = {str(Path(f["path"]).parent) for f in meta["fmus"].values()}
            source = meta["scenario_file"]
            sc = Scenario.from_text(meta["scenario_text"], source=source,
                                    base_dir=Path(source).parent,
                                    build_dir=dirs.pop() if len(dirs) == 1 else None)
            sc = _as_run(sc, meta).with_name(meta["scenario"])
        except (ScenarioError, KeyError, TypeError):
            sc = None
        res = cls(sc, names, data, meta, complete=bool(meta.get("complete")))
        res.paths = {fmt: Path(path).parent / f["name"] for fmt, f in meta["files"].items()}
        return res


def _full_metadata(brief, sc, plan, names, guids, warnings):
    """A run's metadata (the manifest's): what Result.from_run(brief=True) gives and the scenario's
    description, text, FMUs with their parameters and GUIDs, connections, reference, the
    alignment of each signal and the versions, in the manifest's order."""
    source = Path(sc.source)
    return {
        "scenario": sc.name,
        "scenario_file": str(source.resolve()) if source.exists() else sc.source,
        "description": sc.description,
        **{k: brief[k] for k in ("complete", "stopped", "samples", "samples_planned",
                                 "step_size")},
        "duration": sc.duration,
        "algorithm": sc.algorithm,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "package": "pmp-cosim",
        "package_version": package_version(),
        "fmpy_version": package_version("fmpy"),
        "python": platform.python_version(),
        "wall_time_s": brief["wall_time_s"],
        "real_time_factor": brief["real_time_factor"],
        "fmi_warnings": warnings,
        "fmus": {f.name: {"path": str(Path(f.path).resolve()), "model": f.model.model_name,
                          "guid": guids.get(f.name, f.model.guid),
                          "parameters": dict(f.parameters),
                          "parameter_file": str(Path(f.parameter_file).resolve())
                          if f.parameter_file else None}
                 for f in sc.fmus},
        "connections": [[c.source, c.target] for c in sc.connections],
        "reference": None if sc.reference is None else {
            "name": sc.reference.name, **sc.reference.signal.describe(),
            "to": list(sc.reference.targets), "ahead": list(sc.reference.ahead)},
        "alignment": {name: plan.alignment(name) for name in names},
    }


def _as_run(sc, meta):
    """The scenario rebuilt from its text, with what the run was given on top of it (pmp run
    --duration, --set reference.<param> and <fmu>.<variable>: recorded in the metadata), in the
    order the CLI applies them; else the loaded set's metrics would use the file's skip, period
    and duration."""
    if meta["duration"] != sc.duration:
        sc = sc.with_duration(meta["duration"])
    given = sc.reference.signal.describe() if sc.reference is not None else {}
    ref = {k: v for k, v in (meta["reference"] or {}).items() if k in given and given[k] != v
           and k != "kind"}
    if ref:
        sc = sc.with_reference(**ref)
    values = {f"{f.name}.{k}": v for f in sc.fmus for k, v in meta["fmus"][f.name]["parameters"]
              .items() if f.parameters.get(k) != v}
    return sc.with_parameters(values) if values else sc
