"""CMTPDE against scipy.optimize.differential_evolution on the same Bouc-Wen fitness.

    .venv/bin/python benchmarks/bench_cmtpde.py [--seeds 20] [--popsize 20] [--maxiter 200]

Fitness: RMS of G{d*u + H} - y on the 1 Hz identification sine (3 s, 10 kHz) of the default
platform with 10 nm sensor noise, G the true linear block: the objective of the last rounds of
identification/fit.py. Noise keeps the minimum above zero, so "1e-6 relative" is meaningful.

Same budget for every solver: CMTPDE with D individuals in each of two populations evaluates
2*D per generation; scipy's popsize is a multiplier of the 4 parameters, so popsize = D/2 gives
the same 2*D per generation, and both run maxiter generations after the initial one (polish
off, tol 0 so that nobody stops early). The reference f* is the best fitness any run found; a
run succeeds when its best reaches f* * (1 + 1e-6), and "evaluations to reach" counts up to the
generation where it first did. Prints, does not assert.
"""
import argparse
import time

import numpy as np
from scipy.optimize import differential_evolution

from fmus.pmp_model.bouc_wen import BW_DEFAULTS, BoucWen
from fmus.pmp_model.linear import DT, LinearBlock
from identification.cmtpde import cmtpde
from identification.fit import BW_BOUNDS
from identification.fitness import BoucWenFitness
from pmp.experiments import IDENT_SINE


def make_fitness(duration, noise, seed=12345):
    u = IDENT_SINE.sample(int(round(duration / DT)), DT)
    G = LinearBlock.second_order(1500.0, 0.7)
    y = G.copy().simulate(BoucWen().simulate(u))
    y = y + noise * np.random.default_rng(seed).standard_normal(len(u))
    return BoucWenFitness(u, y, linear=G)


class Logged:
    """The fitness, logging every call's size and best value: the same history for all solvers."""

    def __init__(self, fit):
        self.fit, self.calls = fit, []

    def __call__(self, X):
        f = self.fit(X)
        self.calls.append((f.size, float(np.min(f))))
        return f

    def history(self):
        n, best = np.array(self.calls).T
        return np.cumsum(n).astype(int), np.minimum.accumulate(best)


def run_cmtpde(fit, seed, D, G):
    res = cmtpde(fit, BW_BOUNDS, popsize=D, maxiter=G, rng=seed, vectorized=True)
    return res.x


def run_scipy(strategy):
    def run(fit, seed, D, G):
        res = differential_evolution(fit, BW_BOUNDS, strategy=strategy, popsize=D // 2,
                                     maxiter=G, tol=0.0, polish=False, rng=seed,
                                     vectorized=True, updating="deferred")
        return res.x
    return run


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--popsize", type=int, default=20, help="CMTPDE D (scipy gets D/2)")
    ap.add_argument("--maxiter", type=int, default=200)
    ap.add_argument("--duration", type=float, default=3.0, help="seconds of 10 kHz data")
    ap.add_argument("--noise", type=float, default=0.01, help="sensor noise std [um]")
    args = ap.parse_args(argv)

    fit = make_fitness(args.duration, args.noise)
    t0 = time.perf_counter()
    fit(np.array([[1.0], [-0.5], [1.0], [-0.2]]))  # numba compile or cache load
    print(f"numba compile / cache load of the fitness kernel: {time.perf_counter() - t0:.2f} s")
    p_true = np.array(list(BW_DEFAULTS.values()))
    print(f"data: {fit.n_samples} samples, noise {args.noise} um; f(true parameters) = "
          f"{fit(p_true):.9f} um")
    print(f"budget: {2 * args.popsize * (args.maxiter + 1)} evaluations per run, "
          f"{args.seeds} seeds\n")

    solvers = {"CMTPDE": run_cmtpde, "scipy DE best1bin": run_scipy("best1bin"),
               "scipy DE rand1bin": run_scipy("rand1bin")}
    runs = {}
    for name, solve in solvers.items():
        fit.nfev = 0
        out = []
        t0 = time.perf_counter()
        for seed in range(args.seeds):
            log = Logged(fit)
            x = solve(log, seed, args.popsize, args.maxiter)
            out.append((x, *log.history()))
        seconds = time.perf_counter() - t0
        runs[name] = (out, seconds, fit.nfev)

    f_star = min(min(r[2][-1] for r in rs) for rs, _, _ in runs.values())
    target = f_star * (1.0 + 1e-6)
    print(f"f* = {f_star:.9f} um (best of all runs); target f* (1 + 1e-6)\n")
    head = (f"{'solver':<19} {'success':>8} {'evals to reach':>24} {'final f/f* - 1':>16} "
            f"{'max|gamma err|':>15} {'evals/s':>9} {'model steps/s':>14}")
    print(head)
    print("-" * len(head))
    for name, (rs, seconds, nfev) in runs.items():
        reach = []
        for x, hnfev, hist in rs:
            hit = np.flatnonzero(hist <= target)
            if hit.size:
                reach.append(int(hnfev[hit[0]]))
        final = np.median([r[2][-1] / f_star - 1.0 for r in rs])
        gam = max(abs(r[0][3] / p_true[3] - 1.0) for r in rs)
        ev = f"median {int(np.median(reach))}, max {max(reach)}" if reach else "-"
        print(f"{name:<19} {len(reach):>3}/{len(rs):<4} {ev:>24} {final:>16.2e} {gam:>15.4f} "
              f"{nfev / seconds:>9.0f} {nfev * fit.n_samples / seconds:>14.3e}")
    print("\nfinal f/f* - 1: median over seeds; max|gamma err|: worst relative error of gamma "
          "against the true value (noise included)")


if __name__ == "__main__":
    main()
