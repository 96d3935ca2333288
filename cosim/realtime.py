"""Pacing a loop to the wall clock, and the timing report of a real-time run (docs/rig.md,
"Real time"). Used by `pmp run --real-time` (the master paces its steps) and by the rig's target
loop (rig/target.py); engine/realtime.py's compiled bare loop is measured the same way.

    pacer = Pacer(period_ns=100_000)
    with realtime_process(cpu=1, rt_priority=80) as notes:   # gc off, memory locked, ...
        t0 = pacer.start()
        for k in range(n):
            start = pacer.wait(k)       # the absolute deadline t0 + k * period: sleep, then spin
            ...                         # the sample's work
            pacer.done(k, start)
    report = timing_report(pacer.lateness_ns, pacer.period_ns)

Deadlines are absolute on CLOCK_MONOTONIC (time.monotonic_ns): deadline k = t0 + k * period,
never taken up from "now", so a sample that starts late is followed by samples that start at
once until the loop is back on its clock (they are late too: a stall of 5 ms is about 50 late
samples). A sample is late when it starts more than one period after its deadline.
"""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import resource
import time

import numpy as np

SPIN_NS = 50_000   # the last 50 µs before a deadline are spun, not slept (timer wake-up latency)
_MCL_CURRENT, _MCL_FUTURE = 1, 2
_PR_SET_TIMERSLACK = 29


class Pacer:
    """Absolute deadlines t0 + k * period_ns: sleep until spin_ns before one, then spin."""

    def __init__(self, period_ns, n=0, spin_ns=SPIN_NS):
        if period_ns <= 0:
            raise ValueError(f"period {period_ns!r} ns: must be > 0")
        self.period_ns, self.spin_ns = int(period_ns), int(spin_ns)
        self.lateness_ns = np.zeros(n, dtype=np.int64)  # start - deadline of each sample
        self.busy_ns = np.zeros(n, dtype=np.int64)      # start to done (the sample's work)
        self.t0 = None

    def start(self, delay_ns=None):
        """Set deadline 0 one period (or delay_ns) from now; returns it."""
        self.t0 = time.monotonic_ns() + (self.period_ns if delay_ns is None else int(delay_ns))
        return self.t0

    def deadline(self, k):
        return self.t0 + k * self.period_ns

    def wait(self, k):
        """Wait for deadline k; returns the start time (monotonic ns), and records the lateness."""
        deadline = self.t0 + k * self.period_ns
        clock = time.monotonic_ns
        now = clock()
        ahead = deadline - now - self.spin_ns
        if ahead > 0:
            time.sleep(ahead * 1e-9)
            now = clock()
        while now < deadline:
            now = clock()
        if k < len(self.lateness_ns):
            self.lateness_ns[k] = now - deadline
        return now

    def done(self, k, start):
        if k < len(self.busy_ns):
            self.busy_ns[k] = time.monotonic_ns() - start


def timing_report(lateness_ns, period_ns, busy_ns=None):
    """The manifest's "real_time" table: samples, period_us, late_samples (started more than one
    period after the deadline), lateness_us p50/p99/p999/max; with busy_ns also the u->y
    latency (a sample's start to its y in hand) as busy_us p50/p99/max and the longest run of
    late samples in a row."""
    late = np.asarray(lateness_ns, dtype=np.int64)
    n = int(late.size)
    out = {"samples": n, "period_us": period_ns / 1e3,
           "late_samples": int(np.count_nonzero(late > period_ns)),
           "lateness_us": _percentiles(late, ("p50", "p99", "p999", "max")),
           "late_burst_max": longest_burst(late > period_ns)}
    if busy_ns is not None:
        out["busy_us"] = _percentiles(np.asarray(busy_ns, dtype=np.int64), ("p50", "p99", "max"))
    return out


_Q = {"p50": 50.0, "p99": 99.0, "p999": 99.9, "max": 100.0}


def _percentiles(ns, keys):
    if ns.size == 0:
        return {k: None for k in keys}
    values = np.percentile(ns, [_Q[k] for k in keys]) / 1e3
    return {k: round(float(v), 3) for k, v in zip(keys, values)}


def longest_burst(flags):
    """The longest run of True in a row."""
    f = np.asarray(flags, dtype=bool)
    if not f.any():
        return 0
    edges = np.diff(np.concatenate(([0], f.astype(np.int8), [0])))
    return int((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max())


# ---- the loop's process ---------------------------------------------------------------------
def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


_locked = []   # the note of the one mlockall of this process


def lock_memory():
    """mlockall, once until realtime_process's block ends (it takes a while: every page is
    faulted in, so a caller may do it ahead); its note."""
    if not _locked:
        _locked.append(_lock_memory(_libc())[1])
    return _locked[0]


def unlock_memory():
    """munlockall: the process's memory is its own again (a long-lived process, a test run,
    does not keep every later allocation locked)."""
    if _locked:
        _libc().munlockall()
        _locked.clear()


def _lock_memory(libc):
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    # MCL_FUTURE under a finite RLIMIT_MEMLOCK would make later allocations fail: only without one
    flags = _MCL_CURRENT | (_MCL_FUTURE if soft == resource.RLIM_INFINITY or os.geteuid() == 0 else 0)
    if libc.mlockall(flags) != 0:
        err = ctypes.get_errno()
        return False, f"mlockall: not permitted ({os.strerror(err)}; RLIMIT_MEMLOCK {soft} bytes)"
    return True, "memory locked (mlockall" + (" current+future)" if flags & _MCL_FUTURE else " current)")


def _fifo(rt_priority):
    if not rt_priority:
        return "SCHED_FIFO: off (rt_priority 0)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(rt_priority)))
    except (PermissionError, OSError, AttributeError) as exc:
        return f"SCHED_FIFO {rt_priority}: not permitted ({getattr(exc, 'strerror', None) or exc})"
    return f"SCHED_FIFO priority {rt_priority}"


def _affinity(cpu):
    if cpu is None:
        return "CPU affinity: any CPU"
    try:
        os.sched_setaffinity(0, {int(cpu)})
    except (OSError, ValueError, AttributeError) as exc:
        return f"CPU affinity {cpu}: not permitted ({getattr(exc, 'strerror', None) or exc})"
    return f"pinned to CPU {cpu}"


@contextlib.contextmanager
def realtime_process(cpu=None, rt_priority=0, lock=True):
    """The loop's process for the time of the block: garbage collector off (after one collection),
    memory locked (mlockall, once a process: `lock_memory()` beforehand keeps its time out of the
    block; unlocked again when the block ends), timer slack 1 ns, pinned to `cpu`, SCHED_FIFO at rt_priority (0:
    not asked). Yields the list of what was done and what was not permitted (one line each, for
    the log); the scheduler, affinity, memory and gc are given back afterwards."""
    notes = []
    libc = _libc()
    gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()
    notes.append("gc off")
    if lock:
        notes.append(lock_memory())
    if libc.prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) != 0:
        notes.append("timer slack: not permitted")
    old_policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    old_param = os.sched_getparam(0) if old_policy is not None else None
    old_cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    notes.append(_affinity(cpu))
    notes.append(_fifo(rt_priority))
    try:
        yield notes
    finally:
        if old_policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, old_policy, old_param)
        if old_cpus is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, old_cpus)
        if lock:
            unlock_memory()
        if was_enabled:
            gc.enable()
