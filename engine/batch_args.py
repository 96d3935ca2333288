"""The batched loop of a batch's runs and its kernel arguments (engine/batch.py): made once a
batch, filled for each sub-batch with its runs' values, noise rows and y[0] (docs/scale.md,
"Batched runs").

Every state array, parameter tuple and float is a row a run (varied or not, so that one
compiled loop serves a topology whatever a sweep varies); ints (the mode) are shared. The loop
writes the state rows (refilled with the nominal state each sub-batch) and only reads the
others, so those keep the nominal values and only the varied places are written again (a
sub-batch's arguments built afresh cost a call about 250 us: 2.4 us a run of 105).
"""
from __future__ import annotations

import numpy as np

from fmus.pmp_model.plant import NOISE_BLOCK, noise_block, noise_samples

from . import loopgen, models, noise, scratch


def _role(a):
    """How the batched loop takes a kernel argument (loopgen.batch_source)."""
    if isinstance(a, (np.ndarray, float)):
        return "row"
    return len(a) if isinstance(a, tuple) else "shared"


class Arguments:
    """The loop (`loop`) and, called with a sub-batch's columns, its arguments."""

    def __init__(self, batch):
        self.args, self.n = batch.args, batch.sc.n_steps
        self.roles = [_role(a) for a in self.args]
        lay = batch.lay
        self.loop = loopgen.compiled(loopgen.batch_source(lay.steps, lay.nargs, self.roles,
                                                          lay.pre))
        self.noise_arg = batch.noise_arg
        # (argument, index or None) -> the key of the value placed there
        self.placed = {(vr.offset + j, m): f"{vr.spec.name}.{name}"
                       for vr in batch.varied for name, places in vr.where.items()
                       for j, m in places}
        self.states = [j for j, a in enumerate(self.args)
                       if isinstance(a, np.ndarray) and j != self.noise_arg]
        self._stacks, self._rows = None, 0
        self.plant = pl = batch.plant
        if pl is not None:
            self.kinds = batch._kinds
            base = models.values(pl.spec)
            self.std_key, self.seed_key = f"{pl.spec.name}.noise_std", f"{pl.spec.name}.noise_seed"
            self.std0 = float(base.get("noise_std", 0.0))
            self.seed0 = int(base.get("noise_seed", 0))
            self.p_arg = self.noise_arg - len(pl.args) + 7  # plant_step's p (engine.fast's _lines)
            cells = lay.cells[batch.fmus.index(pl)]
            self.y_cell = next((r, c) for var, r, c in cells if var == "y")
            self.initial_y = loopgen.compiled(_initial_y_source(len(self.args[self.p_arg])))

    def _stack(self, R):
        out = []
        for j, a in enumerate(self.args):
            if j == self.noise_arg:
                out.append(None)  # the thread's scratch rows, drawn each sub-batch
            elif isinstance(a, np.ndarray):
                out.append(np.empty((R, len(a))))
            elif isinstance(a, tuple):
                out.append(np.repeat(np.array(a, dtype=float)[None], R, axis=0))
            else:
                out.append(np.full(R, a) if isinstance(a, float) else a)
        return out

    def __call__(self, columns, R):
        """The loop's arguments for R runs of these values ({key: column of R})."""
        if self._stacks is None or self._rows < R:
            self._stacks, self._rows = self._stack(R), R
        out = [x[:R] if isinstance(x, np.ndarray) else x for x in self._stacks]
        for j in self.states:
            out[j][:] = self.args[j]
        got = {}
        for (j, m), key in self.placed.items():
            col = got.get(key)
            if col is None:
                col = got[key] = np.array(columns[key], dtype=float)
            if m is None:
                out[j][:] = col
            else:
                out[j][:, m] = col
        if self.noise_arg is not None:
            out[self.noise_arg] = rows = scratch.array("noise", (R, self.n + 2))[0]
            self._noise(columns, rows)
        return out

    def _noise(self, columns, rows):
        """The plant's noise rows: each run's seed and noise_std, drawn as RBWPlant draws them
        (engine.models._plant: none when noise_std is 0); the runs whose noise is block 0's
        first n + 2 samples of a one-word seed (noise.py's) in one compiled call."""
        R, n = len(rows), self.n
        std = np.array(columns[self.std_key], dtype=float) if self.std_key in columns else \
            np.full(R, self.std0)
        seeds = columns.get(self.seed_key)
        seeds = [self.seed0] * R if seeds is None else \
            seeds if self.kinds[self.seed_key] == "Integer" else [int(s) for s in seeds]
        seed = np.array(seeds, dtype=np.int64)
        noisy = std > 0.0  # not NaN
        short = n + 2 <= NOISE_BLOCK
        drawn = noisy & (0 <= seed) & (seed < 2**32) if short else np.zeros(R, dtype=bool)
        if drawn.all():
            noise.standard_normal_rows(seed, rows)
            return
        rows[~noisy] = 0.0
        if drawn.any():
            index = np.flatnonzero(drawn)
            got = np.empty((len(index), n + 2))
            noise.standard_normal_rows(seed[index], got)
            rows[index] = got
        for i in np.flatnonzero(noisy & ~drawn).tolist():
            # noise_samples' first block without its concatenation when it suffices
            rows[i] = noise_block(seeds[i], 0, n + 2) if short else \
                noise_samples(seeds[i], 0, n + 2)

    def set_initial_y(self, out, bufs):
        """Each run's y[0] into its buffer (models.initial_y of its own arguments and noise),
        compiled (loopgen.compiled: cached with the kernels' digest, as the loops)."""
        if self.plant is not None:
            z, s = self.args[self.p_arg - 2], self.args[self.p_arg - 1]
            self.initial_y(bufs, *self.y_cell, z, s, out[self.p_arg], out[self.noise_arg])


def _initial_y_source(n_p):
    """A module text: each run's y[0], the kernel plant_measure of the nominal z and s, its own p
    (a row of n_p floats) and its first noise sample (models.initial_y), into its buffer cell."""
    p = "".join(f"p[i, {m}], " for m in range(n_p))
    return ("# generated by engine/batch_args.py: each run's y[0] (models.initial_y), a batch at "
            "once\n"
            "import numba\n"
            "from engine.jit import plant_measure\n\n\n"
            "@numba.njit(cache=True, nogil=True)\n"
            "def loop(bufs, row, col, z, s, p, noise):\n"
            "    for i in range(bufs.shape[0]):\n"
            f"        bufs[i, row, col] = plant_measure(z, s, ({p}), noise[i, 0])\n"
            "    return bufs.shape[0]\n")
