"""engine.jit: every compiled kernel equals the model core's Python function bit for bit, where
it keeps libm's functions (jit.compiled(elementary=False)); with engine/elementary.py's expm1 (the
namespace the engine uses) the Bouc-Wen step stays within a few ulp of it.

Each kernel runs on random inputs twice, as the FMUs run it (lists, plain floats) and compiled
(float64 arrays), and the outputs and the states it leaves must be equal to the last bit.
"""
import numpy as np
import pytest

from engine import jit
from fmus.pmp_model import Controller, RBWPlant
from fmus.pmp_model.plant import noise_samples

J = jit.compiled(elementary=False)  # libm's expm1: the core's Python to the bit
RNG_SEED = 20261214


def arr(x):
    return np.array(x, dtype=float)


def as_kernel(args):
    """Kernel arguments for numba: lists become float64 arrays, tuples and numbers stay."""
    return tuple(arr(x) if isinstance(x, list) else x for x in args)


def test_every_kernel_of_the_core_is_compiled_from_its_own_function():
    assert set(J.names) == set(jit.originals())
    for name, f in jit.originals().items():
        assert getattr(J, name).py_func.__code__ is f.__code__  # the core's code, not a copy
    order = list(J.names)
    assert order.index("bw_increment") < order.index("bw_step") < order.index("controller_step")
    assert order.index("df2t_step") < order.index("plant_step")


@pytest.mark.parametrize("scale", [0.01, 1.0, 50.0])
def test_bw_increment_and_bw_increment_n(scale):
    rng = np.random.default_rng(RNG_SEED)
    py = jit.originals()
    for _ in range(500):
        H, dv = rng.normal(0, 1), rng.normal(0, scale)
        beta = rng.uniform(0.2, 2.0)
        alpha, gamma = rng.uniform(-1, 1), rng.uniform(-0.99, 0.99) * beta
        assert J.bw_increment(H, dv, alpha, beta, gamma) == py["bw_increment"](H, dv, alpha, beta, gamma)
        n = rng.uniform(1.0, 3.0)
        assert (J.bw_increment_n(H, dv, alpha, beta, gamma, n)
                == py["bw_increment_n"](H, dv, alpha, beta, gamma, n))


@pytest.mark.parametrize("scale", [0.01, 1.0, 50.0])
def test_the_engines_bw_increment_is_the_cores_within_a_few_ulp(scale):
    fast, py = jit.compiled().bw_increment, jit.originals()["bw_increment"]
    rng = np.random.default_rng(RNG_SEED + 1)
    worst, differ = 0.0, 0
    for _ in range(2000):
        H, dv = rng.normal(0, 1), rng.normal(0, scale)
        beta = rng.uniform(0.2, 2.0)
        alpha, gamma = rng.uniform(-1, 1), rng.uniform(-0.99, 0.99) * beta
        got, want = fast(H, dv, alpha, beta, gamma), py(H, dv, alpha, beta, gamma)
        # H's rounding unit: the output's, or its inputs' where H - (H* - H)*expm1 cancels
        unit = np.spacing(max(abs(want), abs(H), abs(alpha / (beta - abs(gamma)))))
        worst = max(worst, abs(got - want) / unit)
        differ += got != want
    assert worst <= 4.0
    if scale < 50.0:  # (steps of 50 V put c*|dv| beyond the table: math.expm1 there)
        assert differ > 0  # it is engine.elementary's expm1 that runs


@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_df2t_step_and_rest(order):
    rng = np.random.default_rng(order)
    b, a = list(rng.normal(size=order + 1)), [1.0] + list(rng.uniform(-0.3, 0.3, order))
    zp, zj = [0.0] * order, np.zeros(order)
    x0 = float(rng.normal())
    jit.originals()["df2t_rest"](b, a, zp, x0)
    J.df2t_rest(arr(b), arr(a), zj, x0)
    assert zj.tolist() == zp
    step = jit.originals()["df2t_step"]
    for x in rng.normal(size=300).tolist():
        assert J.df2t_step(arr(b), arr(a), zj, x) == step(b, a, zp, x)
    assert zj.tolist() == zp


def test_play_and_pi_step():
    rng = np.random.default_rng(2)
    r, w = list(np.sort(rng.uniform(0, 4, 8))), list(rng.uniform(0, 1, 8))
    zp, zj = [0.0] * 8, np.zeros(8)
    py = jit.originals()
    for v in (10 * np.cumsum(rng.normal(size=400))).tolist():
        assert J.pi_step(zj, arr(r), arr(w), v) == py["pi_step"](zp, r, w, v)
    assert zj.tolist() == zp


EXTRAS = [dict(),
          dict(noise_std=0.01, noise_seed=4, adc_lsb=0.003, y_min=-1.0, y_max=30.0),
          dict(gain_drift=0.1, gain_drift_time=0.02, creep_gain=0.05, creep_tau=0.01,
               disturbance=0.4, disturbance_time=0.05, u_min=-5.0, u_max=30.0),
          # the extended plant (docs/model.md): asymmetry, two real poles, delay, three creep modes
          dict(d2=0.004, fp1=3000.0, fp2=7000.0, delay=2, creep_gain=0.03, creep_tau=0.02,
               creep_gain2=0.02, creep_tau2=0.005, creep_gain3=0.01, creep_tau3=0.001)]


@pytest.mark.parametrize("extras", EXTRAS)
def test_plant_step_and_measure(extras):
    plant = RBWPlant.from_parameters(fn=900.0, zeta=0.4, **extras)
    ref = RBWPlant.from_parameters(fn=900.0, zeta=0.4, **extras)
    bw_s, bw_p, b, a, z, s, p = as_kernel(ref._args)
    n = 1500
    u = 20 + 25 * np.sin(np.arange(n) * 0.05) + np.random.default_rng(5).normal(0, 3, n)
    noise = noise_samples(plant.extras.noise_seed, 0, n + 1)
    assert J.plant_measure(z, s, p, noise[0]) == plant.output()
    for k, uk in enumerate(u.tolist()):
        assert J.plant_step(bw_s, bw_p, b, a, z, s, p, uk) == plant.step(uk)
        assert J.plant_measure(z, s, p, noise[k + 1]) == plant.output()
    assert bw_s.tolist() == plant.bw.s and z.tolist() == plant.linear.z and s.tolist() == plant.s


CREEP = dict(creep_gain=0.03, creep_tau=0.02, creep_gain2=0.02, creep_tau2=0.005, creep_gain3=0.01,
             creep_tau3=0.001)


@pytest.mark.parametrize("creep", [{}, CREEP], ids=["", "creep"])
@pytest.mark.parametrize("mode", range(6))
def test_controller_step_in_every_mode(mode, creep):
    params = dict(mode=mode, kp=0.3, ki=300.0, kd=1e-4, mu=0.05, u_max=40.0, fn=1200.0, zeta=0.6,
                  **creep)
    c = Controller.from_parameters(**params)
    args = as_kernel(Controller.from_parameters(**params).kernel_arguments())
    rng = np.random.default_rng(10 + mode)
    r = 18 + 18 * np.sin(np.arange(2001) * 0.03) + rng.normal(0, 2, 2001)
    y = r + rng.normal(0, 1.5, 2001)
    r, y = r.tolist(), y.tolist()
    for k in range(2000):
        got = J.controller_step(*args, r[k], y[k], r[k + 1])
        assert got == (c.step(r[k], y[k], r[k + 1]), c.e, c.ym, c.kc), k
    states = [x for x in args if isinstance(x, np.ndarray)]
    mine = [x for x in c.kernel_arguments() if isinstance(x, list)]
    assert [s.tolist() for s in states] == mine  # every state left alike
    if mode in (1, 2, 4):
        assert c.pid.saturated != 0 or abs(c.pid.I) > 0  # the PID did run


def test_the_loop_cache_digest_covers_every_kernel_module():
    from engine import elementary, loopgen
    modules = {m.__name__ for m in jit.KERNELS}
    assert modules | {jit.__name__, elementary.__name__} == set(loopgen.KERNEL_SOURCES)
