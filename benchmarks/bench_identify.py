"""Identification timing (moved here from the tests: no timed tests in the suite).

    .venv/bin/python benchmarks/bench_identify.py

Prints the time of the default Bouc-Wen fit (D = 20, Gmax = 200: 8,040 evaluations of 30,000
samples) on 3 s of the 1 Hz identification sine of the default platform. Prints, does not assert.
"""
import time

from fmus.pmp_model.bouc_wen import BoucWen
from fmus.pmp_model.linear import DT, LinearBlock
from identification.fit import fit_bouc_wen
from pmp.experiments import IDENT_SINE


def bw_fit_time():
    u = IDENT_SINE.sample(30000, DT)
    y = LinearBlock.second_order(1500.0, 0.7).simulate(BoucWen().simulate(u))
    fit_bouc_wen(u[:100], y[:100], maxiter=1, popsize=4)  # compile or load the numba cache
    t0 = time.perf_counter()
    res = fit_bouc_wen(u, y)
    seconds = time.perf_counter() - t0
    print(f"default BW fit: {res.nfev} evaluations of {res.samples} samples in {seconds:.2f} s "
          f"({res.nfev * res.samples / seconds:.3g} model steps/s)")
    return seconds


if __name__ == "__main__":
    bw_fit_time()
