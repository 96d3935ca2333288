"""Issue 16's acceptance on the hidden stage family (tests/identification/stages.py: independent
sub-stepped simulations, not the model core): `pmp identify` succeeds on a stage, and a stage
inside the extended class is predicted within 2x the noise on every unseen 1-100 Hz sine and
triangle. The fits see what `pmp pipeline --plant` records on a stage of your own: the two
standard excitations and the wide chirp to 3 kHz (pmp/experiments.py STAGE_EXCITATIONS). The
suite checks three stages (two inside, one outside with every effect; each fit is 20-25 s of
CPU);
benchmarks/bench_identify.py runs all ten, before and after, and docs/identification.md has its
table."""
import json

import numpy as np
import pytest

from fmus.pmp_model.recording import write_csv
from identification import RBWIdentification, cli, load_parameters
from tests.identification import stage_runs
from tests.identification.stages import draw

INSIDE, OUTSIDE_LOG_CREEP, EVERYTHING = 0, 5, 9
# the suite's inside stages (the benchmark runs all four): 0 has a delay, 2 none and the worst
# 100 Hz triangle without the wide chirp (7.8x)
INSIDE_STAGES = (0, 2)


@pytest.fixture(scope="module")
def inside_fits():
    return {}


def inside_fit(fits, index):
    if index not in fits:
        fits[index] = RBWIdentification(structure="auto").fit(
            *stage_runs.identification_records(index))
    return fits[index]


@pytest.mark.parametrize("index", INSIDE_STAGES)
def test_a_stage_inside_the_class_is_predicted_within_twice_the_noise(index, inside_fits):
    stage, model = draw(index), inside_fit(inside_fits, index)
    assert stage.inside
    ratios = stage_runs.prediction_ratios(index, lambda u: stage_runs.model_output(model, u))
    # every unseen sine and triangle, 1-100 Hz (measured 1.00-1.02x; without the wide chirp the
    # 100 Hz triangles were 3.8x and 7.8x: their harmonics reach the 1.3 kHz resonance, beyond
    # the sweep)
    assert len(ratios) == 8 and max(ratios.values()) < 2.0, ratios
    # what the stage has: creep, the quadratic term, its sensor pole and its delay
    st = model.structure_
    assert (st.creep, st.asymmetry, st.poles, st.delay) == (3, True, 1, stage.delay), st.label
    assert model.fn_ == pytest.approx(stage.fn, rel=0.02)
    assert model.zeta_ == pytest.approx(stage.zeta, rel=0.05)
    assert model.extended_["fp1"] == pytest.approx(stage.f_sensor, rel=0.05)
    assert model.adequacy_["ratio"] < 1.5
    # the first static fit is only structure selection's start (stage 2's pressed alpha's bound):
    # its bounds are not the model's, so no warning (the final fit's own bounds would be)
    assert not [w for w in model.warnings_ if w.startswith("Bouc-Wen fit (CMTPDE)")], model.warnings_


def test_the_paper_class_fails_where_structure_selection_holds():
    """Before: the RLS of the paper's path returns an unstable G or one far off on this stage."""
    sine, sweep = stage_runs.identification_pair(INSIDE)
    try:
        old = RBWIdentification(structure="rbw").fit(sine, sweep)
    except ValueError as exc:
        assert "unstable" in str(exc)
        return
    ratios = stage_runs.prediction_ratios(INSIDE, lambda u: stage_runs.model_output(old, u))
    assert max(ratios.values()) > 5.0


@pytest.mark.parametrize("index", [EVERYTHING])
def test_pmp_identify_succeeds_outside_the_class_and_says_what_is_missing(index, tmp_path, capsys):
    sine, sweep, wide = stage_runs.identification_records(index)
    paths = []  # in any order: `pmp identify` tells them apart by their input
    for rec, name in ((wide, "chirp.csv"), (sine, "sine.csv"), (sweep, "sweep.csv")):
        paths.append(tmp_path / name)
        write_csv(paths[-1], rec.t, rec.u, rec.y)
    out = tmp_path / "params.toml"
    code = cli.main(["identify", *map(str, paths), "-o", str(out), "--json", "-q"])
    assert code == 0 and out.exists()
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["candidates"]) >= 4 and doc["adequacy"]["noise_um"] > 0
    assert doc["adequacy"]["hints"]
    model = load_parameters(out)
    ratios = stage_runs.prediction_ratios(index, lambda u: stage_runs.model_output(model, u))
    assert max(ratios.values()) < 10.0, ratios  # (the paper's path: failed on both)
    assert doc["parameters"]["identification"]["wide_recording"].endswith("chirp.csv")
    assert np.isfinite(list(ratios.values())).all()
