"""The identification's one simulation of the RBW model over a record (identification/fitness.py,
simulate_into): the population fitness (paper eq. 5) and the output-error refinement both run it,
and it is the model core's BoucWen, InverseBoucWen and LinearBlock (docs/model.md)."""
import math

import numpy as np
import pytest

from fmus.pmp_model import BoucWen, InverseBoucWen, LinearBlock
from identification.fitness import BoucWenFitness, InverseBoucWenFitness
from identification.refine import OutputError

DT = 1e-4
X = (1.1, 0.8, 0.02, 0.005, 1300.0, 0.3)  # d alpha beta gamma fn zeta


@pytest.fixture(scope="module")
def record():
    """3000 samples of a 50 Hz sine around 20 V and a noisy displacement to fit."""
    k = np.arange(3000)
    u = 60.0 * np.sin(2 * np.pi * 50.0 * k * DT) + 20.0
    y = 0.9 * u + 0.05 * np.random.default_rng(3).standard_normal(k.size)
    return u, y


def _core_output(x, u):
    """G{d*u + H} by the core's Python objects, from rest at u[0] (as the plant starts)."""
    w = BoucWen(*x[:4], v0=u[0]).simulate(u)
    return LinearBlock.second_order(x[4], x[5], DT, x0=x[0] * u[0]).simulate(w)


def test_refinement_simulates_the_core_model(record):
    u, _ = record
    y = OutputError([record], DT).simulate(np.array(X))[0]
    core = _core_output(X, u)
    assert np.max(np.abs(y - core)) <= 1e-12 * np.max(np.abs(core))
    # another (fn, zeta) gives another output: the coefficients do reach the kernel
    other = OutputError([record], DT).simulate(np.array([*X[:4], 900.0, 0.3]))[0]
    assert np.max(np.abs(other - core)) > 1e-3


def test_population_rms_is_each_rows_rms_and_the_refinements(record):
    u, y = record
    skip = 17
    rows = np.array([X[:4], [0.9, -0.3, 0.05, 0.01], [1.0, 0.5, 0.01, 0.02]])  # last: beta < |gamma|
    f = BoucWenFitness(u, y, linear=LinearBlock.second_order(X[4], X[5], DT), skip=skip)
    rms = f(rows.T)
    for p, r in zip(rows[:2], rms[:2]):
        e = f.predict(p)[skip:] - y[skip:]
        assert r == pytest.approx(math.sqrt(np.mean(e * e)), rel=1e-12)
        assert r == f(p)  # one vector: the same kernel, the same bits
    assert rms[2] == np.inf
    # the refinement's objective on the same record is the population fitness's (skip 0)
    f0 = BoucWenFitness(u, y, linear=LinearBlock.second_order(X[4], X[5], DT))
    assert OutputError([record], DT).rms(np.array(X)) == pytest.approx(f0(np.array(X[:4])),
                                                                       rel=1e-12)


def test_static_outputs_are_the_core_blocks(record):
    u, y = record
    p = np.array(X[:4])
    forward = BoucWenFitness(u, y).model_output(p)
    assert np.max(np.abs(forward - BoucWen(*p, v0=u[0]).simulate(u))) <= 1e-12 * np.max(np.abs(forward))
    inverse = InverseBoucWenFitness(y, u, v0=0.0, H0=0.3).model_output(p)
    core = InverseBoucWen(*p, v0=0.0, H0=0.3).simulate(y)
    assert np.max(np.abs(inverse - core)) <= 1e-12 * np.max(np.abs(core))
    assert np.max(np.abs(inverse - (p[0] * y))) > 1e-3  # H' acts: the sign and H0 are used
