"""A sweep's plan: its grids and varied values (`--grid`, `--vary`, `--spread`) and every run with
its values and noise seeds, drawn and checked on the client before any work starts (docs/scale.md).
engine/sweep.py runs the plan on Dask and re-exports these names.

A sweep is a list of runs of one scenario, each with its own overrides (`cosim.cli.apply_overrides`:
`fmu.variable` through `Scenario.with_parameters`, `reference.param` through `with_reference`):

- grid: `NAME=START:STOP:N`, N values from START to STOP inclusive (numpy.linspace); several grids
  span their Cartesian product, the first one varying slowest;
- Monte Carlo: N draws per grid point of `NAME=normal(MEAN,SD)` or `NAME=uniform(LO,HI)`.

Determinism: run i draws from `numpy.random.SeedSequence(seed, spawn_key=(i,))`, first its varied
values in the order given, then the sensor-noise seed of every FMU that has a `noise_seed`
parameter (unless the sweep sets it). Runs are planned on the client, so the table is the same
whatever the number of workers or the order they finish in (only the wall time differs).
"""
from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field

import numpy as np

from cosim.cli import apply_overrides
from cosim.errors import ScenarioError
from fmus.pmp_model._check import shown  # numpy scalars as numbers in messages

_NUM = r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*"
_GRID = re.compile(r"^\s*([A-Za-z_][\w.\[\]]*)\s*=" + _NUM + ":" + _NUM + r":\s*(\d+)\s*$")
_VARY = re.compile(r"^\s*([A-Za-z_][\w.\[\]]*)\s*=\s*(normal|uniform)\s*\(" + _NUM + ","
                   + _NUM + r"\)\s*$")


@dataclass(frozen=True)
class Grid:
    name: str
    values: tuple


@dataclass(frozen=True)
class Vary:
    """One varied value: normal(mean, sd) or uniform(lo, hi) (numpy.random.Generator)."""
    name: str
    dist: str
    a: float
    b: float

    def draw(self, rng):
        return float(rng.normal(self.a, self.b) if self.dist == "normal"
                     else rng.uniform(self.a, self.b))


def parse_grid(text) -> Grid:
    """`NAME=START:STOP:N` -> Grid; ValueError names the option and what is accepted."""
    m = _GRID.match(text)
    if not m:
        raise ValueError(f"--grid {text!r}: expected NAME=START:STOP:N, e.g. plant.d=1.0:1.2:5")
    n = int(m.group(4))
    if n < 1:
        raise ValueError(f"--grid {text!r}: N must be >= 1")
    values = np.linspace(float(m.group(2)), float(m.group(3)), n)
    return Grid(m.group(1), tuple(float(v) for v in values))


def parse_vary(text) -> Vary:
    """`NAME=normal(MEAN,SD)` or `NAME=uniform(LO,HI)` -> Vary."""
    m = _VARY.match(text)
    if not m:
        raise ValueError(f"--vary {text!r}: expected NAME=normal(MEAN,SD) or NAME=uniform(LO,HI)")
    name, dist, a, b = m.group(1), m.group(2), float(m.group(3)), float(m.group(4))
    if dist == "normal" and not b >= 0:
        raise ValueError(f"--vary {text!r}: SD must be >= 0")
    if dist == "uniform" and not a <= b:
        raise ValueError(f"--vary {text!r}: LO must be <= HI")
    return Vary(name, dist, a, b)


def spread(sc, names, fraction):
    """uniform(nominal*(1-f), nominal*(1+f)) for each `fmu.variable`: the nominal value is the
    scenario's (or the FMU's start value), so no default is written twice."""
    out = []
    for name in names:
        fname, _, var = str(name).partition(".")
        try:
            f = sc.fmu(fname)
            nominal = f.parameters.get(var, f.model.variables[var].start)
        except KeyError:
            raise ValueError(f"{name!r}: not a variable of {sc.source} (accepted: "
                             "fmu.variable, e.g. plant.d)") from None
        if not isinstance(nominal, (int, float)) or isinstance(nominal, bool):
            raise ValueError(f"{name!r}: {nominal!r} in {sc.source} is not a number to spread")
        lo, hi = sorted((nominal * (1 - fraction), nominal * (1 + fraction)))
        out.append(Vary(name, "uniform", lo, hi))
    return tuple(out)


def noise_fmus(sc):
    """FMUs with a `noise_seed` parameter: their seed comes from each run's seed sequence."""
    return tuple(f.name for f in sc.fmus if "noise_seed" in f.model.variables
                 and f.model.variables["noise_seed"].causality == "parameter")


@dataclass(frozen=True)
class Run:
    index: int
    values: dict = field(default_factory=dict)


def plan(sc, grids=(), monte_carlo=0, vary=(), seed=0) -> list:
    """Every run of the sweep with its values, typed for the scenario and checked before any work
    starts (a ScenarioError names the bad name or value)."""
    if not (isinstance(monte_carlo, int) and monte_carlo >= 0):
        raise ValueError(f"--monte-carlo {monte_carlo!r}: the number of draws, a whole number >= 0")
    if vary and not monte_carlo:
        raise ValueError("--vary needs --monte-carlo N (the number of draws)")
    names = [g.name for g in grids] + [v.name for v in vary]
    for n in names:
        if names.count(n) > 1:
            raise ValueError(f"{n}: given more than once in --grid/--vary")
    seeded = [f for f in noise_fmus(sc) if f"{f}.noise_seed" not in names]
    points = list(itertools.product(itertools.product(*[g.values for g in grids]),
                                    range(max(1, monte_carlo))))
    drawn = _draws(len(points), vary, len(seeded), seed)
    integer = {n for n in names if _integer(sc, n)}  # the values _whole checks
    runs = []
    for index, (point, _) in enumerate(points):
        if drawn is None:
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
            varied = [v.draw(rng) for v in vary]
            seeds = [int(rng.integers(0, 2**31 - 1)) for _ in seeded]
        else:
            varied, seeds = drawn[0][index], drawn[1][index]
        values = dict(zip((g.name for g in grids), point))
        values.update(zip((v.name for v in vary), varied))
        values = {k: _whole(sc, k, v) if k in integer else v for k, v in values.items()}
        values.update({f"{f}.noise_seed": s for f, s in zip(seeded, seeds)})
        runs.append(Run(index, values))
    if runs:
        apply_overrides(sc, runs[0].values)  # names and types: fail before any work
    return runs


# from this many runs on, plan draws in one compiled call (engine/noise.py: the same numbers as
# each run's Generator, at about 0.3 us a run instead of 40-60 us; numba's import costs ~0.5 s)
COMPILED_DRAWS = 5000


def _draws(n, vary, n_seeds, seed):
    """([[value of each Vary]], [[noise seed]]) of runs 0 .. n - 1, as each run's
    default_rng(SeedSequence(seed, spawn_key=(i,))) draws them (Vary.draw, then integers(0,
    2**31 - 1) per seed), or None: then plan draws them run by run (few runs, or a seed beyond
    the compiled SeedSequence's one word)."""
    if n < COMPILED_DRAWS or not (vary or n_seeds) or not 0 <= seed < 2**32 or n >= 2**32:
        return None
    from engine import noise  # why: numba loads only for a large plan
    values = np.empty((n, len(vary)))
    seeds = np.empty((n, n_seeds), dtype=np.int64)
    noise.sweep_draws(seed, 0, np.array([v.dist == "normal" for v in vary], dtype=np.int64),
                      np.array([v.a for v in vary], dtype=float),
                      np.array([v.b for v in vary], dtype=float), n_seeds, values, seeds)
    return values.tolist(), seeds.tolist()


def _integer(sc, key):
    """Whether `fmu.variable` is an Integer variable of the scenario (unknown names: no; the
    override check names them)."""
    if key.startswith("reference.") or "." not in key:
        return False
    fname, var = key.split(".", 1)
    try:
        v = sc.fmu(fname).model.variables.get(var)
    except KeyError:
        return False
    return v is not None and v.type == "Integer"


def _whole(sc, key, value):
    """An Integer variable's value (plan calls it for those, _integer) as an int: it takes whole
    grid values only (controller.mode=0:5:6); the other variables' values stay floats."""
    if not float(value).is_integer():
        raise ScenarioError(sc.source, f"sweep {key}", f"{shown(value)}: {key.split('.', 1)[1]} is "
                            "Integer: the grid must give whole numbers")
    return int(value)
