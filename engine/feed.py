"""A long fast run's inputs drawn beside its loop (docs/scale.md, "Inputs beside the loop").

A 200 s run steps its 2 million samples in 0.14 s; drawn before the loop, its inputs took 0.1 s
more: the plant's sensor noise (2 million normals from numpy's Generators, 48 ms) and the
reference (2 million sines, and Plan.fill's copies into the buffer, 50 ms). numpy leaves the GIL
in both, as the compiled loop does, so a thread (`Feed`) fills them a chunk of rows at a time
(loopgen.CHUNK) ahead of the loop, on the machine's other core; the loop waits for a chunk only
until it is there (the first one: ~8 ms). The values are the same to the bit:

- the noise is RBWPlant's: block b of NOISE_BLOCK samples from a Generator seeded (seed, b)
  (plant.noise_block, which fills in order, so a last block drawn short is a full one's head);
  block 0 is drawn at once, its first sample being y[0]'s;
- the reference is Reference.sample_range's (sample(n)[k0:k1], every reference a function of t
  alone), checked by Plan.reference_samples and written by Plan.fill_rows (Plan.fill is
  fill_rows over every row).

A run of one chunk or less (a sweep's) draws them up front as before (engine/fast.py).
"""
from __future__ import annotations

import functools
import threading
import time

import numpy as np

from fmus.pmp_model.plant import NOISE_BLOCK, noise_block

from . import loopgen, models


def sampled(signal, k0, k1, h, duration):
    """signal.sample_range(k0, k1, ...), memoised for a hashable reference: the runs of one
    scenario in a process sample the same reference (a sweep's short runs as a whole, engine.fast;
    a long run's parts, here). Read-only."""
    try:
        return _sampled(signal, k0, k1, h, duration)
    except TypeError:  # unhashable (a CSV trajectory's arrays)
        return signal.sample_range(k0, k1, h, duration)


@functools.lru_cache(maxsize=64)  # at most 64 chunks of a long run: 100 MB
def _sampled(signal, k0, k1, h, duration):
    r = signal.sample_range(k0, k1, h, duration)
    r.flags.writeable = False
    return r


class Feed:
    """Fills rows 0 .. rows-1 of a run's inputs in a thread, chunk by chunk; `wait(k)` returns
    once rows 0 .. k-1 are there (raising what the thread raised: a reference that is not
    finite). A row is buffer row j and noise sample j alike."""

    def __init__(self, rows, chunk=loopgen.CHUNK):
        if chunk % NOISE_BLOCK:
            raise ValueError(f"engine.feed: a chunk of {chunk} rows is not whole noise blocks")
        self.rows, self.chunk = rows, chunk
        self._fills, self._drawn = [], []
        self._done, self._error, self._stopped = 0, None, False
        self._cond = threading.Condition()
        self._thread = None

    def noise(self, seed, n):
        """The plant's n noise samples (engine.models.noise's values): block 0 now, the others
        by the thread."""
        memo = models.noise_memo(seed, n)
        if memo is not None:  # drawn by an earlier run of this process
            return memo
        out = np.empty(n)
        out[:min(n, NOISE_BLOCK)] = noise_block(seed, 0, min(n, NOISE_BLOCK))
        self._drawn.append((seed, n, out))

        def fill(a, b):
            for blk in range(max(a // NOISE_BLOCK, 1), -(-min(b, n) // NOISE_BLOCK)):
                k = blk * NOISE_BLOCK
                out[k:k + min(NOISE_BLOCK, n - k)] = noise_block(seed, blk, min(NOISE_BLOCK, n - k))
        self._fills.append(fill)
        return out

    def reference(self, plan, buf):
        """The columns no FMU produces (the reference, r[k+1], the held inputs), as plan.fill."""
        N = plan.sc.n_steps

        def fill(a, b):
            lo = max(a - 1, 0)
            plan.fill_rows(buf, plan.reference_samples(lo, min(b, N + 1), sampled), a, b, lo)
        self._fills.append(fill)

    def start(self):
        self._thread = threading.Thread(target=self._run, name="pmp-feed", daemon=True)
        self._thread.start()

    def _run(self):
        try:
            for a in range(0, self.rows, self.chunk):
                if self._stopped:
                    return
                b = min(self.rows, a + self.chunk)
                for fill in self._fills:
                    fill(a, b)
                with self._cond:
                    self._done = b
                    self._cond.notify_all()
            for seed, n, out in self._drawn:  # the next run of this process takes them
                models.remember_noise(seed, n, out)
        except BaseException as e:  # noqa: BLE001 - raised in the loop's thread by wait()
            with self._cond:
                self._error = e
                self._cond.notify_all()

    def wait(self, rows):
        """Block until rows 0 .. rows-1 are filled; returns the seconds waited."""
        rows = min(rows, self.rows)
        if self._done >= rows:
            return 0.0
        t0 = time.perf_counter()
        with self._cond:
            self._cond.wait_for(lambda: self._done >= rows or self._error is not None)
        if self._error is not None:
            raise self._error
        return time.perf_counter() - t0

    def close(self):
        """Stop after the chunk under way (an interrupted or failed run) and wait for it."""
        self._stopped = True
        if self._thread is not None:
            self._thread.join()
