"""Float64 work arrays that a thread's batched runs reuse (engine/batch.py, engine/batch_rows.py):
the run buffers, the noise rows and the squared errors of a sub-batch, kept from one sub-batch
and one task to the next instead of allocated anew.

Why: an allocation of more than glibc's mmap threshold (128 KiB) is a fresh mapping whose pages
fault in when first written, and Dask's nanny starts its workers with MALLOC_TRIM_THRESHOLD_ set
(distributed.nanny.pre-spawn-environ), which fixes that threshold: each sub-batch's arrays cost
a worker about 300 page faults (6,000 a 2,000-run task, 5 us of system time a run of 50 us).
Arrays of more than MAX_BYTES are not kept (a long run's buffer is its own). One set per thread:
a worker of several threads runs a batch in each.
"""
from __future__ import annotations

import threading

import numpy as np

MAX_BYTES = 16 << 20  # an array kept for reuse at most (the sub-batches are 4 MiB of buffer)

_kept = threading.local()


def array(key, shape, owner=None):
    """(a float64 C-order array of `shape`, whether `owner` had it last): a view of the first
    shape[0] rows of this thread's array under `key` when that one has as many rows or more of
    the same trailing shape (else a new one, kept for the next call if it is small enough). Its
    contents are undefined, or as `owner` (not None) left them when it was the last to ask."""
    kept = _kept.__dict__
    a, last = kept.get(key, (None, None))
    if a is None or a.shape[0] < shape[0] or a.shape[1:] != tuple(shape[1:]):
        a, last = np.empty(shape), None
        if a.nbytes > MAX_BYTES:
            return a, False
    kept[key] = (a, owner)
    return a[:shape[0]], owner is not None and last is owner
