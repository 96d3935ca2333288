"""The extended plant's optional parts (docs/model.md, "Extended plant"): each off by default (the
paper's samples to the bit), each checked against what it claims, computed another way."""
import numpy as np
import pytest
from scipy import signal

from fmus.pmp_model import DT, RBWPlant
from fmus.pmp_model.bouc_wen import BoucWen, InverseBoucWen
from fmus.pmp_model.linear import LinearBlock, plant_coefficients, second_order_coefficients

U = 18 * np.sin(2 * np.pi * 7 * np.arange(4000) * DT + 1.5 * np.pi) + 18


def test_every_part_off_by_default_gives_the_papers_samples_exactly():
    b, a = plant_coefficients()
    b0, a0 = second_order_coefficients()
    assert np.array_equal(b, b0) and np.array_equal(a, a0)
    off = dict(d2=0.0, fp1=0.0, fp2=0.0, delay=0, creep_gain2=0.0, creep_gain3=0.0)
    y1, w1 = RBWPlant.from_parameters(**off).simulate(U)
    y0, w0 = RBWPlant.from_parameters().simulate(U)
    assert np.array_equal(y1, y0) and np.array_equal(w1, w0)


def test_asymmetry_adds_d2_v_squared_to_the_static_output():
    w0 = BoucWen().simulate(U)
    w2 = BoucWen(d2=0.003).simulate(U)
    np.testing.assert_allclose(w2 - w0, 0.003 * U * U, rtol=0, atol=1e-12)
    r = np.linspace(0, 30, 50)
    u0 = InverseBoucWen().simulate(r)
    np.testing.assert_allclose(InverseBoucWen(d2=-0.001).simulate(r) - u0, -0.001 * r * r,
                               atol=1e-12)


@pytest.mark.parametrize("fp1,fp2", [(3000.0, 0.0), (2000.0, 6000.0)])
def test_real_poles_are_the_zoh_of_the_continuous_product(fp1, fp2):
    """ZOH is exact for a step: the discrete step response equals the continuous one (scipy's
    step of the product transfer function) at the sample instants."""
    wn, zeta = 2 * np.pi * 1200.0, 0.5
    num, den = [wn * wn], [1.0, 2 * zeta * wn, wn * wn]
    for f in (fp1, fp2):
        if f:
            p = 2 * np.pi * f
            num, den = np.polymul(num, [p]), np.polymul(den, [1.0, p])
    t = np.arange(60) * DT
    _, y_c = signal.step((num, den), T=t)
    G = LinearBlock.plant(1200.0, zeta, fp1, fp2)
    y_d = G.simulate(np.ones(60))
    np.testing.assert_allclose(y_d[1:], y_c[1:], atol=1e-9)
    assert G.order == 2 + bool(fp1) + bool(fp2) and abs(G.dc_gain - 1) < 1e-12
    assert np.all(np.abs(G.poles) < 1)


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_delay_shifts_the_response_by_whole_samples(delay):
    x = np.random.default_rng(1).normal(size=500)
    y0 = LinearBlock.plant(900.0, 0.6, 4000.0).simulate(x)
    yd = LinearBlock.plant(900.0, 0.6, 4000.0, delay=delay).simulate(x)
    assert np.array_equal(yd[:delay], np.zeros(delay))
    np.testing.assert_allclose(yd[delay:], y0[:-delay], atol=1e-13)


def test_three_creep_modes_approach_their_gains_with_their_time_constants():
    """A held input: each mode i reaches gain_i * w as 1 - (1 - dt/tau_i)^k (explicit Euler,
    the plant's own discretisation); G has settled long before."""
    modes = dict(creep_gain=0.03, creep_tau=0.05, creep_gain2=0.02, creep_tau2=0.01,
                 creep_gain3=0.01, creep_tau3=0.002)
    n = 3000
    y_c, w = RBWPlant.from_parameters(**modes).simulate(np.full(n, 10.0))
    y_0, _ = RBWPlant.from_parameters().simulate(np.full(n, 10.0))
    k = np.arange(n)
    expect = sum(g * w[0] * (1 - (1 - DT / tau) ** k) for g, tau in
                 ((0.03, 0.05), (0.02, 0.01), (0.01, 0.002)))
    np.testing.assert_allclose(y_c - y_0, expect, atol=1e-9)


@pytest.mark.parametrize("params,key", [
    (dict(creep_gain2=0.01), "creep_gain"), (dict(creep_gain=0.01, creep_gain3=0.01), "creep_gain"),
    (dict(delay=4), "delay"), (dict(delay=1.5), "delay"), (dict(fp1=-5.0), "fp1"),
    (dict(creep_gain=0.1, creep_tau2=0.0), "creep_tau2"), (dict(d2=float("nan")), "d2")])
def test_bad_extended_parameter_is_one_message_naming_it(params, key):
    with pytest.raises(ValueError, match=key):
        RBWPlant.from_parameters(**params)


def test_zoh_poles_equals_cont2discrete():
    from fmus.pmp_model.linear import plant_poles, zoh, zoh_poles
    for fn, zeta, poles in ((1500.0, 0.7, ()), (700.0, 1.5, (5000.0,)), (1200.0, 0.3, (2000.0, 6000.0))):
        wn = 2 * np.pi * fn
        num, den = np.array([wn * wn]), np.array([1.0, 2 * zeta * wn, wn * wn])
        for f in poles:
            num, den = num * 2 * np.pi * f, np.polymul(den, [1.0, 2 * np.pi * f])
        b2, a2 = zoh(num, den)
        b, a = zoh_poles(plant_poles(fn, zeta, poles))
        np.testing.assert_allclose(b, b2 / a2[0], atol=1e-13)
        np.testing.assert_allclose(a, a2 / a2[0], atol=1e-13)
    with pytest.raises(ValueError, match="repeated pole"):
        zoh_poles(plant_poles(1000.0, 1.0))
