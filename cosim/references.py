"""Reference (and plain input) signals, sampled on the master's grid t[k] = k*h.

Every generator is a frozen dataclass of typed parameters and a function of time, `ref(t)`, so it
serves as the desired displacement r (µm) of a tracking run and equally as the drive voltage u (V)
of a modelling run. The periodic ones follow the form of the paper's signals, which start at rest
at their minimum:

    r(t) = offset + A * wave(2*pi*f*t + phase),   offset = A and phase = -pi/2 by default

so `Sine(amplitude=18, frequency=1)` is r = 18 sin(2 pi t - pi/2) + 18, spanning 0..36 µm.

Fig. 15 of the paper (damped amplitude, changing frequency) is `DampedSine` / `DampedTriangle`:

    A(t) = A0 * (A1/A0)**(t/T)   (decay="exponential", default)  or  A0 + (A1 - A0)*t/T ("linear")
    f(t) = f0 + (f1 - f0)*t/T,   phi(t) = 2*pi*(f0*t + (f1 - f0)*t**2/(2*T))
    r(t) = offset + A(t) * wave(phi(t) + phase)

about a fixed centre (offset = A0): with A0 = 18 the signal starts at 0 µm and stays within 0..36 µm
while its swing shrinks to A1 and its frequency moves from f0 to f1 over T (the run's duration
unless given). Past T the amplitude and frequency hold their end values.
"""
from __future__ import annotations

import csv
import math
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import ClassVar

import numpy as np


class ParameterError(ValueError):
    """A reference parameter is wrong; `key` names it (the scenario prefixes file and table)."""

    def __init__(self, key: str, message: str):
        self.key = key
        self.detail = message
        super().__init__(f"{key}: {message}" if key else message)


def _triangle(theta):
    """Unit triangle wave with the phase of sin: tri(theta) = (2/pi) asin(sin theta)."""
    return (2.0 / math.pi) * np.arcsin(np.sin(theta))


WAVES = {"sine": np.sin, "triangle": _triangle}


@dataclass(frozen=True)
class Reference:
    """Base class: `ref(t)` evaluates at an array of times; `sample(n, h)` at t = k*h."""
    kind: ClassVar[str] = ""

    def __call__(self, t, duration: float | None = None):
        raise NotImplementedError

    def sample(self, n: int, h: float, duration: float | None = None) -> np.ndarray:
        """r[k] = r(k*h), k = 0..n-1 (times as exact multiples of h, never accumulated)."""
        return self.sample_range(0, n, h, duration)

    def sample_range(self, k0: int, k1: int, h: float, duration: float | None = None):
        """r[k] for k = k0..k1-1: sample(n)[k0:k1] to the bit, every reference being a function
        of t alone evaluated element by element (a long run samples its reference in parts
        beside its loop: engine/feed.py)."""
        return np.asarray(self(np.arange(k0, k1) * h, duration), dtype=float)

    @property
    def period(self) -> float:
        """Length of the first period (s), skipped by the metrics as transient; 0 if aperiodic."""
        return 0.0

    def check_duration(self, duration: float) -> None:
        """Raise ParameterError if the signal cannot cover 0..duration."""

    def describe(self) -> dict:
        d = {"kind": self.kind}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.startswith("_") or v is None:
                continue
            d[f.name] = str(v) if isinstance(v, Path) else v
        return d


def _check_wave(obj, amplitude_positive=False):
    """The checks every waveform shares: amplitude, start frequency, offset (default: the
    amplitude, so the signal starts at its minimum), phase, and the optional sweep frequency and
    duration."""
    _check(obj, "amplitude", positive=amplitude_positive, nonneg=not amplitude_positive)
    _check(obj, "frequency", positive=True)
    if hasattr(obj, "frequency_end"):
        _check(obj, "frequency_end", positive=True)
    if obj.offset is None:
        object.__setattr__(obj, "offset", float(obj.amplitude))
    _check(obj, "offset")
    _check(obj, "phase")
    if getattr(obj, "duration", None) is not None:
        _check(obj, "duration", positive=True)


@dataclass(frozen=True)
class _Periodic(Reference):
    amplitude: float
    frequency: float
    offset: float | None = None
    phase: float = -math.pi / 2

    def __post_init__(self):
        _check_wave(self)

    def __call__(self, t, duration=None):
        t = np.asarray(t, dtype=float)
        wave = WAVES[self.kind]
        return self.offset + self.amplitude * wave(2.0 * math.pi * self.frequency * t + self.phase)

    @property
    def period(self):
        return 1.0 / self.frequency


@dataclass(frozen=True)
class Sine(_Periodic):
    """r = offset + A sin(2 pi f t + phase)."""
    kind: ClassVar[str] = "sine"


@dataclass(frozen=True)
class Triangle(_Periodic):
    """r = offset + A tri(2 pi f t + phase), tri the unit triangle in phase with sin."""
    kind: ClassVar[str] = "triangle"


@dataclass(frozen=True)
class _Damped(Reference):
    amplitude: float
    amplitude_end: float
    frequency: float
    frequency_end: float
    offset: float | None = None
    phase: float = -math.pi / 2
    duration: float | None = None
    decay: str = "exponential"
    wave: ClassVar[str] = "sine"

    def __post_init__(self):
        _check_wave(self, amplitude_positive=True)
        _check(self, "amplitude_end", nonneg=True)
        if self.decay not in ("exponential", "linear"):
            raise ParameterError("decay", f"{self.decay!r} is not one of 'exponential', 'linear'")
        if self.decay == "exponential" and self.amplitude_end <= 0:
            raise ParameterError("amplitude_end", "must be > 0 for decay = 'exponential' "
                                 "(use decay = 'linear' to end at 0)")

    def __call__(self, t, duration=None):
        t = np.asarray(t, dtype=float)
        T = self.duration or duration
        if not T:
            raise ParameterError("duration", "needed: give it or run inside a scenario")
        s = np.minimum(t, T) / T
        a0, a1 = self.amplitude, self.amplitude_end
        amp = a0 * (a1 / a0) ** s if self.decay == "exponential" else a0 + (a1 - a0) * s
        phi = _chirp_phase(t, self.frequency, self.frequency_end, T, "linear")
        return self.offset + amp * WAVES[self.wave](phi + self.phase)

    @property
    def period(self):
        return 1.0 / self.frequency


@dataclass(frozen=True)
class DampedSine(_Damped):
    """Fig. 15, sine: amplitude A0 -> A1 and frequency f0 -> f1 over the run (module docstring)."""
    kind: ClassVar[str] = "damped_sine"
    wave: ClassVar[str] = "sine"


@dataclass(frozen=True)
class DampedTriangle(_Damped):
    """Fig. 15, triangle: as DampedSine with the triangle wave."""
    kind: ClassVar[str] = "damped_triangle"
    wave: ClassVar[str] = "triangle"


def _chirp_phase(t, f0, f1, T, method):
    """phi(t) = 2 pi int_0^t f; f linear or exponential in t from f0 to f1 over T, then f1."""
    tc = np.minimum(t, T)
    if method == "linear" or f0 == f1:
        phi = 2 * math.pi * (f0 * tc + (f1 - f0) * tc * tc / (2 * T))
    else:
        ratio = f1 / f0
        phi = 2 * math.pi * f0 * T / math.log(ratio) * (ratio ** (tc / T) - 1.0)
    return phi + 2 * math.pi * f1 * np.maximum(t - T, 0.0)


@dataclass(frozen=True)
class Chirp(Reference):
    """Swept sine f0 -> f1 over T (linear or log sweep): r = offset + A sin(phi(t) + phase)."""
    kind: ClassVar[str] = "chirp"
    amplitude: float
    frequency: float
    frequency_end: float
    offset: float | None = None
    phase: float = -math.pi / 2
    duration: float | None = None
    method: str = "linear"

    def __post_init__(self):
        _check_wave(self)
        if self.method not in ("linear", "log"):
            raise ParameterError("method", f"{self.method!r} is not one of 'linear', 'log'")

    def __call__(self, t, duration=None):
        t = np.asarray(t, dtype=float)
        T = self.duration or duration
        if not T:
            raise ParameterError("duration", "needed: give it or run inside a scenario")
        phi = _chirp_phase(t, self.frequency, self.frequency_end, T, self.method)
        return self.offset + self.amplitude * np.sin(phi + self.phase)

    @property
    def period(self):
        return 1.0 / self.frequency


@dataclass(frozen=True)
class Step(Reference):
    """r = initial for t < time, final from t = time on."""
    kind: ClassVar[str] = "step"
    final: float
    initial: float = 0.0
    time: float = 0.0

    def __post_init__(self):
        for k in ("final", "initial"):
            _check(self, k)
        _check(self, "time", nonneg=True)

    def __call__(self, t, duration=None):
        t = np.asarray(t, dtype=float)
        # a hair of tolerance: t = k*h lands on the step time despite rounding
        return np.where(t >= self.time - 1e-12, self.final, self.initial).astype(float)


@dataclass(frozen=True)
class Constant(Reference):
    """r = value."""
    kind: ClassVar[str] = "constant"
    value: float

    def __post_init__(self):
        _check(self, "value")

    def __call__(self, t, duration=None):
        return np.full(np.shape(t), float(self.value))


@dataclass(frozen=True)
class CsvTrajectory(Reference):
    """A trajectory from a CSV file (header row; columns `time_column`, `value_column`), linearly
    interpolated onto the grid. Past the last row: an error, or the last value with
    extrapolate = "hold"."""
    kind: ClassVar[str] = "csv"
    file: Path
    time_column: str = "t"
    value_column: str = "r"
    extrapolate: str = "error"
    _t: np.ndarray = field(default=None, repr=False, compare=False)
    _r: np.ndarray = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "file", Path(self.file))
        if self.extrapolate not in ("error", "hold"):
            raise ParameterError("extrapolate",
                                 f"{self.extrapolate!r} is not one of 'error', 'hold'")
        t, r = read_trajectory_csv(self.file, self.time_column, self.value_column)
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_r", r)

    def check_duration(self, duration):
        if self.extrapolate == "error" and (self._t[0] > 1e-12 or self._t[-1] < duration - 1e-12):
            raise ParameterError("file", f"{self.file}: covers t = {self._t[0]:g}..{self._t[-1]:g}"
                                 f" s, the run needs 0..{duration:g} s (or set extrapolate = "
                                 "\"hold\")")

    def __call__(self, t, duration=None):
        return np.interp(np.asarray(t, dtype=float), self._t, self._r)


def read_trajectory_csv(path, time_column="t", value_column="r"):
    """Read (t, r) from a CSV file with a header row; errors name the file, column and row."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise ParameterError("file", f"{path}: cannot read ({e.strerror or e})") from None
    rows = csv.reader(line for line in text.splitlines() if not line.lstrip().startswith("#"))
    try:
        header = [h.strip() for h in next(rows)]
    except StopIteration:
        raise ParameterError("file", f"{path}: empty file (expected a header row "
                             f"with columns {time_column!r}, {value_column!r})") from None
    cols = {}
    for want, key in ((time_column, "time_column"), (value_column, "value_column")):
        if want not in header:
            raise ParameterError(key, f"{path}: no column {want!r} (columns: {', '.join(header)})")
        cols[want] = header.index(want)
    ts, rs = [], []
    line_no = 1
    for line_no, row in enumerate(rows, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        vals = []
        for name in (time_column, value_column):
            i = cols[name]
            cell = row[i].strip() if i < len(row) else ""
            try:
                x = float(cell)
            except ValueError:
                raise ParameterError("file", f"{path}: row {line_no}: column {name!r}: {cell!r} "
                                     "is not a number") from None
            if not math.isfinite(x):
                raise ParameterError("file", f"{path}: row {line_no}: column {name!r}: {cell!r} "
                                     "is not finite")
            vals.append(x)
        if ts and vals[0] <= ts[-1]:
            raise ParameterError("file", f"{path}: row {line_no}: column {time_column!r}: "
                                 f"t = {vals[0]:g} does not increase (previous row {ts[-1]:g})")
        ts.append(vals[0])
        rs.append(vals[1])
    if len(ts) < 2:
        raise ParameterError("file", f"{path}: needs at least 2 data rows, found {len(ts)}")
    return np.array(ts), np.array(rs)


KINDS = {c.kind: c for c in (Sine, Triangle, DampedSine, DampedTriangle, Chirp, Step, Constant,
                             CsvTrajectory)}
ALIASES = {"swept_sine": "chirp", "sweep": "chirp", "trajectory": "csv"}


def _check(obj, name, positive=False, nonneg=False):
    v = getattr(obj, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ParameterError(name, f"{v!r} is not a number")
    v = float(v)
    if not math.isfinite(v):
        raise ParameterError(name, f"{v!r} is not finite")
    if positive and v <= 0:
        raise ParameterError(name, f"{v:g} must be > 0")
    if nonneg and v < 0:
        raise ParameterError(name, f"{v:g} must be >= 0")
    object.__setattr__(obj, name, v)


def make_reference(kind: str, params: dict, base_dir=None) -> Reference:
    """Build a generator from a kind name and a table of its parameters (as in a scenario).

    Unknown kinds and keys, and missing parameters raise ParameterError naming the key."""
    kind = ALIASES.get(kind, kind)
    cls = KINDS.get(kind)
    if cls is None:
        raise ParameterError("kind", f"unknown kind {kind!r} (known: {', '.join(KINDS)})")
    names = [f.name for f in fields(cls) if not f.name.startswith("_")]
    required = [f.name for f in fields(cls) if not f.name.startswith("_")
                and f.default is MISSING and f.default_factory is MISSING]
    for key in params:
        if key not in names:
            raise ParameterError(key, f"unknown parameter for kind {kind!r} "
                                 f"(accepted: {', '.join(names)})")
    for key in required:
        if key not in params:
            raise ParameterError(key, f"missing: kind {kind!r} needs {', '.join(required)}")
    params = dict(params)
    for key in ("decay", "method", "extrapolate", "time_column", "value_column"):
        if key in params and not isinstance(params[key], str):
            raise ParameterError(key, f"{params[key]!r} is not a string")
    if cls is CsvTrajectory:
        if not isinstance(params["file"], (str, Path)):
            raise ParameterError("file", f"{params['file']!r} is not a path string")
        p = Path(params["file"])
        if not p.is_absolute() and base_dir is not None:
            p = Path(base_dir) / p
        # absolute, so that a copy made from describe() (an override) does not join base_dir twice
        params["file"] = p.absolute()
    return cls(**params)


__all__ = ["Reference", "Sine", "Triangle", "DampedSine", "DampedTriangle", "Chirp", "Step",
           "Constant", "CsvTrajectory", "make_reference", "read_trajectory_csv", "ParameterError",
           "KINDS"]
