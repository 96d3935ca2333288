"""Cross-mutation-based two-population differential evolution (CMTPDE), paper section 2.2.

The paper's equations (4)-(10) are images missing from its text; the algorithm below is a
reconstruction from its step list, with the details the text leaves open chosen as documented in
docs/identification.md ("CMTPDE as reconstructed"):

    (a) two populations P1, P2 of D individuals each, Gmax generations, exchange every K;
    (b) both initialised uniformly in [Pmin, Pmax]  (eq. 4: Pmin + rand(D, Np)*(Pmax - Pmin));
    (c) fitness f, bests Best1, Best2                (eq. 5);
    (d) P1: DE/rand/1 mutation v = x_r1 + F1*(x_r2 - x_r3), i != r1 != r2 != r3   (eq. 6),
        binomial crossover with rate CR and one forced component (eq. 7),
        greedy selection: the trial replaces x_i when f(trial) <= f(x_i)          (eq. 8);
    (f) P2: per individual, with probability Pcm the crossover operator (DE/rand/1/bin with F2),
        otherwise the mutation operator (the mutant v itself, all components), then selection;
    (g) every K generations Best1 replaces the worst of P2 and Best2 the worst of P1;
        the global best is the better of the two (eqs. 9, 10).

Components that leave the bounds are redrawn uniformly within them (as scipy does).

The interface follows scipy.optimize.differential_evolution (function over a solver class that
advances one generation per `__next__`, `OptimizeResult` out), so the two can be compared on the
same fitness: see benchmarks/bench_cmtpde.py. One difference: `popsize` is the paper's D, the
size of each population, not a multiplier of the number of parameters.
"""
import functools
import inspect
import multiprocessing
import warnings

import numpy as np
from scipy.optimize import OptimizeResult

from fmus.pmp_model._check import shown  # numpy scalars as numbers in messages


def _scalar(func, args, x):
    """func(x, *args) as a float; module level so that a process pool can pickle it."""
    return float(func(x, *args))


class CMTPDESolver:
    """State of one CMTPDE run; `next(solver)` advances one generation and returns (x, fun)."""

    def __init__(self, func, bounds, args=(), popsize=20, maxiter=200, K=10, F1=0.5, F2=0.8,
                 CR=0.9, Pcm=0.5, rng=None, callback=None, vectorized=False, workers=1, x0=None,
                 tol=0.0, atol=0.0, disp=False):
        self._pool = None
        self.func = func
        self.args = tuple(args)
        lo, hi = self._check_bounds(bounds)
        self.lower, self.upper = lo, hi
        self.span = hi - lo
        self.n_params = len(lo)
        self.D = int(popsize)
        if self.D < 4:
            raise ValueError(f"cmtpde: popsize = {shown(popsize)}: each population needs at least 4 "
                             "individuals (DE/rand/1 draws three others)")
        self.maxiter = int(maxiter)
        if self.maxiter < 0:
            raise ValueError(f"cmtpde: maxiter = {shown(maxiter)}: must be >= 0")
        self.K = int(K)
        if self.K < 1:
            raise ValueError(f"cmtpde: K = {shown(K)}: must be >= 1 (generations between exchanges)")
        for name, val, lo_, hi_ in (("F1", F1, 0.0, 2.0), ("F2", F2, 0.0, 2.0),
                                    ("CR", CR, 0.0, 1.0), ("Pcm", Pcm, 0.0, 1.0)):
            if not lo_ <= float(val) <= hi_:
                raise ValueError(f"cmtpde: {name} = {shown(val)}: must be within [{lo_}, {hi_}]")
        self.F1, self.F2, self.CR, self.Pcm = float(F1), float(F2), float(CR), float(Pcm)
        self.tol, self.atol = float(tol), float(atol)
        self.rng = np.random.default_rng(rng)
        self.callback = callback
        self.disp = disp
        self.vectorized = bool(vectorized)
        if self.vectorized and workers != 1:
            warnings.warn("cmtpde: vectorized=True evaluates the whole population in one call; "
                          "workers is ignored", UserWarning, stacklevel=3)
            workers = 1
        self._map = self._make_map(workers)

        self.nfev = 0
        self.nit = 0
        # eq. 4: Pmin + rand(D, Np) * (Pmax - Pmin), one matrix per population
        self.pop = [lo + self.rng.random((self.D, self.n_params)) * self.span for _ in range(2)]
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float)
            if x0.shape != (self.n_params,):
                raise ValueError(f"cmtpde: x0 has shape {x0.shape}, expected ({self.n_params},)")
            if np.any(x0 < lo) or np.any(x0 > hi):
                raise ValueError(f"cmtpde: x0 = {x0.tolist()} is outside the bounds")
            self.pop[0][0] = x0
        energies = self._evaluate(np.vstack(self.pop))
        self.energy = [energies[:self.D], energies[self.D:]]
        self.history = {"fun": [], "fun1": [], "fun2": [], "nfev": []}
        self._record()

    # ---- set-up --------------------------------------------------------------------------
    @staticmethod
    def _check_bounds(bounds):
        if hasattr(bounds, "lb") and hasattr(bounds, "ub"):  # scipy.optimize.Bounds
            lo, hi = np.broadcast_arrays(np.asarray(bounds.lb, float), np.asarray(bounds.ub, float))
        else:
            b = np.asarray(bounds, dtype=float)
            if b.ndim != 2 or b.shape[1] != 2:
                raise ValueError("cmtpde: bounds must be a sequence of (min, max) pairs")
            lo, hi = b[:, 0], b[:, 1]
        lo, hi = np.array(lo, float), np.array(hi, float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("cmtpde: bounds must be finite")
        bad = np.flatnonzero(~(hi > lo))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"cmtpde: bounds[{i}] = ({lo[i]}, {hi[i]}): need min < max")
        return lo, hi

    def _make_map(self, workers):
        if callable(workers):
            return workers
        workers = int(workers)
        if workers == 1:
            return map
        self._pool = multiprocessing.Pool(None if workers == -1 else workers)
        return self._pool.map

    def close(self):
        if getattr(self, "_pool", None) is not None:
            self._pool.terminate()
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        self.close()

    # ---- evaluation ----------------------------------------------------------------------
    def _evaluate(self, X):
        """Fitness of every row of X; non-finite values count as +inf (never selected)."""
        if self.vectorized:
            f = np.asarray(self.func(X.T, *self.args), dtype=float)
            if f.shape != (len(X),):
                raise RuntimeError(f"cmtpde: vectorized func returned shape {f.shape}, expected "
                                   f"({len(X)},): it gets x of shape (N, S) and must return (S,)")
        else:
            f = np.array(list(self._map(functools.partial(_scalar, self.func, self.args), X)),
                         dtype=float)
        self.nfev += len(X)
        f[~np.isfinite(f)] = np.inf
        return f

    # ---- operators -----------------------------------------------------------------------
    def _mutants(self, P, F):
        """DE/rand/1 (eq. 6) for every individual: three distinct others r1, r2, r3 != i."""
        D = len(P)
        # a random permutation of the others per row: rank random keys, with i's key pushed last
        keys = self.rng.random((D, D))
        keys[np.arange(D), np.arange(D)] = 2.0
        r = np.argsort(keys, axis=1)[:, :3]
        return P[r[:, 0]] + F * (P[r[:, 1]] - P[r[:, 2]])

    def _crossover(self, P, V):
        """Binomial crossover (eq. 7): component j from the mutant when l_j <= CR or j = j_rand."""
        D, n = P.shape
        take = self.rng.random((D, n)) <= self.CR
        take[np.arange(D), self.rng.integers(0, n, D)] = True
        return np.where(take, V, P)

    def _enforce_bounds(self, T):
        out = (T < self.lower) | (T > self.upper)
        if np.any(out):
            redraw = self.lower + self.rng.random(T.shape) * self.span
            T = np.where(out, redraw, T)
        return T

    def _trials(self):
        P1, P2 = self.pop
        # population 1: DE/rand/1/bin with F1
        T1 = self._crossover(P1, self._mutants(P1, self.F1))
        # population 2: crossover operator with probability Pcm, else the mutation operator
        V2 = self._mutants(P2, self.F2)
        use_crossover = self.rng.random(self.D) < self.Pcm
        T2 = np.where(use_crossover[:, None], self._crossover(P2, V2), V2)
        return self._enforce_bounds(T1), self._enforce_bounds(T2)

    def _exchange(self):
        """Step (g): each population's best replaces the other's worst."""
        (P1, P2), (E1, E2) = self.pop, self.energy
        b1, b2 = int(np.argmin(E1)), int(np.argmin(E2))
        w1, w2 = int(np.argmax(E1)), int(np.argmax(E2))
        best1, f1 = P1[b1].copy(), E1[b1]
        best2, f2 = P2[b2].copy(), E2[b2]
        P2[w2], E2[w2] = best1, f1
        P1[w1], E1[w1] = best2, f2

    # ---- iteration -----------------------------------------------------------------------
    @property
    def best(self):
        """(x, f) of the global best: the better of Best1 and Best2 (eqs. 9, 10)."""
        j = 0 if self.energy[0].min() <= self.energy[1].min() else 1
        i = int(np.argmin(self.energy[j]))
        return self.pop[j][i].copy(), float(self.energy[j][i])

    @property
    def x(self):
        return self.best[0]

    @property
    def convergence(self):
        """std/mean of all energies, as scipy reports it (inf while any energy is inf)."""
        E = np.concatenate(self.energy)
        if not np.all(np.isfinite(E)):
            return np.inf
        return float(np.std(E) / (abs(np.mean(E)) + np.finfo(float).tiny))

    def converged(self):
        E = np.concatenate(self.energy)
        if self.tol == 0.0 and self.atol == 0.0 or not np.all(np.isfinite(E)):
            return False
        return bool(np.std(E) <= self.atol + self.tol * abs(np.mean(E)))

    def _record(self):
        self.history["fun"].append(self.best[1])
        self.history["fun1"].append(float(self.energy[0].min()))
        self.history["fun2"].append(float(self.energy[1].min()))
        self.history["nfev"].append(self.nfev)

    def __iter__(self):
        return self

    def __next__(self):
        if self.nit >= self.maxiter:
            raise StopIteration
        T1, T2 = self._trials()
        f = self._evaluate(np.vstack([T1, T2]))
        for j, (T, fT) in enumerate(((T1, f[:self.D]), (T2, f[self.D:]))):
            keep = fT <= self.energy[j]  # eq. 8, greedy selection
            self.pop[j][keep] = T[keep]
            self.energy[j][keep] = fT[keep]
        self.nit += 1
        if self.nit % self.K == 0:
            self._exchange()
        self._record()
        return self.best

    def result(self, message, success):
        x, fun = self.best
        return OptimizeResult(
            x=x, fun=fun, nfev=self.nfev, nit=self.nit, success=success, message=message,
            population=np.vstack(self.pop), population_energies=np.concatenate(self.energy),
            history_fun=np.array(self.history["fun"]), history_fun1=np.array(self.history["fun1"]),
            history_fun2=np.array(self.history["fun2"]), history_nfev=np.array(self.history["nfev"]))

    def _run_callback(self):
        if self.callback is None:
            return False
        x, fun = self.best
        params = list(inspect.signature(self.callback).parameters)
        if params == ["intermediate_result"]:
            res = OptimizeResult(x=x, fun=fun, nit=self.nit, nfev=self.nfev,
                                 convergence=self.convergence)
            try:
                return bool(self.callback(intermediate_result=res))
            except StopIteration:
                return True
        return bool(self.callback(x, convergence=self.convergence))

    def solve(self):
        try:
            message, success = f"Maximum number of generations ({self.maxiter}) reached.", True
            for _ in self:
                if self.disp:
                    print(f"cmtpde generation {self.nit}: f(x) = {self.best[1]:.6g}")
                if self._run_callback():
                    message, success = "callback function requested stop early", False
                    break
                if self.converged():
                    message = "Optimization terminated successfully (population converged)."
                    break
            if not np.isfinite(self.best[1]):
                message, success = "no individual had a finite fitness", False
            return self.result(message, success)
        finally:
            self.close()


def cmtpde(func, bounds, args=(), popsize=20, maxiter=200, K=10, F1=0.5, F2=0.8, CR=0.9,
           Pcm=0.5, rng=None, callback=None, vectorized=False, workers=1, x0=None, tol=0.0,
           atol=0.0, disp=False):
    """Minimise func over bounds by CMTPDE (paper section 2.2, reconstructed; see module doc).

    func(x, *args) -> float with x of shape (N,); with vectorized=True func gets x of shape
    (N, S) and returns shape (S,), as in scipy.optimize.differential_evolution.
    popsize is D, the size of EACH of the two populations (2*D evaluations per generation);
    maxiter is Gmax; K the generations between exchanges of the bests; F1, F2 the populations'
    mutation factors; CR the crossover rate; Pcm the probability that an individual of
    population 2 uses the crossover rather than the mutation operator. rng: seed or Generator.
    tol, atol: stop early when std(energies) <= atol + tol*|mean(energies)| (0, 0: run all
    Gmax generations, as the paper does). callback(intermediate_result) or callback(xk,
    convergence) after every generation; a true return stops.

    Returns an OptimizeResult with x, fun, nfev, nit, success, message, population,
    population_energies and the per-generation history arrays history_fun (global best),
    history_fun1, history_fun2 (bests of the two populations) and history_nfev (index 0 is
    after initialisation).
    """
    solver = CMTPDESolver(func, bounds, args=args, popsize=popsize, maxiter=maxiter, K=K, F1=F1,
                          F2=F2, CR=CR, Pcm=Pcm, rng=rng, callback=callback, vectorized=vectorized,
                          workers=workers, x0=x0, tol=tol, atol=atol, disp=disp)
    return solver.solve()
