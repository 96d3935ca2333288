"""`simulate_closed_loop` of the core, compiled (engine.fast's loop over a plant and a controller
made from flat FMU-name parameters, without a scenario file): for tuning (pmp/tuning.py)."""
from __future__ import annotations

import numpy as np

from . import loopgen, models
from .fast import _fresh, _lines, _noise


# closed_loop's buffer columns: those cosim.Plan gives the tracking scenarios, so that both run
# one compiled loop (the generated text is the same)
_CL = ("r", "r_next", "y", "u", "ym", "kc", "e", "w")


def closed_loop(plant_params, controller_params, r, r_next=None):
    """`simulate_closed_loop` of the core, compiled: a plant made by RBWPlant.from_parameters and
    a controller made by Controller.from_parameters from these flat FMU-name parameters, in the
    same sampled-data order (controller reads y[k], plant holds u[k]); returns the same dict of
    arrays r, y, u, w, e, ym, kc (row k = sample k). For tuning without scenario files."""
    r = np.ascontiguousarray(r, dtype=np.float64)
    n = len(r)
    rn = np.append(r[1:], r[-1]) if r_next is None else np.asarray(r_next, dtype=np.float64)
    try:
        pargs, _, seed = models.model("PmpPlant", models.key(plant_params or {}))
        cargs, cinit, _ = models.model("PmpController", models.key(controller_params or {}))
    except ValueError as e:
        raise ValueError(f"closed loop: {e}") from None
    args = _fresh(cargs + pargs) + [_noise(seed, n + 2)]
    col = {name: i for i, name in enumerate(_CL)}
    buf = np.zeros((n + 2, len(_CL)))
    buf[1:n + 1, col["r"]], buf[1:n + 1, col["r_next"]] = r, rn
    buf[1, col["y"]] = models.initial_y(args[len(cargs):], args[-1])
    # the controller reads y[k] (row k + 1 after the plant's state offset) and r, r[k+1]; the
    # plant reads u[k] written this step: Gauss-Seidel, controller first (simulate_closed_loop)
    offs = {"y": 1}
    cells = loopgen.Cells({col["y"]})

    def read(var):
        return cells.read(1, col[var])

    def write(var, expr):
        if expr.isidentifier():
            cells.assigned(expr)
        return cells.write(1 + offs.get(var, 0), col[var], expr)

    lines = _lines("PmpController", 0, len(cargs), read, write, cargs[0]) + \
        _lines("PmpPlant", len(cargs), len(pargs) + 1, read, write)
    loop = loopgen.compiled(loopgen.source([lines], len(args), cells.pre))
    loop(buf, 0, n, *args)
    out = {name: buf[1:n + 1, col[name]].copy() for name in _CL[2:]}
    out["r"] = r
    return out
