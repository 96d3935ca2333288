"""CMTPDE, the numba population fitness and the RLS estimator of identification/."""
import numpy as np
import pytest
from scipy.optimize import OptimizeResult

from fmus.pmp_model.bouc_wen import BW_DEFAULTS, IBW_DEFAULTS, BoucWen, InverseBoucWen
from fmus.pmp_model.linear import LinearBlock
from identification.cmtpde import CMTPDESolver, cmtpde
from identification.fitness import BoucWenFitness, InverseBoucWenFitness
from identification.rls import ARXRLS, frequency_response_error

from .excitations import ident_sine, sweep

P_BW = np.array(list(BW_DEFAULTS.values()))
P_IBW = np.array(list(IBW_DEFAULTS.values()))


def sphere(x):
    return float(np.sum((np.asarray(x) - 0.3) ** 2))


def sphere_vec(X):  # scipy's vectorized convention: X has shape (N, S)
    return np.sum((X - 0.3) ** 2, axis=0)


def rosenbrock(x):
    x = np.asarray(x)
    return float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2))


# ---- CMTPDE -------------------------------------------------------------------------------
def test_cmtpde_result_has_scipy_shape_and_history():
    res = cmtpde(sphere, [(-2, 2)] * 3, popsize=10, maxiter=30, rng=1)
    assert isinstance(res, OptimizeResult)
    for key in ("x", "fun", "nfev", "nit", "success", "message", "history_fun", "history_fun1",
                "history_fun2", "history_nfev", "population", "population_energies"):
        assert key in res
    assert res.nit == 30
    assert res.nfev == 2 * 10 * (30 + 1)  # two populations of D, initial generation included
    assert len(res.history_fun) == 31
    # the global best is the better of the two populations' bests and never gets worse
    assert np.allclose(res.history_fun, np.minimum(res.history_fun1, res.history_fun2))
    assert np.all(np.diff(res.history_fun) <= 0)
    assert res.fun == res.history_fun[-1] == sphere(res.x)


def test_cmtpde_converges_on_sphere_and_rosenbrock():
    res = cmtpde(sphere, [(-5, 5)] * 4, popsize=15, maxiter=150, rng=0)
    assert np.max(np.abs(res.x - 0.3)) < 1e-4
    res = cmtpde(rosenbrock, [(-2, 2)] * 3, popsize=20, maxiter=400, rng=0)
    assert np.max(np.abs(res.x - 1.0)) < 1e-3


def test_cmtpde_seeded_and_vectorized_equal_serial():
    a = cmtpde(sphere, [(-2, 2)] * 3, popsize=8, maxiter=20, rng=42)
    b = cmtpde(sphere, [(-2, 2)] * 3, popsize=8, maxiter=20, rng=42)
    c = cmtpde(sphere_vec, [(-2, 2)] * 3, popsize=8, maxiter=20, rng=42, vectorized=True)
    d = cmtpde(sphere, [(-2, 2)] * 3, popsize=8, maxiter=20, rng=43)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.x, c.x)
    assert not np.array_equal(a.x, d.x)


def test_cmtpde_keeps_bounds():
    seen = []

    def f(X):
        seen.append(X.copy())
        return np.sum((X - 5.0) ** 2, axis=0)  # optimum outside the box: pushes on the bound

    bounds = [(-1.0, 1.0), (0.0, 2.0)]
    res = cmtpde(f, bounds, popsize=10, maxiter=40, rng=3, vectorized=True)
    X = np.hstack(seen)
    assert np.all(X[0] >= -1) and np.all(X[0] <= 1) and np.all(X[1] >= 0) and np.all(X[1] <= 2)
    assert res.x[0] > 0.99 and res.x[1] > 1.99


def test_cmtpde_exchange_every_K():
    s = CMTPDESolver(sphere, [(-3, 3)] * 2, popsize=6, maxiter=10, K=3, rng=5)
    for _ in range(2):
        next(s)
    assert s.nit == 2
    next(s)  # generation 3: exchange after selection
    b1 = s.pop[0][np.argmin(s.energy[0])]
    b2 = s.pop[1][np.argmin(s.energy[1])]
    # each population now holds the other's best
    assert any(np.array_equal(b2, x) for x in s.pop[0])
    assert any(np.array_equal(b1, x) for x in s.pop[1])
    assert s.energy[0].min() == s.energy[1].min()


def test_cmtpde_population2_operator_choice():
    # Pcm = 1: population 2 always crosses over, so with CR = 0 a trial differs from its parent
    # in exactly one component; Pcm = 0: the pure mutant, all components differ
    for pcm, expect in ((1.0, 1), (0.0, 3)):
        s = CMTPDESolver(sphere, [(-3, 3)] * 3, popsize=8, maxiter=1, CR=0.0, Pcm=pcm, rng=2)
        P2 = s.pop[1].copy()
        _, T2 = s._trials()
        changed = np.count_nonzero(T2 != P2, axis=1)
        assert np.all(changed == expect)


def test_cmtpde_callback_stop_x0_and_tol():
    calls = []
    res = cmtpde(sphere, [(-2, 2)] * 2, popsize=6, maxiter=50, rng=0,
                 callback=lambda intermediate_result: calls.append(intermediate_result.fun) or
                 len(calls) >= 5)
    assert res.nit == 5 and not res.success and len(calls) == 5
    res = cmtpde(sphere, [(-2, 2)] * 2, popsize=6, maxiter=0, rng=0, x0=[0.3, 0.3])
    assert res.fun == 0.0
    res = cmtpde(sphere, [(-2, 2)] * 2, popsize=10, maxiter=1000, rng=0, tol=0.01)
    assert res.success and res.nit < 1000 and "converged" in res.message
    with pytest.raises(ValueError, match="bounds"):
        cmtpde(sphere, [(1, 0)], popsize=6)
    with pytest.raises(ValueError, match="popsize"):
        cmtpde(sphere, [(0, 1)], popsize=3)


def test_cmtpde_workers_map_like():
    res = cmtpde(sphere, [(-2, 2)] * 2, popsize=6, maxiter=5, rng=0, workers=map)
    ref = cmtpde(sphere, [(-2, 2)] * 2, popsize=6, maxiter=5, rng=0)
    pool = cmtpde(sphere, [(-2, 2)] * 2, popsize=6, maxiter=5, rng=0, workers=2)
    assert np.array_equal(res.x, ref.x) and np.array_equal(pool.x, ref.x)


# ---- fitness --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sine_data():
    _, u = ident_sine(1.0)
    w = BoucWen().simulate(u)
    y = LinearBlock.second_order().simulate(w)
    return u, w, y


def test_fitness_matches_core_models(sine_data):
    u, w, y = sine_data
    f = BoucWenFitness(u, w)
    assert np.max(np.abs(f.model_output(P_BW) - w)) < 1e-12  # the same recursion as the core
    assert f(P_BW) < 1e-12
    p = P_BW * [1.01, 0.98, 1.02, 1.05]
    e = BoucWen(*p).simulate(u) - w
    assert f(p) == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-10)
    # with the linear block after the static one: compare to G{w}
    g = BoucWenFitness(u, y, linear=LinearBlock.second_order())
    assert g(P_BW) < 1e-10
    e = LinearBlock.second_order().simulate(BoucWen(*p).simulate(u)) - y
    assert g(p) == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-10)
    # inverse: u_model = d'*r - H'(r)
    r = y
    ibw = InverseBoucWenFitness(r, u)
    e = InverseBoucWen(*P_IBW).simulate(r) - u
    assert ibw(P_IBW) == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-10)


def test_fitness_vectorized_and_unbounded(sine_data):
    u, w, _ = sine_data
    f = BoucWenFitness(u, w)
    X = np.column_stack([P_BW, P_BW * 1.1, [1.0, -0.5, 0.1, 0.2]])  # last: beta < |gamma|
    out = f(X)
    assert out.shape == (3,)
    assert out[0] == f(P_BW) and out[1] == f(P_BW * 1.1)
    assert out[2] == np.inf
    assert f.nfev == 5


# ---- RLS ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sweep_data():
    _, u = sweep(1.0, 100.0, 2.0)
    w = BoucWen().simulate(u)
    G = LinearBlock.second_order(1500.0, 0.7)
    return w, G.copy().simulate(w), G


def test_rls_recovers_zoh_block_exactly(sweep_data):
    w, y, G = sweep_data
    est = ARXRLS(iv_iterations=0).fit(w, y)
    assert np.allclose(est.linear_.b, G.b, atol=1e-7) and np.allclose(est.linear_.a, G.a, atol=1e-7)
    assert est.fn_ == pytest.approx(1500.0, rel=1e-5) and est.zeta_ == pytest.approx(0.7, rel=1e-5)
    assert est.linear_.dc_gain == pytest.approx(1.0, abs=1e-12)


def test_rls_noise_bias_removed_by_instrumental_variables(sweep_data):
    w, y, G = sweep_data
    yn = y + 0.01 * np.random.default_rng(7).standard_normal(len(y))
    f = np.linspace(1, 100, 100)
    plain = ARXRLS(iv_iterations=0).fit(w, yn)
    iv = ARXRLS().fit(w, yn)
    # equation-error RLS: in-band response right, poles far off; IV: both right
    assert frequency_response_error(plain.linear_, G, f)[0] < 0.01
    assert plain.fn_ > 2500.0
    assert abs(iv.fn_ / 1500.0 - 1) < 0.05 and abs(iv.zeta_ / 0.7 - 1) < 0.02
    mag, ph = frequency_response_error(iv.linear_, G, f)
    assert mag < 0.01 and ph < 0.05


def test_rls_forgetting_tracks_a_change():
    _, u = sweep(1.0, 100.0, 2.0)
    w = BoucWen().simulate(u)
    G1, G2 = LinearBlock.second_order(1500.0, 0.7), LinearBlock.second_order(1000.0, 0.5)
    y = np.concatenate([G1.simulate(w[:10000]), G2.simulate(w[10000:])])
    est = ARXRLS(lam=0.999, iv_iterations=0, reset_every=5000).fit(w, y)
    assert est.fn_ == pytest.approx(1000.0, rel=0.02) and est.zeta_ == pytest.approx(0.5, rel=0.02)
    with pytest.raises(ValueError, match="lambda"):
        ARXRLS(lam=1.5)
