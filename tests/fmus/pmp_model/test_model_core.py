"""The model core against the equations of docs/model.md, with numbers that can fail."""
import math

import numpy as np
import pytest
from scipy import signal

from fmus.pmp_model import (BW_DEFAULTS, DT, IBW_DEFAULTS, BoucWen, Controller, InverseBoucWen, LinearBlock, PlatformExtras,
                            PrandtlIshlinskii, RBWPlant, error_figures, play_operators,
                            simulate_closed_loop, PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS)
from cosim.references import Sine
from fmus.pmp_model.bouc_wen import bw_increment, bw_loop_bound
from fmus.pmp_model.prandtl_ishlinskii import default_fit


def t_grid(T):
    return np.arange(int(round(T / DT))) * DT


def id_sine(T=2.0, f=1.0):
    """The paper's identification input u = 18 sin(2 pi f t + 1.5 pi) + 18 V."""
    t = t_grid(T)
    return 18.0 * np.sin(2 * np.pi * f * t + 1.5 * np.pi) + 18.0


def branch_at(v, w, level, rising):
    """w where v crosses `level` on the rising or falling branch (last period)."""
    dv = np.diff(v)
    idx = np.where((dv > 0) if rising else (dv < 0))[0]
    idx = idx[idx > len(v) // 2]
    vv, ww = v[idx], w[idx]
    order = np.argsort(vv)
    return float(np.interp(level, vv[order], ww[order]))


def test_default_loop_is_counter_clockwise_and_09um_wide_at_mid_span():
    u = id_sine(2.0)
    y, w = RBWPlant().simulate(u)
    up = branch_at(u, w, 18.0, rising=True)
    down = branch_at(u, w, 18.0, rising=False)
    width = down - up
    assert width > 0, "ascending branch must lie below the descending one (counter-clockwise)"
    assert 0.75 < width < 1.05, width
    assert 38.5 < w.max() < 40.5 and abs(w.min()) < 0.05


def euler(H, dv, alpha, beta, gamma, m):
    """The n = 1 recursion written out (explicit Euler in v) over dv in m equal parts."""
    h = dv / m
    for _ in range(m):
        H = H + alpha * h - beta * abs(h) * H - gamma * h * abs(H)
    return H


BW = (BW_DEFAULTS["alpha"], BW_DEFAULTS["beta"], BW_DEFAULTS["gamma"])
IBW = (IBW_DEFAULTS["alpha"], IBW_DEFAULTS["beta"], IBW_DEFAULTS["gamma"])
INCREMENTS = [(0.0, 1.0), (0.3, -2.0), (-0.3, 2.0), (0.4, 0.5), (-0.1, -0.05), (0.2, 0.01),
              (0.0, -3.0), (0.35, 5.0), (-0.42, 0.3), (0.05, -0.7)]


@pytest.mark.parametrize("params", [BW, IBW, (0.8, 1.5, 1.2), (-0.3, 0.9, 0.0)])
def test_exact_step_equals_a_finely_substepped_recursion(params):
    # Richardson's extrapolation of 1e5 and 2e5 Euler parts: its own error is ~1e-11
    for H, dv in INCREMENTS:
        fine = 2.0 * euler(H, dv, *params, 200000) - euler(H, dv, *params, 100000)
        assert abs(bw_increment(H, dv, *params) - fine) <= 1e-9, (H, dv)


def test_exact_step_crosses_zero_once_within_an_increment():
    # from H = 0.4 a rising input drives H toward H* = alpha/(beta + gamma) < 0; it reaches zero
    # after 0.59 V, so dv = 1 crosses inside the increment and dv = 0.5 does not
    alpha, beta, gamma = BW
    x0 = math.log1p(0.4 * (beta + gamma) / -alpha) / (beta + gamma)
    assert 0.5 < x0 < 1.0
    assert bw_increment(0.4, x0 * (1 - 1e-9), *BW) > 0.0 > bw_increment(0.4, x0 * (1 + 1e-9), *BW)
    for dv in (0.5, 1.0):
        fine = 2.0 * euler(0.4, dv, *BW, 200000) - euler(0.4, dv, *BW, 100000)
        assert abs(bw_increment(0.4, dv, *BW) - fine) <= 1e-9
    # the second leg runs on the other sign: same as stepping to the crossing, then on from zero
    assert abs(bw_increment(0.4, 1.0, *BW) - bw_increment(0.0, 1.0 - x0, *BW)) < 1e-12


@pytest.mark.parametrize("parts", [2, 7, 100, 1000])
def test_hysteresis_is_rate_independent_at_any_step_size(parts):
    # the same path of v sampled coarsely (one sample per monotone leg) and finely
    corners = [0.0, 30.0, 5.0, 25.0, -3.0, 40.0, 12.0, 12.5, 0.0]
    fine = np.concatenate([np.linspace(a, b, parts, endpoint=False)
                           for a, b in zip(corners[:-1], corners[1:])] + [corners[-1:]])
    bw_c, bw_f = BoucWen(), BoucWen()
    coarse_H = []
    for v in corners[1:]:
        bw_c.step(v)
        coarse_H.append(bw_c.H)
    fine_H = []
    for k, v in enumerate(fine.tolist()):
        bw_f.step(v)
        if k > 0 and k % parts == 0:
            fine_H.append(bw_f.H)
    assert np.max(np.abs(np.array(coarse_H) - np.array(fine_H))) < 1e-12


def test_exact_step_is_stable_for_huge_increments():
    bound = bw_loop_bound(*BW)
    for H0 in (-0.4, 0.0, 0.4):
        for dv in (150.0, -150.0, 1e6, -1e6, 1e300):
            H = bw_increment(H0, dv, *BW)
            assert math.isfinite(H) and abs(H) <= bound * (1 + 1e-12), (H0, dv, H)
    assert math.isnan(bw_increment(0.2, math.nan, *BW))  # a NaN input is not swallowed
    # after a huge increment H sits at its limit H* = alpha/(beta*s + gamma*sigma)
    assert abs(bw_increment(0.0, 1e6, *BW) - BW[0] / (BW[1] - BW[2])) < 1e-15


def test_exact_step_agrees_with_the_one_step_recursion_at_1hz():
    # the 1 Hz identification sine moves at most 0.011 V a sample: the recursion of the previous
    # core (one Euler step a sample) and the exact step differ by less than half a nanometre
    v = id_sine(2.0)
    w = BoucWen().simulate(v)
    H, vp, ref = 0.0, 0.0, []
    for vk in v.tolist():
        H = euler(H, vk - vp, *BW, 1)
        vp = vk
        ref.append(BW_DEFAULTS["d"] * vk + H)
    assert np.max(np.abs(w - np.array(ref))) < 5e-4  # um
    assert np.sqrt(np.mean((w - np.array(ref)) ** 2)) < 2e-4


def test_general_n_reduces_to_n1():
    v = id_sine(0.5)
    a = BoucWen(n=1.0000000001).simulate(v)
    b = BoucWen(n=1.0000000002).simulate(v)
    assert np.max(np.abs(a - b)) < 1e-6  # the general recursion is continuous in n ...
    exact = BoucWen(n=1.0).simulate(v)
    assert np.max(np.abs(a - exact)) < 5e-4  # ... and its n -> 1 limit is the exact n = 1 block
    c = BoucWen(n=2.0).simulate(v)
    assert np.max(np.abs(exact - c)) > 1e-3  # n changes the loop's sharpness


@pytest.mark.parametrize("f", [10.0, 50.0, 100.0])
def test_y_against_w_has_the_linear_blocks_frequency_response(f):
    u = id_sine(0.3, f)
    y, w = RBWPlant().simulate(u)
    n_per = int(round(1 / f / DT))
    k0 = len(u) - 2 * n_per  # two whole periods after the transient
    t = np.arange(len(u)) * DT
    X = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)])[k0:]
    cy = np.linalg.lstsq(X, y[k0:], rcond=None)[0]
    cw = np.linalg.lstsq(X, w[k0:], rcond=None)[0]
    H_meas = complex(cy[0], cy[1]) / complex(cw[0], cw[1])
    G = LinearBlock.second_order()
    z = np.exp(1j * 2 * np.pi * f * DT)
    H_ref = np.polyval(G.b, z) / np.polyval(G.a, z)  # b, a in descending powers of z
    assert abs(H_ref - G.frequency_response([f])[0]) < 1e-12  # scipy.signal.freqz agrees
    assert abs(abs(H_meas) / abs(H_ref) - 1) < 0.01
    assert abs(np.angle(H_meas) / np.angle(H_ref) - 1) < 0.01
    assert np.angle(H_ref) < 0  # a lag, as the platform shows


def test_linear_block_is_zoh_of_second_order():
    G = LinearBlock.second_order(1500, 0.7)
    wn = 2 * np.pi * 1500
    bd, ad, _ = signal.cont2discrete(([wn ** 2], [1, 2 * 0.7 * wn, wn ** 2]), DT, "zoh")
    assert np.allclose(G.b, np.squeeze(bd), atol=1e-15) and np.allclose(G.a, ad, atol=1e-15)
    fn, zeta = G.natural_frequency_and_damping()
    assert abs(fn - 1500) < 1e-6 and abs(zeta - 0.7) < 1e-9
    assert abs(G.dc_gain - 1) < 1e-12 and G.delay == 1
    x = np.random.default_rng(1).normal(size=2000)
    G2 = G.copy()
    assert np.max(np.abs(G.simulate(x) - np.array([G2.step(v) for v in x]))) < 1e-12


def test_pi_inverse_after_pi_is_identity():
    pi = PrandtlIshlinskii(PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS)
    inv = pi.inverse()
    t = t_grid(2.0)
    r = 18 * np.sin(2 * np.pi * t - np.pi / 2) * np.exp(-0.3 * t) + 18 + 3 * np.sin(2 * np.pi * 7 * t)
    assert np.max(np.abs(pi.simulate(inv.simulate(r)) - r)) < 1e-9
    pi.reset(); inv.reset()
    assert np.max(np.abs(inv.simulate(pi.simulate(r)) - r)) < 1e-9


def test_pi_default_weights_are_a_fresh_nnls_fit_and_fit_bw_well():
    v = Sine(amplitude=18.0, frequency=1.0).sample(30000, DT)  # the identification sine, 3 s
    assert np.allclose(default_fit(v), PI_DEFAULT_WEIGHTS, atol=1e-9)
    u = id_sine(2.0)
    e = PrandtlIshlinskii(PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS).simulate(u) - BoucWen().simulate(u)
    assert np.sqrt(np.mean(e[10000:] ** 2)) < 0.02


def test_play_operator_matrix_matches_stepping():
    v = id_sine(0.5)
    Z = play_operators(v, PI_DEFAULT_THRESHOLDS)
    pi = PrandtlIshlinskii(PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS)
    assert np.max(np.abs(Z @ np.array(PI_DEFAULT_WEIGHTS) - pi.simulate(v))) < 1e-12


def test_default_ibw_before_default_bw_leaves_under_02um_at_1hz():
    r = id_sine(2.0)  # a desired displacement of the same shape, 0..36 um
    w = BoucWen().simulate(InverseBoucWen().simulate(r))
    rms = np.sqrt(np.mean((w - r)[10000:] ** 2))
    assert 0.01 < rms < 0.2, rms  # good, not exact (~0.15 um)


def test_icc_and_rdi_tracking_at_100hz():
    t = t_grid(0.05)
    r = 18 * np.sin(2 * np.pi * 100 * t - np.pi / 2) + 18
    icc = simulate_closed_loop(RBWPlant(), Controller.from_parameters(mode="icc"), r)
    rdi = simulate_closed_loop(RBWPlant(), Controller.from_parameters(mode="rdi_pid"), r)
    _, rms_icc = error_figures(r - icc["y"], r, skip=100)
    _, rms_rdi = error_figures(r - rdi["y"], r, skip=100)
    assert rms_icc > 1.0           # the linear block's lag at 100 Hz is not compensated by IBW
    assert rms_rdi < 0.5           # the rate-dependent inverse removes it
    assert rms_rdi < rms_icc / 4


def test_mrac_gain_adapts_toward_plant_gain_mismatch():
    t = t_grid(1.0)
    r = 18 * np.sin(2 * np.pi * 5 * t - np.pi / 2) + 18
    plant = RBWPlant.from_parameters(gain_drift=-0.1, gain_drift_time=1e-4)  # a 10 % weaker stage
    c = Controller.from_parameters(mode="ibw_mrac", mu=0.05)
    out = simulate_closed_loop(plant, c, r)
    assert out["kc"][-1] > 1.05  # the gain rises to make up for the weaker stage
    c0 = Controller.from_parameters(mode="icc")
    base = simulate_closed_loop(RBWPlant.from_parameters(gain_drift=-0.1, gain_drift_time=1e-4), c0, r)
    assert error_figures(r - out["y"], r, 2000)[1] < 0.6 * error_figures(r - base["y"], r, 2000)[1]


def test_pid_anti_windup_at_voltage_limit():
    t = t_grid(0.2)
    r = np.full_like(t, 60.0)  # beyond the 0..39 um reach at u_max = 36 V
    c = Controller.from_parameters(mode="ibw_pid", kp=0.2, ki=2000.0, u_max=36.0, pid_limit=1e6)
    out = simulate_closed_loop(RBWPlant(), c, r)
    assert np.max(out["u"]) <= 36.0
    assert c.pid.I < 30.0  # held at the limit instead of winding up to ~ki*e*T = 4000


def test_extras_noise_quantisation_saturation_disturbance_creep():
    u = np.full(3000, 20.0)
    quiet = RBWPlant().simulate(u)[0]
    noisy = RBWPlant.from_parameters(noise_std=0.01, noise_seed=7).simulate(u)[0]
    again = RBWPlant.from_parameters(noise_std=0.01, noise_seed=7).simulate(u)[0]
    assert np.array_equal(noisy, again)
    assert 0.009 < np.std(noisy[1000:] - quiet[1000:]) < 0.011
    q = RBWPlant.from_parameters(adc_lsb=0.05).simulate(u)[0]
    assert np.allclose(q / 0.05, np.round(q / 0.05), atol=1e-9)
    s = RBWPlant.from_parameters(y_max=10.0).simulate(u)[0]
    assert s.max() == 10.0
    dist = RBWPlant.from_parameters(disturbance=0.5, disturbance_time=0.1).simulate(u)[0]
    assert abs((dist - quiet)[999]) < 1e-12 and abs((dist - quiet)[1000] - 0.5) < 1e-12
    creep = RBWPlant.from_parameters(creep_gain=0.05, creep_tau=0.1).simulate(u)[0]
    assert 0.5 < (creep - quiet)[-1] < 1.2  # ~5 % of 22 um, 95 % settled after 3 tau
    drift = RBWPlant.from_parameters(gain_drift=0.1, gain_drift_time=0.3).simulate(u)[0]
    assert abs(drift[-1] / quiet[-1] - 1 - 0.1 * 20 * 1.0988 / quiet[-1]) < 1e-3


BAD = [
    (lambda: BoucWen(beta=0.1, gamma=-0.2), "beta"),
    (lambda: BoucWen(beta=0.2, gamma=0.2), "beta"),
    (lambda: BoucWen(d=float("nan")), "d"),
    (lambda: BoucWen(alpha=float("inf")), "alpha"),
    (lambda: InverseBoucWen(gamma=float("nan")), "gamma"),
    (lambda: LinearBlock.second_order(fn=0.0), "fn"),
    (lambda: LinearBlock.second_order(fn=-5.0), "fn"),
    (lambda: LinearBlock.second_order(zeta=0.0), "zeta"),
    (lambda: LinearBlock.second_order(zeta=float("nan")), "zeta"),
    (lambda: PlatformExtras(u_min=10.0, u_max=10.0), "u_min"),
    (lambda: PlatformExtras(noise_std=-1.0), "noise_std"),
    (lambda: PlatformExtras(noise_seed=1.5), "noise_seed"),
    (lambda: PlatformExtras(noise_seed=-2), "noise_seed"),
    (lambda: PlatformExtras(noise_seed="x"), "noise_seed"),  # int('x') raised, naming no field
    (lambda: PlatformExtras(noise_seed=[1]), "noise_seed"),
    (lambda: PlatformExtras(noise_seed=float("inf")), "noise_seed"),
    (lambda: PlatformExtras(noise_seed=True), "noise_seed"),
    (lambda: Controller.from_parameters(mode=7), "mode"),
    (lambda: Controller.from_parameters(mode="pid"), "mode"),
    (lambda: Controller.from_parameters(mode=2.5), "mode"),
    (lambda: Controller.from_parameters(mode=True), "mode"),  # a boolean is no mode number
    (lambda: Controller.from_parameters(u_min=5.0, u_max=1.0), "u_min"),
    (lambda: Controller.from_parameters(kp=float("inf")), "kp"),
    (lambda: Controller.from_parameters(beta=0.1, gamma=0.3), "beta"),
    (lambda: Controller.from_parameters(kc_min=2.0, kc_max=1.0), "kc_min"),
    (lambda: Controller.from_parameters(mu=-1.0), "mu"),
]


@pytest.mark.parametrize("make,name", BAD)
def test_bad_parameter_raises_value_error_naming_it(make, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        make()
