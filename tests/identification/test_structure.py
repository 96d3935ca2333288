"""Structure selection and the adequacy report (docs/identification.md, "Structure selection").

The stage here has creep (two modes), asymmetry and a whole-sample delay, none of which the
paper's class has; the records are short (2 s sine, 3 s sweep) to keep the suite quick."""
import numpy as np
import pytest

from identification import RBWIdentification, load_parameters
from identification.adequacy import noise_estimate, report
from identification.plantsim import simulate
from identification.structure import Structure, parsimonious
from tests.identification.excitations import ident_sine, sine, sweep

NOISE = 0.006
STAGE = dict(d=1.05, alpha=-0.5, beta=1.0, gamma=-0.25, fn=1100.0, zeta=0.5, d2=0.002, delay=1,
             creep_gain=0.03, creep_tau=0.8, creep_gain2=0.015, creep_tau2=0.08)


def _record(u, seed):
    u = np.asarray(u[1] if isinstance(u, tuple) else u)
    return u, simulate(STAGE, u) + np.random.default_rng(seed).normal(0, NOISE, len(u))


@pytest.fixture(scope="module")
def fitted():
    sine_rec = _record(ident_sine(2.0), 1)
    sweep_rec = _record(sweep(1.0, 100.0, 3.0), 2)
    return RBWIdentification(structure="auto", popsize=12, maxiter=80).fit(sine_rec, sweep_rec)


def test_the_missing_parts_are_found_and_the_residual_is_the_noise(fitted):
    st = fitted.structure_
    assert st.creep and st.asymmetry, st.label
    assert abs(fitted.extended_["d2"] / STAGE["d2"] - 1) < 0.05
    a = fitted.adequacy_
    assert abs(a["noise_um"] / NOISE - 1) < 0.1  # the noise level read off the data
    assert a["ratio"] < 1.5 and a["hints"][0].startswith("adequate")
    chosen = [r for r in fitted.candidates_ if r["structure"] == st.label]
    plain = fitted.candidates_[0]
    assert plain["structure"].startswith("creep off, asymmetry off")
    assert chosen[0]["held_out_rms_um"] < 0.2 * plain["held_out_rms_um"]


@pytest.mark.parametrize("f", [1.0, 10.0, 50.0])
def test_unseen_sines_are_predicted_within_twice_the_noise(fitted, f):
    u = np.asarray(sine(f, max(0.3, 3.0 / f))[1])
    _, y = fitted.predict(u)
    err = np.sqrt(np.mean((y - simulate(STAGE, u)) ** 2))
    assert err < 2 * NOISE, err


def test_the_parameter_file_carries_the_structure_to_the_fmus(fitted, tmp_path):
    path = fitted.write(tmp_path / "p.toml")
    back = load_parameters(path)
    assert back.extended_ == fitted.extended_
    plant = back.fmu_parameters()["plant"]
    assert plant["delay"] == STAGE["delay"] and "creep_gain2" in plant and "d2" in plant
    ctrl = back.fmu_parameters()["controller"]
    assert "d2" in ctrl  # the inverse carries the asymmetry, and the creep (its feed-forward)
    assert {k: ctrl[k] for k in plant if k.startswith("creep_")} == \
        {k: v for k, v in plant.items() if k.startswith("creep_")} and "creep_gain2" in ctrl
    u = np.asarray(sine(10.0, 0.3)[1])
    np.testing.assert_allclose(back.predict(u)[1], fitted.predict(u)[1], atol=1e-12)
    assert "[structure]" in path.read_text()


def test_summary_lists_every_candidate_and_the_adequacy(fitted):
    text = fitted.summary()
    assert text.count("creep o") >= 4 and "adequacy:" in text and "hint:" in text


def test_parsimony_prefers_the_simpler_candidate_within_three_percent():
    rows = [{"held_out_rms_um": 1.00, "n_parameters": 6}, {"held_out_rms_um": 0.98, "n_parameters": 8},
            {"held_out_rms_um": 0.50, "n_parameters": 10}]
    assert parsimonious(rows)["n_parameters"] == 10
    assert parsimonious(rows[:2])["n_parameters"] == 6


def test_structure_names_and_values():
    st = Structure(creep=3, asymmetry=True, poles=1, delay=2)
    assert st.names() == ["d", "alpha", "beta", "gamma", "d2", "fn", "zeta", "fp1",
                          "creep_gain", "creep_gain2", "creep_gain3"]
    v = st.values(range(11))
    assert v["delay"] == 2 and v["creep_tau"] == 1.0 and v["creep_tau3"] == 0.01
    assert "creep_tau2" in st.names(taus=True)


def test_noise_estimate_and_hints():
    rng = np.random.default_rng(3)
    t = np.arange(30000) * 1e-4
    y = 18 - 18 * np.cos(2 * np.pi * t) + rng.normal(0, 0.005, len(t))
    assert abs(noise_estimate(y) / 0.005 - 1) < 0.05
    u = 18 - 18 * np.cos(2 * np.pi * t)
    drift = 0.05 * (1 - np.exp(-t / 0.5))
    rep = report(y, drift + rng.normal(0, 0.005, len(t)), rng.normal(0, 0.005, 20000), u)
    assert rep["ratio"] > 1.5 and any("slow" in h for h in rep["hints"])
