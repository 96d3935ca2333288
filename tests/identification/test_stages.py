"""The hidden stage family (stages.py) and its plant FMU: checks that need no identification.

The family is what issue 16's identification is judged against, so it is checked on its own:
deterministic per seed, each effect where its recipe says and nowhere else, the equations it
states (logarithmic and Kelvin-Voigt creep, whole-sample delay), converged in its sub-steps, and
ForeignStage.fmu (tests/fixtures/foreign_stage) giving the Python simulation's samples through
the project's master. How well an identified model predicts the family is
benchmarks/bench_identify.py's (bench_identify_stages.py) and the extended identification's
acceptance tests'.
"""
import dataclasses
import inspect
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmus.pmp_model import PlatformExtras, RBWPlant

from . import stage_runs
from .excitations import ident_sweep, sine
from .stage_sim import BW_SUBSTEPS, DT, SUBSTEPS
from .stages import ADC_LSB, INSIDE, OUTSIDE, RECIPES, draw, family, log_creep_modes

STAGES = family()
EXTENDED = ({"d2", "fp1", "delay"} <= set(inspect.signature(RBWPlant.from_parameters).parameters)
            and "creep_gain3" in {f.name for f in dataclasses.fields(PlatformExtras)})


def _drive():
    """0.12 s: 100 Hz and 10 Hz content, jumps of up to 1.1 V a sample."""
    return np.concatenate([sine(100.0, 0.05)[1], sine(10.0, 0.07)[1][::-1]])


def test_the_family_has_ten_stages_four_inside_the_extended_class():
    assert len(STAGES) == 10
    assert [s.index for s in STAGES if s.inside] == [0, 1, 2, 3]
    for s in STAGES:
        assert set(s.effects) <= INSIDE | OUTSIDE
        assert s.inside == (not set(s.effects) & OUTSIDE)
    assert set().union(*(set(s.effects) for s in STAGES)) == INSIDE | OUTSIDE  # each one used
    with pytest.raises(ValueError, match="stage index 10: accepted are 0..9"):
        draw(10)


@pytest.mark.parametrize("index", range(len(RECIPES)))
def test_each_effect_is_where_the_recipe_says_and_in_its_range(index):
    s = STAGES[index]
    has = set(s.effects).__contains__
    assert 500 <= s.fn <= 1500 and 0.3 <= s.zeta <= 0.8
    assert (s.f_amp > 0) == has("amplifier pole") and (s.f_amp == 0 or 1e3 <= s.f_amp <= 5e3)
    assert (s.f_sensor > 0) == has("sensor pole") and (s.f_sensor == 0 or 2e3 <= s.f_sensor <= 8e3)
    whole, frac = int(s.delay), s.delay - int(s.delay)
    assert 0 <= s.delay < 3 + 1e-12 and (frac > 0) == has("fractional delay")
    assert (frac * 16).is_integer()
    assert (s.d2 != 0) == has("quadratic") and (s.c3 != 0) == has("cubic")
    assert (s.kappa != 0) == has("asymmetric hysteresis") and s.beta - abs(s.kappa) > abs(s.gamma)
    assert bool(s.creep_gains) == has("creep (exponential)") and len(s.creep_gains) <= 3
    assert 0.02 <= sum(s.creep_gains) <= 0.05 or not s.creep_gains
    assert (s.log_creep != 0) == has("creep (logarithmic)")
    assert 0.003 <= s.noise_white <= 0.008
    assert (s.noise_coloured > 0) == has("coloured noise")


def test_stages_are_deterministic_per_seed():
    u = _drive()
    assert draw(9) == STAGES[9] and draw(9).vector().tolist() == STAGES[9].vector().tolist()
    y = STAGES[9].simulate(u)
    assert np.array_equal(y, draw(9).simulate(u))
    m = STAGES[9].measure(y, seed=5)
    assert np.array_equal(m, STAGES[9].measure(y, seed=5))
    assert not np.array_equal(m, STAGES[9].measure(y, seed=6))
    assert draw(3) != draw(4)


@pytest.mark.parametrize("index", [0, 4, 5, 6, 7, 9])
def test_halving_the_step_changes_y_by_under_a_thousandth_of_the_noise(index):
    """Jump and amplifier-pole integration, log creep, the asymmetric branch, fractional delay."""
    s = STAGES[index]
    u = _drive()
    y = s.simulate(u)
    fine = s.simulate(u, substeps=2 * SUBSTEPS, bw_substeps=2 * BW_SUBSTEPS)
    assert np.max(np.abs(fine - y)) < 1e-3 * s.noise_white
    assert np.ptp(y) > 10.0  # a real response, not a flat line


def test_the_log_creep_quadrature_follows_log10_within_0p2_percent():
    for t0 in (1e-3, 2e-2):
        rates, weights = log_creep_modes(t0)
        t = np.geomspace(0.1 * t0, 10.0, 300)
        approx = ((1.0 - np.exp(-np.outer(t, rates))) * weights).sum(axis=1)
        exact = np.log10(1.0 + t / t0)
        assert np.max(np.abs(approx / exact - 1.0)) < 2e-3
        assert np.max(np.abs(approx - exact)) < 5e-3


def _step_response_of_creep(stage, n, volts=20.0):
    """(stage without delay, its creep, its y without creep) after a step of `volts` at 0."""
    s = dataclasses.replace(stage, delay=0.0)
    u = np.full(n, volts)
    still = dataclasses.replace(s, log_creep=0.0,
                                creep_gains=tuple(0.0 for _ in s.creep_gains)).simulate(u)
    return s, s.simulate(u) - still, still


def test_log_creep_is_c_log10_of_time_per_volt_of_step():
    stage, creep, _ = _step_response_of_creep(STAGES[5], 20000)
    t = np.arange(20000) * DT
    expected = stage.log_creep * 20.0 * np.log10(1.0 + t / stage.log_t0)
    k = np.array([10, 100, 1000, 19999])
    assert np.allclose(creep[k], expected[k], rtol=3e-3)


def test_kelvin_voigt_creep_reaches_its_gains_times_w_with_its_time_constants():
    stage, creep, still = _step_response_of_creep(STAGES[2], 3000)  # three modes, 27-280 ms
    w = still[-1]  # the static output after the step: G and the sensor pole have settled
    t = np.arange(3000) * DT
    expected = w * sum(g * (1.0 - np.exp(-t / tau))
                       for g, tau in zip(stage.creep_gains, stage.creep_taus))
    assert np.allclose(creep, expected, rtol=1e-6, atol=1e-9)
    assert creep[-1] > 0.01 * w  # a few percent: visible


def test_a_whole_sample_delay_shifts_the_output_exactly():
    s = dataclasses.replace(STAGES[1], delay=2.0)
    u = _drive()
    y0 = dataclasses.replace(s, delay=0.0).simulate(u)
    assert np.allclose(s.simulate(u)[2:], y0[:-2], rtol=0, atol=1e-12)


def test_the_measurement_noise_is_the_white_coloured_and_adc_level():
    s = STAGES[9]
    y = s.simulate(ident_sweep(1.0)[1])
    e = s.measure(y, seed=3) - y
    expected = np.sqrt(s.noise_white ** 2 + s.noise_coloured ** 2 + ADC_LSB ** 2 / 12)
    assert np.sqrt(np.mean(e ** 2)) == pytest.approx(expected, rel=0.15)
    assert np.allclose(np.round(((s.measure(y, 3) + 10.0) / ADC_LSB)),
                       (s.measure(y, 3) + 10.0) / ADC_LSB, atol=1e-6)  # on the ADC's grid


def test_the_true_stage_predicts_its_own_validation_runs_at_the_noise_floor():
    """The judging code's zero: predicting y_true gives exactly 1 x the noise."""
    ratios = stage_runs.prediction_ratios(3, STAGES[3].simulate)
    assert len(ratios) == 8 and all(r == pytest.approx(1.0, abs=1e-12) for r in ratios.values())


@pytest.mark.skipif(not EXTENDED, reason="the model core has no extended plant parameters "
                    "(d2, fp1, delay, creep_gain2/3) to express the stage in")
@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_an_inside_stage_is_the_extended_model_with_its_true_parameters(index):
    """What 'inside the class' means: the model core with the stage's own numbers predicts
    the unseen runs at the noise floor (the creep seeing the delayed w, which the model's does
    not, is the 2 % left on stage 1)."""
    values = stage_runs.extended_model_parameters(STAGES[index])
    ratios = stage_runs.prediction_ratios(
        index, lambda u: RBWPlant.from_parameters(**values).simulate(u)[0])
    assert max(ratios.values()) < 1.05, ratios


def test_a_stage_outside_the_class_has_no_extended_model_parameters():
    with pytest.raises(ValueError, match="stage 9: effects outside the extended class: "
                                         "amplifier pole, fractional delay"):
        stage_runs.extended_model_parameters(STAGES[9])


@pytest.fixture(scope="module")
def foreign_runs(foreign_stage_fmu, fmu_dir, tmp_path_factory):
    """The FMU's runs (tests/fixtures/foreign_stage/session.py), in a process of their own:
    in this one, they left the heap to a SIGSEGV in a later test's FMU loading."""
    out = tmp_path_factory.mktemp("foreign_runs") / "runs.npz"
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, "-m", "tests.fixtures.foreign_stage.session",
                           str(foreign_stage_fmu), str(fmu_dir / "PmpController.fmu"), str(out)],
                          cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return dict(np.load(out))


def test_the_plant_fmu_gives_the_python_simulation_through_the_master(foreign_runs):
    """A 20-200 Hz chirp on stage 9: y_true and y equal the Python simulation's samples."""
    u = foreign_runs["master_u"]
    truth = STAGES[9].simulate(u)
    assert np.ptp(truth) > 5.0
    assert np.max(np.abs(foreign_runs["master_y_true"] - truth)) <= 1e-9
    assert np.max(np.abs(foreign_runs["master_y"] - STAGES[9].measure(truth, seed=11))) <= 1e-9


def test_the_plant_fmu_closes_the_loop_with_the_project_controller(foreign_runs):
    """IBW + PID on stage 9 at 100 Hz: the controller's u[k] saw y[k], which the stage made from
    u[0..k-1] only (no feedthrough), the samples equal to the Python simulation's."""
    u, y = foreign_runs["loop_u"], foreign_runs["loop_y"]
    assert np.ptp(u) > 20.0  # the loop drives the stage
    assert np.max(np.abs(y - STAGES[9].measure(STAGES[9].simulate(u), seed=4))) <= 1e-9
    assert np.sqrt(np.mean((y - foreign_runs["loop_r"])[100:] ** 2)) < 5.0  # and tracks, roughly


def test_the_plant_fmu_steps_whole_samples_only(foreign_runs):
    one, three = foreign_runs["one"], foreign_runs["three"]
    assert one.tolist() == three.tolist()
    assert one[0] == pytest.approx(STAGES[4].simulate(np.full(4, 12.0))[3], abs=1e-12)
    assert foreign_runs["refused"]


def test_the_plant_fmu_refuses_a_stage_outside_the_family(foreign_runs):
    assert "parameter stage = 10: accepted are 0..9" in str(foreign_runs["bad_stage"])
