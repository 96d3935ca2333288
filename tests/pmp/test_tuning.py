"""The frozen gains are what the one tuning procedure finds, and nothing nearby does better; on
an identified model the procedure accepts no loop that tracks worse than ICC."""
import math
from pathlib import Path

import pytest

from cosim import Scenario
from pmp.paper import SCENARIOS
from pmp.tuning import (ICC_TOLERANCE, TUNED, gains_only, read_gains, reference_figures, tune, tune_all,
                        tuning_cost, worse_than, write_gains)

# `pmp pipeline --plant ForeignStage.fmu --set stage=0`'s identification (tests/fixtures/
# foreign_stage, the test family's stage 0: sensor pole, delay, creep, asymmetry, its own
# simulation), written before the controller took the creep (its [controller] lacks creep_*)
FOREIGN = Path(__file__).with_name("foreign_stage0_params.toml")


@pytest.mark.parametrize("mode", ["ibw_pid", "ibw_mrac", "rdi_pid"])
def test_frozen_gains_are_a_local_optimum_of_the_tuning_cost(mode):
    gains = read_gains()[mode]
    best = tuning_cost(mode, gains)
    for name in TUNED[mode]:
        for factor in (0.7, 1.4):
            trial = dict(gains, **{name: gains[name] * factor})
            assert tuning_cost(mode, trial) > best * 0.98, (name, factor)


def test_every_feedback_controller_has_frozen_gains_and_icc_has_none():
    gains = read_gains()
    assert set(gains) == set(TUNED)
    assert all(all(math.isfinite(v) and v > 0 for v in g.values()) for g in gains.values())


def test_gains_file_applies_as_a_parameter_file(fmu_dir):
    # issue 12.8: a scenario may take its gains from scenarios/gains.toml; the tuning figures
    # ([ibw_pid.tuning]) are skipped, the gains set
    gains = read_gains()
    for mode, number in (("ibw_mrac", 3), ("ibw_pid", 1)):
        text = (f'name = "gains_{mode}"\nduration = 0.01\n[[fmu]]\nname = "controller"\n'
                f'path = "PmpController.fmu"\nparameter_file = "gains.toml"\n'
                f'parameter_prefix = {{ {mode} = "" }}\n[fmu.parameters]\nmode = {number}\n')
        sc = Scenario.from_text(text, source="<gains>", base_dir=SCENARIOS, build_dir=fmu_dir)
        assert sc.fmus[0].parameters == {**gains[mode], "mode": number}


def test_write_gains_round_trips_and_keeps_the_figures_apart(tmp_path):
    tuned = {"ibw_pid": {"kp": 0.5, "ki": 7000.0, "kd": 3e-6,
                         "tuning": {"rms_um": 0.0246, "cost_um": 0.0247}},
             "ibw_mrac": {"mu": 7.0, "tuning": {"rms_um": 0.27, "cost_um": 0.28}}}
    path = write_gains(tuned, tmp_path / "g.toml", note="(test)")
    assert read_gains(path) == {"ibw_pid": {"kp": 0.5, "ki": 7000.0, "kd": 3e-6},
                                "ibw_mrac": {"mu": 7.0}}
    text = path.read_text()
    assert "[ibw_pid.tuning]\nrms_um = 0.0246\ncost_um = 0.0247" in text and "(test)" in text


@pytest.mark.parametrize("text,said", [
    ("[ibw_pid]\nkp = 0.5\nki = 7000.0\n", "[ibw_pid] kd = None: a finite number"),
    ('[ibw_mrac]\nmu = "7"\n', "[ibw_mrac] mu = '7': a finite number"),
    ("[ibw_mrac]\nmu = nan\n", "[ibw_mrac] mu = nan: a finite number"),
    ("[p_only]\nkp = 1.0\n", "[p_only]: unknown controller"),
    ("[ibw_mrac\nmu = 7.0\n", "not valid TOML")])
def test_a_bad_gains_file_is_one_line_naming_it(tmp_path, text, said):
    path = tmp_path / "g.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as got:
        read_gains(path)
    assert str(got.value).startswith(f"{path}: ") and said in str(got.value)
    assert "\n" not in str(got.value)


def test_a_gains_file_that_is_a_folder_or_not_utf8_is_one_line(tmp_path):
    (tmp_path / "bin.toml").write_bytes(b"[ibw_mrac]\nmu = 7.0 # \xff\n")
    for path, said in ((tmp_path, "is a folder"), (tmp_path / "bin.toml", "not valid TOML")):
        with pytest.raises(ValueError, match=said):
            read_gains(path)
    with pytest.raises(FileNotFoundError, match="run `pmp tune`"):
        read_gains(tmp_path / "none.toml")


@pytest.fixture(scope="module")
def foreign():
    from pmp.stage import read_identified, tuning_inputs
    from tests.identification.stage_runs import extended_model_parameters
    from tests.identification.stages import ADC_LSB, family
    model, ctrl = tuning_inputs(read_identified(FOREIGN))
    stage = family()[0]
    true = {**extended_model_parameters(stage), "noise_std": stage.noise_white, "adc_lsb": ADC_LSB}
    return model, ctrl, true


def test_on_an_identified_model_no_tuned_loop_tracks_worse_than_icc(foreign):
    """Issue 16's acceptance on the fast engine: tuned on the identified model (as `pmp pipeline`
    tunes), no feedback controller tracks a sine or triangle of Tables 2-3 worse than ICC there,
    nor more than 10 % worse on the stage's true model; the best at 100 Hz is the same there."""
    model, ctrl, true = foreign
    assert ctrl["creep_gain2"] > 0.01  # the identified creep reaches the controller
    tuned = tune_all(model, ctrl, against_icc=True)
    icc, icc_true = (reference_figures("icc", {}, m, ctrl) for m in (model, true))
    at_100 = {}
    for mode, gains in gains_only(tuned).items():
        assert worse_than(reference_figures(mode, gains, model, ctrl), icc) == [], mode
        t = tuned[mode]["tuning"]
        assert t["icc_ratio"] <= 1.0 + ICC_TOLERANCE and "worse_than_icc" not in t, mode
        mine = reference_figures(mode, gains, true, ctrl)
        assert worse_than(mine, icc_true, 0.10) == [], mode
        at_100[mode] = mine["sine 100 Hz"][1]
    best = min(at_100, key=at_100.get)
    assert best == "rdi_pid" and at_100[best] < 0.25 * icc_true["sine 100 Hz"][1], at_100
    # without the constraint the same procedure's IBW+PID is > 30 % worse than ICC in MAX % at
    # the 100 Hz triangle's corners (what `pmp pipeline` measured on the stage before)
    gains, _ = tune("ibw_pid", model, ctrl)
    assert reference_figures("ibw_pid", gains, model, ctrl)["triangle 100 Hz"][0] > \
        1.3 * icc["triangle 100 Hz"][0]


def test_the_default_platforms_frozen_gains_are_not_held_to_it():
    """The frozen gains predate the constraint and keep the default platform's figures: there
    IBW+PID and IPI+PID are 9-27 % worse than ICC in MAX % on the 50 and 100 Hz triangles
    (pmp/tuning.py's docstring), better everywhere in RMS."""
    icc, frozen = reference_figures("icc", {}), read_gains()
    for mode in ("ibw_pid", "ipi_pid"):
        mine = reference_figures(mode, frozen[mode])
        assert worse_than(mine, icc, 0.05) == ["triangle 50 Hz", "triangle 100 Hz"], mode
        assert all(mine[k][1] < icc[k][1] for k in mine)
        assert 1.05 < mine["triangle 50 Hz"][0] / icc["triangle 50 Hz"][0] < 1.12
        assert 1.2 < mine["triangle 100 Hz"][0] / icc["triangle 100 Hz"][0] < 1.3
