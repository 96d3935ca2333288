"""A run's recording: signals at 10 kHz, its metadata, the paper's metrics, and its files.

Files (all written atomically: a temp file in the same folder, then os.replace):
    <name>.csv    header `t,<signal>,...`, one row per sample
    <name>.mat    MATLAB: t, data (matrix), names (cell), signals.<fmu>.<var>, metadata, scenario
    <name>.json   metadata: scenario text, parameter values, FMU GUIDs, package version, ...
A run stopped by an FMU error or Ctrl-C is written as <name>.incomplete.* with metadata
complete = false and the reason in `stopped`.
"""
from __future__ import annotations

import datetime
import json
import math
import os
import platform
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def package_version(name="pmp-cosim"):
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True)
class Metrics:
    """DESIGN.md "Metrics": MAX % = 100 max|e| / (max r - min r); RMS = sqrt(mean(e^2))."""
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
    """Recorded signals (`signals[name]`, numpy arrays; `t`), metadata, metrics, files."""

    def __init__(self, scenario, names, data, metadata, complete=True):
        self.scenario = scenario
        self.names = list(names)
        self.data = data
        self.t = np.arange(data.shape[0]) * scenario.step_size
        self.signals = {n: data[:, i] for i, n in enumerate(self.names)}
        self.metadata = metadata
        self.complete = complete
        self.paths = {}  # {format: path} of the files the last write() wrote

    @property
    def n(self):
        return self.data.shape[0]

    @classmethod
    def from_run(cls, sc, plan, buf, n, *, complete, stopped, guids, wall, loop_wall, warnings):
        """Copy the n recorded samples out of the master's buffer (row 1 + k = sample k)."""
        names = sc.recorded_names()
        data = np.empty((n, len(names)))
        for i, name in enumerate(names):
            col, shift = plan.source(name)
            data[:, i] = buf[1 + shift:1 + shift + n, col]
        sim = n * sc.step_size
        meta = {
            "scenario": sc.name,
            "scenario_file": sc.source,
            "description": sc.description,
            "complete": complete,
            "stopped": stopped,
            "samples": n,
            "samples_planned": sc.n_steps,
            "step_size": sc.step_size,
            "duration": sc.duration,
            "algorithm": sc.algorithm,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "package": "pmp-cosim",
            "package_version": package_version(),
            "fmpy_version": package_version("fmpy"),
            "python": platform.python_version(),
            "wall_time_s": wall,
            "real_time_factor": (sim / loop_wall) if loop_wall > 0 else None,
            "fmi_warnings": warnings,
            "fmus": {f.name: {"path": str(f.path), "model": f.model.model_name,
                              "guid": guids.get(f.name, f.model.guid),
                              "parameters": dict(f.parameters),
                              "parameter_file": str(f.parameter_file) if f.parameter_file
                              else None}
                     for f in sc.fmus},
            "connections": [[c.source, c.target] for c in sc.connections],
            "reference": None if sc.reference is None else {
                "name": sc.reference.name, **sc.reference.signal.describe(),
                "to": list(sc.reference.targets), "ahead": list(sc.reference.ahead)},
            "alignment": _alignment(plan, names),
            "signals": names,
            "scenario_text": sc.text,
        }
        return cls(sc, names, data, meta, complete=complete)

    # --- metrics ----------------------------------------------------------------------------------
    def metrics(self, actual=None, desired=None, *, error=None, span=None, skip=None) -> Metrics:
        """Error figures of e = desired - actual (or the signal `error`), MAX % scaled by the range
        of `span` (default: desired). desired defaults to the reference; skip (s) defaults to the
        reference's first period (the transient). With no arguments: the first [expect]."""
        sc = self.scenario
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
        from fmus.pmp_model.metrics import error_figures  # the one definition (DESIGN "Metrics")
        mx, rms = error_figures(e, scale, skip=k0)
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
                m = self.metrics(x.actual, x.desired, error=x.error, span=x.span,
                                 skip=sc.skip_seconds(x))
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
    def write(self, out_dir, formats=("csv", "mat"), name=None):
        """Write <name>[.incomplete].{csv,mat,json} into out_dir; returns {format: path}."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        stem = _safe_name(name or self.scenario.name)
        tag = "" if self.complete else ".incomplete"
        paths = {}
        unknown = set(formats) - {"csv", "mat", "json"}
        if unknown:
            raise ValueError(f"unknown result formats {sorted(unknown)} (accepted: csv, mat)")
        if "csv" in formats:
            paths["csv"] = out_dir / f"{stem}{tag}.csv"
            _atomic(paths["csv"], self._write_csv)
        if "mat" in formats:
            paths["mat"] = out_dir / f"{stem}{tag}.mat"
            _atomic(paths["mat"], self._write_mat)
        paths["json"] = out_dir / f"{stem}{tag}.json"
        _atomic(paths["json"], lambda f: f.write(json.dumps(_jsonable(self.metadata),
                                                            indent=1).encode()))
        if self.complete:  # a finished run supersedes an earlier interrupted one
            for ext in ("csv", "mat", "json"):
                stale = out_dir / f"{stem}.incomplete.{ext}"
                if stale.exists():
                    stale.unlink()
        self.paths = dict(paths)
        return paths

    def _write_csv(self, f):
        header = ",".join(["t"] + self.names)
        table = np.column_stack([self.t, self.data]) if self.n \
            else np.zeros((0, 1 + len(self.names)))
        np.savetxt(f, table, delimiter=",", header=header, comments="", fmt="%.12g",
                   encoding="utf-8")

    def _write_mat(self, f):
        from scipy.io import savemat
        signals = {}
        for name, col in self.signals.items():
            parts = [_mat_name(p) for p in name.split(".", 1)]
            if len(parts) == 1:
                signals[parts[0]] = col
            else:
                signals.setdefault(parts[0], {})[parts[1]] = col
        meta = _mat_value(_jsonable({k: v for k, v in self.metadata.items()
                                     if k != "scenario_text"}))
        savemat(f, {"t": self.t.reshape(-1, 1), "data": self.data,
                    "names": np.array(self.names, dtype=object).reshape(-1, 1),
                    "signals": signals, "metadata": meta,
                    "scenario": self.metadata.get("scenario_text", ""),
                    "complete": bool(self.complete)},
                long_field_names=True, do_compression=True)


def _alignment(plan, names):
    """Per recorded signal: "k" (row k holds the value of sample k as computed in step k, or as
    given) or "k+1" (an FMU state at the end of step k-1, i.e. at t[k])."""
    d = plan.describe()
    return {name: d[plan.nodes[plan.alias[name]].name]["row"] for name in names}


def _safe_name(name):
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("._") or "run"


def _mat_name(name):
    s = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return s if re.match(r"^[A-Za-z]", s) else "x" + s


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, Path):
        return str(x)
    return x


def _mat_value(x):
    """MATLAB has no null and no dotted field names: '' for None, mangled keys."""
    if isinstance(x, dict):
        return {_mat_name(k): _mat_value(v) for k, v in x.items()} or {"empty": ""}
    if isinstance(x, list):
        if all(isinstance(v, str) for v in x):
            return np.array(x, dtype=object)
        return np.array([_mat_value(v) for v in x], dtype=object)
    if x is None:
        return ""
    return x


def _umask():
    try:  # Linux: read it without changing it (os.umask would, for every thread, for a moment)
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _atomic(path: Path, writer):
    """Write through writer(binary file) to a temp file beside path, then os.replace. The file
    gets the mode open() would give it (0o666 & ~umask), not mkstemp's 0600."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            writer(f)
            f.flush()
            os.fchmod(f.fileno(), 0o666 & ~_umask())
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
