"""engine/realtime.py: the bare compiled loop (the machine's floor) waits for every deadline
and measures its lateness as cosim.realtime does. No assertion on speed (shared machine)."""
import numpy as np

from cosim.realtime import timing_report
from engine.realtime import bare_loop


def test_bare_loop_is_never_early_and_reports_consistently():
    lateness = bare_loop(500, period_ns=100_000)
    assert lateness.shape == (500,) and lateness.dtype == np.int64
    assert np.all(lateness >= 0)
    rep = timing_report(lateness, 100_000)
    assert rep["samples"] == 500
    assert rep["late_samples"] == int(np.sum(lateness > 100_000))
