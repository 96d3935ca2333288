"""Issue 8's acceptance: identification of a hidden platform from data the model core did not make.

The platform is drawn from a seeded generator (tests/identification/platform.py: fn 500-1500 Hz,
zeta 0.3-0.8, Bouc-Wen inside the search bounds) and simulated by an independent, finely
sub-stepped integration of the continuous model, with 5 nm of sensor noise and a 16-bit ADC.
The fit sees only the two standard excitations; the validation runs (1, 10, 50, 100 Hz sines
and triangles) are PmpPlant.fmu with the identified [plant] table, through the master.
"""
import numpy as np
import pytest

from cosim import Scenario, run
from fmus.pmp_model.recording import Recording
from identification.fit import identify

from .excitations import ident_sine, ident_sweep
from .platform import draw, measure, plant_scenario, simulate

SEED = 8
FAST = dict(popsize=12, maxiter=100)
NAMES = ("d", "alpha", "beta", "gamma", "fn", "zeta")
VALIDATION = {1: 2.0, 10: 0.3, 50: 0.1, 100: 0.05}  # Hz: s (one period skipped, then >= 1 s / 5)


def identified_values(model):
    return {**model.bw_, "fn": model.fn_, "zeta": model.zeta_}


@pytest.fixture(scope="module")
def hidden():
    """The platform, its two recordings and the model identified from them."""
    platform = draw(SEED)
    recs = []
    for i, (name, (t, u)) in enumerate((("sine", ident_sine()), ("sweep", ident_sweep()))):
        recs.append(Recording(t, u, measure(simulate(platform, u), seed=100 + i), source=name))
    return platform, identify(*recs, rng=0, **FAST)


def test_every_parameter_within_one_percent(hidden):
    platform, model = hidden
    got = identified_values(model)
    err = {k: abs(got[k] / getattr(platform, k) - 1.0) for k in NAMES}
    assert max(err.values()) < 0.01, err
    assert model.fit_["cost_after_um"] <= model.fit_["cost_before_um"]
    assert model.fit_["cost_after_um"] < 1.2 * 0.005  # the noise, not the model, is left
    assert not model.warnings_


def test_phase_at_100hz_within_0p05_degree(hidden):
    platform, model = hidden
    assert model.fit_["phase_deg_100hz"] == pytest.approx(platform.phase_deg(100.0), abs=0.05)


@pytest.mark.parametrize("wave", ["sine", "triangle"])
def test_plant_fmu_with_the_identified_table_predicts_unseen_runs(hidden, fmu_dir, tmp_path,
                                                                   wave):
    platform, model = hidden
    params = model.write(tmp_path / "params.toml")
    for f, duration in VALIDATION.items():
        path = tmp_path / f"{wave}_{f}.toml"
        path.write_text(plant_scenario(
            duration, params, fmu_dir / "PmpPlant.fmu", name=f"validation_{wave}_{f}hz",
            reference=f'kind = "{wave}"\namplitude = 18.0\nfrequency = {f}'))
        res = run(Scenario.load(path), progress=False)
        u, predicted = res.signals["plant.u"], res.signals["plant.y"]
        truth = simulate(platform, u)
        measured = measure(truth, seed=1000 + f)
        skip = int(round(1.0 / f / 1e-4))  # the first period, as Table 1
        noise_rms = np.sqrt(np.mean((measured - truth)[skip:] ** 2))
        rms = np.sqrt(np.mean((predicted - measured)[skip:] ** 2))
        assert rms <= 2.0 * noise_rms, (wave, f, rms, noise_rms)
