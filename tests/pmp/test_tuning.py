"""The frozen gains are what the one tuning procedure finds, and nothing nearby does better."""
import math

import pytest

from cosim import Scenario
from pmp.paper import SCENARIOS
from pmp.tuning import TUNED, read_gains, tuning_cost, write_gains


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
