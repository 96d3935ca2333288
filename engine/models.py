"""The model objects of the fast engine: made by the core's own constructors from an FMU's
parameter values, memoised on those values (a sweep or a tuning run makes the same plant or
controller many times, and each construction discretises G by scipy), as kernel arguments for
numba (states as float64 arrays, parameters as tuples)."""
from __future__ import annotations

import dataclasses
import functools
import inspect
import re

import numpy as np

from fmus.pmp_model import Controller, RBWPlant
from fmus.pmp_model.plant import PLANT_PARAMETERS, noise_samples, plant_measure

from . import coefficients

coefficients.install()  # G's discretisations from the cache folder: no scipy.signal when known

_INDEXED = re.compile(r"^(\w+)\[(\d+)\]$")


_TYPES = {"Integer": int, "String": str, "Boolean": bool}


def parameters_of(model):
    """[(name, type)] of the model description's parameters, once per model."""
    key = id(model)
    if key not in _params_of or _params_of[key][0] is not model:
        _params_of[key] = (model, [(v.name, _TYPES.get(v.type, float), v.start)
                                   for v in model.variables.values()
                                   if v.causality == "parameter"])
    return _params_of[key][1]


_params_of = {}


def values(f):
    """The FMU's parameter values: the scenario's, else the model description's start values;
    indexed names (pi_r[1] ...) become lists, as the FMU scripts pass them. Memoised on the
    model and the given values (a sweep asks for the same ones every run); callers get a copy."""
    try:
        memo = (id(f.model), tuple(sorted(f.parameters.items())))
        hash(memo)
    except TypeError:  # an unhashable given value: no memo
        return _values(f)
    hit = _values_memo.get(memo)
    if hit is None or hit[0] is not f.model:
        if len(_values_memo) > 256:
            _values_memo.clear()
        hit = _values_memo[memo] = (f.model, _values(f))
    return {k: list(v) if isinstance(v, list) else v for k, v in hit[1].items()}


_values_memo = {}


def _values(f):
    out, lists = {}, {}
    given = f.parameters
    for name, typ, start in parameters_of(f.model):
        value = typ(given.get(name, start))
        m = _INDEXED.match(name) if "[" in name else None
        if m:
            lists.setdefault(m.group(1), {})[int(m.group(2))] = value
        else:
            out[name] = value
    out.update({k: [d[i] for i in sorted(d)] for k, d in lists.items()})
    return out


def array(x):
    """Kernel arguments for numba: lists become float64 arrays; numbers and tuples stay."""
    return np.array(x, dtype=np.float64) if isinstance(x, list) else x


def key(params):
    """A hashable form of a parameter dict (lists as tuples), the memo's key."""
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in params.items()))


def model_of(f):
    """model(kind, key(values(f))) of an FMU of the scenario, memoised on its model description
    and given values (as `values` is): an FMU a sweep does not vary costs one lookup."""
    try:
        memo = (id(f.model), tuple(sorted(f.parameters.items())))
        hit = _model_memo.get(memo)
    except TypeError:  # an unhashable given value: no memo
        return model(f.model.model_name, key(values(f)))
    if hit is None or hit[0] is not f.model:
        if len(_model_memo) > 256:
            _model_memo.clear()
        hit = _model_memo[memo] = (f.model, model(f.model.model_name, key(values(f))))
    return hit[1]


_model_memo = {}


@functools.lru_cache(maxsize=256)
def model(kind, values_key):
    """(kernel arguments, initial outputs, noise seed or None) of a model made by the core's own
    constructor, memoised on its parameter values (a sweep or a tuning run makes the same plant
    or controller many times; each construction discretises G by scipy). Callers copy the state
    arrays before stepping."""
    params = {k: list(v) if isinstance(v, tuple) else v for k, v in values_key}
    if kind == "PmpPlant":
        args, seed = _plant(params)
        return args, {"w": 0.0}, seed  # y[0] needs the run's noise: initial_y
    m = _controller(params)
    return [array(a) for a in m.kernel_arguments()], \
        {"u": m.u, "e": m.e, "ym": m.ym, "kc": m.kc}, None


_NOISE_STD = PLANT_PARAMETERS.index("noise_std")


def _plant(params):
    """(kernel arguments, noise seed or None) of RBWPlant.from_parameters(**params). A plant
    with sensor noise is made quiet and then given its noise_std (checked by PlatformExtras) in
    its parameter tuple p: its constructor would draw and list a 10,000-sample noise block for
    y[0] alone (0.4 ms of a 0.8 ms sweep run); the engine takes y[0] from initial_y instead."""
    std = params.get("noise_std")
    if std is None:
        m = RBWPlant.from_parameters(**params)
        return [array(a) for a in m.kernel_arguments()], None
    m = RBWPlant.from_parameters(**{**params, "noise_std": 0.0})
    std = dataclasses.replace(m.extras, noise_std=std).noise_std
    args = [array(a) for a in m.kernel_arguments()]
    p = list(args[-1])  # plant_step's last argument before u: p, in PLANT_PARAMETERS order
    p[_NOISE_STD] = float(std)
    args[-1] = tuple(p)
    return args, (m.extras.noise_seed if std > 0.0 else None)


def initial_y(args, noise):
    """The plant's y[0] (RBWPlant.output() after reset): plant_measure of its state (z, s and p
    of its kernel arguments) with noise sample 0."""
    return plant_measure(args[4], args[5], args[6], noise[0])


_CONTROLLER_DEFAULTS = {k: v.default for k, v in
                        inspect.signature(Controller.from_parameters).parameters.items()}


def _controller(params):
    """Controller.from_parameters(**params), an unknown name a ValueError (G's discretisation is
    memoised by the core, linear.second_order_coefficients)."""
    unknown = set(params) - set(_CONTROLLER_DEFAULTS)
    if unknown:
        raise ValueError(f"unknown controller parameter(s) {sorted(unknown)}")
    return Controller.from_parameters(**params)


# (seed, n) -> the samples, the 64 latest; writable as before (a read-only array is another type
# to numba: its dispatcher would compile the loop again for it), never written
_NOISE = {}
NOISE_MEMO = 64


def noise(seed, n):
    """The plant's n noise samples of `seed` (noise_samples), memoised: the runs of a scenario in
    one process draw the same ones."""
    got = _NOISE.get((seed, n))
    if got is None:
        got = remember_noise(seed, n, np.ascontiguousarray(noise_samples(seed, 0, n),
                                                           dtype=np.float64))
    return got


def noise_memo(seed, n):
    """noise(seed, n) if it is memoised, else None (engine/feed.py draws it beside the loop)."""
    return _NOISE.get((seed, n))


def remember_noise(seed, n, samples):
    """Memoise samples as noise(seed, n) (the caller drew them so); returns them."""
    if len(_NOISE) >= NOISE_MEMO:
        del _NOISE[next(iter(_NOISE))]
    _NOISE[(seed, n)] = samples
    return samples
