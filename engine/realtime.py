"""The machine's floor: a bare compiled loop that only waits for its deadlines (docs/rig.md,
"Real time"; benchmarks/bench_realtime.py).

It waits as cosim.realtime.Pacer does (absolute deadlines t0 + k * period on CLOCK_MONOTONIC:
sleep until spin_ns before one with clock_nanosleep(TIMER_ABSTIME), then spin on clock_gettime)
and records each sample's lateness the same way (start - deadline), all inside one numba-compiled
function: no interpreter, no allocation, nothing else between the deadlines. What it measures is
what the kernel and the hypervisor give a loop on this machine; the target loop is measured
against it.

    lateness_ns = bare_loop(n=100_000, period_ns=100_000)
"""
from __future__ import annotations

import ctypes
import ctypes.util

import numba
import numpy as np

from cosim.realtime import SPIN_NS

_CLOCK_MONOTONIC, _TIMER_ABSTIME = 1, 1
_libc = ctypes.CDLL(ctypes.util.find_library("c") or None)
_clock_gettime = _libc.clock_gettime
_clock_gettime.argtypes, _clock_gettime.restype = [ctypes.c_int, ctypes.c_void_p], ctypes.c_int
_clock_nanosleep = _libc.clock_nanosleep
_clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
_clock_nanosleep.restype = ctypes.c_int


@numba.njit(nogil=True)  # not cache=True: numba cannot cache code calling ctypes pointers
def _now(ts):
    _clock_gettime(_CLOCK_MONOTONIC, ts.ctypes.data)  # struct timespec: two int64 on x86-64 Linux
    return ts[0] * 1_000_000_000 + ts[1]


@numba.njit(nogil=True)  # not cache=True: numba cannot cache code calling ctypes pointers
def _loop(n, period_ns, spin_ns, delay_ns, out):
    ts = np.zeros(2, np.int64)
    req = np.zeros(2, np.int64)
    t0 = _now(ts) + delay_ns
    for k in range(n):
        deadline = t0 + k * period_ns
        wake = deadline - spin_ns
        if _now(ts) < wake:
            req[0] = wake // 1_000_000_000
            req[1] = wake % 1_000_000_000
            _clock_nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, req.ctypes.data, 0)
        now = _now(ts)
        while now < deadline:
            now = _now(ts)
        out[k] = now - deadline
    return t0


def bare_loop(n, period_ns=100_000, spin_ns=SPIN_NS):
    """Lateness (ns, start - deadline) of n samples of a loop that does nothing but wait."""
    out = np.zeros(int(n), dtype=np.int64)
    _loop(1, int(period_ns), int(spin_ns), 0, np.zeros(1, dtype=np.int64))  # compiled (or loaded) first
    _loop(int(n), int(period_ns), int(spin_ns), int(period_ns), out)
    return out
